"""The seagr-host command line: one subcommand per module in seagr.commands."""
from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

from . import __version__, commands

# Every module in seagr.commands is a subcommand named after the module (underscores become
# dashes). It has HELP (one line), add_arguments(parser) and run(args) -> exit status, and
# imports its heavy dependencies inside run() so that --help stays fast.


class CliError(Exception):
    """A user-facing error: printed as one line, exit status 2."""


def build_parser() -> argparse.ArgumentParser:
    """The parser with every subcommand registered."""
    parser = argparse.ArgumentParser(prog="seagr-host", description="SEAGR greeting robot host")
    parser.add_argument("--version", action="version", version=f"seagr-host {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda i: i.name):
        mod = importlib.import_module(f"seagr.commands.{info.name}")
        name = info.name.replace("_", "-")
        p = sub.add_parser(name, help=mod.HELP, description=(mod.__doc__ or mod.HELP).strip())
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of seagr-host."""
    args = build_parser().parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except CliError as exc:
        print(f"seagr-host {args.command}: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into head and friends
        sys.stdout = open("/dev/null", "w")
        return 0
    except KeyboardInterrupt:
        print(f"seagr-host {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
