#!/usr/bin/env python3
"""A day at the booth (make bench): host RSS over a simulated 10-hour run, report time and memory on its log, a 1,000,000-row registry load, pycountry's index."""
from __future__ import annotations

import argparse
import asyncio
import os
import resource
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timedelta, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "host"))
sys.path.insert(0, str(ROOT / "tests"))

from seagr import _protocol as P  # noqa: E402
from seagr import records as R  # noqa: E402
from seagr.board.link import Link, LinkEvent  # noqa: E402
from seagr.greeting.culture import Catalogue  # noqa: E402
from seagr.records.log import InteractionLog  # noqa: E402
from seagr.session.orchestrator import Orchestrator  # noqa: E402
from seagr.session.settings import Settings  # noqa: E402

STATUS_EVERY_S = 0.2  # the orchestrator's STATUS poll (Settings.status_poll_ms)
VISIT_EVERY_S = 30.0  # a visitor every 30 s: 1,200 over 10 hours
REPORT_TARGET_S = 5.0  # DESIGN section 5: a 10-hour log reported in <= 5 s


def rss_kib() -> int:
    """This process's resident set size now, KiB."""
    with open("/proc/self/status", encoding="ascii") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return 0


class SimWall:
    """A wall clock that runs as fast as the simulation: ISO 8601 with the UTC offset, like records.wall_now."""

    def __init__(self, start: datetime) -> None:
        self.t = start

    def __call__(self) -> str:
        return self.t.isoformat(timespec="milliseconds")


def simulated_day(folder: Path, hours: float) -> tuple[Path, list[tuple[int, int]]]:
    """Run the real orchestrator for `hours` of simulated time: STATUS samples at 5 Hz and a visitor every 30 s, each
    greeted by a real GREET over a pty to a scripted firmware peer; (the log, [(hour, RSS KiB)])."""
    return asyncio.run(_simulated_day(folder, hours))


async def _simulated_day(folder: Path, hours: float) -> tuple[Path, list[tuple[int, int]]]:
    """simulated_day on its own loop (the session's: the orchestrator and the link live there)."""
    from fwpeer import FirmwarePeer

    start = datetime(2026, 12, 15, 8, 0, tzinfo=timezone(timedelta(hours=1)))
    wall = SimWall(start)
    bus = R.RecordBus(wall=wall)
    log = InteractionLog(None, salt=b"0123456789abcdef", log_dir=folder, warn=print)
    peer = FirmwarePeer()
    link = Link(peer.path, reconnect=False)
    sink = open(os.devnull, "w", encoding="utf-8")
    orch = Orchestrator(link, None, None, Catalogue.default(), None, log, Settings(status_poll_ms=0),
                        echo=lambda s: sink.write(s + "\n"), bus=bus)
    link.on_event = orch.handle
    orch.start()
    await link.open()
    samples: list[tuple[int, int]] = [(0, rss_kib())]
    steps = int(hours * 3600 / STATUS_EVERY_S)
    per_visit = int(VISIT_EVERY_S / STATUS_EVERY_S)
    per_hour = int(3600 / STATUS_EVERY_S)
    fw_ms = 0
    try:
        for i in range(1, steps + 1):
            wall.t = start + timedelta(seconds=i * STATUS_EVERY_S)
            fw_ms += int(STATUS_EVERY_S * 1000)
            near = (i % per_visit) < 20
            orch.publish(R.StatusSample(gate="engaged" if near else "idle", distance_mm=1400 if near else 3800,
                                        fw_ms=fw_ms, greetings=i // per_visit))
            if i % per_visit == 0:
                now_ms = time.monotonic() * 1000.0
                entered = P.Event(P.EventKind.ZONE_ENTERED, 0, P.GateState.ENGAGED, 1400, fw_ms)
                orch.handle(LinkEvent("event", now_ms, board_event=entered))
                await orch.greeting  # the GREET and its ACK, over the pty
                started = P.Event(P.EventKind.GESTURE_STARTED, int(P.Gesture.NOD), P.GateState.GREETING, 1400, fw_ms)
                orch.handle(LinkEvent("event", now_ms, board_event=started))
                left = P.Event(P.EventKind.ZONE_LEFT, 0, P.GateState.IDLE, 3800, fw_ms)
                orch.handle(LinkEvent("event", now_ms, board_event=left))
                peer.greets_run.clear()  # the peer lives in this process: its own record of GREETs is not the host's
            if i % 500 == 0:
                bus.flush(30.0)  # the log keeps up (a real day has 200 ms between records)
                await asyncio.sleep(0)  # the link's heartbeats and the peer's events meanwhile
            if i % per_hour == 0:
                samples.append((i // per_hour, rss_kib()))
        bus.flush(60.0)
    finally:
        await orch.stop()
        await link.close()
        peer.unplug()
        log.close()
        sink.close()
    trouble = bus.trouble() + log.trouble()
    if trouble:
        print("bench-day: " + "; ".join(trouble))
    (day,) = sorted(folder.glob("seagr-*.jsonl"))
    return day, samples


def bench_report(log: Path) -> tuple[float, float, int]:
    """seagr-host report on the log as a user runs it: (seconds without the PNG, seconds with it, peak RSS KiB)."""
    host = Path(sys.executable).parent / "seagr-host"
    times = []
    for extra in (["--no-png"], ["--png", str(log.with_suffix(".png"))]):
        t0 = time.perf_counter()
        p = subprocess.run([str(host), "report", str(log), *extra], capture_output=True, text=True, cwd=ROOT)
        times.append(time.perf_counter() - t0)
        if p.returncode != 0:
            raise SystemExit(f"bench-day: report failed: {p.stderr}")
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return times[0], times[1], peak


def bench_million(folder: Path) -> float:
    """Seconds to load a 1,000,000-row registry (CSV)."""
    from seagr.greeting.registry import Registry
    nations = ["Japan", "JP", "USA", "DEU", "France", "UK", "IN", "BRA", "Thailand", "NG", "AE", "Russia"]
    p = folder / "million.csv"
    with open(p, "w", encoding="utf-8") as f:
        f.write("badge_id,name,nationality,preferred_language,greeting_preference,face_analysis_consent\n")
        for i in range(1_000_000):
            f.write(f"M{i:07d},Person {i},{nations[i % 12]},{['en', 'ja', ''][i % 3]},{['', 'none', 'bow'][i % 3]},"
                    f"{['yes', 'no'][i % 2]}\n")
    t0 = time.perf_counter()
    reg = Registry.load(p)
    dt = time.perf_counter() - t0
    assert len(reg) == 1_000_000
    return dt


def bench_pycountry() -> tuple[float, float]:
    """(ms to build the country index once, µs per lookup) — whether pycountry is fit for the registry."""
    from seagr.greeting import countries
    countries.index.cache_clear()
    t0 = time.perf_counter()
    countries.index()
    build_ms = (time.perf_counter() - t0) * 1000.0
    names = ["Japan", "UK", "Russia", "South Korea", "DEU", "fr", "Côte d'Ivoire", "Narnia", "Korea"] * 1000
    t0 = time.perf_counter()
    for n in names:
        countries.resolve(n)
    return build_ms, (time.perf_counter() - t0) / len(names) * 1e6


def main() -> int:
    """Print the figures; exit 1 when the report misses its target or memory grows over the day."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--hours", type=float, default=10.0, help="simulated hours (default 10)")
    args = ap.parse_args()
    ok = True
    with tempfile.TemporaryDirectory(prefix="seagr-bench-day-") as tmp:
        folder = Path(tmp)
        t0 = time.perf_counter()
        log, samples = simulated_day(folder / "logs", args.hours)
        lines = sum(1 for _ in open(log, "rb"))
        print(f"bench-day: simulated {args.hours:g} h ({lines} records, {log.stat().st_size / 1e6:.1f} MB log) "
              f"in {time.perf_counter() - t0:.0f} s")
        print("bench-day: host RSS by simulated hour (MiB): " + ", ".join(f"{h}h {kib / 1024:.1f}" for h, kib in samples))
        if len(samples) > 2:
            growth = (samples[-1][1] - samples[1][1]) / 1024
            print(f"bench-day: RSS growth from hour 1 to hour {samples[-1][0]}: {growth:+.1f} MiB")
            ok &= growth < 10.0
        no_png, with_png, peak = bench_report(log)
        print(f"bench-day: report of the {args.hours:g}-hour log: {no_png:.2f} s (tables), {with_png:.2f} s "
              f"(with the PNG), peak RSS {peak / 1024:.0f} MiB (target <= {REPORT_TARGET_S:.0f} s)")
        ok &= with_png <= REPORT_TARGET_S or args.hours < 10
        million_s = bench_million(folder)
        print(f"bench-day: 1,000,000-row registry (CSV) loaded in {million_s:.1f} s")
    build_ms, lookup_us = bench_pycountry()
    print(f"bench-day: pycountry index built in {build_ms:.0f} ms, {lookup_us:.1f} us per country lookup")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
