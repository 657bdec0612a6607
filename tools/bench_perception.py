"""make bench: per-frame face + emotion latency at 640x480 per detector against fer's own pipeline; badge decode rates."""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))  # perception_support: fer's own code on LiteRT, badge makers

from perception_support import (DEGRADATIONS, astronaut_bgr, badge_frame, badge_text, camera_bgr,  # noqa: E402
                                new_fer, scene_640x480)
from seagr.perception import EMOTIONS, Box, BadgeReader, EmotionModel, FaceDetector  # noqa: E402

FER_REFERENCE_MS = 31.9  # fer's FER(mtcnn=False).detect_emotions, median, on the machine the DESIGN names


ASTRONAUT_FACE = (177, 66, 95, 95)  # x, y, w, h of the face in the 512x512 photo


def bench_frames() -> tuple[list[np.ndarray], list[tuple[int, int, int, int] | None]]:
    """20 frames at 640x480 and where the face is: the astronaut at several sizes and places over
    real backgrounds (18 frames), and 2 photos without a face."""
    from skimage import data
    backgrounds = [None, camera_bgr(), cv2.cvtColor(data.coffee(), cv2.COLOR_RGB2BGR),
                   cv2.cvtColor(data.chelsea(), cv2.COLOR_RGB2BGR)]
    astro = astronaut_bgr()
    frames, truth = [], []
    for i, (scale, x, y) in enumerate([(1.0, 60, -20), (0.8, 150, 20), (0.6, 250, 100), (0.5, 20, 200),
                                       (0.9, 100, -10), (0.7, 300, 60), (1.1, -60, -40), (0.55, 330, 200),
                                       (0.65, 0, 0), (0.75, 200, 150), (0.45, 350, 250), (1.2, -100, -60),
                                       (0.85, 120, 40), (0.6, 40, 120), (0.7, 180, 90), (0.95, 80, 0),
                                       (0.5, 300, 10), (0.8, 10, 80)]):
        x, y = max(x, 0), max(y, 0)
        frames.append(scene_640x480(astro, scale, x, y, backgrounds[i % len(backgrounds)]))
        fx, fy, fw, fh = ASTRONAUT_FACE
        truth.append((int(fx * scale + x), int(fy * scale + y), int(fw * scale), int(fh * scale)))
    for photo in (data.coffee(), data.chelsea()):
        frames.append(cv2.resize(cv2.cvtColor(photo, cv2.COLOR_RGB2BGR), (640, 480)))
        truth.append(None)
    return frames, truth


def _iou(a: tuple[int, int, int, int], b: tuple[int, int, int, int]) -> float:
    """Intersection over union of two (x, y, w, h) boxes."""
    ix = max(0, min(a[0] + a[2], b[0] + b[2]) - max(a[0], b[0]))
    iy = max(0, min(a[1] + a[3], b[1] + b[3]) - max(a[1], b[1]))
    inter = ix * iy
    return inter / (a[2] * a[3] + b[2] * b[3] - inter)


def accuracy(boxes_per_frame: list[list[tuple[int, int, int, int]]], truth: list) -> dict:
    """Faces found (IoU > 0.3 with the pasted face) and false positives over the frames."""
    found = false = 0
    for boxes, face in zip(boxes_per_frame, truth):
        hits = [b for b in boxes if face is not None and _iou(b, face) > 0.3]
        found += bool(hits)
        false += len(boxes) - min(len(hits), 1)
    return {"faces_found": f"{found}/{sum(t is not None for t in truth)}", "false_positives": false}


def timed(fn, frames, repeats: int) -> list[float]:
    """Latency of fn on each frame, repeats times over the set, after one warm-up pass."""
    for f in frames:
        fn(f)
    times_ms = []
    for _ in range(repeats):
        for f in frames:
            t0 = time.perf_counter()
            fn(f)
            times_ms.append((time.perf_counter() - t0) * 1e3)
    return times_ms


def stats(times_ms: list[float]) -> dict:
    """Median and p95 in ms."""
    return {"median_ms": round(float(np.median(times_ms)), 2), "p95_ms": round(float(np.percentile(times_ms, 95)), 2)}


def interleaved(pipelines: dict, frames: list[np.ndarray], repeats: int, seed: int = 0) -> tuple[dict, dict]:
    """Each pipeline's latencies, timed in turn on the same frame in a shuffled order per frame.

    Interleaving makes a load that comes and goes (a shared CI box) fall on every pipeline alike,
    so the ratios hold even where the absolute figures drift. Returns (times_ms, last results).
    """
    rng = np.random.default_rng(seed)
    names = list(pipelines)
    results = {n: [pipelines[n](f) for f in frames] for n in names}  # warm-up, and the results
    times_ms: dict[str, list[float]] = {n: [] for n in names}
    for _ in range(repeats):
        for f in frames:
            for i in rng.permutation(len(names)):
                t0 = time.perf_counter()
                pipelines[names[i]](f)
                times_ms[names[i]].append((time.perf_counter() - t0) * 1e3)
    return times_ms, results


FER_NAME = "fer own pipeline (its code, LiteRT)"


def face_bench(repeats: int) -> dict:
    """Detection plus emotion (every face) per frame, for each detector, and fer's own pipeline."""
    frames, truth = bench_frames()
    model = EmotionModel(num_threads=1)

    def pipeline(detector):
        return lambda f: [(b, model.predict(f, b)) for b in detector.detect(f)]

    detectors = {
        "blazeface full, 1 thread": FaceDetector("blazeface", model="full", num_threads=1),
        "blazeface full, 2 threads (default)": FaceDetector("blazeface", model="full", num_threads=2),
        "blazeface short, 2 threads": FaceDetector("blazeface", model="short", num_threads=2),
        "haar 1.1/5/50 (paper baseline = fer's settings)": FaceDetector("haar", scale_factor=1.1,
                                                                         min_neighbors=5, min_size_px=50),
        "haar 1.3/5/60": FaceDetector("haar", scale_factor=1.3, min_neighbors=5, min_size_px=60),
    }
    fer = new_fer()
    pipelines = {FER_NAME: fer.detect_emotions, **{n: pipeline(d) for n, d in detectors.items()}}
    times, results = interleaved(pipelines, frames, repeats)
    out: dict = {"frames": len(frames), "repeats": repeats, "opencv_threads": cv2.getNumThreads(),
                 "cpu_count": os.cpu_count(), "load_average": os.getloadavg(), "pipelines": {}}
    fer_stats = stats(times[FER_NAME])
    fer_stats.update(accuracy([[tuple(int(v) for v in f["box"]) for f in r] for r in results[FER_NAME]], truth))
    out["pipelines"][FER_NAME] = fer_stats
    for name in detectors:
        s = stats(times[name])
        s.update(accuracy([[(b.x, b.y, b.w, b.h) for b, _ in r] for r in results[name]], truth))
        s["speedup_vs_fer_here"] = round(fer_stats["median_ms"] / s["median_ms"], 2)
        s["speedup_vs_31.9ms"] = round(FER_REFERENCE_MS / s["median_ms"], 2)
        out["pipelines"][name] = s
    # Same emotion as fer on the same face boxes: fer's own boxes, our preprocessing and model.
    agree = total = 0
    for frame, faces in zip(frames, results[FER_NAME]):
        for face in faces:
            probs = model.predict(frame, Box(*(int(v) for v in face["box"])))
            theirs = max(face["emotions"], key=face["emotions"].get)
            ours = EMOTIONS[int(np.argmax(probs))]
            agree += ours == theirs or face["emotions"][ours] == face["emotions"][theirs]
            total += 1
    out["same_top_emotion_as_fer_on_fer_boxes"] = f"{agree}/{total}"
    return out


def walking_visitor(n: int = 60) -> tuple[list[np.ndarray], list[tuple[int, int, int, int]]]:
    """A video-like sequence: the astronaut walking up to the camera (growing, drifting right)."""
    astro, background = astronaut_bgr(), camera_bgr()
    frames, truth = [], []
    for i in range(n):
        scale, x, y = 0.5 + 0.01 * i, 40 + 4 * i, 20 + i
        frames.append(scene_640x480(astro, scale, x, y, background))
        fx, fy, fw, fh = ASTRONAUT_FACE
        truth.append((int(fx * scale + x), int(fy * scale + y), int(fw * scale), int(fh * scale)))
    return frames, truth


def video_bench(repeats: int) -> dict:
    """Per-frame latency over a sequence, where FaceTracker can follow the visitor between frames."""
    frames, truth = walking_visitor()
    model = EmotionModel(num_threads=1)

    def pipeline(detector):
        return lambda f: [(b, model.predict(f, b)) for b in detector.detect(f)]

    fer = new_fer()
    pipelines = {FER_NAME: fer.detect_emotions,
                 "blazeface full, 2 threads": pipeline(FaceDetector("blazeface", model="full")),
                 "blazeface track (FaceTracker), 2 threads": pipeline(FaceDetector("blazeface", model="track"))}
    times, results = interleaved(pipelines, frames, repeats)
    out = {"frames": len(frames), "repeats": repeats, "pipelines": {}}
    fer_median = float(np.median(times[FER_NAME]))
    for name in pipelines:
        s = stats(times[name])
        boxes = ([[tuple(int(v) for v in f["box"]) for f in r] for r in results[name]] if name == FER_NAME
                 else [[(b.x, b.y, b.w, b.h) for b, _ in r] for r in results[name]])
        s.update(accuracy(boxes, truth))
        if name != FER_NAME:
            s["speedup_vs_fer_here"] = round(fer_median / s["median_ms"], 2)
            s["speedup_vs_31.9ms"] = round(FER_REFERENCE_MS / s["median_ms"], 2)
        out["pipelines"][name] = s
    return out


def print_pipelines(pipelines: dict) -> None:
    """One line per pipeline: latency, accuracy, ratios."""
    for name, s in pipelines.items():
        ratio = "" if name == FER_NAME else \
            f"  x{s['speedup_vs_fer_here']:.1f} vs fer here, x{s['speedup_vs_31.9ms']:.1f} vs 31.9 ms"
        print(f"  {name:<50} median {s['median_ms']:7.2f} ms  p95 {s['p95_ms']:7.2f} ms  "
              f"faces {s['faces_found']:>5}  false {s['false_positives']}{ratio}")


def badge_bench(per_cell: int, sizes_px: tuple[int, ...]) -> dict:
    """Decode rate and time by format, code size and degradation (frames 640x480, independent encoders)."""
    reader = BadgeReader()
    rng = np.random.default_rng(2026)
    table = {}
    for fmt in ("QRCode", "Aztec", "DataMatrix"):
        for size_px in sizes_px:
            for degradation in DEGRADATIONS:
                ok, times = 0, []
                for i in range(per_cell):
                    text = badge_text(fmt, i)
                    frame = badge_frame(fmt, text, size_px, degradation, rng)
                    t0 = time.perf_counter()
                    badges = reader.read(frame)
                    times.append((time.perf_counter() - t0) * 1e3)
                    ok += any(b.text == text for b in badges)
                table[f"{fmt} {size_px}px {degradation}"] = {
                    "rate": round(ok / per_cell, 3), "n": per_cell, **stats(times)}
    empty = [np.full((480, 640), 128, np.uint8), cv2.cvtColor(scene_640x480(astronaut_bgr(), 0.9, 60, 0), cv2.COLOR_BGR2GRAY)]
    times = timed(reader.read, empty, 5)
    return {"cells": table, "frame without a code (every retry runs)": stats(times)}


def main() -> int:
    """Run both benches, print tables, write build/bench/perception.json."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=5, help="passes over the 20 frames per pipeline")
    parser.add_argument("--badges-per-cell", type=int, default=20)
    parser.add_argument("--quick", action="store_true", help="1 pass, 5 badges per cell")
    parser.add_argument("--faces-only", action="store_true", help="skip the badge bench")
    args = parser.parse_args()
    repeats, per_cell = (1, 5) if args.quick else (args.repeats, args.badges_per_cell)

    faces = face_bench(repeats)
    print(f"face + emotion per 640x480 frame ({faces['frames']} frames x {repeats}, interleaved; "
          f"{faces['cpu_count']} CPUs, load {faces['load_average'][0]:.2f}, OpenCV {faces['opencv_threads']} "
          f"threads, emotion model 1 thread)")
    print_pipelines(faces["pipelines"])
    print(f"  same top emotion as fer on fer's boxes: {faces['same_top_emotion_as_fer_on_fer_boxes']}")
    video = video_bench(max(1, repeats // 2))
    print(f"a visitor walking up: {video['frames']} frames in sequence x {video['repeats']}, interleaved")
    print_pipelines(video["pipelines"])
    result = {"faces": faces, "video": video}

    out_dir = ROOT / "build" / "bench"
    out_dir.mkdir(parents=True, exist_ok=True)
    if args.faces_only:
        (out_dir / "perception.json").write_text(json.dumps(result, indent=2))
        return 0
    badges = badge_bench(per_cell, (60, 80, 100, 150, 200))
    print(f"badge decode rate and median/p95 time per 640x480 frame ({per_cell} badges per cell)")
    for cell, s in badges["cells"].items():
        print(f"  {cell:<32} {s['rate'] * 100:6.1f} %  {s['median_ms']:7.2f} ms  {s['p95_ms']:7.2f} ms")
    e = badges["frame without a code (every retry runs)"]
    print(f"  frame without a code (every retry runs): median {e['median_ms']} ms, p95 {e['p95_ms']} ms")
    at_100 = [s for cell, s in badges["cells"].items()
              if int(cell.split()[1][:-2]) >= 100 and "strong" not in cell]
    rate = sum(s["rate"] * s["n"] for s in at_100) / sum(s["n"] for s in at_100)
    print(f"  all codes >= 100 px, clean or mildly degraded: {rate * 100:.2f} %")

    result["badges"] = badges
    (out_dir / "perception.json").write_text(json.dumps(result, indent=2))
    print(f"written {out_dir / 'perception.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
