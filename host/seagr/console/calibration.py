"""The console's calibration actions: jog a joint within its limits, store neutral/min/max, set d_min/d_max, save; the same code as seagr-host calibrate."""
from __future__ import annotations

import asyncio
from typing import Any

from .. import _protocol as P
from ..board import config as cal
from ..board.link import LinkError, NackError

GATE_KEYS = ("d_min_mm", "d_max_mm")


class CalibrationError(Exception):
    """A calibration request the board (or its limits) refused; the message says why."""


class Calibration:
    """Calibration over a session's link, one request at a time; jogged joints go back to their neutral on close()."""

    def __init__(self, link: Any, echo: Any = print) -> None:
        self.link, self.echo = link, echo
        self._lock = asyncio.Lock()
        self.home: dict[int, int] = {}  # servo -> its stored neutral while it is jogged away from it

    async def _guarded(self, action, *args) -> Any:
        """Run one action alone (on the session's loop); the board's refusals and calibrate's own as CalibrationError."""
        from ..errors import CliError
        if self._lock.locked():
            raise CalibrationError("another calibration request is still running")
        await self._lock.acquire()
        try:
            return await action(*args)
        except CliError as exc:
            raise CalibrationError(str(exc)) from None
        except NackError as exc:
            if exc.reason == P.NackReason.WRONG_STATE:
                raise CalibrationError("refused: servo calibration changes only while nobody is in the zone "
                                       "(gate idle or sonar fault)") from None
            if exc.reason == P.NackReason.STOPPED:
                raise CalibrationError("refused: STOP is latched (RESUME first)") from None
            raise CalibrationError(f"refused: {exc}") from None
        except LinkError as exc:
            raise CalibrationError(f"link: {exc}") from None
        finally:
            self._lock.release()

    async def joints(self) -> list[dict[str, Any]]:
        """Every joint that can be jogged with its pin, limits, stored neutral and where it is now."""
        return await self._guarded(self._joints)

    async def _joints(self) -> list[dict[str, Any]]:
        """joints() without the lock."""
        out = []
        for s in P.Servo:
            if s == P.Servo.BASE:
                continue
            lo = await self.link.config_get(P.ConfigKey.SERVO_MIN_US, s)
            hi = await self.link.config_get(P.ConfigKey.SERVO_MAX_US, s)
            now = await self.link.config_get(P.ConfigKey.SERVO_NEUTRAL_US, s)
            out.append({"servo": s.name.lower(), "pin": P.SERVO_PINS[s], "min_us": lo, "max_us": hi,
                        "neutral_us": self.home.get(int(s), now), "at_us": now})
        return out

    async def gate(self) -> dict[str, Any]:
        """d_min, d_max and hysteresis as the board holds them, with the range each may take now."""
        return await self._guarded(self._gate)

    async def _gate(self) -> dict[str, Any]:
        """gate() without the lock."""
        values = {k: await self.link.config_get(getattr(P.ConfigKey, k.upper())) for k in (*GATE_KEYS, "hysteresis_mm")}
        ranges = {k: cal.allowed_now(int(getattr(P.ConfigKey, k.upper())), 0, values)[:2] for k in GATE_KEYS}
        return {**values, "ranges": ranges}

    async def jog(self, servo_name: str, target_us: int | None = None, step_us: int | None = None) -> dict[str, Any]:
        """Move one joint's rest pose to target_us, or by step_us (kept inside its limits), gliding as calibrate --jog does."""
        return await self._guarded(self._jog, servo_name, target_us, step_us)

    async def _jog(self, servo_name: str, target_us: int | None, step_us: int | None) -> dict[str, Any]:
        """jog() without the lock."""
        servo, _ = self._servo(servo_name)
        lo = await self.link.config_get(P.ConfigKey.SERVO_MIN_US, servo)
        hi = await self.link.config_get(P.ConfigKey.SERVO_MAX_US, servo)
        pos = await self.link.config_get(P.ConfigKey.SERVO_NEUTRAL_US, servo)
        if target_us is None:
            target_us = max(lo, min(hi, pos + int(step_us or 0)))
        elif not lo <= target_us <= hi:
            raise CalibrationError(f"{servo_name}={target_us}: outside its calibrated limits {lo}..{hi} us")
        self.home.setdefault(servo, pos)
        pos = await cal.step_to(self.link, servo, pos, target_us)
        return {"servo": servo_name, "at_us": pos, "neutral_us": self.home[servo], "min_us": lo, "max_us": hi}

    async def store(self, servo_name: str, what: str) -> dict[str, Any]:
        """Keep where the joint is as its neutral, min or max (calibrate's --store); it glides back to its neutral."""
        if what not in cal.STORE:
            raise CalibrationError(f"store {what!r}: one of {', '.join(cal.STORE)}")
        return await self._guarded(self._store, servo_name, what)

    async def _store(self, servo_name: str, what: str) -> dict[str, Any]:
        """store() without the lock."""
        servo, _ = self._servo(servo_name)
        pos = await self.link.config_get(P.ConfigKey.SERVO_NEUTRAL_US, servo)
        limits = {k: await self.link.config_get(getattr(P.ConfigKey, f"SERVO_{k.upper()}_US"), servo) for k in ("min", "max")}
        values = {"neutral": self.home.get(servo, pos), **limits}
        await cal.store_pose(self.link, servo, what, pos, values, self.echo)
        self.home.pop(servo, None)
        return {"servo": servo_name, "stored": what, "us": pos, "neutral_us": values["neutral"],
                "min_us": values["min"], "max_us": values["max"]}

    async def done(self, servo_name: str) -> dict[str, Any]:
        """Glide a jogged joint back to its neutral."""
        return await self._guarded(self._done, servo_name)

    async def _done(self, servo_name: str) -> dict[str, Any]:
        """done() without the lock."""
        servo, _ = self._servo(servo_name)
        pos = await self.link.config_get(P.ConfigKey.SERVO_NEUTRAL_US, servo)
        home = self.home.pop(servo, pos)
        await cal.step_to(self.link, servo, pos, home)
        return {"servo": servo_name, "at_us": home, "neutral_us": home}

    async def set_gate(self, values: dict[str, int]) -> dict[str, Any]:
        """Set d_min_mm and/or d_max_mm (checked as calibrate --set checks them; a refusal names the range allowed now)."""
        return await self._guarded(self._set_gate, values)

    async def _set_gate(self, values: dict[str, int]) -> dict[str, Any]:
        """set_gate() without the lock."""
        changes = []
        for name, value in values.items():
            if name not in GATE_KEYS:
                raise CalibrationError(f"{name}: only {', '.join(GATE_KEYS)} are set here")
            if isinstance(value, bool) or not isinstance(value, int):
                raise CalibrationError(f"{name}: {value!r} is not a whole number of mm")
            try:
                changes.append(cal.parse_assignment(f"{name}={value}"))
            except ValueError as exc:
                raise CalibrationError(str(exc)) from None
        pending = list(changes)
        for _ in range(2):  # two passes: either edge may first need the other one moved
            left = []
            for key, index, value in pending:
                try:
                    await self.link.config_set(key, index, value)
                except NackError as exc:
                    if exc.reason != P.NackReason.BAD_VALUE:
                        raise
                    left.append((key, index, value))
            pending = left
        for key, index, value in pending:
            await cal.set_value(self.link, key, index, value, self.echo)  # raises naming the range the board accepts now
        return await self._gate()

    async def save(self) -> str:
        """Write the configuration to EEPROM (as calibrate --save)."""
        return await self._guarded(self._save)

    async def _save(self) -> str:
        """save() without the lock."""
        for servo in list(self.home):
            await self._done(P.Servo(servo).name.lower())  # a jogged pose is no neutral until stored
        await self.link.command(P.ConfigSave(), answer_ms=1000)
        return "saved to EEPROM: the board boots with these values"

    async def close(self) -> None:
        """Every jogged joint back to its neutral (best effort: the link may be gone)."""
        for servo in list(self.home):
            try:
                await self._guarded(self._done, P.Servo(servo).name.lower())
            except CalibrationError:
                self.home.pop(servo, None)

    @staticmethod
    def _servo(name: str) -> tuple[int, str]:
        """A joint's name as its index (the base drive is no joint)."""
        try:
            servo, _ = cal.parse_jog(str(name))
        except ValueError as exc:
            raise CalibrationError(str(exc)) from None
        return servo, str(name)
