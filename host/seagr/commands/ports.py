"""List the serial ports with their USB VID:PID and mark the likely Unos and clones (what --port auto would pick)."""
from __future__ import annotations

import argparse

HELP = "list serial ports with VID:PID and mark the likely Unos and clones"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ports (none)."""


def run(args: argparse.Namespace) -> int:
    """Print one line per port, then what --port auto picks."""
    from ..board import ports
    found = ports.listing()
    if not found:
        print("ports: no serial ports found (is the board plugged in? a USB cable that only charges shows nothing)")
    for info in found:
        print(ports.describe(info))
    try:
        print(f"ports: --port auto picks {ports.resolve('auto', found)}")
    except ports.PortError as exc:
        print(f"ports: {exc}")
    return 0
