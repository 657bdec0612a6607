"""Say a phrase with espeak-ng as SEAGR would: a culture's greeting or any text, in a language and a tone."""
from __future__ import annotations

import argparse

HELP = "speak a phrase or a culture's greeting (espeak-ng), to the audio device or a WAV file"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of say."""
    parser.add_argument("text", nargs="?", help="what to say (default: the culture's phrase)")
    parser.add_argument("--culture", help="a culture key or id of the catalogue (japan, india, ...)")
    parser.add_argument("--language", help="language of the text, or the preferred language for --culture")
    parser.add_argument("--tone", choices=("normal", "softened"), default="normal")
    parser.add_argument("--cultures", action="append", default=[], metavar="FILE", help="user catalogue file(s)")
    out = parser.add_mutually_exclusive_group()
    out.add_argument("--wav", metavar="FILE|DIR", help="write a WAV file instead of playing: FILE, or DIR/say.wav "
                                                       "for a folder (a name ending in / is a folder, made if need be)")
    out.add_argument("--no-voice", action="store_true",
                     help="no sound: print the text, language and espeak-ng voice it would use")


def run(args: argparse.Namespace) -> int:
    """Speak, or write the WAV."""
    from pathlib import Path

    from .. import _protocol as P
    from ..errors import CliError
    from ..greeting.culture import CatalogueError, load_catalogue
    from ..speech import Speaker, SpeechError

    text, language = args.text, args.language
    if args.culture is not None:
        try:
            cat = load_catalogue(args.cultures)
        except CatalogueError as exc:
            raise CliError(str(exc)) from None
        ref = int(args.culture) if args.culture.isdigit() else args.culture
        culture = cat.find_culture(ref)
        if culture is None:
            raise CliError(f"unknown culture {args.culture!r} (one of {', '.join(c.key for c in cat.cultures.values())})")
        if text is None:
            text, language = culture.phrase_for(language)
    if not text:
        raise CliError("give the text to say, or --culture")
    tone = P.Tone.SOFTENED if args.tone == "softened" else P.Tone.NORMAL
    if args.no_voice:
        from ..speech import voice_for
        print(f"say: {text!r} in voice {voice_for(language)}, {args.tone}: not spoken (--no-voice)")
        return 0
    try:
        if args.wav:
            wav = Path(args.wav)
            if wav.is_dir() or args.wav.endswith("/"):
                wav = wav / "say.wav"
            try:
                wav.parent.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise CliError(f"--wav {args.wav}: cannot make the folder {wav.parent}: {exc.strerror}") from None
            u = Speaker(wav.parent).synthesize(text, language, tone, wav)
            print(f"say: {text!r} in voice {u.voice}, {args.tone}: {u.audio_s:.2f} s written to {wav} "
                  f"(synthesised in {u.synth_ms:.0f} ms)")
        else:
            u = Speaker().say(text, language, tone)
            print(f"say: {text!r} in voice {u.voice}, {args.tone}: {u.audio_s:.2f} s played")
    except SpeechError as exc:
        raise CliError(str(exc)) from None
    return 0
