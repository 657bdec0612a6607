"""Greet visitors all day: the board on --port, a camera or a video, the attendee registry, the culture catalogue, speech and the log. --check validates everything without opening the port."""
from __future__ import annotations

import argparse
import signal
import threading
from pathlib import Path

HELP = "greet visitors with the robot on a serial port (or --check the configuration)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of run."""
    parser.add_argument("--port", help="serial port of the board, e.g. /dev/ttyACM0 (or a simulator's pty)")
    src = parser.add_mutually_exclusive_group()
    src.add_argument("--camera", help="camera index (default 0 when no --video)")
    src.add_argument("--video", help="a video file, image file or folder of images instead of a camera")
    parser.add_argument("--video-fps", type=float, default=15.0, help="pace a video at this rate (default 15)")
    parser.add_argument("--attendees", help="attendee registry, .csv or .json")
    parser.add_argument("--cultures", action="append", default=[], metavar="FILE",
                        help="user catalogue (.toml or .json) extending or overriding the built-in one; repeatable")
    parser.add_argument("--face-analysis", choices=("consent", "signage", "off"), default="consent",
                        help="consent: only attendees whose record agrees (default); signage: everyone, the operator "
                             "has put up signage; off: never")
    parser.add_argument("--log", help="interaction log, JSON lines (default logs/seagr-<date>.jsonl)")
    parser.add_argument("--log-salt", help="file holding the salt of badge hashes (created if absent); default: a new salt per run")
    parser.add_argument("--no-voice", action="store_true", help="no speech")
    parser.add_argument("--wav", metavar="DIR", help="write speech as WAV files into DIR instead of playing it")
    parser.add_argument("--venue-language", default="en", help="language of the neutral greeting (default en)")
    parser.add_argument("--detector", choices=("blazeface", "haar"), default="blazeface", help="face detector")
    parser.add_argument("--badge-pattern", help="regular expression for the badge id in a badge's code")
    parser.add_argument("--greet-deadline-ms", type=int, default=1000,
                        help="send GREET at most this long after zone entered (default 1000; the board waits its host_timeout_ms)")
    parser.add_argument("--minutes", type=float, help="stop after this many minutes (default: until Ctrl-C)")
    parser.add_argument("--check", action="store_true", help="validate every input and the configuration, then exit")


def run(args: argparse.Namespace) -> int:
    """Check the inputs; with --check stop there, else open the link and greet until interrupted."""
    import shutil

    from ..cli import CliError
    from ..orchestrator import Settings
    from ..runtime import load_inputs

    settings = Settings(face_policy=args.face_analysis, venue_language=args.venue_language,
                        greet_deadline_ms=args.greet_deadline_ms)
    inputs = load_inputs(args.attendees, args.cultures, settings)
    problems = list(inputs.problems)
    notes = []
    if not args.check and not args.port:
        problems.append("--port is required (or --check)")
    if args.port and not Path(args.port).exists():
        problems.append(f"--port {args.port}: no such device")
    if not args.attendees:
        notes.append("no --attendees: every visitor gets the neutral greeting and no face analysis under the consent policy")
    if not args.no_voice and shutil.which("espeak-ng") is None:
        problems.append("espeak-ng is not installed (apt-get install espeak-ng) and --no-voice is not given")
    source_spec = args.video if args.video else (args.camera if args.camera is not None else "0")
    source = None
    try:
        from .. import perception as per
        source = per.open_source(source_spec)
    except Exception as exc:  # SourceError, or a perception stack that cannot load
        problems.append(f"{'--video' if args.video else '--camera'} {source_spec}: {exc}")
    perception = None
    try:
        from ..orchestrator import Perception
        perception = Perception(args.detector, args.badge_pattern)
    except Exception as exc:
        problems.append(f"perception models: {exc}")
    if args.check:
        if source is not None:
            source.close()
        for n in notes:
            print(f"note: {n}")
        if problems:
            for p in problems:
                print(p)
            print(f"run --check: {len(problems)} problem(s)")
            return 1
        reg = (f"{len(inputs.registry)} attendees (loaded in {inputs.registry_ms:.0f} ms)"
               if inputs.registry is not None else "no registry")
        print(f"run --check: ok: {reg}, {len(inputs.catalogue.cultures)} cultures "
              f"({', '.join(inputs.catalogue.sources)}), face analysis {settings.face_policy}, source {source_spec}")
        return 0
    if problems:
        if source is not None:
            source.close()
        raise CliError("\n".join(problems))
    return _greet(args, inputs, source, perception, settings)


def _greet(args, inputs, source, perception, settings) -> int:
    """Open the link and greet until Ctrl-C, --minutes, or SIGTERM."""
    import time

    from ..cli import CliError
    from ..interaction_log import InteractionLog, load_salt
    from ..link import Link, LinkError
    from ..orchestrator import LatestFrame
    from ..runtime import default_log_path, describe_hello, greeting_session
    from ..speech import Speaker, SpeechError

    log_path = Path(args.log) if args.log else default_log_path()
    log = InteractionLog(log_path, load_salt(args.log_salt) if args.log_salt else None)
    speaker = None
    if not args.no_voice:
        try:
            speaker = Speaker(args.wav)
        except SpeechError as exc:
            print(f"run: speech off: {exc}")
    frames = LatestFrame(source, pace_fps=args.video_fps if args.video else 0.0)
    link = Link(args.port)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    if args.minutes:
        timer = threading.Timer(args.minutes * 60.0, stop.set)
        timer.daemon = True
        timer.start()
    try:
        print(f"run: opening {args.port} and waiting for HELLO ...")
        hello = link.open()
        if inputs.registry is not None:
            print(f"run: {len(inputs.registry)} attendees from {args.attendees} (loaded in {inputs.registry_ms:.0f} ms)")
        print(f"run: link up: {describe_hello(hello)}; log {log_path}; Ctrl-C to stop")
        log.write("session", mode="run", hello=describe_hello(hello), face_policy=settings.face_policy,
                  registry_rows=len(inputs.registry or []), cultures=inputs.catalogue.sources)
        t0 = time.monotonic()
        summary = greeting_session(link, frames, inputs, perception, log, speaker, stop)
    except LinkError as exc:
        raise CliError(f"link: {exc}") from None
    except KeyboardInterrupt:
        stop.set()
        summary = None
    finally:
        link.close()
        frames.stop()
        log.close()
    if summary is not None:
        print(f"run: {summary.visits} visit(s), {summary.greeted} greeted, {summary.fallbacks} fallback(s) in "
              f"{(time.monotonic() - t0) / 60:.1f} min; zone entered -> GREET: {summary.latency_text()}")
    print(f"run: log {log_path} (seagr-host report {log_path})")
    return 0
