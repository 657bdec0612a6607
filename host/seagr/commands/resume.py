"""Clear the STOP latch: through the control socket of a running seagr-host run, or else by opening the board's port (which resets an Uno) and sending RESUME."""
from __future__ import annotations

import argparse

from ..ports import PORT_HELP

HELP = "clear STOP on the robot (a running seagr-host run, or the board on --port)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of resume."""
    parser.add_argument("--port", help=PORT_HELP + "; default: the only running seagr-host run, else auto")
    from ..venue import add_mqtt_arguments
    add_mqtt_arguments(parser)  # --mqtt URL --venue V: every robot of the venue


def run(args: argparse.Namespace) -> int:
    """Send RESUME and say where it went."""
    from ..cli import CliError
    from ..control import ControlError, operator_command
    if args.mqtt or args.venue:
        from ..venue import venue_cli
        return venue_cli("resume", args)
    try:
        return operator_command("resume", "resume", args.port)
    except ControlError as exc:
        raise CliError(str(exc)) from None
