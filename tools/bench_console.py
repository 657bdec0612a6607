#!/usr/bin/env python3
"""The console's cost (make bench): the demo scene against seagr-fwsim with the console off and on (two watchers on the event stream and the preview), paired; GREET latency, console CPU, preview fps."""
from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "host"))

from seagr.board.link import Link  # noqa: E402
from seagr.records.log import InteractionLog  # noqa: E402
from seagr.session.camera import LatestImage
from seagr.session.inputs import load_inputs  # noqa: E402
from seagr.session.perceiver import Perception
from seagr.session.session import Session  # noqa: E402
from seagr.session.settings import Settings  # noqa: E402
from seagr.sim.scene import demo_scene  # noqa: E402
from seagr.sim.simulator import Simulator, exists  # noqa: E402

LOOP_THREADS = ("seagr-session",)  # the session's loop: the console's server and state run on it, beside the link
PREVIEW_THREADS = ("seagr-console-preview",)
TICKS_S = os.sysconf("SC_CLK_TCK")
# A watcher is what a browser does: the event stream and the MJPEG preview, read as they come, in its own process.
WATCHER = r"""
import http.client, json, sys, threading, time
port, seconds = int(sys.argv[1]), float(sys.argv[2])
counts = {"events": 0, "frames": 0, "bytes": 0}
def read(path, key, mark):
    c = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    c.request("GET", path)
    r = c.getresponse()
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        chunk = r.read1(65536)
        if not chunk:
            break
        counts[key] += chunk.count(mark)
        counts["bytes"] += len(chunk)
    c.close()
ts = [threading.Thread(target=read, args=("/api/events", "events", b"event: state")),
      threading.Thread(target=read, args=("/preview.mjpg", "frames", b"--seagr_frame"))]
for t in ts: t.start()
for t in ts: t.join()
print(json.dumps(counts))
"""


def chromium_watchers(count: int) -> list:
    """count headless Chromium browsers (Debian's, through its chromedriver), started before the scene."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    drivers = []
    for _ in range(count):
        options = webdriver.ChromeOptions()
        options.binary_location = "/usr/bin/chromium"
        for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--window-size=1300,1100"):
            options.add_argument(arg)
        drivers.append(webdriver.Chrome(service=Service(executable_path="/usr/bin/chromedriver"), options=options))
    return drivers


def tree_cpu_s(roots: list[int]) -> float:
    """CPU seconds of the processes roots and all their descendants now (the browsers' own cost)."""
    parent, cpu = {}, {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        parent[int(d.name)] = int(fields[1])
        cpu[int(d.name)] = (int(fields[11]) + int(fields[12])) / TICKS_S
    todo, total, seen = list(roots), 0.0, set()
    while todo:
        pid = todo.pop()
        if pid in seen:
            continue
        seen.add(pid)
        total += cpu.get(pid, 0.0)
        todo += [c for c, p in parent.items() if p == pid]
    return total


class ThreadCpu:
    """CPU seconds of named threads sampled every 0.1 s on a thread of the bench (a thread's last sample counts
    after it has ended: the session's loop and the preview encoder end with the scene)."""

    def __init__(self, prefixes: tuple[str, ...]) -> None:
        self.prefixes, self.seen = prefixes, {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()

    def _sample(self) -> None:
        """Every 0.1 s: each matching live thread's CPU so far, by its native id."""
        while not self._stop.wait(0.1):
            for t in threading.enumerate():
                if t.native_id is None or not t.name.startswith(self.prefixes):
                    continue
                try:
                    fields = Path(f"/proc/self/task/{t.native_id}/stat").read_text().rsplit(")", 1)[1].split()
                except OSError:
                    continue
                self.seen[t.native_id] = (int(fields[11]) + int(fields[12])) / TICKS_S

    def stop(self) -> float:
        """Stop sampling; the threads' CPU seconds (each thread's last sample)."""
        self._stop.set()
        self._thread.join(1.0)
        return sum(self.seen.values())


def process_cpu_s() -> float:
    """CPU seconds of this process so far."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def one_arm(folder: Path, with_console: bool, watchers: int, browsers: bool) -> dict:
    """The demo scene once; with the console, watchers watching from the start: its figures."""
    from seagr.console.server import Console
    drivers = chromium_watchers(watchers) if with_console and browsers else []
    scene = demo_scene()
    scenario, registry = scene.write(folder)
    inputs = load_inputs(str(registry), [], Settings())
    perception = Perception("blazeface")
    sim = Simulator("native", scenario=scenario)
    link = Link(sim.pty, reconnect=False)
    frames = LatestImage(scene.camera(link.firmware_ms))
    log = InteractionLog(folder / "log.jsonl", warn=None)
    console = Console("127.0.0.1", 0, echo=lambda line: None) if with_console else None
    session = Session("bench", link, inputs, log, images=frames, perception=perception, keys=False, control=False,
                      echo=lambda line: None, hooks=[console] if console else [])
    procs = []
    try:
        session.start(until_left=len(scene.visitors), idle_after_s=0.5)
        for d in drivers:
            d.get(console.url)
        if console is not None and not drivers:
            procs = [subprocess.Popen([sys.executable, "-c", WATCHER, str(console.port), str(scene.end_ms / 1000 + 5)],
                                      stdout=subprocess.PIPE, text=True) for _ in range(watchers)]
        browsers0 = tree_cpu_s([d.service.process.pid for d in drivers])
        cpu0, wall0 = process_cpu_s(), time.monotonic()
        loop_meter, preview_meter = ThreadCpu(LOOP_THREADS), ThreadCpu(PREVIEW_THREADS)
        preview0 = console.tap.encoded if console is not None and console.tap is not None else 0
        sent0 = console.images_sent if console is not None else 0
        events0 = console.events_sent if console is not None else 0
        session.join()
        summary = session.summary
        wall = time.monotonic() - wall0
        loop_cpu, preview_cpu = loop_meter.stop(), preview_meter.stop()
        cpu = process_cpu_s() - cpu0
        encoded = (console.tap.encoded - preview0) if console is not None and console.tap is not None else 0
        encode_s = console.tap.encode_s if console is not None and console.tap is not None else 0.0
        sent = (console.images_sent - sent0) if console is not None else 0
        events = (console.events_sent - events0) if console is not None else 0
        browsers_cpu = tree_cpu_s([d.service.process.pid for d in drivers]) - browsers0
    finally:
        for d in drivers:
            d.quit()
        session.close()
        log.close()
        sim.stop()
    seen = [json.loads(p.communicate(timeout=60)[0] or "{}") for p in procs]
    if drivers:  # a browser's frames are counted where they leave the console
        seen = [{"frames": sent / len(drivers), "events": events // len(drivers)} for _ in drivers]
    return {"greet_ms": list(summary.greet_ms), "greeted": summary.greeted, "wall_s": wall, "cpu_s": cpu,
            "loop_cpu_s": loop_cpu, "preview_cpu_s": preview_cpu, "browsers_cpu_s": browsers_cpu, "encoded": encoded, "encode_s": encode_s, "watchers": seen}


def fmt(values: list[float]) -> str:
    """Median and worst of a list of ms."""
    return f"median {statistics.median(values):.1f} ms, worst {max(values):.1f} ms" if values else "no greeting"


def main() -> int:
    """Alternate console off and on for --pairs pairs and print the paired figures and the targets."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--pairs", type=int, default=2, help="off/on pairs of the demo scene (default 2, about 35 s an arm)")
    ap.add_argument("--watchers", type=int, default=2, help="browsers watching (default 2)")
    ap.add_argument("--http", action="store_true",
                    help="watch with plain HTTP readers in their own processes instead of headless Chromium")
    args = ap.parse_args()
    if not exists("native"):
        print("console: build/native/seagr-fwsim is not built (make sim); skipped")
        return 0
    browsers = not args.http and Path("/usr/bin/chromium").exists() and Path("/usr/bin/chromedriver").exists()
    print(f"console: watchers: {args.watchers} " + ("headless Chromium browsers on the live page" if browsers else
                                                      "HTTP readers of the event stream and the MJPEG preview"))
    arms: dict[bool, list[dict]] = {False: [], True: []}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.pairs):
            for on in (False, True):
                arm = one_arm(Path(tmp) / f"{i}-{int(on)}", on, args.watchers, browsers)
                arms[on].append(arm)
                print(f"console: pair {i + 1} console {'on ' if on else 'off'}: zone entered -> GREET "
                      f"{fmt(arm['greet_ms'])} ({', '.join(f'{ms:.0f}' for ms in arm['greet_ms'])} ms); process CPU {100 * arm['cpu_s'] / arm['wall_s']:.0f} % "
                      f"of a core over {arm['wall_s']:.0f} s" + (
                          f"; the session's loop {100 * arm['loop_cpu_s'] / arm['wall_s']:.1f} % and the preview encoder "
                          f"{100 * arm['preview_cpu_s'] / arm['wall_s']:.1f} % of a core; preview "
                          f"{arm['encoded'] / arm['wall_s']:.1f} fps encoded ({1000 * arm['encode_s'] / max(arm['encoded'], 1):.1f} ms "
                          f"each); watchers got " + ", ".join(f"{w.get('frames', 0) / arm['wall_s']:.1f} fps and "
                                                          f"{w.get('events', 0)} state events" for w in arm["watchers"])
                          + (f"; the browsers themselves {100 * arm['browsers_cpu_s'] / arm['wall_s']:.0f} % of a core"
                             if browsers else "")
                          if on else ""), flush=True)
    off = [ms for a in arms[False] for ms in a["greet_ms"]]
    on = [ms for a in arms[True] for ms in a["greet_ms"]]
    cpu_off = statistics.mean(a["cpu_s"] / a["wall_s"] for a in arms[False])
    cpu_on = statistics.mean(a["cpu_s"] / a["wall_s"] for a in arms[True])
    loop_off = statistics.mean(a["loop_cpu_s"] / a["wall_s"] for a in arms[False])
    console_share = statistics.mean((a["loop_cpu_s"] + a["preview_cpu_s"]) / a["wall_s"] for a in arms[True]) - loop_off
    fps = min(w.get("frames", 0) / a["wall_s"] for a in arms[True] for w in a["watchers"]) if args.watchers else 0.0
    spread = max(off) - min(off) if off else 0.0
    print(f"console: zone entered -> GREET, console off: {fmt(off)}; on with {args.watchers} watchers: {fmt(on)} "
          f"({len(off)} and {len(on)} greetings; the off runs alone spread {spread:.1f} ms)")
    print(f"console: process CPU off {100 * cpu_off:.0f} %, on {100 * cpu_on:.0f} % of a core (difference "
          f"{100 * (cpu_on - cpu_off):+.1f} %); the console's share (the loop's CPU on less off, plus the preview "
          f"encoder) {100 * console_share:.1f} % of a core "
          f"(target <= 10 %: {'met' if console_share <= 0.10 else 'NOT met'})")
    print(f"console: preview as the slowest watcher received it: {fps:.1f} fps (target >= 5: {'met' if fps >= 5 else 'NOT met'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
