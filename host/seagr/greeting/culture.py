"""Culture selection Phi(b) (paper Eq. 2): the catalogue of protocol/cultures.toml, country lookup, user extensions."""
from __future__ import annotations

import json
import re
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from .. import _protocol as P
from ..paths import special_file
from . import countries

NEUTRAL_ID = 0

# Gestures an attendee or a user catalogue may ask for: those GREET may name (protocol/seagr.toml's greet
# flag, as the board checks it) but "default", which means the culture's own; "none" means no gestures at
# all and becomes "still".
GREET_GESTURES = {g.name.lower(): g for g in P.Gesture if g in P.GREET_GESTURES and g != P.Gesture.DEFAULT}
GESTURE_ALIASES = {"none": P.Gesture.STILL, "no_gestures": P.Gesture.STILL, "handshake_invitation": P.Gesture.HANDSHAKE}


class CatalogueError(ValueError):
    """A user catalogue file that cannot be used; the message names the file, the entry and the field."""


@dataclass(frozen=True)
class Culture:
    """One culture of the catalogue: the firmware's gesture and the host's phrases."""

    id: int
    key: str
    name: str
    gesture: str
    language: str
    phrase: str
    phrases: dict[str, str] = field(default_factory=dict)
    gesture_override: P.Gesture = P.Gesture.DEFAULT
    replies: dict[str, tuple[str, ...]] = field(default_factory=dict)  # phrase id "ja/konnichiwa" -> spellings
    reply_gestures: tuple[str, ...] = ()  # gesture replies that choose this culture (bow, namaste, ...)

    def phrase_for(self, language: str | None) -> tuple[str, str]:
        """(phrase, language) in the preferred language when the catalogue has it, else its own."""
        primary = primary_language(language) if language else None
        if primary is not None and primary != primary_language(self.language) and primary in self.phrases:
            return self.phrases[primary], primary
        return self.phrase, self.language


@dataclass(frozen=True)
class Selection:
    """The outcome of Phi(b) for one visitor."""

    culture: Culture
    gesture: P.Gesture  # what GREET carries: DEFAULT (the culture's own) or an override
    phrase: str
    language: str
    reason: str  # why this culture and gesture, for the log

    @property
    def gesture_name(self) -> str:
        """The gesture the robot will perform."""
        return self.culture.gesture if self.gesture == P.Gesture.DEFAULT else self.gesture.name.lower()


def primary_language(tag: str) -> str:
    """The primary subtag of a language tag, lower case: 'pt-BR' -> 'pt'."""
    return tag.replace("_", "-").split("-", 1)[0].lower()


def parse_gesture(text: str) -> P.Gesture | None:
    """A greeting preference as GREET's gesture: None for blank, STILL for 'none'; ValueError otherwise."""
    word = text.strip().lower().replace("-", "_").replace(" ", "_")
    if not word or word == "default":
        return None
    if word in GESTURE_ALIASES:
        return GESTURE_ALIASES[word]
    if word in GREET_GESTURES:
        return GREET_GESTURES[word]
    raise ValueError(f"unknown gesture {text.strip()!r} (one of {', '.join(sorted(GREET_GESTURES))}, or none)")


def _norm(name: str) -> str:
    """A country name or code folded for lookup."""
    return countries.fold(name)


class Catalogue:
    """Cultures by id and countries (ISO 3166 alpha-2) to culture ids, with every name and code indexed."""

    def __init__(self, cultures: dict[int, Culture], country_culture: dict[str, int], names: dict[str, str]) -> None:
        self.cultures = cultures
        self.country_culture = country_culture  # alpha-2 -> culture id
        self._names = names  # the catalogue's own folded names and aliases -> alpha-2 (ISO ones come from pycountry)
        self.sources: list[str] = ["protocol/cultures.toml"]
        self.welcome: dict[str, str] = dict(P.WELCOME_BACK)  # returning visitor's phrase by primary language
        self.reply_defaults: dict[str, str] = dict(P.REPLY_DEFAULTS)  # shared reply language/gesture -> culture key
        self.second_phrase: dict[str, str] = dict(P.SECOND_PHRASE)  # the warm neutral second phrase by language

    @classmethod
    def default(cls) -> Catalogue:
        """The catalogue generated from protocol/cultures.toml, over every ISO 3166-1 country (pycountry)."""
        names: dict[str, str] = {}
        cultures: dict[int, Culture] = {}
        country_culture: dict[str, int] = {}
        for c in P.CULTURES:
            cultures[c["id"]] = Culture(c["id"], c["key"], c["name"], c["gesture"], c["language"], c["phrase"],
                                        dict(c["phrases"]), replies={k: tuple(v) for k, v in c["replies"].items()},
                                        reply_gestures=tuple(c["reply_gestures"]))
            for alpha2, alpha3, name in c["countries"]:
                country_culture[alpha2] = c["id"]
                for n in (alpha2, alpha3, name):
                    names[_norm(n)] = alpha2
        return cls(cultures, country_culture, names)

    def resolve_country(self, text: str) -> str | None:
        """ISO alpha-2 of a country name, alpha-2 or alpha-3 code; None when unknown or ambiguous."""
        return countries.resolve(text, self._names)[0]

    def country_problem(self, text: str) -> tuple[str | None, str | None]:
        """(alpha-2, None), or (None, why not: unknown, or ambiguous with its candidates)."""
        return countries.resolve(text, self._names)

    def culture_of_country(self, alpha2: str | None) -> Culture:
        """The culture of a country, neutral when it has none."""
        return self.cultures[self.country_culture.get(alpha2, NEUTRAL_ID)] if alpha2 else self.cultures[NEUTRAL_ID]

    def find_culture(self, ref: Any) -> Culture | None:
        """A culture by id or key."""
        if isinstance(ref, int) and not isinstance(ref, bool):
            return self.cultures.get(ref)
        if isinstance(ref, str):
            for c in self.cultures.values():
                if c.key == ref.strip().lower():
                    return c
        return None

    def select(self, attendee: Any | None, venue_language: str | None = None) -> Selection:
        """Phi(b): culture, gesture and phrase for an attendee record (None: no badge or not registered)."""
        if attendee is None:
            culture = self.cultures[NEUTRAL_ID]
            phrase, language = culture.phrase_for(venue_language)
            return Selection(culture, culture.gesture_override, phrase, language, "no attendee record: neutral")
        culture = self.culture_of_country(attendee.nationality)
        reason = (f"nationality {attendee.nationality} -> {culture.key}" if culture.id != NEUTRAL_ID
                  else f"nationality {attendee.nationality or 'not given'} has no culture entry: neutral")
        gesture = culture.gesture_override
        if attendee.greeting_preference is not None:
            gesture = attendee.greeting_preference
            reason += f"; attendee prefers {'no gestures' if gesture == P.Gesture.STILL else gesture.name.lower()}"
        phrase, language = culture.phrase_for(attendee.preferred_language or venue_language)
        return Selection(culture, gesture, phrase, language, reason)

    def welcome_back(self, selection: Selection, greeted_by: str) -> Selection:
        """The selection for a returning visitor: the same culture and gesture, the welcome-back phrase in its language."""
        language = primary_language(selection.language)
        phrase, language = (self.welcome[language], selection.language) if language in self.welcome else (self.welcome["en"], "en")
        return replace(selection, phrase=phrase, language=language,
                       reason=f"{selection.reason}; returning: greeted today by robot {greeted_by}")

    def extend(self, path: str | Path) -> Catalogue:
        """A new catalogue with a user file (TOML or JSON) applied: countries mapped, phrases added or replaced.

        The file holds [[culture]] entries (key or id of an existing culture; phrase, language, phrases,
        gesture) and [[country]] entries (country: a name or code, ISO or new; culture: key or id;
        optional names and alpha3). A new culture id needs a firmware rebuild and is refused.
        """
        path = Path(path)
        data, text = _read_user_file(path)
        culture_lines = _entry_lines(path, text, "culture")
        country_lines = _entry_lines(path, text, "country")
        cultures = dict(self.cultures)
        country_culture = dict(self.country_culture)
        names = dict(self._names)
        errors: list[str] = []
        sections = ("culture", "country", "welcome_back", "second_phrase", "reply_defaults")
        unknown = set(data) - set(sections)
        if unknown:
            errors.append(f"{path}: unknown section(s) {', '.join(sorted(unknown))} (expected {', '.join(sections)})")
        welcome = _phrase_table(path, text, data, "welcome_back", self.welcome, errors)
        second_phrase = _phrase_table(path, text, data, "second_phrase", self.second_phrase, errors)
        for i, entry in enumerate(_entries(path, data, "culture", errors)):
            where = f"{culture_lines(i)}: culture[{i}]"
            ref = entry.get("key", entry.get("id"))
            base = self.find_culture(ref)
            if base is None:
                errors.append(f"{where}: key: {ref!r} is not a culture of the firmware catalogue "
                              f"({', '.join(c.key for c in self.cultures.values())}); a new culture needs a firmware rebuild")
                continue
            changes: dict[str, Any] = {}
            for fld in ("phrase", "language", "name"):
                if fld in entry:
                    if not isinstance(entry[fld], str) or not entry[fld].strip():
                        errors.append(f"{where}: {fld}: must be a non-empty string")
                    elif (bad := text_problem(entry[fld])) is not None:
                        errors.append(f"{where}: {fld}: {bad} (a phrase is plain text)")
                    elif fld == "language" and not _LANGUAGE_TAG.match(entry[fld].strip()):
                        errors.append(f"{where}: language: {entry[fld].strip()!r} is not a language code like en, ja or pt-BR")
                    else:
                        changes[fld] = entry[fld].strip()
            if "phrases" in entry:
                if not isinstance(entry["phrases"], dict) or not all(
                        isinstance(k, str) and isinstance(v, str) and v.strip() for k, v in entry["phrases"].items()):
                    errors.append(f"{where}: phrases: must map language codes to non-empty strings")
                elif any(not _LANGUAGE_TAG.match(k) for k in entry["phrases"]):
                    bad_keys = [k for k in entry["phrases"] if not _LANGUAGE_TAG.match(k)]
                    errors.append(f"{where}: phrases: {bad_keys[0][:40]!r} is not a language code like en, ja or pt-BR")
                elif any(text_problem(v) for v in entry["phrases"].values()):
                    k, v = next((k, v) for k, v in entry["phrases"].items() if text_problem(v))
                    errors.append(f"{where}: phrases.{k}: {text_problem(v)} (a phrase is plain text)")
                else:
                    changes["phrases"] = {**base.phrases, **{primary_language(k): v.strip() for k, v in entry["phrases"].items()}}
            if "gesture" in entry:
                try:
                    g = parse_gesture(str(entry["gesture"]))
                    changes["gesture_override"] = g if g is not None else P.Gesture.DEFAULT
                except ValueError as exc:
                    errors.append(f"{where}: gesture: {exc}")
            if "replies" in entry:
                _check_replies(f"{where}: replies", entry["replies"], base.replies, changes, errors)
            if "reply_gestures" in entry:
                gestures = entry["reply_gestures"]
                if not isinstance(gestures, list) or not all(g in P.REPLY_GESTURES for g in gestures):
                    errors.append(f"{where}: reply_gestures: must be a list of {', '.join(P.REPLY_GESTURES)}")
                else:
                    changes["reply_gestures"] = tuple(dict.fromkeys(gestures))
            extra = set(entry) - {"key", "id", "phrase", "language", "name", "phrases", "gesture", "replies",
                                  "reply_gestures"}
            if extra:
                errors.append(f"{where}: unknown field(s) {', '.join(sorted(extra))}")
            cultures[base.id] = replace(cultures[base.id], **changes)
        for i, entry in enumerate(_entries(path, data, "country", errors)):
            where = f"{country_lines(i)}: country[{i}]"
            text = entry.get("country")
            if not isinstance(text, str) or not text.strip():
                errors.append(f"{where}: country: missing (a country name, ISO alpha-2 or alpha-3 code)")
                continue
            target = self.find_culture(entry.get("culture"))
            if target is None:
                errors.append(f"{where}: culture: {entry.get('culture')!r} is not a culture of the catalogue")
                continue
            alpha2, problem = countries.resolve(text, names)
            if alpha2 is None:
                code = text.strip().upper()
                if problem and problem.startswith("ambiguous"):
                    errors.append(f"{where}: country: {problem}")
                    continue
                if len(code) != 2 or not code.isascii() or not code.isalpha():
                    errors.append(f"{where}: country: {text!r} is not an ISO 3166 country; "
                                  "give a new one as a two-letter code with names = [...]")
                    continue
                alpha2 = code
            aliases = entry.get("names", [])
            if not isinstance(aliases, list) or not all(isinstance(a, str) and a.strip() for a in aliases):
                errors.append(f"{where}: names: must be a list of non-empty strings")
                continue
            extra = set(entry) - {"country", "culture", "names", "alpha3"}
            if extra:
                errors.append(f"{where}: unknown field(s) {', '.join(sorted(extra))}")
            country_culture[alpha2] = target.id
            for n in (alpha2, *aliases, *([entry["alpha3"]] if isinstance(entry.get("alpha3"), str) else [])):
                names[_norm(n)] = alpha2
        reply_defaults = dict(self.reply_defaults)
        if "reply_defaults" in data:
            _check_reply_defaults(f"{_section_line(path, text, 'reply_defaults')}: reply_defaults", data["reply_defaults"],
                                  cultures, reply_defaults, errors)
        if errors:
            raise CatalogueError("\n".join(errors))
        out = Catalogue(cultures, country_culture, names)
        out.sources = [*self.sources, str(path)]
        out.welcome = welcome
        out.second_phrase = second_phrase
        out.reply_defaults = reply_defaults
        return out


def text_problem(text: str) -> str | None:
    """Why a phrase cannot be spoken: a NUL or another control character (tab and newline are fine); None when it can."""
    for i, ch in enumerate(text):
        if ch in "\t\n":
            continue
        o = ord(ch)
        if o < 32 or o == 127 or 0x80 <= o < 0xA0:
            return f"control character {ch!r} at position {i + 1}"
    return None


_LANGUAGE_TAG = re.compile(r"^[A-Za-z]{2,3}([-_][A-Za-z0-9]{2,8})*$")
_REPLY_ID = re.compile(r"^[a-z]{2,3}/[a-z0-9_]{1,40}$")


def _section_line(path: Path, text: str, section: str) -> str:
    """"file:line" of a [section] header in a TOML file ("file" for JSON or when absent)."""
    rx = re.compile(r"^\s*\[\s*%s\s*\]" % re.escape(section))
    lines = [n for n, line in enumerate(text.splitlines(), 1) if rx.match(line)] if path.suffix.lower() == ".toml" else []
    return f"{path}:{lines[0]}" if lines else str(path)


def _key_line(path: Path, text: str, section: str, key: str) -> str:
    """"file:line" of `key = ...` inside a [section] of a TOML file (the header's line when it is not found)."""
    if path.suffix.lower() != ".toml":
        return str(path)
    header = re.compile(r"^\s*\[\s*%s\s*\]" % re.escape(section))
    entry = re.compile(r"^\s*(?:%s|\"%s\"|'%s')\s*=" % ((re.escape(key),) * 3))
    inside = False
    for n, line in enumerate(text.splitlines(), 1):
        if line.lstrip().startswith("["):
            inside = bool(header.match(line))
        elif inside and entry.match(line):
            return f"{path}:{n}"
    return _section_line(path, text, section)


def _phrase_table(path: Path, text: str, data: dict[str, Any], section: str, base: dict[str, str],
                  errors: list[str]) -> dict[str, str]:
    """A language -> phrase section ([welcome_back], [second_phrase]) applied over base, errors recorded."""
    out = dict(base)
    if section not in data:
        return out
    where = f"{_section_line(path, text, section)}: {section}"
    table = data[section]
    if not isinstance(table, dict):
        errors.append(f"{where}: must map language codes to phrases")
        return out
    for k, v in table.items():
        at = f"{_key_line(path, text, section, str(k))}: {section}"
        if not isinstance(v, str) or not v.strip():
            errors.append(f"{at}.{str(k)[:40]}: must be a non-empty string")
        elif not _LANGUAGE_TAG.match(k):
            errors.append(f"{at}: {k[:40]!r} is not a language code like en, ja or pt-BR")
        elif (bad := text_problem(v)) is not None:
            errors.append(f"{at}.{k}: {bad} (a phrase is plain text)")
        else:
            out[primary_language(k)] = v.strip()
    return out


def _check_replies(where: str, replies: Any, base: dict[str, tuple[str, ...]], changes: dict[str, Any],
                   errors: list[str]) -> None:
    """A culture's replies table from a user file: ids "language/name" -> spellings; merged over base (an empty list removes)."""
    from .replies import normalise  # the matcher's own folding: a spelling must keep some letters after it

    if not isinstance(replies, dict):
        errors.append(f"{where}: must map phrase ids like \"ja/konnichiwa\" to lists of spellings")
        return
    merged = dict(base)
    for pid, spellings in replies.items():
        if not isinstance(pid, str) or not _REPLY_ID.match(pid):
            errors.append(f"{where}: {str(pid)[:40]!r} is not a phrase id like \"ja/konnichiwa\" (language/name, "
                          "lower case)")
        elif not isinstance(spellings, list) or not all(isinstance(x, str) for x in spellings):
            errors.append(f"{where}.{pid}: must be a list of spellings (strings)")
        elif (bad := next((x for x in spellings if text_problem(x) or not normalise(x)), None)) is not None:
            errors.append(f"{where}.{pid}: {bad[:40]!r}: {text_problem(bad) or 'no letters to match'}")
        elif spellings:
            merged[pid] = tuple(x.strip() for x in spellings)
        else:
            merged.pop(pid, None)
    changes["replies"] = merged


def _check_reply_defaults(where: str, table: Any, cultures: dict[int, Culture], out: dict[str, str],
                          errors: list[str]) -> None:
    """[reply_defaults]: a shared reply language or gesture -> the key of a culture that lists it."""
    if not isinstance(table, dict):
        errors.append(f"{where}: must map a language or a gesture to a culture key")
        return
    for k, v in table.items():
        listing = sorted(c.key for c in cultures.values()
                         if k in c.reply_gestures or any(pid.split("/")[0] == k for pid in c.replies))
        if not listing:
            errors.append(f"{where}.{str(k)[:40]}: no culture lists replies in {str(k)[:40]!r} "
                          f"(a reply language like en, or one of {', '.join(P.REPLY_GESTURES)})")
        elif not isinstance(v, str) or v.strip().lower() not in listing:
            errors.append(f"{where}.{k}: {v!r} is not a culture whose replies list {k} ({', '.join(listing)})")
        else:
            out[k] = v.strip().lower()
_TOML_AT = re.compile(r"^(.*) \(at line (\d+), column (\d+)\)$", re.S)


def _read_user_file(path: Path) -> tuple[dict[str, Any], str]:
    """A user catalogue file parsed by its suffix (.toml or .json), and its text; CatalogueError as file:line: problem."""
    suffix = path.suffix.lower()
    if suffix not in (".toml", ".json"):
        raise CatalogueError(f"{path}: unknown format (expected .toml or .json)")
    if (special := special_file(path)) is not None:
        raise CatalogueError(special)
    try:
        raw = path.read_bytes()
    except IsADirectoryError:
        raise CatalogueError(f"{path}: is a directory, not a catalogue file") from None
    except OSError as exc:
        raise CatalogueError(f"{path}: cannot read: {exc.strerror}") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        raise CatalogueError(f"{path}:{line}: not UTF-8 text ({exc.reason} at byte {exc.start}); "
                             "save the file as UTF-8") from None
    try:
        data = json.loads(text) if suffix == ".json" else tomllib.loads(text)
    except json.JSONDecodeError as exc:
        raise CatalogueError(f"{path}:{exc.lineno}: {exc.msg}") from None
    except tomllib.TOMLDecodeError as exc:
        m = _TOML_AT.match(str(exc))
        raise CatalogueError(f"{path}:{m.group(2)}: {m.group(1)} (column {m.group(3)})" if m else f"{path}: {exc}") from None
    except RecursionError:
        raise CatalogueError(f"{path}:1: nested too deep (a catalogue holds flat [[culture]] and [[country]] tables)") from None
    except ValueError as exc:  # e.g. an integer of thousands of digits
        raise CatalogueError(f"{path}:1: {exc}") from None
    if not isinstance(data, dict):
        raise CatalogueError(f"{path}:1: expected a table with culture and country entries")
    return data, text


def _entry_lines(path: Path, text: str, section: str) -> Any:
    """A function: entry index -> "file:line" of that [[section]] header (just "file" for JSON or an unknown index)."""
    rx = re.compile(r"^\s*\[\[\s*%s\s*\]\]" % re.escape(section))
    lines = [n for n, line in enumerate(text.splitlines(), 1) if rx.match(line)] if path.suffix.lower() == ".toml" else []
    return lambda i: f"{path}:{lines[i]}" if i < len(lines) else str(path)


def _entries(path: Path, data: dict[str, Any], section: str, errors: list[str]) -> list[dict[str, Any]]:
    """The list of tables in one section, recording an error when it is not one."""
    entries = data.get(section, [])
    if not isinstance(entries, list) or not all(isinstance(e, dict) for e in entries):
        errors.append(f"{path}: {section}: must be a list of tables ([[{section}]])")
        return []
    return entries


def load_catalogue(paths: list[str | Path] | None = None) -> Catalogue:
    """The default catalogue with each user file applied in order."""
    cat = Catalogue.default()
    for p in paths or []:
        cat = cat.extend(p)
    return cat
