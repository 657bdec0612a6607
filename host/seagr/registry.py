"""Attendee registry from CSV or JSON: badge id -> nationality, language, greeting preference, consent; every bad row reported."""
from __future__ import annotations

import csv
import io
import json
import re
from itertools import repeat
from pathlib import Path
from collections.abc import Mapping
from typing import Any, Iterator, NamedTuple

from . import _protocol as P
from .culture import Catalogue, parse_gesture

REQUIRED = ("badge_id", "nationality", "preferred_language", "greeting_preference", "face_analysis_consent")
OPTIONAL = ("name",)
MAX_BADGE_CHARS = 64
_TRUE = {"yes", "y", "true", "1", "on"}
_FALSE = {"no", "n", "false", "0", "off", ""}
_LANGUAGE = re.compile(r"^[A-Za-z]{2,3}([-_][A-Za-z0-9]{2,8})*$")
_BADGE = re.compile(r"^[\x21-\x7e]+$")  # printable ASCII, no spaces


class RegistryError(ValueError):
    """A registry that cannot be used: every problem, one per line, as file:line: field: problem."""

    def __init__(self, problems: list[str]) -> None:
        super().__init__("\n".join(problems))
        self.problems = problems


class Attendee(NamedTuple):
    """One registered attendee. name is never logged."""

    badge_id: str
    nationality: str | None  # ISO 3166 alpha-2, None when not given
    preferred_language: str | None  # language tag, None when not given
    greeting_preference: P.Gesture | None  # GREET gesture override; STILL = no gestures; None = the culture's own
    face_analysis_consent: bool
    name: str | None = None


class Registry:
    """Attendees by badge id, loaded from one file."""

    def __init__(self, attendees: Mapping[str, Attendee], path: Path | None = None) -> None:
        self._by_badge = attendees
        self.path = path

    def __len__(self) -> int:
        return len(self._by_badge)

    def __iter__(self) -> Iterator[Attendee]:
        return iter(self._by_badge.values())

    def lookup(self, badge_id: str | None) -> Attendee | None:
        """The attendee with this badge id, None when not registered."""
        return self._by_badge.get(badge_id.strip()) if badge_id else None

    @classmethod
    def load(cls, path: str | Path, catalogue: Catalogue | None = None) -> Registry:
        """Load a .csv or .json registry; RegistryError naming file:line: field: problem for every bad row."""
        path = Path(path)
        catalogue = catalogue or Catalogue.default()
        suffix = path.suffix.lower()
        try:
            text = path.read_text(encoding="utf-8-sig")
        except UnicodeDecodeError as exc:
            raise RegistryError([f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})"]) from None
        except OSError as exc:
            raise RegistryError([f"{path}: cannot read: {exc.strerror}"]) from None
        fast = _fast_columns(suffix, text)
        if fast is not None:
            attendees = _fast_validate(fast, catalogue)
            if attendees is not None:
                return cls(attendees, path)
        if suffix == ".csv":
            rows = _csv_rows(path, text)
        elif suffix == ".json":
            rows = _json_rows(path, text)
        else:
            raise RegistryError([f"{path}: unknown registry format {suffix or '(no suffix)'!r} (expected .csv or .json)"])
        return cls(_validate(path, rows, catalogue), path)


_MISSING = object()
_COLUMNS = (*REQUIRED, *OPTIONAL)
_BADGES = re.compile(r"[\x21-\x7e]{1,%d}(?:\n[\x21-\x7e]{1,%d})*" % (MAX_BADGE_CHARS, MAX_BADGE_CHARS))


def _fast_columns(suffix: str, text: str) -> list[Any] | None:
    """The six columns of a well-shaped file, or None to leave it to the row-by-row path."""
    try:
        if suffix == ".csv":
            reader = csv.reader(io.StringIO(text, newline=""))
            header = [h.strip().lower() for h in next(reader)]
            if any(c not in header for c in REQUIRED) or len(set(header)) != len(header):
                return None
            width = len(header)
            cols = _plain_csv_columns(text, width)
            if cols is None:
                rows = list(reader)
                if not rows or set(map(len, rows)) != {width}:
                    return None
                cols = list(zip(*rows))
            return [cols[header.index(c)] if c in header else None for c in _COLUMNS]
        if suffix == ".json":
            top = json.loads(text)
            items = top.get("attendees") if isinstance(top, dict) else top
            if not isinstance(items, list) or not items or set(map(type, items)) != {dict}:
                return None
            return [[o.get(c, _MISSING) for o in items] for c in REQUIRED] + [[o.get("name") for o in items]]
    except (csv.Error, StopIteration, ValueError):
        return None
    return None


def _plain_csv_columns(text: str, width: int) -> list[list[str]] | None:
    """The columns of a CSV without quotes, blank lines or ragged rows, split at C speed; None otherwise."""
    if '"' in text or "\r" in text:
        return None
    lines = text.split("\n")[1:]
    if lines and lines[-1] == "":
        lines.pop()
    if not lines or set(map(str.count, lines, repeat(",", len(lines)))) != {width - 1}:
        return None
    flat = ",".join(lines).split(",")
    return [flat[i::width] for i in range(width)]


def _fast_validate(cols: list[Any], catalogue: Catalogue) -> Mapping[str, Attendee] | None:
    """Attendees from columns when every value is valid (each distinct value parsed once); None at the first doubt."""
    badge_col, *field_cols, name_col = cols
    parsers = (_parse_nationality(catalogue), _parse_language, _parse_preference, _parse_consent)
    parsed = []
    for col, parse in zip(field_cols, parsers):
        try:
            distinct = set(col)
        except TypeError:
            return None
        if _MISSING in distinct:
            return None
        table = {}
        for raw in distinct:
            value, problem = parse(raw)
            if problem is not None:
                return None
            table[raw] = value
        parsed.append(list(map(table.__getitem__, col)))
    if set(map(type, badge_col)) != {str}:
        return None
    badges = list(map(str.strip, badge_col))
    if len(set(badges)) != len(badges) or not _BADGES.fullmatch("\n".join(badges)):
        return None
    if name_col is None:
        names = [None] * len(badges)
    elif set(map(type, name_col)) <= {str, type(None)}:
        names = [(n.strip() or None) if n else None for n in name_col]
    else:
        return None
    return _Columns(badges, parsed, names)


class _Columns(Mapping):
    """Attendees kept as columns, each record built when it is looked up (loading 100,000 rows stays fast)."""

    def __init__(self, badges: list[str], parsed: list[list[Any]], names: list[str | None]) -> None:
        self._index = dict(zip(badges, range(len(badges))))
        self._badges, self._parsed, self._names = badges, parsed, names

    def __getitem__(self, badge: str) -> Attendee:
        i = self._index[badge]
        nat, lang, pref, consent = (col[i] for col in self._parsed)
        return Attendee(self._badges[i], nat, lang, pref, consent, self._names[i])

    def __iter__(self) -> Iterator[str]:
        return iter(self._badges)

    def __len__(self) -> int:
        return len(self._badges)


def _csv_rows(path: Path, text: str) -> Iterator[tuple[int, Any]]:
    """(line, values in _COLUMNS order) for each data row of a CSV file with a header row."""
    reader = csv.reader(io.StringIO(text, newline=""))
    try:
        header = [h.strip().lower() for h in next(reader)]
    except StopIteration:
        raise RegistryError([f"{path}:1: header: the file is empty"]) from None
    missing = [c for c in REQUIRED if c not in header]
    if missing:
        raise RegistryError([f"{path}:1: header: missing column(s) {', '.join(missing)}"])
    dup = sorted({h for h in header if header.count(h) > 1})
    if dup:
        raise RegistryError([f"{path}:1: header: repeated column(s) {', '.join(dup)}"])
    width = len(header)
    idx = [header.index(c) if c in header else None for c in _COLUMNS]
    i0, i1, i2, i3, i4, i5 = idx
    for row in reader:
        if len(row) != width:
            if not row or (len(row) == 1 and not row[0].strip()):
                continue
            yield reader.line_num, f"{len(row)} fields, the header has {width}"
            continue
        yield reader.line_num, (row[i0], row[i1], row[i2], row[i3], row[i4], row[i5] if i5 is not None else None)


def _json_rows(path: Path, text: str) -> Iterator[tuple[int, Any]]:
    """(line, values in _COLUMNS order) for each element of a JSON array (or of {"attendees": [...]})."""
    try:
        top = json.loads(text)
    except json.JSONDecodeError as exc:
        raise RegistryError([f"{path}:{exc.lineno}: JSON: {exc.msg} (column {exc.colno})"]) from None
    if isinstance(top, dict):
        if not isinstance(top.get("attendees"), list):
            raise RegistryError([f"{path}:1: JSON: expected an array of attendees or {{\"attendees\": [...]}}"])
        items, start = top["attendees"], _member_start(text, "attendees")
    elif isinstance(top, list):
        items, start = top, text.index("[")
    else:
        raise RegistryError([f"{path}:1: JSON: expected an array of attendees"])
    lines = _LazyLines(text, start)
    for k, obj in enumerate(items):
        if not isinstance(obj, dict):
            yield lines[k], f"expected an object, got {type(obj).__name__}"
            continue
        yield lines[k], (*(obj.get(c, _MISSING) for c in REQUIRED), obj.get("name"))


class _LazyLines:
    """Line numbers of a JSON array's elements, found only when a problem must be reported."""

    def __init__(self, text: str, start: int) -> None:
        self._text, self._start, self._lines = text, start, None

    def __getitem__(self, k: int) -> Any:
        return _LineOf(self, k)

    def resolve(self, k: int) -> int:
        """The line on which element k starts."""
        if self._lines is None:
            self._lines = _element_lines(self._text, self._start)
        return self._lines[k]


class _LineOf:
    """An element's line number, computed on first use (str())."""

    __slots__ = ("_owner", "_k")

    def __init__(self, owner: _LazyLines, k: int) -> None:
        self._owner, self._k = owner, k

    def __str__(self) -> str:
        return str(self._owner.resolve(self._k))

    def __int__(self) -> int:
        return self._owner.resolve(self._k)


def _member_start(text: str, key: str) -> int:
    """Where the value of the top-level object's member `key` starts (the last one, as json.loads keeps)."""
    decoder = json.JSONDecoder()
    ws = " \t\r\n"
    i, n, found = text.index("{") + 1, len(text), -1
    while i < n:
        while i < n and text[i] in ws + ",":
            i += 1
        if i >= n or text[i] == "}":
            break
        name, i = decoder.raw_decode(text, i)
        while i < n and text[i] in ws + ":":
            i += 1
        if name == key:
            found = i
        _, i = decoder.raw_decode(text, i)
    return found


def _element_lines(text: str, start: int) -> list[int]:
    """The line of each element of the JSON array whose '[' is at text[start]."""
    decoder = json.JSONDecoder()
    out: list[int] = []
    i, line, last, n = start + 1, 1 + text.count("\n", 0, start), start, len(text)
    ws = " \t\r\n"
    while True:
        while i < n and text[i] in ws:
            i += 1
        if i >= n or text[i] == "]":
            return out
        line += text.count("\n", last, i)
        last = i
        out.append(line)
        _, i = decoder.raw_decode(text, i)
        while i < n and text[i] in ws:
            i += 1
        if i < n and text[i] == ",":
            i += 1


def _validate(path: Path, rows: Iterator[tuple[Any, Any]], catalogue: Catalogue) -> dict[str, Attendee]:
    """Attendees by badge id; RegistryError with every problem of every row.

    Each field's parse is cached by its raw value, so a large registry costs one dict lookup per field.
    """
    problems: list[str] = []
    by_badge: dict[str, Attendee] = {}
    first_line: dict[str, Any] = {}
    parsers = (_parse_nationality(catalogue), _parse_language, _parse_preference, _parse_consent)
    nc: dict[Any, tuple[Any, str | None]] = {}
    lc: dict[Any, tuple[Any, str | None]] = {}
    pc: dict[Any, tuple[Any, str | None]] = {}
    cc: dict[Any, tuple[Any, str | None]] = {}
    caches = (nc, lc, pc, cc)
    names = ("nationality", "preferred_language", "greeting_preference", "face_analysis_consent")
    badge_ok = _BADGE.match
    for line, values in rows:
        if isinstance(values, str):
            problems.append(f"{path}:{line}: row: {values}")
            continue
        badge_raw, nat_raw, lang_raw, pref_raw, consent_raw, name_raw = values
        if _MISSING in values:
            for col, v in zip(REQUIRED, values):
                if v is _MISSING:
                    problems.append(f"{path}:{line}: {col}: missing")
            continue
        try:
            n, la, pr, co = nc[nat_raw], lc[lang_raw], pc[pref_raw], cc[consent_raw]
        except (KeyError, TypeError):
            n, la, pr, co = (_cached(cache, parse, raw) for cache, parse, raw
                             in zip(caches, parsers, (nat_raw, lang_raw, pref_raw, consent_raw)))
        bad = False
        if n[1] is not None or la[1] is not None or pr[1] is not None or co[1] is not None:
            for col, hit in zip(names, (n, la, pr, co)):
                if hit[1] is not None:
                    problems.append(f"{path}:{line}: {col}: {hit[1]}")
            bad = True
        badge = badge_raw.strip() if isinstance(badge_raw, str) else None
        if badge is None:
            problems.append(f"{path}:{line}: badge_id: {badge_raw!r} is not text")
            bad = True
        elif not badge:
            problems.append(f"{path}:{line}: badge_id: empty")
            bad = True
        elif len(badge) > MAX_BADGE_CHARS or not badge_ok(badge):
            problems.append(f"{path}:{line}: badge_id: {badge[:80]!r} must be 1-{MAX_BADGE_CHARS} "
                            "printable ASCII characters without spaces")
            bad = True
        elif badge in first_line:
            problems.append(f"{path}:{line}: badge_id: duplicate {badge!r} (first on line {first_line[badge]})")
            bad = True
        if name_raw is not None and name_raw is not _MISSING and not isinstance(name_raw, str):
            problems.append(f"{path}:{line}: name: {name_raw!r} is not text")
            bad = True
        if bad:
            continue
        first_line[badge] = line
        name = name_raw.strip() or None if isinstance(name_raw, str) else None
        by_badge[badge] = Attendee(badge, n[0], la[0], pr[0], co[0], name)
    if problems:
        raise RegistryError(problems)
    return by_badge


def _cached(cache: dict[Any, tuple[Any, str | None]], parse: Any, raw: Any) -> tuple[Any, str | None]:
    """parse(raw), remembered in cache when raw is hashable."""
    try:
        hit = cache.get(raw)
    except TypeError:  # an unhashable JSON value (list, object)
        return None, f"{raw!r} is not text"
    if hit is None:
        hit = cache[raw] = parse(raw)
    return hit


def _parse_nationality(catalogue: Catalogue) -> Any:
    """A parser of nationality values against this catalogue's countries."""
    def parse(raw: Any) -> tuple[str | None, str | None]:
        """(alpha-2 or None, problem or None) for one nationality value."""
        text = _text(raw)
        if text is None:
            return None, f"{raw!r} is not text"
        if not text:
            return None, None
        alpha2 = catalogue.resolve_country(text)
        if alpha2 is None:
            return None, f"unknown country {text!r} (a country name, ISO 3166 alpha-2 or alpha-3)"
        return alpha2, None
    return parse


def _parse_language(raw: Any) -> tuple[str | None, str | None]:
    """A preferred_language value: a language tag, or blank."""
    text = _text(raw)
    if text is None:
        return None, f"{raw!r} is not text"
    if not text:
        return None, None
    if not _LANGUAGE.match(text):
        return None, f"{text!r} is not a language code like en, ja or pt-BR"
    return text.replace("_", "-"), None


def _parse_preference(raw: Any) -> tuple[P.Gesture | None, str | None]:
    """A greeting_preference value: a gesture name, none, or blank."""
    text = _text(raw)
    if text is None:
        return None, f"{raw!r} is not text"
    try:
        return parse_gesture(text), None
    except ValueError as exc:
        return None, str(exc)


def _parse_consent(raw: Any) -> tuple[bool | None, str | None]:
    """A face_analysis_consent value: yes/no, true/false, 1/0; blank is no consent."""
    consent = _consent(raw)
    if consent is None:
        return None, f"{raw!r} is not yes or no"
    return consent, None


def _text(value: Any) -> str | None:
    """A field as stripped text: None for a non-text JSON value, '' for null."""
    if value is None:
        return ""
    if isinstance(value, str):
        return value.strip()
    return None


def _consent(value: Any) -> bool | None:
    """yes/no, true/false, 1/0 (text or JSON); blank or null is no consent; None when it is anything else."""
    if isinstance(value, bool):
        return value
    if value is None:
        return False
    if isinstance(value, int) and value in (0, 1):
        return bool(value)
    if isinstance(value, str):
        word = value.strip().lower()
        if word in _TRUE:
            return True
        if word in _FALSE:
            return False
    return None
