"""Greet visitors all day: the board on --port, a camera or a video, the attendee registry, the culture catalogue, speech and the log. --check validates everything without opening the port."""
from __future__ import annotations

import argparse
from pathlib import Path

from ..board.ports import PORT_HELP
from ..console.options import add_arguments as console_arguments
from ..console.options import hooks_from

HELP = "greet visitors with the robot on a serial port (or --check the configuration)"
CHECKS_SETTINGS = True  # its host settings are checked by load_inputs, so that --check lists them with every other problem
MAX_NOTES_PRINTED = 25  # skipped registry rows and other notes printed when run starts; --check lists all


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of run besides its host settings (those come from seagr.session.settings)."""
    parser.add_argument("--port", help=PORT_HELP)
    src = parser.add_mutually_exclusive_group()
    src.add_argument("--camera", help="camera index (default 0 when no --video)")
    src.add_argument("--video", help="a video file, image file or folder of images instead of a camera")
    parser.add_argument("--video-fps", type=float, default=15.0, help="pace a video at this rate (default 15)")
    parser.add_argument("--attendees", help="attendee registry, .csv or .json")
    parser.add_argument("--cultures", action="append", default=[], metavar="FILE",
                        help="user catalogue (.toml or .json) extending or overriding the built-in one; repeatable")
    parser.add_argument("--log", help="interaction log, one JSON-lines file (beside --log-dir when both are given)")
    parser.add_argument("--log-dir", metavar="DIR", help="daily logs DIR/seagr-YYYY-MM-DD.jsonl (default logs, when no --log)")
    parser.add_argument("--log-salt", help="file holding the salt of badge hashes (created 0600 if absent; "
                                           "default: seagr.salt in the log directory, so hashes stay the same across restarts)")
    parser.add_argument("--encoding", help="text encoding of the registry when it is not UTF-8 (e.g. cp1252, latin-1)")
    parser.add_argument("--columns", metavar="FIELD=HEADER,...",
                        help='registry column names, e.g. badge_id="Barcode #",nationality=Country')
    parser.add_argument("--preset", help="registry columns of a registration system's export: seagr, eventbrite, open-event")
    parser.add_argument("--strict", action="store_true", help="refuse to start when any registry row is bad "
                                                              "(default: start with the good rows and list the bad ones)")
    parser.add_argument("--no-voice", action="store_true", help="no speech")
    parser.add_argument("--wav", metavar="DIR", help="write speech as WAV files into DIR instead of playing it")
    parser.add_argument("--detector", choices=("blazeface", "haar"), default="blazeface", help="face detector")
    parser.add_argument("--badge-pattern", help="regular expression for the badge id in a badge's code")
    parser.add_argument("--badge-formats", metavar="LIST", help="comma-separated badge symbologies (default "
                        "QRCode,MicroQRCode,Aztec,DataMatrix,PDF417; Code128, Code39 on request)")
    parser.add_argument("--minutes", type=float, help="stop after this many minutes (default: until Ctrl-C)")
    parser.add_argument("--check", action="store_true", help="validate every input and the configuration, then exit")
    add_operator_arguments(parser)
    console_arguments(parser)
    from ..venue.options import add_mqtt_arguments
    add_mqtt_arguments(parser, robot=True)


def add_operator_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of how the operator ends a run."""
    parser.add_argument("--on-exit", choices=("stop", "standalone"), default="stop",
                        help="on an orderly exit (Ctrl-C, q, --minutes, SIGTERM): stop = send STOP before closing, the "
                             "robot stays stopped, nothing moves (default); standalone = leave the board greeting on its own")


def run(args: argparse.Namespace) -> int:
    """Check the inputs; with --check stop there, else open the link and greet until interrupted."""
    import shutil

    from ..errors import CliError
    from ..session.inputs import load_inputs
    from ..session.settings import Settings, by_name

    settings = Settings.from_args(args)  # load_inputs checks them
    problems, notes = [], []
    columns = None
    if args.columns is not None:
        from ..greeting.registry import parse_columns
        try:
            columns = parse_columns(args.columns)
        except ValueError as exc:
            problems.append(str(exc))
    inputs = load_inputs(args.attendees, args.cultures, settings, encoding=args.encoding, columns=columns,
                         preset=args.preset, strict=args.strict)
    problems += inputs.problems
    notes += inputs.notes
    bad_rows = ""
    if inputs.skipped and not args.strict:
        bad_rows = (f"{args.attendees}: {inputs.bad_rows} bad row(s) skipped, {len(inputs.registry or [])} attendees "
                    "loaded (run starts with them; --strict refuses)")
        (problems if args.check else notes).extend(inputs.skipped)
        if not args.check:
            notes.append(bad_rows)
    problems += _check_run_paths(args, notes)
    if by_name("venue_language").problem(settings.venue_language) is None:
        notes += _venue_language_notes(settings.venue_language)
    problems += _check_venue(args, notes)
    if not args.check and not args.port:
        problems.append("--port is required (or --check)")
    port_problem = _port_problem(args)
    if port_problem:
        problems.append(port_problem)
    try:
        args.hooks = hooks_from(args)  # the operator console, when --console is given
    except ValueError as exc:
        problems.append(str(exc))
    if not args.attendees:
        notes.append("no --attendees: every visitor gets the neutral greeting and no face analysis under the consent policy")
    if not args.no_voice and shutil.which("espeak-ng") is None:
        problems.append("espeak-ng is not installed (apt-get install espeak-ng) and --no-voice is not given")
    elif not args.no_voice and not args.wav:
        from ..speech import audio_problem
        audio = audio_problem()
        if audio:
            (problems if args.check else notes).append(audio)
    source_spec = args.video if args.video else (args.camera if args.camera is not None else "0")
    source = None
    from ..paths import special_file
    try:
        from .. import perception as per
        if args.video and (special := special_file(args.video)) is not None:
            problems.append(f"--video {special}")
        else:
            source = per.open_source(source_spec, at_end=settings.video_end)
    except Exception as exc:  # SourceError, or a perception stack that cannot load
        said = str(exc) if str(exc).startswith(f"{source_spec}: ") else f"{source_spec}: {exc}"  # named once
        problems.append(f"{'--video' if args.video else '--camera'} {said}")
    perception = None
    try:
        from ..session.perceiver import Perception
        formats = per.parse_formats(args.badge_formats) if args.badge_formats else None
        perception = Perception(args.detector, args.badge_pattern, formats)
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
            print(f"run --check: {len(problems)} problem(s)" + (f" ({bad_rows})" if bad_rows else ""))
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
    for n in notes[:MAX_NOTES_PRINTED] + ([f"... and {len(notes) - MAX_NOTES_PRINTED} more (see run --check)"]
                                         if len(notes) > MAX_NOTES_PRINTED else []):
        print(f"run: {n}")
    return _greet(args, inputs, source, perception, settings)


def _port_problem(args: argparse.Namespace) -> str | None:
    """The problem with --port (resolving auto), or None; args.port becomes the resolved port."""
    from ..board import ports
    if not args.port:
        return None
    try:
        args.port = ports.resolve(args.port)
    except ports.PortError as exc:
        return str(exc)
    return ports.check(args.port)


def _greet(args, inputs, source, perception, settings) -> int:
    """Open the link and greet until Ctrl-C, q, --minutes, or SIGTERM; the summary, and STOP unless --on-exit standalone."""
    import time

    from ..board.link import Link, LinkError, describe_hello
    from ..errors import CliError
    from ..records.log import InteractionLog, LogError, load_salt
    from ..session.camera import LatestImage
    from ..session.session import Session
    from ..speech import Speaker, SpeechError

    log_path, log_dir, salt_path = _log_targets(args)
    try:
        salt = load_salt(salt_path)
    except LogError as exc:
        raise CliError(str(exc)) from None
    log = InteractionLog(log_path, salt, log_dir=log_dir)
    log_path = log_path or log_dir
    speaker = None
    if not args.no_voice:
        try:
            speaker = Speaker(args.wav)
        except SpeechError as exc:
            print(f"run: speech off: {exc}")
    bridge = _venue_bridge(args, log_path, log_dir)
    hooks = list(args.hooks)
    if bridge is not None:
        from ..console.venue_page import add_venue_page
        hooks += add_venue_page(hooks, bridge)  # --console with --mqtt: the console shows the venue too
    images = LatestImage(source, pace_fps=args.video_fps if args.video else 0.0)
    summary = None
    t0 = time.monotonic()

    def up(hello) -> None:
        """The link came up: say so (the session greets from now on)."""
        nonlocal t0
        if inputs.registry is not None:
            print(f"run: {len(inputs.registry)} attendees from {args.attendees} (loaded in {inputs.registry_ms:.0f} ms)")
        print(f"run: link up: {describe_hello(hello)}; log {log_path}; Ctrl-C to end the run", flush=True)
        t0 = time.monotonic()
    try:
        session = Session("run", Link(args.port), inputs, log, images=images, perception=perception, speaker=speaker,
                          on_exit=args.on_exit, hooks=hooks, venue=bridge)  # a --mic or --audio refused: one line
        print(f"run: opening {args.port} and waiting for HELLO ...", flush=True)
        summary = session.run(minutes=args.minutes, on_up=up)
    except LinkError as exc:
        raise CliError(f"link: {exc}") from None
    finally:
        if bridge is not None:
            bridge.close()
        log.close()
    for line in log.trouble():
        print(f"run: {line}")
    if summary is not None:
        print(f"run: {summary.visits} visit(s), {summary.greeted} greeted, {summary.fallbacks} fallback(s) in "
              f"{(time.monotonic() - t0) / 60:.1f} min; zone entered -> GREET: {summary.latency_text()}")
    print(f"run: log {log_path} (seagr-host report {log_path})")
    return 0


def _check_venue(args: argparse.Namespace, notes: list[str]) -> list[str]:
    """Problems with the --mqtt options (none without --mqtt: a robot alone)."""
    from ..venue.options import VenueError, config_from_args
    log_path, log_dir, _ = _log_targets(args)
    try:
        cfg = config_from_args(args, robot=True, log_folder=log_dir or (log_path.parent if log_path else None),
                               check_only=True)
    except VenueError as exc:
        return [str(exc)]
    from ..venue.outbox import queue_problem
    if cfg is not None and (problem := queue_problem(cfg.queue_path)) is not None:
        return [problem]
    if cfg is not None and cfg.salt is None:
        notes.append(f"the venue salt {cfg.salt_path} will be created (mode 0600): copy it to every robot of venue {cfg.venue}")
    return []


def _venue_bridge(args: argparse.Namespace, log_path: Path | None, log_dir: Path | None):
    """The venue bridge of --mqtt (None without): connects in the background, never holds up greeting."""
    from ..errors import CliError
    from ..venue.bridge import VenueBridge
    from ..venue.options import VenueError, config_from_args
    folder = log_dir or (log_path.parent if log_path else None)
    try:
        probe = config_from_args(args, robot=True, log_folder=folder, check_only=True)
        if probe is None:
            return None
        cfg = config_from_args(args, robot=True, log_folder=folder)
        assert cfg is not None
        bridge = VenueBridge(cfg, echo=lambda line: print(f"run: {line}", flush=True))
    except VenueError as exc:
        raise CliError(str(exc)) from None
    if probe.salt is None:
        print(f"run: venue salt {cfg.salt_path} created: copy it to every robot of venue {cfg.venue} (--venue-salt)")
    print(f"run: venue {cfg.venue}: robot {cfg.robot}, broker {cfg.url}, records wait in {cfg.queue_path} while it is away")
    return bridge


def _log_targets(args: argparse.Namespace) -> tuple[Path | None, Path | None, Path]:
    """(--log file, --log-dir directory, salt file) as run will use them: logs/ daily when neither is given."""
    from ..records.log import default_salt_path

    log_path = Path(args.log) if args.log else None
    log_dir = Path(args.log_dir) if args.log_dir else (None if log_path else Path("logs"))
    salt = Path(args.log_salt) if args.log_salt else default_salt_path(log_path, log_dir)
    assert salt is not None
    return log_path, log_dir, salt


def _venue_language_notes(lang: str) -> list[str]:
    """A note when the built-in neutral greeting has no phrase in the venue's language."""
    from ..greeting.culture import Catalogue, primary_language
    from ..session.settings import by_name

    neutral = Catalogue.default().cultures[0]
    if primary_language(lang) in neutral.phrases or primary_language(lang) == primary_language(neutral.language):
        return []
    return [f"{by_name('venue_language').label} {lang}: the neutral greeting has no phrase in it; it says "
            f"{neutral.phrase!r} ({neutral.language}) (add one in a --cultures file)"]


def _check_run_paths(args: argparse.Namespace, notes: list[str]) -> list[str]:
    """Problems with what run would write or read besides the inputs and settings: log file and directory, salt, numbers."""
    from ..records.log import LogError, check_log_target, load_salt

    problems = []
    log_path, log_dir, salt = _log_targets(args)
    if log_path is not None and (why := check_log_target(log_path)):
        problems.append(f"--log {log_path}: {why}")
    if log_dir is not None and (why := check_log_target(log_dir, is_dir=True)):
        problems.append(f"--log-dir {log_dir}: {why}")
    if salt.exists() or salt.is_symlink():
        try:
            load_salt(salt)
        except LogError as exc:
            problems.append(f"--log-salt {exc}" if args.log_salt else str(exc))
    elif (why := check_log_target(salt)):
        problems.append(f"--log-salt {salt}: {why}")
    else:
        notes.append(f"the salt {salt} will be created (mode 0600) at the first run")
    if not 0 < args.video_fps <= 240:
        problems.append(f"--video-fps {args.video_fps}: must be above 0 and at most 240")
    if args.minutes is not None and not 0 < args.minutes <= 7 * 24 * 60:
        problems.append(f"--minutes {args.minutes}: must be above 0 (and at most a week)")
    if args.wav:
        wav = Path(args.wav)
        if (wav.exists() and not wav.is_dir()) or (why := check_log_target(wav, is_dir=True)):
            problems.append(f"--wav {wav}: {'not a directory' if wav.exists() and not wav.is_dir() else why}")
    return problems
