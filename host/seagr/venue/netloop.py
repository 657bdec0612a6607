"""Paho's network loop turned by hand on the bridge's own thread: one select over the broker's sockets (the bridge's
clients) and a wake-up socket, reads, writes, keep-alive, and reconnection with a growing wait."""
from __future__ import annotations

import select
import socket
import time
from typing import Any, Callable

from .wire import RECONNECT_S

READ_BATCH = 1000  # packets read from one client in one step at most (then the others and the bridge's work have a turn)


class _Driven:
    """One paho client of the loop and its reconnection schedule."""

    def __init__(self, client: Any, on_connect_fail: Callable[[str], None]) -> None:
        self.client, self.on_connect_fail = client, on_connect_fail
        self.retry_at = 0.0
        self.delay_s = RECONNECT_S[0]


class ClientLoop:
    """Drives paho clients (connect_async'ed, never loop_start'ed) from one thread: step() is one turn of their loop.

    wake() may be called from any thread: it ends the step's wait at once (new records, a venue command's answer).
    Everything else, publish() included, is called on the stepping thread only, so paho writes at once and no
    other thread touches a client. Each client has its own connection: a flood on one (markers) is read in
    batches and never holds up what comes on another (the venue's commands).
    """

    def __init__(self, client: Any, on_connect_fail: Callable[[str], None]) -> None:
        self._driven = [_Driven(client, on_connect_fail)]
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)

    def add(self, client: Any, on_connect_fail: Callable[[str], None]) -> None:
        """One more client on this loop (before the first step)."""
        self._driven.append(_Driven(client, on_connect_fail))

    def wake(self) -> None:
        """End the current (or next) step's wait; never blocks."""
        try:
            self._wake_w.send(b"\0")
        except OSError:
            pass  # already a byte waiting (the buffer is full), or closed at the end

    def step(self, timeout_s: float, only_first: bool = False) -> None:
        """One turn: (re)connect when due, wait up to timeout_s for a socket or a wake-up, read, write, keep alive.
        only_first: the first client alone (the goodbye)."""
        driven = self._driven[:1] if only_first else self._driven
        socks: dict[Any, _Driven] = {}
        now = time.monotonic()
        wait_s = timeout_s
        for d in driven:
            sock = d.client.socket() or self._connect(d)
            if sock is None:
                wait_s = min(wait_s, max(0.0, d.retry_at - now))
            else:
                socks[sock] = d
        pending = [s for s in socks if hasattr(s, "pending") and s.pending()]  # TLS bytes already read from a socket
        writers = [s for s, d in socks.items() if d.client.want_write()]
        ready, writable = self._wait([*socks, self._wake_r], writers, 0.0 if pending else wait_s)
        for sock, d in socks.items():
            if sock in ready or sock in pending:
                self._read_all(d.client, sock)
            if d.client.socket() is not None and (sock in writable or d.client.want_write()):
                d.client.loop_write()
            if d.client.socket() is not None:
                d.client.loop_misc()
            if d.client.is_connected():
                d.delay_s = RECONNECT_S[0]

    def _read_all(self, client: Any, sock: Any) -> None:
        """Read what the broker sent, up to READ_BATCH packets in this step (a flood is read in one go, not one
        packet per turn of the bridge's work)."""
        for _ in range(READ_BATCH):
            client.loop_read()
            if client.socket() is not sock:
                return
            if not (sock.pending() if hasattr(sock, "pending") else 0):
                try:
                    if not select.select([sock], [], [], 0.0)[0]:
                        return
                except (OSError, ValueError):
                    return

    def _connect(self, d: _Driven) -> Any:
        """Connect when the wait after the last failure is over: the socket, or None (said, the next try later)."""
        now = time.monotonic()
        if now < d.retry_at:
            return None
        d.retry_at = now + d.delay_s
        d.delay_s = min(d.delay_s * 2.0, RECONNECT_S[1])
        try:
            d.client.reconnect()  # the TCP connection (and TLS handshake) here; CONNACK comes through step()
        except (OSError, ValueError) as exc:
            d.on_connect_fail(str(exc))
            return None
        return d.client.socket()

    def _wait(self, readers: list[Any], writers: list[Any], timeout_s: float) -> tuple[list[Any], list[Any]]:
        """select() over readers and writers; a wake-up is taken (drained) here."""
        try:
            ready, writable, _ = select.select(readers, writers, [], max(0.0, timeout_s))
        except (OSError, ValueError):  # a socket closed under us: the next step reconnects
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
