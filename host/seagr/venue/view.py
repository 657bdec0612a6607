"""The venue view: the robots' statuses as they arrive, as rows (state, greetings per hour, faults, last seen) and as terminal lines."""
from __future__ import annotations

import json
import threading
import time
from typing import Any

from .options import NAME_RX, VenueConfig
from .wire import clean_text, number

MAX_ROBOTS = 256  # robots of one venue the view keeps (memory stays flat whatever names appear on the broker)


class StatusBoard:
    """The robots' last statuses (retained or fresh), taken on a client's network thread, read from any thread."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._statuses: dict[str, dict[str, Any]] = {}
        self._seen_at: dict[str, float] = {}  # robot -> monotonic s of its last status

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
            self._statuses[parts[4]] = body
            self._seen_at[parts[4]] = time.monotonic()
        return True

    def snapshot(self) -> tuple[dict[str, dict[str, Any]], dict[str, float]]:
        """(robot -> its last status, robot -> when it came on the monotonic clock), as copies."""
        with self._lock:
            return dict(self._statuses), dict(self._seen_at)

    def rows(self) -> list[dict[str, Any]]:
        """Every robot seen: name, online, state, greetings per hour, faults, last seen (wall and seconds ago)."""
        statuses, seen = self.snapshot()
        now = time.monotonic()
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
                        "seen_s_ago": round(now - seen.get(robot, now), 1)})
        return out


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
        seen = f"{r['last_seen'][11:19]} ({r['seen_s_ago']:.0f} s ago)" if r["last_seen"] else "-"
        lines.append(f"{r['robot']:<16} {r['state'] if r['online'] else 'offline':<12} {r['greetings_hour']:>7} "
                     f"{r['greetings']:>6} {r['fallbacks']:>6} {r['queued']:>6}  {seen:<22} {faults}")
    return lines
