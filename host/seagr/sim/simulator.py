"""Starting a firmware simulator process (build/native/seagr-fwsim or build/avr/seagr-simavr) and reading the pty it prints."""
from __future__ import annotations

import ctypes
import select
import signal
import subprocess
import threading
import time
from pathlib import Path
from typing import Callable

from ..paths import NOT_IN_CHECKOUT
from ..paths import REPO as ROOT

# What each simulator loads, in the checkout's build folder: make sim builds all of it (mk/firmware.mk, mk/avr.mk).
NEEDS = {"native": ("build/native/seagr-fwsim",), "avr": ("build/avr/seagr-simavr", "build/avr/seagr.elf")}
BINARIES = {fw: ROOT / files[0] for fw, files in NEEDS.items()} if ROOT is not None else {}
PTY_WAIT_S = 10.0
PR_SET_PDEATHSIG = 1
try:  # resolved here, not in the forked child (a child of a threaded parent must not load libraries)
    _PRCTL = ctypes.CDLL(None, use_errno=True).prctl
except (OSError, AttributeError):
    _PRCTL = None


def _die_with_parent() -> None:
    """In the child before exec: SIGTERM it when the process that started it dies (even by SIGKILL)."""
    if _PRCTL is not None:
        _PRCTL(PR_SET_PDEATHSIG, int(signal.SIGTERM))


class SimulatorError(RuntimeError):
    """The simulator could not be started or stopped responding; the message says what to do."""


class Simulator:
    """One running simulator: its pty path, its stdout lines (trace, ERR) and a control channel on stdin."""

    def __init__(self, firmware: str = "native", scenario: str | Path | None = None, speed: float = 1.0,
                 trace: bool = False, reset_on_open: bool = True, binary: str | Path | None = None,
                 extra_args: list[str] | None = None, estop: str = "closed",
                 on_line: Callable[[str], None] | None = None, on_error: Callable[[str], None] | None = None) -> None:
        if firmware not in NEEDS:
            raise SimulatorError(f"unknown firmware {firmware!r} (native or avr)")
        if binary is None and (problem := missing(firmware)) is not None:
            raise SimulatorError(problem)
        self.binary = Path(binary) if binary else BINARIES[firmware]
        if estop not in ("open", "closed"):
            raise SimulatorError(f"estop must be open or closed, not {estop!r}")
        argv = [str(self.binary), "--speed", f"{speed:g}", "--estop", estop]
        if scenario is not None:
            argv += ["--scenario", str(Path(scenario).resolve())]  # the child runs in the repository
        if trace:
            argv.append("--trace")
        if not reset_on_open:
            argv.append("--no-reset-on-open")
        argv += extra_args or []
        self.argv = argv
        self.lines: list[str] = []
        self.errors: list[str] = []
        self._on_line, self._on_error = on_line, on_error
        self._lock = threading.Lock()
        self.proc = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, bufsize=1, cwd=ROOT, preexec_fn=_die_with_parent)
        self.pty = self._read_pty()
        self._reader = threading.Thread(target=self._read_stdout, daemon=True)
        self._reader.start()
        self._err_reader = threading.Thread(target=self._read_stderr, daemon=True)
        self._err_reader.start()

    def _read_pty(self) -> str:
        """The pty path from the first stdout line (`PTY <path>`)."""
        assert self.proc.stdout is not None
        deadline = time.monotonic() + PTY_WAIT_S
        fd = self.proc.stdout.fileno()
        while time.monotonic() < deadline:
            ready, _, _ = select.select([fd], [], [], 0.1)
            if ready:
                line = self.proc.stdout.readline()
                if not line:
                    break
                if line.startswith("PTY "):
                    return line.split(None, 1)[1].strip()
                raise SimulatorError(f"{self.binary.name}: expected 'PTY <path>' first, got {line.strip()!r}")
            if self.proc.poll() is not None:
                break
        err = self.stop()
        raise SimulatorError(f"{self.binary.name} did not print its pty within {PTY_WAIT_S:.0f} s"
                             f"{': ' + err if err else ''}")

    def _read_stdout(self) -> None:
        """Collect the simulator's later stdout lines (trace and ERR)."""
        assert self.proc.stdout is not None
        try:
            for line in self.proc.stdout:
                with self._lock:
                    self.lines.append(line.rstrip("\n"))
                if self._on_line is not None:
                    self._on_line(line.rstrip("\n"))
        except (OSError, ValueError):
            return  # stop() closed the pipe: the process has ended

    def _read_stderr(self) -> None:
        """Keep the simulator's stderr lines (so a chatty simulator never blocks on a full pipe)."""
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            with self._lock:
                self.errors.append(line.rstrip("\n"))
                del self.errors[:-200]
            if self._on_error is not None:
                self._on_error(line.rstrip("\n"))

    def trace(self) -> list[str]:
        """The stdout lines so far (after the PTY line)."""
        with self._lock:
            return list(self.lines)

    def send(self, command: str) -> None:
        """One control command (distance, walk, fault, estop, quit) on the simulator's stdin."""
        if self.proc.poll() is not None or self.proc.stdin is None:
            raise SimulatorError(f"{self.binary.name} has exited ({self.proc.returncode})")
        try:
            self.proc.stdin.write(command.strip() + "\n")
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError) as exc:
            raise SimulatorError(f"{self.binary.name} control channel closed: {exc}") from None

    def alive(self) -> bool:
        """True while the process runs."""
        return self.proc.poll() is None

    def exit_status(self) -> int | None:
        """The exit status once the process has ended on its own (reaped now), None while it runs."""
        return self.proc.poll()

    def exit_text(self) -> str:
        """How the process ended, in words (for a status from exit_status())."""
        rc = self.proc.returncode
        if rc is None:
            return f"{self.binary.name} is still running"
        if rc < 0:
            try:
                return f"{self.binary.name} was ended by {signal.Signals(-rc).name}"
            except ValueError:
                return f"{self.binary.name} was ended by signal {-rc}"
        return f"{self.binary.name} exited (status {rc})"

    def stop(self, timeout_s: float = 3.0) -> str:
        """Stop the process (SIGTERM, then SIGKILL); its stderr text."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout_s)
        if hasattr(self, "_reader"):
            self._reader.join(1.0)  # the process has ended: its reader sees end of file and returns
        if hasattr(self, "_err_reader"):
            self._err_reader.join(1.0)
            with self._lock:
                err = "\n".join(self.errors[-5:])
        else:
            try:
                err = self.proc.stderr.read().strip() if self.proc.stderr is not None else ""
            except (OSError, ValueError):
                err = ""
        for f in (self.proc.stdin, self.proc.stdout, self.proc.stderr):
            try:
                if f is not None:
                    f.close()
            except (OSError, ValueError, BrokenPipeError):
                pass
        return err

    def __enter__(self) -> Simulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def exists(firmware: str = "native") -> bool:
    """Whether that simulator is built."""
    return missing(firmware) is None


def missing(firmware: str) -> str | None:
    """What that simulator needs and is not built (one line naming make sim), None when it can start."""
    if ROOT is None:
        return NOT_IN_CHECKOUT
    absent = [f for f in NEEDS[firmware] if not (ROOT / f).is_file()]
    if not absent:
        return None
    return f"{' and '.join(absent)} {'is' if len(absent) == 1 else 'are'} not built: run make sim (it builds what both simulators load)"

