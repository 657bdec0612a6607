#!/usr/bin/env python3
"""Write README.md's table of host settings from the one table in host/seagr/session/settings.py."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "host"))

from seagr.session.settings import markdown_table  # noqa: E402

README = ROOT / "README.md"
MD_BEGIN = "<!-- BEGIN GENERATED: tools/gen_settings.py -->"
MD_END = "<!-- END GENERATED: tools/gen_settings.py -->"


def render(readme: str) -> str:
    """The README with its generated section written anew; ValueError when the markers are missing."""
    begin = readme.find(MD_BEGIN)
    end = readme.find(MD_END, begin)
    if begin < 0 or end < 0:
        raise ValueError(f"{README}: the markers {MD_BEGIN} ... {MD_END} are missing")
    return readme[:begin] + "\n".join([MD_BEGIN, "", markdown_table(), "", MD_END]) + readme[end + len(MD_END):]


def main(argv: list[str] | None = None) -> int:
    """Write the table, or with --check report a stale README and exit 1."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--check", action="store_true", help="fail when README.md's table is stale")
    args = parser.parse_args(argv)
    try:
        old = README.read_text(encoding="utf-8")
        new = render(old)
    except (OSError, ValueError) as exc:
        print(f"gen_settings: {exc}", file=sys.stderr)
        return 2
    if new == old:
        return 0
    if args.check:
        print(f"gen_settings: stale: {README.relative_to(ROOT)} (run make generate)", file=sys.stderr)
        return 1
    README.write_text(new, encoding="utf-8")
    print(f"gen_settings: wrote {README.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
