"""Paho's network loop turned by hand on the bridge's own thread: one select over the broker's socket and a wake-up
socket, reads, writes, keep-alive, and reconnection with a growing wait."""
from __future__ import annotations

import select
import socket
import time
from typing import Any, Callable

from .wire import RECONNECT_S


class ClientLoop:
    """Drives a paho client (connect_async'ed, never loop_start'ed) from one thread: step() is one turn of its loop.

    wake() may be called from any thread: it ends the step's wait at once (new records, a venue command's answer).
    Everything else, publish() included, is called on the stepping thread only, so paho writes at once and no
    other thread touches the client.
    """

    def __init__(self, client: Any, on_connect_fail: Callable[[str], None]) -> None:
        self.client, self.on_connect_fail = client, on_connect_fail
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._retry_at = 0.0
        self._delay_s = RECONNECT_S[0]

    def wake(self) -> None:
        """End the current (or next) step's wait; never blocks."""
        try:
            self._wake_w.send(b"\0")
        except OSError:
            pass  # already a byte waiting (the buffer is full), or closed at the end

    def step(self, timeout_s: float) -> None:
        """One turn: (re)connect when due, wait up to timeout_s for the socket or a wake-up, read, write, keep alive."""
        sock = self.client.socket()
        if sock is None:
            sock = self._connect()
        if sock is None:
            self._wait([self._wake_r], [], min(timeout_s, max(0.0, self._retry_at - time.monotonic())))
            return
        pending = sock.pending() if hasattr(sock, "pending") else 0  # TLS bytes already read from the socket
        ready, writable = self._wait([sock, self._wake_r], [sock] if self.client.want_write() else [],
                                     0.0 if pending else timeout_s)
        if sock in ready or pending:
            self.client.loop_read()
        if self.client.socket() is not None and (sock in writable or self.client.want_write()):
            self.client.loop_write()
        if self.client.socket() is not None:
            self.client.loop_misc()
        if self.client.is_connected():
            self._delay_s = RECONNECT_S[0]

    def _connect(self) -> Any:
        """Connect when the wait after the last failure is over: the socket, or None (said, the next try later)."""
        now = time.monotonic()
        if now < self._retry_at:
            return None
        self._retry_at = now + self._delay_s
        self._delay_s = min(self._delay_s * 2.0, RECONNECT_S[1])
        try:
            self.client.reconnect()  # the TCP connection (and TLS handshake) here; CONNACK comes through step()
        except (OSError, ValueError) as exc:
            self.on_connect_fail(str(exc))
            return None
        return self.client.socket()

    def _wait(self, readers: list[Any], writers: list[Any], timeout_s: float) -> tuple[list[Any], list[Any]]:
        """select() over readers and writers; a wake-up is taken (drained) here."""
        try:
            ready, writable, _ = select.select(readers, writers, [], max(0.0, timeout_s))
        except (OSError, ValueError):  # the socket closed under us: the next step reconnects
            return [], []
        if self._wake_r in ready:
            try:
                while self._wake_r.recv(4096):
                    pass
            except OSError:
                pass
        return ready, writable

    def close(self) -> None:
        """Close the wake-up socket pair (after the last step)."""
        self._wake_r.close()
        self._wake_w.close()
