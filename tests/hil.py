"""Hardware-in-the-loop helpers: run the real AVR firmware (build/avr/seagr.elf) under build/avr/seagr-simavr and read what its pins did."""
from __future__ import annotations

import json
import os
import subprocess
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from seagr import _protocol as P
from seagr.board import frame
from seagr.sim.simulator import BINARIES, Simulator, SimulatorError

ROOT = Path(__file__).resolve().parents[1]
AVR_DIR = ROOT / "build" / "avr"
SIMAVR = BINARIES["avr"]
ELF = ROOT / "build" / "avr" / "seagr.elf"
# Every harness run appends its measurements here, one JSON object per line: a fresh file per test
# session unless SEAGR_HIL_MEASUREMENTS names one (tools/bench_firmware_avr.py does, and reads it).
MEASUREMENTS = Path(os.environ.get("SEAGR_HIL_MEASUREMENTS", ROOT / "build" / "avr" / "hil-measurements.jsonl"))
if "SEAGR_HIL_MEASUREMENTS" not in os.environ:
    MEASUREMENTS.unlink(missing_ok=True)

NEUTRAL_US = P.CONFIG_SPECS[P.ConfigKey.SERVO_NEUTRAL_US].default[P.Servo.HEAD]  # default calibration (every servo's)
# A servo edge waits for whatever ISR is running (INT0 with micros(), Timer0, UART RX/UDRE: 60-150
# cycles each), sometimes two back to back: up to about 12 us (the Servo library has the same jitter).
SERVO_JITTER_US = 12
# No servo pulse may be longer than this, whatever a test does: a longer one is a lost compare interrupt (a
# pulse stretched by a Timer1 wrap, 1500 + 32,768 us, as simavr's stock TIFR1 handler made) or a HAL bug.
SERVO_MAX_PULSE_US = P.PULSE_MAX_US + SERVO_JITTER_US
START_TIMEOUT_S = 10.0


def require_binaries() -> None:
    """Skip with the reason when the ELF or the harness is not built (make test builds both)."""
    missing = [str(p.relative_to(ROOT)) for p in (SIMAVR, ELF) if not p.exists()]
    if missing:
        pytest.skip(f"not built: {', '.join(missing)} (run `make firmware build/avr/seagr-simavr`)")


@dataclass(frozen=True)
class UartFrame:
    """One frame on the simulated wire (from --trace-uart), with its simulated wire times."""

    start_us: float
    end_us: float
    direction: str  # "rx" = host to firmware, "tx" = firmware to host
    wire: bytes

    def decoded(self) -> frame.Frame | frame.RxError:
        """The frame decoded by the host's own codec."""
        return frame.decode(self.wire[:-1])


@dataclass
class Run:
    """Everything a harness process printed, collected by a reader thread."""

    servo: list[tuple[int, int, int]] = field(default_factory=list)  # (t_ms, channel, pulse_us)
    dist: list[tuple[int, int]] = field(default_factory=list)  # (t_ms, mm)
    uart: list[UartFrame] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    measures: dict[str, float] = field(default_factory=dict)
    other: list[str] = field(default_factory=list)


class Simavr:
    """One seagr-simavr process with the real firmware, started by the host's own launcher (seagr.sim.simulator);
    use as a context manager."""

    def __init__(self, scenario: str | None = None, *, speed: float = 0.0, reset_on_open: bool = True,
                 trace_uart: bool = False, label: str = "", elf: Path = ELF, estop: str = "closed") -> None:
        require_binaries()
        self.label = label
        self.run = Run()
        self._lock = threading.Lock()
        self._stats_done = threading.Event()
        self._scenario_file = None
        if scenario is not None:
            self._scenario_file = tempfile.NamedTemporaryFile("w", suffix=".scn", delete=False)
            self._scenario_file.write(scenario)
            self._scenario_file.close()
        extra = ["--elf", str(elf)] + (["--trace-uart"] if trace_uart else [])
        try:
            self.simulator = Simulator("avr", scenario=self._scenario_file.name if self._scenario_file else None,
                                  speed=speed, trace=True, reset_on_open=reset_on_open, estop=estop,
                                  extra_args=extra, on_line=self._line)
        except SimulatorError:
            self._remove_scenario()
            raise
        self.pty = self.simulator.pty

    def _line(self, line: str) -> None:
        """Parse one stdout line of the harness into self.run (called on the launcher's reader thread)."""
        parts = line.split()
        if not parts:
            return
        with self._lock:
            if parts[0] == "T" and len(parts) == 5 and parts[2] == "servo":
                self.run.servo.append((int(parts[1]), int(parts[3]), int(parts[4])))
            elif parts[0] == "T" and len(parts) == 4 and parts[2] == "dist":
                self.run.dist.append((int(parts[1]), int(parts[3])))
            elif parts[0] == "U" and len(parts) == 5:
                hexpart = parts[4].rstrip(".")
                self.run.uart.append(UartFrame(float(parts[1]), float(parts[2]), parts[3], bytes.fromhex(hexpart)))
            elif parts[0] == "M" and len(parts) == 3:
                self.run.measures[parts[1]] = float(int(parts[2], 0)) if parts[2].startswith("0x") else float(parts[2])
                if parts[1] == f"servo{P.Servo.BASE.value}_max_us":
                    self._stats_done.set()
            elif parts[0] == "ERR":
                self.run.errors.append(line.strip())
            else:
                self.run.other.append(line.strip())

    def send(self, command: str) -> None:
        """One control command on the harness's stdin."""
        self.simulator.send(command)

    def stats(self, timeout_s: float = 5.0) -> dict[str, float]:
        """The harness's measurements now (the `stats` command)."""
        self._stats_done.clear()
        self.send("stats")
        assert self._stats_done.wait(timeout_s), "seagr-simavr did not answer `stats`"
        with self._lock:
            return dict(self.run.measures)

    def sim_ms(self) -> float:
        """Simulated milliseconds since the firmware started."""
        return self.stats()["sim_ms"]

    def wait_sim_ms(self, t_ms: float, timeout_s: float = 60.0) -> None:
        """Block until simulated time reaches t_ms."""
        deadline = time.monotonic() + timeout_s
        while self.sim_ms() < t_ms:
            assert time.monotonic() < deadline, f"simulated time did not reach {t_ms} ms"
            time.sleep(0.05)

    def wait_held(self, timeout_s: float = 10.0) -> None:
        """After the client closed the port: block until the harness holds the board in reset (its clock stands still)."""
        deadline = time.monotonic() + timeout_s
        last = self.sim_ms()
        while True:
            time.sleep(0.05)  # 5 ms of simulated time even at a tenth of real time
            now = self.sim_ms()
            if now == last:
                return
            assert time.monotonic() < deadline, "the board was not held in reset after the port closed"
            last = now

    def servo_series(self, channel: int) -> list[tuple[int, int]]:
        """(t_ms, pulse_us) of every reported change on one servo channel."""
        with self._lock:
            return [(t, us) for t, ch, us in self.run.servo if ch == channel]

    def target_series(self) -> list[tuple[int, int]]:
        """(t_ms, mm) of every traced move of the sonar's target."""
        with self._lock:
            return list(self.run.dist)

    def uart_frames(self, direction: str) -> list[UartFrame]:
        """Frames seen on the simulated wire in one direction (needs trace_uart=True)."""
        with self._lock:
            return [u for u in self.run.uart if u.direction == direction]

    def close(self, timeout_s: float = 10.0) -> Run:
        """Quit the harness, wait for its final measurements, record them; the whole run."""
        if self.simulator.alive():
            self._stats_done.clear()
            try:
                self.send("quit")  # the harness prints its measurements, the servo lines last, and exits
                self.simulator.proc.wait(timeout_s)
                self._stats_done.wait(timeout_s)
            except (SimulatorError, subprocess.TimeoutExpired):
                pass
        self.simulator.stop()  # SIGTERM if quit did not end it; joins the readers
        self._remove_scenario()
        if self.run.measures:
            MEASUREMENTS.parent.mkdir(parents=True, exist_ok=True)
            with MEASUREMENTS.open("a") as f:
                f.write(json.dumps({"label": self.label, **self.run.measures}) + "\n")
        check_servo_pulses(self.run, self.label)
        check_slew(self.run, self.label)
        return self.run

    def _remove_scenario(self) -> None:
        """Delete the scenario's temporary file."""
        if self._scenario_file is not None:
            os.unlink(self._scenario_file.name)
            self._scenario_file = None

    def __enter__(self) -> Simavr:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def check_servo_pulses(run: Run, label: str = "") -> None:
    """AssertionError when any traced pulse, or any channel's longest pulse (`M servo<N>_max_us`), exceeds SERVO_MAX_PULSE_US."""
    long_traced = [(t, ch, us) for t, ch, us in run.servo if us > SERVO_MAX_PULSE_US]
    long_max = {ch: run.measures.get(f"servo{ch}_max_us", 0) for ch in range(len(P.Servo))}
    long_max = {ch: us for ch, us in long_max.items() if us > SERVO_MAX_PULSE_US}
    assert not long_traced and not long_max, (
        f"servo pulse longer than {SERVO_MAX_PULSE_US} us in run {label!r}: traced (t_ms, channel, us) "
        f"{long_traced[:5]}, longest per channel {long_max}")


def largest_joint_step(run: Run) -> int:
    """The largest change of a joint's pulse width from one traced pulse to the next (channel switched on excepted)."""
    last: dict[int, int] = {}
    worst = 0
    for _t, ch, us in run.servo:
        if ch != P.Servo.BASE and us and last.get(ch):
            worst = max(worst, abs(us - last[ch]))
        last[ch] = us
    return worst


def check_slew(run: Run, label: str = "") -> None:
    """Record the run's largest per-frame joint change; AssertionError when it exceeds the default slew
    limit plus the edge jitter of both pulses (no HIL test changes slew_us_per_period)."""
    worst = largest_joint_step(run)
    MEASUREMENTS.parent.mkdir(parents=True, exist_ok=True)
    with MEASUREMENTS.open("a") as f:
        f.write(json.dumps({"label": label, "largest_joint_step_us": worst}) + "\n")
    limit = P.CONFIG_SPECS[P.ConfigKey.SLEW_US_PER_PERIOD].default + 2 * SERVO_JITTER_US
    assert worst <= limit, f"a joint moved {worst} us in one frame in run {label!r} (slew limit {limit - 2 * SERVO_JITTER_US} us)"


def excursion(series: list[tuple[int, int]], t0_ms: int = 0, t1_ms: int | None = None,
              neutral_us: int = NEUTRAL_US) -> int:
    """The largest |pulse - neutral| in [t0_ms, t1_ms]."""
    return max((abs(us - neutral_us) for t, us in series if t >= t0_ms and (t1_ms is None or t <= t1_ms) and us),
               default=0)


def motion_span(series: list[tuple[int, int]], t0_ms: int = 0, neutral_us: int = NEUTRAL_US,
                tol_us: int = SERVO_JITTER_US) -> tuple[int, int] | None:
    """(first, last) t_ms after t0_ms at which the channel was away from neutral by more than tol_us."""
    moving = [t for t, us in series if t >= t0_ms and us and abs(us - neutral_us) > tol_us]
    if not moving:
        return None
    back = [t for t, us in series if t > moving[-1] and abs(us - neutral_us) <= tol_us]
    return moving[0], back[0] if back else moving[-1]


class RawClient:
    """A bare client on the pty: frames in and out with the host codec, no heartbeats or retries of its own.

    on_frame(frame, message), when given, is called on the reader thread for each frame the firmware sends."""

    def __init__(self, pty: str, on_frame=None) -> None:
        import serial  # pyserial, as the host uses it

        self.ser = serial.Serial(pty, P.BAUD, timeout=0.02)
        self.frames: list[tuple[float, frame.Frame, P.Message]] = []  # (host monotonic s, frame, its message)
        self.rx_errors: list[frame.RxError] = []
        self.read_errors: list[str] = []  # what the port raised while the reader went on
        self._lock = threading.Lock()
        self._write_lock = threading.Lock()  # the reader thread may answer while a test writes
        self._on_frame = on_frame
        self._closing = False
        self._decoder = frame.Decoder()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        """Decode everything the firmware sends."""
        while not self._closing:
            try:
                data = self.ser.read(256)
            except Exception as exc:  # pyserial: "readiness to read but returned no data" on a pty now and then
                if self._closing:
                    return
                self.read_errors.append(repr(exc))
                time.sleep(0.001)
                continue
            for item in self._decoder.feed(data):
                if isinstance(item, frame.RxError):
                    with self._lock:
                        self.rx_errors.append(item)
                    continue
                msg = item.message()
                with self._lock:
                    self.frames.append((time.monotonic(), item, msg))
                if self._on_frame is not None:
                    self._on_frame(item, msg)

    def write(self, data: bytes) -> None:
        """Raw bytes to the firmware."""
        with self._write_lock:
            self.ser.write(data)
            self.ser.flush()

    def send(self, msg: P.Message, seq: int) -> None:
        """One message as a frame."""
        self.write(frame.encode_message(msg, seq))

    def messages(self, cls: type[P.Message] | None = None) -> list[tuple[int, P.Message]]:
        """(firmware seq, message) of every frame received so far, optionally of one type."""
        with self._lock:
            out = [(f.seq, m) for _, f, m in self.frames]
        return [(s, m) for s, m in out if cls is None or isinstance(m, cls)]

    def wait_for(self, pred, timeout_s: float = 10.0, start: int = 0):
        """The first message (from index start on) for which pred(msg) is true, or AssertionError."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                items = [m for _, _, m in self.frames[start:]]
            for msg in items:
                if pred(msg):
                    return msg
            time.sleep(0.01)
        raise AssertionError(f"no matching frame within {timeout_s} s; got {self.messages()[-10:]}")

    def count(self) -> int:
        """Frames received so far."""
        with self._lock:
            return len(self.frames)

    def request(self, msg: P.Message, seq: int, reply: type[P.Message], timeout_s: float = 5.0) -> P.Message:
        """Send msg and return the reply report of type reply that follows its ACK."""
        start = self.count()
        self.send(msg, seq)
        self.wait_for(lambda m: isinstance(m, P.Ack) and m.acked_seq == seq and m.acked_msg == msg.ID, timeout_s, start)
        return self.wait_for(lambda m: isinstance(m, reply), timeout_s, start)

    def close(self) -> None:
        """Stop reading and close the port."""
        self._closing = True
        self._reader.join(2)
        self.ser.close()

    def __enter__(self) -> RawClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def onset(series: list[tuple[int, int]], after_ms: float, neutral_us: int | None = None,
          tol_us: int = SERVO_JITTER_US) -> int | None:
    """When a channel started to move after after_ms: the first change of the run of changes that takes it
    more than tol_us from where it was at after_ms (a lone interrupt-delayed edge is not a start)."""
    before = [us for t, us in series if t <= after_ms]
    base = neutral_us if neutral_us is not None else (before[-1] if before else NEUTRAL_US)
    later = [(t, us) for t, us in series if t > after_ms]
    for i, (t, us) in enumerate(later):
        if abs(us - base) > tol_us:
            j = i
            while j > 0 and later[j - 1][1] != base and abs(later[j - 1][1] - base) < abs(later[j][1] - base) \
                    and later[j][0] - later[j - 1][0] <= 25:
                j -= 1
            return later[j][0]
    return None


def record(label: str, **values: float) -> None:
    """Append one test's measured figures to the measurements file (read by tools/bench_firmware_avr.py)."""
    MEASUREMENTS.parent.mkdir(parents=True, exist_ok=True)
    with MEASUREMENTS.open("a") as f:
        f.write(json.dumps({"label": label, **values}) + "\n")
