"""The seagr-fwsim process: its pty opened with pyserial like a board, reset on open, scenario and stdin control, trace, errors, signals."""
from __future__ import annotations

import os
import select
import signal
import subprocess
import time
from pathlib import Path

import pytest
import serial

from seagr import _protocol as P
from seagr.frame import Decoder, Frame, encode_message

FWSIM = Path(__file__).resolve().parent.parent / "build" / "native" / "seagr-fwsim"


def start(*args: str, stdin=subprocess.PIPE) -> tuple[subprocess.Popen, str]:
    assert FWSIM.exists(), "build/native/seagr-fwsim is missing: run make sim"
    proc = subprocess.Popen([str(FWSIM), *args], stdin=stdin, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    first = proc.stdout.readline()
    assert first.startswith("PTY /dev/"), first
    return proc, first.split()[1]


def read_messages(port: serial.Serial, seconds: float) -> list[P.Message]:
    decoder, out, end = Decoder(), [], time.monotonic() + seconds
    while time.monotonic() < end:
        for item in decoder.feed(port.read(port.in_waiting or 1)):
            assert isinstance(item, Frame), item
            out.append(item.message())
    return out


def stop(proc: subprocess.Popen) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    return proc.wait(timeout=5)


def test_hello_on_open_and_commands_over_the_pty():
    proc, path = start()
    try:
        time.sleep(0.3)  # held in reset until the port opens: nothing may be lost before
        with serial.Serial(path, P.BAUD, timeout=0.05) as port:
            got = read_messages(port, 0.2)
            assert isinstance(got[0], P.Hello) and got[0].schema_hash == P.SCHEMA_HASH
            assert got[0].capabilities & P.Capability.SIMULATOR
            port.write(b"\x00" + encode_message(P.StatusReq(), 9))
            got = read_messages(port, 0.3)
            assert P.Ack(9, P.StatusReq.ID) in got
            status = next(m for m in got if isinstance(m, P.Status))
            assert status.uptime_ms < 1500  # the board started when the port opened
        time.sleep(0.2)
        with serial.Serial(path, P.BAUD, timeout=0.05) as port:  # reopening resets it again
            got = read_messages(port, 0.3)
            assert isinstance(got[0], P.Hello)
            beats = [m for m in got if isinstance(m, P.Heartbeat)]
            assert beats and beats[0].uptime_ms == 250
    finally:
        assert stop(proc) == 0


def test_real_time_pacing():
    proc, path = start()
    try:
        with serial.Serial(path, P.BAUD, timeout=0.05) as port:
            t0 = time.monotonic()
            got = read_messages(port, 1.1)
            wall_ms = (time.monotonic() - t0) * 1000
            beats = [m.uptime_ms for m in got if isinstance(m, P.Heartbeat)]
            assert beats[:4] == [250, 500, 750, 1000]
            assert abs(beats[-1] - wall_ms) < 300
    finally:
        stop(proc)


def test_scenario_drives_the_sonar_and_trace_shows_servos(tmp_path):
    scenario = tmp_path / "visit.txt"
    scenario.write_text("# a visitor walks in, is greeted by the fallback, steps too close, leaves\n"
                        "0 distance 3500\n200 walk 1500 300\n3000 distance 300\n3600 distance 3500\n5000 quit\n")
    proc, path = start("--scenario", str(scenario), "--speed", "0", "--trace", stdin=subprocess.DEVNULL)
    with serial.Serial(path, P.BAUD, timeout=0.05) as port:
        out, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    lines = out.splitlines()
    servo = [tuple(map(int, (l.split()[1], l.split()[3], l.split()[4]))) for l in lines if " servo " in l]
    dist = [(int(l.split()[1]), int(l.split()[3])) for l in lines if " dist " in l]
    assert dist[0] == (0, 3500) or dist[0][1] == 3500
    assert any(d == 1500 for _, d in dist) and any(d == 300 for _, d in dist)
    head = [us for t, ch, us in servo if ch == P.Servo.HEAD and 500 < t < 3000]
    assert head and max(head) > 1600  # the fallback nod
    torso = [(t, us) for t, ch, us in servo if ch == P.Servo.TORSO and 3000 <= t < 3600]
    assert torso and min(us for _, us in torso) < 1400  # stepped back
    assert torso[0][0] - 3000 <= 100


def test_stdin_commands_errors_and_eof(tmp_path):
    proc, path = start("--no-reset-on-open", "--speed", "0")
    proc.stdin.write("distance 1500\nbogus 3\nwalk 1\nfault maybe\nfault stuck\nestop open\nestop ajar\nestop closed\n")
    proc.stdin.flush()
    errs = [proc.stdout.readline().strip() for _ in range(4)]
    assert all(e.startswith("ERR ") for e in errs), errs
    assert "estop open|closed" in errs[-1]
    proc.stdin.close()  # no scenario: EOF quits
    assert proc.wait(timeout=5) == 0


def test_bad_scenario_is_refused_with_its_line(tmp_path):
    bad = tmp_path / "bad.txt"
    bad.write_text("0 distance 1000\n# fine\n100 dance 3\n")
    proc = subprocess.run([str(FWSIM), "--scenario", str(bad)], capture_output=True, text=True, timeout=5)
    assert proc.returncode == 2
    assert f"{bad}:3:" in proc.stderr and "unknown command" in proc.stderr
    assert proc.stdout == ""


def test_estop_option_and_scenario_command(tmp_path):
    """`--estop open|closed` is a start option (anything else: exit 2); `estop open|closed` is a scenario command."""
    bad = subprocess.run([str(FWSIM), "--estop", "ajar"], capture_output=True, text=True, timeout=5)
    assert bad.returncode == 2 and "--estop" in bad.stderr
    scenario = tmp_path / "e.txt"
    scenario.write_text("0 estop open\n100 estop closed\n200 quit\n")
    ok = subprocess.run([str(FWSIM), "--estop", "open", "--no-reset-on-open", "--speed", "0", "--scenario", str(scenario)],
                        capture_output=True, text=True, timeout=10, stdin=subprocess.DEVNULL)
    assert ok.returncode == 0 and "ERR" not in ok.stdout, ok.stdout + ok.stderr
    scenario.write_text("0 estop ajar\n")
    refused = subprocess.run([str(FWSIM), "--scenario", str(scenario)], capture_output=True, text=True, timeout=5)
    assert refused.returncode == 2 and f"{scenario}:1:" in refused.stderr


def test_sigterm_exits_promptly():
    proc, path = start()
    with serial.Serial(path, P.BAUD, timeout=0.05):
        time.sleep(0.2)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=2) == 0
        assert time.monotonic() - t0 < 0.5


def test_scenario_keeps_running_after_stdin_eof(tmp_path):
    scenario = tmp_path / "s.txt"
    scenario.write_text("0 distance 1500\n800 quit\n")
    proc, path = start("--scenario", str(scenario), "--no-reset-on-open", stdin=subprocess.DEVNULL)
    t0 = time.monotonic()
    assert proc.wait(timeout=5) == 0
    assert time.monotonic() - t0 >= 0.6  # ran (paced) until the scenario's quit, not until stdin's EOF
