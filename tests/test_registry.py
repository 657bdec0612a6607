"""The attendee registry on real CSV and JSON files: good rows, every bad row as file:line: field: problem, duplicates, 100,000 rows."""
from __future__ import annotations

import json

import pytest

from seagr import _protocol as P
from seagr.greeting.registry import Registry, RegistryError

HEADER = "badge_id,name,nationality,preferred_language,greeting_preference,face_analysis_consent\n"


def write(tmp_path, name, text):
    """A registry file with this content."""
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def test_csv_rows_parse_into_attendees(tmp_path):
    p = write(tmp_path, "a.csv", HEADER + "A1,Aiko Tanaka,Japan,ja,,yes\nA2,Bob,USA,en-US,none,no\n"
              "A3,,DEU,,bow,true\nA4,Zoe,esp,es,,\n")
    reg = Registry.load(p)
    assert len(reg) == 4
    a1 = reg.lookup("A1")
    assert (a1.nationality, a1.preferred_language, a1.greeting_preference, a1.face_analysis_consent) == ("JP", "ja", None, True)
    assert a1.name == "Aiko Tanaka"
    assert reg.lookup("A2").greeting_preference == P.Gesture.STILL
    assert reg.lookup("A2").nationality == "US"
    assert reg.lookup("A3").greeting_preference == P.Gesture.BOW and reg.lookup("A3").name is None
    assert reg.lookup("A4").nationality == "ES" and reg.lookup("A4").face_analysis_consent is None  # blank: no answer
    assert reg.lookup("A2").face_analysis_consent is False
    assert reg.lookup(" A1 ") == a1
    assert reg.lookup("nobody") is None and reg.lookup(None) is None
    assert {a.badge_id for a in reg} == {"A1", "A2", "A3", "A4"}


def test_every_bad_csv_row_is_named_by_file_line_and_field(tmp_path):
    p = write(tmp_path, "bad.csv", HEADER + "A1,Aiko,Japan,ja,,yes\n"
              "A2,X,Narnia,en,,yes\n"                 # line 3
              "A1,Dup,JP,en,,no\n"                    # line 4
              "A4,Y,FR,fr,wave,maybe\n"               # line 5
              "A5,Z,FR,english!,,no\n"                # line 6
              "A6,too,few\n"                          # line 7
              ",Empty,FR,fr,,no\n")                   # line 8
    with pytest.raises(RegistryError) as err:
        Registry.load(p)
    problems = err.value.problems
    assert f"{p}:3: nationality: unknown country 'Narnia' (a country name, ISO 3166 alpha-2 or alpha-3)" in problems
    assert f"{p}:4: badge_id: duplicate 'A1' (first on line 2)" in problems
    assert any(s.startswith(f"{p}:5: greeting_preference: unknown gesture 'wave'") for s in problems)
    assert f"{p}:5: face_analysis_consent: 'maybe' is not yes or no in a language SEAGR knows (a note lists the words accepted)" in problems
    assert any(s.startswith(f"{p}:6: preferred_language:") for s in problems)
    assert f"{p}:7: row: 3 fields, the header has 6" in problems
    assert f"{p}:8: badge_id: empty" in problems
    assert len(problems) == 7


def test_missing_column_and_empty_file(tmp_path):
    p = write(tmp_path, "cols.csv", "badge_id,name\nA1,JP\n")
    with pytest.raises(RegistryError, match=r"cols.csv:1: header: missing column\(s\) nationality \('nationality'\); "
                                            r"the header has 'badge_id', 'name'; map them with --columns"):
        Registry.load(p)
    reg = Registry.load(write(tmp_path, "two.csv", "badge_id,nationality\nA1,JP\n"))
    a1 = reg.lookup("A1")
    assert (a1.nationality, a1.preferred_language, a1.greeting_preference, a1.face_analysis_consent) == ("JP", None, None, None)
    assert any("no face_analysis_consent column: nobody consents" in n for n in reg.notes)
    with pytest.raises(RegistryError, match=r"empty.csv:1: header: the file is empty"):
        Registry.load(write(tmp_path, "empty.csv", ""))
    with pytest.raises(RegistryError, match=r"unknown registry format '.xlsx'"):
        Registry.load(write(tmp_path, "r.xlsx", "x"))
    with pytest.raises(RegistryError, match="cannot read"):
        Registry.load(tmp_path / "absent.csv")


def test_json_registry_with_line_numbers(tmp_path):
    rows = [
        {"badge_id": "J1", "nationality": "IN", "preferred_language": "hi", "greeting_preference": "namaste",
         "face_analysis_consent": True, "name": "Priya"},
        {"badge_id": "J2", "nationality": "Thailand", "preferred_language": None, "greeting_preference": "",
         "face_analysis_consent": False},
    ]
    good = write(tmp_path, "good.json", json.dumps({"attendees": rows}, indent=2))
    reg = Registry.load(good)
    assert reg.lookup("J1").greeting_preference == P.Gesture.NAMASTE and reg.lookup("J1").face_analysis_consent
    assert reg.lookup("J2").nationality == "TH" and reg.lookup("J2").preferred_language is None
    bad_rows = rows + [{"badge_id": "J3", "nationality": ["JP"], "preferred_language": "ja",
                        "greeting_preference": "bow", "face_analysis_consent": "yes"},
                       {"badge_id": "J1", "nationality": "JP", "preferred_language": "ja",
                        "greeting_preference": "bow"}]
    text = "[\n" + ",\n".join(json.dumps(r) for r in bad_rows) + "\n]\n"
    bad = write(tmp_path, "bad.json", text)
    with pytest.raises(RegistryError) as err:
        Registry.load(bad)
    assert err.value.problems == [f"{bad}:4: nationality: ['JP'] is not text",
                                  f"{bad}:5: badge_id: duplicate 'J1' (first on line 2)"]
    with pytest.raises(RegistryError, match=r"broken.json:2: JSON:"):
        Registry.load(write(tmp_path, "broken.json", '[\n{"badge_id": }\n]'))


def test_json_duplicate_is_an_error(tmp_path):
    row = {"badge_id": "D1", "nationality": "FR", "preferred_language": "fr", "greeting_preference": "",
           "face_analysis_consent": "no"}
    p = write(tmp_path, "dup.json", json.dumps([row, row], indent=1))
    with pytest.raises(RegistryError) as err:
        Registry.load(p)
    assert err.value.problems == [f"{p}:9: badge_id: duplicate 'D1' (first on line 2)"]


def test_100000_rows_load(tmp_path):
    nations = ["Japan", "JP", "USA", "DEU", "France", "Spain", "IN", "BRA", "Thailand", "NG", "AE", "GB"]
    lines = [HEADER] + [f"B{i:06d},Person {i},{nations[i % 12]},{['en', 'ja', ''][i % 3]},"
                        f"{['', 'none', 'bow'][i % 3]},{['yes', 'no'][i % 2]}\n" for i in range(100_000)]
    p = write(tmp_path, "big.csv", "".join(lines))
    reg = Registry.load(p)  # its speed is measured by make bench (tools/bench_host.py)
    assert len(reg) == 100_000
    assert reg.lookup("B099996").nationality == "JP" and reg.lookup("B000004").greeting_preference == P.Gesture.STILL
    assert reg.lookup("B050001").face_analysis_consent is False and reg.lookup("B050000").face_analysis_consent is True


def test_quoted_fields_and_crlf_take_the_csv_path(tmp_path):
    p = write(tmp_path, "q.csv", HEADER.replace("\n", "\r\n") + '"Q1","Tanaka, Aiko",Japan,ja,,yes\r\nQ2,"Smith ""Bob""",US,en,nod,no\r\n')
    reg = Registry.load(p)
    assert reg.lookup("Q1").name == "Tanaka, Aiko" and reg.lookup("Q2").name == 'Smith "Bob"'
    assert reg.lookup("Q2").greeting_preference == P.Gesture.NOD


from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st

CELL = st.sampled_from(["", "JP", "Japan", "xx", "yes", "no", "bow", "none", "en", "pt-BR", " ", '"', ",", "\n",
                        "B1", "B2", "Ünï", "\x00", "1", "true", "[", "{"])


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.lists(CELL, min_size=0, max_size=8), max_size=8), st.booleans())
def test_any_csv_loads_or_is_refused_with_file_line_errors(tmp_path, rows, with_header):
    body = "\n".join(",".join(r) for r in rows)
    p = tmp_path / "fuzz.csv"
    p.write_text((HEADER if with_header else "") + body, encoding="utf-8")
    try:
        reg = Registry.load(p)
    except RegistryError as exc:
        assert exc.problems and all(s.startswith(f"{p}:") for s in exc.problems)
    else:
        assert all(a.badge_id for a in reg)


def test_nested_attendees_key_does_not_mislead_line_numbers(tmp_path):
    """A key "attendees" nested before the top-level one: errors still name the top-level array's lines
    (found by the fuzz test below: the line lookup started at the first "attendees" in the text)."""
    p = tmp_path / "nested.json"
    p.write_text(json.dumps({"x": {"attendees": None}, "y": [], "attendees": [None]}, indent=1), encoding="utf-8")
    with pytest.raises(RegistryError) as exc:
        Registry.load(p)
    assert exc.value.problems == [f"{p}:7: row: expected an object, got NoneType"]


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.recursive(st.none() | st.booleans() | st.integers() | st.text(max_size=6),
                    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(
                        st.sampled_from(["badge_id", "nationality", "preferred_language", "greeting_preference",
                                         "face_analysis_consent", "name", "attendees", "x"]), inner, max_size=6),
                    max_leaves=20))
def test_any_json_loads_or_is_refused_with_file_line_errors(tmp_path, value):
    p = tmp_path / "fuzz.json"
    p.write_text(json.dumps(value, indent=1), encoding="utf-8")
    try:
        Registry.load(p)
    except RegistryError as exc:
        assert exc.problems and all(s.startswith(f"{p}:") for s in exc.problems)


@pytest.mark.parametrize("quoted", [False, True], ids=["fast path", "row by row"])
def test_yes_and_no_in_the_venues_languages_are_consent_words(tmp_path, quoted):
    yes = ["yes", "Oui", "JA", "sí", "si", "Sì", "sim", "はい", "да", "evet", "ndiyo", "TRUE", "1"]
    no = ["no", "non", "Nein", "não", "nao", "nee", "いいえ", "нет", "hayır", "hapana", "false", "0"]
    q = '"' if quoted else ""
    rows = "".join(f"Y{i},a,JP,,,{q}{w}{q}\n" for i, w in enumerate(yes)) + "".join(f"N{i},b,FR,,,{q}{w}{q}\n" for i, w in enumerate(no))
    reg = Registry.load(write(tmp_path, "langs.csv", HEADER + rows))
    assert [reg.lookup(f"Y{i}").face_analysis_consent for i in range(len(yes))] == [True] * len(yes)
    assert [reg.lookup(f"N{i}").face_analysis_consent for i in range(len(no))] == [False] * len(no)
    rows = f"B0,c,JP,,,{q}{q}\nB1,d,JP,,,{q}  {q}\n"
    reg = Registry.load(write(tmp_path, "blank.csv", HEADER + rows))
    assert [reg.lookup(f"B{i}").face_analysis_consent for i in range(2)] == [None, None]  # blank is no answer, not no


def test_run_check_shows_what_it_read_and_counts_the_problems_it_lists(tmp_path, frames):
    import subprocess
    import sys
    from pathlib import Path
    p = write(tmp_path, "eventbrite.csv", "Order #,First Name,Barcode #,Home Country,Preferred Language,Consent\n"
              "1,Aiko,B001,Japan,ja,はい\n2,Raj,B002,India,en,yes\n3,Lea,B003,,fr,non\n4,Max,B004,,de,nein\n"
              "5,Bo,B005,Narnia,xx!,maybe\n6,Al,B006,France,fr,oui\n")
    r = subprocess.run([str(Path(sys.executable).parent / "seagr-host"), "run", "--check", "--attendees", p, "--no-voice",
                        "--video", frames, "--log-dir", tmp_path / "logs"], capture_output=True, text=True, timeout=120)
    notes = [line.removeprefix(f"note: {p}: ") for line in r.stdout.splitlines() if line.startswith(f"note: {p}: ")]
    assert notes[:5] == [
        "columns read (eventbrite preset, found from the header): badge_id <- 'Barcode #', nationality <- 'Home Country', "
        "preferred_language <- 'Preferred Language', face_analysis_consent <- 'Consent', name <- 'First Name'",
        "no greeting_preference column: the culture's own gesture",
        "5 attendee(s); face analysis consent: yes 3, no 2, blank 0",
        "preferred languages: fr 2, ja 1, en 1, de 1",
        "greeting preferences: (blank: its culture gesture) 5"], r.stdout
    assert "2 attendee(s) with a blank nationality (greeted with the neutral greeting): B003, B004" in notes
    assert "note: face_analysis_consent takes (casefolded) yes: yes, true, on, agree, oui," in r.stdout
    problems = [line for line in r.stdout.splitlines() if line.startswith(f"{p}:")]
    assert problems == [f"{p}:6: nationality: unknown country 'Narnia' (a country name, ISO 3166 alpha-2 or alpha-3)",
                        f"{p}:6: preferred_language: 'xx!' is not a language code like en, ja or pt-BR",
                        f"{p}:6: face_analysis_consent: 'maybe' is not yes or no in a language SEAGR knows (a note lists "
                        "the words accepted)"]
    assert r.returncode == 1 and r.stdout.splitlines()[-1] == (
        f"run --check: 3 problem(s) ({p}: 1 bad row(s) skipped, 5 attendees loaded (run starts with them; --strict refuses))")


def test_each_greeting_preference_overrides_phi_for_any_nationality(tmp_path):
    from seagr.greeting.culture import Catalogue
    from seagr.greeting.decide import decide
    from seagr.greeting.preferences import PREFERENCES, preference_name
    nationalities = ["Japan", "India", "Thailand", "USA", "Iceland", ""]  # Iceland has no culture entry; blank: neutral
    rows = [f"P{i}{j},x,{nat},,{pref},yes" for i, pref in enumerate(PREFERENCES) for j, nat in enumerate(nationalities)]
    reg = Registry.load(write(tmp_path, "prefs.csv", HEADER + "\n".join(rows) + "\n"))
    cat = Catalogue.default()
    for i, (word, gesture) in enumerate(PREFERENCES.items()):
        for j in range(len(nationalities)):
            a = reg.lookup(f"P{i}{j}")
            assert a.greeting_preference == gesture and preference_name(gesture) == word
            d = decide(a, "consent", None, cat, "en")
            assert d.selection.gesture == gesture, (word, a.nationality)
            assert d.selection.gesture_name == ("still" if word == "none" else word)
            said = "no gestures" if word == "none" else word
            assert d.selection.reason.endswith(f"; attendee prefers {said}"), d.selection.reason
    none = decide(reg.lookup("P60"), "consent", None, cat, "en").selection
    assert none.gesture == P.Gesture.STILL and none.phrase  # "none": the spoken greeting, no gesture
    blank = Registry.load(write(tmp_path, "blank.csv", HEADER + "B1,x,Japan,,,yes\n")).lookup("B1")
    assert decide(blank, "consent", None, cat, "en").selection.gesture == P.Gesture.DEFAULT  # the culture's own


@pytest.mark.parametrize("preset,header", [
    ("eventbrite", "Barcode #,Home Country,Preferred Language,Greeting Preference,Face Analysis Consent"),
    ("open-event", "Ticket ID,Country,Language,Greeting Preference,Consent"),
    (None, "Badge,Land,Sprache,Gruss,Gesicht")])
def test_preferences_are_mapped_by_presets_and_columns(tmp_path, preset, header):
    from seagr.greeting.registry import parse_columns
    columns = None if preset else parse_columns("badge_id=Badge,nationality=Land,preferred_language=Sprache,"
                                                "greeting_preference=Gruss,face_analysis_consent=Gesicht")
    p = write(tmp_path, "export.csv", header + "\nB1,Japan,ja,wai,nein\nB2,India,hi,namaste,\nB3,France,fr,none,oui\n")
    reg = Registry.load(p, preset=preset, columns=columns)
    got = [(a.greeting_preference, a.preferred_language, a.face_analysis_consent) for a in reg]
    assert got == [(P.Gesture.WAI, "ja", False), (P.Gesture.NAMASTE, "hi", None), (P.Gesture.STILL, "fr", True)]


def test_run_check_counts_each_preference_and_names_bad_values(tmp_path, frames):
    import subprocess
    import sys
    from pathlib import Path
    p = write(tmp_path, "prefs.csv", HEADER + "A1,a,Japan,ja,bow,yes\nA2,b,Japan,ja,bow,no\nA3,c,India,hi,namaste,\n"
              "A4,d,Thailand,th,wai,no\nA5,e,USA,en,handshake,\nA6,f,UK,,nod,yes\nA7,g,France,fr,verbal,yes\n"
              "A8,h,Germany,de,none,\nA9,i,Spain,es,,nein\n")
    hostexe = str(Path(sys.executable).parent / "seagr-host")
    run = [hostexe, "run", "--check", "--no-voice", "--video", frames, "--log-dir", tmp_path / "logs"]
    r = subprocess.run(run + ["--attendees", p], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    notes = [line.removeprefix(f"note: {p}: ") for line in r.stdout.splitlines() if line.startswith(f"note: {p}: ")]
    assert "9 attendee(s); face analysis consent: yes 3, no 3, blank 3" in notes, notes
    assert "greeting preferences: bow 2, namaste 1, wai 1, handshake 1, nod 1, verbal 1, none 1, " \
           "(blank: its culture gesture) 1" in notes, notes
    assert "preferred languages: ja 2, hi 1, th 1, en 1, (blank: its culture language) 1, fr 1, de 1, es 1" in notes
    bad = write(tmp_path, "bad.csv", HEADER + "A1,a,Japan,ja,wave,yes\nA2,b,India,hi,,perhaps\nA3,c,India,english!,,\n")
    r = subprocess.run(run + ["--attendees", bad], capture_output=True, text=True, timeout=120)
    problems = [line for line in r.stdout.splitlines() if line.startswith(f"{bad}:")]
    assert problems == [
        f"{bad}:2: greeting_preference: unknown gesture 'wave' (one of bow, namaste, wai, handshake, nod, verbal, none; "
        "blank: the culture's own)",
        f"{bad}:3: face_analysis_consent: 'perhaps' is not yes or no in a language SEAGR knows (a note lists the words "
        "accepted)",
        f"{bad}:4: preferred_language: 'english!' is not a language code like en, ja or pt-BR"], r.stdout
    assert r.returncode == 1
