"""The robot's venue bridge: the session's records into the durable queue and out to the broker, its retained status
(read from the session's fold), the greeted-today markers, replays and the venue's STOP/RESUME, all on one thread."""
from __future__ import annotations

import json
import sqlite3
import threading
import time
import uuid
from collections import deque
from datetime import datetime, timedelta
from typing import Any, Callable

from .. import records as R
from ..records.summary import SummaryFold
from .greeted import GreetedToday, MarkerTable
from .netloop import ClientLoop
from .options import VenueConfig
from .outbox import MAX_REPLAY, Outbox
from .ranges import RecentlySent, merged
from .view import StatusBoard, view_of
from .wire import (KEEPALIVE_S, PAYLOAD_VERSION, WINDOW, clean_text, connect_reason, make_client, marker_key, marker_mac,
                   read_marker, salt_id)

RECORD_KINDS = ("session", "link", "event", "visit", "decision", "greet", "speech", "camera", "notice")
STATE_KINDS = ("link", "event", "status", "camera")  # records that may change the state the status says
STATUS_EVERY_S = 5.0  # the retained status is refreshed this often (and at every change of state)
TICK_S = 0.2  # the bridge's thread looks at the day, the window and the status at least this often
MEMORY_QUEUE = 10_000  # records kept in memory while the durable queue's database fails
INBOX_SIZE = R.QUEUE_SIZE  # records the bus hands over and the bridge's thread has not yet queued (as a bus subscriber's queue)
INBOX_TURN = 500  # records taken from the inbox per turn (the turn goes back to reading the broker in between)
MAX_REPLAY_REQUESTS = 100  # ranges asked for again waiting at most, merged (more are ignored: consumers ask again)
REPLAY_INTERVAL_S = 5.0  # a record is sent again at most once in this long, whoever asks and however often
REPLAY_CHUNK = 200  # records sent again per turn of the bridge's thread
STALE_S = 30.0  # a record handed to the MQTT client and connected this long without PUBACK is handed again
GOODBYE_S = 1.0  # at close, the offline status waits this long for its PUBACK
APPLIED_KEPT = 100  # venue commands remembered as carried out (memory stays flat over a day of them)
SUPERSEDED = "error: superseded by a newer venue command before it was carried out"  # the answer of one replaced


class InboxFull(Exception):
    """The bridge's thread is INBOX_SIZE records behind: the bus counts the record as failed for the venue (and says so)."""


class VenueBridge:
    """A RecordBus subscriber and one thread: records out in order, status, markers, replays, venue commands.

    Threads: the bus hands each record over inline (take: a bounded deque and a wake-up, never blocking the
    publisher); returning/greeted_by run on the greeting path; a venue command's answer comes from the session's
    thread. Each only queues and wakes the bridge's thread ("seagr-venue"), which alone queues records on disk
    (on_record), runs the MQTT client (paho's callbacks included) and publishes.
    """

    def __init__(self, cfg: VenueConfig, echo: Callable[[str], None] = print, name: str = "venue") -> None:
        assert cfg.robot and cfg.salt is not None and cfg.queue_path is not None
        self.cfg, self.echo, self.name = cfg, echo, name
        self.robot = cfg.robot
        self.outbox = Outbox(cfg.queue_path)
        self.greeted = GreetedToday(MarkerTable(self.outbox), self.robot, cfg.salt)
        self.salt_id = salt_id(cfg.salt)
        self._marker_key = marker_key(cfg.salt)
        self.fold = SummaryFold(keep_visits=False)  # the session's fold once attached; this one until then
        self.statuses = StatusBoard()  # every robot's status, once watch_venue() was asked (the console's venue page)
        self._attach_lock = threading.Lock()  # attached, operator, a command that came before attach(), in hand
        self._closing = threading.Event()
        self._acked = threading.Condition()  # notified at each PUBACK of a record (flush)
        self._close_within_s = 0.0
        self._connected = False
        self._ever_connected = False
        self._problem_said: str | None = None
        self._cmd_problem: str | None = None  # why venue commands cannot be received, as last said
        self._handed = 0  # the highest seq handed to the MQTT client in this process
        self._mids: dict[int, tuple[int, float]] = {}  # MQTT message id -> (seq, when handed)
        self._replays: list[tuple[int, int]] = []  # (first, last) seqs asked for again, disjoint, in order
        self._replayed = RecentlySent()  # seq ranges sent again lately (merged, at most RECENT_KEPT)
        self._markers: deque[tuple[str, str, str]] = deque()  # (day, venue hash, wall) of visitors first greeted here
        self._answers: deque[dict[str, Any]] = deque()  # venue commands answered by the session, to acknowledge
        self._inbox: deque[R.Record] = deque()  # records handed over by the bus, for on_record on the bridge's thread
        self._memory: deque[dict[str, Any]] = deque(maxlen=MEMORY_QUEUE)  # records waiting while the database fails
        self._status_due = 0.0
        self._status_key: tuple[Any, ...] | None = None  # the state last published
        self._subscribed_day: str | None = None
        self._watching = False
        self._watch_subscribed = False
        self._last_cmd: str | None = None
        self._waiting_cmd: tuple[str, str, str] | None = None  # a venue command that came before attach()
        self._attached = False
        self.operator: Any = None
        self.applied: deque[dict[str, Any]] = deque(maxlen=APPLIED_KEPT)  # venue commands carried out (the last ones)
        self._forgeries = 0  # markers ignored as not made by a robot of this venue
        self._in_hand = False  # a venue command handed to the session and not yet answered (one at a time: in order)
        self._next: tuple[str, str, str, float] | None = None  # the newest command waiting for that answer
        self.sub = None
        self.started = R.wall_now()
        t = cfg.base
        self.t_status, self.t_records = f"{t}/robot/{self.robot}/status", f"{t}/robot/{self.robot}/records"
        self.t_ack, self.t_cmd = f"{t}/robot/{self.robot}/ack", f"{t}/cmd"
        self.t_replay, self.t_statuses = f"{t}/robot/{self.robot}/replay", f"{t}/robot/+/status"
        self.client = make_client(cfg, f"seagr-{cfg.venue}-{self.robot}-{uuid.uuid4().hex[:8]}")
        self.client.will_set(self.t_status, self._status_payload(online=False, reason="lost"), qos=1, retain=True)
        self.client.on_connect = self._guard(self._on_connect)
        self.client.on_disconnect = self._guard(self._on_disconnect)
        self.client.on_publish = self._guard(self._on_publish)
        self.client.on_message = self._guard(self._on_message)
        self.client.connect_async(cfg.host, cfg.port, keepalive=KEEPALIVE_S)
        self._net = ClientLoop(self.client, lambda why: self._say(
            f"{self.name}: cannot connect to the broker {cfg.url} (retrying): records wait in {cfg.queue_path}; "
            "greeting goes on"))
        # the venue's commands on a connection of their own: a flood of markers or replay requests never delays a STOP
        self.cmd_client = make_client(cfg, f"seagr-{cfg.venue}-{self.robot}-cmd-{uuid.uuid4().hex[:8]}")
        self.cmd_client.on_connect = self._guard(self._cmd_connected)
        self.cmd_client.on_subscribe = self._guard(self._cmd_subscribed)
        self.cmd_client.on_message = self._guard(self._on_message)
        self.cmd_client.connect_async(cfg.host, cfg.port, keepalive=KEEPALIVE_S)
        self._net.add(self.cmd_client, lambda why: None)  # said by the records' connection, which fails alike
        self._thread = threading.Thread(target=self._run, name="seagr-venue", daemon=True)
        self._thread.start()
        waiting = self.outbox.count()
        if waiting:
            self.echo(f"{name}: {waiting} record(s) from an earlier run wait in {cfg.queue_path}: sent once the broker answers")

    # --- the session's side --------------------------------------------------------------------

    def attach(self, bus: R.RecordBus, operator: Any = None, fold: SummaryFold | None = None) -> None:
        """Subscribe to the session's records; operator (Session.operator) carries out a venue STOP/RESUME; fold is
        the session's summary fold, which the status reads (without one the bridge subscribes a fold of its own
        first). The last hour's greetings of an earlier run (read back from the queue) join the fold's count."""
        if fold is None:
            fold = SummaryFold(keep_visits=False)
            bus.subscribe("summary", fold.add_record, inline=True)  # before the bridge: folded when the bridge looks
        fold.add_earlier_greetings(self._greetings_last_hour())
        self.fold = fold
        self.sub = bus.subscribe("venue", self.take, inline=True)
        with self._attach_lock:
            self.operator, self._attached = operator, True
            waiting, self._waiting_cmd = self._waiting_cmd, None
        if waiting is not None:
            self._hand_over(*waiting)
        self._status_due = 0.0
        self._net.wake()

    def _greetings_last_hour(self) -> list[tuple[str, float]]:
        """The last hour's greetings this robot sent or queued (an earlier run's), as (wall, monotonic s now)."""
        now_wall, now_mono = datetime.now().astimezone(), time.monotonic()
        try:
            stamps = self.outbox.greetings_since((now_wall - timedelta(hours=1)).isoformat(timespec="milliseconds"))
        except sqlite3.Error:
            return []
        out = []
        for w in stamps:
            try:
                out.append((w, now_mono - (now_wall - datetime.fromisoformat(w)).total_seconds()))
            except (TypeError, ValueError):
                continue
        return out

    def watch_venue(self) -> None:
        """Keep every robot's status too (the console's venue page reads them with venue_view())."""
        self._watching = True
        self._net.wake()

    def venue_view(self) -> dict[str, Any]:
        """The venue as this robot's connection sees it: venue, broker, robots (and an error while the broker is away)."""
        view = view_of(self.cfg, self.statuses)
        if not self._connected:
            view["error"] = f"not connected to the broker {self.cfg.url} (retrying)"
        return view

    def returning(self, badge_id: str, log_hash: str | None = None) -> str | None:
        """Whether this visitor was greeted today anywhere in the venue: the robot that did, else None (nothing marked:
        the visitor is marked when the board acknowledges the GREET)."""
        return self.greeted.returning(badge_id, log_hash)

    def greeted_by(self, badge_id: str) -> str | None:
        """The robot that greeted this visitor today, as known now."""
        return self.greeted.greeted_by(badge_id)

    def wake(self) -> None:
        """Have the bridge's thread look at its queues now (any thread)."""
        self._net.wake()

    # --- the record stream ------------------------------------------------------------------------

    def take(self, record: R.Record) -> None:
        """The bus's inline hand-over (on the publisher's thread): into the inbox, the bridge's thread woken."""
        if len(self._inbox) >= INBOX_SIZE:
            raise InboxFull(f"{INBOX_SIZE} records wait for the bridge's thread")
        self._inbox.append(record)
        self._net.wake()

    def on_record(self, record: R.Record) -> None:
        """One record of the session: queue it for the broker (badges by the venue's hash), mark a visitor whose GREET
        the board acknowledged, have the status said again when the state changed."""
        if record.kind in STATE_KINDS:
            self._state_changed()
        if record.kind not in RECORD_KINDS:
            return
        d = record.as_dict()
        if isinstance(record, (R.DecisionMade, R.GreetSent)):
            vh = self.greeted.venue_hash_of(record.badge)
            d["badge"] = vh  # never the log's hash: the venue knows its own
            if isinstance(record, R.GreetSent) and vh is not None:
                day = self.greeted.mark_here(vh, record.wall)
                if day is not None:
                    self._markers.append((day, vh, record.wall))
        self._queue(d)

    def _state_changed(self) -> None:
        """The status goes out at once when the state it says changed (the fold has folded the record already)."""
        live = self.fold.snapshot()
        key = (live["state"], live["faults"]["camera"])
        if key != self._status_key:
            self._status_due = 0.0
            self._net.wake()

    def _queue(self, d: dict[str, Any]) -> None:
        """Into the durable queue with its id (in memory, bounded, while the database fails); the bridge's thread sends it."""
        if self._memory or not self._put(d):
            if len(self._memory) == self._memory.maxlen:
                self.outbox.dropped += 1
            self._memory.append(d)
        self._net.wake()

    def _put(self, d: dict[str, Any]) -> bool:
        """One record into the durable queue; False (said once) when the database fails (a full disk)."""
        robot = self.robot

        def payload(seq: int) -> str:
            """The record's payload: version, id, robot, seq, then the record."""
            return json.dumps({"v": PAYLOAD_VERSION, "id": f"{robot}:{seq}", "robot": robot, "seq": seq, **d},
                              ensure_ascii=False, separators=(",", ":"), default=str)
        try:
            self.outbox.put(payload)
            return True
        except sqlite3.Error as exc:
            self._say(f"{self.name}: the durable queue {self.cfg.queue_path} failed ({exc}): up to {MEMORY_QUEUE} "
                      "records wait in memory until it works again")
            return False

    # --- the bridge's thread -------------------------------------------------------------------

    def _run(self) -> None:
        """Turn the MQTT client's loop and, between its waits, the bridge's work; at close, say goodbye."""
        while not self._closing.is_set():
            self._turn(self._timeout())
        try:
            self._goodbye()
        finally:
            self._net.close()

    def _timeout(self) -> float:
        """How long the next wait may be: until the status is due, at most TICK_S."""
        return min(TICK_S, max(0.0, self._status_due - time.monotonic())) if self._connected else TICK_S

    def _turn(self, timeout_s: float) -> None:
        """One wait on the broker's socket (or a wake-up), then the work that came meanwhile; no exception ends the thread."""
        try:
            self._net.step(timeout_s)
            self._work()
        except (sqlite3.Error, ValueError, RuntimeError) as exc:
            self._say(f"{self.name}: the durable queue failed: {exc}; records wait in memory until it works again")
            self._closing.wait(TICK_S)
        except Exception as exc:  # a bug must not end the thread that sends records and the status
            self._say(f"{self.name}: sending to the broker failed: {type(exc).__name__}: {exc}; trying again")
            self._closing.wait(TICK_S)

    def _work(self) -> None:
        """The day's markers, the records handed over (and those that waited in memory) into the durable queue; when
        connected: markers, acknowledgements, records, replays, status."""
        self._load_day()
        self._take_inbox(INBOX_TURN)
        if self._memory:
            self._drain_memory()
        if not self._connected:
            return
        self._follow_day()
        if self._watching and not self._watch_subscribed:
            self._watch_subscribed = True
            self.client.subscribe(self.t_statuses, 1)
        while self._markers:
            day, vh, wall = self._markers.popleft()
            self.client.publish(self._marker_topic(day, vh), self._marker(day, vh, wall), qos=1, retain=True)
        while self._answers:
            self._acknowledge(self._answers.popleft())
        self._send_waiting()
        self._send_replays()
        if time.monotonic() >= self._status_due:
            self._status_due = time.monotonic() + STATUS_EVERY_S
            self.client.publish(self.t_status, self._status_payload(online=True), qos=1, retain=True)

    def _load_day(self) -> None:
        """After local midnight: the day's markers stored before the day rolled over here join today's set."""
        try:
            self.greeted.load_day()
        except sqlite3.Error as exc:
            self._say(f"{self.name}: cannot read today's greeted visitors from {self.cfg.queue_path}: {exc}; "
                      "trying again (meanwhile a visitor another robot greeted today may count as new here)")

    def _take_inbox(self, limit: int) -> None:
        """Up to limit records the bus handed over, in order, through on_record (more: another turn at once)."""
        for _ in range(limit):
            if not self._inbox:
                return
            self.on_record(self._inbox.popleft())
        if self._inbox:
            self._net.wake()

    def _drain_memory(self) -> None:
        """Records that waited in memory go into the database, in order, once it works again."""
        while self._memory:
            if not self._put(self._memory[0]):
                return
            self._memory.popleft()

    def _follow_day(self) -> None:
        """After local midnight: today's markers subscribed instead of yesterday's, this robot's old ones cleared."""
        day = self.greeted.current_day()
        old = self._subscribed_day
        if old is None or old == day:
            return
        self.client.unsubscribe(f"{self.cfg.base}/greeted/{old}/+")
        self.client.subscribe(f"{self.cfg.base}/greeted/{day}/+", 1)
        self._subscribed_day = day
        for old_day, vh in self.greeted.table.forget_before(day, self.robot):
            self.client.publish(self._marker_topic(old_day, vh), b"", qos=1, retain=True)

    def _send_waiting(self) -> None:
        """The next waiting records, in order, while the window has room."""
        now = time.monotonic()
        if self._mids and now - min(t for _, t in self._mids.values()) > STALE_S:
            # no PUBACK for too long: hand those records again (a duplicate carries the same id)
            self._handed = min(seq for seq, _ in self._mids.values()) - 1
            self._mids.clear()
        room = WINDOW - len(self._mids)
        if room <= 0:
            return
        for seq, payload in self.outbox.after(self._handed, room):
            if not self._connected:
                return
            info = self.client.publish(self.t_records, payload, qos=1)
            self._mids[info.mid] = (seq, now)
            self._handed = seq

    def _send_replays(self) -> None:
        """Records asked for again, REPLAY_CHUNK per turn (the turn goes back to reading the broker in between)."""
        if not self._replays:
            return
        first, last = self._replays.pop(0)
        rows = self.outbox.sent_between(first, last, REPLAY_CHUNK)
        for _, payload in rows:
            self.client.publish(self.t_records, payload[:-1] + ',"replay":true}', qos=1)
        done = rows[-1][0] if len(rows) == REPLAY_CHUNK else last
        self._replayed.add(first, done, time.monotonic())
        if done < last:
            self._replays.insert(0, (done + 1, last))
            self._net.wake()

    def _marker_topic(self, day: str, vh: str) -> str:
        """The retained marker of one visitor greeted on day."""
        return f"{self.cfg.base}/greeted/{day}/{vh}"

    def _marker(self, day: str, vh: str, wall: str) -> str:
        """A marker's payload, authenticated with the venue salt (mac)."""
        return json.dumps({"v": PAYLOAD_VERSION, "robot": self.robot, "wall": wall, "salt_id": self.salt_id,
                           "mac": marker_mac(self._marker_key, day, vh, self.robot, wall)})

    def _status_payload(self, online: bool, reason: str = "") -> str:
        """The retained status: online, state, gate, greetings (total and in the last hour), faults, queue, when. The
        last will (reason "lost", written at connection) has no wall and no counts: it cannot know them."""
        body: dict[str, Any] = {"v": PAYLOAD_VERSION, "robot": self.robot, "online": online, "since": self.started,
                                "salt_id": self.salt_id, "state": "offline", "reason": reason}
        if reason != "lost":
            live = self.fold.snapshot()
            body.update(wall=R.wall_now(), gate=live["gate"], greetings=live["greetings"], fallbacks=live["fallbacks"],
                        visits=live["visits"], faults=live["faults"], greetings_hour=live["greetings_hour"],
                        queued=self.outbox.count(), dropped=self.outbox.dropped)
        if online:
            self._status_key = (live["state"], live["faults"]["camera"])
            body.update(state=live["state"])
            del body["reason"]
        body["last_seq"] = self.outbox.last_sent  # the newest record the broker acknowledged: a consumer's check for a lost tail
        return json.dumps(body)

    # --- paho's callbacks (on the bridge's thread, inside ClientLoop.step) ----------------------

    def _guard(self, callback: Callable[..., None]) -> Callable[..., None]:
        """A callback whose exception is said, never raised into paho's reading (which it would leave half done)."""
        def guarded(*args: Any) -> None:
            """Call it; say what went wrong."""
            try:
                callback(*args)
            except Exception as exc:  # a failing database or a bad payload must not end the bridge
                self._say(f"{self.name}: {callback.__name__.strip('_').replace('_', ' ')}: {type(exc).__name__}: {exc}")
        return guarded

    def _on_connect(self, client: Any, userdata: Any, flags: Any, reason: Any, properties: Any = None) -> None:
        """Connected: subscribe to the venue's commands and today's markers, announce online, resend markers."""
        if reason.is_failure:
            self._say(f"{self.name}: the broker {self.cfg.url} refused the connection: {connect_reason(reason)}")
            return
        now = time.monotonic()
        day = self.greeted.current_day()
        self._mids = {mid: (seq, now) for mid, (seq, _) in self._mids.items()}  # paho resends these now
        topics = [(self.t_replay, 1), (f"{self.cfg.base}/greeted/{day}/+", 1)]
        self._watch_subscribed = self._watching
        client.subscribe(topics + ([(self.t_statuses, 1)] if self._watching else []))
        self._subscribed_day = day
        for old_day, vh in self.greeted.table.forget_before(day, self.robot):
            client.publish(self._marker_topic(old_day, vh), b"", qos=1, retain=True)  # clear yesterday's
        self._markers.clear()  # those waiting are in the database: every one of today's is published just below
        for vh, wall in self.greeted.table.own(day, self.robot):
            client.publish(self._marker_topic(day, vh), self._marker(day, vh, wall), qos=1, retain=True)
        self._connected = True
        self._status_due = 0.0
        if self._ever_connected:
            self._say(f"{self.name}: back on the broker {self.cfg.url}: {self.outbox.count()} waiting record(s) go out in order",
                      force=True)
        else:
            self.echo(f"{self.name}: robot {self.robot} of venue {self.cfg.venue} on {self.cfg.url}")
        self._ever_connected = True
        self._problem_said = None

    def _cmd_connected(self, client: Any, userdata: Any, flags: Any, reason: Any, properties: Any = None) -> None:
        """The venue commands' connection: subscribe to them, or say why they cannot be received."""
        if reason.is_failure:
            self._cmd_refused(f"the broker refused that connection: {connect_reason(reason)}")
        else:
            self._cmd_problem = None
            client.subscribe(self.t_cmd, 1)

    def _cmd_subscribed(self, client: Any, userdata: Any, mid: int, reasons: list[Any], properties: Any = None) -> None:
        """SUBACK of the venue commands: a broker ACL may refuse it."""
        if any(r.is_failure for r in reasons):
            self._cmd_refused(f"the broker refused the subscription to {self.t_cmd} ({', '.join(map(str, reasons))})")

    def _cmd_refused(self, why: str) -> None:
        """Venue STOP/RESUME cannot reach this robot: said once per reason (apart from the records' connection's lines)."""
        if why != self._cmd_problem:
            self._cmd_problem = why
            self.echo(f"{self.name}: venue commands (STOP/RESUME) cannot be received: {why}; give this robot's MQTT "
                      f"user read access to {self.t_cmd} (protocol/VENUE.md); its own STOP keys and the e-stop still work")

    def _on_disconnect(self, client: Any, userdata: Any, flags: Any, reason: Any, properties: Any = None) -> None:
        """Lost the broker: records wait in the durable queue; the bridge's loop reconnects."""
        was = self._connected
        self._connected = False  # paho resends what it had in flight, with the same message ids, once reconnected
        if was and not self._closing.is_set():
            self._say(f"{self.name}: lost the broker {self.cfg.url} ({reason}): records wait in {self.cfg.queue_path}; "
                      "greeting goes on")

    def _on_publish(self, client: Any, userdata: Any, mid: int, reason: Any = None, properties: Any = None) -> None:
        """PUBACK: the broker has the record; it leaves the durable queue."""
        entry = self._mids.pop(mid, None)
        if entry is not None:
            self.outbox.ack(entry[0])
            with self._acked:
                self._acked.notify_all()

    def _on_message(self, client: Any, userdata: Any, msg: Any) -> None:
        """A venue command, a replay request, a robot's status or another robot's marker."""
        if msg.topic == self.t_cmd:
            self._command(msg)
        elif msg.topic == self.t_replay:
            self._replay(msg)
        elif not self.statuses.take(msg.topic, msg.payload):
            self._marker_from(msg)

    def _marker_from(self, msg: Any) -> None:
        """Another robot's marker (retained): that visitor was greeted today (wire.read_marker checks it); at most
        MAX_MARKERS. One not made with the venue salt is counted (_forged)."""
        got = read_marker(msg.topic, msg.payload, self.salt_id, self._marker_key)
        if isinstance(got, str):
            self._forged(got)
        elif got is not None:
            self.greeted.learn(*got)

    def _forged(self, what: str) -> None:
        """A marker not made by a robot of this venue: ignored, said once (then counted in the line)."""
        self._forgeries += 1
        if self._forgeries == 1 or self._forgeries % 10_000 == 0:
            self._say(f"{self.name}: ignored {self._forgeries} greeted-today marker(s) not made by a robot of this venue "
                      f"(last: {what}); give the broker an ACL on greeted/ (protocol/VENUE.md)", force=True)

    def _replay(self, msg: Any) -> None:
        """A consumer missed records first..last (a broker that lost them): sent again, marked replay, in later turns.
        Only what this robot has (up to the newest record acknowledged), at most MAX_REPLAY per request, each record
        at most once per REPLAY_INTERVAL_S; requests overlapping waiting ones are merged."""
        try:
            body = json.loads(msg.payload)
            first, last = int(body["from"]), int(body["to"])
        except (ValueError, KeyError, TypeError, OverflowError):
            return
        first, last = max(first, 1), min(last, self.outbox.last_sent, max(first, 1) + MAX_REPLAY - 1)
        wanted = self._replayed.not_recent(first, last, time.monotonic(), REPLAY_INTERVAL_S) if first <= last else []
        self._replays = merged(self._replays + wanted)[:MAX_REPLAY_REQUESTS]  # sent again lately: not again

    # --- venue commands --------------------------------------------------------------------------

    def _command(self, msg: Any) -> None:
        """STOP or RESUME for the whole venue: handed to the session once per id (kept until attach() when it comes first)."""
        try:
            body = json.loads(msg.payload)
            command, cid = body["command"], str(body["id"])
        except (ValueError, KeyError, TypeError):
            return
        if command not in ("stop", "resume") or cid == self._last_cmd:
            return
        self._last_cmd = cid
        if msg.retain and command != "stop":
            return  # a standing RESUME found at start: nothing to clear
        order = (command, cid, f"venue {self.cfg.venue} ({clean_text(body.get('by', 'venue'), 64)})")
        with self._attach_lock:
            if not self._attached:
                self._waiting_cmd = order  # a standing STOP found before the session attached: carried out then
                return
        self._hand_over(*order)

    def _hand_over(self, command: str, cid: str, source: str) -> None:
        """Give the session the command (it waits for the board's link itself); the answer comes back to _answered.
        One at a time, in the order they came, so the last one wins: a command that comes meanwhile waits, and a newer
        one replaces it (the replaced one is acknowledged as superseded). A flood from the broker queues nothing."""
        t0 = time.monotonic()
        with self._attach_lock:
            replaced, go = None, not self._in_hand and self.operator is not None
            if go:
                self._in_hand = True
            elif self.operator is not None:
                replaced, self._next = self._next, (command, cid, source, t0)
        if self.operator is None:
            self._answer(cid, command, "error: no session", t0)
        elif replaced is not None:
            self._answer(replaced[1], replaced[0], SUPERSEDED, replaced[3])
        if go:
            self._request(command, cid, source, t0)

    def _request(self, command: str, cid: str, source: str, t0: float) -> None:
        """The command into the session's hands."""
        self.operator.request(command, source, origin="venue",
                              done=lambda answer: self._answered(cid, command, answer, t0))

    def _answered(self, cid: str, command: str, answer: str, t0: float) -> None:
        """The session's answer to a venue command (on the session's thread): queued for the bridge's thread; the
        command that waited meanwhile goes into the session's hands."""
        with self._attach_lock:
            following, self._next = self._next, None
            self._in_hand = following is not None
        self._answer(cid, command, answer, t0)
        if following is not None:
            self._request(*following)

    def _answer(self, cid: str, command: str, answer: str, t0: float) -> None:
        """A venue command's answer, queued for the bridge's thread to acknowledge (from any thread)."""
        now = time.monotonic()
        self._answers.append({"id": cid, "command": command, "answer": answer, "mono": now,
                              "board_ms": round((now - t0) * 1000.0, 1)})
        self._status_due = 0.0
        self._net.wake()

    def _acknowledge(self, done: dict[str, Any]) -> None:
        """A command carried out: remembered, and acknowledged on the robot's ack topic."""
        self.applied.append(done)
        self.client.publish(self.t_ack, json.dumps({"v": PAYLOAD_VERSION, "robot": self.robot, "id": done["id"],
                                                    "command": done["command"], "answer": done["answer"],
                                                    "ok": done["answer"].startswith("ok"), "board_ms": done["board_ms"]}),
                            qos=1)

    def _say(self, line: str, force: bool = False) -> None:
        """Tell the operator once per distinct problem."""
        if force or line != self._problem_said:
            self._problem_said = line
            self.echo(line)

    # --- the end ---------------------------------------------------------------------------------

    @property
    def connected(self) -> bool:
        """Whether the broker is reachable now."""
        return self._connected

    def waiting(self) -> int:
        """Records not yet acknowledged by the broker (handed over, in memory or in the durable queue)."""
        return len(self._inbox) + len(self._memory) + self.outbox.count()

    def flush(self, timeout_s: float) -> bool:
        """Wait until every queued record is acknowledged (False when the broker is away or slow)."""
        deadline = time.monotonic() + timeout_s
        with self._acked:
            while self.waiting():
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._net.wake()
                self._acked.wait(min(left, TICK_S))
        return True

    def close(self, timeout_s: float = 3.0) -> None:
        """Deliver what can be delivered in timeout_s, announce offline, disconnect; what waits stays in the queue."""
        if self._closing.is_set():
            return
        self._close_within_s = timeout_s
        self._closing.set()
        self._net.wake()
        self._thread.join(timeout_s + GOODBYE_S + 2.0)
        left = self.outbox.count()
        self.outbox.close()
        if left:
            self.echo(f"{self.name}: {left} record(s) wait in {self.cfg.queue_path}: sent at the next start")

    def _goodbye(self) -> None:
        """On the bridge's thread at close: every record handed over into the durable queue, the waiting ones to the
        broker for up to timeout_s, the offline status, DISCONNECT."""
        deadline = time.monotonic() + self._close_within_s
        try:
            self._take_inbox(len(self._inbox))
        except Exception as exc:  # said; the rest of the goodbye still goes out
            self._say(f"{self.name}: records not queued at close: {type(exc).__name__}: {exc}")
        while self._connected and self.waiting() and time.monotonic() < deadline:
            self._turn(min(TICK_S, deadline - time.monotonic()))
        if self._connected:
            info = self.client.publish(self.t_status, self._status_payload(online=False, reason="closed"), qos=1,
                                       retain=True)
            end = time.monotonic() + GOODBYE_S
            while self._connected and not info.is_published() and time.monotonic() < end:
                try:
                    self._net.step(min(TICK_S, end - time.monotonic()), only_first=True)  # no status after this one
                except Exception as exc:  # the broker went away meanwhile: its last will says offline
                    self._say(f"{self.name}: the offline status may not have reached the broker: {exc}")
                    break
        self.client.disconnect()
        self.cmd_client.disconnect()
