"""Summarise an interaction log as a table and draw its timeline (distance, gate state, gestures, emotion) as a PNG."""
from __future__ import annotations

import argparse
from pathlib import Path

HELP = "summary table and PNG timeline of an interaction log"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of report."""
    parser.add_argument("log", help="an interaction log (JSON lines) written by run or demo")
    parser.add_argument("--png", help="where to write the timeline (default: the log's name with .png)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON instead of a table")


def run(args: argparse.Namespace) -> int:
    """Print the summary and write the PNG."""
    import json

    from ..cli import CliError
    from ..interaction_log import LogError, read_log
    from ..report import summarize, table, timeline_png, visits_table

    try:
        records = read_log(args.log)
    except LogError as exc:
        raise CliError(str(exc)) from None
    if not records:
        raise CliError(f"{args.log}: the log is empty")
    summary = summarize(records)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(table(summary))
        print()
        print(visits_table(records))
    png = Path(args.png) if args.png else Path(args.log).with_suffix(".png")
    timeline_png(records, png, title=f"SEAGR: {Path(args.log).name}")
    print(f"timeline: {png}")
    return 0
