"""Speech with the real espeak-ng: a voice per language, softened = slower/quieter/lower, WAV sink, no audio device."""
from __future__ import annotations

import array
import shutil
import wave

import pytest

from seagr import _protocol as P
from seagr.speech import Speaker, SpeechError, voice_for

pytestmark = pytest.mark.skipif(shutil.which("espeak-ng") is None, reason="espeak-ng is not installed (make setup)")


def rms(path):
    """Root-mean-square level of a 16-bit mono WAV."""
    with wave.open(str(path), "rb") as w:
        samples = array.array("h", w.readframes(w.getnframes()))
    return (sum(s * s for s in samples) / len(samples)) ** 0.5


def test_voice_per_language():
    assert [voice_for(x) for x in ("ja", "hi", "de", "fr", "ar", "pt-BR", "th", "en", None, "en-GB")] == \
        ["ja", "hi", "de", "fr-fr", "ar", "pt-br", "th", "en-us", "en-us", "en-gb"]


def test_every_catalogue_phrase_speaks_in_its_voice(tmp_path):
    speaker = Speaker(tmp_path)
    for c in P.CULTURES:
        u = speaker.say(c["phrase"], c["language"])
        assert u.wav_path.exists() and u.audio_s > 0.2, c["key"]


def test_softened_is_slower_and_quieter(tmp_path):
    speaker = Speaker(tmp_path)
    normal = speaker.say("Hello, and welcome", "en", P.Tone.NORMAL)
    soft = speaker.say("Hello, and welcome", "en", P.Tone.SOFTENED)
    assert soft.audio_s > normal.audio_s * 1.15
    assert rms(soft.wav_path) < rms(normal.wav_path) * 0.8


def test_japanese_in_kana_is_spoken_not_spelled(tmp_path):
    u = Speaker(tmp_path).say("こんにちは", "ja")
    assert 0.4 < u.audio_s < 2.5


def test_no_audio_device_is_a_clear_error_not_a_crash(tmp_path, monkeypatch):
    monkeypatch.setenv("AUDIODEV", "/nonexistent-audio-device")
    monkeypatch.setenv("AUDIODRIVER", "alsa")
    with pytest.raises(SpeechError, match="no audio device|cannot play"):
        Speaker().say("Hello", "en")
    with pytest.raises(SpeechError, match="nothing to say"):
        Speaker(tmp_path).say("  ", "en")


def test_say_async_reports_done(tmp_path):
    got = []
    speaker = Speaker(tmp_path)
    speaker.say_async("Namaste", "hi", P.Tone.NORMAL, got.append)
    speaker.wait(10)
    assert len(got) == 1 and got[0].wav_path.exists()


def test_text_is_never_read_as_an_option(tmp_path):
    from seagr.speech import espeak_argv
    target = tmp_path / "overwritten.wav"
    argv = espeak_argv("en-us", P.Tone.NORMAL, tmp_path / "x.wav")
    assert argv[-1] == "--stdin" and all("overwritten" not in a for a in argv)
    u = Speaker(tmp_path).say(f"-w{target}", "en")
    assert not target.exists() and u.audio_s > 0.5, "the phrase is spoken, not obeyed"
    u = Speaker(tmp_path).say("-Willkommen", "de")
    assert u.audio_s > 0.4, "a phrase starting with a dash is said"


def test_a_nul_phrase_is_refused_and_the_speech_thread_goes_on(tmp_path, monkeypatch):
    speaker = Speaker(tmp_path)
    with pytest.raises(SpeechError, match=r"control character '\\x00'"):
        speaker.say("Bon\x00jour", "fr")
    got = []

    def failing_callback(result):
        got.append(result)
        raise RuntimeError("the caller's callback broke")

    speaker.say_async("Bon\x00jour", "fr", P.Tone.NORMAL, failing_callback)
    speaker.wait(10)
    monkeypatch.setattr("seagr.speech.subprocess.run", lambda *a, **k: (_ for _ in ()).throw(ValueError("boom")))
    speaker.say_async("Hello", "en", P.Tone.NORMAL, got.append)  # an unexpected error inside synthesis
    speaker.wait(10)
    monkeypatch.undo()
    speaker.say_async("Hello", "en", P.Tone.NORMAL, got.append)
    speaker.wait(10)
    assert isinstance(got[0], SpeechError) and "control character" in str(got[0])
    assert isinstance(got[1], SpeechError) and "ValueError: boom" in str(got[1])
    assert got[2].wav_path.exists(), "speech still works after both failures"


def test_say_takes_what_its_messages_suggest(capsys, tmp_path, monkeypatch):
    """Speech errors say "--wav DIR ... or --no-voice": say takes both (a folder gets say.wav) and each works."""
    import re

    from seagr.cli import main
    from seagr.speech import audio_problem, play
    monkeypatch.setattr("seagr.speech.player", lambda: None)  # no audio player: the message every command gives
    with pytest.raises(SpeechError) as err:
        play(tmp_path / "x.wav")
    suggested = set(re.findall(r"--wav DIR|--no-voice", str(err.value)))
    assert suggested == {"--wav DIR", "--no-voice"} and set(re.findall(r"--wav DIR|--no-voice", audio_problem())) == suggested
    folder = tmp_path / "speech"
    folder.mkdir()
    assert main(["say", "--culture", "japan", "--wav", str(folder)]) == 0
    assert wave.open(str(folder / "say.wav")).getnframes() > 0
    assert main(["say", "Hello", "--wav", str(tmp_path / "new") + "/"]) == 0 and (tmp_path / "new" / "say.wav").is_file()
    assert main(["say", "--culture", "japan", "--no-voice"]) == 0
    assert capsys.readouterr().out.splitlines()[-1] == "say: 'こんにちは' in voice ja, normal: not spoken (--no-voice)"
    assert main(["say", "Hello", "--wav", str(tmp_path / "file.wav")]) == 0 and (tmp_path / "file.wav").is_file()
