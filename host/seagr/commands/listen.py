"""Check a microphone and the room before a day: each utterance in WAV files or a live microphone, through the session's VAD and recogniser, as one JSON line (language, phrase id, culture chosen or none, confidence, milliseconds); never any audio or transcript."""
from __future__ import annotations

import argparse
import json
import sys
import threading
import time

HELP = "recognise the spoken replies in WAV files or a live microphone (JSON lines, one per utterance)"
MIC_WINDOW_S = 5.0  # with --mic: a line for the room's level after this long without an utterance
VAD_BLOCK = 16  # frames given to the VAD at once when reading a file (one onnxruntime call)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """WAV..., or --mic (a host setting, session/settings.py); --seconds; the catalogue whose replies are matched."""
    parser.add_argument("wavs", nargs="*", metavar="WAV", help="WAV files to listen to (any rate, any channels)")
    parser.add_argument("--seconds", type=float, metavar="S", help="with --mic: stop after S seconds (default: Ctrl-C)")
    parser.add_argument("--cultures", action="append", default=[], metavar="FILE",
                        help="a user catalogue (as run takes) whose replies are matched; may be repeated")


def run(args: argparse.Namespace) -> int:
    """Listen to each file (or the microphone) and print one line per utterance; unusable files make the status 1."""
    from ..errors import CliError
    from ..greeting.culture import CatalogueError, load_catalogue

    if bool(args.wavs) == (args.mic != "off"):
        raise CliError("give WAV files or --mic N|default" + (", not both" if args.wavs else ""))
    if args.seconds is not None and (args.seconds <= 0 or args.mic == "off"):
        raise CliError("--seconds goes with --mic and must be positive")
    try:
        catalogue = load_catalogue(args.cultures)
    except (CatalogueError, OSError) as exc:
        raise CliError(str(exc)) from None
    if args.mic != "off":
        return _live(args, catalogue, CliError)
    return _files(args, catalogue)


def _threshold(args: argparse.Namespace) -> float:
    """--reply-threshold (the session's setting, session/settings.py) or its default."""
    from ..session.settings import Settings
    value = getattr(args, "reply_threshold", None)
    return float(value if value is not None else Settings().reply_threshold)


def _recogniser(catalogue):
    """The session's recogniser for this catalogue's reply languages and prompt (ModelMissing says what to install)."""
    from ..greeting.replies import reply_languages, reply_prompt
    from ..listening.recogniser import Recogniser
    return Recogniser(reply_languages(catalogue), reply_prompt(catalogue))


def _line(catalogue, threshold: float, heard, **where) -> str:
    """One utterance's outcome (never its transcript)."""
    from ..greeting.replies import match_speech
    match = match_speech(catalogue, heard.text, heard.language, heard.confidence, threshold)
    return json.dumps({**where, "language": match.language, "phrase_id": match.phrase_id,
                       "culture": match.culture.key if match.culture else None,
                       "confidence": round(match.confidence, 3), "rule": match.rule,
                       "speech_ms": round(heard.speech_ms), "recognise_ms": round(heard.recognise_ms)},
                      ensure_ascii=False)


def _files(args: argparse.Namespace, catalogue) -> int:
    """Each WAV streamed through the VAD (never read whole), each utterance recognised and matched."""
    import numpy as np

    from ..listening.audio import FRAME, SAMPLE_RATE, AudioProblem, Level, WavFile
    from ..listening.vad import Vad

    recogniser, vad, bad, threshold = None, None, 0, 0.0
    for path in args.wavs:
        try:
            wav = WavFile(path)
            if (note := wav.conversion()) is not None:
                print(f"seagr-host listen: {note}", file=sys.stderr)
            if recogniser is None:
                recogniser, threshold = _recogniser(catalogue), _threshold(args)
            vad = vad or Vad()
            vad.reset()
            level, frames, done_samples, utterances = Level(), [], 0, 0

            def heard(found) -> None:
                nonlocal utterances
                for u in found:
                    utterances += 1
                    print(_line(catalogue, threshold, recogniser.recognise(u.samples), file=path,
                                start_s=round(max(0.0, u.start_s), 2), end_s=round(u.end_s, 2)), flush=True)
            for frame in wav.frames():
                level.add(frame)
                frames.append(frame)
                if len(frames) == VAD_BLOCK:
                    done_samples += VAD_BLOCK * FRAME
                    heard(vad.feed(np.concatenate(frames), done_samples / SAMPLE_RATE))
                    frames = []
            if frames:
                done_samples += len(frames) * FRAME
                heard(vad.feed(np.concatenate(frames), done_samples / SAMPLE_RATE))
            heard([u] if (u := vad.flush()) else [])
        except AudioProblem as exc:
            print(f"seagr-host listen: {exc}", file=sys.stderr)
            bad += 1
            continue
        if (note := level.note()) is not None:
            print(f"seagr-host listen: {path}: {note[1]}", file=sys.stderr)
        if not utterances:
            print(f"seagr-host listen: {path}: no speech in {done_samples / SAMPLE_RATE:.1f} s", file=sys.stderr)
    return 1 if bad else 0


def _live(args: argparse.Namespace, catalogue, CliError) -> int:
    """The microphone through the session's Listener, window after window: a line per utterance, and the room's level
    after each window without one; --seconds or Ctrl-C ends it."""
    from ..listening.audio import AudioProblem, dbfs
    from ..listening.listener import Listener

    opened = threading.Event()

    def notify(record) -> None:
        """The microphone's state changes on stderr, once it is open (a failed start is the command's one error line)."""
        if opened.is_set():
            print(f"seagr-host listen: {record.device}: {record.state}" + (f": {record.reason}" if record.reason else ""),
                  file=sys.stderr, flush=True)
    try:
        listener = Listener(args.mic, None, lambda: _recogniser(catalogue), notify)
    except AudioProblem as exc:
        raise CliError(str(exc)) from None
    listener.start()
    t0 = time.monotonic()
    stop_at = t0 + args.seconds if args.seconds else float("inf")
    try:
        while listener.state == "starting":
            time.sleep(0.05)
        if listener.state != "listening":
            raise CliError(listener.state.split(": ", 1)[-1])
        opened.set()
        threshold = _threshold(args)
        not_before = t0
        while time.monotonic() < stop_at:
            answered = threading.Event()
            got: list = []
            listener.listen(min(MIC_WINDOW_S, max(0.1, stop_at - time.monotonic())), not_before,
                            lambda heard, why, end_s: (got.extend((heard, why, end_s)), answered.set()))
            while not answered.wait(0.2):
                pass
            heard, why, end_s = got
            not_before = end_s if end_s is not None else time.monotonic()
            if heard is not None:
                print(_line(catalogue, threshold, heard, t_s=round(end_s - t0, 2)), flush=True)
            elif why.startswith(("no microphone", "failed", "model missing")):
                print(f"seagr-host listen: {why}", file=sys.stderr, flush=True)
                time.sleep(0.5)
            else:
                level = listener.last_level
                print(json.dumps({"t_s": round(time.monotonic() - t0, 2), "heard": None, "why": why,
                                  "room_rms": dbfs(level.rms) if level else None,
                                  "room_peak": dbfs(level.peak) if level else None}), flush=True)
    except KeyboardInterrupt:
        print("seagr-host listen: stopped (Ctrl-C)", file=sys.stderr)
    finally:
        listener.close()
    return 0
