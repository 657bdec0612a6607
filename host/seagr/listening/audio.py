"""Audio inputs at 16 kHz mono float32: WAV files streamed (resampled and mixed down, never read whole), a PortAudio microphone into a bounded ring, and the level check (silence, clipping). Audio is never written anywhere."""
from __future__ import annotations

import collections
import math
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from ..errors import CliError

__all__ = ["SAMPLE_RATE", "FRAME", "FRAME_S", "AudioProblem", "WavFile", "wav_files", "Reframer", "Resampler",
           "Level", "Ring", "MicStream", "mic_device", "portaudio", "input_devices", "REOPEN_BACKOFF_S",
           "mic_level", "MIC_LEVEL_NOTE", "dbfs"]

SAMPLE_RATE = 16000
FRAME = 512  # samples per VAD frame (Silero's window at 16 kHz): 32 ms
FRAME_S = FRAME / SAMPLE_RATE
READ_S = 0.5  # a WAV is decoded this much at a time, whatever its length
REOPEN_BACKOFF_S = (0.5, 1.0, 2.0, 4.0, 8.0)  # a lost microphone is reopened after these waits: the camera's too
NO_AUDIO_S = 1.0  # a microphone whose stream delivers nothing this long is lost (unplugged, driver gone)
CLIP_LEVEL = 0.999  # a sample at or beyond this (of full scale 1.0) is clipped
CLIP_FRACTION = 0.001  # clipping is said when more than this share of a stretch's samples are clipped
SILENT_PEAK = 1e-4  # a stretch whose peak stays below this (-80 dBFS) is silent: muted, unplugged or an empty file
MIC_LEVEL_NOTE = "usable; speak from where a visitor stands to see it rise"
WAV_MAGIC = ((b"RIFF", b"WAVE"), (b"RF64", b"WAVE"), (b"RIFX", b"WAVE"))


class AudioProblem(CliError):
    """An audio file or device that cannot be used: one line, `file: problem` or `microphone: problem`."""


def dbfs(x: float) -> str:
    """A level as text in dB of full scale."""
    return "-inf dBFS" if x <= 0 else f"{20 * math.log10(x):.0f} dBFS"


class Resampler:
    """Any rate and channel count in, 16 kHz mono float32 out: libswresample (through PyAV, as faster-whisper decodes)
    resamples each channel, and the channels are averaged here (swresample's own downmix adds 3 dB, which would clip a
    loud stereo file)."""

    def __init__(self, layout: str = "mono") -> None:
        import av
        self._av = av
        self._resampler = av.AudioResampler(format="fltp", layout=layout, rate=SAMPLE_RATE)

    def frames(self, frame) -> list[np.ndarray]:
        """An av.AudioFrame (None: the end) as 16 kHz mono float32 blocks."""
        return [o.to_ndarray().mean(axis=0, dtype=np.float32) for o in self._resampler.resample(frame)]

    def samples(self, x: np.ndarray, rate: int) -> list[np.ndarray]:
        """Mono float32 samples at `rate` as 16 kHz blocks."""
        frame = self._av.AudioFrame.from_ndarray(np.ascontiguousarray(x, dtype=np.float32).reshape(1, -1),
                                                 format="fltp", layout="mono")
        frame.sample_rate = rate
        return self.frames(frame)


class Reframer:
    """Blocks of any size in, FRAME-sample frames out (the remainder kept for the next block)."""

    def __init__(self) -> None:
        self._rest = np.zeros(0, dtype=np.float32)

    def add(self, block: np.ndarray) -> list[np.ndarray]:
        """The whole frames now available."""
        x = np.concatenate([self._rest, block]) if self._rest.size else block
        n = len(x) // FRAME * FRAME
        self._rest = x[n:].copy()
        return [x[i:i + FRAME] for i in range(0, n, FRAME)]

    def flush(self) -> list[np.ndarray]:
        """The last partial frame, padded with silence."""
        if not self._rest.size:
            return []
        out = np.zeros(FRAME, dtype=np.float32)
        out[:self._rest.size] = self._rest
        self._rest = np.zeros(0, dtype=np.float32)
        return [out]


class Level:
    """Peak and clipping over a stretch of audio, and what to say about them (silent, clipping, or nothing)."""

    def __init__(self) -> None:
        self.peak = 0.0
        self.sum_sq = 0.0
        self.clipped = 0
        self.samples = 0

    def add(self, x: np.ndarray) -> None:
        """Count one block."""
        if x.size:
            a = np.abs(x)
            self.peak = max(self.peak, float(a.max()))
            self.sum_sq += float(np.dot(x, x))
            self.clipped += int(np.count_nonzero(a >= CLIP_LEVEL))
            self.samples += x.size

    @property
    def rms_text(self) -> str:
        """The root mean square level in dBFS."""
        return dbfs(self.rms)

    @property
    def peak_text(self) -> str:
        """The peak in dBFS."""
        return dbfs(self.peak)

    @property
    def rms(self) -> float:
        """Root mean square level (0..1)."""
        return math.sqrt(self.sum_sq / self.samples) if self.samples else 0.0

    def note(self) -> tuple[str, str] | None:
        """("silent" or "clipping", what it means and what to do), or None when the level is usable."""
        if not self.samples:
            return None
        if self.peak < SILENT_PEAK:
            return "silent", (f"silent: the audio peaks at {dbfs(self.peak)} over {self.samples / SAMPLE_RATE:.1f} s "
                              "(muted, unplugged or the wrong input?); nothing to hear")
        if self.clipped > CLIP_FRACTION * self.samples:
            return "clipping", (f"clipping: {100 * self.clipped / self.samples:.1f} % of the samples are at full scale "
                                "(too loud: lower the input gain or move the microphone back); heard as it is")
        return None


def _wav_header_problem(path: Path) -> str | None:
    """What makes a path no WAV at all, before any decoder sees it."""
    if not path.exists():
        return "no such file"
    if path.is_dir():
        return "a folder, not a WAV file"
    try:
        with open(path, "rb") as f:
            head = f.read(12)
    except OSError as exc:
        return f"cannot be read ({exc.strerror or exc})"
    if len(head) < 12 or (head[:4], head[8:12]) not in WAV_MAGIC:
        return "not a WAV file (no RIFF/WAVE header); give WAV files (convert with: sox IN -r 16000 -c 1 OUT.wav)"
    return None


class WavFile:
    """A WAV file checked at open (its format, its rate and channels) and streamed as 16 kHz mono float32 blocks."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if (problem := _wav_header_problem(self.path)) is not None:
            raise AudioProblem(f"{self.path}: {problem}")
        import av
        try:
            with av.open(str(self.path)) as container:
                if not container.streams.audio:
                    raise AudioProblem(f"{self.path}: a WAV file without audio")
                stream = container.streams.audio[0]
                self.rate = int(stream.rate or 0)
                self.channels = int(stream.channels or 0)
                self.codec = stream.codec_context.name
                self.duration_s = float(container.duration / 1e6) if container.duration else 0.0
        except av.error.FFmpegError as exc:
            raise AudioProblem(f"{self.path}: not a readable WAV file ({exc.strerror or exc})") from None
        if self.rate <= 0 or self.channels <= 0:
            raise AudioProblem(f"{self.path}: its header gives no sample rate or channel count")

    def conversion(self) -> str | None:
        """What is done to the audio to make it 16 kHz mono, in words (None: nothing)."""
        steps = []
        if self.channels != 1:
            steps.append(f"{self.channels} channels mixed to mono")
        if self.rate != SAMPLE_RATE:
            steps.append(f"resampled from {self.rate} Hz to {SAMPLE_RATE} Hz")
        return f"{self.path}: {', '.join(steps)}" if steps else None

    def blocks(self, max_s: float | None = None) -> Iterator[np.ndarray]:
        """The audio as 16 kHz mono float32 blocks of about READ_S, decoded as it is read (memory stays flat however
        long the file); at most max_s seconds of it. AudioProblem when the file breaks off unreadably."""
        import av
        limit = None if max_s is None else int(max_s * SAMPLE_RATE)
        done = 0
        try:
            with av.open(str(self.path)) as container:
                stream = container.streams.audio[0]
                resampler = Resampler(stream.layout.name)
                pending, pending_n = [], 0
                for frame in container.decode(stream):
                    for block in resampler.frames(frame):
                        pending.append(block)
                        pending_n += block.size
                    if pending_n >= READ_S * SAMPLE_RATE:
                        out = np.concatenate(pending)
                        pending, pending_n = [], 0
                        if limit is not None and done + out.size >= limit:
                            yield out[:limit - done]
                            return
                        done += out.size
                        yield out
                for block in resampler.frames(None):
                    pending.append(block)
                if pending:
                    out = np.concatenate(pending)
                    yield out if limit is None else out[:max(0, limit - done)]
        except av.error.FFmpegError as exc:
            raise AudioProblem(f"{self.path}: unreadable after {done / SAMPLE_RATE:.1f} s ({exc.strerror or exc})") from None

    def frames(self, max_s: float | None = None) -> Iterator[np.ndarray]:
        """The audio as FRAME-sample frames (the last padded with silence)."""
        reframer = Reframer()
        for block in self.blocks(max_s):
            yield from reframer.add(block)
        yield from reframer.flush()


def wav_files(path: str | Path) -> list[WavFile]:
    """A WAV file, or a folder's WAV files in name order, each checked; AudioProblem (`file: problem`) for the
    first one that cannot be used, or a folder without any."""
    p = Path(path)
    if p.is_dir():
        names = sorted(q for q in p.iterdir() if q.suffix.lower() == ".wav" and q.is_file())
        if not names:
            raise AudioProblem(f"{p}: no .wav files in this folder")
        return [WavFile(q) for q in names]
    return [WavFile(p)]


class Ring:
    """The microphone's last seconds as (time.monotonic() at its end, FRAME samples): appended by PortAudio's thread,
    taken by the listener's; the oldest frames fall out, so memory is bounded however long nobody takes them."""

    def __init__(self, seconds: float) -> None:
        self._frames: collections.deque = collections.deque(maxlen=max(1, int(seconds / FRAME_S)))
        self._ready = threading.Event()
        self.dropped = 0  # frames that fell out untaken

    def put(self, t_end: float, frame: np.ndarray) -> None:
        """One frame (PortAudio's callback thread)."""
        if len(self._frames) == self._frames.maxlen:
            self.dropped += 1
        self._frames.append((t_end, frame))
        self._ready.set()

    def take(self, timeout_s: float) -> tuple[float, np.ndarray] | None:
        """The oldest frame, waiting up to timeout_s for one."""
        while True:
            try:
                return self._frames.popleft()
            except IndexError:
                self._ready.clear()
                if self._frames:
                    continue
                if not self._ready.wait(timeout_s):
                    return None
                timeout_s = 0.0

    def clear(self) -> None:
        """Forget what is held."""
        self._frames.clear()


def portaudio():
    """The sounddevice module; AudioProblem when PortAudio or sounddevice is missing."""
    try:
        import sounddevice
    except ImportError:
        raise AudioProblem("microphone: the sounddevice package is not installed (make setup installs it)") from None
    except OSError:
        raise AudioProblem("microphone: the PortAudio library is not installed (Debian: apt install libportaudio2; "
                           "make setup installs it)") from None
    return sounddevice


def input_devices(sd) -> list[dict]:
    """Every PortAudio device with input channels, as {index, name, channels, rate, hostapi}."""
    hostapis = sd.query_hostapis()
    return [{"index": i, "name": d["name"], "channels": d["max_input_channels"],
             "rate": int(d["default_samplerate"]), "hostapi": hostapis[d["hostapi"]]["name"]}
            for i, d in enumerate(sd.query_devices()) if d["max_input_channels"] > 0]


def mic_device(mic: str) -> int | None:
    """--mic's value as sounddevice's device: None for "default", an index for N; ValueError otherwise."""
    if mic == "default":
        return None
    if not mic.isdigit():
        raise ValueError(f"--mic must be off, default or a device index N (seagr-host doctor lists them), got {mic!r}")
    return int(mic)


def _refresh(sd) -> None:
    """Make PortAudio look for devices again (it lists them once, at initialisation): a microphone plugged in after
    the start is seen. Only while none of our streams is open."""
    sd._terminate()
    sd._initialize()


class MicStream:
    """A PortAudio input stream at 16 kHz mono float32 (or the device's own rate, resampled) into a Ring.

    open_stream(device, rate, callback) makes the stream (default: sounddevice.InputStream); a test gives its own.
    alive() turns false when the stream stops (PortAudio says so) or delivers nothing for NO_AUDIO_S."""

    def __init__(self, mic: str, ring: Ring, open_stream: Callable | None = None) -> None:
        self.device = mic_device(mic)
        self.mic = mic
        self.ring = ring
        self._open_stream = open_stream
        self._stream = None
        self._last = 0.0
        self._reframer = Reframer()
        self._resampler: Resampler | None = None
        self.rate = SAMPLE_RATE
        self.name = mic

    def open(self, refresh: bool = False) -> None:
        """Open and start the stream; AudioProblem (`microphone ...: problem`) when it cannot be."""
        self._reframer = Reframer()
        if self._open_stream is not None:
            self._stream = self._open_stream(self.device, SAMPLE_RATE, self._callback)
        else:
            self._stream = self._open_portaudio(refresh)
        self._last = time.monotonic()
        try:
            self._stream.start()
        except Exception as exc:  # noqa: BLE001 - PortAudio's error for a device busy or gone: said, retried
            self.close()
            raise AudioProblem(f"microphone {self.name}: cannot be started ({exc})") from None

    def _open_portaudio(self, refresh: bool):
        """sounddevice's InputStream on the device, at 16 kHz when it takes that, else its own rate."""
        sd = portaudio()
        if refresh:
            _refresh(sd)
        try:
            info = sd.query_devices(self.device, "input")
        except (ValueError, sd.PortAudioError) as exc:
            found = input_devices(sd)
            if not found:
                raise AudioProblem(f"microphone {self.mic}: PortAudio finds no input device (is a microphone plugged "
                                   "in? seagr-host doctor lists them)") from None
            listed = ", ".join(f"{d['index']} {d['name']}" for d in found)
            raise AudioProblem(f"microphone {self.mic}: {str(exc).rstrip('.')} (input devices: {listed})") from None
        self.name = f"{self.mic} ({info['name']})"
        for rate in dict.fromkeys((SAMPLE_RATE, int(info["default_samplerate"]))):
            try:
                self.rate = rate
                self._resampler = None if rate == SAMPLE_RATE else Resampler()
                return sd.InputStream(device=self.device, samplerate=rate, channels=1, dtype="float32",
                                      blocksize=FRAME * rate // SAMPLE_RATE, callback=self._callback)
            except sd.PortAudioError as exc:
                problem = str(exc)
        raise AudioProblem(f"microphone {self.name}: cannot be opened ({problem})")

    def _callback(self, indata, frames, time_info, status) -> None:
        """PortAudio's thread: mono float32 samples in, FRAME-sample frames into the ring."""
        now = time.monotonic()
        self._last = now
        x = np.asarray(indata, dtype=np.float32).reshape(-1)
        blocks = [x.copy()] if self._resampler is None else self._resampler.samples(x, self.rate)
        out = [f for b in blocks for f in self._reframer.add(b)]
        for i, frame in enumerate(out):
            self.ring.put(now - (len(out) - 1 - i) * FRAME_S, frame)

    def alive(self) -> bool:
        """Whether the stream is running and delivered audio within NO_AUDIO_S."""
        return (self._stream is not None and bool(self._stream.active)
                and time.monotonic() - self._last < NO_AUDIO_S)

    def close(self) -> None:
        """Stop and close the stream (errors of a device already gone are ignored: it is gone)."""
        stream, self._stream = self._stream, None
        if stream is not None:
            for step in (stream.abort, stream.close):
                try:
                    step()
                except Exception:  # noqa: BLE001 - PortAudio's errors for a device that vanished: nothing to do
                    pass


def mic_level(sd, mic: str, seconds: float) -> Level:
    """The level of `seconds` of a microphone's audio (held in memory only); AudioProblem when it cannot be opened
    or stops delivering."""
    try:
        stream = MicStream(mic, Ring(seconds + 1.0))
    except ValueError as exc:
        raise AudioProblem(f"microphone: {exc}") from None
    stream.open()
    level = Level()
    try:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            if (item := stream.ring.take(0.1)) is not None:
                level.add(item[1])
            elif not stream.alive():
                raise AudioProblem(f"microphone {stream.name}: delivered no audio for {NO_AUDIO_S:g} s")
    finally:
        stream.close()
    return level
