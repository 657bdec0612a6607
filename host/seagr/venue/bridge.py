"""The venue bridge: robots of one venue share an MQTT broker (protocol/VENUE.md): status, greeting records through a durable queue, who was greeted today, and a venue-wide STOP/RESUME."""
from __future__ import annotations

import hashlib
import hmac
import json
import os
import re
import sqlite3
import stat
import threading
import time
import uuid
from collections import OrderedDict, deque
from dataclasses import dataclass
from datetime import datetime, timedelta
from pathlib import Path
from typing import Any, Callable
from urllib.parse import urlsplit

from . import records as R

TOPIC_VERSION = "v1"  # the version in every topic (seagr/v1/<venue>/...); payloads carry "v": 1
PAYLOAD_VERSION = 1
RECORD_KINDS = ("session", "link", "event", "visit", "decision", "greet", "speech", "camera", "notice")
STATUS_EVERY_S = 5.0  # the retained status is refreshed this often (and at every change of state)
WINDOW = 64  # records handed to the MQTT client and not yet acknowledged (PUBACK)
MAX_QUEUED = 1_000_000  # records the durable queue holds before new ones are dropped (counted and said)
KEEP_SENT = 100_000  # records kept after the broker acknowledged them, for consumers asking for a replay
MEMORY_QUEUE = 10_000  # records kept in memory while the durable queue's database fails
MAX_REPLAY = 5_000  # records one replay request gets at most
MAX_REPLAY_REQUESTS = 100  # replay requests waiting at most (more are ignored: consumers ask again)
REPLAY_CHUNK = 200  # records sent again per turn of the bridge's thread
KEEPALIVE_S = 5
LINK_WAIT_S = 60.0  # a venue command that comes before the board's link is up waits this long for it
STALE_S = 30.0  # a record handed to the MQTT client and connected this long without PUBACK is handed again
RECONNECT_S = (0.2, 2.0)  # first and longest wait between reconnection attempts
MAP_SIZE = 1000  # log hash -> venue hash of the last visitors (records carry the log's hash)
NAME_RX = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
ACK_WAIT_S = 3.0  # seagr-host stop --venue waits this long for the robots' acknowledgements
SALT_ID_TEXT = b"seagr venue salt id"
VENUE_SALT_NAME = "venue.salt"  # the venue salt's default file, in the log directory


class VenueError(Exception):
    """A venue option or file that cannot be used, or a broker that cannot be reached; the message says which and why."""


def parse_url(url: str) -> tuple[bool, str, int]:
    """mqtt://HOST[:PORT] or mqtts://HOST[:PORT] as (tls, host, port); VenueError naming --mqtt otherwise."""
    try:
        parts = urlsplit(url)
        port = parts.port
    except ValueError as exc:
        raise VenueError(f"--mqtt {url!r}: {exc}") from None
    if parts.scheme not in ("mqtt", "mqtts"):
        raise VenueError(f"--mqtt {url!r}: expected mqtt://HOST:PORT or mqtts://HOST:PORT")
    if not parts.hostname:
        raise VenueError(f"--mqtt {url!r}: no host")
    if parts.username or parts.password:
        raise VenueError(f"--mqtt {url!r}: give the user with --mqtt-user and the password in --mqtt-password-file, "
                         "not in the URL")
    if parts.path not in ("", "/") or parts.query or parts.fragment:
        raise VenueError(f"--mqtt {url!r}: nothing may follow HOST:PORT")
    tls = parts.scheme == "mqtts"
    return tls, parts.hostname, port if port is not None else (8883 if tls else 1883)


def _loopback(host: str) -> bool:
    """Whether a broker host is this machine (localhost or a loopback address)."""
    import ipaddress
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def clean_text(value: Any, limit: int = 80) -> str:
    """A string from the network fit for the terminal and the log: control characters dropped, at most limit characters."""
    text = "".join(ch for ch in str(value) if ch.isprintable())
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _number(value: Any) -> int | float:
    """A count from the network, or 0 when it is none."""
    return value if isinstance(value, (int, float)) and not isinstance(value, bool) and abs(value) < 1e12 else 0


def check_name(option: str, value: str | None) -> str:
    """A venue or robot name fit for a topic level (letters, digits, _ . -, at most 64); VenueError otherwise."""
    if not value or not NAME_RX.match(value):
        raise VenueError(f"{option} {value!r}: 1 to 64 letters, digits, '_', '.' or '-' (a topic level), "
                         "starting with a letter or digit")
    return value


def read_secret_file(option: str, path: str | Path) -> str:
    """A password file's first line; refused when others may read it (the log salt's rules)."""
    p = Path(path)
    try:
        st = os.stat(p)
    except OSError as exc:
        raise VenueError(f"{option} {p}: {exc.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        raise VenueError(f"{option} {p}: not a regular file")
    if st.st_mode & 0o077:
        raise VenueError(f"{option} {p}: may be read by others (mode {stat.S_IMODE(st.st_mode):04o}); chmod 600 {p}")
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise VenueError(f"{option} {p}: cannot read: {getattr(exc, 'strerror', None) or exc}") from None
    line = text.splitlines()[0].strip() if text.strip() else ""
    if not line:
        raise VenueError(f"{p}:1: empty: the password is the file's first line")
    return line


@dataclass
class VenueConfig:
    """Where the broker is, how to log in, which venue and robot, and the venue-wide salt (never published)."""

    url: str
    tls: bool
    host: str
    port: int
    venue: str
    robot: str | None = None
    user: str | None = None
    password: str | None = None
    ca: str | None = None
    salt: bytes | None = None
    queue_path: Path | None = None
    salt_path: Path | None = None

    @property
    def base(self) -> str:
        """The venue's topic prefix."""
        return f"seagr/{TOPIC_VERSION}/{self.venue}"


def add_mqtt_arguments(parser: Any, robot: bool = False) -> None:
    """The broker options shared by run, stop, resume and venue."""
    parser.add_argument("--mqtt", metavar="URL", help="the venue's MQTT broker, mqtt://HOST:PORT or mqtts://HOST:PORT (TLS)")
    parser.add_argument("--venue", help="the venue's name (with --mqtt)")
    parser.add_argument("--mqtt-user", metavar="USER", help="user name at the broker")
    parser.add_argument("--mqtt-password-file", metavar="FILE", help="file holding the broker password (mode 0600)")
    parser.add_argument("--mqtt-ca", metavar="FILE", help="CA certificate(s) to trust for mqtts:// (default: the system's)")
    if robot:
        parser.add_argument("--robot-id", help="this robot's name in the venue (with --mqtt)")
        parser.add_argument("--venue-salt", metavar="FILE",
                            help="the venue-wide salt of badge hashes, the same file on every robot (created 0600 if "
                                 "absent; default venue.salt in the log directory)")
        parser.add_argument("--venue-queue", metavar="FILE",
                            help="the durable queue of records waiting for the broker (default: "
                                 "seagr-venue-ROBOT.sqlite beside the log)")


def config_from_args(args: Any, robot: bool = False, log_folder: Path | None = None,
                     check_only: bool = False) -> VenueConfig | None:
    """The venue configuration of the parsed options; None without --mqtt (a robot alone); VenueError naming the option.

    robot: run's options too (robot id, venue salt beside the log in log_folder unless given, durable queue);
    check_only: a missing salt file is not created (run --check).
    """
    given = [o for o in ("venue", "mqtt_user", "mqtt_password_file", "mqtt_ca", "robot_id", "venue_salt", "venue_queue")
             if getattr(args, o, None)]
    if not getattr(args, "mqtt", None):
        if given:
            raise VenueError(f"--{given[0].replace('_', '-')} needs --mqtt")
        return None
    tls, host, port = parse_url(args.mqtt)
    cfg = VenueConfig(args.mqtt, tls, host, port, check_name("--venue", args.venue))
    if robot:
        cfg.robot = check_name("--robot-id", args.robot_id)
    if args.mqtt_password_file and not args.mqtt_user:
        raise VenueError("--mqtt-password-file needs --mqtt-user")
    if args.mqtt_user and not tls and not _loopback(host):
        raise VenueError(f"--mqtt-user over {args.mqtt}: the password would cross the network in clear; use "
                         "mqtts://HOST:PORT (TLS), or a broker on this machine")
    cfg.user = args.mqtt_user
    if args.mqtt_password_file:
        cfg.password = read_secret_file("--mqtt-password-file", args.mqtt_password_file)
    if args.mqtt_ca:
        if not tls:
            raise VenueError(f"--mqtt-ca needs an mqtts:// broker, not {args.mqtt}")
        if not Path(args.mqtt_ca).is_file():
            raise VenueError(f"--mqtt-ca {args.mqtt_ca}: no such file")
        cfg.ca = args.mqtt_ca
    if robot:
        from .records.log import LogError, load_salt
        folder = log_folder or Path(".")
        path = Path(args.venue_salt) if args.venue_salt else folder / VENUE_SALT_NAME
        if not (check_only and not path.exists()):
            try:
                cfg.salt = load_salt(path)
            except LogError as exc:
                raise VenueError(f"--venue-salt {exc}") from None
        cfg.salt_path = path
        cfg.queue_path = Path(args.venue_queue) if args.venue_queue else folder / f"seagr-venue-{cfg.robot}.sqlite"
        if cfg.queue_path.is_dir():
            raise VenueError(f"--venue-queue {cfg.queue_path}: is a directory")
    return cfg


def make_client(cfg: VenueConfig, client_id: str, clean: bool = True) -> Any:
    """A paho-mqtt client for the broker (MQTT 3.1.1): login, TLS, quick reconnection; not yet connected."""
    import paho.mqtt.client as mqtt
    client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=client_id, clean_session=clean,
                         protocol=mqtt.MQTTv311)
    if cfg.user:
        client.username_pw_set(cfg.user, cfg.password)
    if cfg.tls:
        import ssl
        try:
            client.tls_set(ca_certs=cfg.ca, cert_reqs=ssl.CERT_REQUIRED)
        except (OSError, ssl.SSLError, ValueError) as exc:
            raise VenueError(f"--mqtt-ca {cfg.ca}: {exc}") from None
    client.reconnect_delay_set(*RECONNECT_S)
    client.max_inflight_messages_set(WINDOW)
    return client


def connect_reason(reason: Any) -> str:
    """A CONNACK's refusal in words (bad user or password, not authorised, ...)."""
    return str(reason)


def venue_hash(salt: bytes, badge_id: str) -> str:
    """A badge id as the venue's hash (HMAC-SHA256 with the venue salt, 16 hex digits): the same on every robot."""
    return hmac.new(salt, badge_id.encode("utf-8"), hashlib.sha256).hexdigest()[:16]


def salt_id(salt: bytes) -> str:
    """A fingerprint of the venue salt that reveals nothing of it: robots with different salts can be told apart."""
    return hmac.new(salt, SALT_ID_TEXT, hashlib.sha256).hexdigest()[:8]


def today() -> str:
    """The venue's day (local date), YYYY-MM-DD: 'greeted today' starts again at local midnight."""
    return datetime.now().astimezone().strftime("%Y-%m-%d")


class Outbox:
    """The durable local queue (SQLite): records waiting for the broker's PUBACK, the last ones sent (for replays), who was greeted when."""

    def __init__(self, path: Path) -> None:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._db = sqlite3.connect(str(path), check_same_thread=False, isolation_level=None)
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=NORMAL")
            self._db.execute("CREATE TABLE IF NOT EXISTS outbox (seq INTEGER PRIMARY KEY AUTOINCREMENT, payload TEXT NOT NULL)")
            self._db.execute("CREATE TABLE IF NOT EXISTS sent (seq INTEGER PRIMARY KEY, payload TEXT NOT NULL)")
            self._db.execute("CREATE TABLE IF NOT EXISTS seen (day TEXT, hash TEXT, robot TEXT, wall TEXT, "
                             "PRIMARY KEY (day, hash))")
            self._waiting = int(self._db.execute("SELECT COUNT(*) FROM outbox").fetchone()[0])
            row = self._db.execute("SELECT MAX(seq) FROM sent").fetchone()
            self.last_sent = int(row[0] or 0)
        except sqlite3.Error as exc:
            raise VenueError(f"--venue-queue {path}: {exc}") from None
        except OSError as exc:
            raise VenueError(f"--venue-queue {path}: {exc.strerror}") from None
        self.path = path
        self._lock = threading.Lock()
        self.dropped = 0
        self._acks = 0

    def put(self, make_payload: Callable[[int], str]) -> int | None:
        """Add one record (its payload made from its sequence number); None when the queue is full."""
        with self._lock:
            if self._waiting >= MAX_QUEUED:
                self.dropped += 1
                return None
            self._db.execute("BEGIN IMMEDIATE")
            try:
                cur = self._db.execute("INSERT INTO outbox (payload) VALUES ('')")
                seq = int(cur.lastrowid)
                self._db.execute("UPDATE outbox SET payload = ? WHERE seq = ?", (make_payload(seq), seq))
                self._db.execute("COMMIT")
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
            self._waiting += 1
            return seq

    def count(self) -> int:
        """Records waiting for the broker."""
        return self._waiting

    def after(self, seq: int, limit: int) -> list[tuple[int, str]]:
        """The oldest waiting records after seq, in order."""
        with self._lock:
            return list(self._db.execute("SELECT seq, payload FROM outbox WHERE seq > ? ORDER BY seq LIMIT ?", (seq, limit)))

    def ack(self, seq: int) -> None:
        """The broker has a record: it leaves the queue and is kept a while among the sent ones (for replays)."""
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            moved = self._db.execute("INSERT OR IGNORE INTO sent SELECT seq, payload FROM outbox WHERE seq = ?", (seq,)).rowcount
            self._db.execute("DELETE FROM outbox WHERE seq = ?", (seq,))
            self._acks += 1
            if self._acks % 1000 == 0:
                self._db.execute("DELETE FROM sent WHERE seq <= (SELECT MAX(seq) FROM sent) - ?", (KEEP_SENT,))
            self._db.execute("COMMIT")
            if moved:
                self._waiting -= 1
                self.last_sent = max(self.last_sent, seq)

    def sent_between(self, first: int, last: int) -> list[tuple[int, str]]:
        """Records the broker acknowledged, first..last (those still kept), for a consumer that missed them."""
        with self._lock:
            return list(self._db.execute("SELECT seq, payload FROM sent WHERE seq BETWEEN ? AND ? ORDER BY seq LIMIT ?",
                                         (first, last, MAX_REPLAY)))

    def greetings_since(self, wall: str) -> list[str]:
        """The wall stamps of greetings (GREET sent, or the board's fallback) at or after wall, from what this robot sent or queued."""
        query = ("SELECT json_extract(payload, '$.wall') AS w FROM {t} WHERE w >= ? AND "
                 "((json_extract(payload, '$.kind') = 'greet' AND json_extract(payload, '$.sent')) OR "
                 "json_extract(payload, '$.event') = 'fallback_used')")
        with self._lock:
            out = []
            for table in ("sent", "outbox"):
                out += [w for (w,) in self._db.execute(query.format(t=table), (wall,))]
            return sorted(out)

    def seen_add(self, day: str, vhash: str, robot: str, wall: str) -> None:
        """Remember that a visitor was greeted on day (the first robot's marker wins)."""
        with self._lock:
            self._db.execute("INSERT OR IGNORE INTO seen VALUES (?, ?, ?, ?)", (day, vhash, robot, wall))

    def seen_on(self, day: str) -> dict[str, str]:
        """Visitors greeted on day: venue hash -> robot."""
        with self._lock:
            return {h: r for h, r in self._db.execute("SELECT hash, robot FROM seen WHERE day = ?", (day,))}

    def own_seen(self, day: str, robot: str) -> list[tuple[str, str]]:
        """This robot's markers of day: (venue hash, wall)."""
        with self._lock:
            return list(self._db.execute("SELECT hash, wall FROM seen WHERE day = ? AND robot = ?", (day, robot)))

    def forget_before(self, day: str, robot: str) -> list[tuple[str, str]]:
        """Drop earlier days; this robot's markers of them as (day, hash), to be cleared on the broker."""
        with self._lock:
            own = list(self._db.execute("SELECT day, hash FROM seen WHERE day < ? AND robot = ?", (day, robot)))
            self._db.execute("DELETE FROM seen WHERE day < ?", (day,))
            return own

    def close(self) -> None:
        """Close the database (what waits stays for the next start)."""
        with self._lock:
            self._db.close()


class VenueBridge:
    """A RecordBus subscriber with its own thread: records into the durable queue and out to the broker, status, markers, venue stop."""

    def __init__(self, cfg: VenueConfig, echo: Callable[[str], None] = print, name: str = "venue") -> None:
        assert cfg.robot and cfg.salt is not None and cfg.queue_path is not None
        self.cfg, self.echo, self.name = cfg, echo, name
        self.robot = cfg.robot
        self.outbox = Outbox(cfg.queue_path)
        self.salt_id = salt_id(cfg.salt)
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._closing = threading.Event()
        self._connected = False
        self._ever_connected = False
        self._problem_said: str | None = None
        self._handed = 0  # the highest seq handed to the MQTT client in this process
        self._mids: dict[int, tuple[int, float]] = {}  # MQTT message id -> (seq, when handed)
        self._day = today()
        self._seen = self.outbox.seen_on(self._day)  # venue hash -> robot that greeted first, today
        self._loaded_day = self._day  # the day whose markers in the database have joined _seen (_load_day)
        self._map: OrderedDict[str, str] = OrderedDict()  # log hash -> venue hash
        self._replays: deque[tuple[int, int]] = deque()  # (first, last) seqs a consumer asked for again
        self._fresh: set[str] = set()  # visitors first greeted here whose marker is not yet out
        self._memory: deque[dict[str, Any]] = deque(maxlen=MEMORY_QUEUE)  # records waiting while the database fails
        self._greets: deque[float] = deque(self._greetings_last_hour())  # monotonic times of greetings in the last hour
        self._state = {"state": "starting", "gate": "", "greetings": 0, "fallbacks": 0, "visits": 0,
                       "faults": {"sonar_timeouts": 0, "sonar_stuck": 0, "rx_crc_errors": 0, "sensor_faults": 0,
                                  "camera": None}}
        self._status_due = 0.0
        self._subscribed_day: str | None = None
        self._last_cmd: str | None = None
        self.operator: Any = None
        self.applied: list[dict[str, Any]] = []  # venue commands carried out (for tests and the terminal)
        self.sub = None
        self.started = R.wall_now()
        t = cfg.base
        self.t_status, self.t_records = f"{t}/robot/{self.robot}/status", f"{t}/robot/{self.robot}/records"
        self.t_ack, self.t_cmd = f"{t}/robot/{self.robot}/ack", f"{t}/cmd"
        self.t_replay = f"{t}/robot/{self.robot}/replay"
        self.client = make_client(cfg, f"seagr-{cfg.venue}-{self.robot}-{uuid.uuid4().hex[:8]}")
        self.client.will_set(self.t_status, self._status_payload(online=False, reason="lost"), qos=1, retain=True)
        self.client.on_connect = self._guard(self._on_connect)
        self.client.on_disconnect = self._guard(self._on_disconnect)
        self.client.on_publish = self._guard(self._on_publish)
        self.client.on_message = self._guard(self._on_message)
        self.client.on_connect_fail = lambda client, userdata: self._say(
            f"{self.name}: cannot connect to the broker {cfg.url} (retrying): records wait in {cfg.queue_path}; "
            "greeting goes on")
        self.client.connect_async(cfg.host, cfg.port, keepalive=KEEPALIVE_S)
        self.client.loop_start()
        self._thread = threading.Thread(target=self._run, name="seagr-venue", daemon=True)
        self._thread.start()
        waiting = self.outbox.count()
        if waiting:
            self.echo(f"{name}: {waiting} record(s) from an earlier run wait in {cfg.queue_path}: sent once the broker answers")

    def _greetings_last_hour(self) -> list[float]:
        """The last hour's greetings of an earlier run (from the queue's database), on this process's monotonic clock."""
        now_wall, now_mono = datetime.now().astimezone(), time.monotonic()
        try:
            stamps = self.outbox.greetings_since((now_wall - timedelta(hours=1)).isoformat(timespec="milliseconds"))
        except sqlite3.Error:
            return []
        out = []
        for w in stamps:
            try:
                out.append(now_mono - (now_wall - datetime.fromisoformat(w)).total_seconds())
            except (TypeError, ValueError):
                continue
        return out

    # --- the record stream (bus thread) and the greeting path (orchestrator thread) --------------

    def attach(self, bus: R.RecordBus, operator: Any = None) -> None:
        """Subscribe to the session's records; operator (Session.operator) carries out a venue STOP/RESUME."""
        self.operator = operator
        self.sub = bus.subscribe("venue", self.on_record)

    def returning(self, badge_id: str, log_hash: str | None = None) -> str | None:
        """Whether this visitor was greeted today anywhere in the venue: the robot that did, else None (and now it is)."""
        assert self.cfg.salt is not None
        vh = venue_hash(self.cfg.salt, badge_id)
        with self._lock:
            self._roll_day()
            if log_hash is not None:
                self._map[log_hash] = vh
                while len(self._map) > MAP_SIZE:
                    self._map.popitem(last=False)
            before = self._seen.get(vh)
            if before is None:
                self._seen[vh] = self.robot
                self._fresh.add(vh)  # its marker goes out with the decision record
        return before

    def greeted_by(self, badge_id: str) -> str | None:
        """The robot that greeted this visitor today, as known now (nothing marked)."""
        assert self.cfg.salt is not None
        vh = venue_hash(self.cfg.salt, badge_id)
        with self._lock:
            self._roll_day()
            return self._seen.get(vh)

    def _roll_day(self) -> None:
        """At local midnight: today's set starts empty (the lock held). Nothing is read here: this runs on the
        greeting path; the bridge's thread adds the day's markers kept in the database (_load_day)."""
        day = today()
        if day != self._day:
            self._day = day
            self._seen = {}

    def _load_day(self) -> None:
        """Once a day, on the bridge's thread: the day's markers in the database (those stored before the day
        rolled over here) join today's set; a read that fails is said and tried again on the next round. Until
        then (0.2 s, or the failing read's time) a visitor the database knows from today counts as new."""
        with self._lock:
            self._roll_day()
            day = self._day
        if day == self._loaded_day:
            return
        try:
            stored = self.outbox.seen_on(day)
        except sqlite3.Error as exc:
            self._say(f"{self.name}: cannot read today's greeted visitors from {self.cfg.queue_path}: {exc}; "
                      "trying again (meanwhile a visitor another robot greeted today may count as new here)")
            return
        with self._lock:
            if day == self._day:
                for vh, robot in stored.items():
                    self._seen.setdefault(vh, robot)
        self._loaded_day = day

    def on_record(self, record: R.Record) -> None:
        """One record of the session: fold it into the status, queue it for the broker, mark a greeted visitor."""
        self._fold(record)
        if record.kind not in RECORD_KINDS:
            return
        d = record.as_dict()
        if isinstance(record, R.DecisionMade):
            with self._lock:
                vh = self._map.get(record.badge) if record.badge else None
            d["badge"] = vh
            if vh is not None:
                self._mark(vh, record.wall)
        self._queue(d)

    def publish_record(self, d: dict[str, Any]) -> None:
        """Queue one record as a dict (as_dict()) for the broker: what on_record does, for benches and replays."""
        self._queue(d)

    def _queue(self, d: dict[str, Any]) -> None:
        """Into the durable queue with its id (in memory, bounded, while the database fails); the sender thread takes it from there."""
        if self._memory or not self._put(d):
            if len(self._memory) == self._memory.maxlen:
                self.outbox.dropped += 1
            self._memory.append(d)
        self._wake.set()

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

    def _drain_memory(self) -> None:
        """Records that waited in memory go into the database, in order, once it works again."""
        while self._memory:
            if not self._put(self._memory[0]):
                return
            self._memory.popleft()

    def _mark(self, vh: str, wall: str) -> None:
        """A visitor greeted here: remembered in the queue's database and published (retained) for the others."""
        with self._lock:
            day = self._day
            if vh not in self._fresh:
                return  # a returning visitor: the first robot's marker stands
            self._fresh.discard(vh)
        self.outbox.seen_add(day, vh, self.robot, wall)
        if self._connected:
            self.client.publish(self._marker_topic(day, vh), self._marker(wall), qos=1, retain=True)

    def _marker_topic(self, day: str, vh: str) -> str:
        """The retained marker of one visitor greeted on day."""
        return f"{self.cfg.base}/greeted/{day}/{vh}"

    def _marker(self, wall: str) -> str:
        """A marker's payload."""
        return json.dumps({"v": PAYLOAD_VERSION, "robot": self.robot, "wall": wall, "salt_id": self.salt_id})

    def _fold(self, record: R.Record) -> None:
        """Keep what the status says: state, gate, counters, greetings in the last hour, faults."""
        s, f = self._state, self._state["faults"]
        changed = False
        now = time.monotonic()
        with self._lock:
            if isinstance(record, R.StatusSample):
                s["gate"] = record.gate
                f["sonar_timeouts"], f["sonar_stuck"], f["rx_crc_errors"] = (record.sonar_timeouts, record.sonar_stuck,
                                                                             record.rx_crc_errors)
                if s["state"] in ("starting", "link down"):
                    s["state"], changed = "running", True
            elif isinstance(record, R.LinkChange):
                s["state"], changed = ("running" if record.state in ("up", "reset") else "link down"), True
            elif isinstance(record, R.BoardEvent):
                new = {"stopped": "stopped", "estop_open": "e-stop open", "resumed": "running",
                       "estop_released": "running"}.get(record.event)
                if new:
                    s["state"], changed = new, True
                if record.event == "fallback_used":
                    s["fallbacks"] += 1
                    self._greets.append(now)
                elif record.event == "sensor_fault":
                    f["sensor_faults"] += 1
            elif isinstance(record, R.GreetSent):
                s["greetings"] += 1
                self._greets.append(now)
            elif isinstance(record, R.VisitStarted):
                s["visits"] += 1
            elif isinstance(record, R.Camera):
                f["camera"], changed = record.reason or record.state, True
            while self._greets and now - self._greets[0] > 3600.0:
                self._greets.popleft()
        if changed:
            self._status_due = 0.0
            self._wake.set()

    # --- the bridge's thread ---------------------------------------------------------------------

    def _run(self) -> None:
        """Hand waiting records to the MQTT client in order (at most WINDOW unacknowledged), refresh the status."""
        while not self._closing.is_set():
            self._wake.wait(0.2)
            self._wake.clear()
            self._load_day()
            try:
                if self._memory:
                    self._drain_memory()
                if not self._connected:
                    continue
                self._follow_day()
                self._send_waiting()
                self._send_replays()
                if time.monotonic() >= self._status_due:
                    self._status_due = time.monotonic() + STATUS_EVERY_S
                    self.client.publish(self.t_status, self._status_payload(online=True), qos=1, retain=True)
            except (sqlite3.Error, ValueError, RuntimeError) as exc:
                self._say(f"{self.name}: the durable queue failed: {exc}; records wait in memory until it works again")
            except Exception as exc:  # a bug must not end the thread that sends records and the status
                self._say(f"{self.name}: sending to the broker failed: {type(exc).__name__}: {exc}; trying again")

    def _follow_day(self) -> None:
        """After local midnight: today's markers subscribed instead of yesterday's, this robot's old ones cleared."""
        with self._lock:
            self._roll_day()
            day = self._day
        old = self._subscribed_day
        if old is None or old == day:
            return
        self.client.unsubscribe(f"{self.cfg.base}/greeted/{old}/+")
        self.client.subscribe(f"{self.cfg.base}/greeted/{day}/+", 1)
        self._subscribed_day = day
        for old_day, vh in self.outbox.forget_before(day, self.robot):
            self.client.publish(self._marker_topic(old_day, vh), b"", qos=1, retain=True)

    def _send_waiting(self) -> None:
        """The next waiting records, in order, while the window has room."""
        now = time.monotonic()
        with self._lock:
            if self._mids and now - min(t for _, t in self._mids.values()) > STALE_S:
                # no PUBACK for too long: hand those records again (a duplicate carries the same id)
                self._handed = min(seq for seq, _ in self._mids.values()) - 1
                self._mids.clear()
            room = WINDOW - len(self._mids)
            after = self._handed
        if room <= 0:
            return
        for seq, payload in self.outbox.after(after, room):
            if not self._connected:
                return
            info = self.client.publish(self.t_records, payload, qos=1)
            with self._lock:
                self._mids[info.mid] = (seq, now)
                self._handed = seq

    def _status_payload(self, online: bool, reason: str = "") -> str:
        """The retained status: online, state, gate, greetings (total and in the last hour), faults, queue, when."""
        with self._lock:
            s = json.loads(json.dumps(self._state))
            hour = len(self._greets)
        body = {"v": PAYLOAD_VERSION, "robot": self.robot, "online": online, "wall": R.wall_now(), "since": self.started,
                "salt_id": self.salt_id}
        if online:
            body.update(s, greetings_hour=hour, queued=self.outbox.count(), dropped=self.outbox.dropped)
        else:
            body.update(state="offline", reason=reason)
        body["last_seq"] = self.outbox.last_sent  # the newest record the broker acknowledged: a consumer's check for a lost tail
        return json.dumps(body)

    # --- paho's callbacks (its network thread) ---------------------------------------------------

    def _guard(self, callback: Callable[..., None]) -> Callable[..., None]:
        """A callback whose exception is said, never raised into paho's network thread (which it would end)."""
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
        with self._lock:
            self._roll_day()
            day = self._day
            self._mids = {mid: (seq, now) for mid, (seq, _) in self._mids.items()}  # paho resends these now
        client.subscribe([(self.t_cmd, 1), (self.t_replay, 1), (f"{self.cfg.base}/greeted/{day}/+", 1)])
        self._subscribed_day = day
        for old_day, vh in self.outbox.forget_before(day, self.robot):
            client.publish(self._marker_topic(old_day, vh), b"", qos=1, retain=True)  # clear yesterday's
        for vh, wall in self.outbox.own_seen(day, self.robot):
            client.publish(self._marker_topic(day, vh), self._marker(wall), qos=1, retain=True)
        self._connected = True
        self._status_due = 0.0
        if self._ever_connected:
            self._say(f"{self.name}: back on the broker {self.cfg.url}: {self.outbox.count()} waiting record(s) go out in order",
                      force=True)
        else:
            self.echo(f"{self.name}: robot {self.robot} of venue {self.cfg.venue} on {self.cfg.url}")
        self._ever_connected = True
        self._problem_said = None
        self._wake.set()

    def _on_disconnect(self, client: Any, userdata: Any, flags: Any, reason: Any, properties: Any = None) -> None:
        """Lost the broker: records wait in the durable queue; paho reconnects by itself."""
        was = self._connected
        self._connected = False  # paho resends what it had in flight, with the same message ids, once reconnected
        if was and not self._closing.is_set():
            self._say(f"{self.name}: lost the broker {self.cfg.url} ({reason}): records wait in {self.cfg.queue_path}; "
                      "greeting goes on")

    def _on_publish(self, client: Any, userdata: Any, mid: int, reason: Any = None, properties: Any = None) -> None:
        """PUBACK: the broker has the record; it leaves the durable queue."""
        with self._lock:
            entry = self._mids.pop(mid, None)
        if entry is not None:
            self.outbox.ack(entry[0])
            self._wake.set()

    def _on_message(self, client: Any, userdata: Any, msg: Any) -> None:
        """A venue command or another robot's marker."""
        if msg.topic == self.t_cmd:
            self._command(msg)
            return
        if msg.topic == self.t_replay:
            self._replay(msg)
            return
        parts = msg.topic.split("/")
        if len(parts) == 6 and parts[3] == "greeted" and msg.payload:
            day, vh = parts[4], parts[5]
            try:
                body = json.loads(msg.payload)
                robot = str(body["robot"])
            except (ValueError, KeyError, TypeError):
                return
            if not NAME_RX.match(robot) or not NAME_RX.match(vh) or not NAME_RX.match(day):
                return  # not a robot's name: never shown, logged or said in a welcome back
            if body.get("salt_id") not in (None, self.salt_id):
                self._say(f"{self.name}: robot {robot} hashes badges with another venue salt: its visitors are not "
                          "recognised here (give every robot the same --venue-salt file)")
                return
            self.outbox.seen_add(day, vh, robot, str(body.get("wall", "")))
            with self._lock:
                if day == self._day:
                    self._seen.setdefault(vh, robot)

    def _replay(self, msg: Any) -> None:
        """A consumer missed records first..last (a broker that lost them): publish them again, marked replay."""
        try:
            body = json.loads(msg.payload)
            first, last = int(body["from"]), int(body["to"])
        except (ValueError, KeyError, TypeError):
            return
        with self._lock:
            if len(self._replays) < MAX_REPLAY_REQUESTS:
                self._replays.append((first, min(last, first + MAX_REPLAY - 1)))
        self._wake.set()

    def _send_replays(self) -> None:
        """Records asked for again, REPLAY_CHUNK at a time on the bridge's thread (the network thread keeps reading commands)."""
        with self._lock:
            if not self._replays:
                return
            first, last = self._replays.popleft()
        rows = self.outbox.sent_between(first, min(last, first + REPLAY_CHUNK - 1))
        for _, payload in rows:
            self.client.publish(self.t_records, payload[:-1] + ',"replay":true}', qos=1)
        if rows and rows[-1][0] < last:
            with self._lock:
                self._replays.appendleft((rows[-1][0] + 1, last))
            self._wake.set()

    def _command(self, msg: Any) -> None:
        """STOP or RESUME for the whole venue: carried out on its own thread, acknowledged on the robot's ack topic."""
        try:
            body = json.loads(msg.payload)
            command, cid = body["command"], str(body["id"])
        except (ValueError, KeyError, TypeError):
            return
        if command not in ("stop", "resume") or cid == self._last_cmd:
            return
        if msg.retain and command != "stop":
            self._last_cmd = cid  # a standing RESUME found at start: nothing to clear
            return
        self._last_cmd = cid
        threading.Thread(target=self._apply, args=(command, cid, clean_text(body.get("by", "venue"), 64)), daemon=True,
                         name="seagr-venue-cmd").start()

    def _apply(self, command: str, cid: str, by: str) -> None:
        """Carry out one venue command through the operator; acknowledge it."""
        t0 = time.monotonic()
        while not self._closing.is_set() and time.monotonic() - t0 < LINK_WAIT_S and (
                self.operator is None or not getattr(self.operator.link, "up", True)):
            time.sleep(0.05)  # a STOP found at start waits for the board's link to come up
        t0 = time.monotonic()
        if self.operator is None:
            answer = "error: no session"
        else:
            answer = self.operator.do(command, f"venue {self.cfg.venue} ({by})", origin="venue")
        board_ms = round((time.monotonic() - t0) * 1000.0, 1)
        self.applied.append({"id": cid, "command": command, "answer": answer, "mono": time.monotonic()})
        self.client.publish(self.t_ack, json.dumps({"v": PAYLOAD_VERSION, "robot": self.robot, "id": cid,
                                                    "command": command, "answer": answer, "ok": answer.startswith("ok"),
                                                    "board_ms": board_ms}),
                            qos=1)
        self._status_due = 0.0
        self._wake.set()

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
        """Records not yet acknowledged by the broker."""
        return self.outbox.count()

    def flush(self, timeout_s: float) -> bool:
        """Wait until every queued record is acknowledged (False when the broker is away or slow)."""
        deadline = time.monotonic() + timeout_s
        while self.outbox.count():
            if time.monotonic() >= deadline:
                return False
            self._wake.set()
            time.sleep(0.02)
        return True

    def close(self, timeout_s: float = 3.0) -> None:
        """Deliver what can be delivered in timeout_s, announce offline, disconnect; what waits stays in the queue."""
        if self._closing.is_set():
            return
        if self._connected:
            self.flush(timeout_s)
        left = self.outbox.count()
        self._closing.set()
        self._thread.join(2.0)
        if self._connected:
            info = self.client.publish(self.t_status, self._status_payload(online=False, reason="closed"), qos=1, retain=True)
            try:
                info.wait_for_publish(1.0)
            except (RuntimeError, ValueError):
                pass
        self.client.disconnect()
        self.client.loop_stop()
        self.outbox.close()
        if left:
            self.echo(f"{self.name}: {left} record(s) wait in {self.cfg.queue_path}: sent at the next start")


# --- venue-wide commands and the venue view ------------------------------------------------------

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


class _Listener:
    """A short-lived client of the venue: retained statuses and acknowledgements as they come."""

    def __init__(self, cfg: VenueConfig, topics: list[str]) -> None:
        self.cfg = cfg
        self.statuses: dict[str, dict[str, Any]] = {}
        self.seen_at: dict[str, float] = {}
        self.acks: dict[str, dict[str, Any]] = {}
        self.connected = threading.Event()
        self.refused: str | None = None
        self._cond = threading.Condition()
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
        parts = msg.topic.split("/")
        if len(parts) != 6 or parts[3] != "robot" or not msg.payload:
            return
        try:
            body = json.loads(msg.payload)
        except ValueError:
            return
        if not isinstance(body, dict):
            return
        if not NAME_RX.match(parts[4]):
            return  # not a robot's name: never shown
        with self._cond:
            if parts[5] == "status":
                self.statuses[parts[4]] = body
                self.seen_at[parts[4]] = time.monotonic()
            elif parts[5] == "ack":
                self.acks.setdefault(str(body.get("id")), {})[parts[4]] = {**body, "t": time.monotonic()}
            self._cond.notify_all()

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
    listener = _Listener(cfg, [f"{cfg.base}/robot/+/status", f"{cfg.base}/robot/+/ack"])
    try:
        listener.wait_connected()
        time.sleep(settle_s)  # the retained statuses: which robots are online
        online = sorted(r for r, s in listener.statuses.items() if s.get("online"))
        cid = uuid.uuid4().hex
        t0 = time.monotonic()
        info = listener.client.publish(f"{cfg.base}/cmd", json.dumps({"v": PAYLOAD_VERSION, "command": command, "id": cid,
                                                                      "by": by, "wall": R.wall_now()}), qos=1, retain=True)
        info.wait_for_publish(timeout_s)
        listener.wait(lambda: all(r in listener.acks.get(cid, {}) for r in online), timeout_s)
        acks = {r: {**a, "ms": round((a["t"] - t0) * 1000.0, 1)} for r, a in listener.acks.get(cid, {}).items()}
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
    from .errors import CliError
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
    """A live view of the venue from the robots' retained statuses: venue_view() for the terminal and the console."""

    def __init__(self, cfg: VenueConfig) -> None:
        self.cfg = cfg
        self._listener = _Listener(cfg, [f"{cfg.base}/robot/+/status"])
        self._listener.wait_connected()

    def snapshot(self) -> list[dict[str, Any]]:
        """Every robot seen: name, online, state, greetings per hour, faults, last seen (wall and seconds ago)."""
        now = time.monotonic()
        out = []
        with self._listener._cond:
            items = sorted(self._listener.statuses.items())
            seen = dict(self._listener.seen_at)
        for robot, s in items:
            faults = s.get("faults") if isinstance(s.get("faults"), dict) else {}
            out.append({"robot": robot, "online": bool(s.get("online")), "state": clean_text(s.get("state", "?"), 24),
                        "gate": clean_text(s.get("gate", ""), 24), "greetings_hour": _number(s.get("greetings_hour")),
                        "greetings": _number(s.get("greetings")), "fallbacks": _number(s.get("fallbacks")),
                        "faults": {clean_text(k, 32): (v if _number(v) else clean_text(v, 40))
                                   for k, v in list(faults.items())[:12] if v},
                        "queued": _number(s.get("queued")), "last_seen": clean_text(s.get("wall", ""), 32),
                        "seen_s_ago": round(now - seen.get(robot, now), 1)})
        return out

    def close(self) -> None:
        """Stop watching."""
        self._listener.close()


def venue_view(watcher: VenueWatcher) -> dict[str, Any]:
    """The venue view as data (for the operator console's venue page): venue, broker, robots."""
    return {"venue": watcher.cfg.venue, "broker": watcher.cfg.url, "robots": watcher.snapshot()}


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
