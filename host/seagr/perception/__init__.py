"""The host's eyes: image sources, faces, emotion (fer's model on LiteRT) and badges.

Public API (what the orchestrator calls):

    open_source(spec, at_end="end") -> ImageSource
        spec: a camera index (int or digits), a video file, an image file or a folder of images;
        at_end: what a file does when its images run out: "end", "hold" its last image or "loop".
        Iterate it for BGR uint8 images; close() it (or use it as a context manager). A camera,
        file or folder that cannot be opened raises SourceError with the reason. A camera that
        stops delivering later is reopened with backoff (sources.ReopeningSource).
    read_image(path) -> BGR image (SourceError naming the file when it cannot be read)
    sources.read_images(paths, on_error) -> (path, image) for each readable file

    FaceDetector(kind="blazeface" | "haar", **options) -> detector with .detect(bgr) -> list[Box]
        blazeface: MediaPipe BlazeFace on LiteRT (model="full": faces down to about 40 px in a
        640x480 image; "short": faster, faces above about 80 px; "auto": short, then full when
        short finds nobody; "track": a FaceTracker for a video stream, which searches the whole
        image, then only a crop around the visitor with the short model, and the whole image
        again when it loses the face or every redetect_every=15 images; .reset() for a new
        visitor), options min_score=0.5, num_threads=2. haar: OpenCV's frontal-face cascade, options
        scale_factor=1.1, min_neighbors=5, min_size_px=50 (fer's own settings).
        model="far": BlazeFaceFar, full over the whole image and a centred crop (every_far=n: the
        crop every n-th image): faces down to about 18 px.
    Box(x, y, w, h, score): pixels in the image; .area_px, .centre, .as_dict()
    pick_visitor(boxes, image_shape) -> Box | None: the largest, most central face
    pick_by_distance(boxes, image_shape, distance_mm, fov_deg=DEFAULT_FOV_DEG) -> Box | None: the face whose
        size fits the sonar's distance, ties broken by centrality; None when none fits (2x off)
    expected_face_px(distance_m, image_width_px, fov_deg), fov_from_face(face_px, distance_m,
        image_width_px): the pinhole model behind it, and its calibration
    fer_framing(box) -> Box: a BlazeFace box framed as fer's Haar boxes (1.13x, 8 % higher)

    EMOTIONS = ("angry", "disgust", "fear", "happy", "sad", "surprise", "neutral")
    EmotionModel(num_threads=1) with .predict(bgr, box) -> numpy array of 7 probabilities
        (EMOTIONS order), or None where fer itself would skip the box (an empty crop). The input
        is prepared exactly as fer 25.10.3 prepares it (see emotion.fer_crop).
    coarse(probs, threshold=DEFAULT_THRESHOLD) -> "relaxed" | "neutral" | "stressed" | "unknown"
        relaxed = happy; neutral = neutral + surprise; stressed = angry + disgust + fear + sad. The
        category with the most probability wins if it gathers at least threshold, else
        unknown; probs None (no face, no consent) is unknown.
    EmotionSmoother(window=8, threshold=DEFAULT_THRESHOLD): .add(probs), .probs (mean of the last
        window images, or None), .count, .category(threshold=None), .reset()

    analyze_image(bgr, detector, model, consent, threshold=DEFAULT_THRESHOLD) -> dict
        {"consent", "faces": [{"box", "probs", "category"}], "visitor", "category"}; with consent
        False nothing runs (no detection, no model) and the category is unknown.

    BadgeReader(pattern=None, formats=DEFAULT_FORMATS (QRCode, MicroQRCode, Aztec, DataMatrix,
                PDF417; also Code128, Code39), retries=True, retry_budget_ms=None)
        .read(bgr) -> list[Badge]; Badge(text, format, badge_id, box), .as_dict(). pattern: a
        regular expression for the badge id in the payload (group "id", else group 1, else the
        match); without it badge_id_from's rules (plain ids, URLs, vCards). When the whole-image
        pass reads nothing, retries (wide codes' regions rectified and deconvolved, code-like
        regions at several scales, sharpened, upscaled, tiles) run until one reads a code or
        retry_budget_ms has passed; an image with no code at all costs the most (make bench
        reports how much), so a loop may want a budget.
    BadgeVote(window=15): .add(list[Badge]) once per image, .votes, .winner(min_votes=2) -> id or
        None (also None on a tie), .reset()
    body_region(face_box) -> Box, on_body(badge_box, face_box) -> bool: where a person's badge can
        be (docs/PERCEPTION.md); parse_formats("QRCode,PDF417") -> tuple of format names

    VisitorTracker(consent=badge_id -> bool, detector=None, reader=None, model=None, face_probs=None,
                   fov_deg=DEFAULT_FOV_DEG, retry_budget_ms=4.0, ...): .update(image) on every image; faces
        tracked, badges voted per face on the body they lie on, consent asked per badge, emotion
        smoothed only for consenting tracks; .visitor(distance_mm) -> VisitorState (box, badge_id,
        votes, consent, emotion, emotion_images, probs, age_s, off_body, others, fresh, why_not:
        badge id -> why it is not the visitor's); .sheds(work) -> bool: work of SHED_ORDER
        ("preview", "far_faces", "emotion_refresh") shed because the machine is busy
    badges.too_fine_codes(image, read) -> [FineCode(box, width_px, px_per_module)]: unread
        barcode-like regions whose module (measured from PDF417's start bar) is under 1.5 px
    track_detector(num_threads=TRACK_THREADS): the tracker's searcher (BlazeFaceFar, alternating)
    VisitorTracker.keypoints_since(track_id, since_s) -> [(t_s, keypoints)]: BlazeFace's six keypoints of a tracked
        face (faces.KEYPOINTS: eyes, nose tip, mouth, ears; Box.keypoints) on each image, the last 150 kept
    replies.BowWatcher(window_start_s): .add(t_s, keypoints), .result() -> ("bow", confidence) or None: a bow from
        the head pitch's rise over a baseline taken before the reply window (docs/PERCEPTION.md, "Gesture replies")

Nothing here writes images to disk.
"""
from __future__ import annotations

from .badges import (
    BADGE_FORMATS,
    DEFAULT_FORMATS,
    Badge,
    BadgeReader,
    BadgeVote,
    badge_id_from,
    body_region,
    on_body,
    parse_formats,
)
from .emotion import CATEGORIES, DEFAULT_THRESHOLD, EMOTIONS, EmotionModel, EmotionSmoother, category_masses, coarse
from .faces import (
    DEFAULT_FOV_DEG,
    DETECTORS,
    BlazeFace,
    BlazeFaceAuto,
    BlazeFaceFar,
    Box,
    FaceDetector,
    FaceTracker,
    HaarFaces,
    expected_face_px,
    fer_framing,
    fov_from_face,
    pick_by_distance,
    pick_visitor,
)
from .pipeline import analyze_image
from .sources import ImageSource, SourceError, open_source, read_image
from .tracker import TRACK_THREADS, Track, VisitorState, VisitorTracker, track_detector

__all__ = [
    "BADGE_FORMATS", "DEFAULT_FORMATS", "Badge", "BadgeReader", "BadgeVote", "badge_id_from", "body_region",
    "on_body", "parse_formats",
    "CATEGORIES", "DEFAULT_THRESHOLD", "EMOTIONS", "EmotionModel", "EmotionSmoother",
    "category_masses", "coarse",
    "DEFAULT_FOV_DEG", "DETECTORS", "BlazeFace", "BlazeFaceAuto", "BlazeFaceFar", "Box", "FaceTracker", "FaceDetector",
    "HaarFaces", "expected_face_px", "fer_framing", "fov_from_face", "pick_by_distance", "pick_visitor",
    "analyze_image",
    "ImageSource", "SourceError", "open_source", "read_image",
    "TRACK_THREADS", "Track", "VisitorState", "VisitorTracker", "track_detector",
]
