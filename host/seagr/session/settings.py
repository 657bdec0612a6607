"""The host's settings of one deployment, defined once: each field of Settings is a row of the table that gives its command-line option, default, help, range or choices, validation and README row."""
from __future__ import annotations

import argparse
import re
import typing
from pathlib import Path
from dataclasses import dataclass, field, fields
from typing import Any, Mapping

from .. import _protocol as P
from ..greeting.decide import DEFAULT_EMOTION_THRESHOLD, FACE_POLICIES
from ..greeting.replies import REPLY_THRESHOLD

HOST_TIMEOUT_MARGIN_MS = 400  # GREET goes out at least this long before the board gives up and falls back
MIN_DEADLINE_MS = 150  # below this there is no time to read a badge at all
BOARD_HOST_TIMEOUT_MS: int = P.CONFIG_SPECS[P.ConfigKey.HOST_TIMEOUT_MS].default  # the board's until calibrated
MAX_DEADLINE_MS = BOARD_HOST_TIMEOUT_MS - HOST_TIMEOUT_MARGIN_MS
# run --video-end: what a video, image or folder does at its end (perception.sources.AT_END, which tests/test_settings.py
# checks this against; not imported: the perception stack is heavy)
VIDEO_END = {"hold": "keep showing its last image: a still image stays in view, as a camera's would",
             "loop": "play it again from its first image (a single image is held)",
             "end": "the camera ends; greeting goes on without badges or faces (neutral)"}
LANGUAGE_CODE = r"[A-Za-z]{2,3}([-_][A-Za-z0-9]{2,8})*"  # en, de, pt-BR, zh-Hant
MIC = r"off|default|[0-9]{1,3}"  # --mic: off, the default input, or a PortAudio device index
PATH_TEXT = r"[^\x00-\x1f\x7f]*"  # a path as typed: no control characters (whether it exists is checked too)


@dataclass(frozen=True)
class Spec:
    """What the table says of one setting besides its name, type and default."""

    unit: str  # "ms", "degrees", or "" for a count, a ratio or a word
    help: str  # what it does, one phrase (the option's --help and the README say default and range after it)
    option: str | None = None  # its command-line option; None: set in code only
    commands: tuple[str, ...] = ()  # the subcommands that take the option
    minimum: float | None = None
    maximum: float | None = None
    bounds: str = ""  # why the range is what it is, where it follows from other constants
    choices: Mapping[str, str] | None = None  # each allowed value and what it means
    pattern: str | None = None  # a regular expression the whole value must match
    shape: str = ""  # what pattern allows, in words ("a language code like en")
    metavar: str | None = None


def setting(default: Any, unit: str, help: str, **spec: Any) -> Any:
    """A field of Settings: its default and the rest of its row of the table (Spec's fields)."""
    return field(default=default, metadata={"spec": Spec(unit, help, **spec)})


@dataclass
class Settings:
    """Timing and policy of one deployment: one field per host setting, each a row of the table."""

    badge_window_ms: int = setting(600, "ms", "read the badge for at most this long after zone entered", minimum=1)
    badge_min_votes: int = setting(2, "", "images that must agree on a badge id", minimum=1)
    emotion_images: int = setting(5, "", "images with a face averaged for the emotion", minimum=1)
    greet_deadline_ms: int = setting(
        1000, "ms", "send GREET at most this long after zone entered; the board waits its host_timeout_ms, then "
                    "greets neutrally", option="--greet-deadline-ms", commands=("run",), metavar="MS",
        minimum=MIN_DEADLINE_MS, maximum=MAX_DEADLINE_MS,
        bounds=f"at least MIN_DEADLINE_MS = {MIN_DEADLINE_MS} ms to read a badge, at most the board's default "
               f"host_timeout_ms {BOARD_HOST_TIMEOUT_MS} ms less HOST_TIMEOUT_MARGIN_MS = {HOST_TIMEOUT_MARGIN_MS} ms, "
               f"so that GREET reaches the board before it gives up; a board calibrated to a shorter host_timeout_ms "
               f"cuts the deadline further at link up")
    face_policy: str = setting("consent", "", "face analysis", option="--face-analysis", commands=("run", "demo"),
                               choices=FACE_POLICIES)
    venue_language: str = setting("en", "", "language of the neutral greeting", option="--venue-language",
                                  commands=("run",), pattern=LANGUAGE_CODE, shape="a language code like en, de or pt-BR",
                                  metavar="LANG")
    emotion_threshold: float = setting(DEFAULT_EMOTION_THRESHOLD, "", "least probability the winning coarse emotion "
                                       "category needs, else unknown", option="--threshold", commands=("emotion",),
                                       minimum=0.0, maximum=1.0, metavar="P")
    status_poll_ms: int = setting(200, "ms", "STATUS for the timeline (distance, gate) this often; 0 = never", minimum=0)
    track_settle_ms: int = setting(800, "ms", "a face followed this long without a badge read has none: decide at once",
                                   minimum=0)
    camera_fov_deg: float = setting(60.0, "degrees",  # perception's DEFAULT_FOV_DEG too (tests/test_settings.py)
                                    "camera's horizontal field of view, to match faces to the sonar's distance; "
                                    "measure it with scan --calibrate-fov DIST_M",
                                    option="--camera-fov", commands=("run",), minimum=10.0, maximum=170.0,
                                    metavar="DEG")
    video_end: str = setting("hold", "", "what --video does when its images run out (a camera is reopened instead)",
                             option="--video-end", commands=("run",), choices=VIDEO_END)
    mic: str = setting("off", "", "the microphone that hears a badge-less visitor's reply to the neutral greeting "
                                  "(the second turn): off, default, or a device index (seagr-host doctor lists them)",
                       option="--mic", commands=("run", "listen"), pattern=MIC, shape="off, default or a device index like 2",
                       metavar="N|default|off")
    audio: str = setting("", "", "replay the replies from a WAV file (every listening window) or a folder of them "
                                 "(each window the next, in name order) instead of a microphone: rehearsals and tests",
                         option="--audio", commands=("run",), pattern=PATH_TEXT,
                         shape="a WAV file or a folder of them", metavar="FILE|DIR")
    reply_window_ms: int = setting(3000, "ms", "after the neutral greeting's phrase ends, listen and watch this long "
                                               "for the visitor's reply", option="--reply-window-ms",
                                   commands=("run", "demo"), minimum=500, maximum=10000, metavar="MS")
    reply_threshold: float = setting(REPLY_THRESHOLD, "", "least confidence a reply needs to be answered in its "
                                     "culture, else the warm neutral second phrase (default from make bench-listen)",
                                     option="--reply-threshold", commands=("run", "demo", "listen"), minimum=0.0,
                                     maximum=1.0,
                                     metavar="P")

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> Settings:
        """The settings a subcommand's options give (the table's default for every other one)."""
        given = vars(args)
        return cls(**{s.name: given[s.dest] for s in SETTINGS if s.dest and s.dest in given})

    def check(self) -> list[str]:
        """Problems with these settings, one line each, naming the option (or the field when it has none)."""
        problems = [p for s in SETTINGS if (p := s.problem(getattr(self, s.name))) is not None]
        if not problems and self.badge_window_ms >= self.greet_deadline_ms:
            deadline = by_name("greet_deadline_ms")
            problems.append(f"{deadline.label} {self.greet_deadline_ms}: must be above badge_window_ms "
                            f"({self.badge_window_ms} ms), the longest the badge is read before GREET")
        if not problems and self.audio and not Path(self.audio).exists():
            problems.append(f"{by_name('audio').label} {self.audio}: no such file or folder")
        return problems

    @property
    def listening(self) -> bool:
        """Whether a second turn may hear replies: a microphone, or replayed audio."""
        return self.mic != "off" or bool(self.audio)


@dataclass(frozen=True)
class Setting:
    """One row of the table: a field of Settings with its Spec."""

    name: str
    type: type
    default: Any
    spec: Spec

    @property
    def dest(self) -> str | None:
        """The attribute argparse gives the option's value (None without an option)."""
        return self.spec.option.lstrip("-").replace("-", "_") if self.spec.option else None

    @property
    def label(self) -> str:
        """How a message names the setting: its option, else its field."""
        return self.spec.option or self.name

    def show(self, value: Any) -> str:
        """A value as a person reads it: 60, not 60.0; none for no text."""
        if value == "":
            return "none"
        return str(int(value)) if isinstance(value, float) and value.is_integer() else str(value)

    def show_with_unit(self, value: Any) -> str:
        """A value and the setting's unit: 1000 ms."""
        return self.show(value) + (f" {self.spec.unit}" if self.spec.unit else "")

    def range_text(self, sentence: bool = False) -> str:
        """The allowed values ("150..1100 ms", in a sentence "between 150 and 1100 ms"; "consent, signage, off"; "")."""
        s = self.spec
        if s.choices is not None:
            return ", ".join(s.choices)
        if s.pattern is not None:
            return s.shape
        unit = f" {s.unit}" if s.unit else ""
        if s.minimum is not None and s.maximum is not None:
            if sentence:
                return f"between {self.show(s.minimum)} and {self.show(s.maximum)}{unit}"
            return f"{self.show(s.minimum)}..{self.show(s.maximum)}{unit}"
        if s.minimum is not None:
            return f"at least {self.show(s.minimum)}{unit}"
        if s.maximum is not None:
            return f"at most {self.show(s.maximum)}{unit}"
        return ""

    def help_text(self) -> str:
        """The option's --help: what it does, each choice's meaning, the default and the range."""
        s = self.spec
        text = s.help
        if s.choices is not None:
            text += ": " + "; ".join(f"{k} = {v}" for k, v in s.choices.items())
        default = self.show_with_unit(self.default)
        limits = "" if s.choices is not None else self.range_text()
        return f"{text} (default {default}" + (f"; {limits}" if limits else "") + ")"

    def problem(self, value: Any) -> str | None:
        """Why this value is refused, one line naming the option; None when it is allowed."""
        s = self.spec
        number = self.type in (int, float)
        accepted = (int, float) if self.type is float else (self.type,)
        if isinstance(value, bool) or not isinstance(value, accepted):
            kind = "a whole number" if self.type is int else "a number" if number else "text"
            return f"{self.label} {value!r}: must be {kind}"
        if s.choices is not None and value not in s.choices:
            return f"{self.label} {value!r}: not one of {', '.join(s.choices)}"
        if s.pattern is not None and not re.fullmatch(s.pattern, value):
            return f"{self.label} {value!r}: not {s.shape}"
        if number and not ((s.minimum is None or value >= s.minimum) and (s.maximum is None or value <= s.maximum)):
            why = f": {s.bounds}" if s.bounds else ""
            return f"{self.label} {self.show(value)}: must be {self.range_text(sentence=True)}{why}"
        return None

    def add_to(self, parser: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
        """This setting's option on a subcommand's parser (or a group of it)."""
        assert self.spec.option is not None
        kwargs: dict[str, Any] = {"default": self.default, "help": self.help_text().replace("%", "%%")}
        if self.type is not str:
            kwargs["type"] = self.type
        if self.spec.choices is not None:
            kwargs["choices"] = tuple(self.spec.choices)
        if self.spec.metavar:
            kwargs["metavar"] = self.spec.metavar
        parser.add_argument(self.spec.option, **kwargs)

    def markdown_row(self) -> str:
        """This setting's row of the README's table."""
        s = self.spec
        option = f"`{s.option}` ({', '.join(s.commands)})" if s.option else "in code only"
        meaning = s.help + (": " + "; ".join(f"`{k}` = {v}" for k, v in s.choices.items()) if s.choices else "")
        meaning += f" ({s.bounds})" if s.bounds else ""
        cells = [f"`{self.name}`", option, self.type.__name__, self.show_with_unit(self.default), self.range_text() or "-", meaning]
        return "| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |"


def _table() -> tuple[Setting, ...]:
    """Every field of Settings as a row, in the order they are declared."""
    types = typing.get_type_hints(Settings)
    return tuple(Setting(f.name, types[f.name], f.default, f.metadata["spec"]) for f in fields(Settings))


SETTINGS: tuple[Setting, ...] = _table()


def by_name(name: str) -> Setting:
    """The row of the setting with this field name."""
    return next(s for s in SETTINGS if s.name == name)


def add_options(parser: argparse.ArgumentParser, command: str) -> None:
    """The options of every setting this subcommand takes, as a group of its --help (seagr.cli calls it for each one)."""
    taken = [s for s in SETTINGS if command in s.spec.commands]
    if taken:
        group = parser.add_argument_group("host settings", "the README's table of host settings lists every one")
        for s in taken:
            s.add_to(group)


def markdown_table() -> str:
    """The README's table of host settings."""
    return "\n".join(["| setting | option (subcommands) | type | default | range or choices | meaning |",
                      "|---|---|---|---|---|---|", *(s.markdown_row() for s in SETTINGS)])
