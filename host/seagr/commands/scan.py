"""Read the badges (QR, Aztec, DataMatrix, PDF417; Code 128/39 on request) in image files or a live camera; calibrate the camera's field of view."""
from __future__ import annotations

import argparse
import json
import re
import sys

from ..session.settings import by_name

FOV = by_name("camera_fov_deg")  # what --calibrate-fov measures, for run's option
HELP = "read the badge codes in images or a live camera (JSON lines); --calibrate-fov DIST_M"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """IMAGE..., or --camera; the badge id pattern and formats; the field-of-view calibration."""
    parser.add_argument("images", nargs="*", metavar="IMAGE", help="image files to scan")
    parser.add_argument("--camera", metavar="N",
                        help="a live camera index (or a video file to rehearse with): print what it reads once a second")
    parser.add_argument("--seconds", type=float, metavar="S",
                        help="with --camera: stop after S seconds (default: until Ctrl-C; 3 with --calibrate-fov)")
    parser.add_argument("--pattern", metavar="REGEX",
                        help="regular expression for the badge id in a payload (group 'id', else "
                             "group 1, else the whole match); default: plain ids, URLs and vCards")
    parser.add_argument("--badge-formats", metavar="LIST",
                        help="comma-separated symbologies (default QRCode,MicroQRCode,Aztec,DataMatrix,PDF417; "
                             "Code128 and Code39 on request)")
    parser.add_argument("--no-retries", action="store_true",
                        help="one pass over each whole image (no upscaled retries for small codes)")
    parser.add_argument("--calibrate-fov", type=float, metavar="DIST_M",
                        help="someone faces the camera DIST_M metres away (as the sonar measures): print the "
                             f"camera's field of view that fits their face size (for run {FOV.spec.option})")


def run(args: argparse.Namespace) -> int:
    """Scan each image or the live camera; unreadable images are reported on stderr and make the exit status 1."""
    from ..errors import CliError
    from ..perception import DEFAULT_FORMATS, BadgeReader, parse_formats
    from ..perception.badges import too_fine_codes
    from ..perception.sources import read_images, source_problem

    if (problem := source_problem(args.images, args.camera, args.seconds)) is not None:
        raise CliError(problem)
    if args.calibrate_fov is not None and not 0.2 <= args.calibrate_fov <= 10.0:
        raise CliError(f"--calibrate-fov must be a distance between 0.2 and 10 m, got {args.calibrate_fov}")
    try:
        formats = parse_formats(args.badge_formats) if args.badge_formats else DEFAULT_FORMATS
    except ValueError as exc:
        raise CliError(f"--badge-formats: {exc}") from None
    try:
        reader = BadgeReader(pattern=args.pattern, formats=formats, retries=not args.no_retries)
    except re.error as exc:
        raise CliError(f"--pattern is not a valid regular expression: {exc}") from exc
    if args.calibrate_fov is not None:
        return _calibrate(args, CliError)
    if args.camera is not None:
        return _live(args, reader, CliError, too_fine_codes)
    unreadable = []
    for path, image in read_images(args.images, unreadable.append):
        read = reader.read(image)
        fine = too_fine_codes(image, read)  # a code too fine for the image: said, with its module size
        line = {"file": path, "badges": [b.as_dict() for b in read]}
        print(json.dumps(line | ({"too_fine": [f.as_dict() for f in fine]} if fine else {}), ensure_ascii=False),
              flush=True)
        for f in fine:
            print(f"seagr-host scan: {path}: {f.message()}", file=sys.stderr)
    for exc in unreadable:
        print(f"seagr-host scan: {exc}", file=sys.stderr)
    return 1 if unreadable else 0


def _images(args: argparse.Namespace, CliError, seconds: float | None):
    """(elapsed s, image) from the images or the camera, for `seconds` (camera) or once each (images)."""
    from ..perception import SourceError, open_source
    from ..perception.sources import CameraSource, read_images, timed_images

    if args.camera is None:
        unreadable: list = []
        for i, (_, image) in enumerate(read_images(args.images, unreadable.append)):
            yield float(i), image
        for exc in unreadable:
            print(f"seagr-host scan: {exc}", file=sys.stderr)
        return
    try:
        source = open_source(args.camera)
    except SourceError as exc:
        raise CliError(f"--camera {args.camera}: {exc}") from None
    with source:
        yield from timed_images(source, seconds, pace_fps=0.0 if isinstance(source, CameraSource) else 15.0)


def _live(args: argparse.Namespace, reader, CliError, too_fine_codes) -> int:
    """Once a second: the badges read in the last second's images, each with its width in pixels, and the codes
    too fine to read at that distance (the last image's, with their module size)."""
    seen: dict[tuple[str, str], dict] = {}
    fine: list = []
    images, next_report = 0, 1.0
    for t_s, image in _images(args, CliError, args.seconds):
        images += 1
        read = reader.read(image)
        for b in read:
            seen[(b.format, b.text)] = {"format": b.format, "badge_id": b.badge_id, "width_px": b.box.w,
                                        "box": b.as_dict()["box"]}
        fine = too_fine_codes(image, read) or fine
        if t_s >= next_report:
            line = {"t_s": round(t_s, 1), "images": images, "badges": list(seen.values())}
            if fine:
                line["too_fine"] = [f.as_dict() | {"why": f.message()} for f in fine]
            print(json.dumps(line, ensure_ascii=False), flush=True)
            seen.clear()
            fine = []
            images, next_report = 0, next_report + 1.0
    return 0


def _calibrate(args: argparse.Namespace, CliError) -> int:
    """The median height of the visitor's face over the images at the given distance -> the field of view."""
    import statistics

    from ..perception import FaceDetector, fov_from_face, pick_visitor

    detector = FaceDetector("blazeface", model="far", num_threads=1)
    heights, width_px = [], 0
    for _, image in _images(args, CliError, args.seconds or 3.0):
        box = pick_visitor(detector.detect(image), image.shape)
        if box is not None:
            heights.append(box.h)
            width_px = image.shape[1]
    if not heights:
        raise CliError("--calibrate-fov: no face found; stand facing the camera at the given distance")
    face_px = statistics.median(heights)
    fov = fov_from_face(face_px, args.calibrate_fov, width_px)
    print(json.dumps({"calibration": {"distance_m": args.calibrate_fov, "face_px": face_px, "images_with_face": len(heights),
                                      "image_width_px": width_px, "fov_deg": round(fov, 1)}}), flush=True)
    advice = (f"use run {FOV.spec.option} {fov:.1f}" if FOV.problem(round(fov, 1)) is None else
              f"outside the {FOV.range_text()} run {FOV.spec.option} takes: check the distance and that one face is in view")
    print(f"seagr-host scan: camera field of view {fov:.1f} degrees (face {face_px:.0f} px at {args.calibrate_fov:g} m); "
          f"{advice}", file=sys.stderr)
    return 0
