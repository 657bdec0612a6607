"""The proxemic gate on the simulated board: dwell, hysteresis, step-back latency, fallback timing, one greeting per visit, faults, STOP, allowed transitions."""
from __future__ import annotations

import random
import statistics

import pytest

from fwsim import ALLOWED, FAULT_NOECHO, FAULT_NONE, FAULT_STUCK, Sim
from seagr import _protocol as P

G = P.GateState
E = P.EventKind
NEUTRAL_US = P.CONFIG_SPECS[P.ConfigKey.SERVO_NEUTRAL_US].default[0]

GREET = P.Greet(culture_id=0, gesture=0, alpha_q15=32768, beta_q15=32768, tone=0)


def assert_transitions_allowed(sim: Sim) -> None:
    state = G.IDLE
    for _, frm, to in sim.transitions:
        assert frm == state, f"transition log broken at {frm}->{to}"
        assert to in ALLOWED[frm], f"forbidden transition {G(frm).name} -> {G(to).name}"
        state = to
    assert sim.problem("refused_transition") == 0


def transition_time_ms(sim: Sim, to: int, after_us: int = 0) -> float:
    return next(t for t, _, s in sim.transitions if s == to and t >= after_us) / 1000


@pytest.fixture
def sim() -> Sim:
    s = Sim()
    s.hello()
    return s


def test_dwell_before_zone_entered(sim):
    sim.engage()
    entering = transition_time_ms(sim, G.ENTERING)
    engaged = transition_time_ms(sim, G.ENGAGED)
    assert 300 <= engaged - entering <= 301
    assert sim.events(E.ZONE_ENTERED)[0].gate_state == G.ENGAGED


def test_passing_by_shorter_than_dwell_is_not_an_entry(sim):
    sim.distance(3500)
    sim.run(500)
    for _ in range(5):
        sim.distance(1500)
        sim.run(200)  # in the zone for 200 ms < 300 ms dwell
        sim.distance(3500)
        sim.run(300)
    assert not sim.events(E.ZONE_ENTERED)
    assert G.ENGAGED not in [to for _, _, to in sim.transitions]


def test_leave_needs_hysteresis_and_time(sim):
    sim.engage()
    sim.command(GREET)
    sim.run_until(lambda: sim.gate() == G.DONE, 2000)
    sim.distance(2500 + 100)  # beyond d_max but inside the 150 mm hysteresis: still here
    sim.run(3000)
    assert not sim.events(E.ZONE_LEFT)
    sim.distance(2500 + 200)  # beyond: leaving, but back after 800 ms
    sim.run(800)
    sim.distance(2000)
    sim.run(1000)
    assert not sim.events(E.ZONE_LEFT)
    assert sim.gate() == G.DONE
    sim.distance(3000)
    t0 = sim.now_us
    sim.run_until(lambda: sim.events(E.ZONE_LEFT), 3000, step_ms=1)
    # the 5-reading median follows after 3 pings (<= 105 ms), then leave_ms = 1000 ms
    assert 1000 <= (sim.now_us - t0) / 1000 <= 1000 + 3 * 35 + 5
    assert sim.gate() == G.IDLE
    assert_transitions_allowed(sim)


def test_one_greeting_per_visit(sim):
    sim.engage()
    seq = sim.send(GREET)
    sim.run(3000)
    assert sim.gate() == G.DONE
    start = len(sim.frames)
    seq = sim.send(GREET)  # the host tries again: refused
    sim.run(5000)
    assert sim.answer_to(seq, P.Greet.ID, start) == [P.Nack(seq, P.Greet.ID, P.NackReason.WRONG_STATE)]
    assert len(sim.events(E.GESTURE_STARTED)) == 1
    assert not sim.events(E.FALLBACK_USED)  # no fallback either: already greeted
    sim.distance(3500)
    sim.run(1500)
    assert sim.events(E.ZONE_LEFT)
    sim.distance(1500)  # a new visit
    sim.run(600)
    sim.command(GREET)
    sim.run(1000)
    assert len(sim.events(E.GESTURE_STARTED)) == 2
    assert_transitions_allowed(sim)


def step_back_latency_ms(offset_ms: float, during_greeting: bool) -> tuple[float, Sim]:
    """Walk towards the robot across d_min at 1 m/s; ms from the crossing to the torso's first lean back."""
    s = Sim()
    s.hello()
    s.engage(1200)
    if during_greeting:
        s.command(P.Greet(culture_id=3, gesture=0, alpha_q15=32768, beta_q15=32768, tone=0))  # a handshake
    s.run(offset_ms)
    crossing_us = s.now_us + 700_000
    s.walk(300, 900)  # 1200 -> 300 mm in 900 ms: crosses 500 mm after 700 ms
    s.run(1200)
    lean = [t for t, ch, us in s.servo_events if ch == P.Servo.TORSO and t > crossing_us - 200_000 and us < NEUTRAL_US]
    assert lean, "the torso never leaned back"
    return (lean[0] - crossing_us) / 1000, s


def test_step_back_within_100_ms_of_crossing_d_min():
    latencies = []
    for i in range(12):
        latency, s = step_back_latency_ms(offset_ms=7.3 * i, during_greeting=False)
        latencies.append(latency)
        assert s.gate() == G.TOO_CLOSE
        assert s.events(E.TOO_CLOSE)
    assert max(latencies) <= 100, latencies
    assert statistics.median(latencies) <= 80


def test_step_back_aborts_a_gesture_within_one_frame():
    latency, s = step_back_latency_ms(offset_ms=300, during_greeting=True)
    assert latency <= 100
    aborted = s.events(E.GESTURE_ABORTED)
    assert aborted and aborted[0].detail == P.Gesture.HANDSHAKE
    too_close = s.events(E.TOO_CLOSE)[0]
    detect_us = too_close.time_ms * 1000
    # the arm was going forward; from the first frame after the detection it goes back
    arm = [(t, us) for t, ch, us in s.servo_events if ch == P.Servo.RIGHT_SHOULDER]
    before = [us for t, us in arm if t <= detect_us]
    after_arm = [us for t, us in arm if t > detect_us + 20_000]
    assert before[-1] > NEUTRAL_US and after_arm[0] < before[-1] and after_arm[-1] == NEUTRAL_US
    # from the first servo frame after the detection on, the torso only moves back (the bow is over)
    after = [(t, us) for t, ch, us in s.servo_events if ch == P.Servo.TORSO and t > detect_us]
    first_frame = detect_us + 20_000
    assert after[0][0] <= first_frame + 100
    pulses = [us for t, us in after if t <= detect_us + 250_000]
    assert pulses == sorted(pulses, reverse=True), "torso did not move straight back"
    assert s.status().step_backs == 1


def test_clear_only_beyond_d_min_plus_hysteresis(sim):
    sim.engage()
    sim.distance(300)
    sim.run(300)
    assert sim.gate() == G.TOO_CLOSE
    sim.distance(600)  # beyond d_min, inside the hysteresis (650)
    sim.run(1000)
    assert sim.gate() == G.TOO_CLOSE and not sim.events(E.CLEAR)
    sim.distance(700)
    sim.run(300)
    assert sim.events(E.CLEAR)[0].gate_state == G.IDLE and sim.gate() in (G.IDLE, G.ENTERING)
    sim.run(1500)
    assert sim.servo_us(P.Servo.TORSO) == NEUTRAL_US  # back at rest
    assert_transitions_allowed(sim)


def fallback_after_timeout(offset_ms: float) -> tuple[float, float]:
    """Engage with the host online but silent on GREET: (ms from timeout to FALLBACK_USED, ms to first head move)."""
    s = Sim()
    s.hello()
    s.run(offset_ms)
    s.distance(1500)
    s.run_until(lambda: s.gate() == G.ENGAGED, 2000, step_ms=1)
    engaged_us = next(t for t, _, to in s.transitions if to == G.ENGAGED)
    timeout_us = engaged_us + 1_500_000
    s.run_until(lambda: s.events(E.FALLBACK_USED), 2500, step_ms=1)
    fb = s.events(E.FALLBACK_USED)[0]
    assert fb.detail == 1  # timeout, not host lost
    started_us = next(t for t, _, to in s.transitions if to == G.GREETING)
    s.run(200)
    moved = next(t for t, ch, us in s.servo_events if ch == P.Servo.HEAD and t > engaged_us and us != NEUTRAL_US)
    return (started_us - timeout_us) / 1000, (moved - timeout_us) / 1000


def test_fallback_within_50_ms_of_host_timeout():
    results = [fallback_after_timeout(3.1 * i) for i in range(8)]
    decide = [r[0] for r in results]
    move = [r[1] for r in results]
    assert all(0 <= d <= 1 for d in decide), decide
    assert max(move) <= 50, move


def test_fallback_at_once_when_host_absent():
    s = Sim()  # the host never speaks
    s.distance(1500)
    s.run_until(lambda: s.events(E.FALLBACK_USED), 2000, heartbeat_ms=None, step_ms=1)
    s.advance_ms(3)
    engaged = transition_time_ms(s, G.ENGAGED)
    greeting = transition_time_ms(s, G.GREETING)
    assert greeting - engaged <= 1
    assert s.events(E.FALLBACK_USED)[0].detail == 2
    started = s.events(E.GESTURE_STARTED)
    assert started[0].detail == P.Gesture.NOD
    s.run(1000, heartbeat_ms=None)
    assert s.events(E.GESTURE_DONE) and s.gate() == G.DONE
    assert s.status().fallbacks == 1


def test_no_echo_fault_is_nobody_and_recovers(sim):
    sim.engage()
    sim.fault(FAULT_NOECHO)
    sim.run(1500)
    faults = sim.events(E.SENSOR_FAULT)
    assert faults and faults[0].detail == 1 and sim.gate() == G.FAULT
    sim.run(3000)
    assert not sim.events(E.GESTURE_STARTED) and not sim.events(E.FALLBACK_USED)
    sim.fault(FAULT_NONE)
    sim.run(200)
    assert sim.events(E.SENSOR_OK) and sim.gate() != G.FAULT
    assert_transitions_allowed(sim)


def test_stuck_echo_detected_counted_recovered(sim):
    sim.distance(1500)
    sim.run(200)
    sim.fault(FAULT_STUCK)
    t0 = sim.now_us
    sim.run_until(lambda: sim.events(E.SENSOR_FAULT), 500, step_ms=1)
    assert (sim.now_us - t0) / 1000 <= 60 + 35 + 2
    assert sim.events(E.SENSOR_FAULT)[0].detail == 2
    sim.run(2000)
    assert sim.gate() == G.FAULT and not sim.events(E.GESTURE_STARTED)
    st = sim.status()
    assert st.sonar_stuck == 1 and st.flags & P.StatusFlag.SENSOR_FAULT
    sim.fault(FAULT_NONE)
    sim.run(200)
    assert sim.events(E.SENSOR_OK)
    sim.run(400)
    assert sim.gate() in (G.ENTERING, G.ENGAGED)
    assert sim.problem("trigger_too_soon") == 0
    assert_transitions_allowed(sim)


def test_stop_aborts_latches_and_resume_clears(sim):
    sim.engage()
    sim.command(P.Greet(culture_id=3, gesture=0, alpha_q15=32768, beta_q15=32768, tone=0))  # handshake
    sim.run(400)
    sim.command(P.Stop())
    assert sim.gate() == G.STOPPED
    assert sim.events(E.GESTURE_ABORTED)[0].detail == P.Gesture.HANDSHAKE
    assert sim.events(E.STOPPED)
    sim.run(1000)
    rest = [sim.servo_us(ch) for ch in range(5)]
    assert rest == [NEUTRAL_US] * 5
    start = len(sim.frames)
    seq = sim.send(GREET)
    sim.run(100)
    assert sim.answer_to(seq, P.Greet.ID, start) == [P.Nack(seq, P.Greet.ID, P.NackReason.STOPPED)]
    writes = sim.servo_writes()
    sim.run(2000)
    assert sim.servo_writes() == writes, "a servo moved while latched"
    # too close overrides the latch
    sim.distance(300)
    sim.run(200)
    assert sim.gate() == G.TOO_CLOSE and sim.servo_us(P.Servo.TORSO) < NEUTRAL_US
    sim.distance(1500)
    sim.run(500)
    assert sim.gate() == G.STOPPED
    sim.command(P.Resume())
    assert sim.events(E.RESUMED) and sim.gate() == G.DONE  # this visitor was greeted already
    assert_transitions_allowed(sim)


def test_stop_latch_survives_a_sonar_fault_while_too_close(sim):
    """STOP while stepped back, then a stuck echo line and its recovery: the gate comes back stopped,
    and nobody is greeted (not even by the fallback) until RESUME."""
    sim.distance(300)
    sim.run(300)
    assert sim.gate() == G.TOO_CLOSE
    sim.command(P.Stop())
    sim.fault(FAULT_STUCK)
    sim.run(500)
    assert sim.gate() == G.FAULT
    sim.fault(FAULT_NONE)
    sim.distance(1500)
    sim.run(3000)
    assert sim.gate() == G.STOPPED
    assert not sim.events(E.GESTURE_STARTED) and not sim.events(E.FALLBACK_USED)
    assert sim.status().flags & P.StatusFlag.LATCHED
    sim.command(P.Resume())
    sim.run(3000)
    assert sim.events(E.FALLBACK_USED) and sim.events(E.GESTURE_STARTED)  # greeting again after RESUME
    assert_transitions_allowed(sim)


def test_dwell_counts_only_inside_d_max(sim):
    """One reading inside d_max starts the dwell; standing beyond d_max (inside the leave hysteresis)
    ends it: the zone is not entered from outside [d_min, d_max]."""
    sim.distance(2450)
    sim.run_until(lambda: sim.gate() == G.ENTERING, 500, step_ms=1)
    sim.distance(2640)
    sim.run(2000)
    assert not sim.events(E.ZONE_ENTERED)
    assert sim.gate() == G.IDLE
    assert_transitions_allowed(sim)


def test_config_defaults_refused_while_a_save_is_writing(sim):
    """CONFIG_DEFAULTS during CONFIG_SAVE's write is refused: RAM, EEPROM and the config_default flag stay consistent."""
    sim.command(P.ConfigSet(P.ConfigKey.D_MAX_MM, 0, 2000))
    save_seq = sim.send(P.ConfigSave())
    sim.run(5)
    start = len(sim.frames)
    seq = sim.send(P.ConfigDefaults())
    sim.run(20)
    assert sim.answer_to(seq, P.ConfigDefaults.ID, start) == [
        P.Nack(seq, P.ConfigDefaults.ID, P.NackReason.WRONG_STATE)]
    sim.run(1000)
    assert sim.answer_to(save_seq, P.ConfigSave.ID) == [P.Ack(save_seq, P.ConfigSave.ID)]
    assert not sim.status().flags & P.StatusFlag.CONFIG_DEFAULT


def test_sonar_rate_and_trigger_spacing(sim):
    sim.distance(1500)
    t0, n0 = sim.now_us, sim.triggers()
    sim.run(10_000)
    rate_hz = (sim.triggers() - n0) / ((sim.now_us - t0) / 1e6)
    assert 28 <= rate_hz <= 29  # every 35 ms
    assert sim.min_trigger_gap_us() >= 30_000 and sim.problem("trigger_too_soon") == 0
    sim.distance(0)  # nothing in range: each ping times out, the rate holds
    t0, n0 = sim.now_us, sim.triggers()
    sim.run(5000)
    assert (sim.triggers() - n0) / ((sim.now_us - t0) / 1e6) >= 28


def test_clock_wrap_is_harmless():
    """The core's 32-bit microsecond clock wraps 2 s into this run, in the middle of a visit."""
    s = Sim(clock_offset_us=2**32 - 2_000_000)
    s.hello()
    s.engage()
    s.run(2500)  # the fallback (host timeout) straddles the wrap
    assert s.events(E.FALLBACK_USED)
    s.run(1000)
    assert s.gate() == G.DONE
    s.distance(3500)
    s.run(1500)
    assert s.events(E.ZONE_LEFT)
    assert s.min_trigger_gap_us() >= 30_000
    beats = [m.uptime_ms for m in s.of_type(P.Heartbeat)]
    assert all(b - a == 250 for a, b in zip(beats, beats[1:]))
    assert_transitions_allowed(s)


def test_long_random_runs_only_allowed_transitions():
    """Ten simulated minutes per seed of random visitors, faults, host silence and commands."""
    for seed in range(4):
        rng = random.Random(seed)
        s = Sim()
        s.hello()
        greetings_in_visit = 0
        for _ in range(400):
            r = rng.random()
            if r < 0.35:
                s.walk(rng.choice([0, 200, 400, 800, 1500, 2400, 2700, 3500]), rng.randint(0, 3000))
            elif r < 0.42:
                s.fault(rng.choice([FAULT_NONE, FAULT_NONE, FAULT_NOECHO, FAULT_STUCK]))
            elif r < 0.6:
                s.send(P.Greet(culture_id=rng.randrange(len(P.CULTURES)), gesture=rng.randrange(8),
                               alpha_q15=rng.randint(1, 32768), beta_q15=rng.randint(1, 32768), tone=rng.randint(0, 1)))
            elif r < 0.63:
                s.send(P.Stop())
            elif r < 0.7:
                s.send(P.Resume())
            s.run(rng.choice([50, 300, 1500]), heartbeat_ms=None if rng.random() < 0.2 else 200)
        assert_transitions_allowed(s)
        for m in s.of_type(P.Event):
            if m.event == E.ZONE_LEFT:
                greetings_in_visit = 0
            elif m.event == E.GESTURE_STARTED:
                greetings_in_visit += 1
                assert greetings_in_visit == 1, f"seed {seed}: two greetings in one visit"
        assert s.problems() == {k: 0 for k in s.problems()}


def test_distance_measured_to_the_millimetre(sim):
    for mm in (250, 1234, 2500, 3999):
        sim.distance(mm)
        sim.run(300)
        assert abs(sim.status().distance_mm - mm) <= 1, mm


def test_one_spurious_reading_changes_nothing(sim):
    sim.distance(3500)
    sim.run(500)
    sim.distance(1500)  # one ping's worth of a reflection inside the zone: the median ignores it
    sim.run(30)
    sim.distance(3500)
    sim.run(500)
    assert G.ENTERING not in [to for _, _, to in sim.transitions]
    sim.engage()
    sim.distance(200)  # a single close reading (a hand waved past): no step-back without a second one
    sim.run(30)
    sim.distance(1500)
    sim.run(300)
    assert not sim.events(E.TOO_CLOSE)


def test_status_led_patterns(sim):
    def pattern(ms: int) -> list[bool]:
        seen = []
        for _ in range(ms // 10):
            sim.run(10)
            seen.append(sim.led())
        return seen
    sim.distance(3500)
    idle = pattern(2000)  # idle with the host online: a blip every 2 s
    assert 0 < sum(idle) <= 6
    sim.engage()
    assert all(pattern(300))  # someone engaged: steady
    sim.fault(FAULT_STUCK)
    sim.run(300)
    fault = pattern(1000)  # sonar fault: 5 Hz
    assert 4 <= sum(b and not a for a, b in zip(fault, fault[1:])) <= 6
