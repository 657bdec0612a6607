"""Speech with espeak-ng: a voice per language, softened tone as slower, quieter and lower; a WAV sink or the audio device."""
from __future__ import annotations

import shutil
import subprocess
import tempfile
import threading
import time
import wave
from dataclasses import dataclass
from pathlib import Path

from . import _protocol as P
from .culture import primary_language

# espeak-ng voice per primary language (the voices Debian's espeak-ng ships).
VOICES = {"en": "en-us", "ja": "ja", "hi": "hi", "de": "de", "fr": "fr-fr", "ar": "ar", "pt": "pt-br", "th": "th",
          "es": "es", "it": "it", "nl": "nl", "zh": "cmn", "ko": "ko", "ru": "ru", "tr": "tr", "sw": "sw"}

# (words per minute, amplitude 0-200, pitch 0-99) per tone: softened is slower, quieter and lower.
TONE_SETTINGS = {P.Tone.NORMAL: (170, 100, 50), P.Tone.SOFTENED: (135, 60, 35)}
SYNTH_TIMEOUT_S = 10.0


class SpeechError(RuntimeError):
    """Speech could not be produced or played; the message says why and what to do."""


@dataclass(frozen=True)
class Utterance:
    """One spoken phrase: what was said, how, and where it went."""

    text: str
    voice: str
    tone: P.Tone
    wav_path: Path | None  # the WAV written (WAV sink), None when played and discarded
    audio_s: float  # duration of the synthesised audio
    synth_ms: float  # time espeak-ng took


def voice_for(language: str | None) -> str:
    """The espeak-ng voice for a language tag (en-GB keeps its region when espeak-ng has it)."""
    if not language:
        return VOICES["en"]
    tag = language.replace("_", "-").lower()
    if tag in {"en-gb", "en-us", "pt-br", "pt", "fr-fr", "fr-be", "fr-ch", "es-419"}:
        return tag
    return VOICES.get(primary_language(tag), primary_language(tag))


def espeak_argv(text: str, voice: str, tone: P.Tone, wav_path: Path) -> list[str]:
    """The espeak-ng command line that writes text as a WAV file."""
    wpm, amplitude, pitch = TONE_SETTINGS[P.Tone(tone)]
    return ["espeak-ng", "-v", voice, "-s", str(wpm), "-a", str(amplitude), "-p", str(pitch), "-w", str(wav_path), text]


def wav_seconds(path: Path) -> float:
    """Duration of a WAV file."""
    with wave.open(str(path), "rb") as w:
        return w.getnframes() / float(w.getframerate())


class Speaker:
    """Says phrases with espeak-ng, to WAV files in a folder (wav_dir) or to the audio device (sox's play)."""

    def __init__(self, wav_dir: str | Path | None = None) -> None:
        if shutil.which("espeak-ng") is None:
            raise SpeechError("espeak-ng is not installed (apt-get install espeak-ng), or use --no-voice")
        self.wav_dir = Path(wav_dir) if wav_dir is not None else None
        if self.wav_dir is not None:
            self.wav_dir.mkdir(parents=True, exist_ok=True)
        self._count = 0
        self._lock = threading.Lock()
        self._threads: list[threading.Thread] = []

    def synthesize(self, text: str, language: str | None, tone: P.Tone, wav_path: Path) -> Utterance:
        """Write text spoken in the language's voice and the tone to wav_path."""
        if not text.strip():
            raise SpeechError("nothing to say: the phrase is empty")
        voice = voice_for(language)
        t0 = time.perf_counter()
        try:
            proc = subprocess.run(espeak_argv(text, voice, tone, wav_path), capture_output=True, text=True,
                                  timeout=SYNTH_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            raise SpeechError(f"espeak-ng took over {SYNTH_TIMEOUT_S:.0f} s") from None
        synth_ms = (time.perf_counter() - t0) * 1000.0
        if proc.returncode != 0 or not wav_path.exists() or wav_path.stat().st_size <= 44:
            raise SpeechError(f"espeak-ng failed for voice {voice!r}: {proc.stderr.strip() or 'no audio written'}")
        return Utterance(text, voice, P.Tone(tone), wav_path, wav_seconds(wav_path), synth_ms)

    def say(self, text: str, language: str | None, tone: P.Tone = P.Tone.NORMAL) -> Utterance:
        """Say text now and wait until it is written (WAV sink) or played (audio device)."""
        with self._lock:
            self._count += 1
            n = self._count
        if self.wav_dir is not None:
            return self.synthesize(text, language, tone, self.wav_dir / f"utterance-{n:04d}.wav")
        with tempfile.TemporaryDirectory(prefix="seagr-speech-") as tmp:
            utt = self.synthesize(text, language, tone, Path(tmp) / "say.wav")
            play(utt.wav_path)
            return Utterance(utt.text, utt.voice, utt.tone, None, utt.audio_s, utt.synth_ms)

    def say_async(self, text: str, language: str | None, tone: P.Tone, done: object = None) -> threading.Thread:
        """Say text on a thread; done(utterance or SpeechError) is called when it finishes."""
        def work() -> None:
            """Say it and report the outcome."""
            try:
                result: Utterance | SpeechError = self.say(text, language, tone)
            except SpeechError as exc:
                result = exc
            if callable(done):
                done(result)
        t = threading.Thread(target=work, name="seagr-speech", daemon=True)
        t.start()
        self._threads.append(t)
        return t

    def wait(self, timeout_s: float = 10.0) -> None:
        """Wait for speech started with say_async to finish."""
        deadline = time.monotonic() + timeout_s
        for t in self._threads:
            t.join(max(0.0, deadline - time.monotonic()))
        self._threads = [t for t in self._threads if t.is_alive()]


def play(wav_path: Path) -> None:
    """Play a WAV on the default audio device with sox's play; SpeechError with the reason when there is none."""
    player = shutil.which("play")
    if player is None:
        raise SpeechError("cannot play audio: sox's play is not installed (apt-get install sox); "
                          "use --wav DIR to write WAV files, or --no-voice")
    proc = subprocess.run([player, "-q", str(wav_path)], capture_output=True, text=True, timeout=60)
    if proc.returncode != 0:
        reason = proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else f"play exited {proc.returncode}"
        raise SpeechError(f"no audio device ({reason}); use --wav DIR to write WAV files, or --no-voice")
