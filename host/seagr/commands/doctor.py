"""Check a board for wiring faults: the handshake and versions, the sonar (nobody in range, no echo, stuck high; a hand at about 1 m confirms it measures), the e-stop loop (open, intermittent), the counters, each servo by pin with the operator watching, and the LED legend."""
from __future__ import annotations

import argparse

from ..board.ports import PORT_HELP

HELP = "check the board's wiring: handshake, sonar (hand test), e-stop loop, counters, each servo by pin"
SWEEP_US = 60  # each servo's rest pose moves this much each way and back
SWEEP_HOLD_S = 0.7  # time for the board's glide to each pose (600 ms)
HAND_MM = (700, 1500)  # a hand held at about 1 m reads inside this: within the zone, beyond d_min (no step-back)
HAND_WAIT_S = 10.0
IDLE_WAIT_S = 10.0  # after the hand is taken away: the visit ends (leave_ms) and the gate is idle again
MIC_LEVEL_S = 2.0  # doctor --mic-level records this long (kept in memory only, never written)
MISSES_NO_ECHO = 3  # misses among the readings' pings that mean the echo never rises
LED_LEGEND = (
    ("fast flicker, 10 Hz", "the e-stop loop on D7 is open: stopped"),
    ("a double blink every second", "the e-stop loop opens briefly now and then: check its wiring (nothing stopped)"),
    ("5 Hz", "sonar fault (no echo, or echo stuck high): nobody is seen"),
    ("2 Hz", "stopped: STOP latched by the host, or after an e-stop (seagr-host resume clears it)"),
    ("1 Hz", "no host: the board greets on its own (offline fallback)"),
    ("steady on", "someone in the zone: entering, engaged, greeting or too close"),
    ("a blip every 2 s", "idle, host online"),
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of doctor."""
    parser.add_argument("--port", required=True, help=PORT_HELP)
    parser.add_argument("--no-sweep", action="store_true", help="do not move the servos")
    parser.add_argument("--hand", action="store_true",
                        help="when the sonar sees nobody, wait for a hand at about 1 m even without a terminal")
    parser.add_argument("--mic-level", metavar="N|default",
                        help=f"record {MIC_LEVEL_S:g} s from this microphone and report its level (silent, clipping)")


def run(args: argparse.Namespace) -> int:
    """Talk to the board and report; exit 1 when something is wrong."""
    import time

    from .. import _protocol as P
    from ..board import ports
    from ..board.blocking import BlockingLink
    from ..board.link import LinkError, NackError, describe_hello
    from ..errors import CliError
    from ..session.keys import KeyReader

    try:
        port = ports.resolve(args.port)
    except ports.PortError as exc:
        raise CliError(str(exc)) from None
    asking = KeyReader.usable()
    problems: list[str] = _microphone(args.mic_level)
    link = _Watched(BlockingLink(port, reconnect=False))
    try:
        t0 = time.monotonic()
        hello = link.open()
        print(f"doctor: handshake ok in {(time.monotonic() - t0) * 1000:.0f} ms: {describe_hello(hello)}")
        rtts = [link.command(P.Heartbeat(0))[0] for _ in range(10)]
        print(f"doctor: heartbeat round trip median {sorted(rtts)[5]:.1f} ms, worst {max(rtts):.1f} ms")
        problems += _sonar(link, P, asking or args.hand, asking)
        st = link.status()
        flags = [f.name.lower() for f in P.StatusFlag if st.flags & f]
        print(f"doctor: flags {', '.join(flags) or 'none'}; gate {P.GateState(st.gate_state).name.lower()}; "
              f"uptime {st.uptime_ms / 1000:.1f} s")
        counters = {k: getattr(st, k) for k in ("rx_crc_errors", "rx_cobs_errors", "rx_oversize", "rx_short",
                                                 "nacks_sent", "duplicates", "sonar_timeouts", "sonar_stuck",
                                                 "greetings", "fallbacks", "step_backs", "tx_dropped")}
        print("doctor: counters " + ", ".join(f"{k} {v}" for k, v in counters.items()))
        problems += _estop(link, P, st)
        if st.flags & P.StatusFlag.CONFIG_DEFAULT:
            print("doctor: note: running on the default configuration (seagr-host calibrate --save to store one)")
        cfg = {k.name.lower(): link.config_get(k) for k, spec in P.CONFIG_SPECS.items() if not spec.per_servo}
        print("doctor: config " + ", ".join(f"{k} {v}" for k, v in cfg.items()))
        if not args.no_sweep and st.flags & (P.StatusFlag.LATCHED | P.StatusFlag.ESTOP_OPEN | P.StatusFlag.RESUME_NEEDED):
            print("doctor: servo check skipped: the robot is stopped (STOP latched, e-stop open or not yet resumed)")
        elif not args.no_sweep:
            problems += _servo_check(link, P, NackError, asking)
    except NackError as exc:
        problems.append(str(exc))
    except LinkError as exc:
        raise CliError(f"link: {exc}") from None
    finally:
        _last_status(link, LinkError, NackError)
        link.close()
    problems += _flags_seen(link, P, problems)
    print("doctor: the status LED on D13:")
    for blink, meaning in LED_LEGEND:
        print(f"  {blink:<20} {meaning}")
    for p in problems:
        print(f"doctor: PROBLEM: {p}")
    print("doctor: ok" if not problems else f"doctor: {len(problems)} problem(s)")
    return 1 if problems else 0


def _last_status(link, *errors: type[Exception]) -> None:
    """One more STATUS at the end, whatever ended the checks, so a fault that showed only late is reported too (a
    link that has failed already has nothing more to say)."""
    try:
        link.status()
    except errors:
        return


class _Watched:
    """The link, noting every STATUS flag doctor saw and the latest sonar counters (a fault seen once is reported)."""

    def __init__(self, link) -> None:
        self._link = link
        self.flags_seen = 0
        self.last = None

    def status(self):
        st = self._link.status()
        self.flags_seen |= st.flags
        self.last = st
        return st

    def __getattr__(self, name):
        return getattr(self._link, name)


def _sonar_state(P, first, last) -> str:
    """'stuck', 'no echo' or 'nobody' for readings without a distance, from the STATUS flags and counters: stuck when
    a stuck episode began since the first STATUS, or the fault was already up then after one (sonar_stuck counts
    every episode since the board started, so an older one says nothing about a fault that began later)."""
    fault = last.flags & P.StatusFlag.SENSOR_FAULT
    if fault and (last.sonar_stuck > first.sonar_stuck or (first.flags & P.StatusFlag.SENSOR_FAULT and first.sonar_stuck)):
        return "stuck"
    if last.flags & P.StatusFlag.SENSOR_FAULT or last.sonar_timeouts - first.sonar_timeouts >= MISSES_NO_ECHO:
        return "no echo"
    return "nobody"


def _sonar(link, P, hand: bool, asking: bool) -> list[str]:
    """Five readings. A distance: fine. None: nobody in range (the sensor answers with its out-of-range echo: fine,
    and with a terminal or --hand a hand at about 1 m, then taken away, shows it measures), no echo (the echo never
    rises: a problem) or a line stuck high (a problem)."""
    import time
    statuses = []
    for _ in range(5):
        statuses.append(link.status())
        time.sleep(0.1)
    readings = [st.distance_mm for st in statuses]
    print(f"doctor: sonar {', '.join(f'{d} mm' if d else 'none' for d in readings)}")
    if any(readings):
        return []
    wiring = f"ECHO on D{P.SONAR_ECHO_PIN}, TRIG on D{P.SONAR_TRIG_PIN}, 5 V and GND of the HC-SR04"
    state = _sonar_state(P, statuses[0], statuses[-1])
    if state == "stuck":
        print("doctor: sonar: the echo line is stuck high")
        return [f"the sonar's echo line is stuck high ({statuses[-1].sonar_stuck} time(s)): a known HC-SR04 clone "
                f"fault; check ECHO on D{P.SONAR_ECHO_PIN}, or replace the module"]
    if state == "nobody":
        print("doctor: sonar: nobody in range (the sensor answers every ping with its out-of-range echo)")
    else:
        print("doctor: sonar: no echo: the echo never rises after a ping")
    if not hand:
        if state == "nobody":
            return []
        return [f"the sonar gives no echo at all (not even the out-of-range one of an empty room): the sensor is "
                f"unplugged or dead; check {wiring}"]
    greet_s = (link.config_get(P.ConfigKey.DWELL_MS) + link.config_get(P.ConfigKey.HOST_TIMEOUT_MS)) / 1000
    print(f"doctor: hold a hand about 1 m in front of the sonar now (waiting {HAND_WAIT_S:.0f} s); the robot takes it "
          f"for a visitor and nods at it on its own after about {greet_s:.1f} s (doctor sends no greeting) ...",
          flush=True)
    seen = _wait_distance(link, lambda d: HAND_MM[0] <= d <= HAND_MM[1], HAND_WAIT_S)
    if not seen:
        if state == "nobody":
            return [f"the sonar did not see a hand at about 1 m: another object in its cone, or a faulty module ({wiring})"]
        return [f"the sonar gives no echo at all, not even from a hand at about 1 m: check {wiring}"]
    print(f"doctor: the sonar sees your hand at {seen} mm", flush=True)
    if asking and not _yes(f"doctor: is your hand about {seen / 10:.0f} cm from the sonar? [Y/n] ", default=True):
        return [f"the sonar read {seen} mm but the hand is elsewhere: another object in its cone, or a faulty module"]
    print(f"doctor: take your hand away (waiting up to {IDLE_WAIT_S:.0f} s for the robot to be idle again) ...", flush=True)
    deadline = time.monotonic() + IDLE_WAIT_S
    while time.monotonic() < deadline:
        st = link.status()
        if st.gate_state == P.GateState.IDLE and not (HAND_MM[0] <= st.distance_mm <= HAND_MM[1]):
            return []
        time.sleep(0.1)
    return [f"the robot was not idle {IDLE_WAIT_S:.0f} s after the hand test (gate "
            f"{P.GateState(link.last.gate_state).name.lower()}): is something still in front of the sonar?"]


def _wait_distance(link, ok, timeout_s: float) -> int:
    """The first STATUS distance for which ok holds within timeout_s, else 0."""
    import time
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        d = link.status().distance_mm
        if d and ok(d):
            return d
        time.sleep(0.1)
    return 0


def _flags_seen(link, P, problems: list[str]) -> list[str]:
    """A sonar fault or e-stop wiring fault that any STATUS during doctor showed is a problem (never `doctor: ok`)."""
    out = []
    if link.flags_seen & P.StatusFlag.SENSOR_FAULT and not any("sonar" in p for p in problems):
        out.append("the sonar was in fault during the check (no echo, or the echo line stuck high): check ECHO on "
                   f"D{P.SONAR_ECHO_PIN}, TRIG on D{P.SONAR_TRIG_PIN} and the module's 5 V and GND")
    if link.flags_seen & P.StatusFlag.ESTOP_WIRING:
        out.append(f"the e-stop loop on D{P.ESTOP_PIN} opens briefly now and then (estop_wiring): a loose wire or a "
                   "worn button contact; check the loop's wires and terminals (the robot is not stopped by it; a real "
                   "opening still stops the robot)")
    return out


def _estop(link, P, st) -> list[str]:
    """The e-stop loop's state, and whether it is enabled at all."""
    enabled = link.config_get(P.ConfigKey.ESTOP_ENABLED)
    if not enabled:
        print(f"doctor: e-stop loop on D{P.ESTOP_PIN}: DISABLED (estop_enabled 0)")
        return ["the e-stop loop is disabled (estop_enabled 0): nothing outside the software can stop the robot; "
                "for a booth, seagr-host calibrate --set estop_enabled=1 --save"]
    if st.flags & P.StatusFlag.ESTOP_OPEN:
        print(f"doctor: e-stop loop on D{P.ESTOP_PIN}: OPEN (the robot is stopped)")
        return [f"the e-stop loop on D{P.ESTOP_PIN} is open: close the button, or check its wires (a normally-closed "
                f"button from D{P.ESTOP_PIN} to GND; a jumper while testing); closed for "
                f"{P.ESTOP_RELEASE_MS / 1000:.0f} s it releases, and the robot stays stopped until seagr-host resume "
                f"(or, with no host, {P.ESTOP_AUTO_RESUME_MS / 1000:.0f} s with nobody in front)"]
    print(f"doctor: e-stop loop on D{P.ESTOP_PIN}: closed (pressing the button stops the robot)")
    return []


def _servo_check(link, P, NackError, asking: bool) -> list[str]:
    """Move each servo's rest pose a little each way and back, one at a time, naming its pin for the operator to watch."""
    import time
    problems = []
    servos = [s for s in P.Servo if s != P.Servo.BASE]
    for s in servos:
        name, pin = s.name.lower().replace("_", " "), P.SERVO_PINS[s]
        neutral_us, lo, hi = (link.config_get(k, s) for k in (P.ConfigKey.SERVO_NEUTRAL_US, P.ConfigKey.SERVO_MIN_US,
                                                                P.ConfigKey.SERVO_MAX_US))
        print(f"doctor: watch the {name} servo on D{pin}: it moves a little one way, the other, and back", flush=True)
        try:
            for sign in (1, -1):
                link.config_set(P.ConfigKey.SERVO_NEUTRAL_US, s, max(lo, min(hi, neutral_us + sign * SWEEP_US)))
                time.sleep(SWEEP_HOLD_S)
        except NackError as exc:
            print(f"doctor: servo check stopped: {exc}")
            problems.append(f"the servo check was refused: {exc}")
            break
        finally:
            link.config_set(P.ConfigKey.SERVO_NEUTRAL_US, s, neutral_us)
            time.sleep(SWEEP_HOLD_S)
        print(f"doctor: swept {name} on D{pin}: {neutral_us} +/- {SWEEP_US} us (limits {lo}-{hi} us), restored", flush=True)
        if asking and not _yes(f"doctor: did the {name} on D{pin} move? [y/n] ", default=None):
            problems.append(f"the {name} servo on D{pin} did not move: check its signal wire on D{pin}, its power "
                            "(a separate 5-6 V supply for the servos) and that its GND is common with the Uno's")
    return problems


def _yes(question: str, default: bool | None) -> bool:
    """Ask on the terminal until y or n (or Enter for the default)."""
    while True:
        try:
            answer = input(question).strip().lower()
        except EOFError:
            return bool(default)
        if not answer and default is not None:
            return default
        if answer in ("y", "yes", "n", "no"):
            return answer.startswith("y")


def _microphone(level_of: str | None) -> list[str]:
    """PortAudio, the input devices and the default one; with --mic-level a short recording's level. A missing
    microphone is a note (run listens only with --mic); a level check that fails is a problem."""
    from ..listening.audio import MIC_LEVEL_NOTE, AudioProblem, mic_level, portaudio
    from ..listening.audio import input_devices as inputs

    try:
        sd = portaudio()
    except AudioProblem as exc:
        print(f"doctor: {exc}")
        return [str(exc)] if level_of is not None else []
    found = inputs(sd)
    default = sd.default.device[0]
    print(f"doctor: microphone: {sd.get_portaudio_version()[1]}; "
          + (f"{len(found)} input device(s): " + ", ".join(
              f"{d['index']} {d['name']} ({d['hostapi']}, {d['channels']} ch, {d['rate']} Hz)"
              + (" [default]" if d["index"] == default else "") for d in found) if found else
             "no input device (run --mic needs one; greeting works without it, first turn only)"))
    if level_of is None:
        return []
    try:
        level = mic_level(sd, level_of, MIC_LEVEL_S)
    except AudioProblem as exc:
        print(f"doctor: {exc}")
        return [str(exc)]
    note = level.note()
    print(f"doctor: microphone {level_of}: {MIC_LEVEL_S:g} s at rms {level.rms_text}, peak {level.peak_text}"
          + (f": {note[1]}" if note else f" ({MIC_LEVEL_NOTE})"))
    return [f"microphone {level_of}: {note[1]}"] if note else []
