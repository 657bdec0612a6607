"""Gestures on the servo pulses: each culture's joints, alpha in the amplitudes and beta in the durations (written once, run on the native core and on the AVR binary: tests/board.py); smooth motion, per-joint calibration and its limits on the native core."""
from __future__ import annotations

import random

import pytest
from board import NEUTRAL_US, excursion_us
from fwsim import FRAME_US, Sim
from hil import motion_span

from seagr import _protocol as P

S = P.Servo
K = P.ConfigKey
E = P.EventKind
US_PER_10DEG = P.CONFIG_SPECS[P.ConfigKey.SERVO_US_PER_10DEG].default[0]
Q15 = 32768
JOINTS = (S.HEAD, S.TORSO, S.LEFT_SHOULDER, S.RIGHT_SHOULDER, S.RIGHT_ELBOW)
# Which channels each gesture moves (DESIGN section 3), and the one whose excursion is G_base.
GESTURE_JOINTS = {
    P.Gesture.NOD: ({S.HEAD}, S.HEAD),
    P.Gesture.BOW: ({S.TORSO, S.HEAD}, S.TORSO),
    P.Gesture.NAMASTE: ({S.LEFT_SHOULDER, S.RIGHT_SHOULDER, S.HEAD}, S.HEAD),
    P.Gesture.WAI: ({S.LEFT_SHOULDER, S.RIGHT_SHOULDER, S.HEAD, S.TORSO}, S.HEAD),
    P.Gesture.HANDSHAKE: ({S.RIGHT_SHOULDER, S.RIGHT_ELBOW}, S.RIGHT_SHOULDER),
    P.Gesture.VERBAL: ({S.HEAD}, S.HEAD),
}
JAPAN = next(c for c in P.CULTURES if c["key"] == "japan")  # a 1.8 s bow


def greet(sim: Sim, culture: int, alpha: float = 1.0, beta: float = 1.0, gesture: int = 0) -> list[tuple[int, int, int]]:
    """Engage, GREET, run until done; the servo changes from the gesture's start on."""
    sim.engage()
    start_events = len(sim.servo_events)
    sim.command(P.Greet(culture_id=culture, gesture=gesture, alpha_q15=round(alpha * Q15), beta_q15=round(beta * Q15), tone=0))
    sim.run_until(lambda: sim.gate() == P.GateState.DONE, 5000)
    sim.run(100)
    return sim.servo_events[start_events:]


def greet_on(open_board, culture: dict, alpha: float, beta: float):
    """A visitor walks in and the host GREETs with this culture: the board once the gesture is over and every joint
    is at rest again, the gesture's started and done events, and the STATUS then."""
    board = open_board("0 distance 3500\n80 distance 1500\n")
    board.hello()
    board.wait_event(E.ZONE_ENTERED, 1500)
    answer = board.request(P.Greet(culture["id"], P.Gesture.DEFAULT, round(alpha * Q15), round(beta * Q15), P.Tone.NORMAL))
    assert isinstance(answer, P.Ack), answer
    started = board.wait_event(E.GESTURE_STARTED, 500)
    done = board.wait_event(E.GESTURE_DONE, culture["duration_ms"] * beta + 1000)
    board.advance_until(lambda: all(abs(board.servo_us(ch) - NEUTRAL_US) <= board.jitter_us for ch in JOINTS), 500)
    return board, started, done, board.status()


def span_ms(board, channel: int, t0_ms: float) -> float:
    """How long after t0_ms a channel was away from neutral by more than a tenth of its excursion (a measure that
    scales with beta whatever alpha is) and more than the board's jitter."""
    tol_us = max(board.jitter_us, 0.1 * excursion_us(board, channel, t0_ms), 1)
    span = motion_span([(int(t), us) for t, us in board.servo_history(channel)], t0_ms, tol_us=tol_us)
    assert span is not None, f"{channel.name} never moved"
    return span[1] - span[0]


# --- on both boards -----------------------------------------------------------------------------

@pytest.mark.parametrize("culture", P.CULTURES, ids=[c["key"] for c in P.CULTURES])
def test_greet_runs_the_cultures_gesture(open_board, culture):
    """GREET for each culture (alpha 1, beta 0.5): exactly its gesture's joints move, the primary one by G_base, for
    T_base x beta; then every joint is back at rest."""
    beta = 0.5
    board, started, done, status = greet_on(open_board, culture, 1.0, beta)
    gesture = P.Gesture[culture["gesture"].upper()]
    moving, primary = GESTURE_JOINTS[gesture]
    assert started.detail == done.detail == gesture, "gesture_started names another gesture"
    assert status.greetings == 1 and status.fallbacks == 0
    t0 = started.time_ms - 5
    moved = {ch for ch in JOINTS if excursion_us(board, ch, t0) > board.jitter_us}
    assert moved == moving, (culture["key"], moved)
    expected_us = culture["amplitude_deg"] * US_PER_10DEG / 10
    got_us = excursion_us(board, primary, t0)
    assert abs(got_us - expected_us) <= 2 + board.jitter_us, \
        f"{primary.name} moved {got_us} us, G_base {culture['amplitude_deg']} deg = {expected_us:.0f} us"
    nominal_ms = culture["duration_ms"] * beta
    assert abs((done.time_ms - started.time_ms) - nominal_ms) <= 25, culture["key"]
    assert 0.5 * nominal_ms <= span_ms(board, primary, t0) <= 1.1 * nominal_ms + 20


def test_alpha_scales_amplitude_and_beta_scales_duration(open_board, board_kind):
    """The same bow at alpha = beta = 1 and scaled down (to 0.85, 0.65 and 0.5 on the native board; 0.5 on the
    AVR's): the torso's excursion, its time away from rest and the gesture's length all scale with it."""
    board, started, done, _ = greet_on(open_board, JAPAN, 1.0, 1.0)
    amp_full = excursion_us(board, S.TORSO, started.time_ms - 5)
    span_full = span_ms(board, S.TORSO, started.time_ms - 5)
    length_full = done.time_ms - started.time_ms
    assert abs(amp_full - JAPAN["amplitude_deg"] * US_PER_10DEG / 10) <= 2 + board.jitter_us
    assert abs(length_full - JAPAN["duration_ms"]) <= 25 and span_full >= 0.7 * JAPAN["duration_ms"], (length_full, span_full)
    for scale in (0.85, 0.65, 0.5) if board_kind == "native" else (0.5,):
        board, started, done, _ = greet_on(open_board, JAPAN, scale, scale)
        amp = excursion_us(board, S.TORSO, started.time_ms - 5)
        span = span_ms(board, S.TORSO, started.time_ms - 5)
        assert abs(amp - scale * amp_full) <= 2 + board.jitter_us, (scale, amp_full, amp)
        assert abs(span - scale * span_full) <= 40, (scale, span_full, span)
        assert abs((done.time_ms - started.time_ms) - scale * length_full) <= 25, (scale, length_full)
        board.record(f"scale-{scale}", amp_full_us=amp_full, amp_scaled_us=amp, span_full_ms=span_full, span_scaled_ms=span)


# --- native only: frame-exact pulse sequences and calibration sweeps, read from the core's servo log at 1 us ---

def test_gesture_override_and_still(sim):
    events = greet(sim, culture=1, gesture=P.Gesture.STILL)  # Japan, but the attendee asked for no gestures
    assert not [e for e in events if e[2] != NEUTRAL_US]
    assert sim.events(P.EventKind.GESTURE_STARTED)[-1].detail == P.Gesture.STILL


def test_motion_is_smooth(sim):
    events = [(t, us) for t, ch, us in greet(sim, culture=0) if ch == S.HEAD]
    # consecutive frames: no jumps; minimum-jerk starts and ends gently
    steps = [abs(b[1] - a[1]) for a, b in zip(events, events[1:])]
    assert max(steps) <= 35, steps
    assert steps[0] <= 10 and steps[-1] <= 10, steps
    gaps = {(b[0] - a[0]) % FRAME_US for a, b in zip(events, events[1:])}
    assert gaps == {0}, "pulse changes off the 20 ms frame"


def test_step_back_pose_and_base_drive(sim):
    sim.command(P.ConfigSet(K.BASE_FITTED, 0, 1))
    sim.run(100)
    assert sim.servo_us(S.BASE) == NEUTRAL_US  # fitted: stopped
    sim.distance(1500)
    sim.run(600)
    sim.distance(300)
    sim.run(1500)
    assert sim.gate() == P.GateState.TOO_CLOSE
    assert abs(sim.servo_us(S.TORSO) - (NEUTRAL_US - 15 * US_PER_10DEG / 10)) <= 1  # 15 degrees back
    base = [(t, us) for t, ch, us in sim.servo_events if ch == S.BASE]
    back = [(t, us) for t, us in base if us < NEUTRAL_US]
    stop = [(t, us) for t, us in base if us == NEUTRAL_US and back and t > back[0][0]]
    assert back and abs(back[0][1] - (NEUTRAL_US - 200)) <= 1
    assert stop and abs((stop[0][0] - back[0][0]) / 1000 - 800) <= 20
    sim.distance(1500)
    sim.run(1500)
    assert sim.servo_us(S.TORSO) == NEUTRAL_US


def test_base_silent_when_not_fitted(sim):
    sim.distance(1500)
    sim.run(500)
    sim.distance(300)
    sim.run(1000)
    assert sim.gate() == P.GateState.TOO_CLOSE and sim.servo_us(S.TORSO) < NEUTRAL_US  # stepped back
    assert not [e for e in sim.servo_events if e[1] == S.BASE]
    assert sim.servo_us(S.BASE) == 0


def test_direction_flips_the_excursion(sim):
    sim.command(P.ConfigSet(K.SERVO_DIRECTION, S.HEAD, -1))
    sim.run(700)
    events = greet(sim, culture=0)
    head = [us for _, ch, us in events if ch == S.HEAD]
    assert min(head) < NEUTRAL_US - 150 and max(head) == NEUTRAL_US


def test_calibration_limits_never_exceeded():
    """Random valid calibrations, random GREETs at any alpha/beta, step-backs: every pulse stays inside."""
    rng = random.Random(3)
    for trial in range(6):
        s = Sim()
        s.hello()
        cal = {}
        for ch in range(6):
            lo = rng.randint(500, 1400)
            hi = rng.randint(1600, 2500)
            neutral = rng.randint(lo, hi)
            for key, value in ((K.SERVO_MIN_US, lo), (K.SERVO_MAX_US, hi), (K.SERVO_NEUTRAL_US, neutral),
                               (K.SERVO_DIRECTION, rng.choice([-1, 1])), (K.SERVO_US_PER_10DEG, rng.randint(10, 250))):
                s.command(P.ConfigSet(key, ch, value))
            cal[ch] = (lo, hi)
        s.command(P.ConfigSet(K.BASE_FITTED, 0, rng.randint(0, 1)))
        s.run(800)
        for _ in range(6):
            s.distance(1500)
            s.run_until(lambda: s.gate() == P.GateState.ENGAGED, 3000)
            s.send(P.Greet(culture_id=rng.randrange(len(P.CULTURES)), gesture=rng.randrange(8),
                           alpha_q15=rng.randint(1, Q15), beta_q15=rng.randint(1, Q15), tone=0))
            s.run(rng.randint(100, 2500))
            if rng.random() < 0.5:
                s.distance(250)
                s.run(500)
            s.distance(3500)
            s.run(1600)
        for t, ch, us in s.servo_events:
            if us == 0:
                assert ch == S.BASE
                continue
            lo, hi = cal[ch]
            assert lo <= us <= hi and 500 <= us <= 2500, (trial, ch, us, cal[ch])
        assert s.problem("servo_out_of_range") == 0
        assert s.status().greetings >= 1


def test_calibration_change_moves_to_new_rest_only_when_idle(sim):
    sim.command(P.ConfigSet(K.SERVO_NEUTRAL_US, S.HEAD, 1600))
    sim.run(800)
    assert sim.servo_us(S.HEAD) == 1600
    head = [us for _, ch, us in sim.servo_events if ch == S.HEAD]
    assert len(head) > 5, "jumped instead of moving smoothly"
    sim.engage()
    start = len(sim.frames)
    seq = sim.send(P.ConfigSet(K.SERVO_NEUTRAL_US, S.HEAD, 1500))
    sim.run(50)
    assert sim.answer_to(seq, P.ConfigSet.ID, start) == [P.Nack(seq, P.ConfigSet.ID, P.NackReason.WRONG_STATE)]


@pytest.mark.parametrize("beta_q15", [1, 2, 100])
def test_tiny_beta_gesture_still_finishes(sim, beta_q15):
    """A gesture scaled to (almost) zero time completes and the gate moves on (found stuck in greeting once)."""
    sim.engage()
    sim.command(P.Greet(culture_id=0, gesture=0, alpha_q15=Q15, beta_q15=beta_q15, tone=0))
    sim.run(100)
    assert sim.gate() == P.GateState.DONE
    assert sim.events(P.EventKind.GESTURE_DONE)
