"""Paths given on the command line mean the folder the command runs in, and builds read from the repository say when they are stale."""
from __future__ import annotations

import argparse
import os
import stat
from pathlib import Path



def _checkout() -> Path | None:
    """The SEAGR checkout this package runs from (an editable install or the source tree), None when installed from a wheel."""
    root = Path(__file__).resolve().parents[2]
    return root if (root / "pyproject.toml").is_file() and (root / "firmware").is_dir() else None


REPO = _checkout()
NOT_IN_CHECKOUT = ("the firmware simulators are built in a SEAGR checkout, and this seagr-host is installed from a "
                   "package: in a clone of the repository run make sim, then its .venv/bin/seagr-host")


def cwd_path(text: str) -> Path:
    """An argparse type: the path made absolute against the current folder (subprocesses run elsewhere)."""
    return Path(text).expanduser().resolve()


def special_file(path: str | Path) -> str | None:
    """`path: problem` when path is a FIFO, device or socket (reading one would wait for a writer or never end);
    None for a regular file, a folder or nothing at all (each reader says what it expects of those). Every option
    that reads a file asks this first."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return None
    if stat.S_ISREG(mode) or stat.S_ISDIR(mode):
        return None
    kind = "a FIFO" if stat.S_ISFIFO(mode) else "a socket" if stat.S_ISSOCK(mode) else "a device"
    return f"{path}: is {kind}, not a regular file (give a file)"


def existing_file(text: str) -> Path:
    """An argparse type: an existing regular file, made absolute against the current folder."""
    path = cwd_path(text)
    if (problem := special_file(path)) is not None:
        raise argparse.ArgumentTypeError(problem)
    if not path.is_file():
        raise argparse.ArgumentTypeError(f"{text}: no such file" + (f" (looked for {path})" if str(path) != text else ""))
    return path


def stale_note(built: Path, sources: list[Path]) -> str | None:
    """A sentence when built is older than any file under sources (None when it is newer than all of them)."""
    if REPO is None or not built.exists():
        return None
    built_at = built.stat().st_mtime
    newer = [f for d in sources if d.exists() for f in (d.rglob("*") if d.is_dir() else [d])
             if f.is_file() and f.stat().st_mtime > built_at]
    if not newer:
        return None
    newest = max(newer, key=lambda f: f.stat().st_mtime)
    return (f"{_show(built)} is older than {_show(newest)}"
            f"{f' and {len(newer) - 1} other source(s)' if len(newer) > 1 else ''}: it runs the old firmware (make sim rebuilds it)")


def _show(path: Path) -> str:
    """A repository file relative to the repository, anything else as it is."""
    try:
        return str(path.relative_to(REPO)) if REPO is not None else str(path)
    except ValueError:
        return str(path)
