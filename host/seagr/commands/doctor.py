"""Check a board for wiring faults: the handshake and versions, the sonar (no echo at all is a problem: a hand at 30 cm confirms it), the e-stop loop, the counters, each servo by pin with the operator watching, and the LED legend."""
from __future__ import annotations

import argparse

from ..board.ports import PORT_HELP

HELP = "check the board's wiring: handshake, sonar (hand test), e-stop loop, counters, each servo by pin"
SWEEP_US = 60  # each servo's rest pose moves this much each way and back
SWEEP_HOLD_S = 0.7  # time for the board's glide to each pose (600 ms)
HAND_MM = (150, 500)  # a hand held at about 30 cm reads inside this
HAND_WAIT_S = 10.0
LED_LEGEND = (
    ("fast flicker, 10 Hz", "the e-stop loop on D7 is open: stopped"),
    ("5 Hz", "sonar fault (no echo, or echo stuck high): nobody is seen"),
    ("2 Hz", "STOP latched by the host (seagr-host resume clears it)"),
    ("1 Hz", "no host: the board greets on its own (offline fallback)"),
    ("steady on", "someone in the zone: entering, engaged, greeting or too close"),
    ("a blip every 2 s", "idle, host online"),
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of doctor."""
    parser.add_argument("--port", required=True, help=PORT_HELP)
    parser.add_argument("--no-sweep", action="store_true", help="do not move the servos")
    parser.add_argument("--hand", action="store_true",
                        help="when the sonar hears nothing, wait for a hand at about 30 cm even without a terminal")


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
    link = BlockingLink(port, reconnect=False)
    problems: list[str] = []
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
        if st.flags & P.StatusFlag.SENSOR_FAULT and st.sonar_stuck:
            problems.append(f"the sonar's echo line is stuck high ({st.sonar_stuck} time(s)): a known HC-SR04 clone "
                            f"fault; check ECHO on D{P.SONAR_ECHO_PIN}, or replace the module")
        problems += _estop(link, P, st)
        if st.flags & P.StatusFlag.CONFIG_DEFAULT:
            print("doctor: note: running on the default configuration (seagr-host calibrate --save to store one)")
        cfg = {k.name.lower(): link.config_get(k) for k, spec in P.CONFIG_SPECS.items() if not spec.per_servo}
        print("doctor: config " + ", ".join(f"{k} {v}" for k, v in cfg.items()))
        if not args.no_sweep and st.flags & (P.StatusFlag.LATCHED | P.StatusFlag.ESTOP_OPEN):
            print("doctor: servo check skipped: the robot is stopped (STOP latched or e-stop open)")
        elif not args.no_sweep:
            problems += _servo_check(link, P, NackError, asking)
    except NackError as exc:
        problems.append(str(exc))
    except LinkError as exc:
        raise CliError(f"link: {exc}") from None
    finally:
        link.close()
    print("doctor: the status LED on D13:")
    for blink, meaning in LED_LEGEND:
        print(f"  {blink:<20} {meaning}")
    for p in problems:
        print(f"doctor: PROBLEM: {p}")
    print("doctor: ok" if not problems else f"doctor: {len(problems)} problem(s)")
    return 1 if problems else 0


def _sonar(link, P, hand: bool, asking: bool) -> list[str]:
    """Five readings; with no echo at all, a hand at about 30 cm must be seen (else a problem)."""
    import time
    readings = []
    for _ in range(5):
        readings.append(link.status().distance_mm)
        time.sleep(0.1)
    print(f"doctor: sonar {', '.join(f'{d} mm' if d else 'no echo' for d in readings)}")
    if any(readings):
        return []
    wiring = f"ECHO on D{P.SONAR_ECHO_PIN}, TRIG on D{P.SONAR_TRIG_PIN}, 5 V and GND of the HC-SR04"
    if not hand:
        return [f"the sonar gave no echo at all: nothing within about 4 m, or a wiring fault ({wiring}); run doctor on "
                "a terminal (or with --hand) and hold a hand about 30 cm in front of it"]
    print(f"doctor: no echo at all. Hold a hand about 30 cm in front of the sonar now (waiting {HAND_WAIT_S:.0f} s) ...",
          flush=True)
    deadline = time.monotonic() + HAND_WAIT_S
    seen = 0
    while time.monotonic() < deadline:
        d = link.status().distance_mm
        if HAND_MM[0] <= d <= HAND_MM[1]:
            seen = d
            break
        time.sleep(0.1)
    if not seen:
        return [f"the sonar gives no echo at all, not even from a hand at 30 cm: check {wiring}"]
    print(f"doctor: the sonar sees your hand at {seen} mm", flush=True)
    if asking and not _yes(f"doctor: is your hand about {seen / 10:.0f} cm from the sonar? [Y/n] ", default=True):
        return [f"the sonar read {seen} mm but the hand is elsewhere: another object in its cone, or a faulty module"]
    return []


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
                f"{P.ESTOP_RELEASE_MS / 1000:.0f} s it releases the robot to idle"]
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
