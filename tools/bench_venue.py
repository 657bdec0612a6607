#!/usr/bin/env python3
"""A venue on loopback (make bench): 20 robots' bridges x 100 visits a minute through a real Mosquitto; publish latency p50/p95/max and the broker's CPU."""
from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import threading
import time
from pathlib import Path
from types import SimpleNamespace

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "host"))
sys.path.insert(0, str(ROOT / "tests"))

import mosquitto  # noqa: E402
from seagr import records as R  # noqa: E402
from seagr.venue.bridge import VenueBridge  # noqa: E402
from seagr.venue.consumers import RecordStream  # noqa: E402
from seagr.venue.options import config_from_args  # noqa: E402

P95_TARGET_MS = 100.0  # a record reaches a consumer within this (p95) on loopback


def percentile(values: list[float], q: float) -> float:
    """The q-th percentile (nearest rank)."""
    s = sorted(values)
    return s[min(len(s) - 1, max(0, int(round(q / 100.0 * len(s) + 0.5)) - 1))] if s else float("nan")


def visit(bus: R.RecordBus, n: int) -> None:
    """One visit's records as the orchestrator publishes them."""
    bus.publish(R.BoardEvent(event="zone_entered", gate="engaged", distance_mm=1400))
    bus.publish(R.VisitStarted(visit=n, distance_mm=1400))
    bus.publish(R.DecisionMade(culture="neutral", gesture="nod", phrase="Hello, and welcome", alpha=0.85, beta=0.85))
    bus.publish(R.GreetSent(greet_ms=12.0, rtt_ms=1.5, gesture="nod"))
    bus.publish(R.BoardEvent(event="gesture_started", detail="nod", gate="greeting", distance_mm=1400))
    bus.publish(R.Speech(phrase_language="en", phrase="Hello, and welcome", spoken=True))
    bus.publish(R.BoardEvent(event="gesture_done", detail="nod", gate="engaged", distance_mm=1400))
    bus.publish(R.BoardEvent(event="zone_left", gate="idle", distance_mm=3000))


def main() -> int:
    """Run the venue for --seconds and print the figures."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--robots", type=int, default=20)
    ap.add_argument("--visits-per-minute", type=float, default=100.0)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--tls", action="store_true", help="through the TLS listener with login (default: plain, no login)")
    a = ap.parse_args()
    why = mosquitto.available()
    if why:
        print(f"bench_venue: skipped: {why}")
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        broker = mosquitto.Broker(folder / "broker", auth=a.tls, tls=a.tls)

        def args(robot: str | None) -> SimpleNamespace:
            """Options as run would parse them."""
            return SimpleNamespace(mqtt=broker.tls_url if a.tls else broker.url, venue="bench",
                                   mqtt_user=mosquitto.USER if a.tls else None,
                                   mqtt_password_file=str(broker.password_file) if a.tls else None,
                                   mqtt_ca=str(broker.ca) if a.tls else None, robot_id=robot,
                                   venue_salt=str(folder / "venue.salt") if robot else None,
                                   venue_queue=str(folder / f"q-{robot}.sqlite") if robot else None)
        latencies: list[float] = []
        lock = threading.Lock()

        def got(body: dict) -> None:
            """A record reached the consumer: its latency from the robot's bus (same host clock)."""
            ms = time.monotonic() * 1000.0 - float(body["mono_ms"])
            with lock:
                latencies.append(ms)
        stream = RecordStream(config_from_args(args(None)), got)
        robots = [f"robot-{i:02d}" for i in range(a.robots)]
        bridges, buses = [], []
        for r in robots:
            b = VenueBridge(config_from_args(args(r), robot=True), echo=lambda s: None)
            bus = R.RecordBus()
            b.attach(bus)
            bridges.append(b)
            buses.append(bus)
        deadline = time.monotonic() + 10
        while not all(b.connected for b in bridges) and time.monotonic() < deadline:
            time.sleep(0.05)
        period = 60.0 / a.visits_per_minute
        cpu0, t0 = broker.cpu_s(), time.monotonic()
        self0 = resource.getrusage(resource.RUSAGE_SELF)
        visits = 0
        end = t0 + a.seconds
        next_status = t0
        while time.monotonic() < end:
            slot = time.monotonic()
            for i, bus in enumerate(buses):  # robots staggered across the period
                time.sleep(max(0.0, slot + period * i / len(buses) - time.monotonic()))
                visit(bus, visits)
            visits += 1
            if time.monotonic() >= next_status:
                next_status += 0.2
                for bus in buses:
                    bus.publish(R.StatusSample(gate="idle", distance_mm=3000))
            time.sleep(max(0.0, slot + period - time.monotonic()))
        for bus in buses:
            bus.flush(10.0)
        drained = all(b.flush(30.0) for b in bridges)
        wall = time.monotonic() - t0
        cpu = broker.cpu_s() - cpu0
        self1 = resource.getrusage(resource.RUSAGE_SELF)
        expected = sum(b.outbox.last_sent for b in bridges)
        deadline = time.monotonic() + 10
        while len(latencies) < expected and time.monotonic() < deadline:
            time.sleep(0.05)
        for b in bridges:
            b.close()
        stream.close()
        broker.close()
    n = len(latencies)
    p95 = percentile(latencies, 95)
    host_cpu = (self1.ru_utime + self1.ru_stime - self0.ru_utime - self0.ru_stime) / wall * 100.0
    print(f"bench_venue: {a.robots} robots x {visits} visits ({a.visits_per_minute:.0f}/min each) in {wall:.1f} s "
          f"{'over TLS with login' if a.tls else 'plain'}: {n} of {expected} records reached the consumer"
          f"{'' if drained else ' (queues not drained)'}; {n / wall:.0f} records/s")
    print(f"bench_venue: publish latency (robot bus -> consumer) p50 {percentile(latencies, 50):.1f} ms, "
          f"p95 {p95:.1f} ms, max {max(latencies) if latencies else float('nan'):.1f} ms (target p95 <= {P95_TARGET_MS:.0f})")
    print(f"bench_venue: broker CPU {cpu / wall * 100.0:.1f} % of one core; the 20 bridges and the consumer "
          f"(one Python process) {host_cpu:.0f} %")
    return 0 if n >= expected and p95 <= P95_TARGET_MS else 1


if __name__ == "__main__":
    sys.exit(main())
