"""Single keys on the terminal as operator commands: s/space STOP, r resume, q quit."""
from __future__ import annotations

import os
import select
import sys
import threading

from .operator import Operator

KEY_HELP = "keys: s or space = STOP (latched), r = resume, q = quit"


class KeyReader:
    """Single keys on the terminal (cbreak mode, Ctrl-C still works): s/space STOP, r resume, q quit."""

    KEYS = {"s": "stop", " ": "stop", "r": "resume", "q": "quit"}

    def __init__(self, operator: Operator, stream=None) -> None:
        import termios
        import tty
        self.operator = operator
        self.stream = stream or sys.stdin
        self.fd = self.stream.fileno()
        self._saved = termios.tcgetattr(self.fd)
        tty.setcbreak(self.fd)
        self._closing = False
        self._thread = threading.Thread(target=self._read, name="seagr-keys", daemon=True)
        self._thread.start()

    @staticmethod
    def usable(stream=None) -> bool:
        """Whether stdin is a terminal that keys can be read from, and ours (a background job gets no keys)."""
        stream = stream or sys.stdin
        try:
            if stream is None or not stream.isatty():
                return False
            fd = stream.fileno()
        except (ValueError, OSError):
            return False
        try:
            return os.tcgetpgrp(fd) == os.getpgrp()
        except OSError:
            return True  # not our controlling terminal: no job control, so no SIGTTOU either

    def _read(self) -> None:
        """Turn key presses into operator commands until closed."""
        while not self._closing:
            try:
                ready, _, _ = select.select([self.fd], [], [], 0.1)
                if not ready:
                    continue
                key = os.read(self.fd, 1).decode("ascii", "replace").lower()
            except OSError:
                return
            if not key:
                return
            command = self.KEYS.get(key)
            if command is not None:
                try:
                    self.operator.do(command, f"key {key!r}" if key != " " else "key space")
                except Exception as exc:  # keep reading keys: STOP must still work
                    self.operator.echo(f"keys: {command} failed: {type(exc).__name__}: {exc}")

    def close(self) -> None:
        """Stop reading and give the terminal back as it was."""
        import termios
        self._closing = True
        self._thread.join(1.0)
        try:
            termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)
        except (termios.error, OSError):
            pass
