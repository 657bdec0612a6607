"""The host's link to the board (protocol/PROTOCOL.md), owned by one asyncio loop: open, HELLO and schema check, heartbeats, ACK/NACK with retransmission, reconnection said out loud, events to a callback."""
from __future__ import annotations

import asyncio
import re
import threading
from collections import Counter, deque
from dataclasses import dataclass, field
from typing import Any, Callable

import serial

from .. import _protocol as P
from . import frame, ports
from .port import Port, WriteFailed, open_serial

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
KEEP_EVERY_MS = 20  # how often the keeper looks at the link (heartbeat due, board silent, reconnection due)
STALL_MS = 200  # a keeper's look this late means the loop was held up: the board's silence is not judged then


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


class Superseded(LinkError):
    """A command still waiting for its answer was given up for a STOP (the board may or may not have run it)."""


class WrongThread(RuntimeError):
    """A call into the Link from a thread other than its loop's: a bug (other threads hand work to the loop)."""


@dataclass(frozen=True)
class LinkEvent:
    """One item of the event stream: an EVENT from the board, or a change of the link itself."""

    kind: str  # "event", "up", "down" (also repeated while it stays down) or "reset" (the board rebooted while connected)
    host_ms: float  # host monotonic clock, milliseconds
    board_event: P.Event | None = None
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
    callback_errors: int = 0  # a consumer's on_event / on_answer raised (the link went on)
    last_callback_error: str | None = None


def now_ms() -> float:
    """The host's monotonic clock in milliseconds (the loop's clock)."""
    import time
    return time.monotonic() * 1000.0


def msg_name(msg: P.Message) -> str:
    """A message's wire name (STATUS_REQ for StatusReq)."""
    return re.sub(r"(?<!^)(?=[A-Z])", "_", type(msg).__name__).upper()


def describe_hello(hello: P.Hello) -> str:
    """HELLO as one line."""
    caps = [c.name.lower() for c in P.Capability if hello.capabilities & c]
    return (f"firmware {hello.fw_version >> 8}.{hello.fw_version & 0xFF}, protocol v{hello.proto_version}, "
            f"schema 0x{hello.schema_hash:08X}, {hello.culture_count} cultures, "
            f"capabilities {', '.join(caps) or 'none'}")


class FirmwareClock:
    """The firmware's clock as last seen, readable from any thread (the demo's camera shows the scene at its time)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._seen: tuple[int, float] | None = None  # (firmware ms, host ms when it arrived)

    def seen(self, fw_ms: int, host_ms: float) -> None:
        """A timestamped frame arrived."""
        with self._lock:
            self._seen = (fw_ms, host_ms)

    def forget(self) -> None:
        """A new connection: the board's clock started again."""
        with self._lock:
            self._seen = None

    def now_ms(self) -> float | None:
        """The firmware's clock now, extrapolated from its last timestamped frame; None before one arrived."""
        with self._lock:
            seen = self._seen
        return None if seen is None else seen[0] + (now_ms() - seen[1])


class _Turn:
    """Whose command goes next: one in flight at a time, in the order asked, except that a STOP goes before every
    command still waiting (and the link gives up the one in flight for it)."""

    def __init__(self) -> None:
        self._busy = False
        self._waiting: deque[asyncio.Future[None]] = deque()

    async def take(self, urgent: bool) -> None:
        """Wait for the turn (urgent: before every other waiter)."""
        if not self._busy and not self._waiting:
            self._busy = True
            return
        fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        if urgent:
            self._waiting.appendleft(fut)
        else:
            self._waiting.append(fut)
        try:
            await fut
        except asyncio.CancelledError:
            if fut.done() and not fut.cancelled():
                self.give()  # the turn was ours already: pass it on
            elif fut in self._waiting:
                self._waiting.remove(fut)
            raise

    def give(self) -> None:
        """The command is done: the next waiter's turn."""
        while self._waiting:
            fut = self._waiting.popleft()
            if not fut.done():
                fut.set_result(None)
                return
        self._busy = False


class Link:
    """A connection to the firmware over a serial port, owned by the asyncio loop that opened it.

    Every method is called on that loop's thread (WrongThread otherwise); other threads hand their work to the
    loop (seagr.session's Session.call, or BlockingLink). One command is in flight at a time (the firmware
    remembers only the last one for its duplicate check); the others wait their turn in order.
    """

    def __init__(self, port: str, *, baud: int = P.BAUD, hello_wait_ms: int = P.HELLO_WAIT_MS,
                 heartbeat_ms: int = P.HEARTBEAT_MS, retransmit_ms: int = P.RETRANSMIT_MS,
                 retries: int = P.RETRIES, lost_ms: int = P.HOST_LOST_MS, reconnect: bool = True,
                 notice_ms: int = NOTICE_EVERY_MS, on_event: Callable[[LinkEvent], None] | None = None) -> None:
        self.port, self.baud = port, baud
        self.hello_wait_ms, self.heartbeat_ms = hello_wait_ms, heartbeat_ms
        self.retransmit_ms, self.retries, self.lost_ms = retransmit_ms, retries, lost_ms
        self.reconnect, self.notice_ms = reconnect, notice_ms
        self.on_event = on_event
        self.stats = LinkStats()
        self.hello: P.Hello | None = None
        self.fw_clock = FirmwareClock()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._owner: int | None = None
        self._port: Port | None = None
        self._decoder = frame.Decoder()
        self._up = False
        self._closing = False
        self._seq = 0
        self._fw_seq: int | None = None
        self._last_rx_ms = 0.0
        self._last_hb_ms = 0.0
        self._down_since: float | None = None
        self._last_notice_ms = 0.0
        self._turn = _Turn()  # one command in flight; STOP first
        self._in_flight: str | None = None  # the name of the command in flight
        self._answer: tuple[int, int, Callable[[P.Message, float], None] | None, asyncio.Future[P.Message]] | None = None
        # the answer awaited: (seq, msg id, on_answer called as it arrives, future)
        self._sent_ms = 0.0  # when the command awaited was first transmitted
        self._report: tuple[type, asyncio.Future[P.Message]] | None = None  # the report an ACK announces
        self._hello_wait: asyncio.Future[P.Hello] | None = None
        self._any_rx = False
        self._keeper: asyncio.Task[None] | None = None
        self._heartbeat: asyncio.Task[Any] | None = None

    # --- the owner ----------------------------------------------------------------------------

    def _check(self) -> None:
        """Calls come from the owning loop's thread only (the first call on a running loop takes ownership)."""
        me = threading.get_ident()
        if self._owner is None:
            self._loop = asyncio.get_running_loop()
            self._owner = me
        elif me != self._owner:
            raise WrongThread(f"Link({self.port}) called from thread {threading.current_thread().name}, not from its "
                              "loop's: hand the call to the session's loop")

    @property
    def up(self) -> bool:
        """True while the link is up (HELLO received and checked, nothing lost since); readable from any thread."""
        return self._up

    def firmware_ms(self) -> float | None:
        """The firmware's clock now (from any thread: it reads fw_clock)."""
        return self.fw_clock.now_ms()

    # --- opening and closing -----------------------------------------------------------------

    async def open(self) -> P.Hello:
        """Open the port, wait for HELLO (asking with HELLO_REQ if none comes), check the schema; start the keeper."""
        self._check()
        self._closing = False
        hello = await self._connect()
        if self._keeper is None:
            self._keeper = asyncio.get_running_loop().create_task(self._keep(), name="seagr-link-keeper")
            self._keeper.add_done_callback(self._keeper_ended)
        return hello

    def _keeper_ended(self, task: asyncio.Task[None]) -> None:
        """The keeper ends only at close(); any other end (a bug) is said as the link going down."""
        if task.cancelled() or self._closing:
            return
        exc = task.exception()
        self._drop_port(f"the link's keeper failed: {type(exc).__name__}: {exc}" if exc else "the link's keeper ended")

    async def close(self) -> None:
        """Stop the keeper and close the port."""
        self._check()
        self._closing = True
        for task in (self._keeper, self._heartbeat):
            if task is not None and task is not asyncio.current_task():
                task.cancel()
                await asyncio.gather(task, return_exceptions=True)  # whatever it ended with, the port is closed next
        self._keeper = self._heartbeat = None
        self._drop_port("closed by the host", announce=False)

    async def _connect(self, back_after_s: float | None = None) -> P.Hello:
        """One attempt: open the port, send a lone delimiter, wait for a HELLO with our schema."""
        try:
            ser = open_serial(self.port, self.baud)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise PortDown(ports.open_error(self.port, exc)) from None
        loop = asyncio.get_running_loop()
        self._fw_seq = None
        self.fw_clock.forget()
        self.hello = None
        self._decoder = frame.Decoder()
        self._any_rx = False
        self._hello_wait = loop.create_future()
        self._port = Port(ser, loop, self._on_data, lambda why: self._drop_port(why))
        t0 = now_ms()
        try:
            self._write(b"\x00")  # discard whatever the board's receiver held before
            next_req = t0 + FIRST_HELLO_REQ_MS
            deadline = t0 + self.hello_wait_ms
            while not self._hello_wait.done():
                now = now_ms()
                if now >= deadline:
                    raise PortDown(ports.PortError(self.port, "not_seagr", f"no HELLO within {self.hello_wait_ms} ms"))
                if self._port is None:
                    raise LinkDown(f"{self.port} went away while waiting for HELLO")
                if now >= next_req or (self._any_rx and now >= t0 + 50):
                    self._any_rx = False
                    self._write(frame.encode_message(P.HelloReq(), self._next_seq()))
                    self.stats.hello_reqs += 1
                    next_req = now + HELLO_REQ_EVERY_MS
                await asyncio.wait((self._hello_wait,), timeout=min(0.05, max(0.0, (min(next_req, deadline) - now) / 1000.0)))
            hello = self._hello_wait.result()
            self._check_hello(hello)
        except BaseException:  # a refusal, or the open cancelled by close(): the port is closed again
            self._drop_port("open failed", announce=False)
            raise
        finally:
            self._hello_wait = None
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
        """Close the port and mark the link down; whoever waits for an answer learns it now."""
        port, self._port = self._port, None
        was_up, self._up = self._up, False
        if port is not None:
            port.close()
        for waiting in (self._answer, self._report):
            if waiting is not None and not waiting[-1].done():
                waiting[-1].set_exception(LinkDown(f"{self.port}: {reason}"))
        if was_up and announce:
            self._down_since = self._last_notice_ms = now_ms()
            self._emit(LinkEvent("down", now_ms(), reason=(f"board lost, reconnecting... ({reason})" if self.reconnect
                                                           else f"board lost ({reason})")))

    # --- receiving ----------------------------------------------------------------------------

    def _on_data(self, data: bytes) -> None:
        """Bytes from the port: each intact frame dispatched, each bad one counted."""
        for item in self._decoder.feed(data):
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
            self.fw_clock.seen(fw_ms, self._last_rx_ms)
        if self._fw_seq is not None:
            gap = (fr.seq - self._fw_seq - 1) & 0xFF
            if gap and not isinstance(msg, P.Hello):
                self.stats.rx_lost += gap
        self._fw_seq = fr.seq
        self._any_rx = True
        if isinstance(msg, (P.Ack, P.Nack)):
            if self._answer is not None:
                seq, msg_id, on_answer, fut = self._answer
                if msg.acked_seq == seq and msg.acked_msg == msg_id and not fut.done():
                    if on_answer is not None:
                        try:  # now, before the frames after it (a gesture's EVENT follows its GREET's ACK)
                            on_answer(msg, now_ms() - self._sent_ms)
                        except Exception as exc:  # the waiter's own bug must not lose the frames behind the answer
                            self._callback_failed("on_answer", exc)
                    fut.set_result(msg)
            return
        if self._report is not None and isinstance(msg, self._report[0]) and not self._report[1].done():
            self._report[1].set_result(msg)
        if isinstance(msg, P.Hello):
            first = self.hello is None
            self.hello = msg
            if self._hello_wait is not None and not self._hello_wait.done():
                self._hello_wait.set_result(msg)
            if not first and self._up:
                try:
                    self._check_hello(msg)
                    self._emit(LinkEvent("reset", now_ms(), hello=msg, reason="the board sent HELLO again"))
                except SchemaMismatch as exc:
                    self._drop_port(f"the board came back with another schema: {exc}")
        elif isinstance(msg, P.Event):
            self._emit(LinkEvent("event", now_ms(), board_event=msg))

    def _emit(self, ev: LinkEvent) -> None:
        """Hand an item of the event stream to the callback (on the loop); its failure is counted, never raised here."""
        if self.on_event is not None:
            try:
                self.on_event(ev)
            except Exception as exc:  # a bug in the consumer must not end the keeper or drop the frames behind
                self._callback_failed("on_event", exc)

    def _callback_failed(self, which: str, exc: Exception) -> None:
        """A consumer's callback raised: counted and remembered (stats), the link goes on."""
        self.stats.callback_errors += 1
        self.stats.last_callback_error = f"{which}: {type(exc).__name__}: {exc}"

    # --- the keeper: heartbeats, loss, reconnection --------------------------------------------

    async def _keep(self) -> None:
        """Heartbeats while up, loss detection, and reconnection while down (said again every notice_ms)."""
        last_try = 0.0
        retry_ms = RECONNECT_EVERY_MS
        last_look = now_ms()
        while not self._closing:
            await asyncio.sleep(KEEP_EVERY_MS / 1000.0)
            now = now_ms()
            stalled = now - last_look > STALL_MS  # the loop itself was held up: the port's bytes are read first
            last_look = now
            if self._up:
                if now - self._last_rx_ms > self.lost_ms and not stalled:
                    self._drop_port(f"nothing from the firmware for {now - self._last_rx_ms:.0f} ms")
                elif now - self._last_hb_ms >= self.heartbeat_ms and (self._heartbeat is None or self._heartbeat.done()):
                    self._last_hb_ms = now
                    self._heartbeat = asyncio.get_running_loop().create_task(self._beat(now))
            elif self.reconnect and now - last_try >= retry_ms:
                last_try = now
                since = self._down_since if self._down_since is not None else now
                try:
                    await self._connect(back_after_s=(now_ms() - since) / 1000.0)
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

    async def _beat(self, now: float) -> None:
        """One heartbeat (a lost one shows as the link going down, said by whoever notices)."""
        try:
            await self.command(P.Heartbeat(int(now) & 0xFFFFFFFF))
        except LinkError:
            pass

    # --- commands -----------------------------------------------------------------------------

    def _next_seq(self) -> int:
        """The next host seq, wrapping at 256."""
        seq = self._seq
        self._seq = (self._seq + 1) & 0xFF
        return seq

    def _write(self, data: bytes) -> None:
        """Write bytes to the port; LinkDown when it is gone."""
        if self._port is None:
            raise LinkDown(f"{self.port} is not open")
        try:
            self._port.write(data)
        except WriteFailed as exc:
            self._drop_port(str(exc))
            raise LinkDown(f"write to {self.port} failed: {exc}") from None
        self.stats.tx_frames += 1

    def send_raw(self, data: bytes) -> None:
        """Write bytes as they are (tests: noise, a frame sent twice)."""
        self._check()
        self._write(data)

    async def command(self, msg: P.Message, reply: type[P.Message] | None = None, answer_ms: float | None = None,
                      on_answer: Callable[[P.Message, float], None] | None = None) -> tuple[float, P.Message | None]:
        """Send one command, resending every retransmit_ms (or answer_ms) up to retries times until ACK or NACK.

        Returns (round trip in ms from the first transmission to the ACK, the report announced by the
        ACK when reply names its type). NackError when refused, LinkDown when never answered. on_answer(ACK or
        NACK, round trip ms) is called the moment the answer is read, before any frame after it is dispatched.
        """
        self._check()
        name = msg_name(msg)
        urgent = isinstance(msg, P.Stop)
        if urgent and self._in_flight not in (None, "STOP"):
            # STOP cannot wait for an answer (or its report) that may take every retry: the command in flight is given up
            for waiting in (self._answer, self._report):
                if waiting is not None and not waiting[-1].done():
                    waiting[-1].set_exception(Superseded(f"{self._in_flight} given up for a STOP"))
        await self._turn.take(urgent)
        try:
            if self._port is None:
                raise LinkDown(f"{self.port} is not open")
            if not self._up:
                raise LinkDown(f"{self.port}: the board has not said HELLO (yet)")
            self._in_flight = name
            loop = asyncio.get_running_loop()
            seq = self._next_seq()
            wire = frame.encode_message(msg, seq)
            answer_fut: asyncio.Future[P.Message] = loop.create_future()
            report_fut: asyncio.Future[P.Message] | None = loop.create_future() if reply is not None else None
            self._answer = (seq, msg.ID, on_answer, answer_fut)
            self._report = (reply, report_fut) if reply is not None and report_fut is not None else None
            try:
                t0 = self._sent_ms = now_ms()
                for attempt in range(self.retries + 1):
                    if attempt:
                        self.stats.retransmits += 1
                    self._write(wire)
                    await asyncio.wait((answer_fut,), timeout=(answer_ms or self.retransmit_ms) / 1000.0)
                    if answer_fut.done():
                        break
                else:
                    self._drop_port(f"{name} seq {seq} unanswered after {self.retries + 1} tries")
                    raise LinkDown(f"no answer to {name} (seq {seq}) after {self.retries + 1} tries, "
                                   f"{self.retransmit_ms} ms apart")
                answer = answer_fut.result()
                rtt_ms = now_ms() - t0
                if isinstance(answer, P.Nack):
                    self.stats.nacks += 1
                    raise NackError(name, seq, answer.reason)
                if report_fut is None:
                    return rtt_ms, None
                await asyncio.wait((report_fut,), timeout=REPLY_WAIT_MS / 1000.0)
                if not report_fut.done():
                    raise LinkDown(f"{name} was acknowledged but no {reply.__name__.upper()} followed")
                return rtt_ms, report_fut.result()
            finally:
                self._answer = self._report = None
                self._in_flight = None
                for fut in (answer_fut, report_fut):
                    if fut is not None and fut.done() and not fut.cancelled():
                        fut.exception()  # retrieved: an answer nobody waits for any more is not an error
        finally:
            self._turn.give()

    async def greet(self, culture_id: int, gesture: int, alpha_q15: int, beta_q15: int, tone: int,
                    on_answer: Callable[[P.Message, float], None] | None = None) -> float:
        """Send GREET; the ACK round trip in ms (on_answer as for command())."""
        rtt_ms, _ = await self.command(P.Greet(culture_id, gesture, alpha_q15, beta_q15, tone), on_answer=on_answer)
        return rtt_ms

    async def status(self) -> P.Status:
        """The firmware's STATUS (gate, distance, error counters)."""
        _, rep = await self.command(P.StatusReq(), reply=P.Status)
        assert isinstance(rep, P.Status)
        return rep

    async def config_get(self, key: int, index: int = 0) -> int:
        """One configuration value."""
        _, rep = await self.command(P.ConfigGet(key, index), reply=P.Config)
        assert isinstance(rep, P.Config)
        return rep.value

    async def config_set(self, key: int, index: int, value: int) -> int:
        """Change one configuration value in RAM; the value the firmware now holds."""
        if not -32768 <= value <= 32767:
            raise ValueError(f"configuration value {value} does not fit in an i16")
        _, rep = await self.command(P.ConfigSet(key, index, value), reply=P.Config)
        assert isinstance(rep, P.Config)
        return rep.value
