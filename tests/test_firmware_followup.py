"""The follow-up GREET of the second turn (PROTOCOL.md "Commands with their own rules"): one per visit within followup_ms of the greeting's gesture_done, the visitor still there; pre-empted like any gesture (written once, run on the native core and on the AVR binary: tests/board.py); its window's edges and episodes before it on the native core."""
from __future__ import annotations

import pytest
from board import NEUTRAL_US
from fwsim import FAULT_NONE, FAULT_STUCK, Sim

from seagr import _protocol as P

G = P.GateState
E = P.EventKind
K = P.ConfigKey
S = P.Servo
R = P.NackReason
FOLLOWUP_MS = P.CONFIG_SPECS[K.FOLLOWUP_MS].default
HOST_TIMEOUT_MS = P.CONFIG_SPECS[K.HOST_TIMEOUT_MS].default
LEAVE_MS = P.CONFIG_SPECS[K.LEAVE_MS].default
REACH_MM = P.CONFIG_SPECS[K.D_MAX_MM].default + P.CONFIG_SPECS[K.HYSTERESIS_MM].default  # beyond it: leaving
ARRIVE = "0 distance 3500\n80 distance 1500\n"  # the visitor arrives after the first ping (one inside at boot is not greeted)

NOD = P.Greet(culture_id=0, gesture=P.Gesture.DEFAULT, alpha_q15=P.Q15_ONE, beta_q15=P.Q15_ONE, tone=0)  # 500 ms
BOW = P.Greet(culture_id=1, gesture=P.Gesture.DEFAULT, alpha_q15=P.Q15_ONE, beta_q15=P.Q15_ONE, tone=0)  # japan's bow
HANDSHAKE = P.Greet(culture_id=3, gesture=P.Gesture.DEFAULT, alpha_q15=P.Q15_ONE, beta_q15=P.Q15_ONE, tone=0)  # 2 s


def is_ack(answer) -> bool:
    return isinstance(answer, P.Ack)


def wrong_state(answer) -> bool:
    return isinstance(answer, P.Nack) and answer.reason == R.WRONG_STATE


def greeted(open_board, scenario: str = ARRIVE, **config: int):
    """A board whose host greeted the visitor (a nod) and saw its gesture_done; config: key name -> value set first."""
    board = open_board(scenario)
    board.hello()
    for name, value in config.items():
        assert is_ack(board.config_set(K[name.upper()], 0, value))
    board.wait_event(E.ZONE_ENTERED, 2000)
    assert is_ack(board.request(NOD))
    return board, board.wait_event(E.GESTURE_DONE, 2000)


def after(event: P.Event):
    """A condition for wait_event: an event later than this one."""
    return lambda e: e.time_ms > event.time_ms


# --- on both boards -----------------------------------------------------------------------------

def test_one_follow_up_greet_within_the_window_and_no_second(open_board):
    """After the nod's gesture_done the host answers the visitor's reply with a bow: ACK, gesture_started and
    gesture_done as for any greeting, counted in greetings; a second follow-up in the same visit gets wrong_state."""
    board, done = greeted(open_board)
    assert done.gate_state == G.DONE
    answer = board.request(BOW)
    assert is_ack(answer), answer
    started = board.wait_event(E.GESTURE_STARTED, 100, after(done))
    assert started.detail == P.Gesture.BOW and started.gate_state == G.GREETING
    assert started.time_ms - done.time_ms < FOLLOWUP_MS
    second_done = board.wait_event(E.GESTURE_DONE, 2500, after(started))
    assert second_done.detail == P.Gesture.BOW and second_done.gate_state == G.DONE
    assert wrong_state(board.request(NOD)), "a second follow-up in one visit"
    status = board.status()
    assert (status.gate_state, status.greetings, status.fallbacks) == (G.DONE, 2, 0)
    assert len(board.events(E.GESTURE_STARTED)) == 2 and not board.events(E.GESTURE_ABORTED)


@pytest.mark.parametrize("followup_ms", [0, 400], ids=["followup_ms=0", "after the window"])
def test_no_follow_up_after_the_window_or_with_followup_ms_0(open_board, followup_ms):
    board, done = greeted(open_board, followup_ms=followup_ms)
    board.advance(followup_ms + 50)  # simulated time
    answer = board.request(BOW)
    assert wrong_state(answer), answer
    status = board.status()
    assert (status.gate_state, status.greetings) == (G.DONE, 1)
    assert len(board.events(E.GESTURE_STARTED)) == 1


def test_no_follow_up_once_the_visitor_begins_to_leave(open_board):
    """The visitor steps beyond d_max + hysteresis after the nod: no follow-up, and none when they come back
    before their visit ends (every filtered reading since gesture_done must have had them inside)."""
    board, _done = greeted(open_board, leave_ms=10_000)  # a long leave_ms: coming back in time on a busy machine too
    board.distance(3500)
    board.advance(300)  # the 5-reading median follows in 3 pings (<= 105 ms)
    assert board.status().distance_mm > REACH_MM
    assert wrong_state(board.request(BOW)), "a follow-up while the visitor was leaving"
    board.distance(1500)
    board.advance(300)
    back = board.status()
    assert back.gate_state == G.DONE and abs(back.distance_mm - 1500) <= 10 and not board.events(E.ZONE_LEFT)
    assert wrong_state(board.request(BOW)), "a follow-up after a leave had begun"
    assert len(board.events(E.GESTURE_STARTED)) == 1


def test_no_follow_up_after_an_aborted_greeting(open_board):
    """The greeting is cut short by a step-back: the visit is greeted (done once clear), with no follow-up and no fallback."""
    board = open_board(ARRIVE)
    board.hello()
    board.wait_event(E.ZONE_ENTERED, 2000)
    assert is_ack(board.request(HANDSHAKE))
    started = board.wait_event(E.GESTURE_STARTED, 100)
    board.distance(300)
    board.wait_event(E.GESTURE_ABORTED, 500, after(started))
    board.distance(1500)
    clear = board.wait_event(E.CLEAR, 1000)
    assert clear.gate_state == G.DONE
    assert wrong_state(board.request(BOW)), "a follow-up after an aborted greeting"
    board.advance(HOST_TIMEOUT_MS + 200)
    status = board.status()
    assert (status.gate_state, status.greetings, status.fallbacks) == (G.DONE, 1, 0)
    assert not board.events(E.GESTURE_DONE)


def test_a_step_back_pre_empts_the_follow_up_and_the_visit_stays_greeted(open_board):
    board, done = greeted(open_board)
    assert is_ack(board.request(HANDSHAKE))
    started = board.wait_event(E.GESTURE_STARTED, 100, after(done))
    board.advance(300)
    t_cross = board.distance(300)
    too_close = board.wait_event(E.TOO_CLOSE, 500, after(started))
    aborted = board.wait_event(E.GESTURE_ABORTED, 0, after(started))
    assert aborted.detail == P.Gesture.HANDSHAKE and too_close.time_ms - t_cross <= 100 + board.clock_slack_ms
    board.advance_until(lambda: board.servo_us(S.TORSO) < NEUTRAL_US - 100, 500)  # leaning back
    board.distance(1500)
    clear = board.wait_event(E.CLEAR, 1000)
    assert clear.gate_state == G.DONE, "the visit must stay greeted, never engaged again"
    board.advance(HOST_TIMEOUT_MS + 200)  # no fallback: the gate is done, not engaged
    assert wrong_state(board.request(BOW))
    status = board.status()
    assert (status.gate_state, status.greetings, status.fallbacks, status.step_backs) == (G.DONE, 2, 0, 1)
    assert len(board.events(E.GESTURE_DONE)) == 1


def test_stop_during_the_follow_up_holds_it_and_resume_returns_to_done(open_board):
    board, done = greeted(open_board)
    assert is_ack(board.request(HANDSHAKE))
    started = board.wait_event(E.GESTURE_STARTED, 100, after(done))
    board.advance_until(lambda: board.servo_us(S.RIGHT_SHOULDER) > NEUTRAL_US + 100, 1000)  # the arm is out
    assert is_ack(board.request(P.Stop()))
    stopped = board.wait_event(E.STOPPED, 100, after(started))
    assert board.wait_event(E.GESTURE_ABORTED, 0, after(started)).detail == P.Gesture.HANDSHAKE
    assert stopped.gate_state == G.STOPPED
    board.advance(100)  # a frame already on its way may land
    held = board.servo_us(S.RIGHT_SHOULDER)
    board.advance(500)
    assert abs(board.servo_us(S.RIGHT_SHOULDER) - held) <= board.jitter_us and held > NEUTRAL_US + 100
    assert is_ack(board.request(P.Resume()))
    assert board.wait_event(E.RESUMED, 100).gate_state == G.DONE
    assert wrong_state(board.request(BOW))
    board.advance(HOST_TIMEOUT_MS + 200)
    status = board.status()
    assert (status.gate_state, status.greetings, status.fallbacks) == (G.DONE, 2, 0)


def test_a_follow_up_after_the_fallback_and_no_second_fallback(open_board):
    """The host comes online only after the offline fallback's nod: its follow-up is accepted (the window opens at
    any greeting's gesture_done), and the fallback is never repeated, nor follows the follow-up."""
    board = open_board(ARRIVE)
    fallback = board.wait_event(E.FALLBACK_USED, 2000)
    assert fallback.detail == P.FallbackReason.NO_HOST
    done = board.wait_event(E.GESTURE_DONE, 1500)
    board.hello()
    assert is_ack(board.request(BOW))
    started = board.wait_event(E.GESTURE_STARTED, 100, after(done))
    board.wait_event(E.GESTURE_DONE, 2500, after(started))
    board.advance(HOST_TIMEOUT_MS + 200)
    status = board.status()
    assert (status.gate_state, status.greetings, status.fallbacks) == (G.DONE, 1, 1)
    assert len(board.events(E.FALLBACK_USED)) == 1 and len(board.events(E.GESTURE_STARTED)) == 2


# --- native only: the window's edges to the millisecond and episodes between gesture_done and the follow-up

def greeted_sim(followup_ms: int = FOLLOWUP_MS) -> tuple[Sim, int]:
    """A simulated board whose host greeted the visitor with a nod; the us of its gesture_done (greeting -> done)."""
    sim = Sim()
    sim.hello()
    if followup_ms != FOLLOWUP_MS:
        sim.command(P.ConfigSet(K.FOLLOWUP_MS, 0, followup_ms))
    sim.engage()
    sim.command(NOD)
    sim.run_until(lambda: sim.gate() == G.DONE, 1000, step_ms=1)
    return sim, next(t for t, frm, to in sim.transitions if (frm, to) == (G.GREETING, G.DONE))


def greet_answer(sim: Sim, msg: P.Message = BOW) -> P.Message:
    start = len(sim.frames)
    seq = sim.send(msg)
    sim.advance_ms(5)
    (answer,) = sim.answer_to(seq, msg.ID, start)
    return answer


@pytest.mark.parametrize("followup_ms", [FOLLOWUP_MS, 250])
def test_the_window_is_followup_ms_from_gesture_done(followup_ms):
    for offset_ms, accepted in ((-5, True), (1, False)):
        sim, done_us = greeted_sim(followup_ms)
        sim.run((done_us - sim.now_us) / 1000 + followup_ms + offset_ms, heartbeat_ms=100)
        assert is_ack(greet_answer(sim)) == accepted, (followup_ms, offset_ms)
        assert len(sim.events(E.GESTURE_STARTED)) == 1 + accepted


def test_a_lowered_followup_ms_closes_the_window_at_once():
    sim, _done_us = greeted_sim()
    sim.run(500)
    sim.command(P.ConfigSet(K.FOLLOWUP_MS, 0, 400))  # the value in force decides: 500 ms have passed
    sim.command(P.ConfigSet(K.FOLLOWUP_MS, 0, FOLLOWUP_MS))  # and a window once closed stays closed
    assert wrong_state(greet_answer(sim))


@pytest.mark.parametrize("episode", ["step-back", "stop", "estop", "sonar fault"])
def test_an_episode_between_gesture_done_and_the_follow_up_closes_the_window(episode):
    """Anything that takes the gate out of done after the nod (the visitor too close, STOP, the e-stop, a sonar
    fault) leaves no follow-up for that visit, although the gate is back in done and the window's time runs still."""
    sim, _done_us = greeted_sim()
    if episode == "step-back":
        sim.distance(300)
        sim.run_until(lambda: sim.events(E.TOO_CLOSE), 300)
        sim.distance(1500)
        sim.run_until(lambda: sim.events(E.CLEAR), 1000)
    elif episode == "stop":
        sim.command(P.Stop())
        sim.command(P.Resume())
    elif episode == "estop":
        sim.estop(False)
        sim.run(100)
        sim.estop(True)
        sim.run_until(lambda: sim.events(E.ESTOP_RELEASED), 1500)
        sim.command(P.Resume())
    else:
        sim.fault(FAULT_STUCK)
        sim.run_until(lambda: sim.events(E.SENSOR_FAULT), 500)
        sim.fault(FAULT_NONE)
        sim.run_until(lambda: sim.events(E.SENSOR_OK), 500)
    sim.run(200)
    assert sim.gate() == G.DONE
    assert wrong_state(greet_answer(sim))
    assert len(sim.events(E.GESTURE_STARTED)) == 1


def test_the_next_visit_has_its_greeting_and_follow_up_again():
    sim, _done_us = greeted_sim()
    assert is_ack(greet_answer(sim))
    sim.run_until(lambda: sim.gate() == G.DONE, 3000)
    sim.distance(3500)
    sim.run_until(lambda: sim.events(E.ZONE_LEFT), LEAVE_MS + 500)
    sim.engage()
    sim.command(NOD)
    sim.run_until(lambda: len(sim.events(E.GESTURE_DONE)) == 3, 1000)
    assert is_ack(greet_answer(sim))
    sim.run_until(lambda: len(sim.events(E.GESTURE_DONE)) == 4, 3000)
    assert wrong_state(greet_answer(sim))
    assert sim.status().greetings == 4 and sim.problem("refused_transition") == 0


def test_a_bad_follow_up_is_nacked_for_its_field_and_the_window_stays_open():
    """Validated like any GREET: a bad field is NACKed for the field and uses nothing up; a good one then runs."""
    sim, _done_us = greeted_sim()
    bad = P.Greet(culture_id=len(P.CULTURES), gesture=0, alpha_q15=P.Q15_ONE, beta_q15=P.Q15_ONE, tone=0)
    assert greet_answer(sim, bad).reason == R.BAD_CULTURE
    assert greet_answer(sim, P.Greet(0, P.Gesture.STEP_BACK, P.Q15_ONE, P.Q15_ONE, 0)).reason == R.BAD_GESTURE
    assert greet_answer(sim, P.Greet(0, 0, 0, P.Q15_ONE, 0)).reason == R.BAD_ALPHA
    assert is_ack(greet_answer(sim))
    assert [e.detail for e in sim.events(E.GESTURE_STARTED)] == [P.Gesture.NOD, P.Gesture.BOW]
