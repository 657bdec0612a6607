"""The proxemic gate: step-back latency, the fallback nod, sonar faults (written once, run on the native core and on the AVR binary: tests/board.py); dwell, hysteresis, one greeting per visit, STOP and the allowed transitions on the native core."""
from __future__ import annotations

import random
import statistics

import pytest
from board import NEUTRAL_US, excursion_us
from fwsim import ALLOWED, FAULT_NOECHO, FAULT_NONE, FAULT_STUCK, Sim
from hil import motion_span, onset

from seagr import _protocol as P

G = P.GateState
E = P.EventKind
S = P.Servo
HOST_TIMEOUT_MS = P.CONFIG_SPECS[P.ConfigKey.HOST_TIMEOUT_MS].default
US_PER_DEG = P.CONFIG_SPECS[P.ConfigKey.SERVO_US_PER_10DEG].default[0] / 10  # default calibration
STEP_BACK_TARGET_MS = 100  # DESIGN section 5
FALLBACK_TARGET_MS = 50
FALLBACK_Q = P.Q15_FALLBACK / P.Q15_ONE  # g_neutral: alpha = beta = 0.85
NEUTRAL = next(c for c in P.CULTURES if c["key"] == "neutral")
JOINTS = (S.HEAD, S.TORSO, S.LEFT_SHOULDER, S.RIGHT_SHOULDER, S.RIGHT_ELBOW)
ARRIVE = "0 distance 3500\n80 distance "  # the visitor arrives after the first ping (one inside at boot is not greeted)

GREET = P.Greet(culture_id=0, gesture=0, alpha_q15=32768, beta_q15=32768, tone=0)
FOLLOWUP_MS = P.CONFIG_SPECS[P.ConfigKey.FOLLOWUP_MS].default
# the events that end or interrupt a greeting or take the gate out of done
EPISODES = {E.GESTURE_DONE, E.GESTURE_ABORTED, E.TOO_CLOSE, E.CLEAR, E.SENSOR_FAULT, E.SENSOR_OK, E.STOPPED, E.RESUMED,
            E.ESTOP_OPEN, E.ZONE_LEFT}


def assert_transitions_allowed(sim: Sim) -> None:
    state = G.IDLE
    for _, frm, to in sim.transitions:
        assert frm == state, f"transition log broken at {frm}->{to}"
        assert to in ALLOWED[frm], f"forbidden transition {G(frm).name} -> {G(to).name}"
        state = to
    assert sim.problem("refused_transition") == 0


def transition_time_ms(sim: Sim, to: int, after_us: int = 0) -> float:
    return next(t for t, _, s in sim.transitions if s == to and t >= after_us) / 1000


def kinds(events: list[P.Event]) -> list[int]:
    """The event kinds in order."""
    return [e.event for e in events]


def ms_series(board, channel: int) -> list[tuple[int, int]]:
    """A channel's servo history in whole milliseconds (the AVR harness's resolution), for tests/hil.py's helpers."""
    return [(int(t), us) for t, us in board.servo_history(channel)]


# --- on both boards -----------------------------------------------------------------------------

@pytest.mark.parametrize("cross_ms", [200, 480, 1100], ids=["entering", "during-fallback-nod", "after-greeting"])
def test_too_close_steps_back_within_100_ms(open_board, cross_ms):
    """A visitor steps from 1.2 m to 0.3 m (host silent): the torso leans back within 100 ms, any gesture aborts, the
    other joints rest while stepped back, and the robot comes back to rest once the visitor is beyond d_min + hysteresis."""
    clear_ms = cross_ms + 1500
    board = open_board(f"{ARRIVE}1200\n{cross_ms} distance 300\n{clear_ms} distance 1200\n", speed=0)
    board.wait_event(E.CLEAR, clear_ms + 1000)
    board.advance_until(lambda: abs(board.servo_us(S.TORSO) - NEUTRAL_US) <= board.jitter_us, 1500)
    status = board.status()
    events = board.events()
    t_cross = next(t for t, mm in board.target_history() if mm == 300)
    torso = ms_series(board, S.TORSO)
    t_back = onset(torso, t_cross, neutral_us=NEUTRAL_US, tol_us=max(board.jitter_us, 1))
    assert t_back is not None, f"the torso never leaned back: {torso}"
    latency_ms = t_back - t_cross
    assert latency_ms <= STEP_BACK_TARGET_MS, f"step-back began {latency_ms} ms after crossing d_min"
    lean_us = min(us for t, us in torso if t_cross < t < clear_ms)
    assert lean_us < NEUTRAL_US - 100, f"torso leaned back only to {lean_us} us"
    too_close = board.wait_event(E.TOO_CLOSE, 0)
    assert too_close.time_ms - t_cross <= STEP_BACK_TARGET_MS + board.clock_slack_ms
    assert status.step_backs == 1
    for ch in (S.HEAD, S.LEFT_SHOULDER, S.RIGHT_SHOULDER, S.RIGHT_ELBOW):  # the step-back move takes 250 ms
        assert excursion_us(board, ch, t_back + 300, clear_ms) <= board.jitter_us, f"{ch.name} not at rest while stepped back"
    if cross_ms == 480:
        assert E.GESTURE_ABORTED in kinds(events), "the fallback nod was not aborted"
    board.record(f"step-back-{cross_ms}", step_back_latency_ms=latency_ms, too_close_event_ms=too_close.time_ms - t_cross)


def test_silent_host_gets_the_fallback_nod_at_once(open_board):
    """Nobody answers, ever: on zone entered the board greets on its own, in the same millisecond, with g_neutral
    (a nod at alpha = beta = 0.85), says why, and greets this visitor once."""
    board = open_board(f"{ARRIVE}1500\n", speed=0)
    in_order = [board.recv_match(P.Event, lambda e, k=k: e.event == k, timeout_ms=timeout_ms)  # read as a stream
                for k, timeout_ms in ((E.ZONE_ENTERED, 1000), (E.FALLBACK_USED, 50), (E.GESTURE_STARTED, 50),
                                      (E.GESTURE_DONE, 2000))]
    assert None not in in_order, f"not zone entered, fallback, started, done in that order: {in_order}"
    zone, fb, started, done = in_order
    status = board.status()
    order = kinds(board.events())
    assert fb.detail == P.FallbackReason.NO_HOST and fb.time_ms - zone.time_ms <= 1
    assert started.detail == done.detail == P.Gesture.NOD
    amp_us = excursion_us(board, S.HEAD, started.time_ms - 5)
    expected_us = NEUTRAL["amplitude_deg"] * US_PER_DEG * FALLBACK_Q
    assert abs(amp_us - expected_us) <= 2 + board.jitter_us, f"nod of {amp_us} us, expected {expected_us:.0f}"
    span = motion_span(ms_series(board, S.HEAD), started.time_ms - 5, tol_us=max(board.jitter_us, 1))
    nominal_ms = NEUTRAL["duration_ms"] * FALLBACK_Q
    assert span is not None and 0.5 * nominal_ms <= span[1] - span[0] <= 1.1 * nominal_ms + 20, span
    for ch in (S.TORSO, S.LEFT_SHOULDER, S.RIGHT_SHOULDER, S.RIGHT_ELBOW):
        assert excursion_us(board, ch) <= board.jitter_us, f"{ch.name} moved in a nod"
    assert status.fallbacks == 1 and status.greetings == 0 and status.gate_state == G.DONE
    assert order.count(E.GESTURE_STARTED) == 1, "more than one greeting for one visit"


def test_fallback_within_50_ms_of_the_host_timeout(open_board, board_kind):
    """The host is online but sends no GREET: 1.5 s after zone entered the board decides (within 1 ms) and the nod's
    first move follows within 50 ms; arrivals spread over a ping period on the native board, one on the AVR's."""
    for arrive_ms in [80 + 3.1 * i for i in range(8 if board_kind == "native" else 1)]:
        board = open_board(f"0 distance 3500\n{arrive_ms:.1f} distance 1500\n")
        board.hello()
        board.wait_event(E.GESTURE_DONE, 4000)
        status = board.status()
        zone, fb = board.wait_event(E.ZONE_ENTERED, 0), board.wait_event(E.FALLBACK_USED, 0)
        assert fb.detail == P.FallbackReason.TIMEOUT, "fallback for a reason other than the host timeout"
        timeout_at_ms = zone.time_ms + HOST_TIMEOUT_MS
        assert 0 <= fb.time_ms - timeout_at_ms <= 1
        t_move = onset(ms_series(board, S.HEAD), timeout_at_ms - 20, neutral_us=NEUTRAL_US, tol_us=max(board.jitter_us, 1))
        assert t_move is not None
        latency_ms = t_move - timeout_at_ms
        assert latency_ms <= FALLBACK_TARGET_MS, f"fallback nod began {latency_ms} ms after the host timeout"
        assert status.fallbacks == 1 and status.greetings == 0
        board.record("fallback-timeout", fallback_latency_ms=latency_ms, fallback_event_ms=fb.time_ms - timeout_at_ms)


@pytest.mark.parametrize("fault,detail,counter", [("noecho", 1, "sonar_timeouts"), ("stuck", 2, "sonar_stuck")])
def test_sonar_fault_means_no_greeting_then_recovery(open_board, fault, detail, counter):
    """An engaged visitor at 1.5 m, the host online but silent, and the sonar breaks: the fault is reported (a stuck
    echo line within 97 ms), nobody is greeted (not even by the fallback) and nothing moves; the sensor recovers and
    the visitor is taken in again."""
    t_fault, t_recover = 600, 2600
    board = open_board(f"{ARRIVE}1500\n{t_fault} fault {fault}\n{t_recover} fault none\n")
    board.hello()
    board.wait_event(E.ZONE_ENTERED, 1000)
    fault_ev = board.wait_event(E.SENSOR_FAULT, 1500)
    during = board.status()
    assert fault_ev.detail == detail and t_fault - board.clock_slack_ms <= fault_ev.time_ms < t_recover
    if fault == "stuck":
        assert fault_ev.time_ms - t_fault <= 60 + 35 + 2 + board.clock_slack_ms
    assert during.gate_state == G.FAULT and during.flags & P.StatusFlag.SENSOR_FAULT
    ok = board.wait_event(E.SENSOR_OK, t_recover + 500)
    assert ok.time_ms >= t_recover - board.clock_slack_ms
    board.wait_event(E.ZONE_ENTERED, 2000, lambda e: e.time_ms > ok.time_ms)
    after = board.status()
    early = [e for e in board.events() if e.time_ms < ok.time_ms]
    assert E.GESTURE_STARTED not in kinds(early) and E.FALLBACK_USED not in kinds(early), \
        f"greeted with a broken sonar: {[E(k).name for k in kinds(early)]}"
    for ch in JOINTS:
        assert excursion_us(board, ch, 0, ok.time_ms) <= board.jitter_us, f"{ch.name} moved during the fault"
    assert getattr(after, counter) >= 1 and not after.flags & P.StatusFlag.SENSOR_FAULT


def test_sonar_stuck_while_too_close_is_one_episode(open_board):
    """The echo line sticks while the visitor is too close: one step-back and a fault, not a storm of
    too_close <-> fault transitions (each counted as another step-back)."""
    board = open_board(f"{ARRIVE}1200\n600 distance 300\n1500 fault stuck\n2200 fault none\n2300 distance 1200\n",
                       speed=0)
    board.wait_event(E.CLEAR, 3500, lambda e: e.time_ms >= 2300)
    status = board.status()
    events = board.events()
    names = [E(k).name for k in kinds(events)]
    assert board.wait_event(E.SENSOR_FAULT, 0).detail == 2
    assert kinds(events).count(E.TOO_CLOSE) <= 2, f"gate oscillated: {names}"
    assert status.step_backs <= 2, f"{status.step_backs} step-backs for one too-close visitor"


# --- native only: exact virtual-time instants (dwell to the millisecond, 12 crossings over a ping period) and the
# --- core's internals (its transition log, HAL problem counters, LED level); on simavr each would take many seconds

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
    assert [to for _, _, to in sim.transitions].count(G.ENTERING) == 5  # each pass was seen: the dwell began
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
    """One greeting per visit, and its one follow-up GREET (the second turn, tests/test_firmware_followup.py)."""
    sim.engage()
    sim.send(GREET)
    sim.run(3000)
    assert sim.gate() == G.DONE
    start = len(sim.frames)
    seq = sim.send(GREET)  # the follow-up, within followup_ms of gesture_done: accepted
    sim.run(3000)
    assert sim.answer_to(seq, P.Greet.ID, start) == [P.Ack(seq, P.Greet.ID)] and sim.gate() == G.DONE
    start = len(sim.frames)
    seq = sim.send(GREET)  # the host tries again: refused
    sim.run(5000)
    assert sim.answer_to(seq, P.Greet.ID, start) == [P.Nack(seq, P.Greet.ID, P.NackReason.WRONG_STATE)]
    assert len(sim.events(E.GESTURE_STARTED)) == 2
    assert not sim.events(E.FALLBACK_USED)  # no fallback either: already greeted
    sim.distance(3500)
    sim.run(1500)
    assert sim.events(E.ZONE_LEFT)
    sim.distance(1500)  # a new visit
    sim.run(600)
    sim.command(GREET)
    sim.run(1000)
    assert len(sim.events(E.GESTURE_STARTED)) == 3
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


def test_stop_aborts_holds_latches_and_resume_clears(sim):
    """STOP mid-handshake: the gesture stops where it is and every joint holds its pulse (nothing glides home);
    GREET is refused; a visitor too close is not stepped back from; RESUME clears it and glides to rest."""
    sim.engage()
    sim.command(P.Greet(culture_id=3, gesture=0, alpha_q15=32768, beta_q15=32768, tone=0))  # handshake
    sim.run(400)
    sim.command(P.Stop())
    assert sim.gate() == G.STOPPED
    assert sim.events(E.GESTURE_ABORTED)[0].detail == P.Gesture.HANDSHAKE
    assert [e.detail for e in sim.events(E.STOPPED)] == [P.StopReason.HOST]
    held = [sim.servo_us(ch) for ch in range(5)]
    assert held != [NEUTRAL_US] * 5, "the arm should be out when STOP comes"
    sim.run(1000)
    assert [sim.servo_us(ch) for ch in range(5)] == held
    start = len(sim.frames)
    seq = sim.send(GREET)
    sim.run(100)
    assert sim.answer_to(seq, P.Greet.ID, start) == [P.Nack(seq, P.Greet.ID, P.NackReason.STOPPED)]
    # too close under STOP: no step-back, nothing moves
    changes = len(sim.servo_events)
    sim.distance(300)
    sim.run(1000)
    assert sim.gate() == G.STOPPED and not sim.events(E.TOO_CLOSE) and sim.status().step_backs == 0
    assert len(sim.servo_events) == changes and [sim.servo_us(ch) for ch in range(5)] == held
    sim.distance(1500)
    sim.run(500)
    sim.command(P.Resume())
    assert [e.detail for e in sim.events(E.RESUMED)] == [P.ResumeReason.HOST]
    assert sim.gate() == G.DONE  # this visitor was greeted already
    sim.run(1500)
    assert [sim.servo_us(ch) for ch in range(5)] == [NEUTRAL_US] * 5
    assert_transitions_allowed(sim)


def test_stop_during_a_step_back_holds_it(sim):
    """STOP while stepped back: the step-back stops where it is (the torso holds its pulse), the base stops,
    the gate goes stopped; a stuck echo line and its recovery leave it stopped, and nobody is greeted (not even
    by the fallback) until RESUME."""
    sim.distance(300)
    sim.run(300)
    assert sim.gate() == G.TOO_CLOSE
    sim.command(P.Stop())
    assert sim.gate() == G.STOPPED
    torso = sim.servo_us(P.Servo.TORSO)
    assert torso < NEUTRAL_US
    sim.fault(FAULT_STUCK)
    sim.run(500)
    assert sim.gate() == G.STOPPED and sim.servo_us(P.Servo.TORSO) == torso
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


def ping_rate_hz(sim: Sim, ms: float) -> float:
    t0, n0 = sim.now_us, sim.triggers()
    sim.run(ms)
    return (sim.triggers() - n0) / ((sim.now_us - t0) / 1e6)


def test_sonar_rate_and_trigger_spacing(sim):
    sim.distance(1000)
    assert 28 <= ping_rate_hz(sim, 10_000) <= 29  # every 35 ms
    assert sim.min_trigger_gap_us() >= 30_000 and sim.problem("trigger_too_soon") == 0
    sim.distance(0)  # nothing in range: the ~38 ms echo; the next ping goes out when it has fallen
    before = sim.status()
    empty_hz = ping_rate_hz(sim, 5000)
    assert 25 <= empty_hz <= 26.5, empty_hz
    after = sim.status()
    assert after.sonar_timeouts == before.sonar_timeouts and not after.flags & P.StatusFlag.SENSOR_FAULT
    assert after.distance_mm == 0 and after.gate_state == G.IDLE and not sim.events(E.SENSOR_FAULT)
    sim.fault(FAULT_NOECHO)  # no echo at all: each ping times out, the rate holds
    assert ping_rate_hz(sim, 5000) >= 28
    assert sim.status().sonar_timeouts - after.sonar_timeouts >= 25 and sim.events(E.SENSOR_FAULT)
    assert sim.min_trigger_gap_us() >= 30_000 and sim.problem("trigger_too_soon") == 0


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
    """Ten simulated minutes per seed of random visitors, faults, host silence and commands: at most a greeting and
    its follow-up per visit, the follow-up only straight after the greeting's gesture_done, the fallback only first."""
    followups = 0
    for seed in range(4):
        rng = random.Random(seed)
        s = Sim()
        s.hello()
        greetings_in_visit, last = 0, None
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
            elif m.event == E.FALLBACK_USED:
                assert greetings_in_visit == 0, f"seed {seed}: a fallback after a greeting of the visit"
            elif m.event == E.GESTURE_STARTED and greetings_in_visit:
                assert greetings_in_visit == 1, f"seed {seed}: three greetings in one visit"
                assert last.event == E.GESTURE_DONE and m.time_ms - last.time_ms < FOLLOWUP_MS, \
                    f"seed {seed}: a second greeting not straight after the first one's gesture_done: {last}, {m}"
                followups += 1
            if m.event == E.GESTURE_STARTED:
                greetings_in_visit += 1
            if m.event in EPISODES:
                last = m
        assert s.problems() == {k: 0 for k in s.problems()}
    assert followups, "no follow-up GREET was accepted in these runs"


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
