#!/usr/bin/env python3
"""Step-back, fallback and e-stop latency (median and worst, simulated time) and the sonar update rate of the firmware core on the native simulator (make bench)."""
from __future__ import annotations

import json
import random
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "host"))

from fwsim import Sim  # noqa: E402
from seagr import _protocol as P  # noqa: E402

G = P.GateState
NEUTRAL_US = 1500


def step_back_ms(rng: random.Random) -> float:
    """A visitor in the zone walks in across d_min (500 mm) at 0.5-1.5 m/s; ms to the torso's first lean back."""
    s = Sim()
    s.hello()
    s.distance(1200)
    s.run_until(lambda: s.gate() == G.ENGAGED, 2000)
    if rng.random() < 0.5:  # half of them while a greeting runs
        s.command(P.Greet(culture_id=3, gesture=0, alpha_q15=32768, beta_q15=32768, tone=0))
    s.run(rng.uniform(0, 400))
    speed_mm_per_ms = rng.uniform(0.5, 1.5)
    walk_ms = round((1200 - 300) / speed_mm_per_ms)
    crossing_us = s.now_us + (1200 - 500) / speed_mm_per_ms * 1000
    s.walk(300, walk_ms)
    s.run(walk_ms + 300)
    lean = next(t for t, ch, us in s.servo_events if ch == P.Servo.TORSO and t > crossing_us - 150_000 and us < NEUTRAL_US)
    return (lean - crossing_us) / 1000


def fallback_ms(rng: random.Random) -> tuple[float, float]:
    """Host online but no GREET: ms from the host timeout to the fallback's start, and to the head's first move."""
    s = Sim()
    s.hello()
    s.run(rng.uniform(0, 100))
    s.distance(1500)
    s.run_until(lambda: s.gate() == G.ENGAGED, 2000, step_ms=1)
    engaged = next(t for t, _, to in s.transitions if to == G.ENGAGED)
    s.run_until(lambda: s.gate() == G.GREETING, 2500, step_ms=1)
    s.run(100)
    started = next(t for t, _, to in s.transitions if to == G.GREETING)
    moved = next(t for t, ch, us in s.servo_events if ch == P.Servo.HEAD and t > engaged and us != NEUTRAL_US)
    timeout = engaged + 1_500_000
    return (started - timeout) / 1000, (moved - timeout) / 1000


def host_lost_ms(rng: random.Random) -> float:
    """No host at all: ms from the zone entry to the fallback's start."""
    s = Sim()
    s.advance_ms(rng.uniform(0, 100))
    s.distance(1500)
    s.run_until(lambda: s.gate() == G.GREETING, 2500, step_ms=1, heartbeat_ms=None)
    engaged = next(t for t, _, to in s.transitions if to == G.ENGAGED)
    started = next(t for t, _, to in s.transitions if to == G.GREETING)
    return (started - engaged) / 1000


def estop_hold_ms(rng: random.Random) -> float:
    """The e-stop loop opens at a random instant of a handshake: ms from the opening to the last joint pulse change."""
    s = Sim()
    s.hello()
    s.distance(1500)
    s.run_until(lambda: s.gate() == G.ENGAGED, 2000)
    s.command(P.Greet(culture_id=3, gesture=0, alpha_q15=32768, beta_q15=32768, tone=0))
    s.run(rng.uniform(0, 1800))
    t_open = s.now_us
    s.estop(False)
    s.run(500)
    s.estop(True)
    changes = [t for t, ch, _us in s.servo_events if ch != P.Servo.BASE and t > t_open]
    return (max(changes) - t_open) / 1000 if changes else 0.0


def sonar_rate_hz(distance_mm: float) -> float:
    s = Sim()
    s.distance(distance_mm)
    n0, t0 = s.triggers(), s.now_us
    s.advance_ms(60_000)
    return (s.triggers() - n0) / ((s.now_us - t0) / 1e6)


def summary(values: list[float]) -> dict:
    return {"n": len(values), "median_ms": round(statistics.median(values), 1), "worst_ms": round(max(values), 1)}


def main() -> int:
    rng = random.Random(2026)
    fb = [fallback_ms(rng) for _ in range(100)]
    results = {
        "step_back_after_crossing_d_min": summary([step_back_ms(rng) for _ in range(200)]),
        "fallback_start_after_host_timeout": summary([f[0] for f in fb]),
        "fallback_first_servo_move_after_host_timeout": summary([f[1] for f in fb]),
        "fallback_start_after_zone_entry_host_absent": summary([host_lost_ms(rng) for _ in range(50)]),
        "estop_open_to_last_joint_change": summary([estop_hold_ms(rng) for _ in range(100)]),
        "sonar_rate_hz_target_at_1000mm": round(sonar_rate_hz(1000), 2),
        "sonar_rate_hz_nothing_in_range": round(sonar_rate_hz(0), 2),  # the ~38 ms out-of-range echo
    }
    for name, value in results.items():
        print(f"firmware (native simulator, simulated time): {name}: {value}")
    out = ROOT / "build" / "bench_firmware.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(results, indent=2) + "\n")
    ok = results["step_back_after_crossing_d_min"]["worst_ms"] <= 100 and \
        results["fallback_first_servo_move_after_host_timeout"]["worst_ms"] <= 50 and \
        results["estop_open_to_last_joint_change"]["worst_ms"] <= 40
    print("targets (DESIGN section 5: step-back <= 100 ms, fallback <= 50 ms; issue 9: e-stop hold <= 40 ms):",
          "met" if ok else "MISSED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
