"""HIL tests of the board's own safety and fallbacks on the real AVR binary: step-back, fallback nod, sonar faults, stack and loop time."""
from __future__ import annotations

import statistics
import time

import pytest
from hil import NEUTRAL_US, SERVO_JITTER_US, RawClient, Simavr, excursion, motion_span, onset, record

from seagr import _protocol as P
from seagr.board.link import Link

S = P.Servo
E = P.EventKind
US_PER_DEG = P.CONFIG_SPECS[P.ConfigKey.SERVO_US_PER_10DEG].default[0] / 10  # default calibration
D_MIN_MM = P.CONFIG_SPECS[P.ConfigKey.D_MIN_MM].default
HOST_TIMEOUT_MS = P.CONFIG_SPECS[P.ConfigKey.HOST_TIMEOUT_MS].default
STEP_BACK_TARGET_MS = 100  # DESIGN section 5
FALLBACK_TARGET_MS = 50
FALLBACK_Q = P.Q15_FALLBACK / P.Q15_ONE  # g_neutral: alpha = beta = 0.85
NEUTRAL = next(c for c in P.CULTURES if c["key"] == "neutral")
JOINTS = (S.HEAD, S.TORSO, S.LEFT_SHOULDER, S.RIGHT_SHOULDER, S.RIGHT_ELBOW)
STACK_MIN_BYTES = 512  # DESIGN section 5: free stack under load
ARRIVE = "0 distance 3500\n80 distance "  # the visitor arrives after the first ping (one inside at boot is not greeted)
LOOP_SANITY_US = 5000  # a generous bound (the 1 ms target is reported by the bench, not asserted)


def run_silent(scenario: str, until_ms: float, label: str) -> tuple[Simavr, list[P.Event], P.Status]:
    """Run a scenario with a host that opens the port and says nothing until until_ms; then one STATUS."""
    with Simavr(scenario, speed=0.0, label=label) as sim, RawClient(sim.pty) as c:
        c.wait_for(lambda m: isinstance(m, P.Hello))
        sim.wait_sim_ms(until_ms)
        events = [m for _, m in c.messages(P.Event)]
        status = c.request(P.StatusReq(), 1, P.Status)
    return sim, events, status


def kinds(events: list[P.Event]) -> list[int]:
    """The event kinds in order."""
    return [e.event for e in events]


def first(events: list[P.Event], kind: E) -> P.Event:
    """The first event of a kind, or AssertionError naming what came."""
    for e in events:
        if e.event == kind:
            return e
    raise AssertionError(f"no {kind.name} event; got {[E(k).name for k in kinds(events)]}")


@pytest.mark.parametrize("cross_ms", [200, 480, 1100], ids=["entering", "during-fallback-nod", "after-greeting"])
def test_too_close_steps_back_within_target(cross_ms):
    """A visitor steps from 1.2 m to 0.3 m: the torso leans back within 100 ms, any gesture aborts, and
    the robot comes back to rest once the visitor is back beyond d_min + hysteresis."""
    clear_ms = cross_ms + 1500
    scenario = f"{ARRIVE}1200\n{cross_ms} distance 300\n{clear_ms} distance 1200\n"
    sim, events, status = run_silent(scenario, clear_ms + 1200, f"step-back-{cross_ms}")
    torso = sim.servo_series(S.TORSO)
    crossing = [t for t, mm in sim.run.dist if mm == 300]
    assert crossing, sim.run.dist
    t_cross = crossing[0]
    t_back = onset(torso, t_cross, neutral_us=NEUTRAL_US)
    assert t_back is not None, f"the torso never leaned back: {torso}"
    latency_ms = t_back - t_cross
    lean_us = min(us for t, us in torso if t_cross < t < clear_ms)
    assert lean_us < NEUTRAL_US - 100, f"torso leaned back only to {lean_us} us"
    assert latency_ms <= STEP_BACK_TARGET_MS, f"step-back began {latency_ms} ms after crossing d_min"
    too_close = first(events, E.TOO_CLOSE)
    assert too_close.time_ms - t_cross <= STEP_BACK_TARGET_MS
    assert status.step_backs == 1
    for ch in (S.HEAD, S.LEFT_SHOULDER, S.RIGHT_SHOULDER, S.RIGHT_ELBOW):
        late = [us for t, us in sim.servo_series(ch) if t_back + 300 <= t < clear_ms]  # 250 ms step-back move
        assert all(abs(us - NEUTRAL_US) <= SERVO_JITTER_US for us in late), f"{ch.name} not at rest while stepped back"
    assert E.CLEAR in kinds(events), "never cleared after the visitor stepped back out"
    assert abs(torso[-1][1] - NEUTRAL_US) <= SERVO_JITTER_US, "torso did not return to neutral after clearing"
    if cross_ms == 480:
        assert E.GESTURE_ABORTED in kinds(events), "the fallback nod was not aborted"
    record(f"step-back-{cross_ms}", step_back_latency_ms=latency_ms, too_close_event_ms=too_close.time_ms - t_cross)


def test_silent_host_gets_the_fallback_nod():
    """Nobody answers: the board greets on its own with g_neutral, a nod at alpha = beta = 0.85, and says so."""
    sim, events, status = run_silent(f"{ARRIVE}1500\n", 1600, "fallback-silent")
    zone = first(events, E.ZONE_ENTERED)
    fb = first(events, E.FALLBACK_USED)
    started = first(events, E.GESTURE_STARTED)
    done = first(events, E.GESTURE_DONE)
    assert kinds(events).index(E.ZONE_ENTERED) < kinds(events).index(E.FALLBACK_USED) < kinds(events).index(E.GESTURE_STARTED)
    assert started.detail == P.Gesture.NOD and done.detail == P.Gesture.NOD
    assert fb.time_ms - zone.time_ms <= HOST_TIMEOUT_MS + FALLBACK_TARGET_MS
    head = sim.servo_series(S.HEAD)
    amp = excursion(head, started.time_ms - 5)
    expected = NEUTRAL["amplitude_deg"] * US_PER_DEG * FALLBACK_Q
    assert abs(amp - expected) <= 0.12 * expected + 3, f"nod of {amp} us, expected {expected:.0f}"
    span = motion_span(head, started.time_ms - 5)
    assert span is not None
    assert 0.5 * NEUTRAL["duration_ms"] * FALLBACK_Q <= span[1] - span[0] <= 1.1 * NEUTRAL["duration_ms"] * FALLBACK_Q + 20
    for ch in (S.TORSO, S.LEFT_SHOULDER, S.RIGHT_SHOULDER, S.RIGHT_ELBOW):
        assert excursion(sim.servo_series(ch)) <= SERVO_JITTER_US, f"{ch.name} moved in a nod"
    assert status.fallbacks == 1 and status.greetings == 0
    assert kinds(events).count(E.GESTURE_STARTED) == 1, "more than one greeting for one visit"


def test_host_timeout_fallback_begins_within_target():
    """The host is up but sends no GREET: the fallback nod starts within 50 ms of the 1.5 s host timeout."""
    with Simavr(f"{ARRIVE}1500\n", speed=1.0, label="fallback-timeout") as sim:
        with Link(sim.pty, reconnect=False) as link:
            got: list[P.Event] = []
            deadline = time.monotonic() + 20
            while E.GESTURE_DONE not in kinds(got) and time.monotonic() < deadline:
                ev = link.next_event(1.0)
                if ev is not None and ev.kind == "event":
                    got.append(ev.event)
            status = link.status()
    zone = first(got, E.ZONE_ENTERED)
    fb = first(got, E.FALLBACK_USED)
    assert fb.detail == 1, "fallback for a reason other than the host timeout"
    timeout_at_ms = zone.time_ms + HOST_TIMEOUT_MS
    head = sim.servo_series(S.HEAD)
    t_move = onset(head, timeout_at_ms - 20, neutral_us=NEUTRAL_US)
    assert t_move is not None, head
    latency_ms = t_move - timeout_at_ms
    assert latency_ms <= FALLBACK_TARGET_MS, f"fallback nod began {latency_ms} ms after the host timeout"
    assert fb.time_ms - timeout_at_ms <= FALLBACK_TARGET_MS
    assert status.fallbacks == 1 and status.greetings == 0
    record("fallback-timeout", fallback_latency_ms=latency_ms, fallback_event_ms=fb.time_ms - timeout_at_ms)


@pytest.mark.parametrize("fault,detail,counter", [("noecho", 1, "sonar_timeouts"), ("stuck", 2, "sonar_stuck")])
def test_sonar_fault_means_no_greeting_then_recovery(fault, detail, counter):
    """A visitor stands at 1.5 m but the sonar is broken: fault reported, nobody greeted, no motion;
    the sensor recovers and the visitor is greeted."""
    recover_ms = 2500
    scenario = f"0 fault {fault}\n0 distance 1500\n{recover_ms} fault none\n"
    sim, events, status = run_silent(scenario, recover_ms + 1500, f"fault-{fault}")
    fault_ev = first(events, E.SENSOR_FAULT)
    assert fault_ev.detail == detail
    assert fault_ev.time_ms < recover_ms
    early = [e for e in events if e.time_ms < recover_ms]
    assert E.ZONE_ENTERED not in kinds(early) and E.GESTURE_STARTED not in kinds(early), \
        f"greeted with a broken sonar: {[E(k).name for k in kinds(early)]}"
    for ch in JOINTS:
        assert excursion(sim.servo_series(ch), 0, recover_ms) <= SERVO_JITTER_US, f"{ch.name} moved during the fault"
    ok = first(events, E.SENSOR_OK)
    assert ok.time_ms >= recover_ms
    assert E.ZONE_ENTERED in kinds([e for e in events if e.time_ms >= recover_ms]), "no greeting after recovery"
    assert getattr(status, counter) >= 1
    assert not status.flags & P.StatusFlag.SENSOR_FAULT
    assert sim.run.measures["loop_max_us"] <= LOOP_SANITY_US


def test_sonar_stuck_while_too_close_is_one_episode():
    """The echo line sticks while the visitor is too close: one step-back and a fault, not a storm of
    too_close <-> fault transitions (each counted as another step-back)."""
    scenario = f"{ARRIVE}1200\n600 distance 300\n1500 fault stuck\n2200 fault none\n2300 distance 1200\n"
    sim, events, status = run_silent(scenario, 3200, "stuck-while-too-close")
    names = [E(k).name for k in kinds(events)]
    assert first(events, E.SENSOR_FAULT).detail == 2
    assert kinds(events).count(E.TOO_CLOSE) <= 2, f"gate oscillated: {names}"
    assert status.step_backs <= 2, f"{status.step_backs} step-backs for one too-close visitor"
    assert E.CLEAR in kinds(events)


def test_stack_and_loop_under_load():
    """Everything at once: host link up, a GREET, valid-frame and garbage floods, a visitor who comes too
    close, the sonar stuck then fine. Free stack stays >= 512 B; the loop never blocks (generous bound)."""
    scenario = f"{ARRIVE}1500\n2500 distance 300\n3500 fault stuck\n4200 fault none\n4300 distance 1500\n"
    with Simavr(scenario, speed=1.0, label="load") as sim:
        with Link(sim.pty, reconnect=False) as link:
            while True:
                ev = link.next_event(10)
                assert ev is not None, "no zone_entered"
                if ev.kind == "event" and ev.event.event == E.ZONE_ENTERED:
                    break
            link.greet(3, P.Gesture.DEFAULT, 32768, 32768, P.Tone.NORMAL)
            noise = bytes((i * 37 + 11) % 256 for i in range(600))
            for _ in range(5):
                link._write(noise + b"\x00")  # raw garbage through the link's own port
                for key in range(1, 8):
                    link.config_get(key, 0)
                time.sleep(0.2)
            sim.wait_sim_ms(4800)
            status = link.status()
        m = sim.stats()
    assert status.greetings == 1 and status.step_backs >= 1 and status.sonar_stuck >= 1
    assert m["free_stack_bytes"] >= STACK_MIN_BYTES, f"free stack {m['free_stack_bytes']:.0f} B"
    # painting cross-checks the lowest stack pointer: the stack cannot have written below it, and the deepest
    # frames leave unwritten at most the link's two wire-sized buffers (a frame and its COBS encoding, reserved
    # whole, written as far as the frame reaches) and a handler's locals
    unwritten_max = 2 * P.MAX_WIRE_BYTES + 32
    assert m["free_stack_bytes"] <= m["free_stack_painted_bytes"] <= m["free_stack_bytes"] + unwritten_max
    assert m["loop_max_us"] <= LOOP_SANITY_US, f"a loop iteration took {m['loop_max_us']} us"
    assert m["resets"] == 0
    record("load", free_stack_bytes=m["free_stack_bytes"], loop_max_us=m["loop_max_us"],
           loop_over_1ms=m["loop_over_1ms"])
