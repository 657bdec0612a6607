"""Read and write the board's configuration: the proxemic gate, the host timeout and each servo's calibration; --from restores a --to backup, --jog moves one joint step by step to find its neutral and limits; --save writes EEPROM."""
from __future__ import annotations

import argparse

from ..board import config
from ..board.ports import PORT_HELP
from ..paths import special_file

HELP = "read and write the board's configuration (gate distances, timings, servo calibration; jog a joint)"
JOG_STEP_US = 10  # one key press, and the step of a --jog move
JOG_BIG_STEP_US = 50
NOT_SAVED = ("NOT SAVED: these values last only until the next port open (opening an Uno's port resets it and it "
             "boots from EEPROM); add --save to keep them")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of calibrate."""
    parser.add_argument("--port", required=True, help=PORT_HELP)
    parser.add_argument("--set", action="append", default=[], metavar="KEY[:SERVO]=VALUE",
                        help="e.g. d_min_mm=600 or servo_neutral_us:head=1520; repeatable")
    parser.add_argument("--defaults", action="store_true", help="load the default configuration first")
    parser.add_argument("--from", dest="from_file", metavar="FILE", help="restore a configuration written by --to")
    parser.add_argument("--jog", metavar="JOINT[=US]",
                        help="move one joint: to US in small steps, or with no =US step it with keys on the terminal "
                             f"(+/- {JOG_STEP_US} us, ]/[ {JOG_BIG_STEP_US} us, n/l/h store neutral/min/max, q done)")
    parser.add_argument("--store", choices=config.STORE, help="with --jog JOINT=US: store that pulse as the joint's neutral, min or max")
    parser.add_argument("--save", action="store_true", help="write the configuration to EEPROM (survives resets)")
    parser.add_argument("--to", metavar="FILE", help="also write the configuration read back as JSON (read by --from)")


def run(args: argparse.Namespace) -> int:
    """Apply --defaults, --from, --set and --jog, --save, then print the configuration read back."""
    import json
    from pathlib import Path

    from .. import _protocol as P
    from ..board import ports
    from ..board.blocking import BlockingLink
    from ..board.link import LinkError, NackError
    from ..errors import CliError

    try:
        changes = [config.parse_assignment(s) for s in args.set]
        restore = config.load_backup(Path(args.from_file)) if args.from_file else []
        jog = config.parse_jog(args.jog) if args.jog else None
    except ValueError as exc:
        raise CliError(str(exc)) from None
    if args.to and (problem := _to_problem(Path(args.to))) is not None:  # before the board is touched
        raise CliError(problem)
    if args.store and (jog is None or jog[1] is None):
        raise CliError("--store needs --jog JOINT=US")
    try:
        port = ports.resolve(args.port)
    except ports.PortError as exc:
        raise CliError(str(exc)) from None
    link = BlockingLink(port, reconnect=False)
    changed = False
    try:
        link.open()
        if args.defaults:
            link.command(P.ConfigDefaults())
            print("calibrate: defaults loaded")
            changed = True
        if restore:
            restored = link.run(config.apply_backup, link.link, restore)
            print(f"calibrate: restored {restored} value(s) from {args.from_file} "
                  f"({len(restore) - restored} already as in the file)")
            changed = changed or restored > 0
        for key, index, value in changes:
            link.run(config.set_value, link.link, key, index, value)
            changed = True
        if jog is not None:
            changed = run_jog(link, P, jog, args.store) or changed
        if args.save:
            link.command(P.ConfigSave(), answer_ms=1000)
            print("calibrate: saved to EEPROM")
        cfg = link.run(config.read_all, link.link)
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
        try:
            Path(args.to).write_text(json.dumps(cfg, indent=2) + "\n", encoding="utf-8")
        except OSError as exc:
            raise CliError(f"--to {args.to}: cannot write: {exc.strerror}") from None
        print(f"calibrate: written to {args.to} (seagr-host calibrate --from {args.to} restores it)")
    if changed and not args.save:
        print(f"calibrate: {NOT_SAVED}")
    return 0


def _to_problem(path) -> str | None:
    """Why --to cannot be written, found before the port is opened: a folder, a FIFO (writing would wait for a
    reader) or a socket, or a folder that is not there. A device is written to (a full one says so after the board was read)."""
    if not (path.is_char_device() or path.is_block_device()) and (special := special_file(path)) is not None:
        return f"--to {special}"  # a FIFO or a socket, in the words every option that reads a file uses
    if path.is_dir():
        return f"--to {path}: is a directory; give a file name (e.g. {path / 'config.json'})"
    if not path.parent.is_dir():
        return f"--to {path}: no folder {path.parent}"
    return None


def run_jog(link, P, jog: tuple[int, int | None], store: str | None) -> bool:
    """Move one joint (its rest pose, so the board glides it) and store neutral/min/max when asked; whether anything was stored."""
    from ..errors import CliError
    servo, target = jog
    s = P.Servo(servo)
    pin = P.SERVO_PINS[s]
    cal = {k: link.config_get(getattr(P.ConfigKey, f"SERVO_{k.upper()}_US"), servo) for k in config.STORE}
    print(f"calibrate: jogging {s.name.lower()} on D{pin} (neutral {cal['neutral']}, limits {cal['min']}..{cal['max']} us); "
          "watch it")
    if target is None:
        import sys

        from ..session.keys import KeyReader
        if not KeyReader.usable():
            raise CliError("--jog without =US needs a terminal for its keys; give --jog JOINT=US instead")
        return _jog_keys(link, P, servo, cal, sys.stdin)
    if not cal["min"] <= target <= cal["max"]:
        raise CliError(f"--jog {s.name.lower()}={target}: outside its calibrated limits {cal['min']}..{cal['max']} us "
                       f"(widen them first with --set servo_min_us:{s.name.lower()}=... or servo_max_us)")
    pos = link.run(config.step_to, link.link, servo, cal["neutral"], target)
    print(f"calibrate: {s.name.lower()} (D{pin}) at {pos} us")
    if store is None:
        link.run(config.step_to, link.link, servo, pos, cal["neutral"])
        print(f"calibrate: nothing stored (--store neutral|min|max keeps {pos} us); {s.name.lower()} back at {cal['neutral']} us")
        return False
    link.run(config.store_pose, link.link, servo, store, pos, cal)
    return True


def _jog_keys(link, P, servo: int, cal: dict[str, int], stream) -> bool:
    """Step the joint with keys until q; whether anything was stored."""
    import os
    import select
    import termios
    import tty
    fd = stream.fileno()
    saved = termios.tcgetattr(fd)
    steps = {"+": JOG_STEP_US, "=": JOG_STEP_US, "-": -JOG_STEP_US, "]": JOG_BIG_STEP_US, "[": -JOG_BIG_STEP_US}
    stores = {"n": "neutral", "l": "min", "h": "max"}
    name = P.Servo(servo).name.lower()
    print(f"calibrate: keys: +/- {JOG_STEP_US} us, ]/[ {JOG_BIG_STEP_US} us, n = store as neutral, l = as min, "
          "h = as max, q = done", flush=True)
    pos, stored = cal["neutral"], False
    tty.setcbreak(fd)
    try:
        while True:
            ready, _, _ = select.select([fd], [], [], 0.2)
            if not ready:
                continue
            key = os.read(fd, 1).decode("ascii", "replace")
            if key in ("q", ""):
                break
            if key in steps:
                want = max(cal["min"], min(cal["max"], pos + steps[key]))
                if want == pos:
                    print(f"calibrate: {name} at its calibrated {'minimum' if steps[key] < 0 else 'maximum'} {pos} us "
                          "(widen it with --set to go further)", flush=True)
                    continue
                pos = want
                link.config_set(P.ConfigKey.SERVO_NEUTRAL_US, servo, pos)
                print(f"calibrate: {name} at {pos} us", flush=True)
            elif key in stores:
                link.run(config.store_pose, link.link, servo, stores[key], pos, cal)
                pos, stored = cal["neutral"], True
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)
    if pos != cal["neutral"]:
        link.run(config.step_to, link.link, servo, pos, cal["neutral"])
    print(f"calibrate: {name} back at its neutral {cal['neutral']} us", flush=True)
    return stored
