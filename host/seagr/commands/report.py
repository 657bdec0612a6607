"""Summarise an interaction log read line by line (bad lines skipped and counted): a table, visitors per hour, the visits with clock times, and a PNG timeline (hourly overview, or --from/--to detail)."""
from __future__ import annotations

import argparse
from pathlib import Path

HELP = "summary table and PNG timeline of an interaction log"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of report."""
    parser.add_argument("log", help="an interaction log (JSON lines) written by run or demo")
    parser.add_argument("--png", help="where to write the timeline (default: the log's name with .png)")
    parser.add_argument("--no-png", action="store_true", help="do not draw the timeline")
    parser.add_argument("--json", action="store_true", help="print one JSON document (summary, visits, bad lines) instead of tables")
    parser.add_argument("--from", dest="time_from", metavar="HH:MM",
                        help="only the records from this clock time (to --to, or to the end of the log), drawn in detail")
    parser.add_argument("--to", dest="time_to", metavar="HH:MM",
                        help="only the records before this clock time (from --from, or from the start of the log)")


def run(args: argparse.Namespace) -> int:
    """Print the summary and write the PNG."""
    import json

    from ..errors import CliError
    from ..records.log import LogError, LogReader
    from ..records.report import (
        DETAIL_MAX_S,
        in_window,
        parse_hhmm,
        summarize,
        table,
        timeline_png,
        visit_rows,
        visits_table,
        window_records,
    )
    from ..records.summary import SummaryFold, clock_of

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
    seen = 0
    try:
        for rec in reader:
            seen += 1
            if window is None or in_window(clock_of(rec), window):
                fold.add(rec)
    except LogError as exc:
        raise CliError(str(exc)) from None
    if seen == 0:
        why = f" ({reader.bad} bad line(s), e.g. {reader.problems[0]})" if reader.bad else ""
        raise CliError(f"{args.log}: no log records{why}")
    if window is not None and fold.records == 0:
        raise CliError(f"{args.log}: no records {_window_text(window)} (the log holds {_log_span(args.log)})")
    summary = summarize(fold)
    png = None
    if not args.no_png:
        png = Path(args.png) if args.png else Path(args.log).with_suffix(".png")
        detail = window_records(args.log, window) if window is not None else None
        if detail is None and summary["span_s"] <= DETAIL_MAX_S:
            detail = list(LogReader(args.log))  # a short log: its timeline in detail, not an hourly bar chart
        try:
            timeline_png(fold, png, title=f"SEAGR: {Path(args.log).name}"
                         + (f" {_window_text(window)}" if window else ""), detail=detail or None)
        except OSError as exc:
            raise CliError(f"--png {png}: cannot write: {exc.strerror}") from None
    if args.json:
        doc = {"log": str(args.log), "summary": summary, "bad_lines": reader.bad, "bad_line_examples": reader.problems,
               "visits": [vars(v) for v in visit_rows(fold) if in_window(v.clock, window)], "timeline": str(png) if png else None,
               "window": list(window) if window else None}
        print(json.dumps(doc, indent=2))
        return 0
    if window is not None:
        print(f"report: the records {_window_text(window)}")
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


def _window_text(window: tuple[str, str]) -> str:
    """The window in words (--from alone runs to the end of the log, --to alone from its start)."""
    start = "from the start of the log" if window[0] == "00:00" else f"from {window[0]}"
    end = "to the end of the log" if window[1] == "24:00" else f"to {window[1]}"
    return f"{start} {end}"


def _log_span(path: str) -> str:
    """The clock times a log covers, as 'HH:MM:SS to HH:MM:SS' (for a window that holds nothing)."""
    from ..records.log import LogReader
    from ..records.summary import clock_of
    first = last = None
    for rec in LogReader(path):
        c = clock_of(rec)
        if c is not None:
            first = first or c
            last = c
    return f"records from {first} to {last}" if first else "no records with a clock time"
