"""Country names and codes to ISO 3166-1 alpha-2, through pycountry (ISO names, official and common names, alpha-2/3), plus the short forms people write; ambiguous names are errors listing the candidates."""
from __future__ import annotations

import unicodedata
from functools import lru_cache

# Short forms and everyday names that ISO 3166 (and so pycountry) does not list, as people type them
# in registration forms. Each maps to one alpha-2 code.
SHORT_FORMS = {
    "UK": "GB", "U.K.": "GB", "Great Britain": "GB", "Britain": "GB", "England": "GB", "Scotland": "GB",
    "Wales": "GB", "Northern Ireland": "GB",
    "USA": "US", "U.S.A.": "US", "U.S.": "US", "United States": "US", "America": "US", "United States of America": "US",
    "Russia": "RU", "South Korea": "KR", "Republic of Korea": "KR", "North Korea": "KP",
    "UAE": "AE", "U.A.E.": "AE", "Emirates": "AE",
    "Vietnam": "VN", "Laos": "LA", "Syria": "SY", "Iran": "IR", "Bolivia": "BO", "Venezuela": "VE",
    "Tanzania": "TZ", "Moldova": "MD", "Czech Republic": "CZ", "Czechia": "CZ", "Taiwan": "TW", "Palestine": "PS",
    "Holland": "NL", "The Netherlands": "NL", "Ivory Coast": "CI", "Cote d'Ivoire": "CI", "Cape Verde": "CV",
    "Swaziland": "SZ", "Macedonia": "MK", "Burma": "MM", "Turkey": "TR", "Turkiye": "TR", "Vatican": "VA",
    "Vatican City": "VA", "Micronesia": "FM", "Brunei": "BN", "DR Congo": "CD", "DRC": "CD", "Congo-Kinshasa": "CD",
    "Democratic Republic of the Congo": "CD", "Congo-Brazzaville": "CG", "Republic of the Congo": "CG",
    "East Timor": "TL", "Saint Kitts": "KN", "St Kitts and Nevis": "KN", "St Lucia": "LC",
    "St Vincent and the Grenadines": "VC", "Sao Tome and Principe": "ST", "Hong Kong SAR": "HK", "Macau": "MO",
    "KSA": "SA", "Deutschland": "DE", "Brasil": "BR", "Nippon": "JP", "Espana": "ES", "Bharat": "IN",
}


def fold(text: str) -> str:
    """A name or code folded for lookup: accents dropped, punctuation as spaces, case folded."""
    t = unicodedata.normalize("NFKD", text)
    t = "".join(ch for ch in t if not unicodedata.combining(ch))
    for ch in ".,()'’`-_/":
        t = t.replace(ch, " ")
    words = t.casefold().split()
    if words and words[0] == "the":
        words = words[1:]
    return " ".join(words)


@lru_cache(maxsize=1)
def index() -> tuple[dict[str, str], dict[str, frozenset[str]], dict[str, str]]:
    """(folded name or code -> alpha-2, folded partial name -> candidates, alpha-2 -> ISO name), built once."""
    import pycountry

    exact: dict[str, str] = {}
    partial: dict[str, set[str]] = {}
    names: dict[str, str] = {}
    for c in pycountry.countries:
        names[c.alpha_2] = c.name
        for n in (c.alpha_2, c.alpha_3, c.name, getattr(c, "official_name", None), getattr(c, "common_name", None)):
            if n:
                exact[fold(n)] = c.alpha_2
        head = c.name.split(",")[0]
        if head != c.name:  # "Korea, Republic of" is also found as "Korea" (and may be ambiguous)
            partial.setdefault(fold(head), set()).add(c.alpha_2)
    for short, alpha2 in SHORT_FORMS.items():
        exact[fold(short)] = alpha2
    return exact, {k: frozenset(v) for k, v in partial.items()}, names


def country_name(alpha2: str) -> str:
    """The ISO short name of an alpha-2 code (the code itself when unknown)."""
    return index()[2].get(alpha2, alpha2)


def resolve(text: str, extra: dict[str, str] | None = None) -> tuple[str | None, str | None]:
    """(alpha-2, None) for a country name or code; (None, problem) when it is unknown or ambiguous.

    extra: more folded names -> alpha-2 (a venue catalogue's own aliases), tried first.
    """
    key = fold(text)
    if not key:
        return None, "empty country"
    if extra and key in extra:
        return extra[key], None
    exact, partial, names = index()
    hit = exact.get(key)
    if hit is not None:
        return hit, None
    candidates = sorted(partial.get(key, ()))
    if len(candidates) == 1:
        return candidates[0], None
    if candidates:
        listed = "; ".join(f"{names[c]} ({c})" for c in candidates)
        return None, f"ambiguous country {text.strip()!r}: one of {listed}"
    return None, f"unknown country {text.strip()!r} (a country name, ISO 3166 alpha-2 or alpha-3)"
