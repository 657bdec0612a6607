"""The console's options of run and demo, and the session hooks they ask for (light: no web stack imported until --console)."""
from __future__ import annotations

import argparse
from typing import Any, Callable

DEFAULT_HOST = "127.0.0.1"
PREVIEW_MODES = ("blur", "off")


def parse_address(text: str) -> tuple[str, int]:
    """[HOST:]PORT (HOST may be [v6]) as (host, port); ValueError naming the problem."""
    text = text.strip()
    host, port_text = DEFAULT_HOST, text
    if text.startswith("["):
        host, sep, port_text = text[1:].partition("]:")
        if not sep:
            raise ValueError(f"--console {text!r}: expected [ADDRESS]:PORT")
    elif ":" in text:
        host, _, port_text = text.rpartition(":")
    if not port_text.isdigit() or not 0 <= int(port_text) <= 65535:
        raise ValueError(f"--console {text!r}: the port must be a number 0..65535")
    if not host:
        raise ValueError(f"--console {text!r}: no address before the ':'")
    return host, int(port_text)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The console's options of run and demo."""
    parser.add_argument("--console", metavar="[HOST:]PORT",
                        help="serve the operator console on PORT (default address 127.0.0.1; any other address "
                             "needs the token printed at start)")
    parser.add_argument("--console-token", action="store_true",
                        help="require the console's token on 127.0.0.1 too (a machine other people log in to)")
    parser.add_argument("--console-preview", choices=PREVIEW_MODES, default="blur",
                        help="the console's camera preview: blur = the picture blurred but for consenting faces (default); off = no "
                             "preview at all")


def hooks_from(args: argparse.Namespace, echo: Callable[[str], None] = print) -> list[Any]:
    """The session hooks that run's and demo's options ask for (none without --console); ValueError on a bad address."""
    if not getattr(args, "console", None):
        return []
    from .server import Console
    host, port = parse_address(args.console)
    console = Console(host, port, preview=args.console_preview != "off", echo=echo,
                      token=True if getattr(args, "console_token", False) else None)
    console.bind()
    return [console]
