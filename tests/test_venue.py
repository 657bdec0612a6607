"""The venue over a real Mosquitto (password file, self-signed TLS): three seagr-fwsim robots, returning visitors, venue STOP/RESUME, nothing lost across broker kills and a host restart."""
from __future__ import annotations

import json
import signal
import stat
import subprocess
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import mosquitto
import pytest
from orchestration import run_orchestrator

from seagr import _protocol as P
from seagr import records as R
from seagr.board.link import Link
from seagr.greeting.culture import Catalogue, CatalogueError
from seagr.records.log import InteractionLog
from seagr.session.inputs import Inputs
from seagr.session.session import Session
from seagr.session.settings import Settings
from seagr.sim.simulator import Simulator, exists
from seagr.venue.bridge import VenueBridge
from seagr.venue.consumers import RecordStream, VenueWatcher, venue_command, venue_view
from seagr.venue.greeted import today
from seagr.venue.options import VenueConfig, VenueError, config_from_args, parse_url
from seagr.venue.wire import make_client, marker_key, marker_mac, venue_hash

pytestmark = pytest.mark.skipif(mosquitto.available() is not None, reason=str(mosquitto.available()))
needs_fwsim = pytest.mark.skipif(not exists("native"), reason="build/native/seagr-fwsim is not built (make sim)")
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture()
def broker(tmp_path):
    """A real mosquitto with a password file and a TLS listener (self-signed certificate)."""
    b = mosquitto.Broker(tmp_path / "broker")
    yield b
    b.close()


def venue_args(broker, tmp_path: Path, robot: str | None = None, tls: bool = True, **over) -> SimpleNamespace:
    """Parsed options as run / stop / venue would have them."""
    args = dict(mqtt=broker.tls_url if tls else broker.url, venue="hall-1", mqtt_user=mosquitto.USER,
                mqtt_password_file=str(broker.password_file), mqtt_ca=str(broker.ca) if tls else None,
                robot_id=robot, venue_salt=str(tmp_path / "venue.salt") if robot else None,
                venue_queue=str(tmp_path / f"queue-{robot}.sqlite") if robot else None)
    args.update(over)
    return SimpleNamespace(**args)


def bridge_for(broker, tmp_path: Path, robot: str, lines: list[str] | None = None) -> VenueBridge:
    """A robot's bridge on the TLS listener with the venue's salt and its own durable queue."""
    cfg = config_from_args(venue_args(broker, tmp_path, robot), robot=True)
    return VenueBridge(cfg, echo=(lines.append if lines is not None else (lambda s: None)))


def bridge_and_consumer(broker, tmp_path: Path, robot: str, lines: list[str]) -> tuple:
    """A robot's bridge and the venue's consumer, both connected: (bridge, stream, the records it receives)."""
    bridge = bridge_for(broker, tmp_path, robot, lines)
    wait_for(lambda: bridge.connected, what="connected")
    seen: list[dict] = []
    stream = RecordStream(config_from_args(venue_args(broker, tmp_path)), seen.append)
    wait_for(stream.client.is_connected, what="the consumer connected")
    return bridge, stream, seen


def wait_for(predicate, timeout_s: float = 10.0, what: str = "") -> None:
    """Poll until predicate() holds."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.02)


class Collector:
    """The venue's consumer (RecordStream, a persistent session): ids in the order they came, duplicates dropped by id."""

    def __init__(self, cfg: VenueConfig) -> None:
        self.ids: list[str] = []
        self.replayed: set[str] = set()
        self.lock = threading.Lock()
        self.stream = RecordStream(cfg, self._record, client_id="collector")

    def _record(self, body: dict) -> None:
        with self.lock:
            self.ids.append(body["id"])
            if body.get("replay"):
                self.replayed.add(body["id"])

    def unique(self) -> list[str]:
        """Ids as kept (RecordStream drops duplicates)."""
        with self.lock:
            return list(self.ids)

    def close(self) -> None:
        self.stream.close()


def test_options_are_checked_without_tracebacks(tmp_path, broker):
    for url, why in [("http://h:1", "expected mqtt://"), ("mqtt://", "no host"), ("mqtt://u:p@h:1", "--mqtt-user"),
                     ("mqtt://h:99999", "out of range"), ("mqtt://h:1/x", "nothing may follow")]:
        with pytest.raises(VenueError, match=why):
            parse_url(url)
    assert parse_url("mqtts://broker.example") == (True, "broker.example", 8883)
    assert config_from_args(SimpleNamespace(mqtt=None, venue=None, robot_id=None)) is None  # a robot alone
    with pytest.raises(VenueError, match="--venue 'a/b'"):
        config_from_args(venue_args(broker, tmp_path, "r1", venue="a/b"), robot=True)
    with pytest.raises(VenueError, match="--robot-id '#'"):
        config_from_args(venue_args(broker, tmp_path, "#"), robot=True)
    for far in ("mqtt://192.0.2.7:1883", "mqtt://broker.example"):
        with pytest.raises(VenueError, match="--mqtt-user over mqtt://.*in clear; use mqtts://"):
            config_from_args(venue_args(broker, tmp_path, "r1", mqtt=far, mqtt_ca=None), robot=True)
    for near in ("mqtt://127.0.0.1:1883", "mqtt://localhost", "mqtt://[::1]:1883", "mqtts://192.0.2.7"):
        assert config_from_args(venue_args(broker, tmp_path, "r1", mqtt=near, mqtt_ca=None), robot=True).user
    out = subprocess.run([str(ROOT / ".venv/bin/seagr-host"), "venue", "--mqtt", "mqtt://192.0.2.7", "--venue", "hall-1",
                          "--mqtt-user", mosquitto.USER, "--mqtt-password-file", str(broker.password_file)],
                         capture_output=True, text=True, timeout=30)
    assert out.returncode == 2 and "in clear" in out.stderr and "Traceback" not in out.stderr, out.stderr
    broker.password_file.chmod(0o644)
    with pytest.raises(VenueError, match="may be read by others"):
        config_from_args(venue_args(broker, tmp_path, "r1"), robot=True)
    broker.password_file.chmod(0o600)
    bad_ca, not_db = tmp_path / "bad-ca.pem", tmp_path / "not-a-db.sqlite"
    bad_ca.write_text("not a certificate\n")
    not_db.write_text("not a database\n")
    with pytest.raises(VenueError, match="--mqtt-ca .*bad-ca.pem"):
        VenueBridge(config_from_args(venue_args(broker, tmp_path, "r1", mqtt_ca=str(bad_ca)), robot=True))
    with pytest.raises(VenueError, match="--venue-queue .*not a database"):
        VenueBridge(config_from_args(venue_args(broker, tmp_path, "r1", venue_queue=str(not_db)), robot=True))
    with pytest.raises(VenueError, match="--venue-salt .*not a directory"):
        config_from_args(venue_args(broker, tmp_path, "r1", venue_salt=str(tmp_path)), robot=True)
    out = subprocess.run([str(ROOT / ".venv/bin/seagr-host"), "stop", "--venue", "hall-1"], capture_output=True, text=True)
    assert out.returncode == 2 and "--venue needs --mqtt" in out.stderr and "Traceback" not in out.stderr
    out = subprocess.run([str(ROOT / ".venv/bin/seagr-host"), "venue", "--mqtt", broker.url, "--venue", "hall-1",
                          "--mqtt-user", mosquitto.USER, "--mqtt-password-file", str(tmp_path / "nope")],
                         capture_output=True, text=True)
    assert out.returncode == 2 and "--mqtt-password-file" in out.stderr and "Traceback" not in out.stderr


def test_no_broker_greeting_goes_on_and_records_wait_on_disk(tmp_path, broker):
    lines: list[str] = []
    args = venue_args(broker, tmp_path, "lonely", tls=False, mqtt=f"mqtt://127.0.0.1:{mosquitto.free_port()}")
    bridge = VenueBridge(config_from_args(args, robot=True), echo=lines.append)
    t0 = time.monotonic()
    bridge.on_record(R.RecordBus().publish(R.GreetSent(gesture="nod")))
    assert time.monotonic() - t0 < 0.1, "a record is queued at once, broker or not"
    wait_for(lambda: any("cannot connect to the broker" in line for line in lines), 10.0, "the broker problem said")
    bridge.close(timeout_s=0.2)
    assert any("1 record(s) wait in" in line for line in lines)
    again = VenueBridge(config_from_args(args, robot=True), echo=lines.append)
    assert again.waiting() == 1 and "1 record(s) from an earlier run wait" in lines[-1]
    again.close(timeout_s=0.2)


def test_a_failing_queue_database_keeps_records_in_memory_in_order(tmp_path, broker):
    from seagr.venue.outbox import Outbox
    lines: list[str] = []
    bridge, stream, seen = bridge_and_consumer(broker, tmp_path, "flaky", lines)
    bridge.on_record(R.RecordBus().publish(R.VisitStarted(visit=1)))
    wait_for(lambda: bridge.waiting() == 0, 5.0, "the first record acknowledged")
    path = bridge.outbox.path
    bridge.outbox.db.close()  # the database goes away under the bridge (as on a failing disk)
    for n in (2, 3, 4):
        bridge.on_record(R.RecordBus().publish(R.VisitStarted(visit=n)))
    assert any("records wait in memory" in line for line in lines) and len(bridge._memory) == 3
    bridge.outbox = Outbox(path)  # it works again
    bridge.wake()
    wait_for(lambda: sorted(r["visit"] for r in seen if r["kind"] == "visit") == [1, 2, 3, 4], 10.0, "every visit")
    assert [r["seq"] for r in seen] == [1, 2, 3, 4]
    stream.close()
    bridge.close()


def test_a_bug_in_the_bridge_thread_is_said_and_sending_goes_on(tmp_path, broker):
    from seagr.venue.outbox import Outbox

    class Buggy(Outbox):
        """The real durable queue, whose reading fails once as a bug would (not a database error)."""
        failed = False

        def after(self, seq: int, limit: int):
            """Fail the first time."""
            if not Buggy.failed:
                Buggy.failed = True
                raise KeyError("a bug in the bridge")
            return super().after(seq, limit)
    lines: list[str] = []
    bridge, stream, seen = bridge_and_consumer(broker, tmp_path, "buggy", lines)
    path = bridge.outbox.path
    bridge.outbox.close()
    bridge.outbox = Buggy(path)
    try:
        bridge.on_record(R.RecordBus().publish(R.VisitStarted(visit=1)))
        wait_for(lambda: any("failed: KeyError" in line for line in lines), 5.0, "the bug said")
        bridge.on_record(R.RecordBus().publish(R.VisitStarted(visit=2)))
        wait_for(lambda: sorted(r["visit"] for r in seen if r["kind"] == "visit") == [1, 2], 10.0, "both visits")
        assert bridge._thread.is_alive()
    finally:
        stream.close()
        bridge.close()


def test_login_and_tls_are_required_and_checked(tmp_path, broker):
    bad = tmp_path / "bad.txt"
    bad.write_text("wrong\n")
    bad.chmod(0o600)
    with pytest.raises(VenueError, match="refused the connection"):
        VenueWatcher(config_from_args(venue_args(broker, tmp_path, mqtt_password_file=str(bad))))
    with pytest.raises(VenueError, match="refused the connection"):
        VenueWatcher(config_from_args(venue_args(broker, tmp_path, tls=False, mqtt_user=None, mqtt_password_file=None)))
    with pytest.raises(VenueError, match="certificate verify failed"):  # the system's CAs do not know the test's
        VenueWatcher(config_from_args(venue_args(broker, tmp_path, mqtt_ca=None)))
    watcher = VenueWatcher(config_from_args(venue_args(broker, tmp_path)))
    watcher.close()


def test_returning_visitors_across_robots_and_restarts(tmp_path, broker):
    a = bridge_for(broker, tmp_path, "entrance")
    wait_for(lambda: a.connected, what="entrance connected")
    assert a.returning("SEAGR-0001", "loghash1") is None  # first greeting of the day
    a.on_record(R.RecordBus().publish(R.DecisionMade(badge="loghash1", culture="japan")))
    assert a.greeted_by("SEAGR-0001") is None, "a decision marks nobody: the board's ACK of the GREET does"
    a.on_record(R.RecordBus().publish(R.GreetSent(badge="loghash1")))
    assert a.greeted_by("SEAGR-0001") == "entrance"
    b = bridge_for(broker, tmp_path, "booth")  # starts later: the retained marker tells it
    wait_for(lambda: b.connected, what="booth connected")
    wait_for(lambda: b.greeted_by("SEAGR-0001") == "entrance", 5.0, "the booth to know the entrance's visitor")
    assert b.returning("SEAGR-0001") == "entrance"
    assert b.returning("SEAGR-0002", "lh2") is None
    b.on_record(R.RecordBus().publish(R.GreetSent(badge="lh2")))
    a.close()
    broker.restart(signal.SIGTERM)
    a = bridge_for(broker, tmp_path, "entrance")  # restarted, and the broker too
    wait_for(lambda: a.greeted_by("SEAGR-0002") == "booth", 10.0, "the restarted entrance to know the booth's visitor")
    assert a.returning("SEAGR-0001") == "entrance"
    text = (tmp_path / "broker" / "data").glob("*")
    assert all(b"SEAGR-000" not in p.read_bytes() for p in text if p.is_file()), "no raw badge id reaches the broker"
    salt = (tmp_path / "venue.salt").read_bytes().strip()
    assert venue_hash(salt, today(), "SEAGR-0001") != venue_hash(b"another salt 0123456789abcdef", today(), "SEAGR-0001")
    a.close()
    b.close()


def test_welcome_back_phrase_in_the_visitors_language():
    cat = Catalogue.default()
    for country, language, phrase in [("DE", "de", "Willkommen zurück"), ("JP", "ja", "おかえりなさい"),
                                      ("JP", "en", "Welcome back"), ("FR", "fr", "Bon retour")]:
        attendee = SimpleNamespace(nationality=country, greeting_preference=None, preferred_language=language)
        first = cat.select(attendee, "en")
        again = cat.welcome_back(first, "entrance")
        assert again.phrase == phrase and again.culture == first.culture and again.gesture == first.gesture
        assert "returning: greeted today by robot entrance" in again.reason


def test_a_venue_file_sets_the_welcome_back_phrases_and_bad_ones_are_named(tmp_path):
    venue = tmp_path / "venue.toml"
    venue.write_text('[welcome_back]\nde = "Schön, dass Sie wieder da sind"\n', encoding="utf-8")
    cat = Catalogue.default().extend(venue)
    for country, language, phrase in [("DE", "de", "Schön, dass Sie wieder da sind"), ("FR", "fr", "Bon retour")]:
        attendee = SimpleNamespace(nationality=country, greeting_preference=None, preferred_language=language)
        assert cat.welcome_back(cat.select(attendee, "en"), "entrance").phrase == phrase
    assert Catalogue.default().welcome["de"] == "Willkommen zurück", "the catalogue itself is unchanged"
    bad = tmp_path / "bad.toml"
    bad.write_text('[welcome_back]\nde = "Hallo\\u0007"\nxx_1 = ""\n', encoding="utf-8")
    with pytest.raises(CatalogueError) as err:
        Catalogue.default().extend(bad)
    assert f"{bad}:2: welcome_back.de: control character" in str(err.value)
    assert f"{bad}:3: welcome_back.xx_1: must be a non-empty string" in str(err.value)


def session_for(sim: Simulator, bridge: VenueBridge | None, name: str) -> Session:
    """A real greeting session on a simulator's pty (no camera: every visitor gets the neutral greeting)."""
    inputs = Inputs(registry=None, catalogue=Catalogue.default(), settings=Settings(status_poll_ms=100))
    return Session(name, Link(sim.pty), inputs, InteractionLog(None), keys=False, control=False, echo=lambda s: None,
                   venue=bridge)


def synthetic_visit(session: Session, n: int) -> None:
    """One visit's records as the orchestrator publishes them (for the bulk of the day), on the session's loop."""
    def publish() -> None:
        """The visit's records, in order."""
        for rec in (R.BoardEvent(event="zone_entered", gate="engaged", distance_mm=1400),
                    R.VisitStarted(visit=n, distance_mm=1400),
                    R.DecisionMade(culture="neutral", gesture="nod", phrase="Hello, and welcome", alpha=0.85, beta=0.85),
                    R.GreetSent(greet_ms=12.0, rtt_ms=1.5, gesture="nod"),
                    R.BoardEvent(event="zone_left", gate="idle", distance_mm=3000)):
            session.bus.publish(rec)
    session.call(publish)


@needs_fwsim
def test_three_robots_a_day_broker_killed_twice_nothing_lost(tmp_path, broker):
    """Three seagr-fwsim sessions greet real visitors; 200 more visits each go through their buses while the broker is killed twice and one host restarts."""
    scenario = tmp_path / "visits.txt"
    lines = ["0 distance 3000"]
    for i in range(3):
        t = 500 + i * 4000
        lines += [f"{t} walk 1400 400", f"{t + 2000} walk 3200 300"]
    scenario.write_text("\n".join(lines) + "\n")
    robots = ["r1", "r2", "r3"]
    said: dict[str, list[str]] = {r: [] for r in robots}
    collector = Collector(config_from_args(venue_args(broker, tmp_path)))
    sims = {r: Simulator("native", scenario=scenario, speed=2.0) for r in robots}
    bridges = {r: bridge_for(broker, tmp_path, r, said[r]) for r in robots}
    sessions = {r: session_for(sims[r], bridges[r], r) for r in robots}
    try:
        for r in robots:
            sessions[r].start()  # r4 joins later
        wait_for(lambda: all(b.connected for b in bridges.values()), what="three robots on the broker")
        watcher = VenueWatcher(config_from_args(venue_args(broker, tmp_path)))
        for k in range(200):
            for r in robots:
                synthetic_visit(sessions[r], k)
            if k in (60, 140):
                broker.kill()  # SIGKILL: the broker says goodbye to nobody
                if k == 140:  # r2's bridge restarts while the broker is away: its queue survives on disk
                    sessions["r2"].bus.flush(5.0)
                    sessions["r2"].bus.unsubscribe(bridges["r2"].sub)
                    bridges["r2"].close(timeout_s=0.1)
                    bridges["r2"] = bridge_for(broker, tmp_path, "r2", said["r2"])
                    bridges["r2"].attach(sessions["r2"].bus, sessions["r2"].operator, sessions["r2"].orchestrator.summary.fold)
                    sessions["r2"].venue = bridges["r2"]
            if k in (100, 180):
                broker.start()
            time.sleep(0.002)
        wait_for(lambda: all(b.connected for b in bridges.values()), 15.0, "reconnection")
        wait_for(lambda: all(sessions[r].call(sessions[r].link.status).greetings >= 3 for r in robots), 20.0,
                 "three real greetings on every simulated board")
        wait_for(lambda: all(b.waiting() == 0 for b in bridges.values()), 20.0, "the queues drained")
        # the venue stop: every robot latches STOP, measured from the command to each robot's acknowledgement
        cid, acks, missing = venue_command(config_from_args(venue_args(broker, tmp_path)), "stop", by="test")
        assert not missing and sorted(acks) == robots, f"STOP reached {sorted(acks)}, not {missing}"
        assert all(a["ok"] for a in acks.values()), acks
        stop_ms = {r: a["ms"] for r, a in acks.items()}
        assert max(stop_ms.values()) <= 200.0, f"venue STOP took {stop_ms} ms"
        for r in robots:
            assert sessions[r].call(sessions[r].link.status).flags & P.StatusFlag.LATCHED, f"{r} did not latch STOP"
        wait_for(lambda: all(v["state"] == "stopped" for v in venue_view(watcher)["robots"]), 10.0, "the view to say stopped")
        cid, acks, missing = venue_command(config_from_args(venue_args(broker, tmp_path)), "resume", by="test")
        assert sorted(acks) == robots and all(a["ok"] for a in acks.values())
        for r in robots:
            assert not sessions[r].call(sessions[r].link.status).flags & P.StatusFlag.LATCHED
        login = ["--mqtt", broker.tls_url, "--venue", "hall-1", "--mqtt-user", mosquitto.USER,
                 "--mqtt-password-file", str(broker.password_file), "--mqtt-ca", str(broker.ca)]
        host = str(ROOT / ".venv/bin/seagr-host")
        out = subprocess.run([host, "stop", *login], capture_output=True, text=True, timeout=30)
        assert out.returncode == 0 and "STOP reached 3 of 3 online robot(s)" in out.stdout, out.stdout + out.stderr
        assert all(sessions[r].call(sessions[r].link.status).flags & P.StatusFlag.LATCHED for r in robots)
        out = subprocess.run([host, "venue", *login, "--once"], capture_output=True, text=True, timeout=30)
        assert out.returncode == 0 and "3 of 3 robot(s) online" in out.stdout, out.stdout + out.stderr
        assert all(f"{r}  " in out.stdout for r in robots) and "stopped" in out.stdout
        # a robot that starts while the venue STOP stands latches it too
        sims["r4"] = Simulator("native", scenario=scenario, speed=2.0)
        said["r4"] = []
        bridges["r4"] = bridge_for(broker, tmp_path, "r4", said["r4"])
        sessions["r4"] = session_for(sims["r4"], bridges["r4"], "r4")
        sessions["r4"].start()
        robots.append("r4")
        wait_for(lambda: sessions["r4"].call(sessions["r4"].link.status).flags & P.StatusFlag.LATCHED, 10.0, "r4 to latch the standing STOP")
        wait_for(lambda: bridges["r4"].applied, 10.0, "r4's acknowledgement of the standing STOP")
        assert bridges["r4"].applied[0]["command"] == "stop"
        out = subprocess.run([host, "resume", *login], capture_output=True, text=True, timeout=30)
        assert out.returncode == 0 and "RESUME reached 4 of 4" in out.stdout, out.stdout + out.stderr
        assert not any(sessions[r].call(sessions[r].link.status).flags & P.StatusFlag.LATCHED for r in robots)
        robots.remove("r4")
        sessions["r4"].close()
        bridges["r4"].close()
        sims["r4"].stop()
        for r in robots:
            sessions[r].close()
        for r in robots:
            assert bridges[r].flush(15.0), f"{r}: {bridges[r].waiting()} record(s) still queued"
        view = venue_view(watcher)
        watcher.close()
        expected = {}
        import sqlite3
        for r in robots:
            db = sqlite3.connect(tmp_path / f"queue-{r}.sqlite")
            expected[r] = db.execute("SELECT seq FROM sqlite_sequence WHERE name = 'outbox'").fetchone()[0]
            db.close()
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and any(
                sum(i.startswith(r + ":") for i in collector.unique()) < expected[r] for r in robots):
            time.sleep(0.05)
        got = collector.unique()
        for r in robots:
            seqs = [int(i.split(":")[1]) for i in got if i.startswith(r + ":")]
            in_turn = [int(i.split(":")[1]) for i in got if i.startswith(r + ":") and i not in collector.replayed]
            assert expected[r] >= 200 * 5, f"{r}: only {expected[r]} records"
            lost = sorted(set(range(1, expected[r] + 1)) - set(seqs))
            assert not lost, f"{r}: {len(lost)} of {expected[r]} records lost: {lost[:5]} ... {lost[-5:]}"
            assert in_turn == sorted(in_turn), f"{r}: records out of order"
        assert len(got) == len(set(got)), "a duplicate was not dropped by id"
        duplicates = collector.stream.duplicates
        print(f"venue day: {sum(expected.values())} records, {duplicates} duplicate(s) dropped by id, "
              f"{len(collector.replayed)} by replay ({collector.stream.replays_asked} request(s)), venue STOP {stop_ms} ms")
        greeted = {v["robot"]: v["greetings"] for v in view["robots"]}
        assert greeted["r1"] >= 203 and greeted["r3"] >= 203 and greeted["r2"] >= 59, greeted  # r2's bridge restarted at visit 141
        per_hour = {v["robot"]: v["greetings_hour"] for v in view["robots"]}
        assert all(per_hour[r] >= 203 for r in robots), f"greetings in the last hour, across r2's restart: {per_hour}"
        assert any("lost the broker" in line for line in said["r1"])
        assert any("back on the broker" in line for line in said["r1"])
    finally:
        for r in sessions:
            sessions[r].close()
            bridges[r].close(timeout_s=0.5)
            sims[r].stop()
        collector.close()


@pytest.fixture(scope="module")
def perception():
    """The real perception stack, loaded once."""
    from seagr.session.perceiver import Perception
    return Perception("blazeface")


@needs_fwsim
def test_a_visitor_greeted_at_the_entrance_hears_welcome_back_at_the_booth(tmp_path, broker, perception):
    """The real greeting path twice: the same badge walks up to two seagr-fwsim robots; the second says welcome back."""
    from seagr.greeting.registry import Registry
    from seagr.session.camera import LatestImage
    from seagr.session.orchestrator import Orchestrator
    from seagr.sim.scene import Scene, Visitor, Walk
    visitor = Visitor("v", "astronaut", "SEAGR-0042", "Germany", "de", "", True, "Hanna Secretname")
    scene = Scene([visitor], [Walk(200, 1200, 3000, 1400, 0), Walk(1200, 3700, 1400, 1400, 0),
                              Walk(3700, 4200, 1400, 3800, 0)], end_ms=6500)
    scenario, reg = scene.write(tmp_path)
    registry = Registry.load(reg)
    seen: list[dict] = []
    stream = RecordStream(config_from_args(venue_args(broker, tmp_path)), seen.append)
    decisions = {}
    for robot in ("entrance", "booth"):
        bridge = bridge_for(broker, tmp_path, robot)
        wait_for(lambda: bridge.connected, what=f"{robot} on the broker")
        log = InteractionLog(tmp_path / f"{robot}.jsonl")
        bus = R.RecordBus()
        bridge.attach(bus)
        with Simulator("native", scenario=scenario) as sim:
            holder = {}

            def make(link):
                """The robot's orchestrator, its camera showing the scene at the firmware's time."""
                holder["frames"] = LatestImage(scene.camera(link.firmware_ms))
                return Orchestrator(link, holder["frames"], registry, Catalogue.default(), perception, log, Settings(),
                                    echo=lambda s: None, bus=bus, venue=bridge)
            async def dwell(link, orch):
                """The visitor stands close a while before zone entered: the first robot's tracker (the first use of
                the models) followed their face only ~350 ms and read the badge at ~500 ms, near the 600 ms badge window."""
                await link.config_set(P.ConfigKey.DWELL_MS, 0, 1500)
            orch, _ = run_orchestrator(sim.pty, make, before=dwell, until_left=1, idle_after_s=0.3)
            summary = orch.summary
        frames = holder["frames"]
        frames.stop()
        bus.close()
        log.close()
        assert bridge.flush(5.0)
        bridge.close()
        (decisions[robot],) = summary.decisions
        assert summary.greeted == 1
    first, again = decisions["entrance"], decisions["booth"]
    assert first.selection.phrase == "Guten Tag" and first.selection.gesture_name == "handshake"
    assert again.selection.phrase == "Willkommen zurück" and again.selection.gesture_name == "handshake"
    assert again.affect == first.affect, "the same gesture, scaled as usual"
    assert "greeted today by robot entrance" in again.selection.reason
    wait_for(lambda: sum(r["kind"] in ("decision", "greet") for r in seen) == 4, 5.0, "both decisions and GREETs on the broker")
    published = [r for r in seen if r["kind"] in ("decision", "greet")]
    salt = (tmp_path / "venue.salt").read_bytes().strip()
    assert {r["badge"] for r in published} == {venue_hash(salt, today(), "SEAGR-0042")}, "the venue's hash, the same on both"
    text = json.dumps(seen)
    assert "SEAGR-0042" not in text and "Secretname" not in text and first.badge_hash not in text
    stream.close()


@needs_fwsim
@pytest.mark.parametrize("failure", ["nacked", "lost with the link"])
def test_a_greet_the_board_never_acknowledged_marks_nobody_greeted(tmp_path, broker, perception, failure):
    """The real greeting path on seagr-fwsim: the visitor is decided (and the decision published), then the board
    NACKs the GREET (STOP latched between decision and GREET: reason stopped) or the GREET is lost with the link
    (the simulator killed before it could answer). Nobody is marked greeted: a robot already on the venue gets the
    entrance's later marker of another visitor, but none for this one, and would not say welcome back."""
    from seagr.greeting.registry import Registry
    from seagr.session.camera import LatestImage
    from seagr.session.orchestrator import Orchestrator
    from seagr.sim.scene import Scene, Visitor, Walk
    visitor = Visitor("v", "astronaut", "SEAGR-0042", "Germany", "de", "", True, "Hanna Secretname")
    scene = Scene([visitor], [Walk(200, 1200, 3000, 1400, 0), Walk(1200, 6000, 1400, 1400, 0)], end_ms=6500)
    scenario, reg = scene.write(tmp_path)
    seen: list[dict] = []
    stream = RecordStream(config_from_args(venue_args(broker, tmp_path)), seen.append)
    booth = bridge_for(broker, tmp_path, "booth")  # on the venue before: it gets the entrance's markers live, in order
    entrance = bridge_for(broker, tmp_path, "entrance")
    wait_for(lambda: booth.connected and entrance.connected and stream.client.is_connected(), what="both on the broker")
    bus = R.RecordBus()
    entrance.attach(bus)
    refused = threading.Event()
    log = InteractionLog(tmp_path / "entrance.jsonl")
    bus.subscribe("the test", lambda record: refused.set() if isinstance(record, R.GreetRefused) else None, inline=True)
    try:
        with Simulator("native", scenario=scenario) as sim:
            class FailingGreet(Link):
                """The real link, with the board failing the GREET after the decision was published."""

                async def greet(self, *args, **kwargs):
                    """STOP latched first (the board NACKs the GREET: stopped), or the board gone (the GREET is lost)."""
                    if failure == "nacked":
                        await self.command(P.Stop())
                    else:
                        sim.proc.kill()
                        sim.proc.wait(5)
                    return await super().greet(*args, **kwargs)
            holder = {}

            def make(link):
                """The entrance's orchestrator, its camera showing the scene at the firmware's time."""
                holder["frames"] = LatestImage(scene.camera(link.firmware_ms))
                return Orchestrator(link, holder["frames"], Registry.load(reg), Catalogue.default(), perception, log,
                                    Settings(), echo=lambda s: None, bus=bus, venue=entrance)

            async def dwell(link, orch):
                """The visitor stands close a while: their badge is read first."""
                await link.config_set(P.ConfigKey.DWELL_MS, 0, 1500)
            orch, _ = run_orchestrator(sim.pty, make, link_class=FailingGreet, before=dwell,
                                       until=lambda orch: refused.is_set(), keep_bus=True)  # until the GREET is refused
            summary = orch.summary
        holder["frames"].stop()
        (decision,) = summary.decisions
        assert decision.badge_hash is not None, "the visitor's badge was read: the venue was asked about it"
        assert decision.outcome == ("nacked: stopped" if failure == "nacked" else "link_down"), decision.outcome
        assert summary.greeted == 0
        wait_for(lambda: any(r["kind"] == "greet" and r["sent"] is False for r in seen), 10.0,
                 "the refusal on the venue's records topic")
        salt = (tmp_path / "venue.salt").read_bytes().strip()
        (published,) = [r for r in seen if r["kind"] == "decision"]
        assert published["badge"] == venue_hash(salt, today(), "SEAGR-0042"), "the decision itself is told to the venue"
        assert entrance.greeted_by("SEAGR-0042") is None, "the entrance does not count the visitor greeted either"
        assert entrance.returning("SEAGR-0099", "lh99") is None  # then someone else is greeted there for real
        bus.publish(R.GreetSent(badge="lh99", gesture="nod"))
        wait_for(lambda: booth.greeted_by("SEAGR-0099") == "entrance", 10.0, "the later visitor's marker at the booth")
        assert booth.greeted_by("SEAGR-0042") is None and booth.returning("SEAGR-0042") is None, \
            f"GREET {failure}: the booth must not say welcome back"
        late = bridge_for(broker, tmp_path, "late")  # and a robot starting now reads the same from the retained markers
        wait_for(lambda: late.greeted_by("SEAGR-0099") == "entrance", 10.0, "the retained marker at a late robot")
        assert late.greeted_by("SEAGR-0042") is None
        late.close()
    finally:
        bus.close()
        log.close()
        stream.close()
        booth.close()
        entrance.close()


def robot_status(watcher: VenueWatcher, robot: str) -> dict | None:
    """One robot's row of the venue view."""
    return next((r for r in venue_view(watcher)["robots"] if r["robot"] == robot), None)


@needs_fwsim
def test_run_with_mqtt_is_online_with_a_last_will_and_check_validates(tmp_path, broker, frames):
    from hostproc import Host, host
    login = ["--mqtt", broker.tls_url, "--venue", "hall-1", "--mqtt-user", mosquitto.USER,
             "--mqtt-password-file", str(broker.password_file), "--mqtt-ca", str(broker.ca)]
    p = host("run", "--check", "--video", frames, "--no-voice", "--log-dir", tmp_path / "logs", *login, "--robot-id", "a b")
    assert p.returncode == 1 and "--robot-id 'a b'" in p.stdout and "Traceback" not in p.stdout + p.stderr
    p = host("run", "--check", "--video", frames, "--no-voice", "--log-dir", tmp_path / "logs", *login, "--robot-id", "desk")
    assert p.returncode == 0 and "venue salt" in p.stdout and "copy it to every robot" in p.stdout, p.stdout + p.stderr
    assert not (tmp_path / "logs" / "venue.salt").exists(), "--check creates nothing"
    p = host("run", "--check", "--video", frames, "--no-voice", "--log-dir", tmp_path / "logs", "--venue", "hall-1")
    assert p.returncode == 1 and "--venue needs --mqtt" in p.stdout
    p = host("run", "--check", "--video", frames, "--no-voice", "--log-dir", tmp_path / "logs")
    assert p.returncode == 0 and "venue" not in p.stdout, "without --mqtt nothing changes"
    watcher = VenueWatcher(config_from_args(venue_args(broker, tmp_path)))
    records: list[dict] = []
    stream = RecordStream(config_from_args(venue_args(broker, tmp_path)), records.append)
    try:
        for end in ("sigint", "kill"):
            with Simulator("native", reset_on_open=False) as sim:
                run = Host("run", "--port", sim.pty, "--video", frames, "--no-voice", "--log-dir", tmp_path / "logs",
                           *login, "--robot-id", "desk")
                try:
                    run.wait_for("robot desk of venue hall-1 on mqtts://")
                    if end == "sigint":
                        assert "venue salt" in run.output() and "created: copy it to every robot" in run.output()
                    run.wait_for("run: link up")
                    wait_for(lambda: (robot_status(watcher, "desk") or {}).get("state") == "running", 10.0, "online")
                    wait_for(lambda: any(r["kind"] == "session" and r["mode"] == "run" for r in records), 10.0,
                             "the run's session record on the broker (VENUE.md lists it)")
                    records.clear()
                    if end == "sigint":
                        run.proc.send_signal(signal.SIGINT)
                        assert run.finish() == 0
                        want = "closed"
                    else:
                        run.proc.kill()  # no goodbye: the broker publishes the last will
                        run.proc.wait(10)
                        want = "lost"
                    wait_for(lambda: not robot_status(watcher, "desk")["online"], 10.0, f"offline ({want})")
                    assert robot_status(watcher, "desk")["reason"] == want
                finally:
                    run.close()
        assert stat.S_IMODE((tmp_path / "logs" / "venue.salt").stat().st_mode) == 0o600
        assert (tmp_path / "logs" / "seagr-venue-desk.sqlite").exists(), "the durable queue beside the log"
        out = run.output()
        assert "Traceback" not in out
    finally:
        stream.close()
        watcher.close()


def test_greeted_today_starts_again_at_midnight(tmp_path, broker, monkeypatch):
    import seagr.venue.greeted as V
    day = ["2026-12-14"]
    monkeypatch.setattr(V, "today", lambda: day[0])
    a = bridge_for(broker, tmp_path, "entrance")
    wait_for(lambda: a.connected, what="connected")
    assert a.returning("SEAGR-7", "lh7") is None
    a.on_record(R.RecordBus().publish(R.GreetSent(badge="lh7")))
    salt = (tmp_path / "venue.salt").read_bytes().strip()
    retained: dict[str, bytes] = {}
    watcher = make_client(config_from_args(venue_args(broker, tmp_path)), "watch-markers")
    watcher.on_connect = lambda c, u, f, r, p=None: c.subscribe("seagr/v1/hall-1/greeted/#", 1)
    watcher.on_message = lambda c, u, m: retained.__setitem__(m.topic, m.payload)
    watcher.connect("127.0.0.1", broker.tls_port)
    watcher.loop_start()
    topic = f"seagr/v1/hall-1/greeted/2026-12-14/{venue_hash(salt, '2026-12-14', 'SEAGR-7')}"
    wait_for(lambda: retained.get(topic), 5.0, "the marker on the broker")
    day[0] = "2026-12-15"
    assert a.returning("SEAGR-7", "lh7") is None, "a new day: not returning (and the day's venue hash is another)"
    a.wake()
    wait_for(lambda: retained.get(topic) == b"", 5.0, "yesterday's marker cleared")
    a.on_record(R.RecordBus().publish(R.GreetSent(badge="lh7")))  # today's greeting: a marker of the new day
    b = bridge_for(broker, tmp_path, "booth")
    wait_for(lambda: b.connected, what="booth connected")
    wait_for(lambda: b.greeted_by("SEAGR-7") == "entrance", 5.0, "today's greeting known to a robot starting later")
    watcher.loop_stop()
    watcher.disconnect()
    a.close()
    b.close()


def test_the_greeting_path_reads_no_database_when_the_day_rolls_over(tmp_path, broker, monkeypatch):
    import seagr.venue.greeted as V
    day = ["2026-12-14"]
    monkeypatch.setattr(V, "today", lambda: day[0])
    a = bridge_for(broker, tmp_path, "entrance")
    salt = (tmp_path / "venue.salt").read_bytes().strip()
    a.greeted.table.add("2026-12-15", venue_hash(salt, "2026-12-15", "SEAGR-8"), "booth", "w")  # kept before the day rolls over here
    readers: list[str] = []
    real = a.greeted.table.on
    a.greeted.table.on = lambda d: readers.append(threading.current_thread().name) or real(d)
    day[0] = "2026-12-15"
    assert a.returning("SEAGR-7", "lh7") is None, "a new day: not returning"
    a.on_record(R.RecordBus().publish(R.GreetSent(badge="lh7")))  # the board's ACK: greeted here today
    assert threading.current_thread().name not in readers, "the greeting path waited on the database"
    wait_for(lambda: a.greeted_by("SEAGR-8") == "booth", 5.0, "the day's stored markers added by the bridge's thread")
    assert readers == ["seagr-venue"], "read once, on the bridge's thread"
    assert a.greeted_by("SEAGR-7") == "entrance", "today's own greeting kept when the stored ones were added"
    a.close()


def test_the_console_shows_the_venue_when_run_has_both(tmp_path, broker, frames):
    import http.client
    import re
    from datetime import datetime, timedelta

    from hostproc import Host
    login = ["--mqtt", broker.tls_url, "--venue", "hall-1", "--mqtt-user", mosquitto.USER,
             "--mqtt-password-file", str(broker.password_file), "--mqtt-ca", str(broker.ca)]

    def get(port: int, path: str) -> tuple[int, bytes]:
        """One GET to the console on loopback."""
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
        try:
            conn.request("GET", path)
            r = conn.getresponse()
            return r.status, r.read()
        finally:
            conn.close()

    with Simulator("native", reset_on_open=False) as sim:
        run = Host("run", "--port", sim.pty, "--video", frames, "--no-voice", "--log-dir", tmp_path / "logs",
                   *login, "--robot-id", "desk", "--console", "127.0.0.1:0")
        try:
            line = run.wait_for("console on http://127.0.0.1:")
            port = int(re.search(r"console on http://127\.0\.0\.1:(\d+)/", line).group(1))
            run.wait_for("run: link up")
            status, body = get(port, "/")
            assert status == 200 and b'href="/venue"' in body, "the venue page is in the navigation"
            status, body = get(port, "/venue")
            assert status == 200 and b"SEAGR venue" in body
            deadline = time.monotonic() + 15.0
            view: dict = {}
            while time.monotonic() < deadline:
                status, body = get(port, "/api/venue")
                assert status == 200
                view = json.loads(body)
                if any(r["robot"] == "desk" and r["online"] for r in view["robots"]):
                    break
                time.sleep(0.3)
            assert view["venue"] == "hall-1" and "error" not in view, view
            assert any(r["robot"] == "desk" and r["online"] for r in view["robots"]), view
            cfg = config_from_args(venue_args(broker, tmp_path))
            raw = make_client(cfg, "test-venue-page")
            raw.connect(*parse_url(cfg.url)[1:])
            raw.loop_start()
            try:  # a status minutes old and one whose wall is no time: the page says what venue --once says
                old = (datetime.now().astimezone() - timedelta(minutes=5)).isoformat(timespec="milliseconds")
                for robot, wall in (("page-old", old), ("page-odd", "2026-13-99T25:00:00 nonsense")):
                    raw.publish(f"{cfg.base}/robot/{robot}/status", json.dumps({"v": 1, "robot": robot,
                                "online": True, "state": "running", "wall": wall}), qos=1, retain=True).wait_for_publish(5.0)
            finally:
                raw.loop_stop()
                raw.disconnect()
            from test_console import chromium
            driver = chromium()
            try:
                driver.get(f"http://127.0.0.1:{port}/venue")
                cells: dict = {}
                deadline = time.monotonic() + 15.0
                while time.monotonic() < deadline and not {"page-old", "page-odd"} <= set(cells):
                    cells = {tds[0]: tds for tr in driver.find_elements("css selector", "#robots tbody tr")
                             if (tds := [td.text for td in tr.find_elements("css selector", "td")])}
                    time.sleep(0.2)
                assert cells["page-old"][6] == f"{old[11:19]} (5 min ago)", cells
                assert cells["page-odd"][6] == "25:00:00 (? ago)", cells  # was "(0 s ago)"
            finally:
                driver.quit()
            run.proc.send_signal(signal.SIGINT)
            assert run.finish() == 0
            assert "Traceback" not in run.output()
        finally:
            run.close()


def test_a_broker_refusing_the_venue_commands_connection_is_said_once(tmp_path, broker):
    """A broker that refuses the commands' connection (here a wrong password, which it refuses for the records'
    connection alike): the robot says venue STOP cannot reach it, once however often it retries, not silently."""
    wrong = tmp_path / "wrong-password.txt"
    wrong.write_text("not-the-password\n")
    wrong.chmod(0o600)
    said: list[str] = []
    bridge = VenueBridge(config_from_args(venue_args(broker, tmp_path, "booth", mqtt_password_file=str(wrong)), robot=True),
                         echo=said.append)
    log = broker.folder / "mosquitto.log"
    try:  # each refusal is in the broker's log: four are both connections refused twice
        wait_for(lambda: log.read_text(errors="replace").count("not authorised") >= 4, 30.0, "the broker refusing retries")
        wait_for(lambda: any("venue commands (STOP/RESUME) cannot be received" in line for line in said), 5.0,
                 "the refusal said")
    finally:
        bridge.close(timeout_s=0.5)
    line = next(line for line in said if "cannot be received" in line)
    assert "the broker refused that connection: Not authorized" in line and "read access to seagr/v1/hall-1/cmd" in line, said
    assert sum("cannot be received" in line for line in said) == 1, said
    assert not bridge.connected


@needs_fwsim
def test_a_venue_resume_clears_only_a_stop_the_venue_set(tmp_path, broker):
    """A booth STOP (a key, seagr-host stop, the console) stays latched through a venue RESUME; a venue STOP is cleared by one."""
    said: list[str] = []
    sim = Simulator("native")
    bridge = bridge_for(broker, tmp_path, "booth", said)
    session = session_for(sim, bridge, "booth")
    cfg = config_from_args(venue_args(broker, tmp_path))
    try:
        session.start()
        wait_for(lambda: bridge.connected, what="the robot on the broker")
        assert session.call(session.operator.do, "stop", "key 's'").startswith("ok: STOP latched")
        cid, acks, missing = venue_command(cfg, "resume", by="test")
        assert not missing and not acks["booth"]["ok"], acks
        assert "a venue RESUME does not clear it" in acks["booth"]["answer"], acks
        assert session.call(session.link.status).flags & P.StatusFlag.LATCHED, "the booth's STOP still holds"
        assert session.call(session.operator.do, "resume", "key 'r'").startswith("ok: resumed")
        cid, acks, missing = venue_command(cfg, "stop", by="test")
        assert acks["booth"]["ok"] and session.call(session.link.status).flags & P.StatusFlag.LATCHED
        cid, acks, missing = venue_command(cfg, "resume", by="test")
        assert acks["booth"]["ok"] and not session.call(session.link.status).flags & P.StatusFlag.LATCHED, acks
    finally:
        session.close()
        bridge.close(timeout_s=0.5)
        sim.stop()


def test_names_and_texts_from_the_network_are_checked_before_the_terminal(tmp_path, broker):
    """A marker's robot, a status's texts and a robot's name from the broker: never control characters, never unbounded."""
    from seagr.venue.view import render_view
    said: list[str] = []
    booth = bridge_for(broker, tmp_path, "booth", said)
    cfg = config_from_args(venue_args(broker, tmp_path))
    watcher = VenueWatcher(cfg)
    raw = make_client(cfg, "test-raw")
    try:
        wait_for(lambda: booth.connected, what="booth connected")
        up = threading.Event()
        raw.on_connect = lambda *args: up.set()
        raw.connect(*parse_url(cfg.url)[1:])
        raw.loop_start()
        assert up.wait(10.0), "the raw client connects"
        salt = (tmp_path / "venue.salt").read_bytes().strip()
        evil = "\x1b[2J\x1b]0;owned\x07" + "x" * 5000
        vh = venue_hash(salt, today(), "SEAGR-0009")
        raw.publish(f"{cfg.base}/greeted/{today()}/{vh}", json.dumps({"v": 1, "robot": evil, "wall": "w"}), qos=1, retain=True)
        raw.publish(f"{cfg.base}/robot/{'r' * 300}/status", json.dumps({"online": True, "state": "x"}), qos=1, retain=True)
        raw.publish(f"{cfg.base}/robot/intruder/status",
                    json.dumps({"online": True, "state": evil, "wall": evil, "greetings": "\x1b[31m",
                                "faults": {evil: evil}}), qos=1, retain=True).wait_for_publish(5.0)
        wait_for(lambda: any(r["robot"] == "intruder" for r in watcher.snapshot()), 10.0, "the intruder's status")
        time.sleep(0.3)
        lines = render_view(venue_view(watcher))
        assert all(ch.isprintable() for line in lines for ch in line), lines
        assert max(len(line) for line in lines) < 300, lines
        assert [r["robot"] for r in watcher.snapshot()] == ["booth", "intruder"], "no robot by a name that is none"
        assert booth.greeted_by("SEAGR-0009") is None, "a marker with no robot's name is ignored"
        assert all(ch.isprintable() for line in said for ch in line), said
    finally:
        raw.loop_stop()
        raw.disconnect()
        watcher.close()
        booth.close()


def test_the_venue_view_keeps_a_bounded_number_of_robots():
    from seagr.venue.view import MAX_ROBOTS, StatusBoard
    board = StatusBoard()
    for i in range(MAX_ROBOTS + 50):
        assert board.take(f"seagr/v1/hall-1/robot/r{i}/status", b'{"online": true}')
    assert board.take("seagr/v1/hall-1/robot/r0/status", b'{"online": false}')
    statuses, _ = board.snapshot()
    assert len(statuses) == MAX_ROBOTS and statuses["r0"] == {"online": False}, "known robots still update"
    assert not board.take("seagr/v1/hall-1/robot/a b/status", b"{}") and not board.take("x/status", b"{}")


def test_a_flood_of_venue_commands_queues_nothing_on_the_session(tmp_path, broker):
    """Venue commands the session has not answered yet (its loop not running here): one in its hands, the newest one
    waiting; each one between is acknowledged at once as superseded, none queued on the session."""
    from seagr.session.operator import Operator
    from seagr.venue.bridge import SUPERSEDED
    bridge = bridge_for(broker, tmp_path, "booth")
    bus = R.RecordBus()
    operator = Operator(Link("/dev/null-seagr"), lambda: None, echo=lambda s: None)  # its loop never starts
    bridge.attach(bus, operator)
    cfg = config_from_args(venue_args(broker, tmp_path))
    raw = make_client(cfg, "test-flood")
    try:
        wait_for(lambda: bridge.connected, what="the robot on the broker")
        raw.connect(*parse_url(cfg.url)[1:])
        raw.loop_start()
        wait_for(raw.is_connected, what="the flooding client connected")
        for i in range(7):
            raw.publish(f"{cfg.base}/cmd", json.dumps({"v": 1, "command": "stop", "id": f"c{i}", "by": "flood"}), qos=1)
        wait_for(lambda: len(bridge.applied) == 5, 10.0, "the commands between the first and the last answered")
        assert [a["id"] for a in bridge.applied] == ["c1", "c2", "c3", "c4", "c5"], list(bridge.applied)
        assert all(a["answer"] == SUPERSEDED for a in bridge.applied), list(bridge.applied)
        assert len(operator._early) == 1 and bridge._next[1] == "c6", "the first in the session's hands, the last waits"
    finally:
        raw.loop_stop()
        raw.disconnect()
        bus.close()
        bridge.close(timeout_s=0.5)


def burst(raw, cfg, commands: list[str], tag: str) -> str:
    """Publish venue commands back to back (as operators' clients would, retained); the last one's id."""
    for i, command in enumerate(commands):
        info = raw.publish(f"{cfg.base}/cmd", json.dumps({"v": 1, "command": command, "id": f"{tag}-{i}", "by": "burst"}),
                           qos=1, retain=True)
    info.wait_for_publish(10.0)
    return f"{tag}-{len(commands) - 1}"


@needs_fwsim
def test_bursts_of_venue_commands_end_as_the_last_one_said(tmp_path, broker):
    """On the real broker and a seagr-fwsim robot: 8 bursts of 8 STOP/RESUME ending in RESUME end resumed, 8 bursts
    of 30 ending in STOP end stopped, 600 commands start no thread and the last (a RESUME) wins."""
    from seagr.venue.bridge import SUPERSEDED
    sim = Simulator("native")
    bridge = bridge_for(broker, tmp_path, "booth")
    session = session_for(sim, bridge, "booth")
    cfg = config_from_args(venue_args(broker, tmp_path))
    raw = make_client(cfg, "test-burst")
    try:
        session.start()
        wait_for(lambda: bridge.connected and session.link.up, 20.0, "the robot on the broker, its link up")
        raw.connect(*parse_url(cfg.url)[1:])
        raw.loop_start()
        wait_for(raw.is_connected, what="the operators' client connected")

        def ends(last_id: str) -> dict:
            """The last command's acknowledgement once it came (the ones before it answered or superseded)."""
            wait_for(lambda: any(a["id"] == last_id for a in bridge.applied), 30.0, f"{last_id} acknowledged")
            return next(a for a in bridge.applied if a["id"] == last_id)

        def latched() -> bool:
            """The board's STOP latch, as the board says it."""
            return bool(session.call(session.link.status).flags & P.StatusFlag.LATCHED)
        results = []
        for n in range(8):
            last = ends(burst(raw, cfg, ["stop", "resume"] * 4, f"r{n}"))
            results.append(last["answer"].startswith("ok") and not latched() and session.operator.latch is None)
        assert results == [True] * 8, ("bursts of 8 ending in RESUME", results)
        results = []
        for n in range(8):
            last = ends(burst(raw, cfg, ["resume", "stop"] * 15, f"s{n}"))
            results.append(last["answer"].startswith("ok") and latched() and session.operator.latch is not None)
        assert results == [True] * 8, ("bursts of 30 ending in STOP", results)
        before = threading.active_count()
        peak = [before]
        sampling = threading.Event()

        def sample() -> None:
            """The process's thread count while the commands are carried out."""
            while not sampling.wait(0.005):
                peak[0] = max(peak[0], threading.active_count() - 1)
        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        t0 = len(bridge.applied)
        last = ends(burst(raw, cfg, ["stop", "resume"] * 300, "big"))
        sampling.set()
        sampler.join(5.0)
        assert last["answer"].startswith("ok") and not latched() and session.operator.latch is None, "the last command, a RESUME, won"
        assert peak[0] <= before, f"{peak[0] - before} more thread(s) at peak"
        answers = [a["answer"] for a in list(bridge.applied)[-min(100, len(bridge.applied) - t0):]]
        assert SUPERSEDED in answers, "commands that came meanwhile were replaced, not queued"
    finally:
        raw.loop_stop()
        raw.disconnect()
        session.close()
        bridge.close(timeout_s=0.5)
        sim.stop()


@needs_fwsim
def test_forged_markers_and_replay_floods_are_bounded_and_a_venue_stop_goes_through(tmp_path, broker, monkeypatch):
    """Markers without the venue's salt id or mac (even with the salt id copied from a status) are never taken;
    50 replay requests for everything get each record the robot has once; 30,000 forged retained markers leave
    the marker table as it was and a venue STOP behind them still latches (its time printed)."""
    import seagr.venue.bridge as B
    monkeypatch.setattr(B, "REPLAY_INTERVAL_S", 120.0)  # the whole test is one interval
    said: list[str] = []
    sim = Simulator("native")
    booth = bridge_for(broker, tmp_path, "booth", said)
    session = session_for(sim, booth, "booth")
    entrance = bridge_for(broker, tmp_path, "entrance")
    cfg = config_from_args(venue_args(broker, tmp_path))
    raw = make_client(cfg, "test-forger")
    replayed: list[int] = []
    raw.on_message = lambda c, u, m: replayed.append(json.loads(m.payload)["seq"]) if b'"replay":true' in m.payload else None
    try:
        session.start()
        wait_for(lambda: booth.connected and entrance.connected and session.link.up, 20.0, "robots on the broker")
        raw.connect(*parse_url(cfg.url)[1:])
        raw.subscribe(f"{cfg.base}/robot/booth/records", 1)
        raw.loop_start()
        wait_for(raw.is_connected, what="the forger connected")
        day, salt = today(), (tmp_path / "venue.salt").read_bytes().strip()
        vh = venue_hash(salt, day, "SEAGR-0009")  # as if the forger knew the hash (from a decision record)
        sid = booth.salt_id  # public: every status carries it
        for body in ({"v": 1, "robot": "exit-door", "wall": "w"},
                     {"v": 1, "robot": "exit-door", "wall": "w", "salt_id": sid},
                     {"v": 1, "robot": "exit-door", "wall": "w", "salt_id": sid, "mac": "0" * 32}):
            raw.publish(f"{cfg.base}/greeted/{day}/{vh}", json.dumps(body), qos=1, retain=True).wait_for_publish(5.0)
        for i in range(20):  # robots with another salt, each with its own name: counted, not a line each
            raw.publish(f"{cfg.base}/greeted/{day}/{i:016x}", json.dumps(
                {"v": 1, "robot": f"other-{i}", "wall": "w", "salt_id": "0badsa1t", "mac": "0" * 32}), qos=1, retain=True)
        vh11, key = venue_hash(salt, day, "SEAGR-0011"), marker_key(salt)  # then one made with the salt, behind them
        raw.publish(f"{cfg.base}/greeted/{day}/{vh11}", json.dumps({"v": 1, "robot": "exit-door", "wall": "w", "salt_id": sid,
                    "mac": marker_mac(key, day, vh11, "exit-door", "w")}), qos=1, retain=True).wait_for_publish(5.0)
        wait_for(lambda: booth.greeted_by("SEAGR-0011") == "exit-door", 10.0, "the marker made with the salt")
        markers_said = [line for line in said if "greeted-today marker" in line or "another venue salt" in line]
        assert len(markers_said) == 1 and booth._forgeries == 23, (booth._forgeries, markers_said)
        entrance.returning("SEAGR-0010", "lh10")
        entrance.on_record(R.RecordBus().publish(R.GreetSent(badge="lh10")))  # a genuine marker, after the forged ones
        wait_for(lambda: booth.greeted_by("SEAGR-0010") == "entrance", 10.0, "the entrance's genuine marker")
        assert booth.greeted_by("SEAGR-0009") is None, "no forged marker taken"
        assert any("not made by a robot of this venue" in line for line in said), said
        for n in range(60):
            synthetic_visit(session, n)
        wait_for(lambda: booth.outbox.count() == 0 and booth.outbox.last_sent >= 300, 20.0, "the booth's records acked")
        has = booth.outbox.last_sent
        for _ in range(50):
            raw.publish(f"{cfg.base}/robot/booth/replay", json.dumps({"from": 1, "to": 10_000_000}), qos=1)
        wait_for(lambda: len(replayed) >= has, 20.0, "the records sent again")
        synthetic_visit(session, 99)  # records the replays did not cover: asking for them shows every request was read
        wait_for(lambda: booth.outbox.count() == 0 and booth.outbox.last_sent > has, 20.0, "the new records acked")
        raw.publish(f"{cfg.base}/robot/booth/replay", json.dumps({"from": has + 1, "to": has + 1}), qos=1)
        wait_for(lambda: has + 1 in replayed, 20.0, "the last request answered")
        assert sorted(replayed) == list(range(1, has + 2)), f"each record once: {len(replayed)} for {has + 1} asked"
        rows = booth.greeted.table.db.execute("SELECT COUNT(*) FROM seen").fetchone()[0]
        entrance.close(timeout_s=0.5)  # a robot is a process of its own: not a second bridge under this one's GIL
        t0 = time.monotonic()
        for i in range(30_000):
            info = raw.publish(f"{cfg.base}/greeted/{day}/{i:016x}", json.dumps(
                {"v": 1, "robot": "exit-door", "wall": "w", "salt_id": sid, "mac": f"{i:032x}"}), qos=1, retain=True)
        info.wait_for_publish(60.0)
        flood_s = time.monotonic() - t0
        cid, acks, missing = venue_command(cfg, "stop", by="test", settle_s=0.1, timeout_s=30.0)
        assert acks["booth"]["ok"] and not missing, acks
        assert session.call(session.link.status).flags & P.StatusFlag.LATCHED
        print(f"\n30,000 forged markers published in {flood_s:.1f} s; venue STOP acknowledged by the booth in "
              f"{acks['booth']['ms']:.0f} ms (board {acks['booth']['board_ms']:.0f} ms)")
        assert acks["booth"]["ms"] < 1500, "the STOP came on its own connection, not behind the markers"
        assert booth.greeted.table.db.execute("SELECT COUNT(*) FROM seen").fetchone()[0] == rows, "the table did not grow"
    finally:
        raw.loop_stop()
        raw.disconnect()
        session.close()
        booth.close(timeout_s=0.5)
        entrance.close(timeout_s=0.5)
        sim.stop()


def test_replay_ranges_sent_lately_stay_merged_and_bounded():
    """What was sent again lately is a short sorted list of disjoint ranges (a flood of small requests cannot make
    each request walk thousands of them); the pieces not sent lately are exactly what is left of a request."""
    import random
    from seagr.venue.ranges import RECENT_KEPT, RecentlySent, merged
    assert merged([(5, 9), (1, 3), (4, 4), (20, 30), (25, 26)]) == [(1, 9), (20, 30)]
    recent = RecentlySent()
    recent.add(10, 19, 0.0)
    recent.add(30, 39, 1.0)
    recent.add(20, 29, 2.0)  # joins both: one range, as new as its newest part
    assert recent.ranges == [(10, 39, 2.0)]
    assert recent.not_recent(1, 50, 3.0, 5.0) == [(1, 9), (40, 50)]
    assert recent.not_recent(12, 15, 3.0, 5.0) == []
    assert recent.not_recent(1, 50, 7.5, 5.0) == [(1, 50)] and recent.ranges == [], "older than the interval: forgotten"
    rng, sent = random.Random(7), set()
    for i in range(5_000):  # single records far apart: more ranges than are kept
        seq = rng.randrange(1, 1_000_000)
        for f, t in recent.not_recent(seq, seq, float(i) * 1e-4, 5.0):
            recent.add(f, t, float(i) * 1e-4)
            sent.add(f)
        assert len(recent.ranges) <= RECENT_KEPT
        assert all(a[1] + 1 < b[0] for a, b in zip(recent.ranges, recent.ranges[1:])), "sorted, disjoint, merged"
    assert len(sent) > 4_000


def test_stored_markers_are_bounded_and_the_robots_own_are_kept(tmp_path, monkeypatch):
    """Past MAX_MARKERS a day the oldest marker another robot sent makes room (memory and database alike); this
    robot's own ones (real greetings) stay; a marker of another day is not kept."""
    import seagr.venue.greeted as G
    from seagr.venue.outbox import Outbox
    monkeypatch.setattr(G, "MAX_MARKERS", 3)
    outbox = Outbox(tmp_path / "q.sqlite")
    greeted = G.GreetedToday(G.MarkerTable(outbox), "booth", b"s" * 32)
    day = G.today()
    assert greeted.mark_here("own1", "w") == day
    for i in range(5):
        assert greeted.learn(day, f"h{i}", "entrance", "w")
    assert not greeted.learn("1999-01-01", "old", "entrance", "w"), "not today's: not kept"
    assert set(greeted.table.on(day)) == {"own1", "h3", "h4"} == set(greeted._seen)
    outbox.close()


@needs_fwsim
def test_an_offline_robot_keeps_when_it_last_spoke_and_its_days_counts(tmp_path, broker):
    """Last seen is the robot's last own status (its wall), also for a view started after the robot closed; closing
    keeps the day's counts; a last will keeps what a watching view knew; a status minutes old says minutes."""
    from datetime import datetime, timedelta

    from seagr.venue.view import render_view
    sim = Simulator("native")
    desk = bridge_for(broker, tmp_path, "desk")
    session = session_for(sim, desk, "desk")
    cfg = config_from_args(venue_args(broker, tmp_path))
    live = VenueWatcher(cfg)
    later = None
    raw = make_client(cfg, "test-old-status")
    try:
        session.start()
        wait_for(lambda: desk.connected and session.link.up, 20.0, "the desk on the broker")
        for n in range(2):
            synthetic_visit(session, n)
        wait_for(lambda: (robot_status(live, "desk") or {}).get("greetings") == 2, 15.0, "two greetings in its status")
        session.close()
        desk.close(timeout_s=2.0)
        wait_for(lambda: not robot_status(live, "desk")["online"], 10.0, "the desk offline")
        row = robot_status(live, "desk")
        assert row["reason"] == "closed" and row["greetings"] == 2 and row["greetings_hour"] == 2, row
        later = VenueWatcher(cfg)  # started after the desk closed: only the retained status
        wait_for(lambda: robot_status(later, "desk") is not None, 10.0, "the retained status")
        row = robot_status(later, "desk")
        assert row["greetings"] == 2 and row["last_seen"] == robot_status(live, "desk")["last_seen"], row
        spoke = datetime.fromisoformat(row["last_seen"])
        assert abs(row["seen_s_ago"] - (datetime.now().astimezone() - spoke).total_seconds()) < 1.0, row
        raw.connect(*parse_url(cfg.url)[1:])
        raw.loop_start()
        old = (datetime.now().astimezone() - timedelta(minutes=5)).isoformat(timespec="milliseconds")
        raw.publish(f"{cfg.base}/robot/exit-door/status", json.dumps({"v": 1, "robot": "exit-door", "online": True,
                    "state": "running", "wall": old, "greetings": 7}), qos=1, retain=True).wait_for_publish(5.0)
        raw.publish(f"{cfg.base}/robot/exit-door/status", json.dumps({"v": 1, "robot": "exit-door", "online": False,
                    "state": "offline", "reason": "lost"}), qos=1, retain=True).wait_for_publish(5.0)  # its last will
        wait_for(lambda: (robot_status(later, "exit-door") or {}).get("reason") == "lost", 10.0, "the will")
        row = robot_status(later, "exit-door")
        assert row["last_seen"] == old and 299 <= row["seen_s_ago"] < 330 and row["greetings"] == 7, row
        assert row["seen_ago"] == "5 min", row
        line = next(line for line in render_view(venue_view(later)) if line.startswith("exit-door"))
        assert "(5 min ago)" in line and " offline " in line, line
    finally:
        raw.loop_stop()
        raw.disconnect()
        live.close()
        if later is not None:
            later.close()
        session.close()
        desk.close(timeout_s=0.5)
        sim.stop()
