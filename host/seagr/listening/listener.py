"""The session's ears: one audio input (a microphone, or WAV files replayed as if spoken), the VAD and the recogniser on the listener's own thread; listen() opens a window and answers once with what was heard."""
from __future__ import annotations

import itertools
import logging
import queue
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from ..errors import CliError
from ..records import kinds as R
from .audio import (FRAME, FRAME_S, REOPEN_BACKOFF_S, SAMPLE_RATE, AudioProblem, Level, MicStream, Ring, portaudio,
                    wav_files)
from .recogniser import ModelMissing
from .vad import MAX_UTTERANCE_S, Vad

__all__ = ["Listener", "SAMPLE_RATE", "RING_S", "LEVEL_NOTE_S"]

log = logging.getLogger(__name__)

RING_S = 20.0  # the microphone's last seconds held for a window that looks back to not_before_s (about 1.3 MB)
LEVEL_NOTE_S = 60.0  # "silent" or "clipping" is said at most this often
IDLE_POLL_S = 0.1
SILENCE = np.zeros(FRAME, dtype=np.float32)


def _backoff_text() -> str:
    return f"{REOPEN_BACKOFF_S[0]:g}-{REOPEN_BACKOFF_S[-1]:g} s"


class Listener:
    """The session's ears: one audio input (microphone or replayed files), a VAD, the recogniser, on its own thread.

    mic: "off", "default" or a PortAudio device index as text; audio: a WAV file or a folder of them, replayed instead
    of the microphone (each window gets the next file in name order, round and round; a file every window), paced as
    if spoken from the window's start. recogniser: a factory called on the listener's thread at start. notify: gets
    R.Microphone records (from the listener's thread). open_stream: the microphone's stream maker (MicStream's; tests).
    """

    def __init__(self, mic: str, audio: Path | None, recogniser: Callable, notify: Callable[[R.Record], None],
                 *, open_stream: Callable | None = None, ring_s: float = RING_S) -> None:
        self._files = wav_files(audio) if audio is not None else []  # AudioProblem: `file: problem`
        self._audio = audio
        self._mic: MicStream | None = None
        if audio is None and mic != "off":
            try:
                self._mic = MicStream(mic, Ring(ring_s), open_stream)
            except ValueError as exc:  # not off, default or an index
                raise AudioProblem(str(exc)) from None
        self._factory = recogniser
        self._notify = notify
        self._recogniser = None
        self._vad: Vad | None = None
        self._state = "off" if audio is None and mic == "off" else "starting"
        self._requests: queue.Queue = queue.Queue()
        self._closed = threading.Event()
        self._lock = threading.Lock()
        self._finished = False  # the thread has ended (or never will start): listen() answers itself
        self._thread = threading.Thread(target=self._run, name="listener", daemon=True)
        self._next_file = 0
        self._noted: dict[str, float] = {}
        self._reopen_at = 0.0
        self._tries = 0
        self.last_level: Level | None = None  # the last window's level (listen --mic prints the room's noise)

    @property
    def state(self) -> str:
        """"listening", "off", "starting", "lost: ..." or "failed: ..." (doctor and the console)."""
        return self._state

    @property
    def device(self) -> str:
        """What is listened to, in words."""
        if self._mic is not None:
            return f"microphone {self._mic.name}"
        return str(self._audio) if self._audio is not None else "off"

    def start(self) -> None:
        """Start the listener's thread (it makes the recogniser and opens the input)."""
        self._thread.start()

    def close(self) -> None:
        """Stop the thread (a window going on answers "off") and close the input."""
        self._closed.set()
        self._requests.put(None)
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)
        elif self._thread.ident is None:  # never started
            with self._lock:
                self._finished = True

    def listen(self, window_s: float, not_before_s: float,
               done: Callable[[object | None, str, float | None], None]) -> None:
        """Open a window now for window_s: done(heard, why, end_s) once, from the listener's thread (see CONTRACT);
        after close() there is no such thread: answered "off" at once."""
        with self._lock:
            if not self._finished:
                self._requests.put((window_s, not_before_s, done, time.monotonic()))
                return
        self._answer(done, None, "off", None)

    # the listener's thread

    def _say(self, state: str, reason: str = "") -> None:
        """A record of the input's state to the session."""
        try:
            self._notify(R.Microphone(state=state, device=self.device, reason=reason))
        except Exception:  # noqa: BLE001 - the session's own fault must not stop the ears
            log.exception("listener: notify failed")

    def _run(self) -> None:
        try:
            if self._state != "off":
                self._start_input()
            else:
                self._say("off", "--mic off and no --audio: spoken replies are not listened for")
            while not self._closed.is_set():
                self._watch_mic()
                wait = IDLE_POLL_S if self._mic is None or self._mic.alive() else \
                    max(0.0, min(IDLE_POLL_S, self._reopen_at - time.monotonic()))
                try:
                    request = self._requests.get(timeout=wait)
                except queue.Empty:
                    continue
                if request is None:
                    break
                self._serve(*request)
        finally:
            if self._mic is not None:
                self._mic.close()
            self._state = "off"
            with self._lock:
                self._finished = True
            while True:  # windows asked for while closing: answered, once each
                try:
                    request = self._requests.get_nowait()
                except queue.Empty:
                    break
                if request is not None:
                    self._answer(request[2], None, "off", None)

    def _start_input(self) -> None:
        """The recogniser and the VAD (slow: the model loads), then the input."""
        try:
            self._recogniser = self._factory()
            self._vad = Vad()
        except ModelMissing as exc:  # its message names the packages and says the greeting goes on
            self._state = f"failed: model missing: {exc}"
            self._say("failed", f"model missing: {exc}")
            return
        except CliError as exc:  # the catalogue's languages unknown to Whisper, a VAD whose package is missing
            self._state = f"failed: {exc}"
            self._say("failed", f"{exc}; greeting goes on (first turn only)")
            return
        except Exception as exc:  # noqa: BLE001 - a model that will not load: said, the greeting goes on
            log.warning("listener: the recogniser failed to load: %s", exc)
            self._state = f"failed: {exc}"
            self._say("failed", f"the recogniser failed to load: {exc}; greeting goes on (first turn only)")
            return
        if self._mic is None:
            self._state = "listening"
            notes = [c for f in self._files if (c := f.conversion())]
            self._say("open", f"replaying {len(self._files)} WAV file(s), one a window" +
                      "".join(f"; {n}" for n in notes))
            return
        try:
            portaudio()
        except AudioProblem as exc:
            self._state = f"failed: {exc}"
            self._say("failed", f"{exc}; greeting goes on (first turn only)")
            self._mic = None
            return
        try:
            self._mic.open()
        except AudioProblem as exc:
            self._state = f"lost: {exc}"
            self._reopen_at = time.monotonic() + REOPEN_BACKOFF_S[0]
            self._say("lost", f"no microphone at start: {exc}; trying again every {_backoff_text()}; greeting goes on "
                              "(first turn only)")
            return
        self._state = "listening"
        self._say("open")

    def _watch_mic(self) -> None:
        """A microphone that stopped is closed and said lost; a lost one is reopened with backoff."""
        mic = self._mic
        if mic is None or self._state.startswith("failed"):
            return
        if self._state == "listening":
            if not mic.alive():
                self._lose("no audio for 1 s (unplugged?)")
            return
        if time.monotonic() < self._reopen_at:
            return
        self._tries += 1
        try:
            mic.open(refresh=True)
        except AudioProblem as exc:
            self._reopen_at = time.monotonic() + REOPEN_BACKOFF_S[min(self._tries, len(REOPEN_BACKOFF_S) - 1)]
            self._state = f"lost: {exc}"
            return
        self._state = "listening"
        self._say("reopened", f"after {self._tries} tr{'y' if self._tries == 1 else 'ies'}")
        self._tries = 0

    def _lose(self, why: str) -> None:
        """The microphone went away: closed, said once, reopened from now on."""
        self._mic.close()
        self._mic.ring.clear()
        self._state = f"lost: {why}"
        self._tries = 0
        self._reopen_at = time.monotonic() + REOPEN_BACKOFF_S[0]
        self._say("lost", f"{why}; reopening every {_backoff_text()}; greeting goes on without it (first turn only)")

    def _answer(self, done, heard, why: str, end_s: float | None) -> None:
        try:
            done(heard, why, end_s)
        except Exception:  # noqa: BLE001 - the session's callback failing must not stop the ears
            log.exception("listener: done() failed")

    def _unavailable(self) -> str | None:
        """Why no window can be listened to now, or None."""
        if self._state == "off":
            return "off"
        if self._state.startswith("failed: model missing: "):
            return self._state.removeprefix("failed: ")
        if self._state.startswith(("failed", "lost")):
            return f"no microphone: {self._state}"
        return None

    def _serve(self, window_s: float, not_before_s: float, done, asked_s: float) -> None:
        """One window: the first utterance recognised with words in it, else silence."""
        if (why := self._unavailable()) is not None:
            self._answer(done, None, why, None)
            return
        end_s = max(asked_s, not_before_s) + window_s
        try:
            heard, why, at = self._window(self._frames(not_before_s, window_s), not_before_s, end_s)
        except AudioProblem as exc:  # a replayed file that went away or broke off
            self._say("lost", str(exc))
            heard, why, at = None, f"no microphone: {exc}", None
        except Exception as exc:  # noqa: BLE001 - whatever else broke this window: answered, and the ears go on
            log.warning("listener: the window failed: %s", exc)
            heard, why, at = None, f"failed: {exc}", None
        self._answer(done, heard, why, at)

    def _frames(self, not_before_s: float, window_s: float) -> Iterator[tuple[float, np.ndarray]]:
        """(time at its end, frame) for this window: the microphone's, or the next file's paced as if spoken."""
        if self._mic is not None:
            return self._mic_frames()
        wav = self._files[self._next_file % len(self._files)]
        self._next_file += 1
        return self._replay(wav.frames(max_s=window_s + MAX_UTTERANCE_S + 1.0), not_before_s)

    def _mic_frames(self) -> Iterator[tuple[float, np.ndarray]]:
        while not self._closed.is_set():
            item = self._mic.ring.take(IDLE_POLL_S)
            if item is not None:
                yield item
            elif not self._mic.alive():
                self._lose("no audio for 1 s (unplugged?)")
                return

    def _replay(self, frames: Iterator[np.ndarray], not_before_s: float) -> Iterator[tuple[float, np.ndarray]]:
        """A file's frames, from when the window may hear (not before not_before_s), paced at 16 kHz; then silence."""
        t0 = max(time.monotonic(), not_before_s)
        for k, frame in enumerate(itertools.chain(frames, itertools.repeat(SILENCE)), start=1):
            t_end = t0 + k * FRAME_S
            wait = t_end - time.monotonic()
            if wait > 0 and self._closed.wait(wait):
                return
            yield t_end, frame

    def _window(self, frames, not_before_s: float, end_s: float) -> tuple[object | None, str, float | None]:
        vad = self._vad
        vad.reset()
        level = Level()
        utterances = 0
        for t_end, frame in frames:
            if self._closed.is_set():
                return None, "off", None
            if t_end - FRAME_S < not_before_s:  # the robot's own phrase, or before it: never heard
                continue
            if t_end > end_s and not vad.in_speech:
                break
            level.add(frame)
            for u in vad.feed(frame, t_end):
                utterances += 1
                heard = self._recognise(u.samples)
                if heard is not None and heard.text.strip():
                    self._level(level)
                    return heard, "heard", u.end_s
        else:
            return None, "off" if self._closed.is_set() else f"no microphone: {self._state}", None
        self._level(level)
        if utterances:
            return None, f"not understood ({utterances} utterance{'s' if utterances > 1 else ''} without words)", None
        return None, "silence", None

    def _recognise(self, samples: np.ndarray):
        try:
            return self._recogniser.recognise(samples)
        except Exception as exc:  # noqa: BLE001 - one utterance the recogniser chokes on is not heard, said in the log
            log.warning("listener: the recogniser failed on an utterance: %s", exc)
            return None

    def _level(self, level: Level) -> None:
        """Say a silent or clipping window (at most every LEVEL_NOTE_S for each)."""
        self.last_level = level
        if (note := level.note()) is None:
            return
        kind, text = note
        now = time.monotonic()
        if now - self._noted.get(kind, -LEVEL_NOTE_S) >= LEVEL_NOTE_S:
            self._noted[kind] = now
            self._say(kind, text)
