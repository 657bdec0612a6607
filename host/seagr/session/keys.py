"""Single keys on the terminal as operator commands, read by the session's loop (add_reader on stdin): s/space STOP, r resume, q quit."""
from __future__ import annotations

import asyncio
import os
import sys
from typing import Any

from .operator import Operator

KEY_HELP = "keys: s or space = STOP (latched), r = resume, q = quit"


class KeyReader:
    """Single keys on the terminal (cbreak mode, Ctrl-C still works): s/space STOP, r resume, q quit; on the loop."""

    KEYS = {"s": "stop", " ": "stop", "r": "resume", "q": "quit"}

    def __init__(self, operator: Operator, loop: asyncio.AbstractEventLoop, stream: Any = None) -> None:
        import termios
        import tty
        self.operator, self.loop = operator, loop
        self.stream = stream or sys.stdin
        self.fd = self.stream.fileno()
        self._saved = termios.tcgetattr(self.fd)
        tty.setcbreak(self.fd)
        mode = termios.tcgetattr(self.fd)
        mode[6][termios.VMIN], mode[6][termios.VTIME] = 0, 0  # a read never waits: the loop reads only what is there
        termios.tcsetattr(self.fd, termios.TCSANOW, mode)
        self._tasks: set[asyncio.Task[str]] = set()
        self._reading = True
        loop.add_reader(self.fd, self._key)

    @staticmethod
    def usable(stream: Any = None) -> bool:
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

    def _key(self) -> None:
        """A key press (the loop saw stdin readable): its operator command as a task on the loop."""
        try:
            key = os.read(self.fd, 1).decode("ascii", "replace").lower()
        except BlockingIOError:
            return
        except OSError:
            key = ""
        if not key:  # readable with nothing to read: the terminal went away (hung up)
            self._stop_reading()
            self.operator.echo("keys: the terminal gives no more input; keys are off (seagr-host stop still works)")
            return
        command = self.KEYS.get(key)
        if command is not None:
            task = self.loop.create_task(self.operator.do(command, f"key {key!r}" if key != " " else "key space"))
            self._tasks.add(task)
            task.add_done_callback(self._tasks.discard)

    def _stop_reading(self) -> None:
        """Stop watching the terminal."""
        if self._reading:
            self._reading = False
            self.loop.remove_reader(self.fd)

    def close(self) -> None:
        """Stop reading and give the terminal back as it was (on the loop)."""
        import termios
        self._stop_reading()
        try:
            termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)
        except (termios.error, OSError):
            pass
