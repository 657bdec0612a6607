"""The host's link client (protocol/PROTOCOL.md): open, HELLO and schema check, heartbeats, ACK/NACK with retransmission, reconnection said out loud, events as a stream."""
from __future__ import annotations

import queue
import re
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Callable

import serial

from .. import _protocol as P
from . import frame, ports

# Human text of the firmware's NACK reasons (the wire carries codes only).
NACK_TEXT = {
    P.NackReason.UNKNOWN_MSG: "the firmware does not know this message",
    P.NackReason.BAD_LENGTH: "payload length wrong for this message",
    P.NackReason.BAD_CULTURE: "culture id not in the firmware's catalogue",
    P.NackReason.BAD_GESTURE: "gesture not allowed in GREET",
    P.NackReason.BAD_ALPHA: "alpha outside (0, 1]",
    P.NackReason.BAD_BETA: "beta outside (0, 1]",
    P.NackReason.BAD_TONE: "unknown tone",
    P.NackReason.WRONG_STATE: "not allowed in the gate's current state",
    P.NackReason.BAD_KEY: "configuration key or index unknown",
    P.NackReason.BAD_VALUE: "configuration value out of range or inconsistent",
    P.NackReason.STOPPED: "the robot is stopped (send RESUME first)",
    P.NackReason.EEPROM: "EEPROM write failed verification",
}
FIRST_HELLO_REQ_MS = 600  # after opening, ask for HELLO if the board has said nothing this long
HELLO_REQ_EVERY_MS = 500
REPLY_WAIT_MS = 300  # after an ACK, how long the report it announces (STATUS, CONFIG, HELLO) may take
RECONNECT_EVERY_MS = 500
MISMATCH_RETRY_MS = 5000  # a board with another schema is reopened (which resets an Uno) this rarely
NOTICE_EVERY_MS = 60_000  # while the board stays lost or refused, say so again this often
READ_TIMEOUT_S = 0.02


class LinkError(Exception):
    """The link failed; the message says how."""


class LinkDown(LinkError):
    """No working link: the port is closed or gone, no HELLO, or a command went unanswered after every retry."""


class PortDown(LinkDown):
    """The port cannot be used (missing, busy, permission denied) or holds no SEAGR board; kind says which."""

    def __init__(self, error: ports.PortError) -> None:
        self.kind = error.kind
        super().__init__(str(error))


class SchemaMismatch(LinkError):
    """The firmware was built from a different protocol definition; refused."""

    def __init__(self, firmware_hash: int, host_hash: int, detail: str = "") -> None:
        self.firmware_hash, self.host_hash = firmware_hash, host_hash
        super().__init__(f"schema mismatch: firmware 0x{firmware_hash:08X}, host 0x{host_hash:08X}{detail}; "
                         "build and flash the firmware from the same checkout as the host (make firmware flash)")


class NackError(LinkError):
    """The firmware refused a command; reason is a NackReason."""

    def __init__(self, msg_name: str, seq: int, reason: int) -> None:
        self.msg_name, self.seq = msg_name, seq
        try:
            self.reason: P.NackReason | int = P.NackReason(reason)
            text = f"{self.reason.name.lower()}: {NACK_TEXT[self.reason]}"
        except ValueError:
            self.reason = reason
            text = f"unknown reason code {reason}"
        super().__init__(f"{msg_name} (seq {seq}) refused: {text}")


@dataclass(frozen=True)
class LinkEvent:
    """One item of the event stream: an EVENT from the board, or a change of the link itself."""

    kind: str  # "event", "up", "down" (also repeated while it stays down) or "reset" (the board rebooted while connected)
    host_ms: float  # host monotonic clock, milliseconds
    event: P.Event | None = None
    hello: P.Hello | None = None
    reason: str = ""


@dataclass
class LinkStats:
    """Host-side counters of the link."""

    tx_frames: int = 0
    hello_reqs: int = 0  # HELLO_REQ sent while waiting for HELLO (a board that did not reset on open)
    retransmits: int = 0
    nacks: int = 0
    rx_frames: int = 0
    rx_lost: int = 0  # gaps in the firmware's seq
    rx_errors: Counter = field(default_factory=Counter)  # RxError kind -> count
    reconnects: int = 0


def now_ms() -> float:
    """The host's monotonic clock in milliseconds."""
    return time.monotonic() * 1000.0


def _default_serial(port: str, baud: int) -> serial.Serial:
    """Open a serial port (or pty) in the link's settings."""
    return serial.Serial(port, baud, timeout=READ_TIMEOUT_S, write_timeout=1.0, exclusive=True)


class Link:
    """A connection to the firmware over a serial port; thread-safe, one command in flight at a time."""

    def __init__(self, port: str, *, baud: int = P.BAUD, hello_wait_ms: int = P.HELLO_WAIT_MS,
                 heartbeat_ms: int = P.HEARTBEAT_MS, retransmit_ms: int = P.RETRANSMIT_MS,
                 retries: int = P.RETRIES, lost_ms: int = P.HOST_LOST_MS, reconnect: bool = True,
                 notice_ms: int = NOTICE_EVERY_MS,
                 on_event: Callable[[LinkEvent], None] | None = None,
                 serial_factory: Callable[[str, int], Any] = _default_serial) -> None:
        self.port, self.baud = port, baud
        self.hello_wait_ms, self.heartbeat_ms = hello_wait_ms, heartbeat_ms
        self.retransmit_ms, self.retries, self.lost_ms = retransmit_ms, retries, lost_ms
        self.reconnect = reconnect
        self.notice_ms = notice_ms
        self._down_since: float | None = None  # host ms when an up link was lost
        self._last_notice_ms = 0.0
        self.on_event = on_event
        self._serial_factory = serial_factory
        self.events: queue.Queue[LinkEvent] = queue.Queue()
        self.stats = LinkStats()
        self.hello: P.Hello | None = None
        self._ser: Any = None
        self._up = False
        self._closing = False
        self._seq = 0
        self._fw_seq: int | None = None
        self._fw_clock: tuple[int, float] | None = None  # (firmware ms, host ms when it arrived)
        self._last_rx_ms = 0.0
        self._last_hb_ms = 0.0
        self._write_lock = threading.Lock()
        self._cmd_lock = threading.Lock()
        self._state_lock = threading.Lock()
        self._answers: queue.Queue[tuple[int, P.Message]] = queue.Queue()  # (seq, ACK or NACK)
        self._reports: queue.Queue[P.Message] = queue.Queue()  # HELLO, STATUS, CONFIG
        self._hello_seen = threading.Event()
        self._any_rx = threading.Event()
        self._reader: threading.Thread | None = None
        self._keeper: threading.Thread | None = None

    # --- opening and closing -----------------------------------------------------------------

    @property
    def up(self) -> bool:
        """True while the link is up (HELLO received and checked, nothing lost since)."""
        return self._up

    def open(self) -> P.Hello:
        """Open the port, wait for HELLO (asking with HELLO_REQ if none comes), check the schema; start the threads."""
        self._closing = False
        hello = self._connect()
        if self._keeper is None:
            self._keeper = threading.Thread(target=self._keep, name="seagr-link-keeper", daemon=True)
            self._keeper.start()
        return hello

    def close(self) -> None:
        """Stop the threads and close the port."""
        self._closing = True
        self._drop_port("closed by the host", announce=False)
        for t in (self._reader, self._keeper):
            if t is not None and t is not threading.current_thread():
                t.join(1.0)
        self._reader = self._keeper = None

    def __enter__(self) -> Link:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _connect(self, back_after_s: float | None = None) -> P.Hello:
        """One attempt: open the port, send a lone delimiter, wait for a HELLO with our schema."""
        try:
            ser = self._serial_factory(self.port, self.baud)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise PortDown(ports.open_error(self.port, exc)) from None
        with self._state_lock:
            if self._closing and self._keeper is not None and threading.current_thread() is self._keeper:
                ser.close()
                raise LinkDown("closed by the host")
            self._ser = ser
            self._fw_seq = None
            self._fw_clock = None
            self._hello_seen.clear()
            self._any_rx.clear()
            self.hello = None
        self._reader = threading.Thread(target=self._read_loop, args=(ser,), name="seagr-link-reader", daemon=True)
        self._reader.start()
        t0 = now_ms()
        try:
            self._write(b"\x00")  # discard whatever the board's receiver held before
            next_req = t0 + FIRST_HELLO_REQ_MS
            deadline = t0 + self.hello_wait_ms
            while not self._hello_seen.is_set():
                now = now_ms()
                if now >= deadline:
                    raise PortDown(ports.PortError(self.port, "not_seagr", f"no HELLO within {self.hello_wait_ms} ms"))
                if now >= next_req or (self._any_rx.is_set() and now >= t0 + 50):
                    self._any_rx.clear()
                    self._write(frame.encode_message(P.HelloReq(), self._next_seq()))
                    self.stats.hello_reqs += 1
                    next_req = now + HELLO_REQ_EVERY_MS
                self._hello_seen.wait(min(0.05, max(0.0, (min(next_req, deadline) - now) / 1000.0)))
            hello = self.hello
            assert hello is not None
            self._check_hello(hello)
        except LinkError:
            self._drop_port("open failed", announce=False)
            raise
        with self._state_lock:
            self._up = True
            self._last_rx_ms = now_ms()
            self._last_hb_ms = 0.0
        reason = f"HELLO after {now_ms() - t0:.0f} ms"
        if back_after_s is not None:
            reason = f"board back after {back_after_s:.1f} s ({reason})"
        self._emit(LinkEvent("up", now_ms(), hello=hello, reason=reason))
        return hello

    @staticmethod
    def _check_hello(hello: P.Hello) -> None:
        """Refuse a firmware built from another protocol definition."""
        if hello.schema_hash != P.SCHEMA_HASH or hello.proto_version != P.PROTO_VERSION:
            detail = ("" if hello.proto_version == P.PROTO_VERSION
                      else f" (protocol version {hello.proto_version}, host {P.PROTO_VERSION})")
            raise SchemaMismatch(hello.schema_hash, P.SCHEMA_HASH, detail)

    def _drop_port(self, reason: str, announce: bool = True) -> None:
        """Close the port and mark the link down."""
        with self._state_lock:
            ser, self._ser = self._ser, None
            was_up, self._up = self._up, False
        if ser is not None:
            try:
                ser.close()
            except (serial.SerialException, OSError):
                pass
        if was_up and announce:
            self._down_since = self._last_notice_ms = now_ms()
            self._emit(LinkEvent("down", now_ms(), reason=(f"board lost, reconnecting... ({reason})" if self.reconnect
                                                           else f"board lost ({reason})")))

    # --- threads ------------------------------------------------------------------------------

    def _read_loop(self, ser: Any) -> None:
        """Read frames from one open port until it closes; dispatch each."""
        decoder = frame.Decoder()
        while not self._closing and self._ser is ser:
            try:
                data = ser.read(max(1, ser.in_waiting))
            except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
                if self._ser is ser:
                    self._drop_port(f"port lost: {exc}")
                return
            if not data:
                continue
            for item in decoder.feed(data):
                if isinstance(item, frame.RxError):
                    self.stats.rx_errors[item.name.lower()] += 1
                else:
                    self._dispatch(item)

    def _dispatch(self, fr: frame.Frame) -> None:
        """Route one intact firmware frame: answers to the waiting command, reports to their waiter, events out."""
        try:
            msg = fr.message()
        except ValueError:
            self.stats.rx_errors["bad_message"] += 1
            return
        if msg.FROM == "host":
            self.stats.rx_errors["host_message"] += 1
            return
        self.stats.rx_frames += 1
        self._last_rx_ms = now_ms()
        fw_ms = getattr(msg, "uptime_ms", None) if not isinstance(msg, P.Event) else msg.time_ms
        if fw_ms is not None:
            self._fw_clock = (fw_ms, self._last_rx_ms)
        if self._fw_seq is not None:
            gap = (fr.seq - self._fw_seq - 1) & 0xFF
            if gap and not isinstance(msg, P.Hello):
                self.stats.rx_lost += gap
        self._fw_seq = fr.seq
        self._any_rx.set()
        if isinstance(msg, (P.Ack, P.Nack)):
            self._answers.put((msg.acked_seq, msg))
        elif isinstance(msg, P.Hello):
            first = not self._hello_seen.is_set()
            self.hello = msg
            self._hello_seen.set()
            self._reports.put(msg)
            if not first and self._up:
                try:
                    self._check_hello(msg)
                    self._emit(LinkEvent("reset", now_ms(), hello=msg, reason="the board sent HELLO again"))
                except SchemaMismatch as exc:
                    self._drop_port(f"the board came back with another schema: {exc}")
        elif isinstance(msg, P.Event):
            self._emit(LinkEvent("event", now_ms(), event=msg))
        elif isinstance(msg, (P.Status, P.Config)):
            self._reports.put(msg)

    def _emit(self, ev: LinkEvent) -> None:
        """Put an item on the event stream and call the callback."""
        self.events.put(ev)
        if self.on_event is not None:
            self.on_event(ev)

    def _keep(self) -> None:
        """Heartbeats while up, loss detection, and reconnection while down (said again every notice_ms)."""
        last_try = 0.0
        retry_ms = RECONNECT_EVERY_MS
        while not self._closing:
            time.sleep(0.02)
            now = now_ms()
            if self._up:
                if now - self._last_rx_ms > self.lost_ms:
                    self._drop_port(f"nothing from the firmware for {now - self._last_rx_ms:.0f} ms")
                elif now - self._last_hb_ms >= self.heartbeat_ms:
                    self._last_hb_ms = now
                    try:
                        self.command(P.Heartbeat(int(now) & 0xFFFFFFFF))
                    except LinkError:
                        pass
            elif self.reconnect and not self._closing and now - last_try >= retry_ms:
                last_try = now
                since = self._down_since if self._down_since is not None else now
                try:
                    self._connect(back_after_s=(now_ms() - since) / 1000.0)
                    self.stats.reconnects += 1
                    self._down_since = None
                    retry_ms = RECONNECT_EVERY_MS
                except SchemaMismatch as exc:
                    if retry_ms != MISMATCH_RETRY_MS or now_ms() - self._last_notice_ms >= self.notice_ms:
                        self._last_notice_ms = now_ms()
                        self._emit(LinkEvent("down", now_ms(), reason=(
                            f"REFUSED, board not usable for {(now_ms() - since) / 1000:.0f} s: {exc}; "
                            f"retrying every {MISMATCH_RETRY_MS / 1000:.0f} s")))
                    retry_ms = MISMATCH_RETRY_MS
                except LinkError as exc:
                    retry_ms = RECONNECT_EVERY_MS
                    if now_ms() - self._last_notice_ms >= self.notice_ms:
                        self._last_notice_ms = now_ms()
                        self._emit(LinkEvent("down", now_ms(), reason=(
                            f"board still lost after {(now_ms() - since) / 1000:.0f} s, reconnecting... ({exc})")))

    # --- commands -----------------------------------------------------------------------------

    def _next_seq(self) -> int:
        """The next host seq, wrapping at 256."""
        seq = self._seq
        self._seq = (self._seq + 1) & 0xFF
        return seq

    def _write(self, data: bytes) -> None:
        """Write bytes to the port; LinkDown when it is gone."""
        with self._write_lock:
            ser = self._ser
            if ser is None:
                raise LinkDown(f"{self.port} is not open")
            try:
                ser.write(data)
            except (serial.SerialException, OSError) as exc:
                self._drop_port(f"write failed: {exc}")
                raise LinkDown(f"write to {self.port} failed: {exc}") from None
        self.stats.tx_frames += 1

    def command(self, msg: P.Message, reply: type[P.Message] | None = None,
                answer_ms: float | None = None) -> tuple[float, P.Message | None]:
        """Send one command, resending every retransmit_ms (or answer_ms) up to retries times until ACK or NACK.

        Returns (round trip in ms from the first transmission to the ACK, the report announced by the
        ACK when reply names its type). NackError when refused, LinkDown when never answered.
        """
        name = re.sub(r"(?<!^)(?=[A-Z])", "_", type(msg).__name__).upper()
        with self._cmd_lock:
            if self._ser is None:
                raise LinkDown(f"{self.port} is not open")
            while not self._answers.empty():
                self._answers.get_nowait()
            while not self._reports.empty():
                self._reports.get_nowait()
            seq = self._next_seq()
            wire = frame.encode_message(msg, seq)
            t0 = now_ms()
            for attempt in range(self.retries + 1):
                if attempt:
                    self.stats.retransmits += 1
                self._write(wire)
                deadline = now_ms() + (answer_ms or self.retransmit_ms)
                answer = self._wait_answer(seq, msg.ID, deadline)
                if answer is not None:
                    break
            else:
                self._drop_port(f"{name} seq {seq} unanswered after {self.retries + 1} tries")
                raise LinkDown(f"no answer to {name} (seq {seq}) after {self.retries + 1} tries, "
                               f"{self.retransmit_ms} ms apart")
            rtt_ms = now_ms() - t0
            if isinstance(answer, P.Nack):
                self.stats.nacks += 1
                raise NackError(name, seq, answer.reason)
            if reply is None:
                return rtt_ms, None
            deadline = now_ms() + REPLY_WAIT_MS
            while True:
                left = deadline - now_ms()
                if left <= 0:
                    raise LinkDown(f"{name} was acknowledged but no {reply.__name__.upper()} followed")
                try:
                    rep = self._reports.get(timeout=left / 1000.0)
                except queue.Empty:
                    continue
                if isinstance(rep, reply):
                    return rtt_ms, rep

    def _wait_answer(self, seq: int, msg_id: int, deadline_ms: float) -> P.Message | None:
        """The ACK or NACK naming seq and msg_id, or None at the deadline."""
        while True:
            left = deadline_ms - now_ms()
            if left <= 0:
                return None
            try:
                got_seq, ans = self._answers.get(timeout=left / 1000.0)
            except queue.Empty:
                return None
            if got_seq == seq and ans.acked_msg == msg_id:
                return ans

    def greet(self, culture_id: int, gesture: int, alpha_q15: int, beta_q15: int, tone: int) -> float:
        """Send GREET; the ACK round trip in ms."""
        rtt_ms, _ = self.command(P.Greet(culture_id, gesture, alpha_q15, beta_q15, tone))
        return rtt_ms

    def status(self) -> P.Status:
        """The firmware's STATUS (gate, distance, error counters)."""
        _, rep = self.command(P.StatusReq(), reply=P.Status)
        assert isinstance(rep, P.Status)
        return rep

    def config_get(self, key: int, index: int = 0) -> int:
        """One configuration value."""
        _, rep = self.command(P.ConfigGet(key, index), reply=P.Config)
        assert isinstance(rep, P.Config)
        return rep.value

    def config_set(self, key: int, index: int, value: int) -> int:
        """Change one configuration value in RAM; the value the firmware now holds."""
        if not -32768 <= value <= 32767:
            raise ValueError(f"configuration value {value} does not fit in an i16")
        _, rep = self.command(P.ConfigSet(key, index, value), reply=P.Config)
        assert isinstance(rep, P.Config)
        return rep.value

    def firmware_ms(self) -> float | None:
        """The firmware's clock now, extrapolated from its last timestamped frame; None before one arrived."""
        if self._fw_clock is None:
            return None
        fw_ms, host_ms = self._fw_clock
        return fw_ms + (now_ms() - host_ms)

    def next_event(self, timeout_s: float | None = None) -> LinkEvent | None:
        """The next item of the event stream, or None after timeout_s."""
        try:
            return self.events.get(timeout=timeout_s)
        except queue.Empty:
            return None


def describe_hello(hello: P.Hello) -> str:
    """HELLO as one line."""
    caps = [c.name.lower() for c in P.Capability if hello.capabilities & c]
    return (f"firmware {hello.fw_version >> 8}.{hello.fw_version & 0xFF}, protocol v{hello.proto_version}, "
            f"schema 0x{hello.schema_hash:08X}, {hello.culture_count} cultures, "
            f"capabilities {', '.join(caps) or 'none'}")
