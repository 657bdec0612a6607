"""The host settings are defined once: every option, default, help, run --check refusal and README row comes from the table in seagr.session.settings."""
from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import pytest

from seagr import _protocol as P
from seagr.cli import build_parser, main
from seagr.session.settings import (HOST_TIMEOUT_MARGIN_MS, MAX_DEADLINE_MS, MIN_DEADLINE_MS, SETTINGS, Settings,
                                    by_name, markdown_table)

ROOT = Path(__file__).resolve().parent.parent
WITH_OPTION = [s for s in SETTINGS if s.spec.option]
PAIRS = [(s, c) for s in WITH_OPTION for c in s.spec.commands]


def subparsers() -> dict[str, argparse.ArgumentParser]:
    """Every subcommand's parser, by name."""
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def option_action(parser: argparse.ArgumentParser, option: str) -> argparse.Action | None:
    """The action of this option string on the parser, or None."""
    return next((a for a in parser._actions if option in a.option_strings), None)


def out_of_range(s) -> list:
    """Values of this setting its table row refuses: past each bound, outside the choices, off the pattern."""
    sp = s.spec
    if sp.choices is not None:
        return ["nowhere"]
    if sp.pattern is not None:
        return ["not a value!"]
    step = 1 if s.type is int else 0.5
    return ([sp.minimum - step] if sp.minimum is not None else []) + ([sp.maximum + step] if sp.maximum is not None else [])


def cli(capsys, *argv) -> tuple[int, list[str]]:
    """seagr-host in this process: (exit status, the lines of stdout and stderr); argparse's refusals included."""
    try:
        rc = main([str(a) for a in argv])
    except SystemExit as exc:
        rc = int(exc.code or 0)
    out = capsys.readouterr()
    return rc, (out.out + out.err).splitlines()


def run_check(capsys, tmp_path, *extra) -> tuple[int, list[str]]:
    """run --check with a valid log folder, WAV speech and one video frame: only what extra gives can be wrong."""
    import cv2
    import numpy as np
    frames = tmp_path / "frames"
    frames.mkdir(exist_ok=True)
    cv2.imwrite(str(frames / "f.jpg"), np.zeros((48, 64, 3), np.uint8))
    return cli(capsys, "run", "--check", "--log-dir", tmp_path / "logs", "--wav", tmp_path / "speech", "--video", frames,
               *extra)


def test_every_setting_has_its_option_in_each_subcommand_that_takes_it_and_no_other():
    parsers = subparsers()
    assert PAIRS, "the table names no option"
    for s in WITH_OPTION:
        assert set(s.spec.commands) <= set(parsers), (s.name, s.spec.commands)
        for name, parser in parsers.items():
            action = option_action(parser, s.spec.option)
            if name not in s.spec.commands:
                assert action is None, f"{name} has {s.spec.option} but the table does not say so"
                continue
            assert action is not None, f"{name} lacks {s.spec.option}"
            assert action.default == s.default and type(action.default) is s.type, (name, s.name, action.default)
            assert action.help == s.help_text() and s.show_with_unit(s.default) in action.help, (name, action.help)
            assert tuple(action.choices or ()) == tuple(s.spec.choices or ()), (name, s.name)


def test_settings_from_the_options_are_the_tables_defaults():
    parsers = subparsers()
    for name in {c for _, c in PAIRS}:
        args = parsers[name].parse_args([])
        assert Settings.from_args(args) == Settings(), name
    args = parsers["run"].parse_args(["--greet-deadline-ms", "900", "--camera-fov", "72.5", "--face-analysis", "off"])
    got = Settings.from_args(args)
    assert (got.greet_deadline_ms, got.camera_fov_deg, got.face_policy) == (900, 72.5, "off")


def test_the_defaults_pass_and_every_row_is_complete():
    assert Settings().check() == []
    for s in SETTINGS:
        assert s.spec.help and s.problem(s.default) is None, s.name
        assert s.spec.choices is not None or s.spec.pattern is not None or s.range_text(), f"{s.name} has no range"


@pytest.mark.parametrize("setting", SETTINGS, ids=[s.name for s in SETTINGS])
def test_an_out_of_range_value_is_one_line_naming_the_setting(setting):
    for bad in out_of_range(setting) + [object(), True]:
        problems = Settings(**{setting.name: bad}).check()
        assert len(problems) == 1 and "\n" not in problems[0], problems
        assert problems[0].startswith(f"{setting.label} "), problems


@pytest.mark.parametrize("setting,command", PAIRS, ids=[f"{c} {s.spec.option}" for s, c in PAIRS])
def test_an_out_of_range_option_is_refused_by_its_subcommand(capsys, tmp_path, setting, command):
    """run refuses in run --check (one problem, rc 1); the others before they start (rc 2); argparse refuses a choice."""
    for bad in out_of_range(setting):
        text = setting.show(bad) if isinstance(bad, float) else str(bad)
        if command == "run":
            rc, lines = run_check(capsys, tmp_path, setting.spec.option, text)
        else:
            rc, lines = cli(capsys, command, setting.spec.option, text)
        named = [line for line in lines if setting.spec.option in line and not line.startswith(("usage:", " "))]
        assert len(named) == 1, lines
        assert str(tmp_path) not in named[0] and "Traceback" not in "\n".join(lines), lines
        if setting.spec.choices is not None:
            assert rc == 2 and "invalid choice" in named[0], lines
        elif command == "run":
            assert rc == 1 and "run --check: 1 problem(s)" in lines, lines
        else:
            assert rc == 2, lines


def test_the_greet_deadline_bound_follows_from_the_boards_timeout_and_the_margin(capsys, tmp_path):
    assert MAX_DEADLINE_MS == P.CONFIG_SPECS[P.ConfigKey.HOST_TIMEOUT_MS].default - HOST_TIMEOUT_MARGIN_MS
    deadline = by_name("greet_deadline_ms")
    assert (deadline.spec.minimum, deadline.spec.maximum) == (MIN_DEADLINE_MS, MAX_DEADLINE_MS)
    rc, lines = run_check(capsys, tmp_path, "--greet-deadline-ms", MAX_DEADLINE_MS + 200)
    (line,) = [line for line in lines if "--greet-deadline-ms" in line]
    assert rc == 1 and line.startswith(f"--greet-deadline-ms {MAX_DEADLINE_MS + 200}: must be between "
                                       f"{MIN_DEADLINE_MS} and {MAX_DEADLINE_MS} ms"), line
    assert "HOST_TIMEOUT_MARGIN_MS" in line and "host_timeout_ms" in line, line
    rc, lines = run_check(capsys, tmp_path, "--greet-deadline-ms", MAX_DEADLINE_MS)
    assert rc == 0 and any(line.startswith("run --check: ok") for line in lines), lines


def test_a_deadline_inside_the_badge_window_is_refused_naming_the_option():
    (problem,) = Settings(greet_deadline_ms=500).check()
    assert problem.startswith("--greet-deadline-ms 500: must be above badge_window_ms (600 ms)"), problem


def test_the_lower_layers_use_the_tables_values():
    from seagr.greeting.decide import DEFAULT_EMOTION_THRESHOLD, FACE_POLICIES
    from seagr.perception import DEFAULT_FOV_DEG, DEFAULT_THRESHOLD
    assert Settings().emotion_threshold == DEFAULT_EMOTION_THRESHOLD == DEFAULT_THRESHOLD
    assert by_name("face_policy").spec.choices is FACE_POLICIES
    # perception's library default (its package imports OpenCV, too heavy for --help to read it from)
    assert Settings().camera_fov_deg == DEFAULT_FOV_DEG
    from seagr.perception.sources import AT_END
    assert tuple(by_name("video_end").spec.choices) == AT_END


def test_the_readme_table_is_what_the_generator_writes():
    assert markdown_table() in (ROOT / "README.md").read_text(encoding="utf-8")
    p = subprocess.run([sys.executable, str(ROOT / "tools" / "gen_settings.py"), "--check"], capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 0, p.stderr
