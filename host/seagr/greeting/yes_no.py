"""Yes and no as attendees and registration forms write them, in the venue's languages (the consent column)."""
from __future__ import annotations

from typing import Any

# By language: the words a registration form or a person typing a consent column uses (compared casefolded).
YES = {"en": ("yes", "y", "true", "1", "on", "agree"), "fr": ("oui", "vrai", "d'accord"),
       "de": ("ja", "j", "wahr", "einverstanden"), "es": ("sí", "si", "verdadero"), "it": ("sì", "vero"),
       "pt": ("sim", "verdadeiro"), "nl": ("ja", "waar"), "ja": ("はい", "同意する", "同意"),
       "zh": ("是", "对", "同意"), "ko": ("예", "네", "동의"), "ru": ("да",), "tr": ("evet",), "ar": ("نعم",),
       "hi": ("हाँ", "हां", "haan"), "th": ("ใช่",), "sw": ("ndiyo",)}
NO = {"en": ("no", "n", "false", "0", "off"), "fr": ("non", "faux"), "de": ("nein", "falsch"), "es": ("no", "falso"),
      "it": ("no", "falso"), "pt": ("não", "nao", "falso"), "nl": ("nee", "onwaar"), "ja": ("いいえ", "否", "同意しない"),
      "zh": ("否", "不", "不同意"), "ko": ("아니요", "아니오", "아니"), "ru": ("нет",), "tr": ("hayır", "hayir"),
      "ar": ("لا",), "hi": ("नहीं", "nahin"), "th": ("ไม่", "ไม่ใช่"), "sw": ("hapana",)}
_YES = {w.casefold() for words in YES.values() for w in words}
_NO = {w.casefold() for words in NO.values() for w in words} | {""}
assert not _YES & _NO, _YES & _NO


def yes_no(value: Any) -> bool | None:
    """True or False for a yes/no word of any language above (text), a JSON boolean or 0/1; blank or null is no;
    None when it is none of these."""
    if isinstance(value, bool):
        return value
    if value is None:
        return False
    if isinstance(value, int) and value in (0, 1):
        return bool(value)
    if isinstance(value, str):
        word = value.strip().casefold()
        if word in _YES:
            return True
        if word in _NO:
            return False
    return None


def accepted() -> str:
    """The accepted words (besides y/n, j and 1/0), for a message: English first, then the other languages'."""
    def words(table: dict[str, tuple[str, ...]]) -> str:
        return ", ".join(dict.fromkeys(w for ws in table.values() for w in ws if not (w.isascii() and len(w) == 1)))
    return f"yes: {words(YES)}; no: {words(NO)}"
