"""The venue view: the robots' statuses as they arrive, as rows (state, greetings per hour, faults, last seen) and as terminal lines."""
from __future__ import annotations

import json
import threading
from datetime import datetime
from typing import Any

from .options import NAME_RX, VenueConfig
from .wire import clean_text, number

MAX_ROBOTS = 256  # robots of one venue the view keeps (memory stays flat whatever names appear on the broker)
KEPT = ("greetings", "greetings_hour", "fallbacks", "visits", "faults", "queued", "wall", "gate")  # what a last will
# (which the broker sends for a robot that died, written when it connected) does not know: the robot's last word stands


class StatusBoard:
    """The robots' last statuses (retained or fresh), taken on a client's network thread, read from any thread."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._statuses: dict[str, dict[str, Any]] = {}

    def take(self, topic: str, payload: bytes) -> bool:
        """A message on seagr/v1/<venue>/robot/<robot>/status: kept when it is one (True); anything else is ignored."""
        parts = topic.split("/")
        if len(parts) != 6 or parts[3] != "robot" or parts[5] != "status" or not payload:
            return False
        if not NAME_RX.match(parts[4]):
            return False  # not a robot's name: never shown
        try:
            body = json.loads(payload)
        except ValueError:
            return False
        if not isinstance(body, dict):
            return False
        with self._lock:
            if parts[4] not in self._statuses and len(self._statuses) >= MAX_ROBOTS:
                return True  # a status, but of one robot too many (names made up on the broker): not kept
            before = self._statuses.get(parts[4], {})
            self._statuses[parts[4]] = {**{k: before[k] for k in KEPT if k in before and k not in body}, **body}
        return True

    def snapshot(self) -> tuple[dict[str, dict[str, Any]], dict[str, float]]:
        """(robot -> its last status, robot -> seconds since it last spoke, by its status' wall), as copies."""
        with self._lock:
            statuses = dict(self._statuses)
        now = datetime.now().astimezone()
        return statuses, {robot: ago for robot, s in statuses.items() if (ago := _ago(s.get("wall"), now)) is not None}

    def rows(self) -> list[dict[str, Any]]:
        """Every robot seen: name, online, state, greetings per hour, faults, last seen (when it last spoke: the
        wall of its last own status, seconds ago and that in words, "?" for a wall that is no time; a last will keeps
        what the robot said last)."""
        statuses, seen = self.snapshot()
        out = []
        for robot, s in sorted(statuses.items()):
            faults = s.get("faults") if isinstance(s.get("faults"), dict) else {}
            out.append({"robot": robot, "online": bool(s.get("online")), "state": clean_text(s.get("state", "?"), 24),
                        "reason": clean_text(s.get("reason", ""), 24),
                        "gate": clean_text(s.get("gate", ""), 24), "greetings_hour": number(s.get("greetings_hour")),
                        "greetings": number(s.get("greetings")), "fallbacks": number(s.get("fallbacks")),
                        "faults": {clean_text(k, 32): (v if number(v) else clean_text(v, 40))
                                   for k, v in list(faults.items())[:12] if v},
                        "queued": number(s.get("queued")), "last_seen": clean_text(s.get("wall", ""), 32),
                        "seen_s_ago": round(seen[robot], 1) if robot in seen else None,
                        "seen_ago": ago_text(seen.get(robot))})
        return out


def _ago(wall: Any, now: datetime) -> float | None:
    """Seconds from an ISO wall stamp to now (never below 0: another machine's clock may be ahead), None if none."""
    try:
        then = datetime.fromisoformat(str(wall))
        return max(0.0, (now - (then if then.tzinfo else then.astimezone())).total_seconds())
    except (TypeError, ValueError):
        return None


def ago_text(seconds: float | None) -> str:
    """How long ago, in words that fit a column: 42 s, 5 min, 3 h, 2 d."""
    if seconds is None:
        return "?"
    for unit, size in (("d", 86400), ("h", 3600), ("min", 60)):
        if seconds >= 2 * size:
            return f"{seconds // size:.0f} {unit}"
    return f"{seconds:.0f} s"


def view_of(cfg: VenueConfig, board: StatusBoard) -> dict[str, Any]:
    """The venue view as data (the console's venue page, seagr-host venue --json): venue, broker, robots."""
    return {"venue": cfg.venue, "broker": cfg.url, "robots": board.rows()}


def render_view(view: dict[str, Any]) -> list[str]:
    """The venue view as terminal lines: one robot a line."""
    robots = view["robots"]
    lines = [f"venue {view['venue']} on {view['broker']}: {sum(r['online'] for r in robots)} of {len(robots)} robot(s) online",
             f"{'robot':<16} {'state':<12} {'greet/h':>7} {'total':>6} {'fallbk':>6} {'queued':>6}  {'last seen':<22} faults"]
    for r in robots:
        faults = ", ".join(f"{k} {v}" for k, v in r["faults"].items()) or "-"
        seen = f"{r['last_seen'][11:19]} ({r['seen_ago']} ago)" if r["last_seen"] else "-"
        lines.append(f"{r['robot']:<16} {r['state'] if r['online'] else 'offline':<12} {r['greetings_hour']:>7} "
                     f"{r['greetings']:>6} {r['fallbacks']:>6} {r['queued']:>6}  {seen:<22} {faults}")
    return lines
