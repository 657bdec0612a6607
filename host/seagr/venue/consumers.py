"""The venue's side: RecordStream (every robot's records once, gaps asked again), a short-lived listener, the venue-wide
STOP/RESUME (venue_command, command_text, venue_cli) and VenueWatcher; each with its own paho client and thread."""
from __future__ import annotations

import json
import threading
import time
import uuid
from typing import Any, Callable

from .. import records as R
from .options import VenueConfig, VenueError, config_from_args
from .view import StatusBoard, view_of
from .wire import KEEPALIVE_S, PAYLOAD_VERSION, clean_text, connect_reason, make_client

ACK_WAIT_S = 3.0  # seagr-host stop --venue waits this long for the robots' acknowledgements


class RecordStream:
    """A consumer of every robot's records: duplicates dropped by id, gaps (a broker that lost records) asked again by replay.

    on_record(record) gets each record once, in each robot's order as far as the broker kept it; a
    record that comes by replay comes late, flagged "replay": true.
    """

    def __init__(self, cfg: VenueConfig, on_record: Callable[[dict[str, Any]], None], client_id: str | None = None,
                 replay_after_s: float = 0.5) -> None:
        self.cfg, self.on_record, self.replay_after_s = cfg, on_record, replay_after_s
        self._lock = threading.Lock()
        self._have: dict[str, set[int]] = {}
        self._top: dict[str, int] = {}  # robot -> the highest seq known to exist (received or announced)
        self._low: dict[str, int] = {}  # robot -> every seq up to this one has been received
        self._asked: dict[tuple[str, int], float] = {}
        self.duplicates = 0
        self.replays_asked = 0
        self.client = make_client(cfg, client_id or f"seagr-{cfg.venue}-stream-{uuid.uuid4().hex[:8]}", clean=False)
        self.client.on_connect = lambda c, u, f, r, p=None: c.subscribe(
            [(f"{cfg.base}/robot/+/records", 1), (f"{cfg.base}/robot/+/status", 1)])
        self.client.on_message = self._message
        self.client.connect_async(cfg.host, cfg.port, keepalive=KEEPALIVE_S)
        self.client.loop_start()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._watch_gaps, name="seagr-venue-stream", daemon=True)
        self._thread.start()

    def _message(self, client: Any, userdata: Any, msg: Any) -> None:
        """A record (kept once) or a status (its last_seq shows a lost tail)."""
        parts = msg.topic.split("/")
        if len(parts) != 6 or not msg.payload:
            return
        try:
            body = json.loads(msg.payload)
            robot = parts[4]
            seq = int(body["last_seq" if parts[5] == "status" else "seq"])
        except (ValueError, KeyError, TypeError):
            return
        with self._lock:
            self._top[robot] = max(self._top.get(robot, 0), seq)
            if parts[5] != "records":
                return
            have = self._have.setdefault(robot, set())
            if seq in have or seq <= self._low.get(robot, 0):
                self.duplicates += 1
                return
            have.add(seq)
            low = self._low.get(robot, 0)
            while low + 1 in have:
                low += 1
                have.discard(low)  # below the low-water mark nothing needs remembering
            self._low[robot] = low
        self.on_record(body)

    def missing(self, robot: str) -> list[int]:
        """The seqs of robot known to exist but not received."""
        with self._lock:
            have = self._have.get(robot, set())
            return [s for s in range(self._low.get(robot, 0) + 1, self._top.get(robot, 0) + 1) if s not in have]

    def _watch_gaps(self) -> None:
        """Ask each robot again for what is missing (each gap at most every replay_after_s)."""
        while not self._stop.wait(self.replay_after_s):
            with self._lock:
                robots = list(self._top)
            for robot in robots:
                gaps = _runs(self.missing(robot))
                now = time.monotonic()
                for first, last in gaps[:20]:
                    if now - self._asked.get((robot, first), 0.0) < self.replay_after_s * 2:
                        continue
                    self._asked[(robot, first)] = now
                    self.replays_asked += 1
                    self.client.publish(f"{self.cfg.base}/robot/{robot}/replay",
                                        json.dumps({"from": first, "to": last}), qos=1)

    def close(self) -> None:
        """Stop consuming."""
        self._stop.set()
        self._thread.join(2.0)
        self.client.disconnect()
        self.client.loop_stop()


def _runs(seqs: list[int]) -> list[tuple[int, int]]:
    """Sorted numbers as (first, last) runs."""
    out: list[tuple[int, int]] = []
    for s in seqs:
        if out and s == out[-1][1] + 1:
            out[-1] = (out[-1][0], s)
        else:
            out.append((s, s))
    return out


class Listener:
    """A short-lived client of the venue: retained statuses and acknowledgements as they come."""

    def __init__(self, cfg: VenueConfig, topics: list[str]) -> None:
        self.cfg = cfg
        self.board = StatusBoard()
        self.connected = threading.Event()
        self.refused: str | None = None
        self._acks: dict[str, dict[str, dict[str, Any]]] = {}  # command id -> robot -> its acknowledgement
        self._cond = threading.Condition()  # notified at every status and acknowledgement
        self.client = make_client(cfg, f"seagr-{cfg.venue}-cli-{uuid.uuid4().hex[:8]}")
        self.client.on_connect = lambda c, u, f, reason, p=None: self._connect(reason, topics)
        self.client.on_message = self._message
        try:
            self.client.connect(cfg.host, cfg.port, keepalive=KEEPALIVE_S)
        except (OSError, ValueError) as exc:
            hint = " (trust the broker's CA with --mqtt-ca FILE)" if "CERTIFICATE_VERIFY_FAILED" in str(exc) else ""
            raise VenueError(f"--mqtt {cfg.url}: cannot reach the broker: {exc}{hint}") from None
        self.client.loop_start()

    def _connect(self, reason: Any, topics: list[str]) -> None:
        """Subscribe once connected, or remember why not."""
        if reason.is_failure:
            self.refused = connect_reason(reason)
        else:
            self.client.subscribe([(t, 1) for t in topics])
        self.connected.set()

    def wait_connected(self, timeout_s: float = 5.0) -> None:
        """Connected, or VenueError saying why not."""
        if not self.connected.wait(timeout_s):
            self.close()
            raise VenueError(f"--mqtt {self.cfg.url}: no answer from the broker in {timeout_s:.0f} s")
        if self.refused:
            self.close()
            raise VenueError(f"--mqtt {self.cfg.url}: the broker refused the connection: {self.refused}")

    def _message(self, client: Any, userdata: Any, msg: Any) -> None:
        """A status (retained or fresh) or an acknowledgement."""
        if not self.board.take(msg.topic, msg.payload):
            self._ack(msg)
        with self._cond:
            self._cond.notify_all()

    def _ack(self, msg: Any) -> None:
        """A robot's acknowledgement of a venue command, with when it came."""
        parts = msg.topic.split("/")
        if len(parts) != 6 or parts[3] != "robot" or parts[5] != "ack" or not msg.payload:
            return
        try:
            body = json.loads(msg.payload)
        except ValueError:
            return
        if not isinstance(body, dict):
            return
        with self._cond:
            self._acks.setdefault(str(body.get("id")), {})[parts[4]] = {**body, "t": time.monotonic()}

    def snapshot(self) -> tuple[dict[str, dict[str, Any]], dict[str, float]]:
        """(robot -> its last status, robot -> when it came on the monotonic clock), as copies."""
        return self.board.snapshot()

    def view(self) -> dict[str, Any]:
        """The venue view of the statuses so far: venue, broker, robots (rows)."""
        return view_of(self.cfg, self.board)

    def acks(self, cid: str) -> dict[str, dict[str, Any]]:
        """The acknowledgements of one command so far: robot -> its answer (with "t", when it came)."""
        with self._cond:
            return dict(self._acks.get(cid, {}))

    def wait(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        """Wait until predicate() holds (checked at every message) or timeout_s."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while not predicate():
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
            return True

    def close(self) -> None:
        """Disconnect."""
        self.client.disconnect()
        self.client.loop_stop()


def venue_command(cfg: VenueConfig, command: str, by: str = "seagr-host", settle_s: float = 0.3,
                  timeout_s: float = ACK_WAIT_S) -> tuple[str, dict[str, dict[str, Any]], list[str]]:
    """Send STOP or RESUME to every robot of the venue (retained, so robots starting later obey a STOP too).

    Returns (command id, acknowledgements by robot with their round trip in ms, robots online that did not answer).
    """
    listener = Listener(cfg, [f"{cfg.base}/robot/+/status", f"{cfg.base}/robot/+/ack"])
    try:
        listener.wait_connected()
        time.sleep(settle_s)  # the retained statuses: which robots are online
        online = sorted(r for r, s in listener.snapshot()[0].items() if s.get("online"))
        cid = uuid.uuid4().hex
        t0 = time.monotonic()
        info = listener.client.publish(f"{cfg.base}/cmd", json.dumps({"v": PAYLOAD_VERSION, "command": command, "id": cid,
                                                                      "by": by, "wall": R.wall_now()}), qos=1, retain=True)
        info.wait_for_publish(timeout_s)
        listener.wait(lambda: all(r in listener.acks(cid) for r in online), timeout_s)
        acks = {r: {**a, "ms": round((a["t"] - t0) * 1000.0, 1)} for r, a in listener.acks(cid).items()}
        return cid, acks, [r for r in online if r not in acks]
    finally:
        listener.close()


def command_text(name: str, cfg: VenueConfig, command: str, acks: dict[str, dict[str, Any]], missing: list[str]) -> tuple[list[str], int]:
    """What stop/resume --venue print, and their exit status."""
    lines = [f"{name}: robot {r}: {clean_text(a.get('answer'), 160)} ({a['ms']:.0f} ms)" for r, a in sorted(acks.items())]
    lines += [f"{name}: robot {r}: online but did not answer in {ACK_WAIT_S:.0f} s" for r in missing]
    ok = all(a.get("ok") for a in acks.values()) and not missing
    if not acks and not missing:
        lines.append(f"{name}: no robot of venue {cfg.venue} is online; the {command.upper()} stays on the broker "
                     "(retained) and reaches each robot when it connects")
        return lines, 1
    lines.append(f"{name}: venue {cfg.venue}: {command.upper()} reached {len(acks)} of {len(acks) + len(missing)} "
                 f"online robot(s)" + (f", slowest {max(a['ms'] for a in acks.values()):.0f} ms" if acks else ""))
    return lines, 0 if ok else 1


def venue_cli(name: str, args: Any) -> int:
    """seagr-host stop|resume --mqtt URL --venue V: the command to every robot, each one's answer; exit status."""
    from ..errors import CliError
    try:
        cfg = config_from_args(args)
        if cfg is None:
            raise VenueError("--venue needs --mqtt")
        if getattr(args, "port", None):
            raise VenueError("--port and --venue: give one (a single robot, or the whole venue)")
        _, acks, missing = venue_command(cfg, name, by=f"seagr-host {name}")
    except VenueError as exc:
        raise CliError(str(exc)) from None
    lines, rc = command_text(name, cfg, name, acks, missing)
    for line in lines:
        print(line)
    return rc


class VenueWatcher:
    """A live view of the venue from the robots' retained statuses, on a client of its own (seagr-host venue)."""

    def __init__(self, cfg: VenueConfig) -> None:
        self.cfg = cfg
        self._listener = Listener(cfg, [f"{cfg.base}/robot/+/status"])
        self._listener.wait_connected()

    def snapshot(self) -> list[dict[str, Any]]:
        """Every robot seen: name, online, state, greetings per hour, faults, last seen (wall and seconds ago)."""
        return self._listener.view()["robots"]

    def view(self) -> dict[str, Any]:
        """The venue view as data: venue, broker, robots."""
        return self._listener.view()

    def close(self) -> None:
        """Stop watching."""
        self._listener.close()


def venue_view(watcher: VenueWatcher) -> dict[str, Any]:
    """The venue view as data (seagr-host venue): venue, broker, robots."""
    return watcher.view()
