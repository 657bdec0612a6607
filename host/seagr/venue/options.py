"""The venue's options: the broker's URL, venue and robot names, the password file, VenueConfig, the argparse options and config_from_args."""
from __future__ import annotations

import ipaddress
import os
import re
import stat
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

TOPIC_VERSION = "v1"  # the version in every topic (seagr/v1/<venue>/...); payloads carry "v": 1
NAME_RX = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")  # a venue's, a robot's or a day's topic level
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
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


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
        from ..records.log import LogError, load_salt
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
