"""The second turn's choice: a visitor's spoken or gesture reply mapped to a culture of the catalogue (pure: no audio, no clock).

Speech: the transcript and each spelling of the catalogue's replies are normalised (`normalise`: Unicode NFKC,
so full-width letters become plain ones; case folded; accents dropped; katakana folded to hiragana;
punctuation, symbols and spaces removed), then compared with difflib's ratio 2*M/T (M: characters of
the longest matching blocks, T: both lengths together; 1.0 identical). The whole transcript is compared,
never a part of it: "Bonjour et bienvenue" (the robot's own phrase) is not "bonjour". The best spelling
counts when its similarity is at least SIMILARITY_MIN and the recognised language agrees with the phrase's
language, or is compatible with it: the transcript is written in that spelling's script (Whisper writes
what it heard in the script of the language it decoded with, so "Guten Tag" decoded as English is still
German's reply). The match's confidence is the recogniser's confidence times the similarity; below the
threshold the reply is unsure and no culture is chosen.

A phrase id or gesture listed by several cultures is shared: the catalogue's [reply_defaults] names the
culture that answers it (by language or gesture); without one the neutral culture answers with its own
gesture and the [second_phrase] in the reply's language. Nothing about the visitor's appearance is an input.
"""
from __future__ import annotations

import difflib
import unicodedata
from dataclasses import dataclass

from .. import _protocol as P
from .culture import NEUTRAL_ID, Catalogue, Culture, Selection, primary_language

SIMILARITY_MIN = 0.8  # a transcript this close to a spelling (difflib ratio of the normalised texts) is that reply
# The default reply threshold (--reply-threshold): make bench-listen's lowest with false adaptations <= 2 % of
# non-greetings (1.4 % there: other speech, the robot's own phrases, coughs, silence, clean and noisy) and the most
# greetings right at 10 dB SNR. Below it a reply is unsure: the warm neutral second phrase, never a guessed culture.
REPLY_THRESHOLD = 0.55


@dataclass(frozen=True)
class ReplyMatch:
    """What a reply chose: the culture to answer with (None: unsure, not understood or silence) and why."""

    kind: str  # "speech", "gesture" or "none"
    culture: Culture | None
    phrase_id: str | None  # "ja/konnichiwa" for speech, the gesture name for a gesture, None
    language: str | None  # the reply's language (speech), None otherwise
    confidence: float  # 0..1
    rule: str  # why, for the log


def normalise(text: str) -> str:
    """Text folded for matching: NFKC (width), case, accents, katakana as hiragana; no punctuation, symbols or spaces."""
    out: list[str] = []
    for ch in unicodedata.normalize("NFKD", unicodedata.normalize("NFKC", text).casefold()):
        cat = unicodedata.category(ch)
        if cat == "Mn" and out and _script(out[-1]) == "latin":
            continue  # an accent NFKD split off a Latin letter; other scripts' marks (kana voicing, vowel signs) stay
        if cat[0] in "PSZC":
            continue
        if "\u30a1" <= ch <= "\u30f6":
            ch = chr(ord(ch) - 0x60)  # katakana -> hiragana
        out.append(ch)
    return unicodedata.normalize("NFC", "".join(out))


def _script(ch: str) -> str:
    """The script of one character as a word: latin, hiragana (kana and kanji: Japanese), devanagari, thai, arabic, ..."""
    name = unicodedata.name(ch, "")
    if name.startswith(("HIRAGANA", "KATAKANA", "CJK")):
        return "japanese"
    return name.split(" ", 1)[0].lower() if name else "unknown"


def script_of(text: str) -> str | None:
    """The script most of a normalised text's letters are in (None for no letters)."""
    counts: dict[str, int] = {}
    for ch in text:
        if ch.isalpha():
            counts[_script(ch)] = counts.get(_script(ch), 0) + 1
    return max(counts, key=lambda k: counts[k]) if counts else None


def similarity(a: str, b: str) -> float:
    """difflib's ratio of two normalised texts: 2 * matching characters / both lengths (1.0: identical)."""
    return difflib.SequenceMatcher(None, a, b, autojunk=False).ratio() if a and b else 0.0


def _listers(catalogue: Catalogue, phrase_id: str) -> list[Culture]:
    """The cultures whose replies list a phrase id, or whose reply_gestures list a gesture, by id."""
    return [c for _, c in sorted(catalogue.cultures.items())
            if phrase_id in c.replies or phrase_id in c.reply_gestures]


def _chosen(catalogue: Catalogue, listers: list[Culture], what: str, shared_by: str) -> tuple[Culture, str]:
    """The culture for a reply its listers share (or the only lister), and the rule said."""
    if len(listers) == 1:
        return listers[0], f"{listers[0].key}'s reply"
    names = ", ".join(c.key for c in listers)
    default = catalogue.reply_defaults.get(shared_by)
    found = catalogue.find_culture(default) if default else None
    if found is not None and found in listers:
        return found, f"{what} is shared ({names}): the catalogue's default {found.key}"
    return catalogue.cultures[NEUTRAL_ID], f"{what} is shared ({names}), no default in the catalogue: neutral"


def reply_languages(catalogue: Catalogue) -> list[str]:
    """The recogniser's allowlist: the primary subtags of every reply's language, sorted."""
    return sorted({primary_language(pid.split("/")[0]) for c in catalogue.cultures.values() for pid in c.replies})


def reply_prompt(catalogue: Catalogue) -> str:
    """Whisper's initial prompt: the first spelling of every reply phrase, each once, in catalogue order, as sentences."""
    seen = dict.fromkeys(spellings[0] for _, c in sorted(catalogue.cultures.items())
                         for spellings in c.replies.values() if spellings)
    return ". ".join(seen) + "."


def match_speech(catalogue: Catalogue, text: str, language: str | None, confidence: float,
                 threshold: float) -> ReplyMatch:
    """The culture a transcript chooses: its closest reply spelling, the language agreeing or compatible, confident enough."""
    heard = normalise(text)
    if not heard:
        return ReplyMatch("none", None, None, None, 0.0, "nothing said")
    heard_script = script_of(heard)
    heard_lang = primary_language(language) if language else None
    best: tuple[float, str, str] | None = None
    for _, culture in sorted(catalogue.cultures.items()):
        for pid, spellings in culture.replies.items():
            lang = primary_language(pid.split("/")[0])
            for spelling in spellings:
                norm = normalise(spelling)
                if lang != heard_lang and script_of(norm) != heard_script:
                    continue  # neither the language nor the script agrees
                score = similarity(heard, norm)
                if best is None or score > best[0]:
                    best = (score, pid, lang)
    if best is None or best[0] < SIMILARITY_MIN:
        near = f" (closest {best[1]}: {best[0]:.2f})" if best else ""
        return ReplyMatch("none", None, None, None, 0.0,
                          f"no reply of the catalogue within similarity {SIMILARITY_MIN:.2f}{near}")
    score, pid, lang = best
    conf = max(0.0, min(1.0, confidence)) * score
    if conf < threshold:
        return ReplyMatch("speech", None, pid, lang, conf, f"{pid} below the threshold {threshold:.2f} ({conf:.2f})")
    culture, rule = _chosen(catalogue, _listers(catalogue, pid), lang, lang)
    return ReplyMatch("speech", culture, pid, lang, conf, rule)


def match_gesture(catalogue: Catalogue, gesture: str, confidence: float, threshold: float) -> ReplyMatch:
    """The culture a gesture reply (bow, namaste, wai, handshake, wave) chooses, confident enough."""
    conf = max(0.0, min(1.0, confidence))
    if conf < threshold:
        return ReplyMatch("gesture", None, gesture, None, conf, f"{gesture} below the threshold {threshold:.2f} ({conf:.2f})")
    listers = _listers(catalogue, gesture)
    if not listers:
        return ReplyMatch("gesture", None, gesture, None, conf, f"{gesture} is no culture's reply")
    culture, rule = _chosen(catalogue, listers, gesture, gesture)
    return ReplyMatch("gesture", culture, gesture, None, conf, rule)


def second_phrase(catalogue: Catalogue, language: str | None) -> tuple[str, str]:
    """(the warm neutral second phrase, its language) in a language, English when the catalogue has none in it."""
    lang = primary_language(language) if language else "en"
    return (catalogue.second_phrase[lang], lang) if lang in catalogue.second_phrase else (catalogue.second_phrase["en"], "en")


def answer(catalogue: Catalogue, match: ReplyMatch, venue_language: str | None) -> Selection:
    """The second turn's Selection: the matched culture's gesture and phrase, or the warm neutral second phrase.

    Matched speech: the culture's phrase in the reply's language (its own phrase when it has none in it); a gesture
    reply: the culture's own phrase; shared without a default: the neutral culture's gesture and the second phrase in
    the reply's language; unsure or not understood: the verbal gesture and the second phrase in the venue's language.
    """
    if match.culture is None:
        phrase, language = second_phrase(catalogue, venue_language)
        neutral = catalogue.cultures[NEUTRAL_ID]
        return Selection(neutral, P.Gesture.VERBAL, phrase, language, f"second turn: {match.rule}: the warm neutral phrase")
    if match.culture.id == NEUTRAL_ID:
        phrase, language = second_phrase(catalogue, match.language or venue_language)
        return Selection(match.culture, match.culture.gesture_override, phrase, language, f"second turn: {match.rule}")
    phrase, language = match.culture.phrase_for(match.language)  # a gesture reply: the culture's own phrase
    return Selection(match.culture, match.culture.gesture_override, phrase, language, f"second turn: {match.rule}")
