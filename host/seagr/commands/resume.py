"""Clear the STOP latch: through the control socket of a running seagr-host run, or else by opening the board's port (which resets an Uno) and sending RESUME."""
from __future__ import annotations

import argparse

from .stop import add_arguments, operator_run

__all__ = ["HELP", "add_arguments", "run"]
HELP = "clear STOP on the robot (a running seagr-host run, or the board on --port)"


def run(args: argparse.Namespace) -> int:
    """Send RESUME and say where it went."""
    return operator_run("resume", args)
