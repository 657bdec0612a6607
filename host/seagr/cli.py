"""The seagr-host command line: one subcommand per module in seagr.commands."""
from __future__ import annotations

import argparse
import difflib
import importlib
import pkgutil
import sys

from . import __version__, commands
from .errors import CliError
from .session.settings import Settings
from .session.settings import add_options as add_setting_options

# Every module in seagr.commands is a subcommand named after the module (underscores become
# dashes). It has HELP (one line), add_arguments(parser) and run(args) -> exit status, and
# imports its heavy dependencies inside run() so that --help stays fast. The host settings it
# takes (seagr.session.settings) add their options here and are checked before run(args), unless
# the module sets CHECKS_SETTINGS (run: --check lists them with every other problem).


class CommandParser(argparse.ArgumentParser):
    """A subcommand's parser: an unknown option is refused with this subcommand's usage and a "did you mean"."""

    def parse_known_args(self, args=None, namespace=None):  # type: ignore[override]
        """Parse; anything left over is an error here, not at the top level."""
        ns, extras = super().parse_known_args(args, namespace)
        if extras:
            self.error(unrecognized(extras, self.option_names()))
        return ns, extras

    def option_names(self) -> list[str]:
        """Every option string of this parser."""
        return [o for action in self._actions for o in action.option_strings]


def unrecognized(extras: list[str], known: list[str]) -> str:
    """The error for left-over arguments, with the closest known option for each unknown one."""
    hints = []
    for arg in extras:
        if arg.startswith("-"):
            close = difflib.get_close_matches(arg.split("=", 1)[0], known, n=1, cutoff=0.6)
            if close:
                hints.append(f"{arg.split('=', 1)[0]}: did you mean {close[0]}?")
    return f"unrecognized arguments: {' '.join(extras)}" + (f" ({'; '.join(hints)})" if hints else "")


def unknown_command(argv: list[str], names: list[str]) -> str | None:
    """The error for a mistyped subcommand (the first word that is not an option), or None."""
    word = next((a for a in argv if not a.startswith("-")), None)
    if word is None or word in names:
        return None
    close = difflib.get_close_matches(word, names, n=1, cutoff=0.5)
    return (f"unknown command {word!r}" + (f": did you mean {close[0]}?" if close else "")
            + f" (one of {', '.join(names)})")


def build_parser() -> argparse.ArgumentParser:
    """The parser with every subcommand registered."""
    parser = argparse.ArgumentParser(prog="seagr-host", description="SEAGR greeting robot host")
    parser.add_argument("--version", action="version", version=f"seagr-host {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True, parser_class=CommandParser)
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda i: i.name):
        mod = importlib.import_module(f"seagr.commands.{info.name}")
        name = info.name.replace("_", "-")
        p = sub.add_parser(name, help=mod.HELP, description=(mod.__doc__ or mod.HELP).strip())
        mod.add_arguments(p)
        add_setting_options(p, name)
        p.set_defaults(_run=mod.run, _checks_settings=getattr(mod, "CHECKS_SETTINGS", False))
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of seagr-host."""
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    typo = unknown_command(sys.argv[1:] if argv is None else argv, sorted(sub.choices))
    if typo:
        parser.error(typo)
    args = parser.parse_args(argv)
    try:
        if not args._checks_settings and (problems := Settings.from_args(args).check()):
            raise CliError("\n".join(problems))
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
