"""Faces and their emotions in image files (one JSON object per image) or a live camera (one a second)."""
from __future__ import annotations

import argparse
import json
import sys

HELP = "detect faces and estimate their emotion in images or a live camera (JSON lines)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """IMAGE..., the camera, the detector and its model (its host settings come from seagr.session.settings)."""
    parser.add_argument("images", nargs="*", metavar="IMAGE", help="image files to analyse")
    parser.add_argument("--camera", metavar="N",
                        help="a live camera index (or a video file to rehearse with): print the faces once a second")
    parser.add_argument("--seconds", type=float, metavar="S", help="with --camera: stop after S seconds (default: until Ctrl-C)")
    parser.add_argument("--detector", choices=("blazeface", "haar"), default="blazeface",
                        help="face detector (default: blazeface, MediaPipe's model on LiteRT; "
                             "haar: OpenCV's cascade, the paper's)")
    parser.add_argument("--model", choices=("full", "short", "auto", "far"), default="full",
                        help="BlazeFace model: full (faces down to about 40 px, default), short "
                             "(faster, faces above about 80 px), auto (short, then full), far (full over "
                             "the whole image and a centred crop: faces down to about 18 px)")


def run(args: argparse.Namespace) -> int:
    """Analyse each image; unreadable ones are reported on stderr and make the exit status 1."""
    from ..errors import CliError
    from ..perception import EmotionModel, FaceDetector, analyze_image
    from ..perception.sources import read_images, source_problem
    from ..session.settings import Settings

    settings = Settings.from_args(args)  # checked by seagr.cli
    if (problem := source_problem(args.images, args.camera, args.seconds)) is not None:
        raise CliError(problem)
    threshold = settings.emotion_threshold
    if args.detector == "haar" and args.model != "full":
        raise CliError("--model applies to --detector blazeface only")
    detector = FaceDetector(args.detector, **({"model": args.model} if args.detector == "blazeface" else {}))
    model = EmotionModel()
    if args.camera is not None:
        return _live(args, detector, model, threshold, CliError)
    unreadable = []
    for path, image in read_images(args.images, unreadable.append):
        # The operator asked for this analysis of these files: that is the consent here.
        result = analyze_image(image, detector, model, consent=True, threshold=threshold)
        result.pop("consent")
        print(json.dumps({"file": path, "detector": args.detector, **result}), flush=True)
    for exc in unreadable:
        print(f"seagr-host emotion: {exc}", file=sys.stderr)
    return 1 if unreadable else 0


def _live(args: argparse.Namespace, detector, model, threshold: float, CliError) -> int:
    """Once a second: the faces of the latest image, each with its size, distance estimate and emotion."""
    from ..perception import SourceError, analyze_image, expected_face_px, open_source
    from ..perception.sources import CameraSource, timed_images

    try:
        source = open_source(args.camera)
    except SourceError as exc:
        raise CliError(f"--camera {args.camera}: {exc}") from None
    images, next_report = 0, 1.0
    with source:
        for t_s, image in timed_images(source, args.seconds, pace_fps=0.0 if isinstance(source, CameraSource) else 15.0):
            images += 1
            if t_s < next_report:
                continue
            # The operator looking at the camera's framing before a day starts: consent is theirs.
            result = analyze_image(image, detector, model, consent=True, threshold=threshold)
            result.pop("consent")
            per_metre = expected_face_px(1.0, image.shape[1])
            for face in result["faces"]:
                face["distance_m_at_60deg"] = round(per_metre / max(face["box"]["h"], 1), 2)
            print(json.dumps({"t_s": round(t_s, 1), "images": images, **result}), flush=True)
            images, next_report = 0, next_report + 1.0
    return 0
