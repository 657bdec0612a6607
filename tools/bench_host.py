#!/usr/bin/env python3
"""Host speed figures (make bench): registry load time for 100,000 rows, and zone entered -> GREET sent in the demo scene against seagr-fwsim."""
from __future__ import annotations

import asyncio
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "host"))

from seagr import _protocol as P  # noqa: E402
from seagr.board.link import Link  # noqa: E402
from seagr.greeting.culture import Catalogue  # noqa: E402
from seagr.greeting.registry import Registry  # noqa: E402
from seagr.records.log import InteractionLog  # noqa: E402
from seagr.session.camera import LatestImage
from seagr.session.orchestrator import Orchestrator
from seagr.session.perceiver import Perception
from seagr.session.settings import Settings  # noqa: E402
from seagr.sim.scene import demo_scene  # noqa: E402
from seagr.sim.simulator import Simulator, exists  # noqa: E402

ROWS = 100_000
NATIONS = ["Japan", "JP", "USA", "DEU", "France", "Spain", "IN", "BRA", "Thailand", "NG", "AE", "GB", "KOR", "Kenya"]


def write_registries(folder: Path) -> tuple[Path, Path]:
    """A 100,000-row registry as CSV and as JSON."""
    csv_path, json_path = folder / "attendees.csv", folder / "attendees.json"
    header = "badge_id,name,nationality,preferred_language,greeting_preference,face_analysis_consent\n"
    rows = [(f"EXPO-{i:07d}", f"Attendee {i}", NATIONS[i % len(NATIONS)], ["en", "ja", "de", ""][i % 4],
             ["", "none", "bow", "nod", ""][i % 5], ["yes", "no"][i % 2]) for i in range(ROWS)]
    csv_path.write_text(header + "".join(",".join(r) + "\n" for r in rows), encoding="utf-8")
    json_path.write_text(json.dumps([{"badge_id": r[0], "name": r[1], "nationality": r[2], "preferred_language": r[3],
                                      "greeting_preference": r[4], "face_analysis_consent": r[5] == "yes"}
                                     for r in rows], indent=1), encoding="utf-8")
    return csv_path, json_path


def bench_registry() -> None:
    """Median and worst of 7 loads of each format."""
    catalogue = Catalogue.default()
    with tempfile.TemporaryDirectory() as tmp:
        for path in write_registries(Path(tmp)):
            times_ms = []
            for _ in range(7):
                t0 = time.perf_counter()
                reg = Registry.load(path, catalogue)
                times_ms.append((time.perf_counter() - t0) * 1000)
            assert len(reg) == ROWS
            print(f"registry: {ROWS:,} rows of {path.suffix[1:].upper()} ({path.stat().st_size / 1e6:.1f} MB): "
                  f"load median {statistics.median(times_ms):.0f} ms, worst {max(times_ms):.0f} ms (7 loads)")


async def greet_scene(port: str, scene, registry, perception):
    """The orchestrator on this loop until every visitor of the scene has left; then 200 heartbeats' round trips."""
    link = Link(port, reconnect=False)
    frames = LatestImage(scene.camera(link.firmware_ms))
    orch = Orchestrator(link, frames, registry, Catalogue.default(), perception, InteractionLog(None), Settings(),
                        echo=lambda s: None)
    link.on_event = orch.handle
    orch.start()
    try:
        await link.open()
        while orch.visits_left < len(scene.visitors):
            await asyncio.sleep(0.05)
        await asyncio.sleep(0.2)
        rtts = [(await link.command(P.Heartbeat(0)))[0] for _ in range(200)]
    finally:
        await orch.stop()
        await link.close()
        orch.bus.close()
    return orch.summary, rtts, frames


def bench_greet() -> None:
    """The demo scene twice over (six visitors) against the firmware core: zone entered -> GREET sent, and GREET -> ACK."""
    if not exists("native"):
        print("greet: build/native/seagr-fwsim is not built (make sim); skipped")
        return
    scene = demo_scene(rounds=2)
    perception = Perception("blazeface")
    with tempfile.TemporaryDirectory() as tmp:
        scenario, reg_path = scene.write(tmp)
        registry = Registry.load(reg_path)
        with Simulator("native", scenario=scenario) as sim:
            summary, rtts, frames = asyncio.run(greet_scene(sim.pty, scene, registry, perception))
        frames.stop()
    g = summary.greet_ms
    print(f"greet: zone entered -> GREET sent over {len(g)} visits of the demo scene: median {statistics.median(g):.0f} ms, "
          f"worst {max(g):.0f} ms (per visit: {', '.join(f'{x:.0f}' for x in g)} ms; firmware waits 1500 ms)")
    rtts.sort()
    print(f"link: HEARTBEAT -> ACK over the simulator's pty, 200 commands: median {statistics.median(rtts):.2f} ms, "
          f"p95 {rtts[189]:.2f} ms, worst {rtts[-1]:.2f} ms")


def main() -> int:
    """Print the figures."""
    bench_registry()
    bench_greet()
    return 0


if __name__ == "__main__":
    sys.exit(main())
