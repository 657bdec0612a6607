"""The board's serial port on the session's loop: opened non-blocking, read when the loop sees bytes (add_reader), written without ever blocking (what the port does not take now waits for add_writer)."""
from __future__ import annotations

import asyncio
import os
from typing import Any, Callable

import serial

from .ports import in_words

TX_LIMIT = 4096  # bytes waiting for the port at most; a port that takes none for this long is given up
READ_CHUNK = 4096


class WriteFailed(Exception):
    """The port could not be written (gone, or taking nothing); the message says how."""


class Port:
    """One open port: its descriptor read by the loop (add_reader), written without blocking (add_writer for the rest)."""

    def __init__(self, ser: Any, loop: asyncio.AbstractEventLoop, on_data: Callable[[bytes], None],
                 on_lost: Callable[[str], None]) -> None:
        self.ser, self.loop, self.on_data, self.on_lost = ser, loop, on_data, on_lost
        self.fd = ser.fileno()
        self._tx = bytearray()
        self._writing = False
        self.closed = False
        loop.add_reader(self.fd, self._readable)

    def _readable(self) -> None:
        """Bytes came (or the device went away: readable with no data)."""
        try:
            data = os.read(self.fd, READ_CHUNK)
        except BlockingIOError:
            return
        except OSError as exc:
            self.on_lost(f"port lost: {in_words(exc)}")
            return
        if not data:
            self.on_lost("port lost: the device went away (unplugged, or the simulator ended)")
            return
        self.on_data(data)

    def write(self, data: bytes) -> None:
        """Send now what the port takes; the rest when it is writable. WriteFailed when it cannot be written."""
        if self.closed:
            raise WriteFailed("the port is closed")
        if self._tx:
            self._tx += data
        else:
            sent = self._send(data)
            if sent < len(data):
                self._tx += data[sent:]
        if len(self._tx) > TX_LIMIT:
            raise WriteFailed(f"the port took no data: {len(self._tx)} bytes wait")
        if self._tx and not self._writing:
            self._writing = True
            self.loop.add_writer(self.fd, self._writable)

    def _send(self, data: bytes) -> int:
        """One non-blocking write; how much went."""
        try:
            return os.write(self.fd, data)
        except BlockingIOError:
            return 0
        except OSError as exc:
            raise WriteFailed(f"write failed: {in_words(exc)}") from None

    def _writable(self) -> None:
        """The port takes data again: send what waits."""
        try:
            sent = self._send(bytes(self._tx))
        except WriteFailed as exc:
            self.on_lost(str(exc))
            return
        del self._tx[:sent]
        if not self._tx:
            self._writing = False
            self.loop.remove_writer(self.fd)

    def close(self) -> None:
        """Stop watching the descriptor and close the port."""
        if self.closed:
            return
        self.closed = True
        self.loop.remove_reader(self.fd)
        if self._writing:
            self.loop.remove_writer(self.fd)
        try:
            self.ser.close()
        except (serial.SerialException, OSError):
            pass


def open_serial(port: str, baud: int) -> Any:
    """Open a serial port (or pty) in the link's settings, non-blocking (pyserial opens it O_NONBLOCK)."""
    return serial.Serial(port, baud, timeout=0, write_timeout=0, exclusive=True)
