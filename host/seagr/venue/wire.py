"""What both ends of the venue share on the wire: the payload version, the paho client, the venue hash and salt id, and
text from the network made fit for a terminal."""
from __future__ import annotations

import hashlib
import hmac
import json
from typing import Any

from .options import NAME_RX, VenueConfig, VenueError

PAYLOAD_VERSION = 1  # every payload carries "v": 1
KEEPALIVE_S = 5
WINDOW = 64  # records handed to the MQTT client and not yet acknowledged (PUBACK)
RECONNECT_S = (0.2, 2.0)  # first and longest wait between reconnection attempts
SALT_ID_TEXT = b"seagr venue salt id"
MARKER_KEY_TEXT = b"seagr venue marker key"


def make_client(cfg: VenueConfig, client_id: str, clean: bool = True) -> Any:
    """A paho-mqtt client for the broker (MQTT 3.1.1): login, TLS, quick reconnection, at most WINDOW in flight; not yet connected."""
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
    client.reconnect_delay_set(*RECONNECT_S)  # paho's own loop (the consumers'); the bridge's loop waits the same
    client.max_inflight_messages_set(WINDOW)
    return client


def connect_reason(reason: Any) -> str:
    """A CONNACK's refusal in words (bad user or password, not authorised, ...)."""
    return str(reason)


def venue_hash(salt: bytes, day: str, badge_id: str) -> str:
    """A badge id as the venue's hash of one day (HMAC-SHA256 of the day and the id with the venue salt, 16 hex
    digits): the same on every robot that day, another the next day (nobody can follow a badge from day to day)."""
    return hmac.new(salt, f"{day}\n{badge_id}".encode("utf-8"), hashlib.sha256).hexdigest()[:16]


def marker_key(salt: bytes) -> bytes:
    """The key of greeted-today markers' macs, derived from the venue salt (the salt itself never signs anything)."""
    return hmac.digest(salt, MARKER_KEY_TEXT, "sha256")


def marker_mac(key: bytes, day: str, vhash: str, robot: str, wall: str) -> str:
    """A greeted-today marker's authentication (HMAC-SHA256 with marker_key(salt), 32 hex digits): only a robot that
    has the venue's salt file can make one that other robots take."""
    return hmac.digest(key, f"{day}\n{vhash}\n{robot}\n{wall}".encode("utf-8"), "sha256").hex()[:32]


def salt_id(salt: bytes) -> str:
    """A fingerprint of the venue salt that reveals nothing of it: robots with different salts can be told apart."""
    return hmac.new(salt, SALT_ID_TEXT, hashlib.sha256).hexdigest()[:8]


def clean_text(value: Any, limit: int = 80) -> str:
    """A string from the network fit for the terminal and the log: control characters dropped, at most limit characters."""
    text = "".join(ch for ch in str(value) if ch.isprintable())
    return text if len(text) <= limit else text[:limit - 3] + "..."


def number(value: Any) -> int | float:
    """A count from the network, or 0 when it is none."""
    return value if isinstance(value, (int, float)) and not isinstance(value, bool) and abs(value) < 1e12 else 0


def read_marker(topic: str, payload: bytes, salt_id: str, key: bytes) -> tuple[str, str, str, str] | str | None:
    """Another robot's greeted-today marker: (day, venue hash, robot, wall) when it is made with this venue's salt
    id and a mac of the venue salt (a client without the salt file cannot forge one); why not, in words, when it is
    not; None for what is no marker or names no robot (never shown, logged or said in a welcome back)."""
    parts = topic.split("/")
    if len(parts) != 6 or parts[3] != "greeted" or not payload or len(payload) > 512:
        return None
    day, vh = parts[4], parts[5]
    try:
        body = json.loads(payload)
        robot, wall, mac = str(body["robot"]), str(body["wall"]), str(body["mac"])
        theirs = body["salt_id"]
    except (ValueError, KeyError, TypeError):
        return f"a marker without robot, wall, salt_id and mac on {clean_text(topic, 120)}"
    if not NAME_RX.match(robot) or not NAME_RX.match(vh) or not NAME_RX.match(day):
        return None
    if theirs != salt_id:  # counted with the forged ones: a flood of robot names is one line
        return (f"robot {robot} hashes badges with another venue salt: its visitors are not recognised here; "
                "give every robot the same --venue-salt file")
    if not hmac.compare_digest(mac, marker_mac(key, day, vh, robot, wall)):
        return f"a marker said to be robot {robot}'s whose mac is not of the venue salt"
    return day, vh, robot, wall
