"""The record stream and the log on real files: isolated subscribers, the pure decide(), one summary fold for run and report, whole lines, newline repair, a really full disk (tmpfs), a removed or unwritable log, daily rotation, the salt."""
from __future__ import annotations

import json
import os
import subprocess
import threading

import pytest

from seagr import _protocol as P
from seagr import records as R
from seagr.greeting.culture import Catalogue
from seagr.greeting.decide import coarse_emotion, consent_for, decide
from seagr.greeting.registry import Attendee
from seagr.records.log import InteractionLog, LogError, LogReader, badge_hash, load_salt, read_log
from seagr.records.report import summarize


class FakeClock:
    """A monotonic clock the test moves by hand (warnings and retries are judged in simulated time)."""

    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def visit_records(n: int) -> list[R.Record]:
    """The records of n greeted visits, as the orchestrator publishes them."""
    out: list[R.Record] = []
    for i in range(n):
        out += [R.BoardEvent(event="zone_entered", gate="engaged", distance_mm=2000),
                R.VisitStarted(visit=i, distance_mm=2000),
                R.BadgeRead(badge=f"{i:016x}", votes=2, registered=True, read_ms=40.0),
                R.ConsentDecided(policy="consent", consent=True, source="attendee record"),
                R.EmotionEstimated(category="relaxed", faces=3, analysed=True),
                R.DecisionMade(badge=f"{i:016x}", culture="japan", culture_id=1, gesture="bow", phrase_language="ja",
                               emotion="relaxed", alpha=1.0, beta=1.0, tone="normal"),
                R.GreetSent(greet_ms=200.0 + i, rtt_ms=2.0, culture_id=1, gesture="bow"),
                R.BoardEvent(event="gesture_started", detail="bow", gate="greeting"),
                R.Speech(phrase_language="ja", spoken=True, voice="ja", audio_s=1.0),
                R.StatusSample(gate="greeting", distance_mm=1400),
                R.BoardEvent(event="zone_left", gate="idle")]
    return out


# --- the bus ------------------------------------------------------------------------------------

def test_a_failing_subscriber_is_counted_and_the_others_get_everything():
    bus = R.RecordBus()
    got = []

    def broken(rec):
        raise RuntimeError("console crashed")

    bus.subscribe("broken", broken)
    bus.subscribe("broken-inline", broken, inline=True)
    good = bus.subscribe("good", got.append)
    for rec in visit_records(3):
        bus.publish(rec)
    assert bus.flush(10.0)
    health = {h["name"]: h for h in bus.health()}
    assert health["broken"]["failed"] == 33 and health["broken-inline"]["failed"] == 33
    assert "console crashed" in health["broken"]["last_error"]
    assert good.delivered == 33 and len(got) == 33
    assert any("subscriber broken:" in t for t in bus.trouble())
    bus.close()


def test_a_blocked_subscriber_never_blocks_the_publisher_and_its_drops_are_counted():
    bus = R.RecordBus()
    release = threading.Event()
    stuck = bus.subscribe("stuck", lambda rec: release.wait(), queue_size=5)
    got = []
    bus.subscribe("fold", got.append, inline=True)
    done = threading.Event()

    def publish_many():
        for _ in range(1000):
            bus.publish(R.StatusSample(gate="idle"))
        done.set()

    threading.Thread(target=publish_many, daemon=True).start()
    assert done.wait(30.0), "publishing must not wait for a stuck subscriber"
    assert len(got) == 1000
    assert stuck.dropped >= 1000 - 6  # one in its callback, five in its queue
    release.set()
    assert bus.flush(10.0)
    assert stuck.delivered + stuck.dropped == 1000
    bus.close()


def test_every_record_is_stamped_with_wall_clock_and_monotonic_time():
    bus = R.RecordBus()
    rec = bus.publish(R.LinkChange(state="up", reason="HELLO"))
    d = rec.as_dict()
    assert d["kind"] == "link" and d["state"] == "up"
    assert d["wall"][10] == "T" and d["wall"][-6] in "+-" and d["wall"][-3] == ":"  # ISO 8601 with UTC offset
    assert d["mono_ms"] > 0 and d["t_ms"] >= 0


# --- decide() -----------------------------------------------------------------------------------

HAPPY = [0.0, 0.0, 0.0, 0.9, 0.0, 0.05, 0.05]
SAD = [0.1, 0.0, 0.1, 0.0, 0.7, 0.0, 0.1]


def attendee(nat="JP", consent=True, pref=None, lang=None):
    """One registry row."""
    return Attendee("B1", nat, lang, pref, consent)


@pytest.mark.parametrize("policy,consent,expect", [("consent", True, True), ("consent", False, False),
                                                   ("consent", None, False), ("signage", None, True),
                                                   ("signage", False, False), ("off", True, False)])
def test_decide_honours_consent_and_policy(policy, consent, expect):
    d = decide(attendee(consent=consent), policy, SAD, Catalogue.default(), "en")
    assert d.consent is expect
    assert d.emotion == ("stressed" if expect else "unknown")
    assert d.affect.tone == (P.Tone.SOFTENED if expect else P.Tone.NORMAL)
    assert d.affect.alpha == (0.65 if expect else 0.85)


def test_decide_culture_preference_and_neutral():
    cat = Catalogue.default()
    d = decide(attendee("JP"), "consent", HAPPY, cat, "en")
    assert (d.selection.culture.key, d.emotion, d.affect.alpha) == ("japan", "relaxed", 1.0)
    d = decide(attendee("TH", pref=P.Gesture.STILL), "consent", None, cat, "en")
    assert d.selection.culture.key == "thailand" and d.selection.gesture == P.Gesture.STILL and d.emotion == "unknown"
    d = decide(None, "signage", HAPPY, cat, "de")
    assert d.selection.culture.id == 0 and d.registered is False and d.emotion == "relaxed"
    assert consent_for(None, "consent") == (False, "no record: no consent")
    assert coarse_emotion([0.3, 0, 0, 0.35, 0, 0, 0.35]) == "unknown" and coarse_emotion([2.0] * 7) == "unknown"
    with pytest.raises(ValueError):
        decide(None, "always", None, cat, "en")


# --- one fold for the live run and the report ---------------------------------------------------

def test_the_live_fold_and_the_report_of_the_log_agree(tmp_path):
    from seagr.records.summary import SummaryFold
    bus = R.RecordBus()
    fold = SummaryFold()
    bus.subscribe("summary", fold.add_record, inline=True)
    log = InteractionLog(tmp_path / "day.jsonl", salt=b"0123456789abcdef")
    log.attach(bus)
    for rec in visit_records(5) + [R.GreetRefused(error="NACK wrong_state"), R.BoardEvent(event="fallback_used")]:
        bus.publish(rec)
    log.close()
    live = fold.summary()
    again = summarize(read_log(tmp_path / "day.jsonl"))
    assert live == again
    assert (live["visits"], live["greets_sent"], live["greets_failed"], live["fallbacks"]) == (5, 5, 1, 1)
    assert sum(live["visits_per_hour"].values()) == 5


# --- whole lines, newline repair ----------------------------------------------------------------

def test_a_killed_writers_fragment_gets_its_newline_and_report_skips_it(tmp_path):
    p = tmp_path / "log.jsonl"
    p.write_text(json.dumps({"t_ms": 0, "kind": "link", "state": "up"}) + '\n{"t_ms": 12, "kind": "ev', encoding="utf-8")
    log = InteractionLog(p, warn=None)
    log.write("event", event="zone_entered")
    log.close()
    lines = p.read_text(encoding="utf-8").split("\n")
    assert lines[1] == '{"t_ms": 12, "kind": "ev' and json.loads(lines[2])["event"] == "zone_entered" and lines[3] == ""
    reader = LogReader(p)
    assert [r["kind"] for r in reader] == ["link", "event"] and reader.bad == 1
    assert reader.problems == [f"{p}:2: not JSON (Unterminated string starting at: column 22)"]


def test_a_line_of_tens_of_megabytes_is_skipped_without_reading_it_whole(tmp_path):
    import tracemalloc
    p = tmp_path / "log.jsonl"
    with open(p, "wb") as f:
        f.write(b'{"t_ms": 0, "kind": "link", "state": "up"}\n')
        f.write(b"x" * 40_000_000 + b"\n")
        f.write(b'{"t_ms": 5, "kind": "event", "event": "zone_entered"}\n')
    reader = LogReader(p)
    tracemalloc.start()
    try:
        kinds = [r["kind"] for r in reader]
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert kinds == ["link", "event"] and reader.problems == [f"{p}:2: line of 40000001 bytes skipped (not a log record)"]
    assert peak < 8_000_000, f"{peak} bytes held at once: the long line was read whole"


# --- a full disk, a removed log, an unwritable log ----------------------------------------------

@pytest.fixture
def tiny_disk(tmp_path):
    """A 64 KiB tmpfs, filled up: (its folder, the filler file). Skipped where it cannot be mounted."""
    disk = tmp_path / "disk"
    disk.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(disk)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
    filler = disk / "filler"
    try:
        fd = os.open(filler, os.O_WRONLY | os.O_CREAT, 0o600)
        try:
            while os.write(fd, b"x" * 4096):
                pass
        except OSError:
            pass
        os.close(fd)
        yield disk, filler
    finally:
        subprocess.run(["umount", "-l", str(disk)], capture_output=True)


def test_a_full_disk_buffers_warns_once_a_minute_and_writes_when_space_returns(tiny_disk):
    disk, filler = tiny_disk
    clock = FakeClock()
    warnings: list[str] = []
    log = InteractionLog(disk / "log.jsonl", salt=b"0123456789abcdef", warn=warnings.append, clock=clock)
    for i in range(40):
        log.write("status", gate="idle", distance_mm=i)
        clock.now += 0.5  # 20 s of records
    assert len(warnings) == 1 and "No space left on device" in warnings[0] and "greeting goes on" in warnings[0]
    f = log.files[0]
    assert f.failing and len(f.pending) == 40 and f.dropped == 0
    clock.now += 60.0
    log.write("status", gate="idle", distance_mm=99)
    assert len(warnings) == 2, "at most one warning a minute"
    filler.unlink()
    clock.now += 2.0
    log.write("status", gate="idle", distance_mm=100)
    assert f.failing is None and not f.pending
    assert any("writing again" in w for w in warnings)
    log.close()
    records = read_log(disk / "log.jsonl")
    assert [r["distance_mm"] for r in records if r["kind"] == "status"] == [*range(40), 99, 100]
    notice = next(r for r in records if r["kind"] == "notice")
    assert "No space left on device" in notice["message"] and "0 record(s) dropped" in notice["message"]


def test_a_full_disk_longer_than_the_buffer_drops_the_oldest_and_counts_them(tiny_disk):
    disk, filler = tiny_disk
    clock = FakeClock()
    log = InteractionLog(disk / "log.jsonl", warn=None, buffer_lines=10, clock=clock)
    for i in range(25):
        log.write("status", distance_mm=i)
        clock.now += 0.1
    assert log.dropped == 15 and log.trouble()
    filler.unlink()
    clock.now += 2.0
    log.close()
    records = read_log(disk / "log.jsonl")
    assert [r["distance_mm"] for r in records if r["kind"] == "status"] == list(range(15, 25))
    assert "15 record(s) dropped" in next(r for r in records if r["kind"] == "notice")["message"]


def test_greeting_goes_on_with_the_log_on_a_full_disk(tiny_disk):

    from fwpeer import FirmwarePeer
    from orchestration import greet_once

    from seagr.session.orchestrator import Orchestrator
    from seagr.session.settings import Settings
    disk, _ = tiny_disk
    peer = FirmwarePeer()
    log = InteractionLog(disk / "log.jsonl", warn=None)
    try:
        d = greet_once(peer.path, lambda link: Orchestrator(link, None, None, Catalogue.default(), None, log, Settings(),
                                                            echo=None))
    finally:
        peer.unplug()
    assert d.outcome == "greeted" and len(peer.greets_run) == 1
    assert log.files[0].failing and log.files[0].pending
    assert {r["kind"] for r in log.records} >= {"badge", "consent", "emotion", "decision", "greet"}


def test_a_removed_log_is_created_again(tmp_path):
    clock = FakeClock()
    p = tmp_path / "log.jsonl"
    log = InteractionLog(p, warn=None, clock=clock)
    log.write("link", state="up")
    p.unlink()
    clock.now += 2.0
    log.write("link", state="down")
    log.close()
    assert [r["state"] for r in read_log(p)] == ["down"]


def test_an_unwritable_log_waits_until_it_can_be_written(tmp_path):
    clock = FakeClock()
    blocker = tmp_path / "logs"
    blocker.write_text("a file where the log folder should be", encoding="utf-8")
    warnings: list[str] = []
    log = InteractionLog(blocker / "log.jsonl", warn=warnings.append, clock=clock)
    log.write("link", state="up")
    assert len(warnings) == 1 and "Not a directory" in warnings[0]
    blocker.unlink()
    blocker.mkdir()
    clock.now += 2.0
    log.write("link", state="down")
    log.close()
    assert [r["state"] for r in read_log(blocker / "log.jsonl") if r["kind"] == "link"] == ["up", "down"]


def test_log_dir_rotates_daily_by_the_records_wall_clock(tmp_path):
    walls = iter(["2026-12-15T23:59:58.000+01:00", "2026-12-15T23:59:59.500+01:00", "2026-12-16T00:00:01.000+01:00"])
    bus = R.RecordBus(wall=lambda: next(walls))
    log = InteractionLog(tmp_path / "today.jsonl", log_dir=tmp_path / "days", warn=None)
    log.attach(bus)
    for _ in range(3):
        bus.publish(R.StatusSample(gate="idle"))
    log.close()
    assert len(read_log(tmp_path / "days" / "seagr-2026-12-15.jsonl")) == 2
    assert len(read_log(tmp_path / "days" / "seagr-2026-12-16.jsonl")) == 1
    assert len(read_log(tmp_path / "today.jsonl")) == 3


# --- the salt -----------------------------------------------------------------------------------

def test_salt_is_created_0600_stripped_refused_when_readable_and_stable_across_restarts(tmp_path):
    p = tmp_path / "seagr.salt"
    first = load_salt(p)
    assert os.stat(p).st_mode & 0o777 == 0o600
    assert badge_hash("B-1", load_salt(p)) == badge_hash("B-1", first), "same hash after a restart"
    p.write_bytes(first + b"\n  \n")
    assert load_salt(p) == first, "an editor's trailing newline does not change every hash"
    p.chmod(0o644)
    with pytest.raises(LogError, match=r"may be read by others \(mode 0644\); chmod 600"):
        load_salt(p)
    with pytest.raises(LogError, match="must be a regular file, not a directory"):
        load_salt(tmp_path)
    with pytest.raises(LogError, match="cannot use as a salt file: Not a directory"):
        load_salt(tmp_path / "seagr.salt" / "under-a-file")


def test_the_orchestrator_reports_a_failing_subscriber_and_greets_on(tmp_path):
    import time

    from fwpeer import FirmwarePeer
    from orchestration import run_orchestrator

    from seagr.session.orchestrator import Orchestrator
    from seagr.session.settings import Settings
    peer = FirmwarePeer()
    log = InteractionLog(None, warn=None)
    said: list[str] = []

    def make(link):
        """An orchestrator with a subscriber that fails on every record."""
        orch = Orchestrator(link, None, None, Catalogue.default(), None, log, Settings(), echo=said.append)
        orch.bus.subscribe("console", lambda rec: 1 / 0)
        return orch

    async def greet_and_check(link, orch):
        """One visitor, then the subscribers' health looked at."""
        d = await orch.greet_visitor(time.monotonic() * 1000.0)
        assert orch.bus.flush(10.0)  # the failing subscriber's thread has seen (and failed on) every record
        orch._check_subscribers(force=True)
        assert orch.bus.flush(10.0)
        return d
    try:
        _, d = run_orchestrator(peer.path, make, after=greet_and_check)
    finally:
        peer.unplug()
    assert d.outcome == "greeted"
    notice = next(r for r in log.records if r["kind"] == "notice")
    assert "subscriber console is behind or failing" in notice["message"] and "ZeroDivisionError" in notice["message"]
    assert any("subscriber console" in line for line in said), "the terminal shows it too"


def test_run_greets_with_its_log_on_a_full_disk_and_writes_it_when_space_returns(tiny_disk, tmp_path):
    """The real seagr-host run against the firmware simulator, its log on a full tmpfs: the visitor is greeted,
    one warning is printed (a notice record, so the console and the venue see it too), and the records held in
    memory are written once the filler file is removed."""
    import sys
    import time
    from pathlib import Path

    import cv2

    from seagr.sim.scene import short_scene
    from seagr.sim.simulator import Simulator, exists
    if not exists("native"):
        pytest.skip("build/native/seagr-fwsim is not built (make sim)")
    disk, filler = tiny_disk
    scene = short_scene()
    scenario, registry = scene.write(tmp_path / "scene")
    frames = tmp_path / "frames"
    frames.mkdir()
    for i in range(0, int(scene.end_ms), 200):
        cv2.imwrite(str(frames / f"f{i:06d}.jpg"), scene.render(i))
    host = Path(sys.executable).parent / "seagr-host"
    log = disk / "run.jsonl"
    with Simulator("native", scenario=scenario) as sim:
        proc = subprocess.Popen([str(host), "run", "--port", sim.pty, "--video", str(frames), "--video-fps", "5",
                                 "--attendees", str(registry), "--log", str(log), "--log-salt", str(tmp_path / "salt"),
                                 "--no-voice", "--minutes", "0.3"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                text=True)
        lines: list[str] = []
        reader = threading.Thread(target=lambda: lines.extend(iter(proc.stdout.readline, "")), daemon=True)
        reader.start()
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and not (any("log: cannot write" in x for x in lines)
                                                    and any("visitor left" in x for x in lines)):
            time.sleep(0.1)
        filler.unlink()  # space returns after the visit; the run goes on until --minutes
        proc.wait(timeout=60)
        reader.join(10)
        out = "".join(lines)
    assert proc.returncode == 0, out
    assert "1 visit(s), 1 greeted" in out, out
    assert out.count("log: cannot write") == 1 and "No space left on device" in out
    records = read_log(log)
    kinds = [r["kind"] for r in records]
    assert "decision" in kinds and "greet" in kinds and "notice" in kinds, kinds
    assert next(r for r in records if r["kind"] == "greet")["sent"] is True
    said = [r for r in records if r["kind"] == "notice" and r["source"] == "log"]
    assert any(r["message"].startswith("cannot write") and "No space left on device" in r["message"] for r in said), said
    assert sum(r["message"].startswith("writing again") for r in said) == 1, said
    assert not any(r["message"].startswith("log writable again") for r in said), "the recovery said once, not twice"


def test_log_trouble_is_a_notice_record_from_open_to_close(tmp_path):
    """While a session runs the log's warnings are notice records (the terminal, the log, the console and the
    venue get them), handed to the session's loop; after close() the log's own warn target says them again."""
    from seagr.board.link import Link
    from seagr.session.inputs import Inputs
    from seagr.session.session import Session
    from seagr.session.settings import Settings
    from seagr.sim.simulator import Simulator, exists
    if not exists("native"):
        pytest.skip("build/native/seagr-fwsim is not built (make sim)")
    said: list[str] = []
    warned: list[str] = []
    log = InteractionLog(tmp_path / "run.jsonl", warn=warned.append)
    inputs = Inputs(registry=None, catalogue=Catalogue.default(), settings=Settings(status_poll_ms=100))
    with Simulator("native") as sim:
        session = Session("test", Link(sim.pty), inputs, log, keys=False, control=False, echo=said.append)
        session.start()
        log.files[0].warn("log: cannot write /full/run.jsonl: No space left on device")  # as the log's thread says it
        session.close()
        assert not warned, "handed in as a record, not given to the log's own warn target"
    log.close()
    assert said.count("log: cannot write /full/run.jsonl: No space left on device") == 1, said
    notices = [r for r in read_log(tmp_path / "run.jsonl") if r["kind"] == "notice"]
    assert [(r["source"], r["message"]) for r in notices] == [("log", "cannot write /full/run.jsonl: No space left on device")]
    log.files[0].warn("log: after the session")
    assert warned == ["log: after the session"], "the log's own warn target again after close()"
