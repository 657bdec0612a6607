"""doctor against the firmware simulator over a real pty: nobody in range is fine, no echo and a line stuck high are problems, the hand test at 1 m and the sweep after it, a fault seen during doctor, the e-stop loop (open, intermittent), each servo by pin with the operator answering, the LED legend."""
from __future__ import annotations

import time

import pytest
from hostproc import Host, host

from seagr import _protocol as P
from seagr.sim.simulator import Simulator

pytestmark = pytest.mark.needs_fwsim


def test_nobody_in_range_is_fine():
    """The empty scene: the sensor answers every ping with its out-of-range echo; nobody there is not a fault."""
    with Simulator("native") as sim:
        p = host("doctor", "--port", sim.pty, "--no-sweep")
        assert p.returncode == 0, p.stdout
        assert "doctor: sonar none, none, none, none, none" in p.stdout
        assert "doctor: sonar: nobody in range" in p.stdout and "doctor: ok" in p.stdout
        assert "sensor_fault" not in p.stdout


def test_no_echo_at_all_is_a_problem():
    with Simulator("native", reset_on_open=False) as sim:  # the board runs from launch: faults apply at once
        sim.send("distance 1200")
        sim.send("fault noecho")  # the echo wire unplugged, with a visitor in front
        time.sleep(1.2)
        p = host("doctor", "--port", sim.pty, "--no-sweep")
        assert p.returncode == 1, p.stdout
        assert "doctor: sonar none, none, none, none, none" in p.stdout
        assert "doctor: sonar: no echo: the echo never rises after a ping" in p.stdout
        assert ("PROBLEM: the sonar gives no echo at all (not even the out-of-range one of an empty room): the sensor "
                "is unplugged or dead; check ECHO on D2, TRIG on D4") in p.stdout
        assert "doctor: ok" not in p.stdout


def test_an_echo_line_stuck_high_is_a_problem():
    with Simulator("native", reset_on_open=False) as sim:
        sim.send("fault stuck")
        time.sleep(0.5)
        p = host("doctor", "--port", sim.pty, "--no-sweep")
        assert p.returncode == 1, p.stdout
        assert "doctor: sonar: the echo line is stuck high" in p.stdout
        assert "PROBLEM: the sonar's echo line is stuck high" in p.stdout and "doctor: ok" not in p.stdout


def test_an_old_stuck_episode_does_not_make_a_later_no_echo_stuck():
    """The diagnosis from doctor's first and last STATUS: sonar_stuck counts every episode since the board started,
    so a stuck episode from before doctor says nothing about a fault that began during it (no echo); a stuck episode
    counted during doctor, or a fault already up at the start after one, is stuck; no fault and few misses: nobody."""
    from seagr.commands.doctor import MISSES_NO_ECHO, _sonar_state

    def status(flags: int, stuck: int, timeouts: int) -> P.Status:
        return P.Status(P.GateState.IDLE, flags, 0, 60_000, 0, 0, 0, 0, 0, 0, timeouts, stuck, 0, 0, 0, 0)
    fault = int(P.StatusFlag.SENSOR_FAULT | P.StatusFlag.HOST_ONLINE)
    online = int(P.StatusFlag.HOST_ONLINE)
    assert _sonar_state(P, status(online, 1, 100), status(fault, 1, 130)) == "no echo"
    assert _sonar_state(P, status(online, 1, 100), status(fault, 2, 130)) == "stuck"
    assert _sonar_state(P, status(fault, 1, 100), status(fault, 1, 130)) == "stuck"
    assert _sonar_state(P, status(online, 1, 100), status(online, 1, 100 + MISSES_NO_ECHO)) == "no echo"
    assert _sonar_state(P, status(online, 1, 100), status(online, 1, 100)) == "nobody"


def test_a_hand_at_1_m_then_taken_away_and_the_servo_sweep_is_not_refused():
    """The hand is asked for inside the zone (beyond d_min: no step-back), then to be taken away; the sweep that
    follows runs (the gate is idle again), and doctor is ok. A dead sensor stays a problem, hand or not."""
    with Simulator("native") as sim:
        doc = Host("doctor", "--port", sim.pty, "--hand")
        try:
            doc.wait_for("hold a hand about 1 m in front of the sonar now")
            sim.send("distance 1000")
            doc.wait_for("take your hand away")
            sim.send("distance 0")
            assert doc.finish() == 0, doc.output()
            out = doc.output()
            assert "doctor: the sonar sees your hand at 1000 mm" in out and "doctor: ok" in out
            assert "nods at it on its own after about 1.8 s (doctor sends no greeting)" in out  # said beforehand
            assert "doctor: swept right elbow on D" in out and "refused" not in out and "too_close" not in out
        finally:
            doc.close()
    with Simulator("native", reset_on_open=False) as sim:
        sim.send("fault noecho")
        doc = Host("doctor", "--port", sim.pty, "--no-sweep", "--hand")
        try:
            doc.wait_for("hold a hand about 1 m")
            sim.send("distance 1000")  # the echo wire is off: the hand is not heard
            assert doc.finish() == 1
            assert "PROBLEM: the sonar gives no echo at all, not even from a hand at about 1 m" in doc.output()
        finally:
            doc.close()


def test_a_sonar_fault_during_doctor_is_never_followed_by_ok(tmp_path):
    """The sonar sees a visitor at the start; its echo wire comes off during the servo sweep: the fault flag the
    later STATUS shows is a problem."""
    scenario = tmp_path / "visitor.scn"
    scenario.write_text("0 distance 1200\n")  # there from the board's first ping (a command on stdin would race it)
    with Simulator("native", scenario=scenario, reset_on_open=False) as sim:
        doc = Host("doctor", "--port", sim.pty)
        try:
            doc.wait_for("doctor: watch the head servo")
            sim.send("fault noecho")
            assert doc.finish() == 1, doc.output()
            out = doc.output()
            assert "doctor: sonar 1200 mm" in out and "PROBLEM: the sonar was in fault during the check" in out
            assert "doctor: ok" not in out
        finally:
            doc.close()


def test_an_intermittent_e_stop_loop_is_a_wiring_problem(tmp_path):
    """The loop open 9 ms in every 50 ms (never a trip): doctor names the e-stop wiring."""
    scenario = tmp_path / "glitch.scn"
    scenario.write_text("0 distance 1200\n" + "".join(f"{t} estop open\n{t + 9} estop closed\n"
                                                      for t in range(100, 3000, 50)))
    with Simulator("native", scenario=scenario, reset_on_open=False) as sim:
        time.sleep(0.5)
        p = host("doctor", "--port", sim.pty, "--no-sweep")
        assert p.returncode == 1, p.stdout
        assert "estop_wiring" in p.stdout  # the flags line
        assert "PROBLEM: the e-stop loop on D7 opens briefly now and then (estop_wiring)" in p.stdout
        assert "doctor: e-stop loop on D7: closed" in p.stdout and "doctor: ok" not in p.stdout


def test_the_e_stop_loop_is_reported():
    with Simulator("native", estop="open", reset_on_open=False) as sim:
        sim.send("distance 1200")
        p = host("doctor", "--port", sim.pty)
        assert p.returncode == 1
        assert "doctor: e-stop loop on D7: OPEN (the robot is stopped)" in p.stdout
        assert "PROBLEM: the e-stop loop on D7 is open" in p.stdout and "servo check skipped" in p.stdout
    with Simulator("native", reset_on_open=False) as sim:
        sim.send("distance 1200")
        p = host("doctor", "--port", sim.pty, "--no-sweep")
        assert p.returncode == 0, p.stdout
        assert "doctor: e-stop loop on D7: closed" in p.stdout


def test_each_servo_is_named_by_pin_and_the_led_legend_is_printed():
    with Simulator("native", trace=True, reset_on_open=False) as sim:
        sim.send("distance 1200")
        p = host("doctor", "--port", sim.pty)
        assert p.returncode == 0, p.stdout
        for name, servo in (("head", P.Servo.HEAD), ("torso", P.Servo.TORSO), ("left shoulder", P.Servo.LEFT_SHOULDER),
                            ("right shoulder", P.Servo.RIGHT_SHOULDER), ("right elbow", P.Servo.RIGHT_ELBOW)):
            pin = P.SERVO_PINS[servo]
            assert f"doctor: watch the {name} servo on D{pin}: it moves" in p.stdout
            assert f"doctor: swept {name} on D{pin}:" in p.stdout
        assert "the status LED on D13:" in p.stdout and "10 Hz" in p.stdout and "a blip every 2 s" in p.stdout
        moved = {int(x.split()[3]) for x in sim.trace() if x.startswith("T ") and x.split()[2] == "servo"
                 and int(x.split()[4]) != 1500}
        assert moved == {0, 1, 2, 3, 4}, "every joint moved, the base did not"


def test_on_a_terminal_the_operator_says_which_servo_did_not_move():
    with Simulator("native", reset_on_open=False) as sim:
        sim.send("distance 1200")
        doc = Host("doctor", "--port", sim.pty, tty=True)
        try:
            for name, answer in (("head", "y"), ("torso", "n"), ("left shoulder", "y"), ("right shoulder", "y"),
                                 ("right elbow", "y")):
                doc.wait_for(f"did the {name} on D")
                doc.key(answer + "\n")
                time.sleep(0.1)
            assert doc.finish() == 1
            assert "PROBLEM: the torso servo on D10 did not move: check its signal wire on D10" in doc.output()
            assert doc.output().count("PROBLEM") == 1
        finally:
            doc.close()


def test_the_readme_shows_the_same_led_legend():
    from pathlib import Path

    from seagr.commands.doctor import LED_LEGEND
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8")
    rows = [line.strip("|").split("|") for line in readme.splitlines() if line.startswith("| ")]
    table = {a.strip(): b.strip().replace("`", "") for a, b, *_ in rows}
    for blink, meaning in LED_LEGEND:
        assert table.get(blink) == meaning, blink


def test_doctor_reports_the_microphone():
    """Real PortAudio on this machine (it has no input device): doctor says the PortAudio version and that there is no
    input device (a note: greeting works without one); --mic-level on a microphone that is not there is a problem."""
    pytest.importorskip("sounddevice")
    with Simulator("native") as sim:
        p = host("doctor", "--port", sim.pty, "--no-sweep")
        assert p.returncode == 0, p.stdout
        assert "doctor: microphone: PortAudio V19" in p.stdout
        line = next(x for x in p.stdout.splitlines() if x.startswith("doctor: microphone:"))
        assert "input device" in line and "Traceback" not in p.stdout
        if "no input device" not in line:
            return  # a machine with a sound card: its devices are listed; the level check needs someone to speak
        p = host("doctor", "--port", sim.pty, "--no-sweep", "--mic-level", "default")
        assert p.returncode == 1, p.stdout
        assert ("PROBLEM: microphone default: PortAudio finds no input device (is a microphone plugged in? "
                "seagr-host doctor lists them)") in p.stdout
