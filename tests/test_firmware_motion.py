"""Gestures on the simulated board's servo pulses: alpha in the amplitudes, beta in the durations, smooth motion, per-culture joints, calibration limits."""
from __future__ import annotations

import random

import pytest

from fwsim import FRAME_US, Sim
from seagr import _protocol as P

S = P.Servo
K = P.ConfigKey
NEUTRAL_US = P.CONFIG_SPECS[P.ConfigKey.SERVO_NEUTRAL_US].default[0]
US_PER_10DEG = P.CONFIG_SPECS[P.ConfigKey.SERVO_US_PER_10DEG].default[0]
Q15 = 32768


def greet(sim: Sim, culture: int, alpha: float = 1.0, beta: float = 1.0, gesture: int = 0) -> list[tuple[int, int, int]]:
    """Engage, GREET, run until done; the servo changes from the gesture's start on."""
    sim.engage()
    start_events = len(sim.servo_events)
    sim.command(P.Greet(culture_id=culture, gesture=gesture, alpha_q15=round(alpha * Q15), beta_q15=round(beta * Q15), tone=0))
    sim.run_until(lambda: sim.gate() == P.GateState.DONE, 5000)
    sim.run(100)
    return sim.servo_events[start_events:]


def excursion_us(events, channel) -> int:
    return max((abs(us - NEUTRAL_US) for _, ch, us in events if ch == channel), default=0)


def motion_span_ms(events, channel) -> float:
    times = [t for t, ch, _ in events if ch == channel]
    return (times[-1] - times[0]) / 1000 if times else 0.0


@pytest.fixture
def sim() -> Sim:
    s = Sim()
    s.hello()
    return s


def test_alpha_scales_amplitude():
    peaks = {}
    for alpha in (1.0, 0.85, 0.65):
        s = Sim()
        s.hello()
        peaks[alpha] = excursion_us(greet(s, culture=0, alpha=alpha), S.HEAD)
    # neutral culture: a 15 degree nod at 111 us per 10 degrees = 166 us, times alpha (paper Table 2)
    assert abs(peaks[1.0] - 15 * US_PER_10DEG / 10) <= 2
    for alpha in (0.85, 0.65):
        assert abs(peaks[alpha] - peaks[1.0] * alpha) <= 2, peaks


def test_beta_scales_duration():
    spans = {}
    for beta in (1.0, 0.65):
        s = Sim()
        s.hello()
        spans[beta] = motion_span_ms(greet(s, culture=1, beta=beta), S.TORSO)  # a 1.8 s bow
    assert abs(spans[1.0] - 1800) <= 60, spans
    assert abs(spans[0.65] - 0.65 * spans[1.0]) <= 40, spans


def test_each_culture_moves_its_gesture_joints():
    expect = {  # gesture -> joints that move
        P.Gesture.NOD: {S.HEAD},
        P.Gesture.BOW: {S.HEAD, S.TORSO},
        P.Gesture.NAMASTE: {S.HEAD, S.LEFT_SHOULDER, S.RIGHT_SHOULDER},
        P.Gesture.WAI: {S.HEAD, S.TORSO, S.LEFT_SHOULDER, S.RIGHT_SHOULDER},
        P.Gesture.HANDSHAKE: {S.RIGHT_SHOULDER, S.RIGHT_ELBOW},
        P.Gesture.VERBAL: {S.HEAD},
    }
    for culture in P.CULTURES:
        s = Sim()
        s.hello()
        gesture = P.Gesture[culture["gesture"].upper()]
        events = greet(s, culture=culture["id"])
        moved = {ch for _, ch, us in events if us != NEUTRAL_US}
        assert moved == expect[gesture], (culture["key"], moved)
        primary = {P.Gesture.NOD: S.HEAD, P.Gesture.BOW: S.TORSO, P.Gesture.HANDSHAKE: S.RIGHT_SHOULDER,
                   P.Gesture.VERBAL: S.HEAD, P.Gesture.NAMASTE: S.HEAD, P.Gesture.WAI: S.HEAD}[gesture]
        # G_base from the catalogue is the primary joint's excursion
        assert abs(excursion_us(events, primary) - culture["amplitude_deg"] * US_PER_10DEG / 10) <= 2, culture["key"]
        assert all(s.servo_us(ch) == NEUTRAL_US for ch in range(5)), "not back at rest"
        started = s.events(P.EventKind.GESTURE_STARTED)[-1]
        done = s.events(P.EventKind.GESTURE_DONE)[-1]
        assert started.detail == done.detail == gesture
        assert abs((done.time_ms - started.time_ms) - culture["duration_ms"]) <= 25, culture["key"]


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
