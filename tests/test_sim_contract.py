"""One simulator contract, checked against both programs: seagr-fwsim (the core on the simulated board) and seagr-simavr (the real ELF)."""
from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import serial

from seagr import _protocol as P

ROOT = Path(__file__).resolve().parents[1]
HOST = Path(sys.executable).parent / "seagr-host"
PROGRAMS = {
    "native": [ROOT / "build" / "native" / "seagr-fwsim"],
    "avr": [ROOT / "build" / "avr" / "seagr-simavr", "--elf", ROOT / "build" / "avr" / "seagr.elf"],
}
IDLE_CPU_MAX = 0.05  # of one core, for a board held in reset (no client)


@pytest.fixture(params=sorted(PROGRAMS))
def program(request) -> list[str]:
    """argv of one simulator program; fails (not skips) when make test did not build it."""
    argv = [str(a) for a in PROGRAMS[request.param]]
    missing = [a for a in argv if a.startswith("/") and not Path(a).exists()]
    assert not missing, f"{missing} not built: run make sim firmware"
    return argv


class Proc:
    """A simulator process with line reads that wait at most a given time."""

    def __init__(self, argv: list[str], *args: str, stdin=subprocess.PIPE) -> None:
        self.p = subprocess.Popen([*argv, *args], stdin=stdin, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                  text=True, bufsize=1)
        first = self.p.stdout.readline().split()
        assert len(first) == 2 and first[0] == "PTY" and first[1].startswith("/dev/"), first
        self.pty = first[1]

    def send(self, text: str) -> None:
        """Lines on the control channel."""
        self.p.stdin.write(text)
        self.p.stdin.flush()

    def line(self, timeout_s: float) -> str | None:
        """The next stdout line, or None when none came within timeout_s."""
        ready, _, _ = select.select([self.p.stdout], [], [], timeout_s)
        return self.p.stdout.readline().rstrip("\n") if ready else None

    def lines_until(self, pred, timeout_s: float) -> list[str]:
        """Stdout lines up to and including the first for which pred is true (AssertionError if none in time)."""
        seen, deadline = [], time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            line = self.line(max(0.0, deadline - time.monotonic()))
            if line is None:
                break
            seen.append(line)
            if pred(line):
                return seen
        raise AssertionError(f"no matching line within {timeout_s} s; got {seen[-10:]}")

    def close(self) -> str:
        """SIGTERM, reap, and the program's stderr."""
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGTERM)
        try:
            self.p.wait(10)
        except subprocess.TimeoutExpired:
            self.p.kill()
            self.p.wait()
        if self.p.stdin and not self.p.stdin.closed:
            self.p.stdin.close()
        return self.p.stderr.read()


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process so far (from /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def test_a_board_held_in_reset_is_idle(program):
    """No client: the board waits for the open; CPU seconds over wall seconds stay under 5 % of a core."""
    sim = Proc(program)
    try:
        time.sleep(0.2)
        c0, t0 = cpu_seconds(sim.p.pid), time.monotonic()
        time.sleep(2.0)
        c1, t1 = cpu_seconds(sim.p.pid), time.monotonic()
        share = (c1 - c0) / (t1 - t0)
        assert share <= IDLE_CPU_MAX, f"{Path(program[0]).name} held in reset used {share:.0%} of a core"
    finally:
        sim.close()


def test_commands_before_the_client_connects_apply_after_the_open_reset(program):
    """distance, estop and fault typed while no client has the port take effect from the board's start."""
    sim = Proc(program, "--trace", "--speed", "0")
    try:
        sim.send("distance 1500\nestop open\n")
        assert sim.line(0.5) is None  # accepted: nothing to say
        with serial.Serial(sim.pty, P.BAUD, timeout=0.05):
            lines = sim.lines_until(lambda line: " dist " in line, 10)
        assert lines[-1] == "T 0 dist 1500", lines
    finally:
        sim.close()


def test_a_bad_command_is_answered_at_once(program):
    """ERR comes for the bad line itself, before any later command, held or running."""
    sim = Proc(program, "--speed", "0")
    try:
        sim.send("dance 3\n")
        held = sim.line(2.0)
        assert held is not None and held.startswith("ERR "), held
        with serial.Serial(sim.pty, P.BAUD, timeout=0.05):
            time.sleep(0.2)
            sim.send("walk 100\n")
            running = sim.line(2.0)
            assert running is not None and running.startswith("ERR "), running
    finally:
        sim.close()


def test_end_of_stdin_is_said(program, tmp_path):
    """EOF on stdin: without a scenario the program says it quits and exits 0; with one it says the scenario goes on."""
    sim = Proc(program)
    sim.p.stdin.close()
    assert sim.p.wait(10) == 0
    assert "end of stdin: quitting" in sim.close()
    scenario = tmp_path / "s.txt"
    scenario.write_text("0 distance 1000\n")
    sim = Proc(program, "--scenario", str(scenario))
    try:
        sim.p.stdin.close()
        time.sleep(0.5)
        assert sim.p.poll() is None
    finally:
        err = sim.close()
    assert "end of stdin: the scenario goes on" in err


def running(pid: int) -> bool:
    """Whether a process exists and is not a zombie."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (FileNotFoundError, ProcessLookupError):
        return False


def children(pid: int) -> list[int]:
    """Child process ids of pid (from /proc)."""
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        out += [int(c) for c in (task / "children").read_text().split()]
    return out


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
@pytest.mark.parametrize("firmware", sorted(PROGRAMS))
def test_seagr_host_sim_ends_its_simulator_on_a_signal(firmware, sig, tmp_path):
    """`seagr-host sim --scenario` killed by SIGTERM or SIGINT leaves no simulator running."""
    scenario = tmp_path / "s.txt"
    scenario.write_text("0 distance 1500\n")
    host = subprocess.Popen([str(HOST), "sim", "--firmware", firmware, "--scenario", str(scenario)],
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert host.stdout.readline().startswith("PTY /dev/")
        kids = children(host.pid)
        assert kids, "seagr-host sim started no simulator"
        host.send_signal(sig)
        host.wait(10)
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and any(running(k) for k in kids):
            time.sleep(0.05)
        alive = [k for k in kids if running(k)]
        assert not alive, f"simulator {alive} still running after {sig.name} to seagr-host sim"
    finally:
        if host.poll() is None:
            host.kill()
        host.communicate()
