"""The seagr-fwsim process running the core: a scenario drives the sonar and the trace shows the firmware's motion (the process contract both simulators share is tests/test_sim_contract.py's)."""
from __future__ import annotations

import serial

from seagr import _protocol as P
from seagr.sim.simulator import BINARIES, Simulator


def test_scenario_drives_the_sonar_and_trace_shows_servos(tmp_path):
    """A visitor walks in (fallback nod), steps too close (step back within 100 ms) and leaves, from a scenario."""
    assert BINARIES["native"].exists(), "build/native/seagr-fwsim is missing: run make sim"
    scenario = tmp_path / "visit.txt"
    scenario.write_text("# a visitor walks in, is greeted by the fallback, steps too close, leaves\n"
                        "0 distance 3500\n200 walk 1500 300\n3000 distance 300\n3600 distance 3500\n5000 quit\n")
    with Simulator("native", scenario=scenario, speed=0, trace=True) as sim:
        sim.proc.stdin.close()  # the scenario's quit ends the run
        with serial.Serial(sim.pty, P.BAUD, timeout=0.05):
            assert sim.proc.wait(20) == 0, sim.errors
        sim.stop()  # joins the reader: every line is in
        lines = sim.trace()
    servo = [tuple(map(int, (line.split()[1], line.split()[3], line.split()[4]))) for line in lines if " servo " in line]
    dist = [(int(line.split()[1]), int(line.split()[3])) for line in lines if " dist " in line]
    assert dist[0] == (0, 3500) or dist[0][1] == 3500
    assert any(d == 1500 for _, d in dist) and any(d == 300 for _, d in dist)
    head = [us for t, ch, us in servo if ch == P.Servo.HEAD and 500 < t < 3000]
    assert head and max(head) > 1600  # the fallback nod
    torso = [(t, us) for t, ch, us in servo if ch == P.Servo.TORSO and 3000 <= t < 3600]
    assert torso and min(us for _, us in torso) < 1400  # stepped back
    assert torso[0][0] - 3000 <= 100
