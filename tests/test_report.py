"""The interaction log (no names, hashed badges, refused fields) and the report: summary table and PNG timeline from a real log file."""
from __future__ import annotations

import json

import pytest

from seagr.records.log import InteractionLog, LogError, badge_hash, load_salt, read_log
from seagr.records.report import summarize, table, timeline_png, visits_table


def sample_log(path):
    """A log of one greeted visit and one fallback, written through InteractionLog."""
    log = InteractionLog(path, salt=b"0123456789abcdef")
    log.write("link", state="up", reason="HELLO after 3 ms")
    for d in (3000, 2400, 1800, 1400):
        log.write("status", gate="idle", distance_mm=d, fw_ms=0)
    log.write("event", event="zone_entered", detail=0, gate="engaged", distance_mm=2200, fw_ms=900)
    log.write("badge", badge=log.hash_badge("SEAGR-1"), votes=2, registered=True, read_ms=40.0)
    log.write("consent", policy="consent", consent=True, source="attendee record")
    log.write("emotion", category="stressed", faces=5, analysed=True, probs=None)
    log.write("decision", badge=log.hash_badge("SEAGR-1"), culture="india", culture_id=2, gesture="namaste",
              emotion="stressed", alpha=0.65, beta=0.65, tone="softened", reason="nationality IN -> india")
    log.write("greet", sent=True, greet_ms=212.5, rtt_ms=2.3, culture_id=2, gesture="namaste")
    log.write("event", event="gesture_started", detail="namaste", gate="greeting", distance_mm=1400, fw_ms=1200)
    log.write("speech", phrase_language="hi", voice="hi", tone="softened", spoken=True, audio_s=1.2)
    log.write("event", event="gesture_done", detail="namaste", gate="done", distance_mm=1400, fw_ms=2500)
    log.write("event", event="zone_left", detail=0, gate="idle", distance_mm=0, fw_ms=5000)
    log.write("event", event="zone_entered", detail=0, gate="engaged", distance_mm=2000, fw_ms=7000)
    log.write("event", event="fallback_used", detail=0, gate="greeting", distance_mm=1900, fw_ms=8500)
    log.write("greet", sent=False, error="GREET (seq 9) refused: wrong_state")
    log.close()
    return log


def test_summary_counts_and_latency(tmp_path):
    sample_log(tmp_path / "s.jsonl")
    records = read_log(tmp_path / "s.jsonl")
    s = summarize(records)
    assert (s["visits"], s["greets_sent"], s["greets_failed"], s["fallbacks"]) == (2, 1, 1, 1)
    assert s["greet_ms_median"] == 212.5 and s["greet_ms_worst"] == 212.5
    assert s["cultures"] == {"india": 1} and s["tones"] == {"softened": 1} and s["spoken"] == 1
    text = table(s)
    assert "zone entered -> GREET, median (ms)  212.5" in text and "cultures" in text
    visits = visits_table(records).splitlines()
    assert len(visits) == 2 and visits[1].split()[2:8] == ["india", "namaste", "stressed", "0.65/0.65", "softened", "212"]


def test_timeline_png_is_written(tmp_path):
    sample_log(tmp_path / "s.jsonl")
    out = timeline_png(read_log(tmp_path / "s.jsonl"), tmp_path / "t.png")
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000


def test_log_holds_no_names_nor_raw_badges(tmp_path):
    log = sample_log(tmp_path / "s.jsonl")
    text = (tmp_path / "s.jsonl").read_text(encoding="utf-8")
    assert "SEAGR-1" not in text and badge_hash("SEAGR-1", b"0123456789abcdef") in text
    assert badge_hash("SEAGR-1", b"another salt 123") != badge_hash("SEAGR-1", b"0123456789abcdef")
    log2 = InteractionLog(None)
    for bad in ({"name": "Aiko"}, {"badge_id": "SEAGR-1"}, {"frame": [0, 1]}):
        with pytest.raises(LogError, match="refusing to log"):
            log2.write("x", **bad)
    assert log.records and all("name" not in r for r in log.records)


def test_salt_file_is_created_once_and_reused(tmp_path):
    salt = load_salt(tmp_path / "salt")
    assert len(salt) >= 16 and load_salt(tmp_path / "salt") == salt
    assert (tmp_path / "salt").stat().st_mode & 0o077 == 0
    (tmp_path / "short").write_bytes(b"abc")
    (tmp_path / "short").chmod(0o600)
    with pytest.raises(LogError, match="at least 16 bytes"):
        load_salt(tmp_path / "short")


def test_bad_log_lines_are_skipped_counted_and_named(tmp_path):
    from seagr.records.log import LogReader
    p = tmp_path / "bad.jsonl"
    p.write_text(json.dumps({"t_ms": 0, "kind": "link"}) + "\n{oops\n" + '{"a": 1}\n' + '{"t_ms": "abc", "kind": "x"}\n'
                 + json.dumps({"t_ms": 5, "kind": "link"}) + "\n", encoding="utf-8")
    reader = LogReader(p)
    assert [r["t_ms"] for r in reader] == [0, 5]
    assert reader.bad == 3
    assert reader.problems[0].startswith(f"{p}:2: not JSON") and reader.problems[1].startswith(f"{p}:3: not a SEAGR log")
    assert reader.problems[2].startswith(f"{p}:4: t_ms 'abc'")


def day_log(path, hours=3):
    """A log of `hours` with one visit every 10 minutes from 08:00 (+01:00), written through the record bus."""
    from datetime import datetime, timedelta, timezone

    from seagr import records as R
    now = [datetime(2026, 12, 15, 8, 0, tzinfo=timezone(timedelta(hours=1)))]
    bus = R.RecordBus(wall=lambda: now[0].isoformat(timespec="milliseconds"))
    log = InteractionLog(path, salt=b"0123456789abcdef", warn=None)
    log.attach(bus)
    for minute in range(0, hours * 60, 10):
        now[0] = datetime(2026, 12, 15, 8, 0, tzinfo=timezone(timedelta(hours=1))) + timedelta(minutes=minute)
        bus.publish(R.BoardEvent(event="zone_entered", gate="engaged", distance_mm=1500))
        bus.publish(R.DecisionMade(culture="france", gesture="nod", emotion="neutral", alpha=0.85, beta=0.85))
        bus.publish(R.GreetSent(greet_ms=150.0, rtt_ms=2.0))
        bus.publish(R.StatusSample(gate="engaged", distance_mm=1500))
    log.close()


def test_day_report_has_clock_times_visitors_per_hour_and_an_hourly_overview(tmp_path, capsys):
    from seagr.cli import main
    p = tmp_path / "day.jsonl"
    day_log(p)
    assert main(["report", str(p), "--png", str(tmp_path / "day.png")]) == 0
    out = capsys.readouterr().out
    assert "2026-12-15 08:00      6" in out and "2026-12-15 10:00      6" in out  # visitors per hour
    assert "\n08:10:00  -      france" in out  # the per-visit table's clock times
    assert (tmp_path / "day.png").read_bytes()[:4] == b"\x89PNG"
    assert main(["report", str(p), "--from", "9:00", "--to", "09:30", "--png", str(tmp_path / "detail.png")]) == 0
    out = capsys.readouterr().out
    table_rows = [line for line in out.splitlines() if line[:3] in ("08:", "09:", "10:") and "france" in line]
    assert [r[:8] for r in table_rows] == ["09:00:00", "09:10:00", "09:20:00"]
    assert (tmp_path / "detail.png").stat().st_size > 10_000


def test_the_live_fold_gives_today_the_state_the_last_hour_and_the_faults_from_any_thread():
    """The one fold the terminal, the log's report, the console and the venue's status read: today's counters (by the
    records' local date), the robot's state, greetings in the last hour, the faults; read while another thread folds."""
    import threading

    from seagr import records as R
    from seagr.records.summary import SummaryFold
    wall, mono = ["2026-12-15T23:30:00.000+01:00"], [1000.0]
    bus = R.RecordBus(clock=lambda: mono[0], wall=lambda: wall[0])
    fold = SummaryFold(keep_visits=False)
    bus.subscribe("summary", fold.add_record, inline=True)
    fold.add_earlier_greetings([("2026-12-15T23:10:00.000+01:00", mono[0] - 1200.0),  # an earlier run's, 20 min ago
                                ("2026-12-15T22:00:00.000+01:00", mono[0] - 5400.0)])  # and one more than an hour ago
    assert fold.snapshot(now_s=mono[0])["state"] == "starting"
    bus.publish(R.LinkChange(state="up"))
    bus.publish(R.StatusSample(gate="idle", distance_mm=3000, sonar_timeouts=2, rx_crc_errors=1))
    bus.publish(R.BoardEvent(event="zone_entered", gate="engaged"))
    bus.publish(R.ConsentDecided(consent=True))
    bus.publish(R.GreetSent(greet_ms=120.0))
    bus.publish(R.Speech(spoken=True))
    bus.publish(R.BoardEvent(event="too_close", gate="too_close"))
    bus.publish(R.BoardEvent(event="fallback_used", gate="greeting"))
    bus.publish(R.GreetRefused(error="GREET refused: stopped"))
    bus.publish(R.BoardEvent(event="stopped", gate="stopped"))
    bus.publish(R.BoardEvent(event="sensor_fault", gate="fault"))
    bus.publish(R.Camera(state="ended", reason="the video ended"))
    live = fold.snapshot(now_s=mono[0])
    assert live["today"] == {"visits": 1, "greeted": 1, "fallbacks": 1, "refused": 1, "spoken": 1, "step_backs": 1,
                             "consented": 1} and live["day"] == "2026-12-15"
    assert live["state"] == "stopped" and live["gate"] == "idle"
    assert live["greetings_hour"] == 3, "the GREET, the fallback and the earlier run's greeting of 20 minutes ago"
    assert live["faults"] == {"sonar_timeouts": 2, "sonar_stuck": 0, "rx_crc_errors": 1, "sensor_faults": 1,
                              "camera": "the video ended"}
    assert fold.snapshot(now_s=mono[0] + 3600.5)["greetings_hour"] == 0, "an hour later they have left the count"
    mono[0] += 60.0
    wall[0] = "2026-12-16T00:01:00.000+01:00"
    bus.publish(R.BoardEvent(event="resumed", gate="idle"))
    live = fold.snapshot(now_s=mono[0])
    assert live["day"] == "2026-12-16" and live["today"]["visits"] == 0 and live["state"] == "running"
    assert live["visits"] == 1 and live["greetings"] == 1 and live["fallbacks"] == 1, "the run's totals go on"
    bus.publish(R.LinkChange(state="down"))
    assert fold.snapshot()["state"] == "link down"

    def publish_many() -> None:
        """Another thread folding while this one reads."""
        for _ in range(2000):
            bus.publish(R.BoardEvent(event="zone_entered", gate="engaged"))
            bus.publish(R.DecisionMade(culture="france", gesture="nod"))
    t = threading.Thread(target=publish_many)
    t.start()
    while t.is_alive():
        fold.snapshot()
        fold.summary()
    t.join()
    assert fold.summary()["visits"] == 2001 and fold.snapshot()["today"]["visits"] == 2000


def stops_log(path, estop_only: bool = False, minutes: int = 3):
    """A log through the record bus: a STOP of 30 s, an e-stop of 30 s (open, released, resumed), a second STOP said
    twice (the board reset) and still latched at the end, a loose e-stop wire; one badge visiting twice."""
    from datetime import datetime, timedelta, timezone

    from seagr import _protocol as P
    from seagr import records as R
    t0 = datetime(2026, 12, 15, 8, 0, tzinfo=timezone(timedelta(hours=1)))
    now = [t0]
    bus = R.RecordBus(wall=lambda: now[0].isoformat(timespec="milliseconds"))
    log = InteractionLog(path, salt=b"0123456789abcdef", warn=None)
    log.attach(bus)

    def at(seconds: float, *records) -> None:
        now[0] = t0 + timedelta(seconds=seconds)
        for r in records:
            bus.publish(r)
    at(0, R.Session(mode="run"), R.LinkChange(state="up"), R.StatusSample(gate="idle", distance_mm=3000))
    for s in (5, 50):
        at(s, R.BoardEvent(event="zone_entered", gate="engaged", distance_mm=1500),
           R.DecisionMade(badge=log.hash_badge("SEAGR-1"), culture="france", gesture="nod", emotion="neutral"),
           R.GreetSent(greet_ms=150.0, rtt_ms=2.0))
    if not estop_only:
        at(10, R.BoardEvent(event="stopped", detail=P.StopReason.HOST, gate="stopped"))
        at(40, R.BoardEvent(event="resumed", detail=P.ResumeReason.HOST, gate="idle"))
    at(60, R.BoardEvent(event="estop_open", gate="stopped"),
       R.BoardEvent(event="stopped", detail=P.StopReason.ESTOP, gate="stopped"))
    at(80, R.BoardEvent(event="estop_released", gate="stopped"))
    at(90, R.BoardEvent(event="resumed", detail=P.ResumeReason.HOST, gate="idle"))
    at(100, R.BoardEvent(event="estop_wiring", gate="idle"))
    if not estop_only:
        at(120, R.BoardEvent(event="stopped", detail=P.StopReason.HOST, gate="stopped"))
        at(125, R.LinkChange(state="reset"), R.BoardEvent(event="stopped", detail=P.StopReason.HOST, gate="stopped"))
    at(minutes * 60, R.StatusSample(gate="stopped", distance_mm=3000))
    log.close()


def colours(png) -> set:
    """The exact RGB colours of a PNG's pixels."""
    from PIL import Image
    with Image.open(png) as im:
        return {c[1][:3] for c in im.convert("RGB").getcolors(maxcolors=1 << 20)}


def test_report_counts_stops_and_e_stops_with_how_long_they_stopped_the_robot(tmp_path, capsys):
    from seagr.cli import main
    from seagr.records.report import ESTOP_COLOR, STOP_COLOR
    p = tmp_path / "stops.jsonl"
    stops_log(p)
    s = summarize(read_log(p))
    assert (s["stops"], s["stop_s"], s["estops"], s["estop_s"], s["estop_wiring"]) == (2, 30.0 + 60.0, 1, 30.0, 1)
    assert s["visits"] == 2 and s["distinct_badges"] == 1 and s["badges_per_hour"] == {"2026-12-15 08": 1}
    assert main(["report", str(p), "--png", str(tmp_path / "stops.png")]) == 0
    out = capsys.readouterr().out
    for line in ("STOPs (host latch)                  2", "stopped by STOP (s)                 90.0",
                 "e-stops (D7 loop opened)            1", "stopped by the e-stop (s)           30.0",
                 "e-stop wiring faults                1", "distinct badges (visitors)          1",
                 "2026-12-15 08:00      2 visit(s)     1 badge(s)"):
        assert line in out, out
    assert "visitors per hour" not in out and "visits per hour" in out
    amber, red = (tuple(int(c[i:i + 2], 16) for i in (1, 3, 5)) for c in (STOP_COLOR, ESTOP_COLOR))
    assert {amber, red} <= colours(tmp_path / "stops.png"), "the timeline shows both, each in its colour"
    stops_log(tmp_path / "estop.jsonl", estop_only=True)
    assert main(["report", str(tmp_path / "estop.jsonl"), "--png", str(tmp_path / "estop.png")]) == 0
    seen = colours(tmp_path / "estop.png")
    assert red in seen and amber not in seen, "an e-stop alone is not drawn as a STOP"


def test_a_short_log_is_drawn_as_a_timeline_and_a_long_one_as_whole_hours(tmp_path):
    from PIL import Image

    from seagr.cli import main
    stops_log(tmp_path / "short.jsonl")
    assert main(["report", str(tmp_path / "short.jsonl"), "--png", str(tmp_path / "short.png")]) == 0
    day_log(tmp_path / "day.jsonl")
    assert main(["report", str(tmp_path / "day.jsonl"), "--png", str(tmp_path / "day.png")]) == 0
    with Image.open(tmp_path / "short.png") as short, Image.open(tmp_path / "day.png") as day:
        assert short.size == (1100, 900), "the detail timeline (five rows against time)"
        assert day.size == (1100, 600), "the hourly overview"
    stops_log(tmp_path / "long.jsonl", minutes=180)
    assert main(["report", str(tmp_path / "long.jsonl"), "--png", str(tmp_path / "long.png")]) == 0
    from seagr.records.report import ESTOP_COLOR, STOP_COLOR
    with Image.open(tmp_path / "long.png") as long:
        assert long.size == (1100, 600)
    assert {tuple(int(c[i:i + 2], 16) for i in (1, 3, 5)) for c in (STOP_COLOR, ESTOP_COLOR)} <= colours(tmp_path / "long.png")


def test_from_alone_runs_to_the_end_to_alone_from_the_start_and_bad_windows_are_refused(tmp_path, capsys):
    from seagr.cli import main
    p = tmp_path / "day.jsonl"
    day_log(p)
    assert main(["report", str(p), "--from", "10:30", "--no-png"]) == 0
    out = capsys.readouterr().out
    assert "report: the records from 10:30 to the end of the log" in out and "visits (zone entered)               3" in out
    assert "\n10:50:00  -      france" in out and "\n10:20:00" not in out
    assert main(["report", str(p), "--to", "9:00", "--no-png"]) == 0
    out = capsys.readouterr().out
    assert "report: the records from the start of the log to 09:00" in out and "visits (zone entered)               6" in out
    assert main(["report", str(p), "--from", "10:00", "--json", "--no-png"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["summary"]["visits"] == 6 and doc["window"] == ["10:00", "24:00"]
    for args, said in ((["--from", "14:00", "--to", "13:00"], "--from 14:00 must be before --to 13:00"),
                       (["--from", "2pm"], "--from '2pm': expected a clock time HH:MM"),
                       (["--to", "12:60"], "--to '12:60': expected a clock time HH:MM"),
                       (["--from", "13:00"], "no records from 13:00 to the end of the log (the log holds records "
                                             "from 08:00:00 to 10:50:00)")):
        assert main(["report", str(p), *args]) == 2
        err = capsys.readouterr().err
        assert said in err and "Traceback" not in err, err


def test_the_terminal_says_what_stopped_the_robot_and_what_to_do():
    from seagr import _protocol as P
    from seagr import records as R
    from seagr.records.terminal import TerminalLines
    said: list[str] = []
    bus = R.RecordBus()
    bus.subscribe("terminal", TerminalLines(said.append), inline=True)
    for event, detail in (("stopped", P.StopReason.HOST), ("resumed", P.ResumeReason.HOST), ("estop_open", 0),
                          ("stopped", P.StopReason.ESTOP), ("estop_released", 0), ("resumed", P.ResumeReason.AUTO),
                          ("estop_wiring", 0)):
        bus.publish(R.BoardEvent(event=event, detail=int(detail), gate="stopped", fw_ms=1000))
    bus.close()
    text = [line.split("] ", 1)[1] for line in said]
    assert text == [
        "STOP: the robot is stopped: nothing moves, every joint holds. To greet again, press r or run `seagr-host resume`",
        "resumed: the robot greets again",
        "e-stop: the emergency stop loop is open: every joint holds. Close the loop (twist the button out); then press r "
        "or run `seagr-host resume`",
        "e-stop released: the loop is closed again, but the robot stays stopped until a resume: press r or run "
        "`seagr-host resume` (with no host online it resumes on its own once the zone has been empty for 3 s)",
        "resumed on its own: the zone stayed empty for 3 s after the e-stop release with no host online; the robot "
        "greets again",
        "e-stop wiring fault: the e-stop loop on D7 opened briefly 3 times within 2 s without tripping: a loose wire or "
        "a worn contact. Check the button's wires and connectors to D7 and GND; greeting goes on (a real opening still "
        "stops the robot)"], "the e-stop's own stopped event is not said twice"
    said.clear()
    bus = R.RecordBus()
    bus.subscribe("terminal", TerminalLines(said.append), inline=True)
    flag = P.StatusFlag
    for rec in (R.StatusSample(gate="stopped", flags=int(flag.ESTOP_OPEN)),  # a run started while the loop was open
                R.BoardEvent(event="estop_open", gate="stopped"), R.StatusSample(gate="stopped", flags=int(flag.ESTOP_OPEN)),
                R.BoardEvent(event="estop_released", gate="stopped"),
                R.StatusSample(gate="stopped", flags=int(flag.RESUME_NEEDED | flag.ESTOP_WIRING)),
                R.StatusSample(gate="stopped", flags=int(flag.RESUME_NEEDED)),
                R.StatusSample(gate="stopped", flags=int(flag.RESUME_NEEDED | flag.ESTOP_WIRING))):
        bus.publish(rec)
    bus.close()
    assert [line.split("] ", 1)[1].split(":")[0] for line in said] == [
        "e-stop", "e-stop released", "e-stop wiring fault", "e-stop wiring fault"], said
    lines = TerminalLines(said.append).lines(R.StatusSample(gate="stopped", flags=int(flag.RESUME_NEEDED)))
    assert [line.split("] ", 1)[1] for line in lines] == [
        "stopped after an e-stop: the loop is closed, but the robot stays stopped until a resume: press r or run "
        "`seagr-host resume`"], "a run that connects to a board already waiting for its resume says what is needed"
