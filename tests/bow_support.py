"""Synthetic head movements for the bow detector: a real photo's face turned by a geometric warp (no video of people bowing exists here).

The face of a packaged photo (scikit-image's astronaut) is given a depth: a head ellipsoid through its ears, chin
and crown, a nose standing out 0.45 of the eye-to-mouth distance and lips 0.12 of it (about 3 cm and 1 cm on an
adult face), and is rotated about the head's centre (pitch: head down; yaw: a turn) and projected orthographically;
the image is resampled by inverting that motion (fixed-point iteration on the displacement field), the head's
rotation fading out over the neck and hair. A sequence is images at 15 fps of one movement with slow sway, small
shifts and camera noise; the real BlazeFace tracker finds the face and its keypoints in them. This is a synthetic
approximation: no muscles, hair or torso move, one face, a still background.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from perception_support import astronaut_bgr, scene_640x480
from seagr.perception.faces import BlazeFace
from seagr.perception.replies import BowWatcher

FPS = 15.0
BASELINE_S = 1.5  # the images before the reply window opens
WINDOW_S = 3.0


@lru_cache(maxsize=2)
def _photo(mirrored: bool) -> tuple[np.ndarray, tuple[tuple[float, float], ...]]:
    """The astronaut photo (mirrored or not) and BlazeFace's keypoints of its face."""
    img = astronaut_bgr()
    if mirrored:
        img = np.ascontiguousarray(img[:, ::-1])
    faces = BlazeFace(model="full").detect(img)
    return img, faces[0].keypoints


@lru_cache(maxsize=4)
def _geometry(mirrored: bool) -> tuple[np.ndarray, np.ndarray, float, float, np.ndarray, np.ndarray]:
    """(x, y, centre x, centre y, depth z, rotation weight) over the photo's pixels."""
    img, kps = _photo(mirrored)
    (rx, ry), (lx, ly), (nx, ny), (mx, my), (erx, ery), (elx, ely) = kps
    eye_y = (ry + ly) / 2.0
    d = my - eye_y  # eye line to mouth
    iod = math.hypot(lx - rx, ly - ry)
    cx = (erx + elx) / 2.0
    a = 0.58 * abs(elx - erx)
    top, chin = eye_y - 1.7 * d, my + 0.75 * d
    cy, b = (top + chin) / 2.0, (chin - top) / 2.0
    c = a
    h, w = img.shape[:2]
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    u2 = ((xs - cx) / a) ** 2 + ((ys - cy) / b) ** 2
    z = c * np.sqrt(np.clip(1.0 - u2, 0.0, None))
    z += 0.45 * d * np.exp(-((xs - nx) ** 2 / (2 * (0.2 * iod) ** 2) + (ys - (ny - 0.25 * d)) ** 2 / (2 * (0.4 * d) ** 2)))
    z += 0.12 * d * np.exp(-((xs - mx) ** 2 / (2 * (0.35 * iod) ** 2) + (ys - my) ** 2 / (2 * (0.15 * d) ** 2)))
    z -= 0.08 * d * sum(np.exp(-((xs - ex) ** 2 + (ys - ey) ** 2) / (2 * (0.15 * iod) ** 2)) for ex, ey in ((rx, ry), (lx, ly)))
    u = np.sqrt(u2)
    weight = np.clip((1.3 - u) / 0.3, 0.0, 1.0).astype(np.float32)
    return xs, ys, cx, cy, z.astype(np.float32), weight


@lru_cache(maxsize=512)
def turned_photo(pitch_deg: float, yaw_deg: float, mirrored: bool = False) -> np.ndarray:
    """The photo with the head pitched down by pitch_deg and turned by yaw_deg (see the module)."""
    img, _ = _photo(mirrored)
    if not pitch_deg and not yaw_deg:
        return img
    xs, ys, cx, cy, z, weight = _geometry(mirrored)
    p, q = math.radians(pitch_deg), math.radians(yaw_deg)
    x0, y0 = xs - cx, ys - cy
    # yaw about the vertical axis, then pitch about the horizontal one (orthographic projection)
    x1 = x0 * math.cos(q) + z * math.sin(q)
    z1 = -x0 * math.sin(q) + z * math.cos(q)
    y1 = y0 * math.cos(p) + z1 * math.sin(p)
    dx = (weight * (x1 - x0)).astype(np.float32)
    dy = (weight * (y1 - y0)).astype(np.float32)
    sx, sy = xs.copy(), ys.copy()
    for _ in range(12):  # the source pixel s of each target p: s = p - d(s)
        sx = xs - cv2.remap(dx, sx, sy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        sy = ys - cv2.remap(dy, sx, sy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return cv2.remap(img, sx, sy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


@dataclass(frozen=True)
class Movement:
    """One visitor's head over a sequence: what it is and whether it is a bow."""

    name: str
    bow: bool
    pitch: object  # t_s in the window -> degrees of head-down pitch
    yaw: object = staticmethod(lambda t: 0.0)
    drop: float = 0.0  # how far the head moves down in the image at full pitch, in face heights per radian


def _bump(t: float, start: float, down: float, hold: float, up: float) -> float:
    """0..1: a raised-cosine move down over `down` s from start, held, and back over `up` s."""
    if t < start or t > start + down + hold + up:
        return 0.0
    if t < start + down:
        return 0.5 - 0.5 * math.cos(math.pi * (t - start) / down)
    if t < start + down + hold:
        return 1.0
    return 0.5 + 0.5 * math.cos(math.pi * (t - start - down - hold) / up)


def movements() -> list[Movement]:
    """Still, turning and nodding heads (not bows) and bows of 15-40 degrees."""
    out = [Movement("still", False, lambda t: 0.0),
           Movement("turn 35 deg right and back", False, lambda t: 0.0, lambda t: 35 * _bump(t, 0.3, 0.6, 0.5, 0.6)),
           Movement("turn 35 deg left and back", False, lambda t: 0.0, lambda t: -35 * _bump(t, 0.3, 0.6, 0.5, 0.6)),
           Movement("look up 15 deg", False, lambda t: -15 * _bump(t, 0.3, 0.4, 0.8, 0.4))]
    for deg in (10, 15, 20):
        out.append(Movement(f"nod {deg} deg", False, lambda t, a=deg: a * _bump(t, 0.3, 0.15, 0.0, 0.2)))
    out.append(Movement("nod twice 15 deg", False,
                        lambda t: 15 * (_bump(t, 0.3, 0.15, 0.0, 0.2) + _bump(t, 0.75, 0.15, 0.0, 0.2))))
    for deg in (15, 20, 30, 40):
        out.append(Movement(f"bow {deg} deg", True, lambda t, a=deg: a * _bump(t, 0.3, 0.5, 0.5, 0.6), drop=0.6))
    out.append(Movement("bow 20 deg, turned 20 deg", True, lambda t: 20 * _bump(t, 0.3, 0.5, 0.5, 0.6),
                        lambda t: 20.0, drop=0.6))
    return out


def sequence(movement: Movement, scale: float, seed: int, mirrored: bool = False,
             background: np.ndarray | None = None) -> list[tuple[float, np.ndarray]]:
    """(t_s, 640x480 image) at 15 fps: BASELINE_S before the window (t < BASELINE_S), then WINDOW_S of the movement.

    scale: the photo's size in the image (1.0: a face box about 95 px, a visitor about 1 m away; 0.45: about 2.2 m).
    Slow sway (pitch within about 2 degrees, yaw 4), shifts of a few pixels and camera noise (sd 3 grey levels) vary
    with seed.
    """
    rng = np.random.default_rng(seed)
    phases = rng.uniform(0, 2 * math.pi, 4)
    out = []
    n = int((BASELINE_S + WINDOW_S) * FPS)
    for i in range(n):
        t = i / FPS
        w = t - BASELINE_S
        sway_p = 1.5 * math.sin(2 * math.pi * 0.3 * t + phases[0]) + 0.5 * math.sin(2 * math.pi * 0.7 * t + phases[1])
        sway_y = 3.0 * math.sin(2 * math.pi * 0.2 * t + phases[2])
        pitch = (movement.pitch(w) if w >= 0 else 0.0) + sway_p
        yaw = (movement.yaw(w) if w >= 0 else 0.0) + sway_y
        photo = turned_photo(round(pitch * 2) / 2, round(yaw * 2) / 2, mirrored)
        drop_px = movement.drop * 95 * scale * math.radians(max(pitch, 0.0)) if movement.bow else 0.0
        x = int(320 - 256 * scale + 3 * math.sin(2 * math.pi * 0.25 * t + phases[3]))
        y = int(max(0, 20 + drop_px + rng.normal(0, 0.7)))
        frame = scene_640x480(photo, scale, x, y, background)
        noise = rng.normal(0, 3.0, frame.shape)
        out.append((t, np.clip(frame + noise, 0, 255).astype(np.uint8)))
    return out


def watch(tracker, frames) -> tuple[BowWatcher, list]:
    """A sequence through the real tracker, its visitor's keypoints from the baseline on fed to a BowWatcher whose
    window opens at BASELINE_S, as the session feeds them: (the watcher, the (t_s, keypoints) seen)."""
    tracker.reset()
    track_id = None
    for t, image in frames:
        tracker.update(image, now_s=t)
        if track_id is None and t >= BASELINE_S - 0.5:
            track_id = tracker.visitor(None, now_s=t).track_id
    watcher = BowWatcher(BASELINE_S)
    seen = tracker.keypoints_since(track_id, 0.0)
    for t, kps in seen:
        watcher.add(t, kps)
    return watcher, seen
