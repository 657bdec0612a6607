"""Culture selection Phi(b) over the generated catalogue, preferences, languages and a user catalogue file."""
from __future__ import annotations

import json

import pytest

from seagr import _protocol as P
from seagr.greeting.culture import Catalogue, CatalogueError, load_catalogue, parse_gesture
from seagr.greeting.registry import Attendee


def person(nat, lang=None, pref=None, consent=False):
    """An attendee record."""
    return Attendee("X1", nat, lang, pref, consent, None)


def test_every_catalogue_country_maps_to_its_culture_by_name_and_codes():
    cat = Catalogue.default()
    for c in P.CULTURES:
        for alpha2, alpha3, name in c["countries"]:
            for text in (alpha2, alpha3, name, name.upper(), alpha3.lower()):
                assert cat.culture_of_country(cat.resolve_country(text)).id == c["id"], text
    assert cat.resolve_country("Korea, Republic of") == "KR" and cat.resolve_country("South Korea") == "KR"
    assert cat.resolve_country("Atlantis") is None


def test_phi_nationality_preference_and_neutral():
    cat = Catalogue.default()
    s = cat.select(person("JP", "ja"))
    assert (s.culture.key, s.gesture, s.gesture_name, s.phrase, s.language) == ("japan", P.Gesture.DEFAULT, "bow", "こんにちは", "ja")
    s = cat.select(person("JP", "en"))
    assert (s.phrase, s.language) == ("Konnichiwa", "en")
    s = cat.select(person("DE", "de", P.Gesture.NOD))
    assert (s.culture.key, s.gesture, s.gesture_name) == ("germany", P.Gesture.NOD, "nod")
    s = cat.select(person("TH", None, P.Gesture.STILL))
    assert s.gesture == P.Gesture.STILL and "no gestures" in s.reason
    s = cat.select(person("ES", "es"))
    assert (s.culture.id, s.gesture_name, s.phrase) == (0, "nod", "Hello, and welcome")
    s = cat.select(person(None, "fr"))
    assert (s.culture.id, s.phrase, s.language) == (0, "Bonjour et bienvenue", "fr")
    s = cat.select(None, venue_language="de")
    assert (s.culture.id, s.phrase, s.language) == (0, "Hallo und willkommen", "de")
    assert cat.select(person("BR", "pt-BR")).phrase == "Olá"


def test_parse_gesture():
    assert parse_gesture("none") == P.Gesture.STILL
    assert parse_gesture(" Handshake ") == P.Gesture.HANDSHAKE
    assert parse_gesture("") is None
    for bad in ("rest", "step_back", "wave"):
        with pytest.raises(ValueError):
            parse_gesture(bad)


def test_user_catalogue_extends_and_overrides(tmp_path):
    user = tmp_path / "venue.toml"
    user.write_text('''
[[culture]]
key = "neutral"
phrase = "Welcome to the Expo"
phrases = { es = "Bienvenido a la Expo" }

[[culture]]
key = "usa"
gesture = "nod"

[[country]]
country = "KR"
culture = "japan"

[[country]]
country = "XK"
names = ["Kosovo"]
culture = 0
''', encoding="utf-8")
    cat = load_catalogue([user])
    assert cat.select(person("ES", "es")).phrase == "Bienvenido a la Expo"
    assert cat.select(None).phrase == "Welcome to the Expo"
    assert cat.select(person("KR", "ko")).culture.key == "japan"
    assert cat.resolve_country("kosovo") == "XK"
    us = cat.select(person("US"))
    assert us.gesture == P.Gesture.NOD
    assert cat.select(person("US", pref=P.Gesture.HANDSHAKE)).gesture == P.Gesture.HANDSHAKE
    assert Catalogue.default().select(person("KR")).culture.id == 0  # the default is untouched


def test_bad_user_catalogue_names_file_entry_and_field(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"culture": [{"key": "mars", "phrase": "hi"}, {"key": "japan", "gesture": "wave"}],
                               "country": [{"country": "Atlantis", "culture": "japan"}, {"country": "FR", "culture": 42}],
                               "extra": 1}), encoding="utf-8")
    with pytest.raises(CatalogueError) as err:
        load_catalogue([bad])
    text = str(err.value)
    assert "unknown section(s) extra" in text
    assert f"{bad}: culture[0]: key: 'mars' is not a culture of the firmware catalogue" in text
    assert f"{bad}: culture[1]: gesture: unknown gesture 'wave'" in text
    assert f"{bad}: country[0]: country: 'Atlantis' is not an ISO 3166 country" in text
    assert f"{bad}: country[1]: culture: 42 is not a culture of the catalogue" in text
    broken = tmp_path / "broken.toml"
    broken.write_text("[[culture]\n", encoding="utf-8")
    with pytest.raises(CatalogueError, match="broken.toml"):
        load_catalogue([broken])


from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.recursive(st.none() | st.booleans() | st.integers(-3, 300) | st.sampled_from(["japan", "JP", "nod", "wave", "", "x"]),
                    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(
                        st.sampled_from(["culture", "country", "key", "id", "phrase", "phrases", "gesture",
                                         "language", "names", "alpha3", "en"]), inner, max_size=5),
                    max_leaves=15))
def test_any_user_catalogue_extends_or_is_refused_clearly(tmp_path, value):
    p = tmp_path / "user.json"
    p.write_text(json.dumps(value), encoding="utf-8")
    try:
        cat = load_catalogue([p])
    except CatalogueError as exc:
        assert str(exc).startswith(str(p))
    else:
        assert set(cat.cultures) == set(Catalogue.default().cultures)


def test_the_readme_venue_example_loads_and_does_what_it_says():
    from pathlib import Path

    from seagr.greeting.culture import load_catalogue
    root = Path(__file__).resolve().parents[1]
    example = root / "docs" / "examples" / "venue.toml"
    readme = (root / "README.md").read_text(encoding="utf-8")
    assert example.read_text(encoding="utf-8") in readme, "the README shows the example file as it is"
    cat = load_catalogue([example])
    assert [cat.resolve_country(n) for n in ("UK", "England", "Austria", "Kosovo", "XKX")] == ["GB", "GB", "AT", "XK", "XK"]
    assert cat.culture_of_country("GB").key == "usa" and cat.culture_of_country("AT").key == "germany"
    assert cat.select(None, "fr").phrase == "Bienvenue sur notre stand" and cat.select(None, "de").phrase == "Willkommen am Stand"
    assert cat.cultures[1].gesture_override.name == "NOD"
