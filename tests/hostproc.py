"""seagr-host as a child process for the operator tests: output collected on a thread, on a pty when keys are pressed."""
from __future__ import annotations

import os
import select
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HOST = Path(sys.executable).parent / "seagr-host"


class Host:
    """seagr-host as a child process whose output is collected on a thread; on a pty when tty=True (keys)."""

    def __init__(self, *args, tty: bool = False, cwd: Path = ROOT) -> None:
        argv = [str(HOST), *map(str, args)]
        self.text = ""
        self._lock = threading.Lock()
        if tty:
            self.master, self.slave = os.openpty()
            self.proc = subprocess.Popen(argv, stdin=self.slave, stdout=self.slave, stderr=self.slave, cwd=cwd,
                                         start_new_session=True)
            self._fd = self.master
        else:
            self.master = self.slave = None
            self.proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                         stderr=subprocess.STDOUT, cwd=cwd)
            self._fd = self.proc.stdout.fileno()
        self._closing = False
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        """Collect everything the child writes."""
        while not self._closing:
            try:
                ready, _, _ = select.select([self._fd], [], [], 0.1)
                if not ready:
                    if self.proc.poll() is not None and self.master is None:
                        return
                    continue
                data = os.read(self._fd, 4096)
            except OSError:
                return
            if not data:
                return
            with self._lock:
                self.text += data.decode("utf-8", "replace")

    def output(self) -> str:
        """Everything written so far."""
        with self._lock:
            return self.text

    def wait_for(self, needle: str, timeout_s: float = 60.0) -> str:
        """Wait until needle appears in the output; the output (AssertionError with it on timeout)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if needle in self.output():
                return self.output()
            if self.proc.poll() is not None:
                time.sleep(0.2)
                break
            time.sleep(0.05)
        assert needle in self.output(), f"{needle!r} not in:\n{self.output()}"
        return self.output()

    def key(self, k: str) -> None:
        """Type on the child's terminal."""
        os.write(self.master, k.encode())

    def finish(self, timeout_s: float = 30.0) -> int:
        """Wait for the child to end; its exit status (its last output collected)."""
        rc = self.proc.wait(timeout_s)
        time.sleep(0.2)
        return rc

    def close(self) -> None:
        """Kill the child if it still runs and close the terminal."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)
        self._closing = True
        self._thread.join(2.0)  # before the fds close: their numbers are reused by the next open
        for fd in (self.master, self.slave):
            if fd is not None:
                os.close(fd)


def host(*args, timeout=60, cwd=ROOT):
    """Run seagr-host to its end; the completed process (text)."""
    return subprocess.run([str(HOST), *map(str, args)], capture_output=True, text=True, timeout=timeout, cwd=cwd)
