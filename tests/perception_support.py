"""Test and bench helpers for perception: fer's own code run on LiteRT, real photos, independently encoded badges."""
from __future__ import annotations

import ast
import importlib.metadata
import logging
import types
import typing
from pathlib import Path

import cv2
import numpy as np

from seagr.perception._litert import Interpreter


def fer_source_path() -> Path:
    """The installed fer package's fer/fer.py (read as text, never imported)."""
    return Path(str(importlib.metadata.distribution("fer").locate_file("fer/fer.py")))


class RecordingInterpreter:
    """LiteRT's interpreter under the tf.lite.Interpreter name fer uses; keeps every input and output."""

    def __init__(self, model_path: str) -> None:
        self._interpreter = Interpreter(model_path=model_path, num_threads=1)
        self.inputs: list[np.ndarray] = []
        self.outputs: list[np.ndarray] = []

    def allocate_tensors(self) -> None:
        """As tf.lite.Interpreter."""
        self._interpreter.allocate_tensors()

    def get_input_details(self):
        """As tf.lite.Interpreter."""
        return self._interpreter.get_input_details()

    def get_output_details(self):
        """As tf.lite.Interpreter."""
        return self._interpreter.get_output_details()

    def set_tensor(self, index, value) -> None:
        """As tf.lite.Interpreter, recording the input."""
        self.inputs.append(np.array(value, copy=True))
        self._interpreter.set_tensor(index, value)

    def invoke(self) -> None:
        """As tf.lite.Interpreter."""
        self._interpreter.invoke()

    def get_tensor(self, index):
        """As tf.lite.Interpreter, recording the output."""
        out = self._interpreter.get_tensor(index)
        self.outputs.append(np.array(out, copy=True))
        return out


def load_fer_class():
    """fer's own FER class, compiled from the installed fer/fer.py with its imports supplied.

    fer/fer.py imports TensorFlow (for tf.lite.Interpreter and Keras) and pkg_resources at module
    level, so `import fer` fails here. Its code is otherwise plain OpenCV and numpy: this drops the
    module's import statements (and its logging.basicConfig) and runs the rest with tf.lite.Interpreter bound to LiteRT's
    interpreter (the same TFLite runtime) and pkg_resources' resource_filename bound to
    importlib.metadata. Every line of FER's preprocessing and inference that runs is fer's own.
    """
    path = fer_source_path()
    tree = ast.parse(path.read_text(), str(path))
    tree.body = [n for n in tree.body if not isinstance(n, (ast.Import, ast.ImportFrom, ast.Try))
                 and not _is_logging_setup(n)]
    dist = importlib.metadata.distribution("fer")
    namespace = {
        "__name__": "fer_reference", "cv2": cv2, "np": np, "logging": logging, "sys": __import__("sys"),
        "Sequence": typing.Sequence, "Tuple": typing.Tuple, "Union": typing.Union,
        "tf": types.SimpleNamespace(lite=types.SimpleNamespace(Interpreter=RecordingInterpreter)),
        "pkg_resources": types.SimpleNamespace(
            resource_filename=lambda pkg, rel: str(dist.locate_file(f"{pkg}/{rel}"))),
        "load_image": lambda img: img, "load_model": None, "requests": None,
    }
    exec(compile(tree, str(path), "exec"), namespace)
    fer_class = namespace["FER"]
    fer_class._tflite_interpreter_cache = None
    return fer_class


def _is_logging_setup(node: ast.stmt) -> bool:
    """fer's module-level logging.basicConfig(...), which would reconfigure the test process's logging."""
    return (isinstance(node, ast.Expr) and isinstance(node.value, ast.Call)
            and ast.unparse(node.value.func) == "logging.basicConfig")


def new_fer(**options):
    """A fresh fer.FER (its own interpreter, so its recordings start empty)."""
    fer_class = load_fer_class()
    return fer_class(**options)


def fer_interpreter(fer) -> RecordingInterpreter:
    """The recording interpreter inside a FER instance."""
    return fer._FER__tflite_interpreter


def astronaut_bgr() -> np.ndarray:
    """scikit-image's astronaut photo (Eileen Collins, smiling), 512x512 BGR."""
    from skimage import data
    return cv2.cvtColor(data.astronaut(), cv2.COLOR_RGB2BGR)


def camera_bgr() -> np.ndarray:
    """scikit-image's cameraman photo (a face in profile-ish view, grayscale), 512x512 BGR."""
    from skimage import data
    return cv2.cvtColor(data.camera(), cv2.COLOR_GRAY2BGR)


def scene_640x480(photo: np.ndarray, scale: float, x_px: int, y_px: int,
                  background: np.ndarray | None = None) -> np.ndarray:
    """A 640x480 frame with the photo scaled by `scale` pasted at (x_px, y_px) over a background."""
    frame = (np.full((480, 640, 3), 128, np.uint8) if background is None
             else cv2.resize(background, (640, 480), interpolation=cv2.INTER_AREA))
    small = cv2.resize(photo, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    h, w = small.shape[:2]
    x1, y1 = min(640, x_px + w), min(480, y_px + h)
    frame[y_px:y1, x_px:x1] = small[:y1 - y_px, :x1 - x_px]
    return frame


# ---- badges, encoded by libraries other than the decoder (segno for QR, libzint for Aztec/DataMatrix)

def code_modules(fmt: str, text: str) -> np.ndarray:
    """The module matrix (True = dark) of a code made by an encoder independent of zxing-cpp.

    PDF417 rows are as tall as libzint draws them (3 modules); 1D codes (Code128, Code39) are drawn
    a sixth of their width tall, as badge printers do.
    """
    if fmt == "QRCode":
        import segno
        return np.array(segno.make_qr(text, error="m").matrix, dtype=bool)
    import zint
    symbol = zint.Symbol()
    if fmt in ("PDF417", "Code128", "Code39"):
        symbol.symbology = {"PDF417": zint.Symbology.PDF417, "Code128": zint.Symbology.CODE128,
                            "Code39": zint.Symbology.CODE39}[fmt]
        symbol.encode(text)
        bits = np.unpackbits(np.array(symbol.encoded_data), axis=1, bitorder="little")
        bits = bits[:symbol.rows, :symbol.width].astype(bool)
        row_px = int(round(symbol.height / symbol.rows)) if fmt == "PDF417" else max(1, symbol.width // 6)
        return np.repeat(bits, row_px, axis=0)
    if fmt == "Aztec":
        symbol.symbology = zint.Symbology.AZTEC
    elif fmt == "DataMatrix":
        symbol.symbology = zint.Symbology.DATAMATRIX
        symbol.option_3 = 100  # DM_SQUARE: square symbols only, as badges print them
    else:
        raise ValueError(fmt)
    symbol.encode(text)
    bits = np.unpackbits(np.array(symbol.encoded_data), axis=1, bitorder="little")
    return bits[:symbol.rows, :symbol.width].astype(bool)


def render_code(modules: np.ndarray, code_px: int, quiet_modules: int | None = None) -> np.ndarray:
    """A grayscale image of the code, the code itself code_px wide, with a white quiet zone (4 modules;
    10 for a 1D code, one row tall, as its specification asks)."""
    if quiet_modules is None:
        quiet_modules = 10 if np.all(modules == modules[:1]) else 4
    n = modules.shape[1]
    module_px = code_px / n
    padded = np.pad(modules, quiet_modules)
    small = np.where(padded, 0, 255).astype(np.uint8)
    size = (int(round(padded.shape[1] * module_px)), int(round(padded.shape[0] * module_px)))
    return cv2.resize(small, size, interpolation=cv2.INTER_AREA if module_px < 1 else cv2.INTER_NEAREST)


DEGRADATIONS = ("clean", "blur", "tilt", "noise", "jpeg", "mild-all", "strong-all")
# (blur sigma px, noise sigma grey levels, JPEG quality) ranges: mild is the acceptance level.
_MILD = ((0.6, 1.2), (4, 10), (55, 86))
_STRONG = ((1.2, 1.8), (8, 14), (35, 56))


def badge_frame(fmt: str, text: str, code_px: int, degradation: str, rng: np.random.Generator,
                frame_wh: tuple[int, int] = (640, 480)) -> np.ndarray:
    """A grayscale frame holding a white badge card with the code, degraded as named.

    Mild degradations: blur is a Gaussian of sigma 0.6-1.2 px; tilt is a perspective view of the
    card turned 10-25 degrees sideways, up to 15 degrees up or down and up to 10 degrees in plane;
    noise is Gaussian with sigma 4-10 grey levels; jpeg is quality 55-85; mild-all is all four at
    once. strong-all (beyond the acceptance level): tilt, blur 1.2-1.8 px, noise 8-14, quality 35-55.
    """
    (blur_lo, blur_hi), (noise_lo, noise_hi), (q_lo, q_hi) = _STRONG if degradation == "strong-all" else _MILD
    every = degradation in ("mild-all", "strong-all")
    w_px, h_px = frame_wh
    frame = rng.integers(60, 200, size=(h_px // 8 + 1, w_px // 8 + 1), dtype=np.uint8)
    frame = cv2.resize(frame, (w_px, h_px), interpolation=cv2.INTER_LINEAR)
    code = render_code(code_modules(fmt, text), code_px)
    card = np.full((code.shape[0] + 60, code.shape[1] + 40), 250, np.uint8)
    card[40:40 + code.shape[0], 20:20 + code.shape[1]] = code
    cv2.putText(card, "SEAGR", (20, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.8, 40, 2)
    ch, cw = card.shape
    x0 = int(rng.integers(10, max(11, w_px - cw - 10)))
    y0 = int(rng.integers(10, max(11, h_px - ch - 10)))
    src = np.float32([[0, 0], [cw, 0], [cw, ch], [0, ch]])
    corners = src.copy()
    if degradation == "tilt" or every:
        corners = _tilted(corners, cw, ch, rng)
    dst = corners + np.float32([x0, y0])
    matrix = cv2.getPerspectiveTransform(src, dst)
    mask = cv2.warpPerspective(np.full_like(card, 255), matrix, (w_px, h_px), flags=cv2.INTER_LINEAR)
    warped = cv2.warpPerspective(card, matrix, (w_px, h_px), flags=cv2.INTER_LINEAR)
    alpha = mask.astype(np.float32) / 255.0
    frame = (warped * alpha + frame * (1.0 - alpha)).astype(np.uint8)
    if degradation == "blur" or every:
        sigma = float(rng.uniform(blur_lo, blur_hi))
        frame = cv2.GaussianBlur(frame, (0, 0), sigma)
    if degradation == "noise" or every:
        sigma = float(rng.uniform(noise_lo, noise_hi))
        frame = np.clip(frame + rng.normal(0, sigma, frame.shape), 0, 255).astype(np.uint8)
    if degradation == "jpeg" or every:
        quality = int(rng.integers(q_lo, q_hi))
        ok, data = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, quality])
        assert ok
        frame = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE)
    return frame


def _tilted(corners: np.ndarray, cw: int, ch: int, rng: np.random.Generator) -> np.ndarray:
    """The card's corners seen turned out of plane by 10-25 degrees and in plane by up to 10 degrees."""
    yaw = np.radians(rng.uniform(10, 25)) * rng.choice([-1, 1])
    pitch = np.radians(rng.uniform(0, 15)) * rng.choice([-1, 1])
    roll = np.radians(rng.uniform(-10, 10))
    focal_px = 2.0 * max(cw, ch)
    pts3 = np.c_[corners - [cw / 2, ch / 2], np.zeros(4)]
    ry = np.array([[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]])
    rx = np.array([[1, 0, 0], [0, np.cos(pitch), -np.sin(pitch)], [0, np.sin(pitch), np.cos(pitch)]])
    rz = np.array([[np.cos(roll), -np.sin(roll), 0], [np.sin(roll), np.cos(roll), 0], [0, 0, 1]])
    p = pts3 @ (rz @ rx @ ry).T
    z = p[:, 2] + focal_px
    projected = p[:, :2] * (focal_px / z)[:, None] + [cw / 2, ch / 2]
    return projected.astype(np.float32)


def badge_text(fmt: str, i: int) -> str:
    """A varied payload: plain ids, URLs and vCards, as badges carry them (1D codes: plain ids only)."""
    if fmt in ("Code128", "Code39"):
        return f"SEAGR-{i:06d}"
    kind = i % 3
    if kind == 0:
        return f"SEAGR-{i:06d}"
    if kind == 1:
        return f"https://conf.example.org/attendee?badge={i:06d}&ev=seagr"
    return f"BEGIN:VCARD\nVERSION:3.0\nFN:Attendee {i}\nUID:A{i:06d}\nEND:VCARD"


# ---- expressions: the packaged photos with their faces locally warped (no labelled data set ships here)

# Landmarks in the 512x512 photos, placed by hand: mouth corners, mouth centre, brows (x, y) px.
_LANDMARKS = {
    "astronaut": {"mouth_l": (203, 138), "mouth_r": (248, 137), "mouth_c": (225, 145), "lip_low": (225, 152),
                  "brow_l": (200, 93), "brow_r": (246, 93), "face_h": 95},
    "camera": {"mouth_l": (227, 182), "mouth_r": (245, 180), "mouth_c": (236, 183), "lip_low": (236, 188),
               "brow_l": (215, 140), "brow_r": (242, 140), "face_h": 80},
}
# Each expression: (landmark, dx, dy) shifts in units of the face height, applied as smooth local warps.
EXPRESSIONS = {
    "as photographed": [],
    "frown": [("mouth_l", 0.0, 0.09), ("mouth_r", 0.0, 0.09), ("mouth_c", 0.0, -0.03)],
    "mouth open": [("lip_low", 0.0, 0.12), ("mouth_l", 0.03, 0.02), ("mouth_r", -0.03, 0.02)],
    "brows raised": [("brow_l", 0.0, -0.08), ("brow_r", 0.0, -0.08)],
    "brows knitted": [("brow_l", 0.05, 0.06), ("brow_r", -0.05, 0.06)],
    "surprised": [("brow_l", 0.0, -0.08), ("brow_r", 0.0, -0.08), ("lip_low", 0.0, 0.14),
                  ("mouth_l", 0.04, 0.02), ("mouth_r", -0.04, 0.02)],
    "sad": [("mouth_l", 0.0, 0.09), ("mouth_r", 0.0, 0.09), ("brow_l", 0.03, -0.04), ("brow_r", -0.03, -0.04)],
    "angry": [("brow_l", 0.05, 0.07), ("brow_r", -0.05, 0.07), ("mouth_l", 0.03, 0.05), ("mouth_r", -0.03, 0.05)],
}


def local_warp(img: np.ndarray, shifts: list[tuple[tuple[float, float], float, float]], radius_px: float) -> np.ndarray:
    """The image with each point (x, y) moved by (dx, dy) px, the motion fading as a Gaussian of radius_px."""
    h, w = img.shape[:2]
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    map_x, map_y = xs.copy(), ys.copy()
    for (px, py), dx, dy in shifts:
        weight = np.exp(-((xs - px) ** 2 + (ys - py) ** 2) / (2.0 * radius_px ** 2))
        map_x -= dx * weight  # backward mapping: the pixel at p + d comes from p
        map_y -= dy * weight
    return cv2.remap(img, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


def expression_photo(photo: str, expression: str) -> np.ndarray:
    """A packaged photo (astronaut or camera) with its face warped into the named expression."""
    img = astronaut_bgr() if photo == "astronaut" else camera_bgr()
    marks = _LANDMARKS[photo]
    face_h = marks["face_h"]
    shifts = [(marks[name], dx * face_h, dy * face_h) for name, dx, dy in EXPRESSIONS[expression]]
    return local_warp(img, shifts, 0.09 * face_h) if shifts else img


def expression_frames(seed: int = 7) -> list[tuple[str, np.ndarray]]:
    """640x480 frames of both photos in every expression at several sizes and places over real
    backgrounds, some mirrored, darker or brighter: (description, frame)."""
    from skimage import data
    rng = np.random.default_rng(seed)
    backgrounds = [None, cv2.cvtColor(data.coffee(), cv2.COLOR_RGB2BGR), cv2.cvtColor(data.chelsea(), cv2.COLOR_RGB2BGR)]
    out = []
    for photo in ("astronaut", "camera"):
        for expression in EXPRESSIONS:
            img = expression_photo(photo, expression)
            for k in range(3):
                variant = img[:, ::-1].copy() if k == 1 else img
                gamma = (1.0, 1.0, 0.7)[k] if photo == "astronaut" else (1.0, 1.0, 1.3)[k]
                if gamma != 1.0:
                    variant = np.clip(255.0 * (variant / 255.0) ** gamma, 0, 255).astype(np.uint8)
                scale = float(rng.uniform(0.6, 1.1))
                x = int(rng.integers(0, max(1, 640 - int(512 * scale) // 2)))
                y = int(rng.integers(0, 60))
                frame = scene_640x480(variant, scale, x, y, backgrounds[k])
                out.append((f"{photo} {expression} {('plain', 'mirrored', f'gamma {gamma}')[k]} "
                            f"x{scale:.2f} at {x},{y}", frame))
    return out
