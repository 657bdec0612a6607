"""Check a board: the handshake and versions, the error counters, a sonar reading, the configuration, and a gentle servo sweep."""
from __future__ import annotations

import argparse

HELP = "check the board: handshake, versions, sonar reading, counters, gentle servo sweep"
SWEEP_US = 60  # each servo's rest pose moves this much each way and back
SWEEP_HOLD_S = 0.8  # time for the smooth move to each pose


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of doctor."""
    parser.add_argument("--port", required=True, help="serial port of the board (or a simulator's pty)")
    parser.add_argument("--no-sweep", action="store_true", help="do not move the servos")


def run(args: argparse.Namespace) -> int:
    """Talk to the board and report; non-zero when something is wrong."""
    import time

    from .. import _protocol as P
    from ..cli import CliError
    from ..link import Link, LinkError, NackError
    from ..runtime import describe_hello

    link = Link(args.port, reconnect=False)
    problems = []
    try:
        t0 = time.monotonic()
        hello = link.open()
        print(f"doctor: handshake ok in {(time.monotonic() - t0) * 1000:.0f} ms: {describe_hello(hello)}")
        rtts = [link.command(P.Heartbeat(0))[0] for _ in range(10)]
        print(f"doctor: heartbeat round trip median {sorted(rtts)[5]:.1f} ms, worst {max(rtts):.1f} ms")
        readings = []
        for _ in range(5):
            st = link.status()
            readings.append(st.distance_mm)
            time.sleep(0.1)
        print(f"doctor: sonar {', '.join(f'{d} mm' if d else 'no echo' for d in readings)}; "
              f"gate {P.GateState(st.gate_state).name.lower()}")
        flags = [f.name.lower() for f in P.StatusFlag if st.flags & f]
        print(f"doctor: flags {', '.join(flags) or 'none'}; uptime {st.uptime_ms / 1000:.1f} s")
        counters = {k: getattr(st, k) for k in ("rx_crc_errors", "rx_cobs_errors", "rx_oversize", "rx_short",
                                                 "nacks_sent", "duplicates", "sonar_timeouts", "sonar_stuck",
                                                 "greetings", "fallbacks", "step_backs", "tx_dropped")}
        print("doctor: counters " + ", ".join(f"{k} {v}" for k, v in counters.items()))
        if st.flags & P.StatusFlag.SENSOR_FAULT:
            problems.append("the sonar is in fault (check the HC-SR04 wiring: TRIG D4, ECHO D2)")
        if st.flags & P.StatusFlag.CONFIG_DEFAULT:
            print("doctor: note: running on the default configuration (seagr-host calibrate --save to store one)")
        cfg = {k.name.lower(): link.config_get(k) for k in P.ConfigKey if not P.CONFIG_SPECS[k].per_servo}
        print("doctor: config " + ", ".join(f"{k} {v}" for k, v in cfg.items()))
        if not args.no_sweep:
            _sweep(link, P, NackError)
    except NackError as exc:
        problems.append(str(exc))
    except LinkError as exc:
        raise CliError(f"link: {exc}") from None
    finally:
        link.close()
    for p in problems:
        print(f"doctor: PROBLEM: {p}")
    print("doctor: ok" if not problems else f"doctor: {len(problems)} problem(s)")
    return 1 if problems else 0


def _sweep(link, P, NackError) -> None:
    """Move every servo's rest pose a little each way and back, all together (RAM only, restored; only while idle)."""
    import time

    servos = [s for s in P.Servo if s != P.Servo.BASE]
    cal = {s: tuple(link.config_get(k, s) for k in (P.ConfigKey.SERVO_NEUTRAL_US, P.ConfigKey.SERVO_MIN_US,
                                                    P.ConfigKey.SERVO_MAX_US)) for s in servos}
    try:
        for sign in (1, -1):
            for s in servos:
                neutral_us, lo, hi = cal[s]
                link.config_set(P.ConfigKey.SERVO_NEUTRAL_US, s, max(lo, min(hi, neutral_us + sign * SWEEP_US)))
            time.sleep(SWEEP_HOLD_S)
    except NackError as exc:
        print(f"doctor: sweep stopped: {exc}")
    finally:
        for s in servos:
            link.config_set(P.ConfigKey.SERVO_NEUTRAL_US, s, cal[s][0])
        time.sleep(SWEEP_HOLD_S)
    for s in servos:
        neutral_us, lo, hi = cal[s]
        print(f"doctor: swept {s.name.lower()} {neutral_us} +/- {SWEEP_US} us (limits {lo}-{hi} us), restored")
