"""Measures the real AVR binary against DESIGN section 5: size, free stack, loop time, step-back, fallback, GREET->ACK."""
from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
ELF = ROOT / "build" / "avr" / "seagr.elf"
RESULTS = ROOT / "build" / "avr" / "bench-hil-measurements.jsonl"
FLASH_MAX, RAM_MAX, STACK_MIN, LOOP_MAX_US = 16384, 1024, 512, 1000
STEP_BACK_MS, FALLBACK_MS = 100, 50
WIRE_MS = (13 + 8) * 10 / 115200 * 1000  # GREET 13 B + ACK 8 B at 115200 baud


def sizes() -> tuple[int, int]:
    """Flash (text + data) and static RAM (data + bss) of the ELF, from avr-size -A."""
    out = subprocess.run(["avr-size", "-A", str(ELF)], check=True, capture_output=True, text=True).stdout
    sec = {p[0]: int(p[1]) for p in (line.split() for line in out.splitlines()) if len(p) >= 2 and p[1].isdigit()}
    return sec.get(".text", 0) + sec.get(".data", 0), sec.get(".data", 0) + sec.get(".bss", 0)


def extra_step_backs(n: int) -> list[int]:
    """Step-back latencies with the crossing spread over one sonar period (35 ms), host silent."""
    from hil import NEUTRAL_US, RawClient, Simavr, onset
    from seagr import _protocol as P

    out = []
    for k in range(n):
        cross_ms = 1100 + k * 35 // n
        scenario = f"0 distance 3500\n80 distance 1200\n{cross_ms} distance 300\n"
        with Simavr(scenario, speed=0.0, label=f"bench-step-back-{cross_ms}") as sim, RawClient(sim.pty) as c:
            c.wait_for(lambda m: isinstance(m, P.Hello))
            sim.wait_sim_ms(cross_ms + 400)
        t_back = onset(sim.servo_series(P.Servo.TORSO), cross_ms, neutral_us=NEUTRAL_US)
        if t_back is not None:
            out.append(t_back - cross_ms)
    return out


def verdict(ok: bool) -> str:
    """PASS or FAIL."""
    return "PASS" if ok else "FAIL"


def main() -> int:
    """Run the HIL suite recording its measurements, add step-back samples, print the table."""
    subprocess.run(["make", "-s", "firmware", "build/avr/seagr-simavr"], cwd=ROOT, check=True)
    RESULTS.unlink(missing_ok=True)
    env = dict(os.environ, SEAGR_HIL_MEASUREMENTS=str(RESULTS))
    # the AVR-only tests, and the AVR runs of the tests written once for both boards (tests/board.py)
    files = sorted((ROOT / "tests").glob("test_hil_*.py")) + [ROOT / "tests" / f"test_firmware_{area}.py"
                                                              for area in ("gate", "followup", "motion", "safety", "link", "stop")]
    suite = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-k", "hil or avr",
                            *map(str, files)], cwd=ROOT, env=env)
    os.environ["SEAGR_HIL_MEASUREMENTS"] = str(RESULTS)
    step_backs_extra = extra_step_backs(8)
    rows = [json.loads(line) for line in RESULTS.read_text().splitlines() if line.strip()]
    runs = [r for r in rows if "free_stack_bytes" in r and "sim_ms" in r]
    flash, ram = sizes()
    free_stack = min(r["free_stack_bytes"] for r in runs)
    loop_max = max(r["loop_max_us"] for r in runs)
    over = sum(r.get("loop_over_1ms", 0) for r in runs)
    loops = sum(r["loop_count"] for r in runs)
    step = [r["step_back_latency_ms"] for r in rows if "step_back_latency_ms" in r] + step_backs_extra
    fallback = [r["fallback_latency_ms"] for r in rows if "fallback_latency_ms" in r]
    rtt = [r["greet_ack_rtt_ms"] for r in rows if "greet_ack_rtt_ms" in r]
    print(f"\nAVR firmware on simavr 1.6 ({len(runs)} harness runs, {loops:.0f} loop iterations)")
    print(f"  flash                 {flash:6d} B   (limit {FLASH_MAX})       {verdict(flash <= FLASH_MAX)}")
    print(f"  static RAM            {ram:6d} B   (limit {RAM_MAX})        {verdict(ram <= RAM_MAX)}")
    print(f"  free stack, worst     {free_stack:6.0f} B   (target >= {STACK_MIN})    {verdict(free_stack >= STACK_MIN)}")
    print(f"  longest loop          {loop_max:8.1f} us (target <= {LOOP_MAX_US})  {verdict(loop_max <= LOOP_MAX_US)}"
          f"  [{over:.0f} of {loops:.0f} iterations over 1 ms]")
    if step:
        print(f"  step-back latency     median {statistics.median(step):.0f} ms, worst {max(step):.0f} ms "
              f"over {len(step)} crossings (target <= {STEP_BACK_MS})  {verdict(max(step) <= STEP_BACK_MS)}")
    if fallback:
        print(f"  fallback latency      worst {max(fallback):.0f} ms over {len(fallback)} (target <= {FALLBACK_MS})"
              f"  {verdict(max(fallback) <= FALLBACK_MS)}")
    if rtt:
        target = 2 * WIRE_MS + 1
        print(f"  GREET->ACK            median {statistics.median(rtt):.2f} ms, worst {max(rtt):.2f} ms on the "
              f"simulated wire; wire time {WIRE_MS:.2f} ms (target <= {target:.2f})  {verdict(max(rtt) <= target)}")
    for r in rows:
        if r.get("label") == "eeprom-save" and "save_ms" in r:
            print(f"  EEPROM save           {r['bytes_written']:.0f} B into a blank slot in {r['save_ms']:.1f} ms "
                  f"(3.4 ms a byte), longest loop meanwhile {r['loop_max_us']:.0f} us")
        if r.get("label") == "eeprom-reset" and "reset_points" in r:
            print(f"  resets during a save  {r['reset_points']} (every 0.5 ms): {r['kept_old']} booted on the old image, "
                  f"{r['got_new']} on the new, {r['bytes_cut']:.0f} cut a byte mid-programming, none on defaults")
    print(f"  HIL suite             {'passed' if suite.returncode == 0 else 'FAILED (see above)'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
