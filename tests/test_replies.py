"""The second turn's mapping (greeting/replies.py over protocol/cultures.toml): spoken and gesture replies to cultures, the shared rule, user catalogue errors."""
from __future__ import annotations

import pytest

import seagr._protocol as P
from seagr.greeting import replies as R
from seagr.greeting.culture import CatalogueError, load_catalogue

CAT = load_catalogue()


@pytest.mark.parametrize("text, language, culture, phrase_id", [
    ("こんにちは。", "ja", "japan", "ja/konnichiwa"),
    ("コンニチハ", "ja", "japan", "ja/konnichiwa"),  # katakana folds to hiragana
    ("こんにちわ", "th", "japan", "ja/konnichiwa"),  # another language, but written in the phrase's script
    ("Konnichiwa!", "en", "japan", "ja/konnichiwa"),
    ("おはようございます", "ja", "japan", "ja/ohayou"),
    ("Guten Tag.", "en", "germany", "de/guten_tag"),  # a Latin transcript under another Latin-script language
    ("Hallo!", "de", "germany", "de/hallo"),
    ("ＢＯＮＪＯＵＲ", "fr", "france", "fr/bonjour"),  # full width and case
    ("Salut", "fr", "france", "fr/salut"),
    ("Olá!", "pt", "brazil", "pt/ola"),
    ("Ola", "pt", "brazil", "pt/ola"),  # accents do not matter
    ("Bon dia.", "pt", "brazil", "pt/bom_dia"),  # one letter off: similarity 0.86
    ("नमस्ते।", "hi", "india", "hi/namaste"),
    ("Namaste", "en", "india", "hi/namaste"),
    ("สวัสดีครับ", "th", "thailand", "th/sawasdee"),
    ("السلام عليكم", "ar", "uae", "ar/salam"),
    ("مرحبا", "ar", "uae", "ar/marhaba"),
])
def test_each_catalogue_greeting_chooses_its_culture(text, language, culture, phrase_id):
    m = R.match_speech(CAT, text, language, 0.9, 0.5)
    assert (m.kind, m.culture.key, m.phrase_id, m.language) == ("speech", culture, phrase_id, phrase_id.split("/")[0]), m
    assert m.rule == f"{culture}'s reply" and 0.7 < m.confidence <= 0.9


@pytest.mark.parametrize("text, language", [
    ("Hello, and welcome", "en"), ("Bonjour et bienvenue", "fr"), ("Hallo und willkommen", "de"),  # the robot's own
    ("Where is the toilet, please?", "en"), ("Das Wetter ist schlecht", "de"), ("...", "en"), ("", None),
    ("ありがとう", "ja"),
    ("ค�มดีคือหา", "th"),
])
def test_other_speech_chooses_no_culture(text, language):
    m = R.match_speech(CAT, text, language, 0.95, 0.5)
    assert m.culture is None and m.kind == "none" and m.phrase_id is None, m


def test_language_must_agree_or_the_script_must_be_the_phrases():
    # "namaste" in Devanagari decoded as Japanese cannot be: the transcript would be in kana
    assert R.match_speech(CAT, "नमस्ते", "hi", 0.9, 0.5).culture.key == "india"
    assert R.match_speech(CAT, "namaste", "hi", 0.9, 0.5).culture.key == "india"  # the language agrees
    # a kana transcript is never compared with Latin or Thai spellings
    m = R.match_speech(CAT, "さわでぃー", "ja", 0.9, 0.5)
    assert m.culture is None and "th/sawasdee" not in m.rule, m


def test_below_the_threshold_is_unsure_and_chooses_no_culture():
    m = R.match_speech(CAT, "こんにちは", "ja", 0.55, 0.6)
    assert (m.kind, m.culture, m.phrase_id) == ("speech", None, "ja/konnichiwa")
    assert m.rule == "ja/konnichiwa below the threshold 0.60 (0.55)"
    sel = R.answer(CAT, m, "de")
    assert (sel.culture.id, sel.gesture, sel.phrase, sel.language) == (0, P.Gesture.VERBAL, "Schön, dass Sie da sind", "de")


def test_a_matched_reply_is_answered_with_the_cultures_gesture_and_phrase_in_the_replys_language():
    sel = R.answer(CAT, R.match_speech(CAT, "こんにちは", "ja", 0.9, 0.5), "en")
    assert (sel.culture.key, sel.gesture, sel.gesture_name, sel.phrase, sel.language) == \
        ("japan", P.Gesture.DEFAULT, "bow", "こんにちは", "ja")
    sel = R.answer(CAT, R.match_speech(CAT, "konnichiwa", "en", 0.9, 0.5), "en")
    assert (sel.phrase, sel.language) == ("こんにちは", "ja")  # the reply's language is the phrase's, not Whisper's
    sel = R.answer(CAT, R.match_speech(CAT, "guten tag", "de", 0.9, 0.5), "fr")
    assert (sel.culture.key, sel.gesture_name, sel.phrase) == ("germany", "handshake", "Guten Tag")


def test_english_is_shared_without_a_default_so_the_neutral_gesture_answers_in_english():
    m = R.match_speech(CAT, "Hello!", "en", 0.9, 0.5)
    assert (m.culture.key, m.phrase_id, m.language) == ("neutral", "en/hello", "en")
    assert m.rule == "en is shared (usa, nigeria), no default in the catalogue: neutral"
    sel = R.answer(CAT, m, "de")  # the venue speaks German: the reply was English
    assert (sel.culture.key, sel.gesture, sel.gesture_name, sel.phrase, sel.language) == \
        ("neutral", P.Gesture.DEFAULT, "nod", "Lovely to see you", "en")


def test_a_venue_default_for_a_shared_language_or_gesture_answers_with_that_culture(tmp_path):
    f = tmp_path / "venue.toml"
    f.write_text('[reply_defaults]\nen = "usa"\nhandshake = "germany"\n', encoding="utf-8")
    cat = load_catalogue([f])
    m = R.match_speech(cat, "good morning", "en", 0.9, 0.5)
    assert (m.culture.key, m.rule) == ("usa", "en is shared (usa, nigeria): the catalogue's default usa")
    assert R.answer(cat, m, "en").gesture_name == "handshake"
    g = R.match_gesture(cat, "handshake", 0.8, 0.5)
    assert (g.kind, g.culture.key, g.phrase_id) == ("gesture", "germany", "handshake")
    assert R.match_gesture(CAT, "handshake", 0.8, 0.5).culture.key == "neutral"  # the default catalogue names none


@pytest.mark.parametrize("gesture, culture", [("bow", "japan"), ("namaste", "india"), ("wai", "thailand")])
def test_gesture_replies_of_one_culture(gesture, culture):
    m = R.match_gesture(CAT, gesture, 0.8, 0.5)
    assert (m.kind, m.culture.key, m.phrase_id, m.language, m.rule) == ("gesture", culture, gesture, None, f"{culture}'s reply")
    sel = R.answer(CAT, m, "en")
    assert sel.gesture_name == CAT.find_culture(culture).gesture and sel.phrase == CAT.find_culture(culture).phrase


def test_a_wave_or_an_unsure_gesture_gets_the_warm_neutral_second_phrase():
    wave = R.match_gesture(CAT, "wave", 0.9, 0.5)
    assert wave.culture is None and wave.rule == "wave is no culture's reply"
    unsure = R.match_gesture(CAT, "bow", 0.3, 0.5)
    assert unsure.culture is None and unsure.rule == "bow below the threshold 0.50 (0.30)"
    for m in (wave, unsure):
        sel = R.answer(CAT, m, "ja")
        assert (sel.culture.id, sel.gesture, sel.phrase, sel.language) == (0, P.Gesture.VERBAL, "お会いできてうれしいです", "ja")
    assert R.answer(CAT, wave, "sv").phrase == "Lovely to see you"  # a venue language without one: English


def test_reply_languages_and_prompt_come_from_the_catalogue(tmp_path):
    assert R.reply_languages(CAT) == ["ar", "de", "en", "fr", "hi", "ja", "pt", "th"]
    prompt = R.reply_prompt(CAT)
    for spelling in ("こんにちは", "guten tag", "bonjour", "olá", "नमस्ते", "สวัสดี", "السلام عليكم", "hello"):
        assert spelling in prompt
    assert prompt.count("hello") == 1  # shared phrases once
    f = tmp_path / "c.toml"
    f.write_text('[[culture]]\nkey = "brazil"\nreplies = { "pt/ola" = [], "es/hola" = ["hola"] }\n', encoding="utf-8")
    cat = load_catalogue([f])
    assert "es" in R.reply_languages(cat) and "hola" in R.reply_prompt(cat) and "olá" not in R.reply_prompt(cat)
    assert R.match_speech(cat, "Hola", "es", 0.9, 0.5).culture.key == "brazil"


def test_normalise_folds_width_case_accents_and_punctuation_but_keeps_other_scripts_marks():
    assert R.normalise("Ｏｌá, Bom-Dia!") == "olabomdia"
    assert R.normalise("ガイド") == "がいど"  # voicing marks stay (NFKD splits them off kana)
    assert R.normalise("नमस्ते।") == "नमस्ते"  # the vowel signs and virama stay
    assert R.normalise("สวัสดี ครับ") == "สวัสดีครับ"
    assert R.similarity("bondia", "bomdia") == pytest.approx(10 / 12)


@pytest.mark.parametrize("body, expected", [
    ('[[culture]]\nkey = "japan"\nreplies = ["konnichiwa"]\n',
     ':1: culture[0]: replies: must map phrase ids like "ja/konnichiwa" to lists of spellings'),
    ('[[culture]]\nkey = "japan"\nreplies = { "Konnichiwa" = ["x"] }\n',
     ":1: culture[0]: replies: 'Konnichiwa' is not a phrase id like \"ja/konnichiwa\" (language/name, lower case)"),
    ('\n[[culture]]\nkey = "japan"\nreplies = { "ja/x" = "konnichiwa" }\n',
     ":2: culture[0]: replies.ja/x: must be a list of spellings (strings)"),
    ('[[culture]]\nkey = "japan"\nreplies = { "ja/x" = ["!!!"] }\n', ":1: culture[0]: replies.ja/x: '!!!': no letters to match"),
    ('[[culture]]\nkey = "japan"\nreplies = { "ja/x" = ["a\\u0000b"] }\n',
     ":1: culture[0]: replies.ja/x: 'a\\x00b': control character '\\x00' at position 2"),
    ('[[culture]]\nkey = "japan"\nreply_gestures = ["curtsy"]\n',
     ":1: culture[0]: reply_gestures: must be a list of bow, namaste, wai, handshake, wave"),
    ('[[culture]]\nkey = "japan"\n\n[reply_defaults]\nen = "japan"\n',
     ":4: reply_defaults.en: 'japan' is not a culture whose replies list en (nigeria, usa)"),
    ('[reply_defaults]\nsv = "usa"\n',
     ":1: reply_defaults.sv: no culture lists replies in 'sv' (a reply language like en, or one of bow, namaste, wai, "
     "handshake, wave)"),
    ('[second_phrase]\nde = ""\n', ":2: second_phrase.de: must be a non-empty string"),
    ('[second_phrase]\nenglish = "Hi"\n', ":2: second_phrase: 'english' is not a language code like en, ja or pt-BR"),
])
def test_bad_reply_data_in_a_user_catalogue_is_file_line_field_problem(tmp_path, body, expected):
    f = tmp_path / "venue.toml"
    f.write_text(body, encoding="utf-8")
    with pytest.raises(CatalogueError) as exc:
        load_catalogue([f])
    assert str(exc.value) == f"{f}{expected}"


def test_a_user_catalogue_sets_second_phrases_and_merges_replies(tmp_path):
    f = tmp_path / "venue.toml"
    f.write_text('[second_phrase]\nen = "Good to see you"\n\n[[culture]]\nkey = "germany"\n'
                 'replies = { "de/hallo" = [], "de/gruss_gott" = ["grüß gott"] }\nreply_gestures = []\n', encoding="utf-8")
    cat = load_catalogue([f])
    germany = cat.find_culture("germany")
    assert "de/hallo" not in germany.replies and "de/guten_tag" in germany.replies and germany.reply_gestures == ()
    assert R.match_speech(cat, "Grüss Gott", "de", 0.9, 0.5).culture.key == "germany"  # ß -> ss by case folding
    assert R.match_speech(cat, "Hallo", "de", 0.9, 0.5).phrase_id == "en/hello"  # now only English's is near (0.80)
    assert R.match_gesture(cat, "handshake", 0.9, 0.5).rule == "handshake is shared (usa, brazil), no default in the catalogue: neutral"
    assert R.answer(cat, R.match_gesture(cat, "wave", 0.9, 0.5), "en").phrase == "Good to see you"
