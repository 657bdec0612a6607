"""ctypes wrapper of the native firmware simulator (build/native/libseagr_sim[_asan].so): the real core on a simulated board."""
from __future__ import annotations

import ctypes
import os
from dataclasses import dataclass, field
from pathlib import Path

from seagr import _protocol as P
from seagr.board.frame import Decoder, Frame, encode_message

# SEAGR_NATIVE_DIR points the tests at another build (e.g. a deliberately broken core, to see them fail).
NATIVE = Path(os.environ.get("SEAGR_NATIVE_DIR", Path(__file__).resolve().parent.parent / "build" / "native"))

FAULT_NONE, FAULT_NOECHO, FAULT_STUCK = 0, 1, 2
PROBLEMS = ("servo_out_of_range", "eeprom_write_busy", "trigger_too_soon", "rx_overrun", "refused_transition", "log_full")
CONFIG_IMAGE_BYTES = P.CONFIG_IMAGE_BYTES  # one EEPROM slot image
EEPROM_WRITE_US = 3400
FRAME_US = P.SERVO_PERIOD_US  # the servo period

G = P.GateState
# The gate's allowed transitions, written from DESIGN section 3 (and 3c's two-step greeting: done -> greeting is the
# visit's one follow-up GREET) independently of the C table in firmware/arduino/lib/seagr/seagr_gate.c that the gate
# and stateful tests check against it.
ALLOWED = {
    G.IDLE: {G.ENTERING, G.TOO_CLOSE, G.FAULT, G.STOPPED},
    G.ENTERING: {G.IDLE, G.ENGAGED, G.TOO_CLOSE, G.FAULT, G.STOPPED},
    G.ENGAGED: {G.IDLE, G.GREETING, G.TOO_CLOSE, G.FAULT, G.STOPPED},
    G.GREETING: {G.DONE, G.TOO_CLOSE, G.FAULT, G.STOPPED},
    G.DONE: {G.IDLE, G.GREETING, G.TOO_CLOSE, G.FAULT, G.STOPPED},
    G.TOO_CLOSE: {G.IDLE, G.DONE, G.STOPPED, G.FAULT},
    G.FAULT: {G.IDLE, G.DONE, G.TOO_CLOSE, G.STOPPED},
    G.STOPPED: {G.IDLE, G.DONE},
}


class _ServoEvent(ctypes.Structure):
    _fields_ = [("t_us", ctypes.c_uint64), ("channel", ctypes.c_uint32), ("pulse_us", ctypes.c_uint32)]


class _Transition(ctypes.Structure):
    _fields_ = [("t_us", ctypes.c_uint64), ("from_", ctypes.c_uint32), ("to", ctypes.c_uint32)]


@dataclass
class Received:
    """A firmware frame with the simulated time (us) at which the test read it."""

    t_us: int
    frame: Frame
    msg: P.Message


@dataclass
class Sim:
    """One simulated board. Only one per process: the core's state is static, so a new Sim powers the board on afresh."""

    sanitized: bool = False
    clock_offset_us: int = 0
    tick_us: int = 100
    # simulated time with nobody in front before the test starts: three pings after boot (35 ms apart, the
    # first at 35 ms + 25 ms timeout) must see nobody, or the board takes whoever it sees as already inside
    # (no greeting until they leave)
    empty_boot_ms: float = 150
    lib: ctypes.CDLL = field(init=False, repr=False)
    decoder: Decoder = field(init=False, repr=False)
    frames: list[Received] = field(init=False, default_factory=list)
    servo_events: list[tuple[int, int, int]] = field(init=False, default_factory=list)
    transitions: list[tuple[int, int, int]] = field(init=False, default_factory=list)
    rx_errors: list = field(init=False, default_factory=list)
    seq: int = field(init=False, default=0)

    def __post_init__(self) -> None:
        path = NATIVE / ("libseagr_sim_asan.so" if self.sanitized else "libseagr_sim.so")
        if not path.exists():
            raise FileNotFoundError(f"{path} is missing: run make test (or make {path.relative_to(NATIVE.parent.parent)})")
        self.lib = _load(path)
        self.decoder = Decoder()
        self.lib.sim_set_estop_closed(1)  # the loop is wiring outside the board: a fresh test closes it
        self.lib.sim_power_on(self.clock_offset_us, self.tick_us)
        self.advance_us(int(self.empty_boot_ms * 1000))

    # --- time and world -------------------------------------------------------------------
    @property
    def now_us(self) -> int:
        return self.lib.sim_now_us()

    def advance_ms(self, ms: float) -> None:
        """Run the board for ms of simulated time, collecting its output."""
        self.advance_us(int(ms * 1000))

    def advance_us(self, us: int) -> None:
        """Run in slices of at most 10 ms so frames get time stamps within 10 ms of their sending."""
        while us > 0:
            step = min(us, 10_000)
            self.lib.sim_advance_us(step)
            us -= step
            self._collect()

    def distance(self, mm: float) -> None:
        self.lib.sim_set_distance_mm(float(mm))

    def walk(self, mm: float, duration_ms: int) -> None:
        self.lib.sim_walk_mm(float(mm), int(duration_ms))

    def fault(self, kind: int) -> None:
        self.lib.sim_set_fault(kind)

    def reset(self) -> None:
        """Reset the board (EEPROM kept)."""
        self.lib.sim_reset()
        self.decoder = Decoder()
        self._collect()

    # --- link ---------------------------------------------------------------------------
    def feed(self, data: bytes) -> None:
        assert self.lib.sim_feed(data, len(data)) == len(data), "host byte queue full"

    def send(self, msg: P.Message, seq: int | None = None) -> int:
        """Send a host message; returns the seq used (a fresh one unless given)."""
        if seq is None:
            seq = self.seq
            self.seq = (self.seq + 1) & 0xFF
        self.feed(encode_message(msg, seq))
        return seq

    def command(self, msg: P.Message, wait_ms: float = 20, seq: int | None = None) -> list[Received]:
        """Send, run wait_ms, return the frames that came back in that time."""
        start = len(self.frames)
        self.send(msg, seq)
        self.advance_ms(wait_ms)
        return self.frames[start:]

    def answer_to(self, seq: int, msg_id: int, since: int = 0) -> list[P.Message]:
        """Every ACK/NACK naming (seq, msg_id) received from index since."""
        return [r.msg for r in self.frames[since:] if isinstance(r.msg, (P.Ack, P.Nack))
                and r.msg.acked_seq == seq and r.msg.acked_msg == msg_id]

    def events(self, kind: int | None = None, since: int = 0) -> list[P.Event]:
        return [r.msg for r in self.frames[since:] if isinstance(r.msg, P.Event) and (kind is None or r.msg.event == kind)]

    def of_type(self, cls: type, since: int = 0) -> list:
        return [r.msg for r in self.frames[since:] if isinstance(r.msg, cls)]

    def status(self) -> P.Status:
        start = len(self.frames)
        self.send(P.StatusReq())
        self.advance_ms(15)
        got = self.of_type(P.Status, start)
        assert got, "no STATUS"
        return got[-1]

    def hello(self) -> None:
        """Bring the host online: HELLO_REQ and its answer."""
        self.command(P.HelloReq(), 10)

    def run(self, ms: float, heartbeat_ms: float | None = 200) -> None:
        """Advance ms, sending a host HEARTBEAT every heartbeat_ms (None: a silent host)."""
        if heartbeat_ms is None:
            self.advance_ms(ms)
            return
        while ms > 0:
            step = min(ms, heartbeat_ms)
            self.send(P.Heartbeat(self.now_us // 1000 & 0xFFFFFFFF))
            self.advance_ms(step)
            ms -= step

    def run_until(self, predicate, limit_ms: float, step_ms: float = 5, heartbeat_ms: float | None = 200) -> float:
        """Advance in step_ms slices until predicate() holds; returns the simulated ms it took (AssertionError at limit)."""
        start = self.now_us
        last_hb = -1e18
        while (self.now_us - start) / 1000 < limit_ms:
            if predicate():
                return (self.now_us - start) / 1000
            if heartbeat_ms is not None and (self.now_us - last_hb) / 1000 >= heartbeat_ms:
                self.send(P.Heartbeat(self.now_us // 1000 & 0xFFFFFFFF))
                last_hb = self.now_us
            self.advance_ms(step_ms)
        if predicate():
            return (self.now_us - start) / 1000
        raise AssertionError(f"condition not reached within {limit_ms} ms")

    def engage(self, distance_mm: float = 1500) -> None:
        """A visitor steps into the zone and stays until the gate is engaged (host online)."""
        self.distance(distance_mm)
        self.run_until(lambda: self.gate() == P.GateState.ENGAGED, 2000)
        self.advance_ms(3)  # ZONE_ENTERED on the wire

    # --- board outputs --------------------------------------------------------------------
    def servo_us(self, channel: int) -> int:
        return self.lib.sim_servo_us(channel)

    def problem(self, name: str) -> int:
        return self.lib.sim_problem(PROBLEMS.index(name))

    def problems(self) -> dict[str, int]:
        return {name: self.problem(name) for name in PROBLEMS}

    def gate(self) -> int:
        return self.lib.sim_gate_state()

    def led(self) -> bool:
        return bool(self.lib.sim_led())

    def triggers(self) -> int:
        return self.lib.sim_triggers()

    def min_trigger_gap_us(self) -> int:
        return self.lib.sim_min_trigger_gap_us()

    def servo_writes(self) -> int:
        return self.lib.sim_servo_writes()

    def eeprom(self, addr: int) -> int:
        return self.lib.sim_eeprom_read(addr)

    def eeprom_poke(self, addr: int, value: int) -> None:
        self.lib.sim_eeprom_poke(addr, value)

    def eeprom_fail(self, fail: bool) -> None:
        self.lib.sim_eeprom_fail(int(fail))

    def eeprom_writes(self) -> int:
        """EEPROM byte writes started since power on."""
        return self.lib.sim_eeprom_writes()

    def estop(self, closed: bool) -> None:
        """Close or open the e-stop loop on D7 (closed at power on)."""
        self.lib.sim_set_estop_closed(int(closed))

    # --- collection -------------------------------------------------------------------------
    def _collect(self) -> None:
        buf = ctypes.create_string_buffer(65536)
        now = self.now_us
        while True:
            n = self.lib.sim_read(buf, len(buf))
            if n == 0:
                break
            for item in self.decoder.feed(buf.raw[:n]):
                if isinstance(item, Frame):
                    self.frames.append(Received(now, item, item.message()))
                else:
                    self.rx_errors.append(item)
        events = (_ServoEvent * 4096)()
        while (n := self.lib.sim_servo_log(events, 4096)) > 0:
            self.servo_events.extend((events[i].t_us, events[i].channel, events[i].pulse_us) for i in range(n))
        trans = (_Transition * 4096)()
        while (n := self.lib.sim_transitions(trans, 4096)) > 0:
            self.transitions.extend((trans[i].t_us, trans[i].from_, trans[i].to) for i in range(n))


_LIBS: dict[Path, ctypes.CDLL] = {}


def _load(path: Path) -> ctypes.CDLL:
    """Load a simulator library once per process and declare its functions."""
    if path in _LIBS:
        return _LIBS[path]
    lib = ctypes.CDLL(str(path))
    u32, u64, sz, dbl, i = ctypes.c_uint32, ctypes.c_uint64, ctypes.c_size_t, ctypes.c_double, ctypes.c_int
    sig = {
        "sim_power_on": (None, [u32, u32]),
        "sim_reset": (None, []),
        "sim_advance_us": (None, [u64]),
        "sim_now_us": (u64, []),
        "sim_set_distance_mm": (None, [dbl]),
        "sim_walk_mm": (None, [dbl, u32]),
        "sim_distance_mm": (dbl, []),
        "sim_set_fault": (None, [i]),
        "sim_feed": (sz, [ctypes.c_char_p, sz]),
        "sim_read": (sz, [ctypes.c_char_p, sz]),
        "sim_servo_us": (u32, [u32]),
        "sim_servo_log": (sz, [ctypes.POINTER(_ServoEvent), sz]),
        "sim_transitions": (sz, [ctypes.POINTER(_Transition), sz]),
        "sim_problem": (u32, [u32]),
        "sim_triggers": (u32, []),
        "sim_min_trigger_gap_us": (u64, []),
        "sim_eeprom_read": (u32, [u32]),
        "sim_eeprom_poke": (None, [u32, u32]),
        "sim_eeprom_fail": (None, [i]),
        "sim_led": (i, []),
        "sim_gate_state": (u32, []),
        "sim_servo_writes": (u64, []),
        "sim_eeprom_writes": (u64, []),
        "sim_set_estop_closed": (None, [i]),
    }
    for name, (res, args) in sig.items():
        fn = getattr(lib, name)
        fn.restype = res
        fn.argtypes = args
    _LIBS[path] = lib
    return lib
