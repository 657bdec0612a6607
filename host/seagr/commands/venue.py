"""Watch a venue of greeters: every robot's state, greetings per hour, faults and last seen, from the broker (protocol/VENUE.md)."""
from __future__ import annotations

import argparse

HELP = "watch every robot of a venue on its MQTT broker (state, greetings per hour, faults, last seen)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of venue."""
    from ..venue.options import add_mqtt_arguments
    add_mqtt_arguments(parser)
    parser.add_argument("--every", type=float, default=2.0, metavar="S", help="redraw every S seconds (default 2)")
    parser.add_argument("--once", action="store_true", help="print the view once (after the retained statuses) and exit")
    parser.add_argument("--json", action="store_true", help="print the view as one JSON object a line")


def run(args: argparse.Namespace) -> int:
    """Connect, then print the view until Ctrl-C (or once)."""
    import json
    import sys
    import time

    from ..errors import CliError
    from ..venue.consumers import VenueWatcher, venue_view
    from ..venue.options import VenueError, config_from_args
    from ..venue.view import render_view
    if not 0.2 <= args.every <= 3600:
        raise CliError(f"--every {args.every}: must be between 0.2 and 3600 seconds")
    try:
        cfg = config_from_args(args)
        if cfg is None:
            raise VenueError("--mqtt is required (the venue's broker)")
        watcher = VenueWatcher(cfg)
    except VenueError as exc:
        raise CliError(str(exc)) from None
    redraw = sys.stdout.isatty() and not args.once and not args.json
    try:
        time.sleep(0.5)  # the retained statuses arrive
        while True:
            view = venue_view(watcher)
            if args.json:
                print(json.dumps(view), flush=True)
            else:
                text = "\n".join(render_view(view))
                print(("\x1b[H\x1b[2J" if redraw else "") + text, flush=True)
            if args.once:
                return 0
            time.sleep(args.every)
    except KeyboardInterrupt:
        return 0
    finally:
        watcher.close()
