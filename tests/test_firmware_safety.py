"""Safety: the D7 e-stop loop, one greeting per visit from boot, the slew limit (written once, run on the native core and on the AVR binary: tests/board.py); saves that survive a reset at any instant and the slew limit on every path, on the native core."""
from __future__ import annotations

import random

import pytest
from board import NEUTRAL_US
from fwsim import EEPROM_WRITE_US, FAULT_NOECHO, FRAME_US, Sim

from seagr import _protocol as P
from seagr.board.frame import encode_message

G = P.GateState
E = P.EventKind
K = P.ConfigKey
R = P.NackReason
JOINTS = range(P.Servo.BASE)  # every channel but the base drive
SLEW = P.CONFIG_SPECS[K.SLEW_US_PER_PERIOD].default
HANDSHAKE = P.Greet(culture_id=3, gesture=0, alpha_q15=P.Q15_ONE, beta_q15=P.Q15_ONE, tone=0)


def joint_changes(sim: Sim, after_us: int = 0) -> list[tuple[int, int, int]]:
    return [(t, ch, us) for t, ch, us in sim.servo_events if ch in JOINTS and t > after_us]


def largest_step(sim: Sim, after_us: int = 0) -> int:
    """The largest change of one joint's pulse from one servo frame to the next (first pulses excepted)."""
    last: dict[int, int] = {}
    worst = 0
    for t, ch, us in sim.servo_events:
        if ch in JOINTS:
            if t > after_us and last.get(ch):
                worst = max(worst, abs(us - last[ch]))
            last[ch] = us
    return worst


def get(sim: Sim, key: int, index: int = 0) -> int:
    start = len(sim.frames)
    sim.command(P.ConfigGet(key, index))
    return sim.of_type(P.Config, start)[-1].value


# --- on both boards -----------------------------------------------------------------------------

T_OPEN = 580  # the e-stop scenario: the loop opens while the fallback nod goes down (about 484-904 ms)
T_CLOSE, T_BREAK = 2000, 2700  # closed, then a 3 ms break (shorter than the debounce) restarts the release time
T_RELEASE = T_BREAK + 3 + P.ESTOP_RELEASE_MS
T_LEAVE, T_BACK = T_RELEASE + 1000, T_RELEASE + 2500
HOLD_MS = 40  # no joint's pulse changes later than this after the loop opens


def joint_steps(board, after_ms: float = 0, until_ms: float | None = None) -> list[tuple[float, int, int]]:
    """(t_ms, channel, change) of every joint pulse change after after_ms (until until_ms) by more than the board's jitter
    from the pulse held at after_ms."""
    out = []
    for ch in JOINTS:
        series = board.servo_history(ch)
        held = [us for t, us in series if t <= after_ms]
        base = held[-1] if held else NEUTRAL_US
        out += [(t, ch, us - base) for t, us in series
                if after_ms < t and (until_ms is None or t <= until_ms) and abs(us - base) > board.jitter_us]
    return sorted(out)


def largest_board_step(board, after_ms: float = 0) -> int:
    """The largest change of one joint's pulse from one recorded pulse to the next after after_ms."""
    worst = 0
    for ch in JOINTS:
        series = [(t, us) for t, us in board.servo_history(ch) if us]
        worst = max([worst] + [abs(b - a) for (_, a), (t, b) in zip(series, series[1:]) if t > after_ms])
    return worst


def test_estop_latches_holds_and_releases_to_stopped(open_board):
    """A silent host and a visitor greeted by the fallback nod; the loop opens mid-nod: STOP with reason e-stop, every
    joint holds within 40 ms, STATUS says so, RESUME and a CONFIG_SET are refused. The loop closes, breaks for 3 ms
    (which restarts the count) and stays closed: released 1 s later to stopped with resume_needed; RESUME restarts
    (resumed, host), nothing else moves and the visitor still there is not greeted; they leave and come back:
    greeted again, within the slew limit."""
    board = open_board(f"0 distance 3500\n80 distance 1500\n{T_OPEN} estop open\n{T_CLOSE} estop closed\n"
                       f"{T_BREAK} estop open\n{T_BREAK + 3} estop closed\n{T_LEAVE} distance 3500\n"
                       f"{T_BACK} distance 1500\n")
    opened = board.wait_event(E.ESTOP_OPEN, T_OPEN + 500)
    during = board.status()
    assert during.flags & P.StatusFlag.ESTOP_OPEN and during.gate_state == G.STOPPED
    assert board.request(P.Resume()).reason == R.STOPPED
    assert board.request(P.ConfigSet(K.SERVO_NEUTRAL_US, P.Servo.HEAD, 1600)).reason == R.STOPPED
    still = board.status()
    assert still.flags & P.StatusFlag.ESTOP_OPEN and still.gate_state == G.STOPPED
    assert still.uptime_ms < T_BREAK, "the checks under the e-stop came too late to mean anything"
    released = board.wait_event(E.ESTOP_RELEASED, T_RELEASE + 500)
    after = board.status()
    assert after.gate_state == G.STOPPED and after.flags & P.StatusFlag.RESUME_NEEDED, after
    assert not after.flags & P.StatusFlag.ESTOP_OPEN
    assert isinstance(board.request(P.Resume()), P.Ack)
    resumed = board.wait_event(E.RESUMED, 500)
    assert resumed.detail == P.ResumeReason.HOST and resumed.time_ms < T_LEAVE
    assert board.status().gate_state == G.DONE  # this visit had its greeting (the nod, cut short)
    back = board.wait_event(E.GESTURE_STARTED, T_BACK + 2000, lambda e: e.time_ms > T_BACK)
    events = board.events()
    names = [E(e.event).name for e in events]
    stopped = [e for e in events if e.event == E.STOPPED]
    assert stopped and stopped[0].detail == P.StopReason.ESTOP, names
    assert board.wait_event(E.GESTURE_ABORTED, 0).detail == P.Gesture.NOD  # the nod was cut short
    slack = board.clock_slack_ms
    assert T_OPEN - slack <= opened.time_ms <= T_OPEN + P.ESTOP_DEBOUNCE_MS + 2 + slack
    late = joint_steps(board, T_OPEN + HOLD_MS, released.time_ms)
    assert not late, f"a joint moved under the e-stop: {late}"
    assert joint_steps(board, T_OPEN - P.SERVO_PERIOD_US / 1000, T_OPEN + HOLD_MS), "the nod should be moving when the loop opens"
    held_us = [us for t, us in board.servo_history(P.Servo.HEAD) if t <= released.time_ms][-1]
    assert abs(held_us - NEUTRAL_US) > board.jitter_us, "held at rest, not where the nod was"
    assert [e.event for e in events].count(E.ESTOP_OPEN) == 1, "the 3 ms break tripped the e-stop"
    assert T_RELEASE - slack <= released.time_ms <= T_RELEASE + 2 + slack
    assert released.gate_state == G.STOPPED
    assert not joint_steps(board, T_OPEN + HOLD_MS, resumed.time_ms), "a joint moved before RESUME"
    assert not [e for e in events if released.time_ms < e.time_ms < T_LEAVE and e.event in (E.GESTURE_STARTED, E.FALLBACK_USED)]
    assert back.detail == P.Gesture.NOD and board.wait_event(E.ZONE_LEFT, 0).time_ms > T_LEAVE
    assert largest_board_step(board, T_OPEN + HOLD_MS) <= SLEW + 2 * board.jitter_us
    board.record("estop", estop_event_ms=opened.time_ms - T_OPEN, estop_release_ms=released.time_ms - (T_BREAK + 3))


def test_estop_open_at_boot_stops_before_anything_moves(open_board):
    """A loop that is open when the board starts stops it before anything moves: only the rest pulses of power-on."""
    board = open_board("0 distance 3500\n0 estop open\n", speed=0)
    board.wait_event(E.ESTOP_OPEN, 1000)
    board.advance(1500)
    status = board.status()
    assert status.gate_state == G.STOPPED and status.flags & P.StatusFlag.ESTOP_OPEN
    assert all(abs(us - NEUTRAL_US) <= board.jitter_us for ch in JOINTS for _, us in board.servo_history(ch))
    assert board.servo_history(P.Servo.HEAD), "no servo pulse at all"


def test_estop_shorter_than_debounce_is_ignored(open_board):
    """The loop opens for half the debounce time in the middle of the fallback nod: no e-stop, the nod finishes."""
    t_open = 700
    board = open_board(f"0 distance 3500\n80 distance 1500\n{t_open} estop open\n"
                       f"{t_open + P.ESTOP_DEBOUNCE_MS // 2} estop closed\n", speed=0)
    done = board.wait_event(E.GESTURE_DONE, 2000)
    assert done.time_ms > t_open
    assert not board.events(E.ESTOP_OPEN) and not board.events(E.GESTURE_ABORTED)
    assert board.status().gate_state == G.DONE


def test_visitor_inside_at_boot_is_not_greeted_until_they_come_back(open_board):
    """The board starts with a visitor at 1.5 m and no host: it sees them (STATUS) but greets nobody, and nothing moves,
    until they leave and come back: then the fallback greets them."""
    board = open_board("0 distance 1500\n4000 distance 3500\n5500 distance 1500\n")  # real time: STATUS before 4 s
    board.advance(1000)
    seen = board.status()
    assert abs(seen.distance_mm - 1500) <= 12 and seen.gate_state == G.IDLE and seen.uptime_ms < 4000, seen
    entered = board.wait_event(E.ZONE_ENTERED, 7500)
    board.wait_event(E.FALLBACK_USED, 100)
    assert entered.time_ms >= 5500, "greeted a visitor who was there at boot"
    early = [E(e.event).name for e in board.events() if e.time_ms < 4000]
    assert "ZONE_ENTERED" not in early and "GESTURE_STARTED" not in early, early
    assert not joint_steps(board, 0, 4000)
    assert len(board.events(E.ZONE_ENTERED)) == 1


def test_calibration_changes_after_a_step_back_are_slew_limited(open_board):
    """A step-back; calibration changes while the torso glides back from the lean, and more (one while the head glides
    to a changed neutral), STOP and RESUME, CONFIG_DEFAULTS: no joint moves more than the slew limit from one frame to
    the next, and every joint ends at the default rest."""
    board = open_board("0 distance 3500\n80 distance 300\n900 distance 3500\n", speed=0)
    board.wait_event(E.CLEAR, 1500)
    for key, value in ((K.SERVO_MIN_US, 1450), (K.SERVO_NEUTRAL_US, 1700)):
        assert isinstance(board.config_set(key, P.Servo.TORSO, value), P.Ack)
    assert isinstance(board.config_set(K.SERVO_NEUTRAL_US, P.Servo.HEAD, 2000), P.Ack)
    board.send(P.Stop())
    assert isinstance(board.request(P.Resume()), P.Ack)
    assert isinstance(board.config_set(K.SERVO_MIN_US, P.Servo.HEAD, 1900), P.Ack)  # while the head glides up
    board.advance(300)
    assert isinstance(board.request(P.ConfigDefaults()), P.Ack)
    board.advance_until(lambda: all(abs(board.servo_us(ch) - NEUTRAL_US) <= board.jitter_us for ch in JOINTS), 2000)
    worst = largest_board_step(board)
    assert worst <= SLEW + 2 * board.jitter_us, worst
    board.record("slew", largest_joint_step_us=worst)


# --- native only: exact instants in virtual time (an e-stop opened at a given microsecond, resets at every half
# --- millisecond of a save), the core's LED level and EEPROM poked through ctypes; too slow or out of reach on simavr

# --- e-stop -----------------------------------------------------------------------------------

def open_loop_during_handshake(sim: Sim) -> int:
    """Engage, start a handshake, open the loop 300 ms into it; returns the instant it opened (us)."""
    sim.engage()
    sim.command(HANDSHAKE)
    sim.run(300)
    assert joint_changes(sim, sim.now_us - 40_000), "the arm should be moving"
    t_open = sim.now_us
    sim.estop(False)
    return t_open


def test_estop_led_blinks_10_hz(sim):
    sim.estop(False)
    sim.run(100)
    levels = []
    for _ in range(100):
        sim.advance_ms(10)
        levels.append(sim.led())
    toggles = sum(a != b for a, b in zip(levels, levels[1:]))
    assert 17 <= toggles <= 21, toggles  # 10 Hz: a change every 50 ms


def test_visitor_back_within_leave_ms_of_an_estop_release_is_not_greeted_twice(sim):
    # the stateful test's case: greeted, e-stop, they step out just before the release and come back
    # before leave_ms has ended their visit: the same visit, no second greeting
    sim.engage()
    sim.command(HANDSHAKE)
    sim.run(2500)
    assert len(sim.events(E.GESTURE_STARTED)) == 1 and sim.gate() == G.DONE
    sim.estop(False)
    sim.run(300)
    sim.estop(True)
    sim.run(700)
    sim.distance(3500)
    sim.run_until(lambda: sim.events(E.ESTOP_RELEASED), 600, step_ms=1)
    sim.command(P.Resume())
    assert sim.gate() == G.DONE  # the same visit: greeted already
    sim.distance(1500)
    sim.run(4000)
    assert len(sim.events(E.ZONE_ENTERED)) == 1 and len(sim.events(E.GESTURE_STARTED)) == 1
    # they leave for good and come back: a new visit, greeted
    sim.distance(3500)
    sim.run(P.CONFIG_SPECS[K.LEAVE_MS].default + 500)
    assert sim.events(E.ZONE_LEFT)
    sim.engage()
    assert len(sim.events(E.ZONE_ENTERED)) == 2


def test_resume_is_refused_under_the_estop(sim):
    """RESUME while the loop is open, or closed but not yet released, is NACKed stopped and clears nothing; after
    the release one RESUME clears both the host's latch and the release's (one resumed event)."""
    sim.engage()
    sim.command(P.Stop())
    sim.run(700)
    sim.estop(False)
    sim.run(100)
    t0 = sim.now_us
    for msg in (P.Resume(), P.Greet(0, 0, P.Q15_ONE, P.Q15_ONE, 0), P.ConfigSet(K.SERVO_NEUTRAL_US, 0, 1600),
                P.ConfigDefaults()):
        assert answer(sim, msg) == P.Nack(sim.seq - 1, msg.ID, R.STOPPED)
    assert sim.gate() == G.STOPPED and sim.status().flags & P.StatusFlag.ESTOP_OPEN
    assert sim.status().flags & P.StatusFlag.LATCHED
    sim.distance(300)  # too close: the e-stop outranks the step-back
    sim.run(1000)
    assert sim.gate() == G.STOPPED and not joint_changes(sim, t0) and not sim.events(E.TOO_CLOSE)
    sim.estop(True)
    sim.run(500)  # closed, not yet released
    assert answer(sim, P.Resume()) == P.Nack(sim.seq - 1, P.Resume.ID, R.STOPPED)
    sim.run_until(lambda: sim.events(E.ESTOP_RELEASED), 1000)
    flags = sim.status().flags
    assert flags & P.StatusFlag.LATCHED and flags & P.StatusFlag.RESUME_NEEDED and not flags & P.StatusFlag.ESTOP_OPEN
    assert isinstance(answer(sim, P.Resume()), P.Ack)
    assert [e.detail for e in sim.events(E.RESUMED)] == [P.ResumeReason.HOST]
    assert not sim.status().flags & (P.StatusFlag.LATCHED | P.StatusFlag.RESUME_NEEDED)
    assert isinstance(answer(sim, P.Resume()), P.Ack) and len(sim.events(E.RESUMED)) == 1  # nothing latched: no event


def test_stop_twice_is_one_latch(sim):
    """A second STOP is ACKed and changes nothing: no second stopped event."""
    sim.command(P.Stop())
    assert isinstance(answer(sim, P.Stop()), P.Ack)
    assert len(sim.events(E.STOPPED)) == 1 and sim.gate() == G.STOPPED


def test_host_latch_outlives_an_estop_release(sim):
    sim.command(P.Stop())
    sim.run(700)
    sim.estop(False)
    sim.run(100)
    sim.estop(True)
    sim.run(1200)
    assert sim.events(E.ESTOP_RELEASED) and sim.gate() == G.STOPPED
    assert sim.status().flags & P.StatusFlag.LATCHED and sim.status().flags & P.StatusFlag.RESUME_NEEDED
    sim.command(P.Resume())
    assert sim.gate() == G.IDLE and [e.detail for e in sim.events(E.RESUMED)] == [P.ResumeReason.HOST]


def test_stop_during_estop_moves_nothing(sim):
    t_open = open_loop_during_handshake(sim)
    sim.run(100)
    sim.command(P.Stop())
    sim.run(1000)
    assert not joint_changes(sim, t_open + 40_000)
    assert sim.events(E.STOPPED)[-1].detail == P.StopReason.HOST


def answer(sim: Sim, msg: P.Message) -> P.Message:
    """Send msg and return its one ACK or NACK."""
    start = len(sim.frames)
    seq = sim.send(msg)
    sim.advance_ms(15)
    got = sim.answer_to(seq, msg.ID, start)
    assert len(got) == 1, got
    return got[0]


def test_estop_enabled_zero_ignores_the_loop_but_never_releases_a_trip(sim):
    assert get(sim, K.ESTOP_ENABLED) == 1
    sim.estop(False)
    sim.run(200)
    assert sim.gate() == G.STOPPED
    off = P.ConfigSet(K.ESTOP_ENABLED, 0, 0)
    assert answer(sim, off) == P.Nack(sim.seq - 1, off.ID, R.STOPPED)
    sim.run(1500)
    assert not sim.events(E.ESTOP_RELEASED) and sim.gate() == G.STOPPED and get(sim, K.ESTOP_ENABLED) == 1
    sim.distance(300)  # still nothing moves: no step-back
    sim.run(500)
    assert not sim.events(E.TOO_CLOSE)
    sim.distance(3500)
    sim.estop(True)
    sim.run_until(lambda: sim.events(E.ESTOP_RELEASED), 1500)
    sim.command(P.Resume())
    assert sim.gate() == G.IDLE
    # loop open but not yet latched (within the debounce): refused too
    sim.estop(False)
    sim.advance_ms(2)
    assert answer(sim, off) == P.Nack(sim.seq - 1, off.ID, R.STOPPED)
    sim.run(100)
    assert sim.gate() == G.STOPPED
    sim.estop(True)
    sim.run_until(lambda: len(sim.events(E.ESTOP_RELEASED)) == 2, 1500)
    sim.command(P.Resume())
    # idle with the loop closed: accepted; then the open loop is ignored (bench work)
    assert isinstance(answer(sim, off), P.Ack)
    sim.estop(False)
    sim.engage()
    assert sim.gate() == G.ENGAGED
    assert answer(sim, P.ConfigSet(K.ESTOP_ENABLED, 0, 1)) == P.Ack(sim.seq - 1, P.ConfigSet.ID)  # on: any state
    sim.run(50)
    assert sim.gate() == G.STOPPED
    # off only while idle or in fault
    sim.estop(True)
    sim.run_until(lambda: len(sim.events(E.ESTOP_RELEASED)) == 3, 1500)
    sim.command(P.Resume())
    sim.distance(3500)
    sim.run(1500)
    sim.engage()
    assert answer(sim, off) == P.Nack(sim.seq - 1, off.ID, R.WRONG_STATE)


def test_calibration_change_while_gliding_home_is_slew_limited(sim):
    # the review's case: STOP mid-handshake, RESUME, and the shoulder's limit is lowered while it glides home
    sim.engage()
    sim.command(HANDSHAKE)
    sim.run(700)
    sim.command(P.Stop())
    sim.command(P.Resume())
    assert sim.servo_us(P.Servo.RIGHT_SHOULDER) > 1750
    t0 = sim.now_us
    sim.command(P.ConfigSet(K.SERVO_MAX_US, P.Servo.RIGHT_SHOULDER, 1550))
    sim.run(1500)
    assert largest_step(sim, t0) <= SLEW
    assert sim.servo_us(P.Servo.RIGHT_SHOULDER) == 1500


def test_step_back_latency_with_the_slew_limit():
    from test_firmware_gate import step_back_latency_ms
    latencies = [step_back_latency_ms(offset_ms=7.3 * i, during_greeting=i % 2 == 1)[0] for i in range(10)]
    assert max(latencies) <= 100, latencies


# --- the slew limit on every path (the stateful test's three falsifying shapes) ----------------

class Replay:
    """Sends as the stateful test does: each frame followed by its transfer time and 12 ms; heartbeats while time passes."""

    def __init__(self) -> None:
        self.sim = Sim()
        self.sim.advance_ms(5)  # as the machine's power_on

    def deliver(self, msg: P.Message, seq: int) -> None:
        wire = encode_message(msg, seq)
        self.sim.feed(wire)
        self.sim.advance_ms(len(wire) * 0.087 + 12)

    def advance(self, ms: float) -> None:
        while ms > 0:
            self.deliver(P.Heartbeat(0), random.Random(ms).randrange(256))
            self.sim.advance_ms(min(ms, 200))
            ms -= 200

    def calibrate(self, ch: int, lo: int, span: int, at: float, direction: int, us_per_10deg: int) -> None:
        hi = min(lo + span, 2500)
        for key, value in ((K.SERVO_MAX_US, 2500), (K.SERVO_MIN_US, lo), (K.SERVO_MAX_US, hi),
                           (K.SERVO_NEUTRAL_US, round(lo + (hi - lo) * at)), (K.SERVO_DIRECTION, direction),
                           (K.SERVO_US_PER_10DEG, us_per_10deg)):
            self.deliver(P.ConfigSet(key, ch, value), random.Random(value).randrange(256))

    def estop_episode(self, open_ms: int, closed_ms: int, enabled: int) -> None:
        if not enabled:
            self.deliver(P.ConfigSet(K.ESTOP_ENABLED, 0, 0), 77)
        self.sim.estop(False)
        self.sim.advance_ms(open_ms)
        self.sim.estop(True)
        self.advance(closed_ms)
        if not enabled:
            self.deliver(P.ConfigSet(K.ESTOP_ENABLED, 0, 1), 78)


def test_stateful_example_estop_hold_then_smaller_slew():
    # the stateful test's example: the head glides down at 60 us a frame, the e-stop holds it, the slew
    # drops to 5, and the rest glide that the sonar fault starts at the release went 55 us the wrong way
    r = Replay()
    r.sim.fault(FAULT_NOECHO)
    r.calibrate(ch=0, lo=500, span=1, at=0.0, direction=1, us_per_10deg=10)
    r.deliver(P.ConfigSet(K.SLEW_US_PER_PERIOD, 0, 5), 5)  # before the e-stop (under it, it is refused)
    r.sim.advance_ms(2 * FRAME_US / 1000)  # the frame already on its way at the old slew
    t0 = r.sim.now_us
    r.estop_episode(open_ms=27, closed_ms=312, enabled=1)
    r.estop_episode(open_ms=30, closed_ms=557, enabled=0)
    r.advance(2000)
    assert r.sim.events(E.ESTOP_RELEASED)
    r.deliver(P.Resume(), 79)
    r.advance(1000)
    assert r.sim.gate() == G.FAULT
    assert largest_step(r.sim, t0) <= 5
    assert joint_changes(r.sim, t0), "the head should glide on to its rest pose"


@pytest.mark.parametrize("offset_ms", [0, 3, 7, 11, 15, 19])
def test_motion_after_an_estop_hold_and_a_smaller_slew_moves_at_the_new_slew(sim, offset_ms):
    # the head glides up, the e-stop holds it mid-way, the slew drops; after the release a calibration
    # change starts a glide further up, at any instant between two servo frames
    sim.command(P.ConfigSet(K.SERVO_NEUTRAL_US, P.Servo.HEAD, 2100))
    sim.run(100)
    sim.estop(False)
    sim.run(100)
    held = sim.servo_us(P.Servo.HEAD)
    assert 1500 < held < 2100
    sim.estop(True)
    sim.run_until(lambda: sim.events(E.ESTOP_RELEASED), 1500, step_ms=1)
    sim.command(P.Resume())
    sim.command(P.ConfigSet(K.SLEW_US_PER_PERIOD, 0, 5))  # idle again: accepted
    assert get(sim, K.SLEW_US_PER_PERIOD) == 5
    t0 = sim.now_us
    sim.advance_ms(offset_ms)
    sim.command(P.ConfigSet(K.SERVO_NEUTRAL_US, P.Servo.HEAD, 2200))  # max_us 2200
    sim.run(600)
    assert largest_step(sim, t0) <= 5
    assert sim.servo_us(P.Servo.HEAD) > held


@pytest.mark.parametrize("offset_ms", [0, 4, 9, 13, 18])
def test_greeting_after_a_smaller_slew_mid_glide_moves_at_the_new_slew(sim, offset_ms):
    # the slew drops while a glide runs; a greeting that starts between two frames keeps to the new slew
    sim.command(P.ConfigSet(K.SERVO_NEUTRAL_US, P.Servo.HEAD, 1100))
    sim.run(60)
    sim.command(P.ConfigSet(K.SLEW_US_PER_PERIOD, 0, 5))
    t0 = sim.now_us
    sim.engage()
    sim.advance_ms(offset_ms)
    sim.command(P.Greet(culture_id=0, gesture=P.Gesture.NOD, alpha_q15=P.Q15_ONE, beta_q15=P.Q15_ONE, tone=0))
    sim.run(3000)
    assert sim.events(E.GESTURE_STARTED)
    assert largest_step(sim, t0) <= 5


def test_calibrations_in_quick_succession_keep_the_slew():
    # the stateful test's case: every calibration value restarts the glide to rest; three frames fell into
    # one servo frame and the head moved twice the slew limit
    r = Replay()
    r.deliver(P.ConfigSet(K.ESTOP_ENABLED, 0, 0), 252)
    r.calibrate(ch=P.Servo.HEAD, lo=500, span=1, at=0.0448, direction=1, us_per_10deg=171)
    r.calibrate(ch=P.Servo.TORSO, lo=1261, span=1, at=1.0, direction=-1, us_per_10deg=10)
    r.deliver(P.ConfigSet(K.ESTOP_ENABLED, 0, 1), 81)
    r.calibrate(ch=P.Servo.HEAD, lo=1199, span=1, at=1.0, direction=-1, us_per_10deg=250)
    r.advance(1500)
    assert joint_changes(r.sim, 300_000), "the head should glide to its changed rest pose"
    assert largest_step(r.sim) <= SLEW


@pytest.mark.parametrize("gap_ms", [1, 4, 7, 9, 13])
def test_motion_restarted_every_few_milliseconds_keeps_the_slew(sim, gap_ms):
    # each calibration change restarts the glide to rest between two frames, faster than the frame
    targets = [2200, 800, 2200, 800, 2200, 800, 2200, 800]
    t0 = sim.now_us
    for value in targets:
        sim.send(P.ConfigSet(K.SERVO_NEUTRAL_US, P.Servo.HEAD, value))
        sim.advance_ms(gap_ms)
    sim.run(2000)
    assert largest_step(sim, t0) <= SLEW
    assert sim.servo_us(P.Servo.HEAD) == 800


@pytest.mark.parametrize("gesture", [P.Gesture.NOD, P.Gesture.BOW, P.Gesture.HANDSHAKE])
@pytest.mark.parametrize("offset_ms", [0, 5, 10, 15])
def test_one_microsecond_head_calibration_during_a_greeting_is_slew_limited(gesture, offset_ms):
    r = Replay()
    r.sim.distance(3500)
    r.sim.hello()
    r.deliver(P.ConfigSet(K.SLEW_US_PER_PERIOD, 0, 20), 20)
    t0 = r.sim.now_us
    r.sim.engage()
    r.sim.advance_ms(offset_ms)
    r.deliver(P.Greet(culture_id=0, gesture=gesture, alpha_q15=P.Q15_ONE, beta_q15=P.Q15_ONE, tone=0), 9)
    r.advance(150)
    r.calibrate(ch=P.Servo.HEAD, lo=500, span=1, at=1.0, direction=-1, us_per_10deg=250)
    r.advance(2500)
    r.calibrate(ch=P.Servo.HEAD, lo=1400, span=1, at=0.0, direction=1, us_per_10deg=10)
    r.advance(2500)
    assert r.sim.events(E.GESTURE_STARTED)
    assert largest_step(r.sim, t0) <= 20


@pytest.mark.parametrize("alpha,beta", [(1, 1), (1, P.Q15_ONE), (P.Q15_ONE, 1), (3, 7)])
@pytest.mark.parametrize("offset_ms", [0, 6, 12, 17])
def test_tiny_alpha_and_beta_greetings_keep_the_slew(alpha, beta, offset_ms):
    r = Replay()
    r.sim.distance(3500)
    r.sim.hello()
    r.calibrate(ch=P.Servo.HEAD, lo=500, span=1, at=0.0, direction=1, us_per_10deg=10)
    r.deliver(P.ConfigSet(K.SLEW_US_PER_PERIOD, 0, 20), 20)
    t0 = r.sim.now_us
    r.sim.engage()
    r.sim.advance_ms(offset_ms)
    r.deliver(P.Greet(culture_id=3, gesture=0, alpha_q15=alpha, beta_q15=beta, tone=0), 9)
    r.advance(3000)
    assert r.sim.events(E.GESTURE_STARTED)
    assert largest_step(r.sim, t0) <= 20


# --- EEPROM: a save survives a reset at any instant --------------------------------------------

def config_values(sim: Sim) -> dict[tuple[int, int], int]:
    return {(key, i): get(sim, key, i) for key, spec in P.CONFIG_SPECS.items()
            for i in (range(len(P.Servo)) if spec.per_servo else (0,))}


OLD = {(K.D_MIN_MM, 0): 700, (K.SERVO_MIN_US, P.Servo.HEAD): 1600, (K.SERVO_NEUTRAL_US, P.Servo.HEAD): 1900,
       (K.SERVO_MAX_US, P.Servo.HEAD): 2200}
ONE_VALUE = {(K.DWELL_MS, 0): 400}
ALL_VALUES = {(K.D_MIN_MM, 0): 600, (K.D_MAX_MM, 0): 2400, (K.DWELL_MS, 0): 350, (K.HYSTERESIS_MM, 0): 120,
              (K.LEAVE_MS, 0): 1200, (K.HOST_TIMEOUT_MS, 0): 1400, (K.BASE_FITTED, 0): 1, (K.ESTOP_ENABLED, 0): 0,
              (K.SLEW_US_PER_PERIOD, 0): 70,
              **{(key, ch): value + ch for ch in range(len(P.Servo))
                 for key, value in ((K.SERVO_MIN_US, 700), (K.SERVO_MAX_US, 2300), (K.SERVO_NEUTRAL_US, 1450),
                                    (K.SERVO_US_PER_10DEG, 120))},
              **{(K.SERVO_DIRECTION, ch): -1 for ch in range(len(P.Servo))}}


def apply(sim: Sim, values: dict) -> None:
    for (key, index), value in values.items():
        if key == K.SERVO_MIN_US and value > get(sim, K.SERVO_NEUTRAL_US, index):
            sim.command(P.ConfigSet(K.SERVO_NEUTRAL_US, index, value))
        sim.command(P.ConfigSet(key, index, value))
        assert get(sim, key, index) == value, (key, index, value)


def save_window(change: dict) -> tuple[dict, dict, int, float]:
    """The old and the changed configuration, the bytes one save writes and how long it takes (ms)."""
    s = Sim()
    s.hello()
    apply(s, OLD)
    s.command(P.ConfigSave())
    s.run(400)
    s.command(P.ConfigSave())  # both slots hold the old image
    s.run(400)
    old = config_values(s)
    apply(s, change)
    new = config_values(s)
    w0, t0, start = s.eeprom_writes(), s.now_us, len(s.frames)
    seq = s.send(P.ConfigSave())
    s.run_until(lambda: s.answer_to(seq, P.ConfigSave.ID, start), 1000, step_ms=0.5)
    return old, new, s.eeprom_writes() - w0, (s.now_us - t0) / 1000


@pytest.mark.parametrize("change", [ONE_VALUE, ALL_VALUES], ids=["one_value", "all_values"])
def test_reset_at_every_half_millisecond_of_a_save_leaves_old_or_new(change):
    old, new, written, window_ms = save_window(change)
    assert written * EEPROM_WRITE_US / 1000 <= window_ms + 5
    seen = {"old": 0, "new": 0}
    steps = int(window_ms / 0.5) + 4
    for k in range(steps):
        s = Sim()
        s.hello()
        apply(s, OLD)
        s.command(P.ConfigSave())
        s.run(400)
        s.command(P.ConfigSave())
        s.run(400)
        apply(s, change)
        s.send(P.ConfigSave())
        s.advance_us(500 * k)
        boot = len(s.frames)
        s.reset()
        s.advance_ms(5)
        assert not s.events(E.CONFIG_DEFAULTS, boot), f"defaults after a reset {0.5 * k} ms into the save"
        s.hello()
        got = config_values(s)
        assert got in (old, new), f"reset {0.5 * k} ms into the save"
        seen["old" if got == old else "new"] += 1
    assert seen["old"] and seen["new"], seen


def test_bytes_written_per_save():
    _old, _new, one, _ = save_window(ONE_VALUE)
    _old, _new, every, _ = save_window(ALL_VALUES)
    assert one <= 5  # sequence number, one value (2 bytes), CRC (2 bytes)
    assert every <= P.CONFIG_IMAGE_BYTES


def test_firmware_1_0_image_is_read_when_no_slot_is_valid(sim):
    from seagr.board.frame import crc16
    data = bytearray()
    values = {K.D_MIN_MM: 650, K.D_MAX_MM: 2500, K.DWELL_MS: 300, K.HYSTERESIS_MM: 150, K.LEAVE_MS: 1000,
              K.HOST_TIMEOUT_MS: 1500}
    for key in values:
        data += values[key].to_bytes(2, "little")
    data.append(0)
    for ch in range(len(P.Servo)):
        data += (1600 if ch == 0 else 800).to_bytes(2, "little") + (2200).to_bytes(2, "little")
        data += (1900 if ch == 0 else 1500).to_bytes(2, "little") + bytes([1, 111])
    image = bytes([P.EEPROM_MAGIC, P.EEPROM_LEGACY_LAYOUT, len(data)]) + data
    image += crc16(image).to_bytes(2, "big")
    assert len(data) == P.EEPROM_LEGACY_DATA_BYTES
    for i, b in enumerate(image):
        sim.eeprom_poke(P.EEPROM_LEGACY_ADDR + i, b)
    boot = len(sim.frames)
    sim.reset()
    sim.advance_ms(5)
    assert not sim.events(E.CONFIG_DEFAULTS, boot)
    sim.hello()
    assert get(sim, K.D_MIN_MM) == 650 and get(sim, K.SERVO_MIN_US, 0) == 1600
    assert sim.servo_us(P.Servo.HEAD) == 1900
    assert get(sim, K.SLEW_US_PER_PERIOD) == SLEW and get(sim, K.ESTOP_ENABLED) == 1


# --- one greeting per visit across resets -----------------------------------------------------

def not_greeted_until_they_leave_and_return(s: Sim) -> None:
    """A visitor in the zone since boot: the host says hello, 5 s pass without a greeting; they leave and come back."""
    s.hello()
    s.run(5000)
    assert not s.events(E.ZONE_ENTERED) and not s.events(E.GESTURE_STARTED) and s.gate() == G.IDLE
    s.distance(3500)
    s.run(1500)
    s.engage()


def test_reset_mid_visit_does_not_greet_the_same_visitor_again(sim):
    sim.engage()
    sim.run(3500)  # no GREET: the fallback greets
    assert len(sim.events(E.GESTURE_STARTED)) == 1
    sim.reset()
    sim.hello()
    sim.run(5000)
    assert len(sim.events(E.GESTURE_STARTED)) == 1 and len(sim.events(E.ZONE_ENTERED)) == 1
    sim.distance(3500)
    sim.run(1500)
    sim.engage()
    assert len(sim.events(E.ZONE_ENTERED)) == 2


def test_nobody_at_boot_then_a_visitor_is_greeted(sim):
    sim.engage()
    assert sim.gate() == G.ENGAGED


# --- a calibration change never cancels a step-back ---------------------------------------------

def step_in_and_calibrate(send_at_us: int | None) -> Sim:
    """A visitor steps too close at 200 ms; a servo calibration change is sent at send_at_us (None: none)."""
    s = Sim()
    s.distance(3500)
    s.hello()
    s.advance_us(200_000 - s.now_us)
    s.distance(300)
    if send_at_us is not None:
        s.advance_us(send_at_us - s.now_us)
        s.send(P.ConfigSet(K.SERVO_NEUTRAL_US, P.Servo.HEAD, 1510))
    s.advance_ms(800)
    return s


def test_calibration_change_landing_with_the_too_close_reading_keeps_the_step_back():
    # the review's case: the change is accepted in the tick whose reading is the second too-close one;
    # the next tick's rest glide then stopped the step-back for good (the gate stayed too_close)
    ref = step_in_and_calibrate(None)
    t_close = next(t for t, _, to in ref.transitions if to == G.TOO_CLOSE)
    cancelled = []
    for send_at in range(t_close - 3000, t_close + 500, 100):  # every tick around the frame's arrival
        s = step_in_and_calibrate(send_at)
        assert s.gate() == G.TOO_CLOSE and s.events(E.TOO_CLOSE)
        if s.servo_us(P.Servo.TORSO) >= 1400:  # leaned back until they clear
            cancelled.append(send_at - t_close)
    assert not cancelled, f"step-back cancelled by a change sent {cancelled} us before the too-close transition"


# --- the slew limit cannot be loosened while anything moves or is stopped ------------------------

def test_slew_changes_only_while_idle_or_in_fault(sim):
    spec = P.CONFIG_SPECS[K.SLEW_US_PER_PERIOD]
    assert spec.maximum <= 150
    too_big = P.ConfigSet(K.SLEW_US_PER_PERIOD, 0, spec.maximum + 1)
    assert answer(sim, too_big) == P.Nack(sim.seq - 1, too_big.ID, R.BAD_VALUE)
    loosen = P.ConfigSet(K.SLEW_US_PER_PERIOD, 0, spec.maximum)
    sim.engage()
    sim.command(HANDSHAKE)
    sim.run(300)
    assert answer(sim, loosen) == P.Nack(sim.seq - 1, loosen.ID, R.WRONG_STATE)  # mid-gesture
    sim.command(P.Stop())
    assert answer(sim, loosen) == P.Nack(sim.seq - 1, loosen.ID, R.STOPPED)  # under STOP
    sim.command(P.Resume())
    sim.estop(False)
    sim.run(100)
    assert answer(sim, loosen) == P.Nack(sim.seq - 1, loosen.ID, R.STOPPED)  # under the e-stop
    assert get(sim, K.SLEW_US_PER_PERIOD) == SLEW
    sim.estop(True)
    sim.distance(3500)
    sim.run_until(lambda: sim.events(E.ESTOP_RELEASED), 1500)
    assert answer(sim, loosen) == P.Nack(sim.seq - 1, loosen.ID, R.STOPPED)  # released: stopped until RESUME
    sim.command(P.Resume())
    sim.run_until(lambda: sim.gate() == G.IDLE, 3000)
    assert answer(sim, loosen) == P.Ack(sim.seq - 1, loosen.ID)
    sim.fault(FAULT_NOECHO)  # no echo: fault
    sim.run_until(lambda: sim.gate() == G.FAULT, 2000)
    assert answer(sim, P.ConfigSet(K.SLEW_US_PER_PERIOD, 0, SLEW)) == P.Ack(sim.seq - 1, P.ConfigSet.ID)


def test_step_back_latency_at_the_smallest_slew():
    from test_firmware_gate import NEUTRAL_US
    spec = P.CONFIG_SPECS[K.SLEW_US_PER_PERIOD]
    latencies = []
    for i in range(6):
        s = Sim()
        s.hello()
        s.command(P.ConfigSet(K.SLEW_US_PER_PERIOD, 0, spec.minimum))
        assert get(s, K.SLEW_US_PER_PERIOD) == spec.minimum
        s.engage(1200)
        s.run(7.3 * i)
        crossing_us = s.now_us + 700_000
        s.walk(300, 900)  # 1200 -> 300 mm in 900 ms: crosses d_min (500 mm) after 700 ms
        s.run(1200)
        lean = [t for t, ch, us in s.servo_events if ch == P.Servo.TORSO and t > crossing_us - 200_000 and us < NEUTRAL_US]
        assert lean, "the torso never leaned back"
        latencies.append((lean[0] - crossing_us) / 1000)
    assert max(latencies) <= 100, latencies


def test_estop_release_with_a_visitor_too_close_moves_nothing_until_resume(sim):
    sim.estop(False)
    sim.run(100)
    sim.distance(300)  # too close all through the e-stop
    sim.estop(True)
    sim.run_until(lambda: sim.events(E.ESTOP_RELEASED), 1500, step_ms=1)
    t_release = sim.events(E.ESTOP_RELEASED)[0].time_ms * 1000
    sim.run(2000)
    assert not sim.events(E.TOO_CLOSE) and sim.gate() == G.STOPPED and not joint_changes(sim, t_release - 1)
    t_resume = sim.now_us
    sim.command(P.Resume())
    sim.run(1000)
    # still too close: the normal step-back, but only after two fresh readings (one ping period at least)
    too_close = sim.events(E.TOO_CLOSE)
    assert len(too_close) == 1 and sim.gate() == G.TOO_CLOSE
    assert too_close[0].time_ms * 1000 - t_resume >= 35_000 - 1000


# --- an image of an older key set is read over the defaults ------------------------------------

def older_image(n_keys: int, values: dict, seq: int = 1, layout: int | None = None) -> bytes:
    """A slot image as a firmware with only the first n_keys keys of protocol/seagr.toml writes it."""
    import hashlib
    import json
    import tomllib
    from pathlib import Path

    from seagr.board.frame import crc16
    keys = tomllib.loads((Path(__file__).resolve().parent.parent / "protocol" / "seagr.toml").read_text())["config"][:n_keys]
    if layout is None:
        text = json.dumps([[c["name"], c["id"], c["type"], bool(c.get("per_servo"))] for c in keys], separators=(",", ":"))
        layout = int.from_bytes(hashlib.sha256(text.encode()).digest()[:2], "big")
    data = bytearray()
    i = 0
    while i < len(keys):  # keys in id order; a run of per-servo keys goes servo by servo
        j = i + 1
        if keys[i].get("per_servo"):
            while j < len(keys) and keys[j].get("per_servo"):
                j += 1
        run = keys[i:j]
        for ch in range(len(P.Servo) if run[0].get("per_servo") else 1):
            for c in run:
                default = c["default"][ch] if isinstance(c["default"], list) else c["default"]
                v = values.get((c["id"], ch), default)
                data += v.to_bytes(2 if c["type"] == "u16" else 1, "little", signed=c["type"] == "i8")
        i = j
    image = bytes([P.EEPROM_MAGIC, layout & 0xFF, layout >> 8, seq, len(data)]) + data
    return image + crc16(image).to_bytes(2, "big")


def boot_on(sim: Sim, image: bytes) -> bool:
    """Write image into slot 0 (slot 1 blank), reset; True when the board booted on defaults."""
    for addr in range(P.EEPROM_SLOTS[0], P.EEPROM_SLOTS[1] + P.CONFIG_IMAGE_BYTES):
        sim.eeprom_poke(addr, 0xFF)
    for i, b in enumerate(image):
        sim.eeprom_poke(P.EEPROM_SLOTS[0] + i, b)
    boot = len(sim.frames)
    sim.reset()
    sim.advance_ms(5)
    defaults = bool(sim.events(E.CONFIG_DEFAULTS, boot))
    sim.hello()
    return defaults


def test_image_of_an_older_key_set_keeps_its_calibration(sim):
    # a firmware without slew_us_per_period (keys 1-13) saved this calibration; this one reads it and gives
    # the key it adds its default
    values = {(K.D_MIN_MM, 0): 650, (K.SERVO_MIN_US, P.Servo.HEAD): 1600, (K.SERVO_NEUTRAL_US, P.Servo.HEAD): 1900,
              (K.SERVO_US_PER_10DEG, P.Servo.TORSO): 120, (K.ESTOP_ENABLED, 0): 1}
    image = older_image(13, values)
    assert len(image) < P.CONFIG_IMAGE_BYTES
    assert not boot_on(sim, image)
    for (key, index), value in values.items():
        assert get(sim, key, index) == value, (key, index)
    assert get(sim, K.SLEW_US_PER_PERIOD) == SLEW
    assert sim.servo_us(P.Servo.HEAD) == 1900
    # firmware 1.1's image (keys 1-14, no followup_ms): its values kept, followup_ms at its default
    assert not boot_on(sim, older_image(14, {**values, (K.SLEW_US_PER_PERIOD, 0): 20}))
    assert get(sim, K.D_MIN_MM) == 650 and get(sim, K.SLEW_US_PER_PERIOD) == 20
    assert get(sim, K.FOLLOWUP_MS) == P.CONFIG_SPECS[K.FOLLOWUP_MS].default
    # the same for only the plain keys (1-7): the servos keep their defaults
    assert not boot_on(sim, older_image(7, {(K.D_MAX_MM, 0): 2500}))
    assert get(sim, K.D_MAX_MM) == 2500 and get(sim, K.SERVO_NEUTRAL_US, P.Servo.HEAD) == 1500
    # the first save writes this layout into the other slot, and that wins from then on
    sim.command(P.ConfigSave())
    sim.run(400)
    sim.reset()
    sim.advance_ms(5)
    sim.hello()
    assert get(sim, K.D_MAX_MM) == 2500


def test_image_of_an_unknown_layout_or_a_bad_length_is_refused(sim):
    full = older_image(len(P.CONFIG_SPECS), {(K.D_MIN_MM, 0): 650})
    assert not boot_on(sim, full) and get(sim, K.D_MIN_MM) == 650
    assert boot_on(sim, older_image(13, {(K.D_MIN_MM, 0): 650}, layout=P.CONFIG_LAYOUT))  # this id, older length
    assert boot_on(sim, older_image(13, {(K.D_MIN_MM, 0): 650}, layout=0x1234))  # a layout it does not know
    assert boot_on(sim, older_image(8, {(K.D_MIN_MM, 0): 650}))  # one servo key alone: not a prefix of this order


def test_chattering_loop_trips_though_no_opening_lasts_the_debounce(sim):
    # the loop opens for 6 ms and re-closes for 2 ms, again and again: no single opening reaches 10 ms
    sim.engage()
    sim.command(HANDSHAKE)
    sim.run(300)
    t0 = sim.now_us
    for _ in range(10):
        sim.estop(False)
        sim.advance_ms(6)
        sim.estop(True)
        sim.advance_ms(2)
    assert sim.events(E.ESTOP_OPEN) and sim.gate() == G.STOPPED
    assert (sim.events(E.ESTOP_OPEN)[0].time_ms * 1000 - t0) / 1000 <= 3 * 8
    # a single short opening is still ignored, and the release needs the loop closed without a break
    sim.run_until(lambda: sim.events(E.ESTOP_RELEASED), 1500)
    n = len(sim.events(E.ESTOP_OPEN))
    sim.estop(False)
    sim.advance_ms(P.ESTOP_DEBOUNCE_MS / 2)
    sim.estop(True)
    sim.run(200)
    assert len(sim.events(E.ESTOP_OPEN)) == n


def test_visitor_inside_at_boot_whose_first_ping_gets_no_echo_is_not_greeted():
    # the first ping after the reset misses the visitor standing in the zone; the next ones see them
    from fwsim import FAULT_NOECHO, FAULT_NONE
    s = Sim()
    s.distance(1500)
    s.fault(FAULT_NOECHO)
    s.reset()
    s.advance_ms(40)  # one ping without an echo
    s.fault(FAULT_NONE)
    not_greeted_until_they_leave_and_return(s)
    assert len(s.events(E.ZONE_ENTERED)) == 1
