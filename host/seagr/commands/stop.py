"""Latch STOP: through the control socket of a running seagr-host run, or else by opening the board's port (which resets an Uno) and sending STOP."""
from __future__ import annotations

import argparse

from ..board.ports import PORT_HELP

HELP = "latch STOP on the robot (a running seagr-host run, or the board on --port)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of stop (and of resume, which shares them)."""
    parser.add_argument("--port", help=PORT_HELP + "; default: the only running seagr-host run, else auto")
    from ..venue.options import add_mqtt_arguments
    add_mqtt_arguments(parser)  # --mqtt URL --venue V: every robot of the venue


def run(args: argparse.Namespace) -> int:
    """Send STOP and say where it went."""
    return operator_run("stop", args)


def operator_run(command: str, args: argparse.Namespace) -> int:
    """Send stop or resume to the venue (--mqtt), a running run's control socket, or the board on --port."""
    from ..errors import CliError
    from ..session.control import ControlError, operator_command
    if args.mqtt or args.venue:
        from ..venue.consumers import venue_cli
        return venue_cli(command, args)
    try:
        return operator_command(command, command, args.port)
    except ControlError as exc:
        raise CliError(str(exc)) from None
