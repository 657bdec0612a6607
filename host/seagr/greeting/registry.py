"""Attendee registry from CSV or JSON as registration systems export them: delimiter sniffed, BOM or --encoding, column mapping and presets; badge id -> nationality, language, greeting preference, consent; every bad row reported as file:line: field: problem."""
from __future__ import annotations

import codecs
import csv
import io
import json
import re
from collections import Counter
from collections.abc import Mapping
from itertools import repeat
from pathlib import Path
from typing import Any, Iterator, NamedTuple

from .. import _protocol as P
from ..paths import special_file
from .badge_grammar import PLAIN_ID, badge_problem
from .culture import Catalogue
from .preferences import parse_consent as _parse_consent
from .preferences import parse_language as _parse_language
from .preferences import parse_preference as _parse_preference
from .preferences import text_of as _text

FIELDS = ("badge_id", "nationality", "preferred_language", "greeting_preference", "face_analysis_consent")
REQUIRED = ("badge_id", "nationality")  # a missing optional column: no language, the culture's gesture, no consent
OPTIONAL = ("name",)
DELIMITERS = (",", ";", "\t", "|")
FIELD_LIMIT = 1_000_000  # characters in one CSV field (Python's default, 131,072, is refused as a row problem)
MAX_PROBLEMS_KEPT = 10_000  # problems listed one by one; beyond that only counted
MAX_BLANK_SHOWN = 5  # badge ids named for a blank nationality (the rest counted)

# Column presets: the header each registration system's attendee export gives each field (the first
# header found in the file wins). Sources, from the systems' public documentation and code:
# - eventbrite: the Attendee Summary report / attendee export of Eventbrite (the badge barcode is the
#   "Barcode #" column, the API's attendee "barcode"; addresses are collected as Home/Work address
#   fields, so "Home Country"; "Country" where the organiser asked for it as a custom question).
# - open-event: FOSSASIA Open Event / eventyay attendee CSV (open-event-server
#   app/api/helpers/csv_jobs_util.py export_attendees_csv: "Ticket ID", "Country", custom form fields
#   by their names).
# Preference, language and consent are custom questions in both; name them with --columns.
PRESETS: dict[str, dict[str, tuple[str, ...]]] = {
    "seagr": {f: (f,) for f in (*FIELDS, "name")},
    "eventbrite": {"badge_id": ("Barcode #", "Barcode"), "nationality": ("Home Country", "Country", "Work Country"),
                   "name": ("First Name",), "preferred_language": ("Preferred Language", "Language"),
                   "greeting_preference": ("Greeting Preference",),
                   "face_analysis_consent": ("Face Analysis Consent", "Consent")},
    "open-event": {"badge_id": ("Ticket ID",), "nationality": ("Country",), "name": ("First Name",),
                   "preferred_language": ("Preferred Language", "Language"),
                   "greeting_preference": ("Greeting Preference",),
                   "face_analysis_consent": ("Face Analysis Consent", "Consent")},
}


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
    face_analysis_consent: bool | None  # yes, no, or None: blank (an explicit no holds even under signage)
    name: str | None = None


class Registry:
    """Attendees by badge id, loaded from one file; problems lists the rows that were skipped."""

    def __init__(self, attendees: Mapping[str, Attendee], path: Path | None = None, problems: list[str] | None = None,
                 bad_rows: int = 0, notes: list[str] | None = None) -> None:
        self._by_badge = attendees
        self.path = path
        self.problems = problems or []  # file:line: field: problem, for each skipped row (the first MAX_PROBLEMS_KEPT)
        self.bad_rows = bad_rows  # rows skipped
        self.notes = notes or []  # how the file was read (delimiter, preset, columns not found)

    def __len__(self) -> int:
        return len(self._by_badge)

    def __iter__(self) -> Iterator[Attendee]:
        return iter(self._by_badge.values())

    def tally(self) -> tuple[dict[str, Counter], list[str]]:
        """({field: Counter of its values} for nationality, preferred_language, greeting_preference and
        face_analysis_consent (None: blank), the badge ids of the first attendees with a blank nationality)."""
        if isinstance(self._by_badge, _Columns):
            badges, cols = self._by_badge._badges, self._by_badge._parsed
        else:
            badges = list(self._by_badge)
            cols = [[a[k] for a in self._by_badge.values()] for k in range(1, 5)]
        blank = [b for b, n in zip(badges, cols[0]) if n is None][:MAX_BLANK_SHOWN]
        return dict(zip(FIELDS[1:], map(Counter, cols))), blank

    def lookup(self, badge_id: str | None) -> Attendee | None:
        """The attendee with this badge id, None when not registered."""
        return self._by_badge.get(badge_id.strip()) if badge_id else None

    @classmethod
    def load(cls, path: str | Path, catalogue: Catalogue | None = None, encoding: str | None = None,
             columns: Mapping[str, str] | None = None, preset: str | None = None, strict: bool = True) -> Registry:
        """Load a .csv (.tsv, .txt) or .json registry.

        RegistryError when the file cannot be used at all; with strict, also when any row is bad (every
        problem as file:line: field: problem). Without strict the good rows load and .problems lists the rest.
        """
        path = Path(path)
        catalogue = catalogue or Catalogue.default()
        suffix = path.suffix.lower()
        if suffix not in (".csv", ".tsv", ".txt", ".json"):
            raise RegistryError([f"{path}: unknown registry format {suffix or '(no suffix)'!r} (expected .csv or .json)"])
        if preset is not None and preset not in PRESETS:
            raise RegistryError([f"--preset {preset!r}: one of {', '.join(PRESETS)}"])
        text = _read_text(path, encoding)
        notes: list[str] = []
        if suffix == ".json":
            keys = _json_keys(columns, preset)
            notes.append(f"keys read ({preset or 'seagr'} preset): " + ", ".join(f"{f} <- {k!r}" for f, k in zip(_COLUMNS, keys)))
            fast = _fast_json_columns(text, keys)
            rows_factory = lambda: _json_rows(path, text, keys)  # noqa: E731 - built only when needed
        else:
            delimiter, header = _csv_header(path, text)
            if delimiter != ",":
                notes.append(f"columns separated by {'tab' if delimiter == chr(9) else repr(delimiter)}")
            idx = _column_index(path, header, columns, preset, notes)
            fast = _fast_csv_columns(text, delimiter, len(header), idx)
            rows_factory = lambda: _csv_rows(path, text, delimiter, idx, len(header))  # noqa: E731
        if fast is not None:
            attendees = _fast_validate(fast, catalogue)
            if attendees is not None:
                return cls(attendees, path, notes=notes)
        by_badge, problems, bad = _validate(path, rows_factory(), catalogue)
        if problems and strict:
            raise RegistryError(problems)
        return cls(by_badge, path, problems, bad, notes)


def parse_columns(spec: str) -> dict[str, str]:
    """--columns badge_id="Barcode #",nationality=Country as {field: header}; ValueError naming the problem."""
    out: dict[str, str] = {}
    items, cur, quote = [], "", False
    for ch in spec:
        if ch == '"':
            quote = not quote
        elif ch == "," and not quote:
            items.append(cur)
            cur = ""
            continue
        cur += ch
    items.append(cur)
    known = (*FIELDS, "name")
    for item in items:
        if not item.strip():
            continue
        field_name, sep, header = item.partition("=")
        field_name = field_name.strip().lower()
        header = header.strip().strip('"').strip()
        if not sep or not header:
            raise ValueError(f"--columns: {item.strip()!r} is not FIELD=HEADER (e.g. badge_id=\"Barcode #\")")
        if field_name not in known:
            raise ValueError(f"--columns: unknown field {field_name!r} (one of {', '.join(known)})")
        out[field_name] = header
    if not out:
        raise ValueError("--columns: no FIELD=HEADER given")
    return out


def _read_text(path: Path, encoding: str | None) -> str:
    """The file's text: UTF-8 with or without BOM, or the given encoding; RegistryError saying what to do."""
    if encoding is not None:
        try:
            text_codec = codecs.lookup(encoding)._is_text_encoding  # rot13, base64...: codecs, not text encodings
        except LookupError:
            raise RegistryError([f"--encoding {encoding!r}: unknown encoding (e.g. utf-8, cp1252, latin-1, utf-16)"]) from None
        if not text_codec:
            raise RegistryError([f"--encoding {encoding!r}: not a text encoding (e.g. utf-8, cp1252, latin-1, utf-16)"])
    if (special := special_file(path)) is not None:
        raise RegistryError([special])
    try:
        data = path.read_bytes()
    except IsADirectoryError:
        raise RegistryError([f"{path}: is a directory, not a registry file"]) from None
    except OSError as exc:
        raise RegistryError([f"{path}: cannot read: {exc.strerror}"]) from None
    enc = encoding or ("utf-16" if data[:2] in (b"\xff\xfe", b"\xfe\xff") else "utf-8-sig")
    try:
        text = data.decode(enc)
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        hint = "" if encoding else "; give its encoding with --encoding (e.g. --encoding cp1252 for Excel on Windows)"
        raise RegistryError([f"{path}:{line}: not {enc.replace('-sig', '').upper()} text ({exc.reason} at byte {exc.start}){hint}"]) from None
    if text.startswith("\ufeff"):
        text = text[1:]
    return text


def _csv_header(path: Path, text: str) -> tuple[str, list[str]]:
    """(delimiter, header names stripped) of a CSV: the delimiter is the one of , ; tab | the header line holds most of."""
    first = text.split("\n", 1)[0]
    if not first.strip():
        raise RegistryError([f"{path}:1: header: the file is empty" if not text.strip() else f"{path}:1: header: the first line is blank"])
    counts = {d: _count_outside_quotes(first, d) for d in DELIMITERS}
    delimiter = max(DELIMITERS, key=lambda d: counts[d]) if any(counts.values()) else ","
    try:
        header = next(csv.reader(io.StringIO(first), delimiter=delimiter))
    except (csv.Error, StopIteration) as exc:
        raise RegistryError([f"{path}:1: header: {exc}"]) from None
    return delimiter, [h.strip() for h in header]


def _count_outside_quotes(line: str, ch: str) -> int:
    """How often ch occurs in line outside double quotes."""
    n, quote = 0, False
    for c in line:
        if c == '"':
            quote = not quote
        elif c == ch and not quote:
            n += 1
    return n


def _column_index(path: Path, header: list[str], columns: Mapping[str, str] | None, preset: str | None,
                  notes: list[str]) -> list[int | None]:
    """The header index of each field in _COLUMNS order (None: not in the file); RegistryError for a missing required one."""
    folded = [h.casefold() for h in header]

    def find(names: tuple[str, ...]) -> int | None:
        """The index of the first of names in the header."""
        for n in names:
            if n.casefold() in folded:
                return folded.index(n.casefold())
        return None

    def mapping_for(name: str) -> dict[str, tuple[str, ...]]:
        """A preset's candidates with the --columns overrides."""
        m = dict(PRESETS[name])
        for f, h in (columns or {}).items():
            m[f] = (h,)
        return m

    chosen = preset
    if chosen is None:
        chosen = "seagr"
        if not all(find(mapping_for("seagr").get(f, ())) is not None for f in REQUIRED):
            for name in PRESETS:
                if name != "seagr" and all(find(mapping_for(name).get(f, ())) is not None for f in REQUIRED):
                    chosen = name
                    break
    mapping = mapping_for(chosen)
    idx = [find(mapping.get(f, ())) for f in _COLUMNS]
    missing = [f"{f} ({' or '.join(repr(h) for h in mapping.get(f, (f,)))})" for f, i in zip(_COLUMNS, idx)
               if i is None and f in REQUIRED]
    if missing:
        raise RegistryError([f"{path}:1: header: missing column(s) {', '.join(missing)}; the header has "
                             f"{', '.join(repr(h) for h in header[:12])}{' ...' if len(header) > 12 else ''}; "
                             f"map them with --columns badge_id=\"...\",nationality=... or --preset "
                             f"({', '.join(PRESETS)})"])
    notes.append(f"columns read ({chosen} preset, {'--preset' if preset else 'found from the header'}): "
                 + ", ".join(f"{f} <- {header[i]!r}" for f, i in zip(_COLUMNS, idx) if i is not None))
    dup = sorted({header[i] for i in idx if i is not None and folded.count(folded[i]) > 1})
    if dup:
        raise RegistryError([f"{path}:1: header: repeated column(s) {', '.join(dup)}"])
    for f, i in zip(_COLUMNS, idx):
        if i is None and f in ("preferred_language", "greeting_preference", "face_analysis_consent"):
            notes.append(f"no {f} column: {_ABSENT[f]}")
    return idx


_ABSENT = {"preferred_language": "phrases in the culture's own language", "greeting_preference": "the culture's own gesture",
           "face_analysis_consent": "nobody consents to face analysis (--face-analysis signage where signage is up)"}


def _json_keys(columns: Mapping[str, str] | None, preset: str | None) -> tuple[str, ...]:
    """The JSON key of each field in _COLUMNS order."""
    base = PRESETS[preset or "seagr"]
    return tuple((columns or {}).get(f) or base.get(f, (f,))[0] for f in _COLUMNS)


_MISSING = object()
_COLUMNS = (*FIELDS, *OPTIONAL)
_BADGES = re.compile(r"{p}(?:\n{p})*".format(p=PLAIN_ID.pattern))


def _fast_csv_columns(text: str, delimiter: str, width: int, idx: list[int | None]) -> list[Any] | None:
    """The six columns of a CSV without quotes, CR or ragged rows, split at C speed; None to take the row-by-row path."""
    if '"' in text or "\r" in text:
        return None
    lines = text.split("\n")[1:]
    if lines and lines[-1] == "":
        lines.pop()
    if not lines or set(map(str.count, lines, repeat(delimiter, len(lines)))) != {width - 1}:
        return None
    flat = delimiter.join(lines).split(delimiter)
    cols = [flat[i::width] for i in range(width)]
    n = len(lines)
    return [cols[i] if i is not None else ([""] * n if f != "name" else None) for f, i in zip(_COLUMNS, idx)]


def _fast_json_columns(text: str, keys: tuple[str, ...]) -> list[Any] | None:
    """The six columns of a JSON array of objects, or None to take the row-by-row path."""
    try:
        top = json.loads(text)
    except (ValueError, RecursionError):
        return None
    items = top.get("attendees") if isinstance(top, dict) else top
    if not isinstance(items, list) or not items or set(map(type, items)) != {dict}:
        return None
    req = keys[:len(FIELDS)]
    return ([[o.get(k, _MISSING if f in REQUIRED else None) for o in items] for f, k in zip(FIELDS, req)]
            + [[o.get(keys[-1]) for o in items]])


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


def _csv_rows(path: Path, text: str, delimiter: str, idx: list[int | None], width: int) -> Iterator[tuple[int, Any]]:
    """(line, values in _COLUMNS order, or a problem) for each data row of a CSV file with a header row."""
    csv.field_size_limit(FIELD_LIMIT)
    reader = csv.reader(io.StringIO(text, newline=""), delimiter=delimiter)
    try:
        next(reader)
    except (csv.Error, StopIteration):
        return
    i0, i1, i2, i3, i4, i5 = idx
    last_error_line = -1
    while True:
        try:
            row = next(reader)
        except StopIteration:
            return
        except csv.Error as exc:
            if reader.line_num == last_error_line:
                return  # the reader cannot get past this line
            last_error_line = reader.line_num
            yield reader.line_num, f"{exc}"
            continue
        if len(row) != width:
            if not row or (len(row) == 1 and not row[0].strip()):
                continue
            yield reader.line_num, f"{len(row)} fields, the header has {width}"
            continue
        yield reader.line_num, (row[i0], row[i1], row[i2] if i2 is not None else "", row[i3] if i3 is not None else "",
                                row[i4] if i4 is not None else "", row[i5] if i5 is not None else None)


def _json_rows(path: Path, text: str, keys: tuple[str, ...]) -> Iterator[tuple[Any, Any]]:
    """(line, values in _COLUMNS order) for each element of a JSON array (or of {"attendees": [...]})."""
    try:
        top = json.loads(text)
    except json.JSONDecodeError as exc:
        raise RegistryError([f"{path}:{exc.lineno}: JSON: {exc.msg} (column {exc.colno})"]) from None
    except RecursionError:
        raise RegistryError([f"{path}:1: JSON: nested too deep (an attendee list is an array of flat objects)"]) from None
    except ValueError as exc:  # e.g. an integer of thousands of digits
        raise RegistryError([f"{path}:1: JSON: {exc}"]) from None
    if isinstance(top, dict):
        if not isinstance(top.get("attendees"), list):
            raise RegistryError([f"{path}:1: JSON: expected an array of attendees or {{\"attendees\": [...]}}"])
        items, start = top["attendees"], _member_start(text, "attendees")
    elif isinstance(top, list):
        items, start = top, text.index("[")
    else:
        raise RegistryError([f"{path}:1: JSON: expected an array of attendees"])
    lines = _LazyLines(text, start)
    req = keys[:len(FIELDS)]
    for k, obj in enumerate(items):
        if not isinstance(obj, dict):
            yield lines[k], f"expected an object, got {type(obj).__name__}"
            continue
        yield lines[k], (*(obj.get(key, _MISSING if f in REQUIRED else None) for f, key in zip(FIELDS, req)),
                         obj.get(keys[-1]))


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


def _validate(path: Path, rows: Iterator[tuple[Any, Any]], catalogue: Catalogue
              ) -> tuple[dict[str, Attendee], list[str], int]:
    """(attendees by badge id, every problem of every bad row, how many rows were skipped).

    Each field's parse is cached by its raw value, so a large registry costs one dict lookup per field.
    """
    problems: list[str] = []
    bad_rows = 0
    by_badge: dict[str, Attendee] = {}
    first_line: dict[str, Any] = {}
    parsers = (_parse_nationality(catalogue), _parse_language, _parse_preference, _parse_consent)
    nc: dict[Any, tuple[Any, str | None]] = {}
    lc: dict[Any, tuple[Any, str | None]] = {}
    pc: dict[Any, tuple[Any, str | None]] = {}
    cc: dict[Any, tuple[Any, str | None]] = {}
    caches = (nc, lc, pc, cc)
    names = ("nationality", "preferred_language", "greeting_preference", "face_analysis_consent")

    def problem(text: str) -> None:
        """Keep one problem (the first MAX_PROBLEMS_KEPT)."""
        if len(problems) < MAX_PROBLEMS_KEPT:
            problems.append(text)

    for line, values in rows:
        if isinstance(values, str):
            problem(f"{path}:{line}: row: {values}")
            bad_rows += 1
            continue
        badge_raw, nat_raw, lang_raw, pref_raw, consent_raw, name_raw = values
        if _MISSING in values:
            for col, v in zip(FIELDS, values):
                if v is _MISSING:
                    problem(f"{path}:{line}: {col}: missing")
            bad_rows += 1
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
                    problem(f"{path}:{line}: {col}: {hit[1]}")
            bad = True
        badge = badge_raw.strip() if isinstance(badge_raw, str) else None
        if badge is None:
            problem(f"{path}:{line}: badge_id: {str(badge_raw)[:80]!r} is not text")
            bad = True
        elif not badge:
            problem(f"{path}:{line}: badge_id: empty")
            bad = True
        elif (why := badge_problem(badge)) is not None:
            problem(f"{path}:{line}: badge_id: {why}")
            bad = True
        elif badge in first_line:
            problem(f"{path}:{line}: badge_id: duplicate {badge!r} (first on line {first_line[badge]})")
            bad = True
        if name_raw is not None and name_raw is not _MISSING and not isinstance(name_raw, str):
            problem(f"{path}:{line}: name: {str(name_raw)[:80]!r} is not text")
            bad = True
        if bad:
            bad_rows += 1
            continue
        first_line[badge] = line
        name = name_raw.strip() or None if isinstance(name_raw, str) else None
        by_badge[badge] = Attendee(badge, n[0], la[0], pr[0], co[0], name)
    if bad_rows > len(problems) and len(problems) >= MAX_PROBLEMS_KEPT:
        problems.append(f"{path}: ... {bad_rows} bad rows in all (the first {MAX_PROBLEMS_KEPT} problems listed)")
    return by_badge, problems, bad_rows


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
        return catalogue.country_problem(text)
    return parse
