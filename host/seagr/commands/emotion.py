"""Faces and their emotions in image files: one JSON object per image on stdout."""
from __future__ import annotations

import argparse
import json
import sys

HELP = "detect faces and estimate their emotion in images (one JSON line per image)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """IMAGE..., the detector and the confidence threshold."""
    parser.add_argument("images", nargs="+", metavar="IMAGE", help="image files to analyse")
    parser.add_argument("--detector", choices=("blazeface", "haar"), default="blazeface",
                        help="face detector (default: blazeface, MediaPipe's model on LiteRT; "
                             "haar: OpenCV's cascade, the paper's)")
    parser.add_argument("--model", choices=("full", "short", "auto"), default="full",
                        help="BlazeFace model: full (faces down to about 40 px, default), short "
                             "(faster, faces above about 80 px), auto (short, then full)")
    parser.add_argument("--threshold", type=float, default=None, metavar="P",
                        help="least probability the winning coarse category needs, else unknown "
                             "(default 0.5)")


def run(args: argparse.Namespace) -> int:
    """Analyse each image; unreadable ones are reported on stderr and make the exit status 1."""
    from ..cli import CliError
    from ..perception import DEFAULT_THRESHOLD, EmotionModel, FaceDetector, analyze_frame
    from ..perception.sources import read_images

    threshold = DEFAULT_THRESHOLD if args.threshold is None else args.threshold
    if not 0.0 <= threshold <= 1.0:
        raise CliError(f"--threshold must be between 0 and 1, got {threshold}")
    if args.detector == "haar" and args.model != "full":
        raise CliError("--model applies to --detector blazeface only")
    detector = FaceDetector(args.detector, **({"model": args.model} if args.detector == "blazeface" else {}))
    model = EmotionModel()
    unreadable = []
    for path, frame in read_images(args.images, unreadable.append):
        # The operator asked for this analysis of these files: that is the consent here.
        result = analyze_frame(frame, detector, model, consent=True, threshold=threshold)
        result.pop("consent")
        print(json.dumps({"file": path, "detector": args.detector, **result}), flush=True)
    for exc in unreadable:
        print(f"seagr-host emotion: {exc}", file=sys.stderr)
    return 1 if unreadable else 0
