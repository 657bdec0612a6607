"""calibrate against the firmware simulator over a real pty: refusals name the board's range, unsaved values are said to be lost at the next open (and are), --to/--from, jogging one joint."""
from __future__ import annotations

import json
import os

import pytest
from hostproc import Host, host

from seagr import _protocol as P
from seagr.board.blocking import BlockingLink as Link
from seagr.sim.simulator import Simulator

pytestmark = pytest.mark.needs_fwsim
NOT_SAVED = "NOT SAVED: these values last only until the next port open"


def config(port: str, key: P.ConfigKey, index: int = 0) -> int:
    """One value read over a fresh link (which, on a simulator that resets on open, reboots the board first)."""
    link = Link(port, reconnect=False)
    try:
        link.open()
        return link.config_get(key, index)
    finally:
        link.close()


def head_pulses(sim: Simulator) -> list[int]:
    """Every head pulse the simulator traced."""
    return [int(x.split()[4]) for x in sim.trace() if x.startswith("T ") and x.split()[2:4] == ["servo", "0"]]


def test_a_refusal_names_the_range_the_board_accepts():
    with Simulator("native") as sim:
        p = host("calibrate", "--port", sim.pty, "--set", "d_min_mm=5000")
        assert p.returncode == 2 and "refused: d_min_mm=5000: the board allows 100..3000 mm" in p.stderr, p.stderr
        lo, hi = P.CONFIG_SPECS[P.ConfigKey.D_MIN_MM].minimum, P.CONFIG_SPECS[P.ConfigKey.D_MIN_MM].maximum
        assert f"{lo}..{hi}" in p.stderr, "the generated limits"
        p = host("calibrate", "--port", sim.pty, "--set", "d_min_mm=3000")
        assert p.returncode == 2, p.stdout
        assert "refused: d_min_mm=3000: the board allows 100..2349 mm now (d_min_mm + hysteresis_mm must stay below d_max_mm" in p.stderr
        p = host("calibrate", "--port", sim.pty, "--set", "servo_min_us:head=1600")
        assert p.returncode == 2 and "the board allows 500..1500 us now (min <= neutral <= max" in p.stderr, p.stderr
        p = host("calibrate", "--port", sim.pty, "--set", "servo_direction:head=0")
        assert p.returncode == 2 and "the board allows -1 or 1" in p.stderr, p.stderr


def test_unsaved_values_are_said_to_be_lost_at_the_next_open_and_saved_ones_stay():
    with Simulator("native") as sim:
        p = host("calibrate", "--port", sim.pty, "--set", "d_min_mm=700")
        assert p.returncode == 0 and "calibrate: d_min_mm = 700" in p.stdout and NOT_SAVED in p.stdout
        assert config(sim.pty, P.ConfigKey.D_MIN_MM) == 500, "the open reset the board: the value is gone, as said"
        p = host("calibrate", "--port", sim.pty, "--set", "d_min_mm=650", "--save")
        assert p.returncode == 0 and "saved to EEPROM" in p.stdout and NOT_SAVED not in p.stdout
        assert config(sim.pty, P.ConfigKey.D_MIN_MM) == 650
        p = host("calibrate", "--port", sim.pty)
        assert p.returncode == 0 and NOT_SAVED not in p.stdout, "reading changes nothing"


def test_from_restores_a_to_backup_whatever_order_its_values_need(tmp_path):
    backup = tmp_path / "head.json"
    with Simulator("native", reset_on_open=False) as sim:
        p = host("calibrate", "--port", sim.pty, "--set", "servo_max_us:head=2300", "--set", "servo_neutral_us:head=1900",
                 "--set", "servo_min_us:head=1700", "--set", "servo_direction:torso=-1", "--to", backup)
        assert p.returncode == 0, p.stderr
        assert json.loads(backup.read_text())["servo_min_us:head"] == 1700
        p = host("calibrate", "--port", sim.pty, "--defaults")
        assert p.returncode == 0 and config(sim.pty, P.ConfigKey.SERVO_MIN_US, P.Servo.HEAD) == 800
        p = host("calibrate", "--port", sim.pty, "--from", backup, "--save")
        assert p.returncode == 0, p.stdout + p.stderr
        assert f"restored 4 value(s) from {backup}" in p.stdout
        assert [config(sim.pty, k, P.Servo.HEAD) for k in (P.ConfigKey.SERVO_MIN_US, P.ConfigKey.SERVO_NEUTRAL_US,
                                                          P.ConfigKey.SERVO_MAX_US)] == [1700, 1900, 2300]
        assert config(sim.pty, P.ConfigKey.SERVO_DIRECTION, P.Servo.TORSO) == -1
    bad = tmp_path / "bad.json"
    bad.write_text('{\n  "d_min_mm": 600,\n  "nose_us:head": 1500\n}\n', encoding="utf-8")
    p = host("calibrate", "--port", "/dev/null", "--from", bad)
    assert p.returncode == 2 and f"{bad}:3: 'nose_us:head=1500': unknown key 'nose_us'" in p.stderr, p.stderr
    bad.write_text('{"d_min_mm": 600,\n "d_max_mm": }\n', encoding="utf-8")
    p = host("calibrate", "--port", "/dev/null", "--from", bad)
    assert p.returncode == 2 and f"{bad}:2: not JSON" in p.stderr, p.stderr
    bad.write_text("[" * 100_000 + "]" * 100_000, encoding="utf-8")
    p = host("calibrate", "--port", "/dev/null", "--from", bad)
    assert p.returncode == 2 and f"{bad}:1: not a --to backup: nested too deep" in p.stderr, p.stderr
    assert "Traceback" not in p.stderr
    bad.write_text('{"d_min_mm": 600,\n "d_max_mm": ' + "9" * 5000 + "}\n", encoding="utf-8")
    p = host("calibrate", "--port", "/dev/null", "--from", bad)
    assert p.returncode == 2 and f"{bad}:2: not a --to backup: Exceeds the limit" in p.stderr, p.stderr


def test_jog_to_a_pulse_in_small_steps_and_store_it():
    with Simulator("native", reset_on_open=False, trace=True) as sim:
        p = host("calibrate", "--port", sim.pty, "--jog", "head=1650", "--store", "max")
        assert p.returncode == 0, p.stdout + p.stderr
        assert "jogging head on D9 (neutral 1500, limits 800..2200 us); watch it" in p.stdout
        assert "head max = 1650 us stored (neutral 1500, limits 800..1650 us)" in p.stdout and NOT_SAVED in p.stdout
        pulses = head_pulses(sim)
        assert max(pulses) == 1650 and pulses[-1] == 1500, "there and back to neutral"
        steps = [abs(b - a) for a, b in zip(pulses, pulses[1:])]
        assert max(steps) <= P.CONFIG_SPECS[P.ConfigKey.SLEW_US_PER_PERIOD].default
        assert config(sim.pty, P.ConfigKey.SERVO_MAX_US, P.Servo.HEAD) == 1650
        p = host("calibrate", "--port", sim.pty, "--jog", "head=1700")
        assert p.returncode == 2 and "outside its calibrated limits 800..1650 us" in p.stderr
        p = host("calibrate", "--port", sim.pty, "--jog", "base=1500")
        assert p.returncode == 2 and "the base is a drive" in p.stderr
        p = host("calibrate", "--port", sim.pty, "--jog", "torso")
        assert p.returncode == 2 and "needs a terminal" in p.stderr


def test_jog_keys_on_a_terminal_step_and_store_the_neutral():
    with Simulator("native", reset_on_open=False, trace=True) as sim:
        cal = Host("calibrate", "--port", sim.pty, "--jog", "torso", tty=True)
        try:
            cal.wait_for("q = done")
            for _ in range(3):
                cal.key("+")
            cal.wait_for("torso at 1530 us")
            cal.key("[")
            cal.wait_for("torso at 1480 us")
            cal.key("n")
            cal.wait_for("torso neutral = 1480 us stored")
            cal.key("q")
            assert cal.finish() == 0
            assert "torso back at its neutral 1480 us" in cal.output() and NOT_SAVED in cal.output()
        finally:
            cal.close()
        assert config(sim.pty, P.ConfigKey.SERVO_NEUTRAL_US, P.Servo.TORSO) == 1480


def test_to_a_full_disk_or_a_folder_ends_in_one_line(tmp_path):
    p = host("calibrate", "--port", "/dev/null", "--to", tmp_path)  # refused before the port is opened
    assert p.returncode == 2 and p.stderr.strip() == (f"seagr-host calibrate: --to {tmp_path}: is a directory; give a "
                                                      f"file name (e.g. {tmp_path / 'config.json'})"), p.stderr
    fifo = tmp_path / "fifo.json"
    os.mkfifo(fifo)
    p = host("calibrate", "--port", "/dev/null", "--to", fifo)
    assert p.returncode == 2 and p.stderr.strip() == f"seagr-host calibrate: --to {fifo}: is a FIFO, not a regular file (give a file)"
    with Simulator("native", reset_on_open=False) as sim:
        p = host("calibrate", "--port", sim.pty, "--to", "/dev/full")
    assert p.returncode == 2 and "d_min_mm" in p.stdout, p.stdout + p.stderr
    assert p.stderr.strip() == "seagr-host calibrate: --to /dev/full: cannot write: No space left on device", p.stderr
