#!/usr/bin/env python3
"""make bench: greeting on a busy machine: the demo scene against seagr-fwsim with two competing busy processes; the right culture for every badged visitor and zone entered -> GREET p95 (target 150 ms)."""
from __future__ import annotations

import argparse
import asyncio
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "host"))

from seagr import records as R  # noqa: E402
from seagr.board.link import Link  # noqa: E402
from seagr.greeting.culture import Catalogue  # noqa: E402
from seagr.greeting.registry import Registry  # noqa: E402
from seagr.records.log import InteractionLog  # noqa: E402
from seagr.session.camera import LatestImage  # noqa: E402
from seagr.session.orchestrator import Orchestrator  # noqa: E402
from seagr.session.perceiver import Perception  # noqa: E402
from seagr.session.settings import Settings  # noqa: E402
from seagr.sim.scene import demo_scene  # noqa: E402
from seagr.sim.simulator import Simulator, exists  # noqa: E402

BUSY = "while 1: pass"  # one competing process: a core's worth of Python that never sleeps
TARGET_P95_MS = 150.0


def p95(values: list[float]) -> float:
    """The 95th percentile (nearest rank)."""
    ordered = sorted(values)
    return ordered[max(0, -(-len(ordered) * 95 // 100) - 1)]


async def greet_scene(port: str, scene, registry, perception) -> dict:
    """The orchestrator on this loop until every visitor of the scene has left; each visit's visitor, culture and time."""
    link = Link(port, reconnect=False)
    frames = LatestImage(scene.camera(link.firmware_ms))
    orch = Orchestrator(link, frames, registry, Catalogue.default(), perception, InteractionLog(None), Settings(),
                        echo=lambda s: None)
    visits: list[dict] = []

    def on_record(rec: R.Record) -> None:
        """Each zone entered starts a visit (its visitor from the scene at the firmware's time); its records fill it in."""
        if isinstance(rec, R.BoardEvent) and rec.event == "zone_entered":
            visits.append({"visitor": scene.distance_at(rec.fw_ms)[1]})
        elif visits and isinstance(rec, R.BadgeRead):
            visits[-1].update(votes=rec.votes, read_ms=rec.read_ms, face_tracked_ms=rec.face_tracked_ms)
        elif visits and isinstance(rec, R.DecisionMade):
            visits[-1].update(culture=rec.culture, emotion=rec.emotion)
        elif visits and isinstance(rec, R.GreetSent):
            visits[-1]["greet_ms"] = rec.greet_ms
    orch.bus.subscribe("bench", on_record, inline=True)
    link.on_event = orch.handle
    orch.start()
    try:
        await link.open()
        while orch.visits_left < len(scene.visitors):
            await asyncio.sleep(0.05)
    finally:
        await orch.stop()
        await link.close()
        orch.bus.close()
        frames.stop()
    return {"visits": visits, "shed": getattr(orch.tracker, "shed_counts", None)}


def one_run(busy: int, rounds: int) -> dict:
    """The scene once, with `busy` competing processes running throughout."""
    scene = demo_scene(rounds=rounds)
    catalogue = Catalogue.default()
    perception = Perception("blazeface")
    hogs = [subprocess.Popen([sys.executable, "-c", BUSY]) for _ in range(busy)]
    try:
        with tempfile.TemporaryDirectory() as tmp:
            scenario, reg_path = scene.write(tmp)
            registry = Registry.load(reg_path)
            with Simulator("native", scenario=scenario) as sim:
                result = asyncio.run(greet_scene(sim.pty, scene, registry, perception))
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()
        perception.close()
    wrong, badged = [], 0
    for v in result["visits"]:
        who = scene.visitors[v["visitor"]] if v["visitor"] is not None else None
        if who is None or not who.badge_id:
            continue
        badged += 1
        expected = catalogue.select(registry.lookup(who.badge_id), "en").culture.key
        if v.get("culture") != expected:
            wrong.append(f"{who.label} ({who.badge_id}): {v.get('culture')} instead of {expected}")
    greet = [v["greet_ms"] for v in result["visits"] if "greet_ms" in v]
    return {"busy_processes": busy, "visits": result["visits"], "badged_visits": badged, "wrong_culture": wrong,
            "greet_ms_median": round(statistics.median(greet), 1) if greet else None,
            "greet_ms_p95": round(p95(greet), 1) if greet else None, "greet_ms_worst": max(greet, default=None),
            "shed": result["shed"]}


def main() -> int:
    """Idle, then with two busy processes; print and write build/bench/busy.json; with --strict exit 1 when a target is missed."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--rounds", type=int, default=2, help="the demo scene's three visitors this many times")
    parser.add_argument("--busy", default="2", help="competing busy processes in the loaded run; a list (2,4): one run each")
    parser.add_argument("--loaded-only", action="store_true", help="skip the idle run")
    parser.add_argument("--strict", action="store_true", help="exit 1 when a target is missed (a noisy machine misses it too)")
    args = parser.parse_args()
    if not exists("native"):
        print("bench_busy: build/native/seagr-fwsim is not built (make sim); skipped")
        return 0
    loads = [int(n) for n in args.busy.split(",")]
    runs = [one_run(n, args.rounds) for n in ([] if args.loaded_only else [0]) + loads]
    ok = True
    for r in runs:
        print(f"busy machine: {r['busy_processes']} competing process(es) on {os.cpu_count()} CPUs, "
              f"{len(r['visits'])} visits ({r['badged_visits']} badged): zone entered -> GREET median "
              f"{r['greet_ms_median']} ms, p95 {r['greet_ms_p95']} ms, worst {r['greet_ms_worst']} ms "
              f"(target p95 <= {TARGET_P95_MS:.0f} ms); wrong culture: {', '.join(r['wrong_culture']) or 'none'}")
        for v in r["visits"]:
            print(f"  visitor {v['visitor']}: {v.get('votes')} vote(s), badge after {v.get('read_ms')} ms, face followed "
                  f"{v.get('face_tracked_ms')} ms, culture {v.get('culture')}, GREET {v.get('greet_ms')} ms")
        if r["shed"]:
            print(f"  work shed: {r['shed']}")
        met = not r["wrong_culture"] and (r["greet_ms_p95"] or 0) <= TARGET_P95_MS
        print(f"  target {'met' if met else 'MISSED'}")
        ok &= met
    out = ROOT / "build" / "bench"
    out.mkdir(parents=True, exist_ok=True)
    (out / "busy.json").write_text(json.dumps(runs, indent=2))
    print(f"written {out / 'busy.json'}")
    return 0 if ok or not args.strict else 1


if __name__ == "__main__":
    sys.exit(main())
