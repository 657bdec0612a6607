"""Run SEAGR end to end with no hardware: the firmware simulator, a generated scene (visitors with QR badges walk up, badge-less ones answer the neutral greeting), the real perception, replies replayed from WAVs made now with espeak-ng, speech to WAV files, the log and its timeline PNG."""
from __future__ import annotations

import argparse
import dataclasses
import tempfile

from ..console.options import add_arguments as console_arguments
from ..console.options import hooks_from
from ..paths import cwd_path

HELP = "run SEAGR end to end on its built-in default, no hardware"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Demo options besides its host settings (those come from seagr.session.settings)."""
    parser.add_argument("--firmware", choices=("native", "avr"), default="native",
                        help="native: the firmware core built for the PC (default); avr: the real AVR binary under simavr")
    parser.add_argument("--out", type=cwd_path, default="build/demo",
                        help="folder for the scene, log, WAVs and PNG, relative to the current folder (default build/demo)")
    parser.add_argument("--voice", action="store_true", help="play speech on the audio device instead of writing WAVs")
    parser.add_argument("--no-voice", action="store_true", help="no speech at all")
    parser.add_argument("--short", action="store_true", help="one visitor instead of five")
    console_arguments(parser)


def run(args: argparse.Namespace) -> int:
    """Write the scene, start the simulator, greet every visitor, then print the summary and write the PNG."""
    with tempfile.TemporaryDirectory(prefix="seagr-demo-replies-") as replies:  # made now, gone after: no audio kept
        return _demo(args, replies)


def _demo(args: argparse.Namespace, replies: str) -> int:
    """The demo, its visitors' spoken replies (if any) in the folder replies."""
    from ..board.link import Link, LinkError, describe_hello
    from ..errors import CliError
    from ..records.log import InteractionLog, read_log
    from ..records.report import summarize, table, timeline_png
    from ..session.camera import LatestImage
    from ..session.inputs import load_inputs
    from ..session.perceiver import Perception
    from ..session.session import Session
    from ..session.settings import Settings
    from ..sim.scene import demo_scene, short_scene
    from ..sim.simulator import Simulator, SimulatorError, missing
    from ..speech import Speaker, SpeechError

    if (problem := missing(args.firmware)) is not None:  # before the scene and perception are loaded
        raise CliError(problem)
    settings = Settings.from_args(args)  # checked by seagr.cli
    try:
        hooks = hooks_from(args)  # the operator console, when --console is given
    except ValueError as exc:
        raise CliError(str(exc)) from None
    out = args.out
    stale = _stale_simulator(args.firmware)
    if stale:
        print(f"demo: note: {stale}")
    scene = short_scene() if args.short else demo_scene(replies=True)
    scenario, registry_path = scene.write(out)
    log_path = out / "interaction.jsonl"
    log_path.unlink(missing_ok=True)
    print(f"demo: scene of {len(scene.visitors)} visitor(s), {scene.end_ms / 1000:.1f} s: {scenario}, {registry_path}")
    for v in scene.visitors:
        who = "no badge"
        if v.badge_id:
            who = (f"badge {v.badge_id}, {v.nationality}, prefers {v.preferred_language or '-'}, "
                   f"face analysis {'yes' if v.face_analysis_consent else 'no'}")
        if not v.badge_id and not args.short:
            who += f", answers {v.reply!r} ({v.reply_language})" if v.reply else ", says nothing"
        print(f"  {v.label}: {who} (photo: scikit-image {v.photo})")
    if not args.short:
        try:
            made = scene.write_replies(replies)
            settings = dataclasses.replace(settings, audio=replies)  # each listening window replays the next reply
            print(f"demo: {len(made)} spoken replies made with espeak-ng, replayed in the listening windows")
        except SpeechError as exc:
            print(f"demo: no spoken replies ({exc}): badge-less visitors get the first turn only")
    inputs = load_inputs(str(registry_path), [], settings)
    if inputs.problems:
        raise CliError("the generated scene is invalid:\n" + "\n".join(inputs.problems))
    print("demo: loading perception (BlazeFace, fer emotion model on LiteRT, zxing-cpp badges) ...")
    perception = Perception("blazeface")
    speaker = None
    if not args.no_voice:
        try:
            speaker = Speaker(None if args.voice else out / "speech")
        except SpeechError as exc:
            print(f"demo: speech off: {exc}")
    try:
        sim = Simulator(args.firmware, scenario=scenario, speed=1.0)
    except SimulatorError as exc:
        raise CliError(str(exc)) from None
    print(f"demo: {args.firmware} firmware simulator on {sim.pty}")
    log = InteractionLog(log_path)
    link = Link(sim.pty, reconnect=False)
    images = LatestImage(scene.camera(link.firmware_ms))  # the camera shows the scene at the firmware's time
    try:
        session = Session("demo", link, inputs, log, images=images, perception=perception, speaker=speaker,
                          hooks=hooks, simulator=args.firmware, board=sim)
        def up(hello) -> None:
            """The link is up: say so; with replies to hear, give the board's follow-up window its longest."""
            print(f"demo: link up: {describe_hello(hello)}", flush=True)
            if settings.listening:
                session.orchestrator.spawn(_longest_followup(session.link), "followup-window")
        summary = session.run(until_left=len(scene.visitors), idle_after_s=0.5, on_up=up)
    except LinkError as exc:
        raise CliError(f"link: {exc}") from None
    finally:
        err = sim.stop()
        log.close()
    records = read_log(log_path)
    png = timeline_png(records, out / "timeline.png", title="SEAGR demo: firmware simulator + generated scene")
    print()
    print(table(summarize(records)))
    print()
    for i, d in enumerate(summary.decisions, 1):
        print(f"greeting {i}: {d.selection.gesture_name} for culture {d.selection.culture.key}, "
              f"saying {d.selection.phrase!r} ({d.selection.language}), emotion {d.emotion}, "
              f"alpha {d.affect.alpha:.2f} beta {d.affect.beta:.2f}, tone {d.affect.tone.name.lower()}, "
              f"{d.outcome}" + (f" {d.greet_ms:.0f} ms after zone entered" if d.greet_ms is not None else ""))
    turns = [r for r in records if r.get("kind") in ("reply", "second_turn")]
    reply: dict = {}
    n = 0
    for r in turns:
        if r["kind"] == "reply":
            reply = r
            continue
        n += 1
        heard = (f"heard {reply.get('phrase_id') or reply.get('source')} (confidence {reply.get('confidence', 0):.2f})"
                 if reply.get("source") not in (None, "none") else "heard nothing" if reply.get("rule") == "silence"
                 else f"not understood ({reply.get('rule') or '-'})")
        did = (f"{r['gesture']} for culture {r['culture']}, saying {r['phrase']!r} ({r['phrase_language']}), "
               f"follow-up GREET {r['reply_end_to_greet_ms']:.0f} ms after the reply" if r.get("greet_sent")
               else "no follow-up greeting")
        print(f"second turn {n}: {r['outcome']}: {heard if reply else 'no reply'}; {did}")
        reply = {}
    print(f"zone entered -> GREET sent: {summary.latency_text()}")
    print(f"log: {log_path}   timeline: {png}" + (f"   speech: {out / 'speech'}" if speaker and not args.voice else ""))
    if err:
        print(f"simulator said: {err}")
    if session.board_ended not in (None, 0):
        print(f"demo: FAILED: {sim.exit_text()} before the scene was over")
        return 1
    if session.link_lost:
        print("demo: FAILED: the link to the simulator was lost before the scene was over")
        return 1
    if session.stopped_early and session.board_ended is None and summary.greeted == 0:
        print("demo: ended by the operator before any greeting")
        return 0
    if summary.greeted == 0 and session.operator.latch is not None:
        print("demo: no visitor was greeted: the robot was stopped (STOP)")
        return 0
    if summary.greeted == 0:
        print("demo: FAILED: no visitor was greeted")
        return 1
    return 0


async def _longest_followup(link) -> None:
    """The simulated board takes a visit's follow-up GREET up to followup_ms's most (30 s) after its first greeting:
    on a busy two-core machine the recogniser, sharing the cores with perception, may take longer than its default."""
    from .. import _protocol as P
    longest = P.CONFIG_SPECS[P.ConfigKey.FOLLOWUP_MS].maximum
    await link.config_set(P.ConfigKey.FOLLOWUP_MS, 0, longest)
    print(f"demo: the board takes a follow-up GREET up to {longest / 1000:.0f} s after a visit's first greeting")


def _stale_simulator(firmware: str) -> str | None:
    """A note when the simulator binary in the repository's build folder is older than the firmware it was built from."""
    from ..paths import REPO, stale_note
    from ..sim.simulator import BINARIES
    if REPO is None:
        return None
    sources = [REPO / "firmware" / "arduino" / "lib", REPO / "firmware" / "arduino" / "sim", REPO / "protocol"]
    if firmware == "avr":
        sources = [REPO / "firmware" / "arduino", REPO / "tools" / "simavr", REPO / "protocol"]
    return stale_note(BINARIES[firmware], sources)
