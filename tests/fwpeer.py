"""A scripted firmware-side peer on a real pty (os.openpty) that speaks the link protocol with seagr.board.frame, for link tests."""
from __future__ import annotations

import os
import select
import threading
import time
import tty

from seagr import _protocol as P
from seagr.board import frame


class FirmwarePeer:
    """Answers host frames as PROTOCOL.md says (ACK/NACK, duplicates, HELLO_REQ, STATUS_REQ, CONFIG_*), from a pty master.

    Knobs: hello_on_open (boot HELLO when the host opens the slave, like an Uno reset), schema_hash,
    drop_first (ignore the first n transmissions of each GREET, to force retransmission),
    greet_nack (answer GREET with this NACK reason), heartbeat_ms (firmware heartbeats; 0 = none).
    """

    def __init__(self, *, hello_on_open: bool = True, schema_hash: int = P.SCHEMA_HASH, drop_first: int = 0,
                 greet_nack: int | None = None, heartbeat_ms: int = 250) -> None:
        self.master, slave = os.openpty()
        tty.setraw(slave)
        self.path = os.ttyname(slave)
        os.close(slave)
        self.hello_on_open, self.schema_hash = hello_on_open, schema_hash
        self.drop_first, self.greet_nack, self.heartbeat_ms = drop_first, greet_nack, heartbeat_ms
        self.received: list[frame.Frame] = []
        self.greets_run: list[P.Greet] = []
        self.duplicates = 0
        self.config = {(k, 0): P.CONFIG_SPECS[k].default for k in (P.ConfigKey.D_MIN_MM, P.ConfigKey.D_MAX_MM)}
        self._seq = 0
        self._last: tuple[int, int, bytes] | None = None  # seq, msg_id, answer wire
        self._seen: dict[tuple[int, int], int] = {}
        self._stop = False
        self._t0 = time.monotonic()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _send(self, msg: P.Message) -> bytes:
        """Frame and write one firmware message; the wire bytes."""
        wire = frame.encode_message(msg, self._seq)
        self._seq = (self._seq + 1) & 0xFF
        try:
            os.write(self.master, wire)
        except OSError:
            pass
        return wire

    def hello(self) -> P.Hello:
        """The HELLO this peer sends."""
        return P.Hello(P.PROTO_VERSION, self.schema_hash, 0x0100, int(P.Capability.SIMULATOR), len(P.CULTURES))

    def event(self, kind: P.EventKind, detail: int = 0, gate: P.GateState = P.GateState.IDLE, distance_mm: int = 0) -> None:
        """Send an EVENT now."""
        self._send(P.Event(kind, detail, gate, distance_mm, self.uptime_ms()))

    def uptime_ms(self) -> int:
        """The peer's clock."""
        return int((time.monotonic() - self._t0) * 1000) & 0xFFFFFFFF

    def _run(self) -> None:
        """Wait for the host to open the slave, boot, then serve frames until closed."""
        poller = select.poll()
        poller.register(self.master, select.POLLIN)
        while not self._stop:  # held "in reset" until the slave is opened (POLLHUP clears)
            ev = poller.poll(10)
            if not any(e & select.POLLHUP for _, e in ev):
                break
            time.sleep(0.005)
        if self.hello_on_open and not self._stop:
            self._send(self.hello())
        decoder = frame.Decoder()
        last_hb = time.monotonic()
        while not self._stop:
            try:
                ready = poller.poll(10)
            except (OSError, ValueError):
                return
            if self.heartbeat_ms and time.monotonic() - last_hb >= self.heartbeat_ms / 1000:
                last_hb = time.monotonic()
                self._send(P.Heartbeat(self.uptime_ms()))
            if not any(e & select.POLLIN for _, e in ready):
                continue
            try:
                data = os.read(self.master, 256)
            except OSError:
                time.sleep(0.01)
                continue
            for item in decoder.feed(data):
                if isinstance(item, frame.Frame):
                    self._handle(item)

    def _handle(self, fr: frame.Frame) -> None:
        """Answer one intact host frame."""
        self.received.append(fr)
        key = (fr.seq, fr.msg_id)
        if fr.msg_id == P.Greet.ID and self.drop_first:
            n = self._seen.get(key, 0)
            self._seen[key] = n + 1
            if n < self.drop_first:
                return
        if fr.msg_id != P.HelloReq.ID and self._last is not None and self._last[:2] == key:
            self.duplicates += 1
            os.write(self.master, self._last[2])
            return
        cls = P.MESSAGES.get(fr.msg_id)
        if cls is None or cls.FROM == "firmware":
            self._answer(fr, nack=P.NackReason.UNKNOWN_MSG)
            return
        try:
            msg = cls.unpack(fr.payload)
        except ValueError:
            self._answer(fr, nack=P.NackReason.BAD_LENGTH)
            return
        if isinstance(msg, P.Greet):
            if self.greet_nack is not None:
                self._answer(fr, nack=self.greet_nack)
                return
            self.greets_run.append(msg)
            self._answer(fr)
            self.event(P.EventKind.GESTURE_STARTED, msg.gesture, P.GateState.GREETING, 1200)
        elif isinstance(msg, P.HelloReq):
            self._last = None
            self._answer(fr)
            self._send(self.hello())
        elif isinstance(msg, P.StatusReq):
            self._answer(fr)
            self._send(P.Status(P.GateState.IDLE, int(P.StatusFlag.HOST_ONLINE), 0, self.uptime_ms(),
                                0, 0, 0, 0, 0, self.duplicates, 0, 0, len(self.greets_run), 0, 0, 0))
        elif isinstance(msg, P.ConfigGet):
            self._answer(fr)
            spec = P.CONFIG_SPECS.get(msg.key)  # a key never set reads its default, as on a board
            self._send(P.Config(msg.key, msg.index, self.config.get((msg.key, msg.index), spec.default if spec else 0)))
        elif isinstance(msg, P.ConfigSet):
            self.config[(msg.key, msg.index)] = msg.value
            self._answer(fr)
            self._send(P.Config(msg.key, msg.index, msg.value))
        else:
            self._answer(fr)

    def _answer(self, fr: frame.Frame, nack: int | None = None) -> None:
        """ACK or NACK fr and remember the answer for duplicates."""
        msg = P.Ack(fr.seq, fr.msg_id) if nack is None else P.Nack(fr.seq, fr.msg_id, nack)
        wire = self._send(msg)
        if fr.msg_id != P.HelloReq.ID:
            self._last = (fr.seq, fr.msg_id, wire)

    def garbage(self, data: bytes) -> None:
        """Write raw bytes to the host (line noise, a truncated frame, a bad CRC)."""
        os.write(self.master, data)

    def freeze(self) -> None:
        """Stop answering and sending, the port staying open (a hung board)."""
        self._stop = True
        self._thread.join(1.0)

    def unplug(self) -> None:
        """Close the master: the host's port goes away as when a USB cable is pulled."""
        self._stop = True
        self._thread.join(1.0)
        if self.master >= 0:
            os.close(self.master)
            self.master = -1
