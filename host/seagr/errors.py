"""The user-facing error of every command: printed as one line, exit status 2."""
from __future__ import annotations


class CliError(Exception):
    """A user-facing error: printed as one line, exit status 2."""
