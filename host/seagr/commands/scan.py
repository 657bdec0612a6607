"""Read the badges (QR, Aztec, DataMatrix) in image files: one JSON object per image on stdout."""
from __future__ import annotations

import argparse
import json
import re
import sys

HELP = "read the badge codes in images (one JSON line per image)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """IMAGE... and the badge id pattern."""
    parser.add_argument("images", nargs="+", metavar="IMAGE", help="image files to scan")
    parser.add_argument("--pattern", metavar="REGEX",
                        help="regular expression for the badge id in a payload (group 'id', else "
                             "group 1, else the whole match); default: plain ids, URLs and vCards")
    parser.add_argument("--no-retries", action="store_true",
                        help="one pass over each whole image (no upscaled retries for small codes)")


def run(args: argparse.Namespace) -> int:
    """Scan each image; unreadable ones are reported on stderr and make the exit status 1."""
    from ..cli import CliError
    from ..perception import BadgeReader
    from ..perception.sources import read_images

    try:
        reader = BadgeReader(pattern=args.pattern, retries=not args.no_retries)
    except re.error as exc:
        raise CliError(f"--pattern is not a valid regular expression: {exc}") from exc
    unreadable = []
    for path, frame in read_images(args.images, unreadable.append):
        badges = [b.as_dict() for b in reader.read(frame)]
        print(json.dumps({"file": path, "badges": badges}, ensure_ascii=False), flush=True)
    for exc in unreadable:
        print(f"seagr-host scan: {exc}", file=sys.stderr)
    return 1 if unreadable else 0
