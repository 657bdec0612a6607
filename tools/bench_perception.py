"""make bench: per-frame face + emotion latency at 640x480 per detector against fer's own pipeline, coarse-emotion agreement with it, the smallest face found, the tracker's CPU per wall second, badge decode rates (QR, Aztec, DataMatrix, PDF417 also per px per module, Code 128/39)."""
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

from perception_support import (  # noqa: E402
    DEGRADATIONS,
    astronaut_bgr,
    badge_frame,
    badge_text,
    camera_bgr,
    code_modules,
    expression_frames,
    new_fer,
    render_code,
    scene_640x480,
)

from seagr.perception import EMOTIONS, BadgeReader, Box, EmotionModel, FaceDetector, VisitorTracker, coarse, fer_framing
from seagr.perception.faces import HaarFraming  # noqa: E402
from seagr.perception.tracker import TRACK_THREADS, track_detector  # noqa: E402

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
        "blazeface far, crop every frame, 1 thread": FaceDetector("blazeface", model="far", num_threads=1),
        "blazeface far, whole/crop alternating (as the tracker searches), 1 thread": track_detector(num_threads=1),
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


def lfw_frames() -> list[tuple[str, np.ndarray]]:
    """The 100 real faces of scikit-image's LFW subset (25x25 grey crops of different people and
    expressions), each upscaled to 110-185 px and placed on a 640x480 frame over a real photo
    (scikit-image's coffee, chelsea, rocket, motorcycle; a grey wall every fifth frame)."""
    import skimage.data
    faces = np.load(Path(skimage.data.__file__).parent / "lfw_subset.npy")[:100]
    backgrounds = [cv2.resize(cv2.cvtColor(p, cv2.COLOR_RGB2GRAY), (640, 480)) for p in
                   (skimage.data.coffee(), skimage.data.chelsea(), skimage.data.rocket(),
                    skimage.data.stereo_motorcycle()[0])] + [np.full((480, 640), 128, np.uint8)]
    out = []
    for i, face in enumerate(faces):
        size = 110 + (i % 4) * 25
        big = cv2.resize((face * 255).astype(np.uint8), (size, size), interpolation=cv2.INTER_CUBIC)
        frame = backgrounds[i % len(backgrounds)].copy()
        x, y = 60 + (i * 37) % 400, 40 + (i * 53) % 250
        frame[y:y + size, x:x + size] = big
        out.append((f"lfw {i} at {size} px", cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)))
    return out


def agreement_bench(repeats: int) -> dict:
    """Coarse emotion of fer's own pipeline (its Haar boxes, crop, model) against this project's
    (BlazeFace, then the box framed as fer frames faces, fer's crop and model) on the same frames,
    where both find the same face (IoU > 0.3); side by side timing of both whole pipelines."""
    sets = {"LFW subset (100 real people, upscaled)": lfw_frames(),
            "astronaut and cameraman, 8 warped expressions x 3 variants": expression_frames()}
    fer = new_fer()
    detector = FaceDetector("blazeface", model="far", num_threads=1)  # whole frame and crop on every frame
    tracking = track_detector(num_threads=1)  # as the tracker searches (on 1 thread here)
    model = EmotionModel(num_threads=1)
    haar_framing = HaarFraming()

    def haar_framed(frame, b):
        """fer's own Haar box near the BlazeFace box, else the fixed mapping."""
        return haar_framing.frame(cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY), b) or fer_framing(b)

    out: dict = {}
    all_frames = []
    for name, frames in sets.items():
        both = framed = raw = haar = 0
        cats: dict[str, int] = {}
        for _, frame in frames:
            theirs = fer.detect_emotions(frame)
            ours = detector.detect(frame)
            pairs = [(t, b) for t in theirs for b in ours
                     if _iou(tuple(int(v) for v in t["box"]), (b.x, b.y, b.w, b.h)) > 0.3]
            if not pairs:
                continue
            t, b = pairs[0]
            ref = coarse(np.array([t["emotions"][e] for e in EMOTIONS]))
            cats[ref] = cats.get(ref, 0) + 1
            both += 1
            framed += coarse(model.predict(frame, fer_framing(b))) == ref
            raw += coarse(model.predict(frame, b)) == ref
            haar += coarse(model.predict(frame, haar_framed(frame, b))) == ref
        out[name] = {"frames": len(frames), "both_found": both, "fer_categories": cats,
                     "agree_fer_framing": framed, "agree_raw_blazeface_box": raw, "agree_haar_framing": haar}
        all_frames += [f for _, f in frames]
    per_set = list(out.values())
    total = sum(v["both_found"] for v in per_set)
    out["overall_agreement_fer_framing"] = round(sum(v["agree_fer_framing"] for v in per_set) / max(total, 1), 3)
    out["overall_agreement_raw_box"] = round(sum(v["agree_raw_blazeface_box"] for v in per_set) / max(total, 1), 3)
    out["overall_agreement_haar_framing"] = round(sum(v["agree_haar_framing"] for v in per_set) / max(total, 1), 3)
    both_name = "blazeface far (whole + crop every frame) + fer framing"
    alt_name = "blazeface far (whole/crop alternating, as tracked) + fer framing"
    haar_name = "blazeface far (alternating) + fer's Haar framing looked up on every frame"
    pipelines = {FER_NAME: fer.detect_emotions,
                 both_name: lambda f: [model.predict(f, fer_framing(b)) for b in detector.detect(f)],
                 alt_name: lambda f: [model.predict(f, fer_framing(b)) for b in tracking.detect(f)],
                 haar_name: lambda f: [model.predict(f, haar_framed(f, b)) for b in tracking.detect(f)]}
    times, _ = interleaved(pipelines, all_frames, repeats)
    fer_s = stats(times[FER_NAME])
    out["timing"] = {"fer": fer_s, "frames_timed": len(all_frames), "ours": {}}
    for name in (both_name, alt_name, haar_name):
        s = stats(times[name])
        s["speed_ratio"] = round(fer_s["median_ms"] / s["median_ms"], 2)
        s["speed_ratio_mean"] = round(float(np.mean(times[FER_NAME]) / np.mean(times[name])), 2)
        out["timing"]["ours"][name] = s
    return out


def tracked_agreement_bench(frames_per_face: int = 15) -> dict:
    """The tracker as the host runs it (faces followed in their crop, fer's own Haar box looked up
    near the face every few analyses and kept relative to the tracked box in between) against fer's
    own pipeline, frame by frame, on 1 s videos at 15 fps: each LFW face and expression frame
    drifting 2 px and growing 1 % a frame; both pipelines timed side by side on each frame, wall
    clock and CPU time of the process (the tracker with badges off and consent for every face, so
    faces and emotion only)."""
    fer = new_fer()
    still = FaceDetector("blazeface", model="far", num_threads=1)
    agree = both = 0
    fer_ms, ours_ms, fer_cpu, ours_cpu = [], [], [], []
    seen: list = []
    model = EmotionModel(num_threads=1)
    tracker = VisitorTracker(lambda badge_id: True, badges=False, shed=False,
                             face_probs=lambda f, b: seen.append((b, model.predict(f, b))) or seen[-1][1])
    tracker.update(lfw_frames()[0][1], now_s=0.0)  # warm-up
    for i, (_, first) in enumerate(lfw_frames() + expression_frames()):
        if not still.detect(first):
            continue
        tracker.reset()
        for k in range(frames_per_face):
            m = np.float32([[1 + 0.01 * k, 0, 2 * k - 320 * 0.01 * k], [0, 1 + 0.01 * k, k - 240 * 0.01 * k]])
            frame = cv2.warpAffine(first, m, (640, 480), borderMode=cv2.BORDER_REPLICATE)
            c0, t0 = time.process_time(), time.perf_counter()
            theirs = fer.detect_emotions(frame)
            c1, t1 = time.process_time(), time.perf_counter()
            n = len(seen)
            tracker.update(frame, now_s=100.0 * i + k / 15)
            c2, t2 = time.process_time(), time.perf_counter()
            fer_ms.append((t1 - t0) * 1e3)
            ours_ms.append((t2 - t1) * 1e3)
            fer_cpu.append(c1 - c0)
            ours_cpu.append(c2 - c1)
            for box, probs in seen[n:]:
                match = [t for t in theirs if _iou(tuple(int(v) for v in t["box"]), (box.x, box.y, box.w, box.h)) > 0.3]
                if match and probs is not None:
                    both += 1
                    ref = coarse(np.array([match[0]["emotions"][e] for e in EMOTIONS]))
                    agree += coarse(probs) == ref
    return {"frames": len(fer_ms), "both_found": both, "agree": agree, "agreement": round(agree / max(both, 1), 3),
            "fer": stats(fer_ms), "tracker_faces_and_emotion": stats(ours_ms),
            "speed_ratio": round(float(np.median(fer_ms) / np.median(ours_ms)), 2),
            "speed_ratio_mean": round(float(np.mean(fer_ms) / np.mean(ours_ms)), 2),
            "cpu_ratio": round(float(np.sum(fer_cpu) / max(np.sum(ours_cpu), 1e-9)), 2),
            "frames_per_face": frames_per_face, "tracker_threads": TRACK_THREADS, "opencv_threads": cv2.getNumThreads()}


def far_face_bench() -> dict:
    """The smallest face found in a 640x480 frame: the astronaut, centred, ever smaller."""
    far = FaceDetector("blazeface", model="far", num_threads=1)
    whole = FaceDetector("blazeface", model="full", num_threads=1)
    astro = astronaut_bgr()
    smallest = {"far (whole frame + centred crop)": None, "full (whole frame)": None}
    rows = []
    for scale in np.arange(0.6, 0.12, -0.02):
        fw = ASTRONAUT_FACE[3] * scale
        frame = scene_640x480(astro, float(scale), int(320 - 224 * scale), int(240 - 113 * scale))
        row = {"face_px": round(fw)}
        for name, det in (("far (whole frame + centred crop)", far), ("full (whole frame)", whole)):
            found = [b for b in det.detect(frame) if abs(b.centre[0] - 320) < fw and abs(b.centre[1] - 240) < fw]
            row[name] = bool(found)
            if found:
                smallest[name] = round(fw)
        rows.append(row)
    return {"smallest_face_px": smallest, "rows": rows}


def tracker_bench(seconds: float | None = None) -> dict:
    """The tracker fed the demo scene at 15 fps (visitors walking up with QR badges, one consenting)
    plus a bystander with a badge standing at the side: CPU seconds (all of the process's threads
    while the tracker analyses a frame; the scene is drawn outside) per second of video, and
    whether the decision was ready at each zone entry."""
    from seagr.sim.scene import demo_scene
    scene = demo_scene()
    bystander = cv2.resize(camera_bgr(), None, fx=0.35, fy=0.35, interpolation=cv2.INTER_AREA)
    card = render_code(code_modules("QRCode", "SEAGR-9001"), 34)
    bystander[120:120 + card.shape[0], 60:60 + card.shape[1]] = card[:, :, None]
    consents = {"SEAGR-0042": True}
    tracker = VisitorTracker(lambda b: consents.get(b, False), shed=False)  # all of its work, however busy
    n = int((seconds if seconds is not None else (scene.end_ms - 1000) / 1000.0) * 15)
    cpu = 0.0
    entries, ready, in_zone_since = [], [], None
    for i in range(n):
        t_ms = 1000 + i * 1000 / 15
        frame = scene.render(t_ms)
        frame[300:300 + bystander.shape[0], 20:20 + bystander.shape[1]] = bystander
        c0 = time.process_time()  # the whole process: LiteRT, zxing-cpp and OpenCV's worker threads too
        tracker.update(frame, now_s=t_ms / 1000)
        cpu += time.process_time() - c0
        d_mm, who = scene.distance_at(t_ms)
        inside = d_mm is not None and 500 <= d_mm <= 2500
        in_zone_since = (in_zone_since or t_ms) if inside else None
        if inside and in_zone_since is not None and t_ms - in_zone_since >= 300 and who not in entries:
            entries.append(who)  # one zone entered per visitor, after the firmware's 300 ms dwell
            s = tracker.visitor(d_mm, now_s=t_ms / 1000)
            ready.append({"t_ms": round(t_ms), "distance_mm": d_mm, "face_followed_ms": round(s.age_s * 1000),
                          "badge": s.badge_id, "consent": s.consent, "emotion_images": s.emotion_images})
    return {"frames": n, "cpu_s_per_wall_s_at_15fps": round(cpu / (n / 15.0), 3),
            "cpu_ms_per_frame": round(cpu / n * 1e3, 2), "face_analyses": tracker.face_analyses, "zone_entries": ready}


def print_pipelines(pipelines: dict) -> None:
    """One line per pipeline: latency, accuracy, ratios."""
    for name, s in pipelines.items():
        ratio = "" if name == FER_NAME else \
            f"  x{s['speedup_vs_fer_here']:.1f} vs fer here, x{s['speedup_vs_31.9ms']:.1f} vs 31.9 ms"
        print(f"  {name:<50} median {s['median_ms']:7.2f} ms  p95 {s['p95_ms']:7.2f} ms  "
              f"faces {s['faces_found']:>5}  false {s['false_positives']}{ratio}")


PAYLOAD_KINDS = ("plain id", "URL", "vCard")  # badge_text's payloads, by i % 3 (1D codes: plain ids only)


def badge_rate(cells: dict, formats: tuple[str, ...], sizes_px: tuple[int, ...], payload: str | None = None) -> float:
    """The decode rate over the clean and mildly degraded cells of these formats and sizes (one payload kind if named)."""
    chosen = [s for cell, s in cells.items() if cell.split()[0] in formats
              and int(cell.split()[1][:-2]) in sizes_px and "strong" not in cell]
    if payload is None:
        return sum(s["rate"] * s["n"] for s in chosen) / sum(s["n"] for s in chosen)
    return sum(s["ok_by_payload"][payload] for s in chosen) / max(1, sum(s["n_by_payload"][payload] for s in chosen))


def print_pdf417_breakdown(cells: dict) -> None:
    """PDF417 by code size and payload (its width in modules), clean or mildly degraded."""
    modules = {kind: code_modules("PDF417", badge_text("PDF417", k)).shape[1] for k, kind in enumerate(PAYLOAD_KINDS)}
    for size_px in (100, 150, 200, 300):
        by_kind = ", ".join(f"{kind} ({modules[kind]} modules, {size_px / modules[kind]:.2f} px each) "
                            f"{badge_rate(cells, ('PDF417',), (size_px,), kind) * 100:.0f} %" for kind in PAYLOAD_KINDS)
        print(f"  PDF417 {size_px} px, clean or mildly degraded: {badge_rate(cells, ('PDF417',), (size_px,)) * 100:.1f} % "
              f"({by_kind})")


def badge_bench(per_cell: int, sizes_px: tuple[int, ...]) -> dict:
    """Decode rate and time by format, code size and degradation (frames 640x480, independent encoders)."""
    reader = BadgeReader(formats=("QRCode", "MicroQRCode", "Aztec", "DataMatrix", "PDF417", "Code128", "Code39"))
    rng = np.random.default_rng(2026)
    table = {}
    for fmt in ("QRCode", "Aztec", "DataMatrix", "PDF417", "Code128", "Code39"):
        # Wide codes are also tried at 300 px (reported, not in the >= 100 px figures, which use the QR sizes).
        for size_px in sizes_px + ((300,) if fmt in ("PDF417", "Code128", "Code39") else ()):
            for degradation in DEGRADATIONS:
                ok, times = [], []
                for i in range(per_cell):
                    text = badge_text(fmt, i)
                    frame = badge_frame(fmt, text, size_px, degradation, rng)
                    t0 = time.perf_counter()
                    badges = reader.read(frame)
                    times.append((time.perf_counter() - t0) * 1e3)
                    ok.append(any(b.text == text for b in badges))
                table[f"{fmt} {size_px}px {degradation}"] = {
                    "rate": round(sum(ok) / per_cell, 3), "n": per_cell, **stats(times),
                    "ok_by_payload": {kind: sum(ok[k::3]) for k, kind in enumerate(PAYLOAD_KINDS)},
                    "n_by_payload": {kind: len(ok[k::3]) for k, kind in enumerate(PAYLOAD_KINDS)}}
    empty = [np.full((480, 640), 128, np.uint8), cv2.cvtColor(scene_640x480(astronaut_bgr(), 0.9, 60, 0), cv2.COLOR_BGR2GRAY)]
    times = timed(reader.read, empty, 5)
    return {"cells": table, "frame without a code (every retry runs)": stats(times)}


PDF417_PX_PER_MODULE = (1.0, 1.25, 1.5, 1.75, 2.0, 2.5, 3.0)
QR_SET = ("clean", "blur", "tilt", "noise", "jpeg", "mild-all")  # the degradations the QR acceptance figures use


def pdf417_module_bench(per_cell: int) -> dict:
    """PDF417 by pixels per module (each payload's own module count: the code drawn ppm x modules wide) under the QR
    set's degradations: the decode rate, and for codes under MIN_PX_PER_MODULE that were not read, how many
    too_fine_codes measured (and how far off its module size was)."""
    from seagr.perception.badges import MIN_PX_PER_MODULE, too_fine_codes
    reader = BadgeReader(formats=("PDF417",))
    rng = np.random.default_rng(417)
    rows, said, missed_fine, errors = {}, 0, 0, []
    for ppm in PDF417_PX_PER_MODULE:
        ok = n = 0
        for degradation in QR_SET:
            for i in range(per_cell):
                text = badge_text("PDF417", i)
                frame = badge_frame("PDF417", text, int(round(ppm * code_modules("PDF417", text).shape[1])), degradation, rng)
                read = reader.read(frame)
                hit = any(b.text == text for b in read)
                ok, n = ok + hit, n + 1
                if not hit and ppm < MIN_PX_PER_MODULE:
                    missed_fine += 1
                    fine = too_fine_codes(frame, read)
                    said += bool(fine)
                    errors += [abs(f.px_per_module - ppm) / ppm for f in fine[:1]]
        rows[f"{ppm:g}"] = {"rate": round(ok / n, 3), "n": n}
    at_least = [r for k, r in rows.items() if float(k) >= MIN_PX_PER_MODULE]
    rate = sum(r["rate"] * r["n"] for r in at_least) / sum(r["n"] for r in at_least)
    return {"by_px_per_module": rows, f"rate_at_{MIN_PX_PER_MODULE:g}_px_per_module_up": round(rate, 4),
            "not_read_under_limit": missed_fine, "said_too_fine": said,
            "module_error_median": round(float(np.median(errors)), 3) if errors else None}


def print_pdf417_module_bench(per_cell: int) -> dict:
    """pdf417_module_bench, printed."""
    m = pdf417_module_bench(per_cell)
    rate = next(v for k, v in m.items() if k.startswith("rate_at_"))
    print(f"PDF417 by px per module, under the QR set's degradations ({per_cell} badges x {len(QR_SET)} degradations "
          f"a row): " + ", ".join(f"{k} px {r['rate'] * 100:.0f} %" for k, r in m["by_px_per_module"].items()))
    print(f"  >= 1.5 px per module: {rate * 100:.1f} % (target 80 %); not read under 1.5: {m['not_read_under_limit']}, "
          f"of which scan says too fine (module measured) {m['said_too_fine']}, its module size off by "
          f"{(m['module_error_median'] or 0) * 100:.0f} % (median)")
    return m


def print_tracker_bench(seconds: float | None) -> dict:
    """tracker_bench, printed: CPU per wall second at 15 fps and each zone entry."""
    track = tracker_bench(seconds)
    print(f"tracker at 15 fps on the demo scene + a bystander ({track['frames']} frames): "
          f"{track['cpu_s_per_wall_s_at_15fps']} CPU s per wall s ({track['cpu_ms_per_frame']} ms a frame), "
          f"{track['face_analyses']} emotion runs")
    for z in track["zone_entries"]:
        print(f"  zone entered at {z['t_ms']} ms ({z['distance_mm']} mm): face followed {z['face_followed_ms']} ms, "
              f"badge {'read' if z['badge'] else 'none'}, consent {z['consent']}, {z['emotion_images']} emotion frames")
    return track


def print_badge_bench(per_cell: int) -> dict:
    """badge_bench, printed: every cell, the time of a frame without a code, the rates at 100-200 px
    (the acceptance figures), and PDF417 at 100-300 px and by size and payload."""
    badges = badge_bench(per_cell, (60, 80, 100, 150, 200))
    print(f"badge decode rate and median/p95 time per 640x480 frame ({per_cell} badges per cell)")
    for cell, s in badges["cells"].items():
        print(f"  {cell:<32} {s['rate'] * 100:6.1f} %  {s['median_ms']:7.2f} ms  {s['p95_ms']:7.2f} ms")
    e = badges["frame without a code (every retry runs)"]
    print(f"  frame without a code (every retry runs): median {e['median_ms']} ms, p95 {e['p95_ms']} ms")
    for group in (("QRCode", "Aztec", "DataMatrix"), ("PDF417",), ("Code128",), ("Code39",)):
        rate = badge_rate(badges["cells"], group, (100, 150, 200))
        print(f"  {'/'.join(group)} 100-200 px, clean or mildly degraded: {rate * 100:.2f} %")
        badges[f"rate_at_100px_up {'/'.join(group)}"] = round(rate, 4)
    rate = badge_rate(badges["cells"], ("PDF417",), (100, 150, 200, 300))
    print(f"  PDF417 100-300 px, clean or mildly degraded: {rate * 100:.2f} %")
    badges["rate_100_300px PDF417"] = round(rate, 4)
    print_pdf417_breakdown(badges["cells"])
    badges["pdf417_per_module"] = print_pdf417_module_bench(per_cell)
    return badges


def main() -> int:
    """Run both benches, print tables, write build/bench/perception.json."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=5, help="passes over the 20 frames per pipeline")
    parser.add_argument("--badges-per-cell", type=int, default=20)
    parser.add_argument("--quick", action="store_true", help="1 pass, 5 badges per cell")
    parser.add_argument("--faces-only", action="store_true", help="skip the badge bench")
    parser.add_argument("--pdf417-only", action="store_true", help="PDF417 by px per module only")
    parser.add_argument("--badges-only", action="store_true",
                        help="the tracker's CPU budget and the badge bench only (no face or emotion benches)")
    args = parser.parse_args()
    repeats, per_cell = (1, 5) if args.quick else (args.repeats, args.badges_per_cell)
    out_dir = ROOT / "build" / "bench"
    out_dir.mkdir(parents=True, exist_ok=True)
    if args.pdf417_only:
        result = {"pdf417_per_module": print_pdf417_module_bench(per_cell)}
        (out_dir / "perception_pdf417.json").write_text(json.dumps(result, indent=2))
        return 0
    if args.badges_only:
        result = {"tracker": print_tracker_bench(12.0 if args.quick else None)}
        result["badges"] = print_badge_bench(per_cell)
        (out_dir / "perception_badges.json").write_text(json.dumps(result, indent=2))
        print(f"written {out_dir / 'perception_badges.json'}")
        return 0

    agreement = agreement_bench(repeats)
    print("coarse emotion, fer's own pipeline vs BlazeFace + fer framing, where both find the face:")
    for name, v in agreement.items():
        if isinstance(v, dict) and "both_found" in v:
            print(f"  {name}: both found {v['both_found']}/{v['frames']}, fer says {v['fer_categories']}; "
                  f"same category {v['agree_fer_framing']}/{v['both_found']} framed, "
                  f"{v['agree_raw_blazeface_box']}/{v['both_found']} with the raw BlazeFace box, "
                  f"{v['agree_haar_framing']}/{v['both_found']} with fer's Haar framing looked up")
    tm = agreement["timing"]
    print(f"  overall agreement: fixed framing {agreement['overall_agreement_fer_framing'] * 100:.1f} %, fer's Haar "
          f"framing looked up {agreement['overall_agreement_haar_framing'] * 100:.1f} % (the tracker's, looked up on every "
          f"frame here), raw box {agreement['overall_agreement_raw_box'] * 100:.1f} %; side by side on these {tm['frames_timed']} frames: "
          f"fer {tm['fer']['median_ms']} ms median")
    for name, s in tm["ours"].items():
        print(f"    {name}: {s['median_ms']} ms median, x{s['speed_ratio']} (x{s['speed_ratio_mean']} on the means)")
    tracked = tracked_agreement_bench(5 if args.quick else 15)
    print(f"  the tracker frame by frame, side by side with fer on {tracked['frames']} frames ({tracked['frames_per_face']}-frame "
          f"videos of the same faces): same category {tracked['agree']}/{tracked['both_found']} "
          f"({tracked['agreement'] * 100:.1f} %, target 90 %); fer {tracked['fer']['median_ms']} ms, the tracker's faces + "
          f"emotion {tracked['tracker_faces_and_emotion']['median_ms']} ms median: x{tracked['speed_ratio']} "
          f"(x{tracked['speed_ratio_mean']} on the means, x{tracked['cpu_ratio']} in CPU time; target x10; the tracker's "
          f"BlazeFace models on {tracked['tracker_threads']} threads, fer's OpenCV on {tracked['opencv_threads']})")
    agreement["tracked"] = tracked
    far = far_face_bench()
    print(f"smallest face found in a 640x480 frame (astronaut centred): {far['smallest_face_px']}")
    track = print_tracker_bench(12.0 if args.quick else None)
    faces = face_bench(repeats)
    print(f"face + emotion per 640x480 frame ({faces['frames']} frames x {repeats}, interleaved; "
          f"{faces['cpu_count']} CPUs, load {faces['load_average'][0]:.2f}, OpenCV {faces['opencv_threads']} "
          f"threads, emotion model 1 thread)")
    print_pipelines(faces["pipelines"])
    print(f"  same top emotion as fer on fer's boxes: {faces['same_top_emotion_as_fer_on_fer_boxes']}")
    video = video_bench(max(1, repeats // 2))
    print(f"a visitor walking up: {video['frames']} frames in sequence x {video['repeats']}, interleaved")
    print_pipelines(video["pipelines"])
    result = {"faces": faces, "video": video, "agreement": agreement, "far_faces": far, "tracker": track}

    if args.faces_only:
        (out_dir / "perception.json").write_text(json.dumps(result, indent=2))
        return 0
    result["badges"] = print_badge_bench(per_cell)
    (out_dir / "perception.json").write_text(json.dumps(result, indent=2))
    print(f"written {out_dir / 'perception.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
