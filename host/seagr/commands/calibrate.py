"""Read and write the board's configuration: the proxemic gate, the host timeout and each servo's calibration (EEPROM with --save)."""
from __future__ import annotations

import argparse

HELP = "read and write the board's configuration (gate distances, timings, servo calibration)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of calibrate."""
    parser.add_argument("--port", required=True, help="serial port of the board (or a simulator's pty)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY[:SERVO]=VALUE",
                        help="e.g. d_min_mm=600 or servo_neutral_us:head=1520; repeatable")
    parser.add_argument("--defaults", action="store_true", help="load the default configuration first")
    parser.add_argument("--save", action="store_true", help="write the configuration to EEPROM")
    parser.add_argument("--to", metavar="FILE", help="also write the configuration read back as JSON")


def parse_assignment(text: str, P) -> tuple[int, int, int]:
    """KEY[:SERVO]=VALUE as (key, index, value); ValueError naming what is wrong."""
    lhs, sep, value = text.partition("=")
    if not sep:
        raise ValueError(f"{text!r}: expected KEY[:SERVO]=VALUE")
    key_name, _, servo_name = lhs.strip().partition(":")
    try:
        key = P.ConfigKey[key_name.strip().upper()]
    except KeyError:
        raise ValueError(f"{text!r}: unknown key {key_name!r} (one of {', '.join(k.name.lower() for k in P.ConfigKey)})") from None
    servo_key = P.CONFIG_SPECS[key].per_servo
    if servo_key != bool(servo_name):
        raise ValueError(f"{text!r}: {'servo keys need :SERVO' if servo_key else 'only servo keys take :SERVO'}")
    index = 0
    if servo_name:
        try:
            index = P.Servo[servo_name.strip().upper()]
        except KeyError:
            raise ValueError(f"{text!r}: unknown servo {servo_name!r} (one of {', '.join(s.name.lower() for s in P.Servo)})") from None
    try:
        v = int(value, 0)
    except ValueError:
        raise ValueError(f"{text!r}: value {value!r} is not an integer") from None
    if not -32768 <= v <= 32767:
        raise ValueError(f"{text!r}: value {v} does not fit in 16 bits")
    return int(key), int(index), v


def read_all(link, P) -> dict[str, int]:
    """Every configuration value, servo keys as key:servo."""
    out = {}
    for key in P.ConfigKey:
        if P.CONFIG_SPECS[key].per_servo:
            for servo in P.Servo:
                out[f"{key.name.lower()}:{servo.name.lower()}"] = link.config_get(key, servo)
        else:
            out[key.name.lower()] = link.config_get(key)
    return out


def run(args: argparse.Namespace) -> int:
    """Apply --defaults and --set, --save, then print the configuration read back."""
    import json
    from pathlib import Path

    from .. import _protocol as P
    from ..cli import CliError
    from ..link import Link, LinkError, NackError

    try:
        changes = [parse_assignment(s, P) for s in args.set]
    except ValueError as exc:
        raise CliError(str(exc)) from None
    link = Link(args.port, reconnect=False)
    try:
        link.open()
        if args.defaults:
            link.command(P.ConfigDefaults())
            print("calibrate: defaults loaded")
        for key, index, value in changes:
            got = link.config_set(key, index, value)
            print(f"calibrate: {P.ConfigKey(key).name.lower()}"
                  f"{':' + P.Servo(index).name.lower() if P.CONFIG_SPECS[P.ConfigKey(key)].per_servo else ''} = {got}")
        if args.save:
            link.command(P.ConfigSave(), answer_ms=1000)
            print("calibrate: saved to EEPROM")
        cfg = read_all(link, P)
    except NackError as exc:
        raise CliError(f"refused: {exc}") from None
    except LinkError as exc:
        raise CliError(f"link: {exc}") from None
    finally:
        link.close()
    width = max(map(len, cfg))
    for k, v in cfg.items():
        print(f"{k:<{width}}  {v}")
    if args.to:
        Path(args.to).write_text(json.dumps(cfg, indent=2) + "\n", encoding="utf-8")
        print(f"calibrate: written to {args.to}")
    return 0
