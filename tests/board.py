"""One board interface for the firmware tests, on the native simulator library and on the real AVR binary under simavr (pymavlink's mavfile is the model: one object, the same calls over every transport).

How time maps on each board:
- native (tests/fwsim.py, ctypes): the core runs only inside advance(); advance(ms) runs exactly ms of virtual
  time, so a test's actions land at exact simulated instants and the board waits for the test in between.
- avr (tests/hil.py, seagr-simavr over a pty): the real ELF runs freely at `speed` times real time (0: as fast as
  simavr goes, about real time for this firmware); advance(ms) waits until the harness's simulated clock (`stats` sim_ms) has moved at least ms on,
  and an action lands when the harness reads it. Timing-critical world changes therefore go in the scenario,
  which both boards apply at its simulated times (the harness itself on avr, this driver between ticks on native).
Every wait is bounded in simulated time, never by the wall clock alone.
"""
from __future__ import annotations

import threading
import time
from typing import Callable, Protocol

from fwsim import ALLOWED, FAULT_NOECHO, FAULT_NONE, FAULT_STUCK, Sim
from hil import SERVO_JITTER_US, RawClient, Simavr, record

from seagr import _protocol as P
from seagr.board.frame import encode_message

KINDS = ("native", "avr")
FAULTS = {"none": FAULT_NONE, "noecho": FAULT_NOECHO, "stuck": FAULT_STUCK}
NEUTRAL_US = P.CONFIG_SPECS[P.ConfigKey.SERVO_NEUTRAL_US].default[P.Servo.HEAD]
NATIVE_STEP_MS = 5  # advance_until looks at the native board this often (simulated)
AVR_CLOCK_POLL_S = 0.05  # the AVR driver reads the harness's clock this often (wall clock)
AVR_WALL_MARGIN_S = 60.0  # a wait on the AVR also ends when the harness makes no progress for this long
LOOP_SANITY_US = 5000  # no loop iteration of the AVR firmware comes near this in any test run


class Board(Protocol):
    """What a firmware test may do with a board, whichever it is."""

    kind: str  # "native" or "avr"
    jitter_us: int  # how far a recorded servo pulse may be off the width the firmware commanded
    clock_slack_ms: float  # how far the firmware's clock (EVENT time_ms) may be off the board's (scenario, servo history)

    def now_ms(self) -> float:
        """Simulated milliseconds since the board started."""

    def advance(self, ms: float) -> None:
        """Let at least ms of simulated time pass (exactly ms on native)."""

    def advance_until(self, pred: Callable[[], object], limit_ms: float) -> float:
        """Run until pred() is true; the simulated ms it took (AssertionError after limit_ms)."""

    def distance(self, mm: float) -> float:
        """Put the sonar's target at mm; the simulated ms at which it moved there."""

    def walk(self, mm: float, duration_ms: float) -> None:
        """Move the target in a straight line to mm over duration_ms."""

    def estop(self, closed: bool) -> float:
        """Close or open the e-stop loop on D7; the simulated ms by which it was done."""

    def fault(self, kind: str) -> float:
        """Sonar fault none, noecho or stuck; the simulated ms by which it was done."""

    def hello(self) -> P.Hello:
        """Bring the host online (HELLO_REQ answered); from then on each firmware HEARTBEAT gets a host HEARTBEAT."""

    def write(self, data: bytes) -> None:
        """Raw bytes on the host's side of the link."""

    def send(self, msg: P.Message) -> int:
        """One host message in a frame; the seq used."""

    def request(self, msg: P.Message, timeout_ms: float = 1000) -> P.Ack | P.Nack:
        """Send msg and wait for its one ACK or NACK."""

    def recv_match(self, type=None, condition=None, blocking: bool = True, timeout_ms: float = 1000):
        """The next unread firmware message of that type (a class or tuple) for which condition(msg) holds; None on timeout."""

    def messages(self, type=None) -> list[P.Message]:
        """Every firmware message so far, optionally of one type."""

    def events(self, kind: int | None = None) -> list[P.Event]:
        """Every EVENT so far, optionally of one kind."""

    def wait_event(self, kind: int, timeout_ms: float, condition=None) -> P.Event:
        """The first EVENT of that kind (for which condition holds) so far or within timeout_ms; AssertionError if none."""

    def status(self) -> P.Status:
        """A fresh STATUS."""

    def config_get(self, key: int, index: int = 0) -> int:
        """A configuration value."""

    def config_set(self, key: int, index: int, value: int) -> P.Ack | P.Nack:
        """Set a configuration value; the board's answer."""

    def target_history(self) -> list[tuple[float, int]]:
        """(t_ms, mm) of each move of the sonar's target (on avr as the harness traced it: moves of 10 mm or more)."""

    def record(self, label: str, **values: float) -> None:
        """Note a measured figure for make bench (the AVR's; the native board's are not the bench's)."""

    def servo_us(self, channel: int) -> int:
        """The channel's pulse width now (0: no pulses)."""

    def servo_history(self, channel: int) -> list[tuple[float, int]]:
        """(t_ms, pulse_us) of every change of the channel's pulse width so far."""

    def close(self) -> None:
        """End the run; the board's own checks (AssertionError when one fails)."""


def parse_scenario(text: str | None) -> list[tuple[float, str, list[str]]]:
    """(t_ms, command, args) of each line of a scenario (`<t_ms> <command> [args]`, # comments)."""
    out = []
    for line in (text or "").splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            t, command, *args = line.split()
            out.append((float(t), command, args))
    return out


class _HostLink:
    """What both boards share: the host's side of the link, over the list of the messages the board sent."""

    kind = ""
    jitter_us = 0
    clock_slack_ms = 0.0

    def __init__(self) -> None:
        self._seq = 0
        self._seq_lock = threading.Lock()
        self._cursor = 0
        self.host_online = False

    # --- provided by each board
    def _messages(self) -> list[P.Message]:
        raise NotImplementedError

    def _diagnosis(self) -> str:
        """What else a failed wait should say."""
        return ""

    def write(self, data: bytes) -> None:
        raise NotImplementedError

    def advance_until(self, pred, limit_ms: float) -> float:
        raise NotImplementedError

    # --- the link
    def _next_seq(self) -> int:
        with self._seq_lock:
            seq = self._seq
            self._seq = (self._seq + 1) & 0xFF
        return seq

    def send(self, msg: P.Message) -> int:
        seq = self._next_seq()
        self.write(encode_message(msg, seq))
        return seq

    def messages(self, type=None) -> list[P.Message]:
        return [m for m in self._messages() if type is None or isinstance(m, type)]

    def events(self, kind: int | None = None) -> list[P.Event]:
        return [m for m in self._messages() if isinstance(m, P.Event) and (kind is None or m.event == kind)]

    def _first(self, type, condition, start: int = 0):
        """The first message from index start on that matches, or None."""
        for m in self._messages()[start:]:
            if (type is None or isinstance(m, type)) and (condition is None or condition(m)):
                return m
        return None

    def wait_for(self, type=None, condition=None, timeout_ms: float = 1000, start: int = 0):
        """The first message (from index start on) of that type for which condition holds; AssertionError if none in time."""
        found = []

        def seen() -> bool:
            m = self._first(type, condition, start)
            if m is not None:
                found.append(m)
            return bool(found)

        try:
            self.advance_until(seen, timeout_ms)
        except AssertionError:
            names = [P.EventKind(m.event).name if isinstance(m, P.Event) else m.__class__.__name__
                     for m in self._messages()[-12:]]
            raise AssertionError(f"{self.kind}: no {getattr(type, '__name__', type)} matching within {timeout_ms} ms "
                                 f"of simulated time; the last messages: {names}{self._diagnosis()}") from None
        return found[0]

    def wait_event(self, kind: int, timeout_ms: float, condition=None) -> P.Event:
        try:
            return self.wait_for(P.Event, lambda m: m.event == kind and (condition is None or condition(m)), timeout_ms)
        except AssertionError as exc:
            raise AssertionError(f"{P.EventKind(kind).name}: {exc}") from None

    def recv_match(self, type=None, condition=None, blocking: bool = True, timeout_ms: float = 1000):
        found = []

        def take() -> bool:
            msgs = self._messages()
            while self._cursor < len(msgs) and not found:
                m = msgs[self._cursor]
                self._cursor += 1
                if (type is None or isinstance(m, type)) and (condition is None or condition(m)):
                    found.append(m)
            return bool(found)

        if take() or not blocking:
            return found[0] if found else None
        try:
            self.advance_until(take, timeout_ms)
        except AssertionError:
            return None
        return found[0]

    def request(self, msg: P.Message, timeout_ms: float = 1000) -> P.Ack | P.Nack:
        start = len(self._messages())
        seq = self.send(msg)
        return self.wait_for((P.Ack, P.Nack), lambda m: m.acked_seq == seq and m.acked_msg == msg.ID, timeout_ms, start)

    def _report(self, msg: P.Message, reply: type, condition=None, timeout_ms: float = 1000):
        """Send msg; the report of type reply that follows its ACK (AssertionError on a NACK)."""
        start = len(self._messages())
        answer = self.request(msg, timeout_ms)
        assert isinstance(answer, P.Ack), f"{msg} answered {answer}"
        return self.wait_for(reply, condition, timeout_ms, self._messages().index(answer, start) + 1)

    def hello(self) -> P.Hello:
        hello = self._report(P.HelloReq(), P.Hello)
        self.host_online = True
        return hello

    def status(self) -> P.Status:
        return self._report(P.StatusReq(), P.Status)

    def config_get(self, key: int, index: int = 0) -> int:
        return self._report(P.ConfigGet(key, index), P.Config, lambda m: (m.key, m.index) == (key, index)).value

    def config_set(self, key: int, index: int, value: int) -> P.Ack | P.Nack:
        start = len(self._messages())
        answer = self.request(P.ConfigSet(key, index, value))
        if isinstance(answer, P.Ack):  # accepted: the CONFIG report with the value in force follows the ACK
            after = self._messages().index(answer, start) + 1
            self.wait_for(P.Config, lambda m: (m.key, m.index) == (key, index), 1000, after)
        return answer

    def _heartbeat_answer(self, msg: P.Message) -> None:
        """While the host is online, a firmware HEARTBEAT is answered with the host's."""
        if self.host_online and isinstance(msg, P.Heartbeat):
            self.send(P.Heartbeat(msg.uptime_ms))


class NativeBoard(_HostLink):
    """The portable core on the simulated board (build/native/libseagr_sim.so): one per process at a time (its state is static)."""

    kind = "native"
    jitter_us = 0
    clock_slack_ms = 0.0  # one clock: the core's is the simulation's

    def __init__(self, scenario: str | None = None, *, speed: float | None = None, label: str = "",
                 clock_offset_us: int = 0, sanitized: bool = False) -> None:
        super().__init__()
        del speed, label  # the AVR board's: virtual time needs no pacing, and the bench's figures are the AVR's
        self.sim = Sim(sanitized=sanitized, clock_offset_us=clock_offset_us, empty_boot_ms=0)
        self._script = parse_scenario(scenario)
        self._next = 0
        self._answered = 0  # firmware frames looked at for heartbeats
        self._target: list[tuple[float, int]] = []
        self._apply_due()
        self.wait_for(P.Hello, timeout_ms=50)

    def _messages(self) -> list[P.Message]:
        return [r.msg for r in self.sim.frames]

    def now_ms(self) -> float:
        return self.sim.now_us / 1000

    def _apply_due(self) -> None:
        """Apply the scenario's commands that are due by now."""
        while self._next < len(self._script) and self._script[self._next][0] * 1000 <= self.sim.now_us:
            _, command, args = self._script[self._next]
            self._next += 1
            self._apply(command, args)

    def _apply(self, command: str, args: list[str]) -> None:
        if command == "distance":
            self.distance(float(args[0]))
        elif command == "walk":
            self.sim.walk(float(args[0]), int(args[1]))
        elif command == "fault":
            self.sim.fault(FAULTS[args[0]])
        elif command == "estop":
            self.sim.estop(args[0] == "closed")
        else:
            raise ValueError(f"scenario command {command!r} is not one the native board drives")

    def advance(self, ms: float) -> None:
        end_us = self.sim.now_us + round(ms * 1000)
        while self.sim.now_us < end_us:
            step_us = min(end_us, self.sim.now_us + 10_000)
            if self._next < len(self._script):
                step_us = min(step_us, max(self.sim.now_us + 1, round(self._script[self._next][0] * 1000)))
            self.sim.advance_us(step_us - self.sim.now_us)
            for r in self.sim.frames[self._answered:]:
                self._heartbeat_answer(r.msg)
            self._answered = len(self.sim.frames)
            self._apply_due()

    def advance_until(self, pred, limit_ms: float) -> float:
        start = self.sim.now_us
        while not pred():
            if (self.sim.now_us - start) / 1000 >= limit_ms:
                raise AssertionError(f"native: condition not reached within {limit_ms} ms of simulated time")
            self.advance(NATIVE_STEP_MS)
        return (self.sim.now_us - start) / 1000

    def write(self, data: bytes) -> None:
        self.sim.feed(data)

    def distance(self, mm: float) -> float:
        self.sim.distance(mm)
        self._target.append((self.now_ms(), round(mm)))
        return self.now_ms()

    def target_history(self) -> list[tuple[float, int]]:
        return list(self._target)

    def record(self, label: str, **values: float) -> None:
        pass

    def walk(self, mm: float, duration_ms: float) -> None:
        self.sim.walk(mm, int(duration_ms))

    def estop(self, closed: bool) -> float:
        self.sim.estop(closed)
        return self.now_ms()

    def fault(self, kind: str) -> float:
        self.sim.fault(FAULTS[kind])
        return self.now_ms()

    def servo_us(self, channel: int) -> int:
        return self.sim.servo_us(channel)

    def servo_history(self, channel: int) -> list[tuple[float, int]]:
        return [(t / 1000, us) for t, ch, us in self.sim.servo_events if ch == channel]

    def close(self) -> None:
        """Every gate transition was an allowed one and the simulated HAL saw no misuse."""
        state = P.GateState.IDLE
        for _, frm, to in self.sim.transitions:
            assert frm == state, f"transition log broken at {frm}->{to}"
            assert to in ALLOWED[frm], f"forbidden transition {P.GateState(frm).name} -> {P.GateState(to).name}"
            state = to
        problems = {k: self.sim.problem(k) for k in ("refused_transition", "servo_out_of_range", "trigger_too_soon")}
        assert problems == dict.fromkeys(problems, 0), problems


class AvrBoard(_HostLink):
    """The real AVR binary on simavr (build/avr/seagr-simavr running build/avr/seagr.elf), reached over its pty."""

    kind = "avr"
    jitter_us = SERVO_JITTER_US
    clock_slack_ms = 3.0  # millis() counts Timer0 overflows (1.024 ms, catching up by 2) from the reset vector

    def __init__(self, scenario: str | None = None, *, speed: float = 1.0, label: str = "",
                 trace_uart: bool = False) -> None:
        super().__init__()
        self.speed = speed
        self.sim = Simavr(scenario, speed=speed, trace_uart=trace_uart, label=label)
        self._msgs: list[P.Message] = []
        self._lock = threading.Lock()
        try:
            self.port = RawClient(self.sim.pty, on_frame=self._on_frame)  # the open resets the board: t = 0
            self.wait_for(P.Hello, timeout_ms=1000)
        except BaseException:
            self.sim.close()
            raise

    def _on_frame(self, _frame, msg: P.Message) -> None:
        """On the port's reader thread: keep the message, answer a heartbeat."""
        with self._lock:
            self._msgs.append(msg)
        self._heartbeat_answer(msg)

    def _messages(self) -> list[P.Message]:
        with self._lock:
            return list(self._msgs)

    def now_ms(self) -> float:
        return self.sim.sim_ms()

    def advance(self, ms: float) -> None:
        self._wait(lambda: False, self.now_ms() + ms)

    def advance_until(self, pred, limit_ms: float) -> float:
        start_ms = self.now_ms()
        done_ms = self._wait(pred, start_ms + limit_ms)
        if done_ms is None:
            raise AssertionError(f"avr: condition not reached within {limit_ms} ms of simulated time")
        return done_ms - start_ms

    def _wait(self, pred, end_ms: float) -> float | None:
        """Look at pred every 10 ms and at the harness's clock every 50 ms (wall) until pred holds (the simulated
        ms then) or the clock passes end_ms (None); a harness whose clock stops for a minute fails the test."""
        now_ms, moved = self.now_ms(), time.monotonic()
        next_clock = moved + AVR_CLOCK_POLL_S
        while not pred():
            if time.monotonic() >= next_clock:
                seen_ms = self.now_ms()
                if seen_ms > now_ms:
                    now_ms, moved = seen_ms, time.monotonic()
                if now_ms >= end_ms:
                    return now_ms if pred() else None
                assert time.monotonic() - moved < AVR_WALL_MARGIN_S, "seagr-simavr's clock stopped"
                next_clock = time.monotonic() + AVR_CLOCK_POLL_S
            time.sleep(0.01)
        return self.now_ms()

    def write(self, data: bytes) -> None:
        self.port.write(data)

    def _command(self, line: str) -> float:
        """A control command; the simulated ms by which the harness had done it (its next `stats` answer)."""
        self.sim.send(line)
        return self.now_ms()

    def distance(self, mm: float) -> float:
        before = self.sim.target_series()
        done_ms = self._command(f"distance {mm:g}")
        if before and abs(mm - before[-1][1]) < 10:  # the trace notes moves of 10 mm or more
            return done_ms
        traced = [t for t, d in self.sim.target_series()[len(before):] if d == round(mm)]
        return float(traced[0]) if traced else done_ms

    def walk(self, mm: float, duration_ms: float) -> None:
        self.sim.send(f"walk {mm:g} {duration_ms:g}")

    def target_history(self) -> list[tuple[float, int]]:
        return [(float(t), mm) for t, mm in self.sim.target_series()]

    def record(self, label: str, **values: float) -> None:
        record(label, **values)

    def _diagnosis(self) -> str:
        errors = self.port.read_errors[-3:] + self.sim.simulator.errors[-3:] + self.sim.run.errors[-3:]
        return f"; the port and the harness said {errors}" if errors else ""

    def estop(self, closed: bool) -> float:
        return self._command(f"estop {'closed' if closed else 'open'}")

    def fault(self, kind: str) -> float:
        return self._command(f"fault {kind}")

    def servo_us(self, channel: int) -> int:
        series = self.sim.servo_series(channel)
        return series[-1][1] if series else 0

    def servo_history(self, channel: int) -> list[tuple[float, int]]:
        return [(float(t), us) for t, us in self.sim.servo_series(channel)]

    def close(self) -> None:
        """No servo pulse over 2.5 ms and no joint faster than the slew limit (tests/hil.py's checks); no loop
        iteration anywhere near blocking (a generous bound: the 1 ms target is the bench's)."""
        self.host_online = False
        self.port.close()
        run = self.sim.close()
        assert run.measures.get("loop_max_us", 0) <= LOOP_SANITY_US, f"a loop iteration took {run.measures['loop_max_us']} us"


def open_board(kind: str, scenario: str | None = None, **options) -> NativeBoard | AvrBoard:
    """A started board of that kind (options: speed and label for avr, clock_offset_us for native)."""
    if kind == "native":
        options.pop("trace_uart", None)
        return NativeBoard(scenario, **options)
    options.pop("clock_offset_us", None)
    return AvrBoard(scenario, **options)


def excursion_us(board: Board, channel: int, t0_ms: float = 0, t1_ms: float | None = None,
                 neutral_us: int = NEUTRAL_US) -> int:
    """The largest |pulse - neutral| on a channel in [t0_ms, t1_ms]."""
    return max((abs(us - neutral_us) for t, us in board.servo_history(channel)
                if t >= t0_ms and (t1_ms is None or t <= t1_ms) and us), default=0)
