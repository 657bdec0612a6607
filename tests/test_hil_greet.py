"""HIL tests of greetings on the real AVR binary: each culture's gesture on the servo pins, scaled by alpha and beta."""
from __future__ import annotations

import statistics

import pytest
from hil import NEUTRAL_US, SERVO_JITTER_US, Simavr, excursion, motion_span, record

from seagr import _protocol as P
from seagr.board import frame
from seagr.board.link import Link

US_PER_DEG = P.CONFIG_SPECS[P.ConfigKey.SERVO_US_PER_10DEG].default[0] / 10  # default calibration
S = P.Servo
# Which channels each gesture moves (DESIGN section 3), and the one whose excursion is G_base.
GESTURE_JOINTS = {
    "nod": ({S.HEAD}, S.HEAD),
    "bow": ({S.TORSO, S.HEAD}, S.TORSO),
    "namaste": ({S.LEFT_SHOULDER, S.RIGHT_SHOULDER, S.HEAD}, S.HEAD),
    "wai": ({S.LEFT_SHOULDER, S.RIGHT_SHOULDER, S.HEAD, S.TORSO}, S.HEAD),
    "handshake": ({S.RIGHT_SHOULDER, S.RIGHT_ELBOW}, S.RIGHT_SHOULDER),
    "verbal": ({S.HEAD}, S.HEAD),
}
JOINTS = (S.HEAD, S.TORSO, S.LEFT_SHOULDER, S.RIGHT_SHOULDER, S.RIGHT_ELBOW)
GREET_WIRE_MS = (13 + 8) * 10 / P.BAUD * 1000  # GREET 13 B + ACK 8 B on the wire: 1.82 ms


def q15(x: float) -> int:
    """A scale factor in Q1.15."""
    return round(x * P.Q15_ONE) if hasattr(P, "Q15_ONE") else round(x * 32768)


def greet_once(culture_id: int, alpha: float, beta: float, label: str) -> dict:
    """Boot the board with a visitor at 1.5 m, wait for zone_entered, GREET, wait for the gesture to end.

    Returns the servo series, the events and the GREET->ACK round trip on the simulated wire.
    """
    with Simavr("0 distance 3500\n80 distance 1500\n", speed=1.0, trace_uart=True, label=label) as sim:
        with Link(sim.pty, reconnect=False) as link:
            events = []

            def wait_event(kind: P.EventKind, timeout_s: float = 15.0) -> P.Event:
                while True:
                    ev = link.next_event(timeout_s)
                    assert ev is not None, f"no {kind.name} event; got {[e.event for e in events]}"
                    if ev.kind == "event":
                        events.append(ev)
                        if ev.event.event == kind:
                            return ev.event

            wait_event(P.EventKind.ZONE_ENTERED)
            link.greet(culture_id, P.Gesture.DEFAULT, q15(alpha), q15(beta), P.Tone.NORMAL)
            started = wait_event(P.EventKind.GESTURE_STARTED)
            done = wait_event(P.EventKind.GESTURE_DONE)
            status = link.status()
            sim.wait_sim_ms(done.time_ms + 100)  # the rest pose reaches the pins by the next frames
    greets = [u for u in sim.uart_frames("rx") if isinstance(u.decoded(), frame.Frame)
              and u.decoded().msg_id == P.Greet.ID]
    assert greets, "GREET never reached the board"
    greet_seq = greets[0].decoded().seq
    assert all(g.decoded().seq == greet_seq for g in greets), "more than one GREET"  # a retransmit reuses the seq
    acks = [u for u in sim.uart_frames("tx") if u.start_us > greets[0].start_us and isinstance(u.decoded(), frame.Frame)
            and u.decoded().msg_id == P.Ack.ID and u.decoded().message().acked_seq == greet_seq]
    assert acks, "no ACK for the GREET on the wire"
    return {
        "servo": {ch: sim.servo_series(ch) for ch in S},
        "started": started, "done": done, "status": status,
        "rtt_ms": (acks[0].end_us - greets[0].start_us) / 1000.0,
        "measures": sim.run.measures,
    }


@pytest.mark.parametrize("culture", P.CULTURES, ids=[c["key"] for c in P.CULTURES])
def test_greet_runs_the_cultures_gesture(culture):
    """GREET for each culture: its gesture's joints move by G_base (x alpha), the others stay still, then rest."""
    alpha, beta = 1.0, 0.5
    r = greet_once(culture["id"], alpha, beta, f"greet-{culture['key']}")
    gesture = culture["gesture"]
    moving, primary = GESTURE_JOINTS[gesture]
    assert r["started"].detail == P.Gesture[gesture.upper()], "gesture_started names another gesture"
    assert r["done"].detail == r["started"].detail
    assert r["status"].greetings == 1 and r["status"].fallbacks == 0
    t0 = r["started"].time_ms - 5
    for ch in JOINTS:
        amp = excursion(r["servo"][ch], t0)
        if ch in moving:
            assert amp > SERVO_JITTER_US, f"{gesture}: {ch.name} did not move"
        else:
            assert amp <= SERVO_JITTER_US, f"{gesture}: {ch.name} moved by {amp} us"
    expected_us = culture["amplitude_deg"] * US_PER_DEG * alpha
    got_us = excursion(r["servo"][primary], t0)
    assert abs(got_us - expected_us) <= 0.12 * expected_us + 3, \
        f"{gesture}: {primary.name} moved {got_us} us, G_base {culture['amplitude_deg']} deg = {expected_us:.0f} us"
    span = motion_span(r["servo"][primary], t0)
    assert span is not None
    duration_ms = span[1] - span[0]
    nominal_ms = culture["duration_ms"] * beta
    assert 0.5 * nominal_ms <= duration_ms <= 1.1 * nominal_ms + 20, \
        f"{gesture}: moved for {duration_ms} ms, T_base x beta = {nominal_ms:.0f} ms"
    for ch in JOINTS:
        assert abs(r["servo"][ch][-1][1] - NEUTRAL_US) <= SERVO_JITTER_US, f"{ch.name} did not return to rest"
    assert r["rtt_ms"] <= 2 * GREET_WIRE_MS + 1.0, f"GREET->ACK {r['rtt_ms']:.2f} ms on the wire"
    record(f"greet-{culture['key']}", greet_ack_rtt_ms=r["rtt_ms"], wire_ms=GREET_WIRE_MS)


def test_alpha_scales_amplitude_and_beta_scales_duration():
    """The same bow at alpha = beta = 1.0 and at 0.5: half the torso excursion, half the time."""
    japan = next(c for c in P.CULTURES if c["key"] == "japan")
    full = greet_once(japan["id"], 1.0, 1.0, "scale-1.0")
    half = greet_once(japan["id"], 0.5, 0.5, "scale-0.5")
    amp_full = excursion(full["servo"][S.TORSO], full["started"].time_ms - 5)
    amp_half = excursion(half["servo"][S.TORSO], half["started"].time_ms - 5)
    assert amp_full > 100
    assert amp_half / amp_full == pytest.approx(0.5, abs=0.05), (amp_full, amp_half)
    span_full = motion_span(full["servo"][S.TORSO], full["started"].time_ms - 5)
    span_half = motion_span(half["servo"][S.TORSO], half["started"].time_ms - 5)
    d_full, d_half = span_full[1] - span_full[0], span_half[1] - span_half[0]
    assert d_full >= 0.7 * japan["duration_ms"]
    assert d_half / d_full == pytest.approx(0.5, abs=0.1), (d_full, d_half)
    gesture_ms_full = full["done"].time_ms - full["started"].time_ms
    gesture_ms_half = half["done"].time_ms - half["started"].time_ms
    assert gesture_ms_half / gesture_ms_full == pytest.approx(0.5, abs=0.1)
    rtts = [full["rtt_ms"], half["rtt_ms"]]
    record("scale", amp_full_us=amp_full, amp_half_us=amp_half, span_full_ms=d_full, span_half_ms=d_half,
           greet_ack_rtt_ms=statistics.median(rtts))
