"""Bow detection measured on synthetic head movements (tests/bow_support.py) through the real BlazeFace tracker and BowWatcher; prints a table."""
from __future__ import annotations

import argparse
import json
import sys
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))  # bow_support: the warped photo sequences

from bow_support import BASELINE_S, movements, sequence, watch  # noqa: E402

from seagr.perception.replies import pitch_index  # noqa: E402
from seagr.perception.tracker import VisitorTracker  # noqa: E402


def figures(tracker: VisitorTracker, frames) -> tuple[tuple[str, float] | None, int, list[float]]:
    """(the watcher's result, images with keypoints of the visitor, their pitch indices) for one sequence."""
    watcher, seen = watch(tracker, frames)
    return watcher.result(), len(seen), [i for _, k in seen if (i := pitch_index(k)) is not None]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", type=int, default=2, help="sequences per movement, distance and side")
    parser.add_argument("--json", type=Path, default=ROOT / "build" / "bench" / "bow.json", help="where the figures go")
    args = parser.parse_args()
    tracker = VisitorTracker(face_probs=lambda image, box: None, badges=False)
    frames_per = int((BASELINE_S + 3.0) * 15)
    rows = defaultdict(lambda: [0, 0, 0, []])  # (movement, scale) -> [sequences, bows reported, images found, confidences]
    started = time.perf_counter()
    noise = []
    for m in movements():
        for scale in (1.0, 0.7, 0.45):
            for mirrored in (False, True):
                for seed in range(args.seeds):
                    result, found, indices = figures(tracker, sequence(m, scale, seed, mirrored))
                    r = rows[(m.name, m.bow, scale)]
                    r[0] += 1
                    r[1] += result is not None
                    r[2] += found
                    if result is not None:
                        r[3].append(result[1])
                    if m.name == "still" and len(indices) > 2:
                        mean = sum(indices) / len(indices)
                        noise.append((sum((i - mean) ** 2 for i in indices) / (len(indices) - 1)) ** 0.5)
    print("| movement | bow? | face px (scale) | sequences | reported as bow | face found in images | confidence |")
    print("|---|---|---|---|---|---|---|")
    for (name, bow, scale), (n, hits, found, conf) in rows.items():
        c = f"{min(conf):.2f}-{max(conf):.2f}" if conf else "-"
        print(f"| {name} | {'yes' if bow else 'no'} | {round(95 * scale)} ({scale}) | {n} | {hits} | "
              f"{100.0 * found / (n * frames_per):.0f} % | {c} |")
    bows = [(v[0], v[1]) for k, v in rows.items() if k[1]]
    others = [(v[0], v[1]) for k, v in rows.items() if not k[1]]
    print(f"\nbows reported: {sum(h for _, h in bows)} of {sum(n for n, _ in bows)}; "
          f"non-bows reported as bows: {sum(h for _, h in others)} of {sum(n for n, _ in others)}")
    if noise:
        print(f"pitch index sd of a still (swaying) head: median {sorted(noise)[len(noise) // 2]:.3f}")
    print(f"{time.perf_counter() - started:.0f} s")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({
        "data": "synthetic: scikit-image's astronaut photo warped in pitch and yaw (tests/bow_support.py), not people",
        "rows": [{"movement": name, "bow": bow, "scale": scale, "sequences": n, "reported": hits,
                  "found_share": round(found / (n * frames_per), 3), "confidences": conf}
                 for (name, bow, scale), (n, hits, found, conf) in rows.items()],
        "still_index_sd": sorted(noise)[len(noise) // 2] if noise else None}, indent=1) + "\n")
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
