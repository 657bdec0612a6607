"""The seagr-fwsim process running the core: a scenario drives the sonar and the trace shows the firmware's motion (the process contract both simulators share is tests/test_sim_contract.py's)."""
from __future__ import annotations

import subprocess
from pathlib import Path

import serial

from seagr import _protocol as P

FWSIM = Path(__file__).resolve().parent.parent / "build" / "native" / "seagr-fwsim"


def start(*args: str, stdin=subprocess.PIPE) -> tuple[subprocess.Popen, str]:
    """Start seagr-fwsim; the process and its pty."""
    assert FWSIM.exists(), "build/native/seagr-fwsim is missing: run make sim"
    proc = subprocess.Popen([str(FWSIM), *args], stdin=stdin, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    first = proc.stdout.readline()
    assert first.startswith("PTY /dev/"), first
    return proc, first.split()[1]


def test_scenario_drives_the_sonar_and_trace_shows_servos(tmp_path):
    """A visitor walks in (fallback nod), steps too close (step back within 100 ms) and leaves, from a scenario."""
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
