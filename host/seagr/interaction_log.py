"""The interaction log: one JSON object per line, no names, badge ids hashed with a salt, never camera frames."""
from __future__ import annotations

import hashlib
import hmac
import json
import os
import threading
import time
from pathlib import Path
from typing import IO, Any

# Keys that would carry personal data or images; write() refuses them.
FORBIDDEN_KEYS = {"name", "badge_id", "badge_text", "frame", "image", "face", "pixels"}
SALT_BYTES = 16


class LogError(ValueError):
    """A record that must not be logged, or a log that cannot be read."""


def badge_hash(badge_id: str, salt: bytes) -> str:
    """A badge id as a salted, keyed hash (HMAC-SHA256, 16 hex digits): stable within one log, not reversible."""
    return hmac.new(salt, badge_id.encode("utf-8"), hashlib.sha256).hexdigest()[:16]


def load_salt(path: str | Path) -> bytes:
    """The salt kept in a file (created with a random one when absent, readable by the owner only)."""
    p = Path(path)
    if p.exists():
        data = p.read_bytes()
        if len(data) < SALT_BYTES:
            raise LogError(f"{p}: a salt file holds at least {SALT_BYTES} bytes")
        return data
    p.parent.mkdir(parents=True, exist_ok=True)
    salt = os.urandom(SALT_BYTES)
    fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(salt)
    return salt


class InteractionLog:
    """Appends records to a JSON-lines file (or none: path None keeps them in memory only)."""

    def __init__(self, path: str | Path | None, salt: bytes | None = None) -> None:
        self.path = Path(path) if path is not None else None
        self.salt = salt if salt is not None else os.urandom(SALT_BYTES)  # never written to the log
        self.t0 = time.monotonic()
        self.records: list[dict[str, Any]] = []
        self._lock = threading.Lock()
        self._file: IO[str] | None = None
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = self.path.open("a", encoding="utf-8")

    def t_ms(self) -> float:
        """Milliseconds since the log was opened (the time axis of every record)."""
        return (time.monotonic() - self.t0) * 1000.0

    def hash_badge(self, badge_id: str | None) -> str | None:
        """The logged form of a badge id."""
        return badge_hash(badge_id, self.salt) if badge_id else None

    def write(self, kind: str, **fields: Any) -> dict[str, Any]:
        """Append one record {t_ms, kind, ...fields}; LogError for a field that must never be logged."""
        bad = FORBIDDEN_KEYS.intersection(fields)
        if bad:
            raise LogError(f"refusing to log {', '.join(sorted(bad))}: the log carries no names, raw badge ids or images")
        record = {"t_ms": round(self.t_ms(), 1), "kind": kind, **fields}
        line = json.dumps(record, ensure_ascii=False, default=_jsonable)
        with self._lock:
            self.records.append(record)
            if self._file is not None:
                self._file.write(line + "\n")
                self._file.flush()
        return record

    def close(self) -> None:
        """Close the file."""
        with self._lock:
            if self._file is not None:
                self._file.close()
                self._file = None


def _jsonable(value: Any) -> Any:
    """JSON for enums, numpy scalars and paths."""
    if hasattr(value, "name") and hasattr(value, "value") and isinstance(value.value, int):
        return value.name.lower()
    if hasattr(value, "item"):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"cannot log a {type(value).__name__}")


def read_log(path: str | Path) -> list[dict[str, Any]]:
    """Every record of a log; LogError naming file:line for a line that is not a JSON object."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise LogError(f"{p}: cannot read: {exc.strerror}") from None
    records = []
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError as exc:
            raise LogError(f"{p}:{n}: not JSON ({exc.msg})") from None
        if not isinstance(rec, dict) or "kind" not in rec or "t_ms" not in rec:
            raise LogError(f"{p}:{n}: not a SEAGR log record (needs t_ms and kind)")
        records.append(rec)
    return records
