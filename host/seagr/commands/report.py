"""Summarise an interaction log read line by line (bad lines skipped and counted): a table, visitors per hour, the visits with clock times, and a PNG timeline (hourly overview, or --from/--to detail)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

HELP = "summary table and PNG timeline of an interaction log"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of report."""
    parser.add_argument("log", help="an interaction log (JSON lines) written by run or demo")
    parser.add_argument("--png", help="where to write the timeline (default: the log's name with .png)")
    parser.add_argument("--no-png", action="store_true", help="do not draw the timeline")
    parser.add_argument("--json", action="store_true", help="print one JSON document (summary, visits, bad lines) instead of tables")
    parser.add_argument("--from", dest="time_from", metavar="HH:MM", help="detail from this clock time (with --to)")
    parser.add_argument("--to", dest="time_to", metavar="HH:MM", help="detail until this clock time (with --from)")


def run(args: argparse.Namespace) -> int:
    """Print the summary and write the PNG."""
    import json

    from ..errors import CliError
    from ..records.log import LogError, LogReader
    from ..records.report import (
        in_window,
        parse_hhmm,
        summarize,
        table,
        timeline_png,
        visit_rows,
        visits_table,
        window_records,
    )
    from ..records.summary import SummaryFold

    window = None
    if args.time_from is not None or args.time_to is not None:
        try:
            window = (parse_hhmm(args.time_from or "00:00", "--from"), parse_hhmm(args.time_to or "24:00", "--to"))
        except ValueError as exc:
            raise CliError(str(exc)) from None
        if window[0] >= window[1]:
            raise CliError(f"--from {window[0]} must be before --to {window[1]}")
    from ..paths import special_file
    if (special := special_file(args.log)) is not None:
        raise CliError(special)
    reader = LogReader(args.log)
    fold = SummaryFold()
    try:
        for rec in reader:
            fold.add(rec)
    except LogError as exc:
        raise CliError(str(exc)) from None
    if fold.records == 0:
        why = f" ({reader.bad} bad line(s), e.g. {reader.problems[0]})" if reader.bad else ""
        raise CliError(f"{args.log}: no log records{why}")
    summary = summarize(fold)
    png = None
    if not args.no_png:
        png = Path(args.png) if args.png else Path(args.log).with_suffix(".png")
        detail = window_records(args.log, window) if window is not None else None
        if window is not None and not detail:
            print(f"report: no records between {window[0]} and {window[1]}; drawing the hourly overview", file=sys.stderr)
        try:
            timeline_png(fold, png, title=f"SEAGR: {Path(args.log).name}"
                         + (f" {window[0]}-{window[1]}" if detail else ""), detail=detail or None)
        except OSError as exc:
            raise CliError(f"--png {png}: cannot write: {exc.strerror}") from None
    if args.json:
        doc = {"log": str(args.log), "summary": summary, "bad_lines": reader.bad, "bad_line_examples": reader.problems,
               "visits": [vars(v) for v in visit_rows(fold) if in_window(v.clock, window)], "timeline": str(png) if png else None,
               "window": list(window) if window else None}
        print(json.dumps(doc, indent=2))
        return 0
    note = reader.summary_line()
    if note:
        print(note)
        for p in reader.problems:
            print(f"  {p}")
        print()
    print(table(summary))
    print()
    print(visits_table(fold, window))
    if png is not None:
        print(f"timeline: {png}")
    return 0
