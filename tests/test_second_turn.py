"""The second turn of a badge-less visit against the real firmware core (seagr-fwsim over a pty): the reply heard after
the neutral phrase, the follow-up GREET with the first turn's alpha/beta/tone, its phrase, and its end when the visitor
leaves; the ScriptedListener below stands for the session's Listener (listening/listener.py) and keeps to its listen()
contract."""
from __future__ import annotations

import threading
import time

import pytest
from orchestration import run_orchestrator
from polling import wait_until

from seagr import _protocol as P
from seagr.greeting.culture import Catalogue
from seagr.listening.recogniser import Heard
from seagr.records.log import InteractionLog, read_log
from seagr.session.orchestrator import Orchestrator
from seagr.session.settings import Settings
from seagr.sim.simulator import Simulator, exists
from seagr.speech import Speaker

needs_fwsim = pytest.mark.skipif(not exists("native"), reason="build/native/seagr-fwsim is not built (make sim)")


class ScriptedListener:
    """Stands for the Listener in these tests: listen(window_s, not_before_s, done) as the contract says, done() called
    exactly once on a thread of its own, after_s after the window opened, with the next scripted reply (text, language,
    confidence) or None for silence."""

    def __init__(self, *replies, after_s: float = 0.3) -> None:
        self.replies, self.after_s = list(replies), after_s
        self.windows: list[tuple[float, float, float]] = []  # (opened at, window_s, not_before_s)
        self.answered = threading.Event()

    def listen(self, window_s: float, not_before_s: float, done) -> None:
        self.windows.append((time.monotonic(), window_s, not_before_s))
        reply = self.replies.pop(0)

        def answer() -> None:
            time.sleep(self.after_s)  # the visitor speaking (or the window passing in silence)
            if reply is None:
                done(None, "silence", None)
            else:
                text, language, confidence = reply
                done(Heard(text=text, language=language, language_p=0.9, confidence=confidence, speech_ms=600.0,
                           recognise_ms=250.0), "heard", time.monotonic() - 0.02)
            self.answered.set()
        threading.Thread(target=answer, daemon=True).start()


def scenario(tmp_path, stand_ms: int, visitors: int = 1) -> str:
    """Visitors walking in to 1.4 m one after the other, standing stand_ms, then leaving."""
    lines, t = ["0 distance 3900"], 300
    for _ in range(visitors):
        lines += [f"{t} walk 1400 600", f"{t + 600 + stand_ms} walk 3800 500", f"{t + 1100 + stand_ms} distance 3900"]
        t += 3000 + stand_ms
    lines.append(f"{t} quit")
    path = tmp_path / "walk.txt"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return str(path)


def visit(tmp_path, listener, stand_ms=9000, visitors=1, speaker=True, until=None):
    """Badge-less visitors (no camera) against seagr-fwsim; the log's records once every visitor has left and until()."""
    log = InteractionLog(tmp_path / "log.jsonl")
    speak = Speaker(tmp_path / "speech") if speaker else None
    with Simulator("native", scenario=scenario(tmp_path, stand_ms, visitors)) as sim:
        orch, _ = run_orchestrator(
            sim.pty, lambda link: Orchestrator(link, None, None, Catalogue.default(), None, log, Settings(),
                                               speaker=speak, echo=lambda s: None, listener=listener),
            until_left=visitors, until=until, timeout_s=30.0 + visitors * stand_ms / 1000.0)
    log.close()
    return orch, read_log(tmp_path / "log.jsonl")


def kinds(records):
    """Each record's kind, an event's name for board events."""
    return [r["event"] if r["kind"] == "event" else r["kind"] for r in records]


@needs_fwsim
def test_a_japanese_reply_gets_the_bow_and_the_japanese_phrase(tmp_path):
    listener = ScriptedListener(("こんにちは", "ja", 0.92))
    orch, records = visit(tmp_path, listener, until=lambda o: o.summary.spoken >= 2)
    (reply,) = [r for r in records if r["kind"] == "reply"]
    assert reply["source"] == "speech" and reply["culture"] == "japan" and reply["phrase_id"] == "ja/konnichiwa"
    assert "text" not in reply and "こんにちは" not in str(reply), "the outcome only, never the transcript"
    (turn,) = [r for r in records if r["kind"] == "second_turn"]
    assert turn["outcome"] == "matched" and turn["greet_sent"] and turn["culture"] == "japan" and turn["gesture"] == "bow"
    # inside the board's follow-up window (how fast it is on a quiet machine is make bench-listen's to measure)
    assert 0 < turn["reply_end_to_greet_ms"] < P.CONFIG_SPECS[P.ConfigKey.FOLLOWUP_MS].default
    first = next(r for r in records if r["kind"] == "greet")
    speeches = [r for r in records if r["kind"] == "speech"]
    assert speeches[0]["phrase"] == "Hello, and welcome" and speeches[1]["phrase"] == "こんにちは"
    (window,) = listener.windows
    assert window[1] == Settings().reply_window_ms / 1000.0
    assert window[2] * 1000.0 >= speeches[0]["mono_ms"] - 1, "the window opens after the robot's own phrase"
    k = kinds(records)
    started = [i for i, x in enumerate(k) if x == "gesture_started"]
    assert k.index("speech") < k.index("reply") < k.index("second_turn") < started[1] < len(k) - 1 - k[::-1].index("speech")
    assert records[started[1]]["detail"] == "bow"
    (d,) = orch.summary.decisions
    assert d.selection.culture.key == "neutral" and first["alpha_q15"] == d.affect.alpha_q15
    assert orch.summary.fold.summary()["second_turns"] == {"matched": 1}


@needs_fwsim
def test_a_reply_not_understood_gets_the_warm_neutral_phrase_and_silence_none(tmp_path):
    listener = ScriptedListener(("Where is the coffee machine?", "en", 0.88), None)
    orch, records = visit(tmp_path, listener, visitors=2, stand_ms=7000, speaker=False,
                          until=lambda o: sum(o.summary.fold.second_turns.values()) >= 2)
    unsure, silence = [r for r in records if r["kind"] == "second_turn"]
    assert unsure["outcome"] == "unsure" and unsure["greet_sent"] and unsure["culture"] == "neutral"
    assert unsure["gesture"] == "verbal" and unsure["phrase"] != "Hello, and welcome"
    assert silence["outcome"] == "silence" and not silence["greet_sent"]
    replies = [r for r in records if r["kind"] == "reply"]
    assert [r["culture"] for r in replies] == [None, None] and replies[1]["rule"] == "silence", replies
    assert "coffee" not in str(replies), "the outcome only, never the transcript"
    done = [r for r in records if r.get("event") == "gesture_done"]
    assert listener.windows[0][2] * 1000.0 >= done[0]["mono_ms"] - 1, "voice off: the window opens at gesture_done"
    assert orch.summary.fold.summary()["second_turns"] == {"unsure": 1, "silence": 1}


@needs_fwsim
def test_a_visitor_who_leaves_ends_the_turn_and_the_next_is_greeted_without_waiting(tmp_path):
    listener = ScriptedListener(("こんにちは", "ja", 0.9), None, after_s=6.0)
    # the loop runs on until the late reply has come: it is seen, and dropped
    orch, records = visit(tmp_path, listener, visitors=2, stand_ms=1500, speaker=False,
                          until=lambda o: sum(o.summary.fold.second_turns.values()) >= 2 and listener.answered.is_set())
    turns = [r for r in records if r["kind"] == "second_turn"]
    assert [t["outcome"] for t in turns] == ["left", "left"] and not any(t["greet_sent"] for t in turns)
    assert not [r for r in records if r["kind"] == "reply"], "a reply after the visit's end is dropped"
    assert orch.summary.greeted == 2, "the second visitor's greeting did not wait for the listener"


@needs_fwsim
def test_a_board_gone_during_the_window_ends_the_turn_as_link_down(tmp_path):
    listener = ScriptedListener(("こんにちは", "ja", 0.9), after_s=4.0)
    path = tmp_path / "walk.txt"
    path.write_text("0 distance 3900\n300 walk 1400 600\n3500 quit\n", encoding="utf-8")  # gone mid-window
    log = InteractionLog(tmp_path / "log.jsonl")
    with Simulator("native", scenario=path) as sim:
        orch, _ = run_orchestrator(
            sim.pty, lambda link: Orchestrator(link, None, None, Catalogue.default(), None, log, Settings(),
                                               echo=lambda s: None, listener=listener),
            until=lambda o: sum(o.summary.fold.second_turns.values()) >= 1 and listener.answered.is_set(),
            timeout_s=30.0)  # the loop runs on until the late reply has come: it is seen, and dropped
    log.close()
    records = read_log(tmp_path / "log.jsonl")
    (turn,) = [r for r in records if r["kind"] == "second_turn"]
    assert turn["outcome"] == "link_down" and not turn["greet_sent"]
    assert not [r for r in records if r["kind"] == "reply"], "the reply after the link's loss is dropped"


@needs_fwsim
def test_a_visitor_who_comes_too_close_after_the_first_gesture_ends_the_turn(tmp_path):
    """too_close closes the board's follow-up window: the turn ends so, and no GREET is sent to be NACKed."""
    listener = ScriptedListener(("こんにちは", "ja", 0.9), after_s=3.0)
    path = tmp_path / "walk.txt"  # in at 1.4 m, greeted (nod 0.5 s), then steps in to 0.3 m while the reply is heard
    path.write_text("0 distance 3900\n300 walk 1400 600\n2400 walk 300 200\n6000 walk 3800 500\n"
                    "6600 distance 3900\n8000 quit\n", encoding="utf-8")
    log = InteractionLog(tmp_path / "log.jsonl")
    with Simulator("native", scenario=path) as sim:
        orch, _ = run_orchestrator(
            sim.pty, lambda link: Orchestrator(link, None, None, Catalogue.default(), None, log, Settings(),
                                               echo=lambda s: None, listener=listener),
            until=lambda o: sum(o.summary.fold.second_turns.values()) >= 1, timeout_s=30.0)
    assert wait_until(listener.answered.is_set, 10.0)
    log.close()
    records = read_log(tmp_path / "log.jsonl")
    assert [r["event"] for r in records if r["kind"] == "event"].index("gesture_done") < \
        [r["event"] for r in records if r["kind"] == "event"].index("too_close")
    (turn,) = [r for r in records if r["kind"] == "second_turn"]
    assert turn["outcome"] == "too_close" and not turn["greet_sent"]
    assert orch.summary.greeted == 1


def test_a_first_greet_after_the_boards_own_greeting_is_never_sent():
    """A first GREET decided after the board's fallback (or its host timeout) would be taken as the follow-up."""
    orch = Orchestrator(None, None, None, Catalogue.default(), None, None, Settings(), echo=None)
    assert orch._board_greeted_on_its_own(time.monotonic() * 1000.0) is None
    orch._fallback_ms = time.monotonic() * 1000.0
    assert "greeted on its own (fallback)" in orch._board_greeted_on_its_own(orch._fallback_ms - 1500.0)
    assert orch._board_greeted_on_its_own(orch._fallback_ms + 1.0) is None, "an earlier visit's fallback"
    orch._fallback_ms, orch.host_timeout_ms = float("-inf"), 1500.0
    assert "past the board's host_timeout_ms" in orch._board_greeted_on_its_own(time.monotonic() * 1000.0 - 1600.0)


def test_a_board_window_shorter_than_the_reply_window_is_said_at_link_up():
    orch = Orchestrator(None, None, None, Catalogue.default(), None, None, Settings(), echo=None,
                        listener=ScriptedListener())
    assert orch.turns.possible and orch.turns.window_problem(P.CONFIG_SPECS[P.ConfigKey.FOLLOWUP_MS].default) is None
    assert "followup_ms 0" in orch.turns.window_problem(0)
    assert "late replies will be refused" in orch.turns.window_problem(3500)


@needs_fwsim
def test_a_bow_seen_in_the_window_is_answered_without_a_microphone(tmp_path):
    """The real tracker (BlazeFace's keypoints) on a camera showing a real photo whose head bows (bow_support's warp)
    once the first greeting's gesture is done: the gesture path alone answers the visitor."""
    from bow_support import _bump, turned_photo
    from perception_support import scene_640x480

    from seagr import records as R
    from seagr.session.camera import LatestImage
    from seagr.session.perceiver import Perception
    bow_from: list[float] = []

    def camera():
        """15 images a second: the visitor facing the robot, bowing 30 degrees from bow_from."""
        while True:
            pitch = 30.0 * _bump(time.monotonic() - bow_from[0], 0.3, 0.5, 0.8, 0.6) if bow_from else 0.0
            yield scene_640x480(turned_photo(round(pitch * 2) / 2, 0.0), 1.0, 64, 20)
            time.sleep(1 / 15)

    def first_done(rec):
        """The bow starts when the neutral greeting's gesture is done (the window opens then, the voice off)."""
        if isinstance(rec, R.BoardEvent) and rec.event == "gesture_done" and not bow_from:
            bow_from.append(time.monotonic())
    images = LatestImage(camera())
    log = InteractionLog(tmp_path / "log.jsonl")
    try:
        with Simulator("native", scenario=scenario(tmp_path, 9000)) as sim:
            def make(link):
                orch = Orchestrator(link, images, None, Catalogue.default(), Perception("blazeface"), log, Settings(),
                                    echo=lambda s: None)
                orch.bus.subscribe("bow", first_done, inline=True)
                return orch
            orch, _ = run_orchestrator(sim.pty, make, until_left=1, timeout_s=60.0)
    finally:
        images.stop()
        log.close()
    records = read_log(tmp_path / "log.jsonl")
    (reply,) = [r for r in records if r["kind"] == "reply"]
    assert reply["source"] == "gesture" and reply["phrase_id"] == "bow" and reply["culture"], reply
    (turn,) = [r for r in records if r["kind"] == "second_turn"]
    assert turn["outcome"] == "matched" and turn["greet_sent"] and turn["culture"] == reply["culture"], turn
    assert [r["detail"] for r in records if r.get("event") == "gesture_started"][1] == turn["gesture"]


def test_only_a_visitor_without_a_usable_badge_is_asked():
    from seagr.greeting.decide import decide
    from seagr.greeting.registry import Attendee
    from seagr.session.second_turn import wants_second_turn
    catalogue = Catalogue.default()

    def asked(nationality, preference=None) -> bool:
        attendee = Attendee(badge_id="B-1", nationality=nationality, preferred_language=None,
                            greeting_preference=preference, face_analysis_consent=False)
        return wants_second_turn(decide(attendee, "consent", None, catalogue, "en"), attendee)
    assert wants_second_turn(decide(None, "consent", None, catalogue, "en"), None), "no badge, or one not registered"
    assert asked(None), "no nationality: the neutral culture"
    assert asked("AQ"), "a country the catalogue has no culture for"
    assert not asked("JP"), "the badge gives the culture"
    assert not asked(None, P.Gesture.STILL), "the attendee asked for no gestures"


def test_both_turns_are_told_by_the_terminal_counted_by_the_report_and_shown_in_the_console(tmp_path, capsys):
    import json

    from seagr import records as R
    from seagr.cli import main
    from seagr.console.state import ConsoleState
    from seagr.records.summary import SummaryFold
    from seagr.records.terminal import TerminalLines
    bus, lines = R.RecordBus(), []
    fold = SummaryFold()
    bus.subscribe("summary", fold.add_record, inline=True)
    state = ConsoleState(fold)
    bus.subscribe("console", state.add, inline=True)
    bus.subscribe("terminal", TerminalLines(lines.append), inline=True)
    log = InteractionLog(tmp_path / "log.jsonl")
    log.attach(bus)
    bus.publish(R.Microphone(state="failed", device="microphone 2", reason="no such device"))
    for reply, turn in [
            (R.ReplyHeard(source="speech", language="ja", phrase_id="ja/konnichiwa", culture="japan", confidence=0.91,
                          latency_ms=310.0, rule="japan's reply"),
             R.SecondTurn(outcome="matched", culture="japan", culture_id=1, gesture="bow", phrase_language="ja",
                          phrase="こんにちは", reply_end_to_greet_ms=420.0, greet_sent=True)),
            (R.ReplyHeard(source="speech", language="en", confidence=0.7, rule="no greeting"),
             R.SecondTurn(outcome="unsure", culture="neutral", gesture="verbal", phrase_language="en",
                          phrase="Lovely to have you here", reply_end_to_greet_ms=380.0, greet_sent=True)),
            (R.ReplyHeard(source="none", rule="silence"), R.SecondTurn(outcome="silence")),
            (None, R.SecondTurn(outcome="left")),
            (None, R.SecondTurn(outcome="nacked: wrong_state", culture="japan", gesture="bow"))]:
        bus.publish(R.DecisionMade(culture="neutral", gesture="nod", alpha=0.85, beta=0.85, tone="normal"))
        bus.publish(R.GreetSent(greet_ms=3.0))
        if reply is not None:
            bus.publish(reply)
        bus.publish(turn)
    bus.close()
    log.close()
    said = "\n".join(lines)
    assert "microphone failed: microphone 2 (no such device); greeting goes on (first turn only)" in said
    assert state.snapshot()["notices"][0].endswith("microphone failed: no such device")
    assert "reply speech: ja/konnichiwa (ja), confidence 0.91, known 310 ms after it ended -> culture japan" in said
    assert "second turn matched: culture japan -> gesture bow, phrase 'こんにちは' (ja); follow-up GREET sent 420 ms" in said
    assert "reply: none (silence)" in said and "second turn silence: none (no reply heard)" in said
    assert "second turn left: none (the visitor left first)" in said
    assert "second turn nacked: wrong_state: the follow-up GREET (japan, bow) was not taken" in said
    s = fold.summary()
    assert s["second_turns"] == {"matched": 1, "unsure": 1, "silence": 1, "left": 1, "nacked": 1}
    assert s["second_greets"] == 2 and s["replies"] == {"speech": 2, "none": 1} and s["greets_sent"] == 5
    feed = state.snapshot()["feed"]
    assert [f["turn"] for f in feed] == [2, 1] * 5
    matched = feed[8]
    assert matched["culture"] == "japan" and matched["gesture"] == "bow" and matched["latency_ms"] == 420.0
    assert matched["alpha"] == 0.85 and "ja/konnichiwa" in matched["reply"] and "matched" in matched["outcome"]
    assert main(["report", str(tmp_path / "log.jsonl"), "--json", "--no-png"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["summary"]["second_turns"]["matched"] == 1 and doc["summary"]["second_turns"]["nacked"] == 1
    assert [v["second_turn"] for v in doc["visits"]] == ["matched: japan bow", "unsure: neutral verbal", "silence",
                                                         "left", "nacked"]
    assert main(["report", str(tmp_path / "log.jsonl"), "--no-png"]) == 0
    table = capsys.readouterr().out
    assert "second turns (badge-less visitors)" in table and "matched 1" in table and "matched: japan bow" in table


@needs_fwsim
def test_the_demo_answers_konnichiwa_with_a_bow_and_a_reply_not_understood_with_the_neutral_second_turn(tmp_path):
    """seagr-host demo end to end: seagr-fwsim, the scene's camera and perception, the replies made by espeak-ng now and
    replayed with --audio into the real Listener and Whisper; its log and its end summary show both second turns."""
    import subprocess
    import sys
    from pathlib import Path
    out = tmp_path / "demo"
    p = subprocess.run([str(Path(sys.executable).parent / "seagr-host"), "demo", "--out", str(out)],
                       capture_output=True, text=True, timeout=400)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "Traceback" not in p.stdout + p.stderr
    records = read_log(out / "interaction.jsonl")
    replies = [r for r in records if r["kind"] == "reply"]
    turns = [r for r in records if r["kind"] == "second_turn"]
    assert len(turns) == 3, turns  # visitors 3, 4 and 5 have no badge
    konnichiwa, coffee, quiet = turns
    assert replies[0]["source"] == "speech" and replies[0]["culture"] == "japan", replies
    assert konnichiwa["outcome"] == "matched" and konnichiwa["greet_sent"] and konnichiwa["gesture"] == "bow"
    assert konnichiwa["phrase_language"] == "ja" and konnichiwa["reply_end_to_greet_ms"] > 0
    assert replies[1]["culture"] is None, replies
    assert coffee["outcome"] == "unsure" and coffee["greet_sent"] and coffee["culture"] == "neutral"
    assert quiet["outcome"] in ("silence", "aborted", "left") and not quiet["greet_sent"], quiet
    started = [r["detail"] for r in records if r.get("event") == "gesture_started"]
    assert started.count("bow") == 2, started  # visitor 1 (a Japanese badge) and visitor 3's second turn
    spoken = [r["phrase"] for r in records if r["kind"] == "speech"]
    assert spoken.count("こんにちは") == 2 and coffee["phrase"] in spoken
    assert "coffee" not in (out / "interaction.jsonl").read_text(encoding="utf-8"), "no transcript in the log"
    assert "second turn 1: matched: heard ja/konnichiwa" in p.stdout and "second turn 2: unsure" in p.stdout
    assert "second turns (badge-less visitors)" in p.stdout and "matched 1" in p.stdout
    assert not list(out.rglob("*-visitor-*.wav")), "the replies were made in a temporary folder, not kept"
