"""The board's configuration over the link: key names and ranges, reading all, setting with the range allowed now, backups, gliding a joint."""
from __future__ import annotations

import asyncio
from typing import Callable

from .. import _protocol as P
from ..errors import CliError
from .link import NackError

JOG_MOVE_STEP_US = 100  # a --jog move goes in steps of at most this much...
GLIDE_S = 0.7  # ...each given the time of the board's glide to a changed rest pose (600 ms)
STORE = ("neutral", "min", "max")


def parse_assignment(text: str) -> tuple[int, int, int]:
    """KEY[:SERVO]=VALUE as (key, index, value); ValueError naming what is wrong."""
    lhs, sep, value = text.partition("=")
    if not sep:
        raise ValueError(f"{text!r}: expected KEY[:SERVO]=VALUE")
    key, index = parse_name(lhs, text)
    try:
        v = int(value, 0)
    except ValueError:
        raise ValueError(f"{text!r}: value {value!r} is not an integer") from None
    spec = P.CONFIG_SPECS[P.ConfigKey(key)]
    if not spec.minimum <= v <= spec.maximum:
        raise ValueError(f"refused: {text}: {describe_range(key, spec.minimum, spec.maximum)}")
    return key, index, v


def parse_name(lhs: str, text: str) -> tuple[int, int]:
    """KEY[:SERVO] as (key, index); ValueError naming what is wrong."""
    key_name, _, servo_name = lhs.strip().partition(":")
    try:
        key = P.CONFIG_FORMER_NAMES.get(key_name.strip().lower()) or P.ConfigKey[key_name.strip().upper()]
    except KeyError:
        raise ValueError(f"{text!r}: unknown key {key_name!r} (one of {', '.join(k.name.lower() for k in P.ConfigKey)})") from None
    per_servo = P.CONFIG_SPECS[key].per_servo
    if per_servo != bool(servo_name):
        raise ValueError(f"{text!r}: {'servo keys need :SERVO' if per_servo else 'only servo keys take :SERVO'}")
    index = 0
    if servo_name:
        index = parse_servo(servo_name, text)
    return int(key), int(index)


def parse_servo(name: str, text: str) -> int:
    """A servo's name as its index; ValueError naming the servos."""
    try:
        return int(P.Servo[name.strip().upper()])
    except KeyError:
        raise ValueError(f"{text!r}: unknown servo {name!r} (one of {', '.join(s.name.lower() for s in P.Servo)})") from None


def name_of(key: int, index: int) -> str:
    """key or key:servo."""
    spec = P.CONFIG_SPECS[P.ConfigKey(key)]
    return P.ConfigKey(key).name.lower() + (f":{P.Servo(index).name.lower()}" if spec.per_servo else "")


def describe_range(key: int, lo: int, hi: int) -> str:
    """'the board allows LO..HI UNIT for KEY'."""
    spec = P.CONFIG_SPECS[P.ConfigKey(key)]
    unit = f" {spec.unit}" if spec.unit else ""
    if P.ConfigKey(key) == P.ConfigKey.SERVO_DIRECTION:
        return "the board allows -1 or 1"
    return f"the board allows {lo}..{hi}{unit}" if lo <= hi else "no value fits the other settings now"


def allowed_now(key: int, index: int, cfg: dict[str, int]) -> tuple[int, int, str]:
    """The range the board accepts for key:index given the other values it holds, and the rule that narrows it."""
    K = P.ConfigKey
    spec = P.CONFIG_SPECS[K(key)]
    lo, hi, why = spec.minimum, spec.maximum, ""
    if K(key) in (K.D_MIN_MM, K.D_MAX_MM, K.HYSTERESIS_MM):
        d_min, d_max, hyst = cfg["d_min_mm"], cfg["d_max_mm"], cfg["hysteresis_mm"]
        why = (f" (d_min_mm + hysteresis_mm must stay below d_max_mm, and d_max_mm + hysteresis_mm within "
               f"{P.ZONE_REACH_MM} mm; now d_min_mm {d_min}, d_max_mm {d_max}, hysteresis_mm {hyst})")
        if K(key) == K.D_MIN_MM:
            hi = min(hi, d_max - hyst - 1)
        elif K(key) == K.D_MAX_MM:
            lo, hi = max(lo, d_min + hyst + 1), min(hi, P.ZONE_REACH_MM - hyst)
        else:
            hi = min(hi, d_max - d_min - 1, P.ZONE_REACH_MM - d_max)
    elif K(key) in (K.SERVO_MIN_US, K.SERVO_MAX_US, K.SERVO_NEUTRAL_US):
        s = P.Servo(index).name.lower()
        s_min, s_max, s_neutral = (cfg[f"{k}:{s}"] for k in ("servo_min_us", "servo_max_us", "servo_neutral_us"))
        why = f" (min <= neutral <= max and min < max; now {s} min {s_min}, neutral {s_neutral}, max {s_max} us)"
        if K(key) == K.SERVO_MIN_US:
            hi = min(hi, s_neutral, s_max - 1)
        elif K(key) == K.SERVO_MAX_US:
            lo = max(lo, s_neutral, s_min + 1)
        else:
            lo, hi = max(lo, s_min), min(hi, s_max)
    return lo, hi, why


async def read_all(link) -> dict[str, int]:
    """Every configuration value, servo keys as key:servo."""
    out = {}
    for key, spec in P.CONFIG_SPECS.items():
        for index in (P.Servo if spec.per_servo else (0,)):
            out[name_of(key, index)] = await link.config_get(key, index)
    return out


async def set_value(link, key: int, index: int, value: int, say: Callable[[str], None] = print) -> int:
    """CONFIG_SET one value and say it; a refusal names the range the board accepts now."""
    name = name_of(key, index)
    try:
        got = await link.config_set(key, index, value)
    except NackError as exc:
        if exc.reason == P.NackReason.BAD_VALUE:
            lo, hi, why = allowed_now(key, index, await read_all(link))
            raise CliError(f"refused: {name}={value}: {describe_range(key, lo, hi)} now{why}") from None
        if exc.reason == P.NackReason.WRONG_STATE:
            raise CliError(f"refused: {name}={value}: servo calibration changes only while nobody is in the zone "
                           "(gate idle or sonar fault); ask the visitor to step away") from None
        if exc.reason == P.NackReason.STOPPED:
            raise CliError(f"refused: {name}={value}: STOP is latched (seagr-host resume first)") from None
        raise
    say(f"calibrate: {name} = {got}")
    return got


def load_backup(path) -> list[tuple[int, int, int]]:
    """The (key, index, value) triples of a --to file; ValueError as file:line: problem."""
    import json

    from ..paths import special_file
    if (special := special_file(path)) is not None:
        raise ValueError(special)
    try:
        text = path.read_text(encoding="utf-8")
    except IsADirectoryError:
        raise ValueError(f"{path}: is a directory, not a --to backup") from None
    except OSError as exc:
        raise ValueError(f"{path}: cannot read: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        line = path.read_bytes().count(b"\n", 0, exc.start) + 1
        raise ValueError(f"{path}:{line}: not UTF-8 text ({exc.reason} at byte {exc.start}); "
                         "calibrate --to writes UTF-8 JSON") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}:{exc.lineno}: not JSON: {exc.msg}") from None
    except RecursionError:
        raise ValueError(f"{path}:1: not a --to backup: nested too deep") from None
    except ValueError as exc:  # an integer of thousands of digits
        import re
        digits = re.search(r"\d{4000,}", text)
        line = text.count("\n", 0, digits.start()) + 1 if digits else 1
        raise ValueError(f"{path}:{line}: not a --to backup: {exc}") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}:1: expected an object of KEY[:SERVO]: VALUE (as calibrate --to writes)")
    out = []
    for name, value in data.items():
        line = next((i for i, ln in enumerate(text.splitlines(), 1) if f'"{name}"' in ln), 1)
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{path}:{line}: {name}: value {value!r} is not an integer")
        try:
            out.append(parse_assignment(f"{name}={value}"))
        except ValueError as exc:
            raise ValueError(f"{path}:{line}: {exc}") from None
    return out


async def apply_backup(link, values: list[tuple[int, int, int]], say: Callable[[str], None] = print) -> int:
    """Set every value that differs, in passes, so values that depend on each other land in any order; how many were set."""
    pending = [(k, i, v) for k, i, v in values if await link.config_get(k, i) != v]
    count = len(pending)
    while pending:
        refused = []
        for key, index, value in pending:
            try:
                await link.config_set(key, index, value)
            except NackError as exc:
                if exc.reason != P.NackReason.BAD_VALUE:
                    raise
                refused.append((key, index, value))
        if len(refused) == len(pending):
            key, index, value = refused[0]
            await set_value(link, key, index, value, say)  # raises with the range the board accepts now
            raise CliError(f"refused: {name_of(key, index)}={value}")
        pending = refused
    return count


def parse_jog(text: str) -> tuple[int, int | None]:
    """JOINT[=US] as (servo index, target us or None for keys)."""
    name, sep, value = text.partition("=")
    servo = parse_servo(name, text)
    if servo == P.Servo.BASE:
        raise ValueError(f"{text!r}: the base is a drive, not a joint: it cannot be jogged")
    if not sep:
        return servo, None
    try:
        return servo, int(value, 0)
    except ValueError:
        raise ValueError(f"{text!r}: {value!r} is not a pulse in us") from None


async def step_to(link, servo: int, start: int, target: int) -> int:
    """Move the joint's rest pose from start to target in steps of JOG_MOVE_STEP_US, each glided; where it ends."""
    pos = start
    while pos != target:
        pos += max(-JOG_MOVE_STEP_US, min(JOG_MOVE_STEP_US, target - pos))
        await link.config_set(P.ConfigKey.SERVO_NEUTRAL_US, servo, pos)
        await asyncio.sleep(GLIDE_S)
    return pos


async def store_pose(link, servo: int, what: str, pos: int, cal: dict[str, int],
                     say: Callable[[str], None] = print) -> None:
    """Store pos as the joint's neutral, min or max; the rest pose returns to the stored neutral."""
    name = P.Servo(servo).name.lower()
    if what == "neutral":
        cal["neutral"] = pos
    else:
        key = P.ConfigKey.SERVO_MIN_US if what == "min" else P.ConfigKey.SERVO_MAX_US
        await set_value(link, key, servo, pos, say)
        cal[what] = pos
        if what == "min" and cal["neutral"] < pos or what == "max" and cal["neutral"] > pos:
            say(f"calibrate: {name} neutral {cal['neutral']} us is outside the limits now: neutral set to {pos} us")
            cal["neutral"] = pos
    if cal["neutral"] != pos:
        await step_to(link, servo, pos, cal["neutral"])
    else:
        await link.config_set(P.ConfigKey.SERVO_NEUTRAL_US, servo, pos)
    say(f"calibrate: {name} {what} = {pos} us stored (neutral {cal['neutral']}, limits {cal['min']}..{cal['max']} us)")
