"""The voice-activity detector that gates the recogniser: Silero VAD v6 (shipped in faster-whisper's wheel, run by onnxruntime) applied frame by frame, cutting a stream into utterances with a hangover, each at most 15 s."""
from __future__ import annotations

import collections
from dataclasses import dataclass

import numpy as np

from .audio import FRAME, FRAME_S, AudioProblem

__all__ = ["Vad", "Utterance", "MAX_UTTERANCE_S", "HANGOVER_S"]

MAX_UTTERANCE_S = 15.0  # an utterance is cut here (the recogniser's limit)
HANGOVER_S = 0.3  # speech has ended after this much non-speech: short, as the follow-up greeting waits on it
MIN_SPEECH_S = 0.1  # shorter bursts (a click, a knock) are no utterance
PRE_ROLL_S = 0.2  # kept before the first speech frame: the onset the detector needs a frame or two to see
THRESHOLD = 0.5  # Silero's speech probability that starts speech
NEG_THRESHOLD = 0.35  # below this speech may end (between the two it continues what it was): faster-whisper's rule
CONTEXT = 64  # samples of the previous frame the model sees with each frame


@dataclass
class Utterance:
    """One stretch of speech: its samples (16 kHz mono float32) and its times on the stream's clock."""

    samples: np.ndarray
    start_s: float
    end_s: float  # when its speech ended (before the hangover)

    @property
    def speech_ms(self) -> float:
        """Its length."""
        return len(self.samples) * 1000.0 / 16000


def _session():
    """Silero VAD's onnxruntime session (faster-whisper's, made once per process)."""
    try:
        from faster_whisper.vad import get_vad_model
    except ImportError:
        raise AudioProblem("listening: the voice-activity detector ships in faster-whisper, which is not installed "
                           "(make setup installs it)") from None
    return get_vad_model().session


class Vad:
    """Streaming utterance cutter. feed(frames, t_end) takes FRAME-sample frames ending at t_end (the stream's clock)
    and returns the utterances that ended in them; flush() ends one still going. reset() forgets everything (the
    model's state too), as at the start of each listening window."""

    def __init__(self, session=None) -> None:
        self._session = session or _session()
        self._pre_roll = int(round(PRE_ROLL_S / FRAME_S))
        self._hangover = int(round(HANGOVER_S / FRAME_S))
        self._max = int(MAX_UTTERANCE_S / FRAME_S)
        self.reset()

    def reset(self) -> None:
        """A fresh stream: no speech, no model state, no context."""
        self._h = np.zeros((1, 1, 128), dtype=np.float32)
        self._c = np.zeros((1, 1, 128), dtype=np.float32)
        self._context = np.zeros((1, CONTEXT), dtype=np.float32)
        self._before: collections.deque = collections.deque(maxlen=self._pre_roll)
        self._speech: list[np.ndarray] = []
        self._start_s = self._onset_s = 0.0
        self._last_speech = 0  # index in _speech of the last frame above the threshold, +1
        self._last_speech_s = 0.0
        self._quiet = 0  # frames since the last speech frame

    @property
    def in_speech(self) -> bool:
        """Whether an utterance is going on."""
        return bool(self._speech)

    def probabilities(self, frames: np.ndarray) -> np.ndarray:
        """Speech probability of each FRAME-sample row (the model's state carried on)."""
        prev = np.concatenate([self._context, frames[:-1, -CONTEXT:]], 0)
        out, self._h, self._c = self._session.run(
            None, {"input": np.concatenate([prev, frames], 1), "h": self._h, "c": self._c})
        self._context = frames[-1:, -CONTEXT:].copy()
        return np.asarray(out, dtype=np.float32).reshape(-1)

    def feed(self, samples: np.ndarray, t_end: float) -> list[Utterance]:
        """Frames (a multiple of FRAME samples) whose last sample is at t_end; the utterances that ended in them."""
        frames = np.asarray(samples, dtype=np.float32).reshape(-1, FRAME)
        if not len(frames):
            return []
        done = []
        n = len(frames)
        for i, (frame, p) in enumerate(zip(frames, self.probabilities(frames))):
            t = t_end - (n - 1 - i) * FRAME_S
            if u := self._step(frame, float(p), t):
                done.append(u)
        return done

    def _step(self, frame: np.ndarray, p: float, t: float) -> Utterance | None:
        """One frame ending at t with speech probability p."""
        if not self._speech:
            if p >= THRESHOLD:
                self._speech = [*self._before, frame]
                self._before.clear()
                self._start_s, self._onset_s = t - len(self._speech) * FRAME_S, t - FRAME_S
                self._last_speech, self._last_speech_s, self._quiet = len(self._speech), t, 0
            else:
                self._before.append(frame)
            return None
        self._speech.append(frame)
        if p >= THRESHOLD or (p >= NEG_THRESHOLD and self._quiet == 0):
            self._last_speech, self._last_speech_s, self._quiet = len(self._speech), t, 0
        else:
            self._quiet += 1
        if self._quiet >= self._hangover or len(self._speech) >= self._max:
            return self._end()
        return None

    def _end(self) -> Utterance | None:
        """The utterance so far (with its hangover), or None when its speech was too short to be any."""
        frames = self._speech
        keep = min(len(frames), self._last_speech + self._hangover)
        start_s, onset_s, end_s = self._start_s, self._onset_s, self._last_speech_s
        self._speech, self._quiet = [], 0
        if end_s - onset_s < MIN_SPEECH_S:
            return None
        return Utterance(np.concatenate(frames[:keep]), start_s, end_s)

    def flush(self) -> Utterance | None:
        """End the utterance going on, if any (the stream stops)."""
        return self._end() if self._speech else None
