"""Finding the board's serial port (known Uno and clone USB ids, --port auto) and the one wording of every port problem, used by every command."""
from __future__ import annotations

import errno
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

# USB VID:PID of the Unos and of the USB-serial chips Uno clones use.
LIKELY_BOARDS = {
    (0x2341, 0x0043): "Arduino Uno R3",
    (0x2341, 0x0001): "Arduino Uno",
    (0x2341, 0x0243): "Genuino Uno",
    (0x2A03, 0x0043): "Arduino Uno (arduino.org)",
    (0x1A86, 0x7523): "CH340 clone",
    (0x1A86, 0x55D4): "CH9102 clone",
    (0x0403, 0x6001): "FTDI FT232R (clone or adapter)",
    (0x10C4, 0xEA60): "CP210x clone",
}
LIST_HINT = "seagr-host ports lists the serial ports"
PORT_HELP = ("serial port of the board, e.g. /dev/ttyACM0, a simulator's pty, or auto: the only port with an Uno's "
             "USB id (seagr-host ports lists them)")
DIALOUT_HINT = ("add your user to the dialout group (sudo usermod -aG dialout $USER), "
                "then log out and back in")


@dataclass(frozen=True)
class PortInfo:
    """One serial port as listed: device, USB id, and what we make of it."""

    device: str
    vid: int | None
    pid: int | None
    description: str
    stable_name: str | None  # a /dev/serial/by-id link to it, which survives replugging
    board: str | None  # the likely board, None when the USB id is not one we know

    def usb_id(self) -> str:
        """VID:PID, or '-' for a port that is not USB."""
        return f"{self.vid:04X}:{self.pid:04X}" if self.vid is not None and self.pid is not None else "-"


class PortError(Exception):
    """A port problem, worded by port_message; kind is missing, busy, permission, not_seagr, auto or other."""

    def __init__(self, port: str, kind: str, detail: str = "") -> None:
        self.port, self.kind, self.detail = port, kind, detail
        super().__init__(port_message(port, kind, detail))


def port_message(port: str, kind: str, detail: str = "") -> str:
    """The one sentence for a port problem, the same in every command."""
    if kind == "missing":
        return f"{port}: no such port: is the board plugged in? ({LIST_HINT})"
    if kind == "busy":
        held = f" ({detail})" if detail else ""
        return (f"{port}: busy: another program has it open{held}; close it (a serial monitor, another seagr-host), "
                "or use seagr-host stop/resume, which reach a running seagr-host run")
    if kind == "permission":
        return f"{port}: permission denied: {DIALOUT_HINT}"
    if kind == "not_seagr":
        return (f"{port}: not a SEAGR board: {detail or 'no HELLO'} (is the SEAGR firmware flashed, "
                f"and is this the board's port? {LIST_HINT})")
    if kind == "auto":
        return f"--port auto: {detail}"
    return f"{port}: cannot open: {detail}"


def classify(exc: BaseException) -> str:
    """The kind of an exception from opening a port."""
    code = getattr(exc, "errno", None)
    if code is None and exc.args and isinstance(exc.args[0], int):
        code = exc.args[0]
    text = str(exc)
    if isinstance(exc, FileNotFoundError) or code == errno.ENOENT or "No such file or directory" in text:
        return "missing"
    if isinstance(exc, PermissionError) or code in (errno.EACCES, errno.EPERM) or "Permission denied" in text:
        return "permission"
    if code in (errno.EBUSY, errno.EAGAIN, errno.EWOULDBLOCK) or "exclusively lock" in text:
        return "busy"
    return "other"


def open_error(port: str, exc: BaseException) -> PortError:
    """The PortError for an exception raised while opening port."""
    kind = classify(exc)
    detail = holders(port) if kind == "busy" else ("" if kind in ("missing", "permission") else in_words(exc))
    return PortError(port, kind, detail)


def in_words(exc: BaseException) -> str:
    """A port's OS or pyserial error in our words (pyserial's own sentences never reach the user)."""
    code = getattr(exc, "errno", None)
    if code is None and exc.args and isinstance(exc.args[0], int):
        code = exc.args[0]
    text = str(exc)
    if code is None:
        found = re.search(r"\((\d+), ", text) or re.search(r"\[Errno (\d+)\]", text)
        code = int(found.group(1)) if found else None
    if code == errno.ENOTTY or "configure port" in text:
        return "not a serial port (it takes no serial settings: a file, or another kind of device)"
    if code in (errno.EIO, errno.ENXIO, errno.ENODEV) or "returned no data" in text:
        return "the device went away (unplugged, or the simulator ended)"
    if isinstance(code, int) and code > 0:
        return os.strerror(code).lower()
    return f"the port failed ({type(exc).__name__})"


def check(port: str) -> str | None:
    """The problem with a port without opening it (missing or no permission), None when it looks usable."""
    if not os.path.exists(port):
        return port_message(port, "missing")
    if not os.access(port, os.R_OK | os.W_OK):
        return port_message(port, "permission")
    return None


def holders(port: str) -> str:
    """The processes that have port open, as 'pid 123 (name)', found in /proc (empty when none can be seen)."""
    try:
        target = os.path.realpath(port)
    except OSError:
        return ""
    found = []
    for pid_dir in Path("/proc").glob("[0-9]*"):
        try:
            if any(os.path.realpath(fd) == target for fd in (pid_dir / "fd").iterdir()):
                name = (pid_dir / "comm").read_text(encoding="utf-8").strip()
                found.append(f"pid {pid_dir.name} ({name})")
        except OSError:
            continue
    return ", ".join(found[:3])


def listing(raw: Iterable[Any] | None = None) -> list[PortInfo]:
    """Every serial port pyserial finds (or the given list_ports entries), likely boards first."""
    if raw is None:
        from serial.tools import list_ports
        raw = list_ports.comports()
    by_id = _stable_names()
    out = []
    for p in raw:
        board = LIKELY_BOARDS.get((p.vid, p.pid)) if p.vid is not None else None
        desc = p.description if p.description and p.description != "n/a" else (p.manufacturer or "")
        out.append(PortInfo(p.device, p.vid, p.pid, desc, by_id.get(os.path.realpath(p.device)), board))
    return sorted(out, key=lambda i: (i.board is None, i.device))


def _stable_names() -> dict[str, str]:
    """realpath -> /dev/serial/by-id link."""
    folder = Path("/dev/serial/by-id")
    try:
        return {os.path.realpath(link): str(link) for link in folder.iterdir()}
    except OSError:
        return {}


def describe(info: PortInfo) -> str:
    """One line of the port list."""
    mark = f"likely board: {info.board}" if info.board else "not a known Uno id"
    stable = f"; stable name {info.stable_name}" if info.stable_name else ""
    return f"{info.device:<16} {info.usb_id():<9}  {info.description or '-'}  [{mark}{stable}]"


def resolve(spec: str, ports: list[PortInfo] | None = None) -> str:
    """The port to open: spec itself, or for 'auto' the only likely board (PortError listing the ports otherwise)."""
    if spec != "auto":
        return spec
    ports = listing() if ports is None else ports
    likely = [p for p in ports if p.board]
    if len(likely) == 1:
        return likely[0].device
    shown = "; ".join(f"{p.device} {p.usb_id()}" + (f" {p.board}" if p.board else "") for p in ports) or "no serial ports at all"
    if not likely:
        raise PortError("auto", "auto", f"no port with a known Uno or clone USB id (ports: {shown}); give --port PORT")
    raise PortError("auto", "auto", f"{len(likely)} likely boards ({shown}); give one with --port PORT")
