"""Paths given on the command line mean the folder the command runs in, and builds read from the repository say when they are stale."""
from __future__ import annotations

import argparse
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def cwd_path(text: str) -> Path:
    """An argparse type: the path made absolute against the current folder (subprocesses run elsewhere)."""
    return Path(text).expanduser().resolve()


def existing_file(text: str) -> Path:
    """An argparse type: an existing file, made absolute against the current folder."""
    path = cwd_path(text)
    if not path.is_file():
        raise argparse.ArgumentTypeError(f"{text}: no such file" + (f" (looked for {path})" if str(path) != text else ""))
    return path


def stale_note(built: Path, sources: list[Path]) -> str | None:
    """A sentence when built is older than any file under sources (None when it is newer than all of them)."""
    if not built.exists():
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
        return str(path.relative_to(REPO))
    except ValueError:
        return str(path)
