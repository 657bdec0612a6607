"""Speech with espeak-ng (text on stdin, never on the command line): a voice per language, softened tone as slower, quieter and lower; a WAV sink or the audio device (aplay, else sox's play)."""
from __future__ import annotations

import glob
import os
import queue
import shutil
import subprocess
import tempfile
import threading
import time
import wave
from dataclasses import dataclass
from pathlib import Path

from . import _protocol as P
from .greeting.culture import primary_language, text_problem

# espeak-ng voice per primary language (the voices Debian's espeak-ng ships).
VOICES = {"en": "en-us", "ja": "ja", "hi": "hi", "de": "de", "fr": "fr-fr", "ar": "ar", "pt": "pt-br", "th": "th",
          "es": "es", "it": "it", "nl": "nl", "zh": "cmn", "ko": "ko", "ru": "ru", "tr": "tr", "sw": "sw"}

# (words per minute, amplitude 0-200, pitch 0-99) per tone: softened is slower, quieter and lower.
TONE_SETTINGS = {P.Tone.NORMAL: (170, 100, 50), P.Tone.SOFTENED: (135, 60, 35)}
SYNTH_TIMEOUT_S = 10.0
SPEECH_QUEUE = 4  # phrases waiting for the speech worker at most (a greeting is said as its gesture starts, or not at all)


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


def espeak_argv(voice: str, tone: P.Tone, wav_path: Path) -> list[str]:
    """The espeak-ng command line that writes the text it reads on stdin as a WAV file (no text on the command line)."""
    wpm, amplitude, pitch = TONE_SETTINGS[P.Tone(tone)]
    return ["espeak-ng", "-v", voice, "-s", str(wpm), "-a", str(amplitude), "-p", str(pitch), "-w", str(wav_path),
            "--stdin"]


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
        self._queue: queue.Queue[tuple | None] = queue.Queue(maxsize=SPEECH_QUEUE)
        self._worker: threading.Thread | None = None
        self._waiting = 0  # phrases handed in and not yet reported

    def synthesize(self, text: str, language: str | None, tone: P.Tone, wav_path: Path) -> Utterance:
        """Write text spoken in the language's voice and the tone to wav_path."""
        if not text.strip():
            raise SpeechError("nothing to say: the phrase is empty")
        bad = text_problem(text)
        if bad:
            raise SpeechError(f"cannot say a phrase with a {bad}")
        voice = voice_for(language)
        t0 = time.perf_counter()
        try:
            proc = subprocess.run(espeak_argv(voice, tone, wav_path), input=text, capture_output=True, text=True,
                                  encoding="utf-8", errors="replace", timeout=SYNTH_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            raise SpeechError(f"espeak-ng took over {SYNTH_TIMEOUT_S:.0f} s") from None
        except OSError as exc:
            raise SpeechError(f"cannot run espeak-ng: {exc.strerror}") from None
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

    def say_async(self, text: str, language: str | None, tone: P.Tone, done: object = None) -> None:
        """Say text on the speech worker ("seagr-speech", one thread, started on first use); done(utterance or the
        exception) is called on that thread when it finishes, whatever happened. More than SPEECH_QUEUE phrases
        waiting: this one is dropped and done() says so at once (greeting never waits for speech)."""
        with self._lock:
            if self._worker is None:
                self._worker = threading.Thread(target=self._work, name="seagr-speech", daemon=True)
                self._worker.start()
            try:
                self._queue.put_nowait((text, language, tone, done))
            except queue.Full:
                self._report(done, SpeechError(f"speech is {SPEECH_QUEUE} phrases behind: {text!r} not said"))
                return
            self._waiting += 1

    def _work(self) -> None:
        """The speech worker: say each phrase in turn and report it; no error ends the thread unreported."""
        while True:
            item = self._queue.get()
            if item is None:
                return
            text, language, tone, done = item
            try:
                result: Utterance | Exception = self.say(text, language, tone)
            except SpeechError as exc:
                result = exc
            except Exception as exc:  # an unexpected failure is reported like any other, never a dead thread
                result = SpeechError(f"speech failed: {type(exc).__name__}: {exc}")
            self._report(done, result)
            with self._lock:
                self._waiting -= 1

    @staticmethod
    def _report(done: object, result: object) -> None:
        """Call the caller's callback; its own failure must not kill later speech."""
        if callable(done):
            try:
                done(result)
            except Exception:  # noqa: BLE001 - the callback's failure is the caller's to report
                pass

    def busy(self) -> bool:
        """Whether a phrase is being said or waits to be."""
        with self._lock:
            return self._waiting > 0

    def wait(self, timeout_s: float = 10.0) -> None:
        """Wait for the phrases handed to say_async to be said (at most timeout_s)."""
        deadline = time.monotonic() + timeout_s
        while self.busy() and time.monotonic() < deadline:
            time.sleep(0.01)

    def close(self, timeout_s: float | None = None) -> None:
        """End the worker after the phrase it is saying (waiting at most timeout_s, default a synthesis' limit); the
        phrases still waiting are not said, and each one's done() says so."""
        with self._lock:
            worker, self._worker = self._worker, None
        if worker is None:
            return
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                break
            if item is not None:
                self._report(item[3], SpeechError(f"the session ended before {item[0]!r} was said"))
                with self._lock:
                    self._waiting -= 1
        self._queue.put(None)
        worker.join(SYNTH_TIMEOUT_S if timeout_s is None else timeout_s)


def player() -> list[str] | None:
    """The command that plays a WAV on the default audio device: ALSA's aplay, else sox's play; None when neither is installed."""
    if shutil.which("aplay"):
        return ["aplay", "-q"]
    if shutil.which("play"):
        return ["play", "-q"]
    return None


def audio_problem() -> str | None:
    """Why speech would not be heard on this machine (no player, no audio device), None when it can be."""
    if player() is None:
        return ("no audio player: install alsa-utils (tools/setup.sh does) for aplay, or give --wav DIR to write "
                "WAV files, or --no-voice")
    runtime = os.environ.get("XDG_RUNTIME_DIR", "")
    servers = [os.environ.get("PULSE_SERVER")] + ([f"{runtime}/pulse/native", f"{runtime}/pipewire-0"] if runtime else [])
    if glob.glob("/dev/snd/pcmC*D*p") or any(s and os.path.exists(s.removeprefix("unix:")) for s in servers):
        return None
    return ("no audio device: no ALSA playback device in /dev/snd and no PulseAudio/PipeWire server; "
            "plug in speakers, or give --wav DIR to write WAV files, or --no-voice")


def play(wav_path: Path) -> None:
    """Play a WAV on the default audio device; SpeechError with the reason when there is none."""
    cmd = player()
    if cmd is None:
        raise SpeechError("cannot play audio: no audio player (apt-get install alsa-utils, or run tools/setup.sh); "
                          "use --wav DIR to write WAV files, or --no-voice")
    try:
        proc = subprocess.run([*cmd, str(wav_path)], capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise SpeechError(f"cannot play audio ({exc}); use --wav DIR to write WAV files, or --no-voice") from None
    if proc.returncode != 0:
        reason = proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else f"{cmd[0]} exited {proc.returncode}"
        raise SpeechError(f"no audio device ({reason}); use --wav DIR to write WAV files, or --no-voice")
