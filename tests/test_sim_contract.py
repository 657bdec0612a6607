"""One simulator contract, checked against both programs: seagr-fwsim (the core on the simulated board) and seagr-simavr (the real ELF), both started by the host's own launcher (seagr.sim.simulator.Simulator)."""
from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import serial

from seagr import _protocol as P
from seagr.sim.simulator import BINARIES, Simulator

HOST = Path(sys.executable).parent / "seagr-host"
PROGRAMS = sorted(BINARIES)  # "avr", "native"
IDLE_CPU_MAX = 0.05  # of one core, for a board held in reset (no client)


@pytest.fixture(params=PROGRAMS)
def program(request) -> str:
    """Which simulator program; fails (not skips) when make test did not build it."""
    assert BINARIES[request.param].exists(), f"{BINARIES[request.param]} not built: run make sim firmware"
    return request.param


class Proc:
    """A simulator started by seagr.sim.simulator.Simulator, its later stdout and stderr lines read with a time limit."""

    def __init__(self, firmware: str, **options) -> None:
        self._lines: queue.Queue[str] = queue.Queue()
        self._errors: queue.Queue[str] = queue.Queue()
        self.sim = Simulator(firmware, on_line=self._lines.put, on_error=self._errors.put, **options)
        self.p = self.sim.proc
        self.pty = self.sim.pty
        assert self.pty.startswith("/dev/"), self.pty
        self.name = self.sim.binary.name

    def send(self, text: str) -> None:
        """Lines on the control channel."""
        for line in text.splitlines():
            self.sim.send(line)

    def line(self, timeout_s: float) -> str | None:
        """The next stdout line, or None when none came within timeout_s."""
        try:
            return self._lines.get(timeout=timeout_s)
        except queue.Empty:
            return None

    def all_lines(self) -> list[str]:
        """Every stdout line not read yet, once the program has exited."""
        self.sim.stop()  # joins the reader: end of file
        out = []
        while not self._lines.empty():
            out.append(self._lines.get())
        return out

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

    def error_line(self, needle: str, timeout_s: float) -> str:
        """The first stderr line containing needle (AssertionError if none in time)."""
        deadline, seen = time.monotonic() + timeout_s, []
        while time.monotonic() < deadline:
            try:
                seen.append(self._errors.get(timeout=max(0.0, deadline - time.monotonic())))
            except queue.Empty:
                break
            if needle in seen[-1]:
                return seen[-1]
        raise AssertionError(f"{needle!r} not said within {timeout_s} s; stderr {seen[-5:]}")

    def close(self) -> str:
        """SIGTERM, reap, and the program's last stderr lines."""
        return self.sim.stop(timeout_s=10)


def wait_held(sim: Proc, timeout_s: float = 10.0) -> None:
    """After the client closed the port: wait until the board is held in reset (its clock stands still)."""
    deadline = time.monotonic() + timeout_s
    last = stats(sim)["sim_ms"]
    while time.monotonic() < deadline:
        time.sleep(0.05)
        now = stats(sim)["sim_ms"]
        if now == last:
            return
        last = now
    raise AssertionError("the board was not held in reset after the port closed")


def first_frame(port: serial.Serial, timeout_s: float = 10.0) -> None:
    """Read until the end of the board's first frame after the open (its HELLO)."""
    deadline = time.monotonic() + timeout_s
    while b"\x00" not in port.read(64):
        assert time.monotonic() < deadline, "no frame after the open"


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
        assert share <= IDLE_CPU_MAX, f"{sim.name} held in reset used {share:.0%} of a core"
    finally:
        sim.close()


def test_commands_before_the_client_connects_apply_after_the_open_reset(program):
    """distance, estop and fault typed while no client has the port take effect from the board's start."""
    sim = Proc(program, trace=True, speed=0)
    try:
        sim.send("distance 1500\nestop open\nstats\n")
        first = sim.line(5.0)  # the answer to stats, read after both: no ERR came before it
        assert first is not None and first.startswith("M "), first
        sim.lines_until(lambda line: line.startswith("M servo5_max_us "), 5)
        with serial.Serial(sim.pty, P.BAUD, timeout=0.05):
            lines = sim.lines_until(lambda line: " dist " in line, 10)
        assert lines[-1] == "T 0 dist 1500", lines
    finally:
        sim.close()


def test_a_bad_command_is_answered_at_once(program):
    """ERR comes for the bad line itself, before any later command, held or running."""
    sim = Proc(program, speed=0)
    try:
        sim.send("dance 3\n")
        held = sim.line(2.0)
        assert held is not None and held.startswith("ERR "), held
        with serial.Serial(sim.pty, P.BAUD, timeout=0.05) as port:
            first_frame(port)  # the board runs
            sim.send("walk 100\n")
            running = sim.line(2.0)
            assert running is not None and running.startswith("ERR "), running
    finally:
        sim.close()


def test_end_of_stdin_is_said(program, tmp_path):
    """EOF on stdin: without a scenario the program says it quits and exits 0; with one it says the scenario goes
    on, and the board still starts and speaks when a client opens the port."""
    sim = Proc(program)
    sim.p.stdin.close()
    assert sim.p.wait(10) == 0
    assert "end of stdin: quitting" in sim.close()
    scenario = tmp_path / "s.txt"
    scenario.write_text("0 distance 1000\n")
    sim = Proc(program, scenario=scenario)
    try:
        sim.p.stdin.close()
        sim.error_line("end of stdin: the scenario goes on", 10)
        with serial.Serial(sim.pty, P.BAUD, timeout=0.05) as port:
            first_frame(port)
        assert sim.sim.alive()
    finally:
        sim.close()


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


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGKILL], ids=["SIGTERM", "SIGINT", "SIGKILL"])
@pytest.mark.parametrize("firmware", PROGRAMS)
def test_seagr_host_sim_ends_its_simulator_on_a_signal(firmware, sig, tmp_path):
    """`seagr-host sim --scenario` stopped by SIGTERM or SIGINT (it stops its simulator) or killed by SIGKILL
    (the simulator gets SIGTERM when its parent dies) leaves no simulator running."""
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


def stats(sim: Proc) -> dict[str, float]:
    """The `stats` answer: every `M <name> <value>` line up to `M servo5_max_us`, the contract's last."""
    sim.send("stats\n")
    lines = sim.lines_until(lambda line: line.startswith("M servo5_max_us "), 10)
    return {p[1]: float(int(p[2], 0)) if p[2].startswith("0x") else float(p[2])
            for p in (line.split() for line in lines) if p[0] == "M" and len(p) == 3}


COMMON_STATS = ("sim_ms", "resets", "estop_closed", "sonar_pings", "sonar_echoes", "uart_rx_bytes", "uart_tx_bytes",
                *(f"servo{ch}_{what}" for ch in range(6) for what in ("pulses", "min_us", "max_us")))


def test_stats_has_the_common_figures_and_reset_on_open_restarts_the_board(program):
    """Held: time stands still. Each open restarts the board at t = 0 (resets counts them); `stats` names the
    same figures in both programs, the servo lines last; the e-stop loop is reported as commanded."""
    sim = Proc(program, speed=0)
    try:
        held = stats(sim)
        assert set(COMMON_STATS) <= set(held), set(COMMON_STATS) - set(held)
        assert held["sim_ms"] == 0 and held["estop_closed"] == 1
        for opened in (1, 2):
            with serial.Serial(sim.pty, P.BAUD, timeout=0.05) as port:
                first_frame(port)  # the board's first frame (HELLO) after the reset
                sim.send("estop open\n")
                running = stats(sim)
            assert running["sim_ms"] > 0 and running["resets"] == opened - 1
            assert running["estop_closed"] == 0 and running["uart_tx_bytes"] > 0
            wait_held(sim)
    finally:
        sim.close()


def test_no_reset_on_open_runs_from_launch(program):
    """--no-reset-on-open: the board runs before any client, and an open does not restart it."""
    sim = Proc(program, reset_on_open=False, speed=0)
    try:
        deadline = time.monotonic() + 10
        while (before_ms := stats(sim)["sim_ms"]) < 50:
            assert time.monotonic() < deadline
        from hil import RawClient

        with RawClient(sim.pty) as c:  # the board's next heartbeat after the open: its clock went on
            beat = c.wait_for(lambda m: isinstance(m, P.Heartbeat), 10)
            assert beat.uptime_ms >= before_ms
            assert stats(sim)["resets"] == 0
    finally:
        sim.close()


BAD_SCENARIOS = [
    ("soon distance 100\n", 1, "expected '<t_ms> <command>'"),
    ("0 distance 100\n# comment\n100 dance 3\n", 3, "unknown command (distance, walk, fault, estop, stats, quit)"),
    ("200 distance 1\n100 distance 2\n", 2, "times must not decrease"),
    ("0 estop ajar\n", 1, "usage: estop open|closed"),
    ("0 walk 1000\n", 1, "usage: walk <mm> <duration_ms>"),
    ("0 distance -5\n", 1, "distance: <mm> must be a number >= 0"),
]


@pytest.mark.parametrize("text,line,why", BAD_SCENARIOS, ids=[b[2].split()[0] for b in BAD_SCENARIOS])
def test_a_bad_scenario_is_refused_with_its_file_line_and_reason(program, tmp_path, text, line, why):
    """One parser: the same file is refused with the same `FILE:LINE: reason` (exit 2, nothing on stdout)."""
    bad = tmp_path / "bad.txt"
    bad.write_text(text)
    r = subprocess.run([str(BINARIES[program]), "--scenario", str(bad)], capture_output=True, text=True, timeout=10)
    assert r.returncode == 2 and r.stdout == ""
    name = BINARIES[program].name
    assert r.stderr.strip() == f"{name}: {bad}:{line}: {why}", r.stderr


def test_bad_options_exit_2_naming_the_option(program, tmp_path):
    """--speed, --estop and --scenario with a bad value or a missing file: exit 2 and the option in the message (run
    directly, as the bad scenarios above: the launcher builds only good command lines)."""
    for args, word in ((["--speed", "fast"], "--speed"), (["--estop", "ajar"], "--estop"),
                       (["--scenario", str(tmp_path / "none.txt")], "none.txt"), (["--bogus"], "--bogus")):
        r = subprocess.run([str(BINARIES[program]), *args], capture_output=True, text=True, timeout=10)
        assert r.returncode == 2 and word in r.stderr, (args, r.stderr)


def test_control_command_errors_are_the_same_words(program):
    """Every malformed command gets the shared parser's ERR line."""
    sim = Proc(program, reset_on_open=False, speed=0)
    try:
        sim.send("dance\ndistance -5\nwalk 100\nfault melted\nestop ajar\nstats now\n")
        got = [sim.line(5.0) for _ in range(6)]
        assert got == ["ERR unknown command (distance, walk, fault, estop, stats, quit)",
                       "ERR distance: <mm> must be a number >= 0", "ERR usage: walk <mm> <duration_ms>",
                       "ERR fault: expected none, noecho or stuck", "ERR usage: estop open|closed",
                       "ERR usage: stats"], got
    finally:
        sim.close()


def test_trace_of_a_walk_follows_the_shared_rule(program, tmp_path):
    """`T <t_ms> dist <mm>` on every move of 10 mm or more and where a walk ends, on the straight line of the walk;
    `T <t_ms> servo <ch> <us>` for the servos; the scenario's quit ends the run with the stats."""
    scenario = tmp_path / "walk.txt"
    scenario.write_text("0 distance 3000\n50 estop open\n100 walk 2000 1000\n1300 quit\n")
    sim = Proc(program, reset_on_open=False, speed=0, trace=True, scenario=scenario)
    sim.p.stdin.close()  # the scenario's quit ends the run
    assert sim.p.wait(60) == 0
    lines = sim.all_lines()
    dist = [(int(p[1]), int(p[3])) for p in (line.split() for line in lines) if p[:1] == ["T"] and p[2] == "dist"]
    assert dist[0] == (0, 3000) and dist[-1][1] == 2000 and 1090 <= dist[-1][0] <= 1101, dist
    walk = dist[1:-1]
    assert 80 <= len(walk) <= 101, len(walk)
    for (t0, mm0), (t1, mm1) in zip(dist[1:], dist[2:]):
        assert 10 <= mm0 - mm1 <= 12 or mm1 == 2000, (t0, mm0, t1, mm1)
    for t, mm in walk:
        assert abs(mm - (3000 - (t - 100))) <= 2, (t, mm)
    servo = [p for p in (line.split() for line in lines) if p[:1] == ["T"] and p[2] == "servo"]
    assert servo and all(len(p) == 5 and 0 <= int(p[3]) < 6 for p in servo)
    assert lines[-1].startswith("M servo5_max_us ") and "M estop_closed 0" in lines


def test_the_board_measures_the_scripted_distance(program):
    """The sonar model (one echo timing, 5.8 us per mm) gives the firmware the same distance in both programs."""
    from hil import RawClient

    sim = Proc(program, speed=1)
    try:
        sim.send("distance 1234\n")
        with RawClient(sim.pty) as c:
            c.wait_for(lambda m: isinstance(m, P.Hello))
            c.wait_for(lambda m: isinstance(m, P.Heartbeat) and m.uptime_ms >= 500, 10)  # a dozen pings on its clock
            status = c.request(P.StatusReq(), 5, P.Status)
        assert abs(status.distance_mm - 1234) <= 12, status
    finally:
        sim.close()


def test_each_open_resets_the_board_and_it_says_hello(program):
    """Like an Uno's DTR: every open restarts the firmware (HELLO first, uptime from the open); nothing is lost
    before the open, and `resets` counts the restarts after the first start."""
    from hil import RawClient

    sim = Proc(program, speed=1)
    try:
        time.sleep(0.3)  # held that long before the first open: nothing of it reaches the client
        for opened in (1, 2):
            with RawClient(sim.pty) as c:
                hello = c.wait_for(lambda m: isinstance(m, P.Hello))
                assert hello.schema_hash == P.SCHEMA_HASH and c.messages()[0][1] == hello
                beat = c.wait_for(lambda m: isinstance(m, P.Heartbeat), 5)
                assert 200 <= beat.uptime_ms <= 300, beat
                status = c.request(P.StatusReq(), 9, P.Status)
                assert status.uptime_ms < 1500
            assert stats(sim)["resets"] == opened - 1
            wait_held(sim)
    finally:
        sim.close()


def test_the_scene_outlives_the_open_reset(program):
    """Opening the pty resets the board (HELLO again, uptime from the open) but not the world: the distance typed
    before any host connected, and the e-stop loop opened while the board was held, are still there after the
    next open."""
    from hil import RawClient

    sim = Proc(program, speed=1)
    try:
        sim.send("distance 1234\n")
        for opened in (1, 2):
            with RawClient(sim.pty) as c:
                hello = c.wait_for(lambda m: isinstance(m, P.Hello))
                assert c.messages()[0][1] == hello
                c.wait_for(lambda m: isinstance(m, P.Heartbeat) and m.uptime_ms >= 500, 10)  # a dozen pings
                status = c.request(P.StatusReq(), 9, P.Status)
            assert status.uptime_ms < 1500, status  # counted from this open: the board was reset
            assert abs(status.distance_mm - 1234) <= 12, status
            assert bool(status.flags & P.StatusFlag.ESTOP_OPEN) == (opened == 2), status
            assert stats(sim)["resets"] == opened - 1
            wait_held(sim)
            sim.send("estop open\n")  # typed while held: applied at the next open, kept from then on
    finally:
        sim.close()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_signal_ends_the_run_at_once_with_the_stats(program, sig):
    """SIGTERM or SIGINT while a client has the port: exit 0 within 2 s, the `M` lines printed."""
    sim = Proc(program, speed=0)
    try:
        with serial.Serial(sim.pty, P.BAUD, timeout=0.05) as port:
            first_frame(port)
            t0 = time.monotonic()
            sim.p.send_signal(sig)
            assert sim.p.wait(5) == 0
            assert time.monotonic() - t0 < 2
        assert sim.all_lines()[-1].startswith("M servo5_max_us ")
    finally:
        sim.close()


def test_speed_paces_simulated_time_to_the_wall_clock(program):
    """--speed 0.25: simulated time runs at a quarter of the wall clock, never ahead of it."""
    from hil import RawClient

    sim = Proc(program, speed=0.25)
    try:
        with RawClient(sim.pty) as c:
            c.wait_for(lambda m: isinstance(m, P.Hello))
            t0_wall, t0_sim = time.monotonic(), stats(sim)["sim_ms"]
            time.sleep(1.2)
            sim_ms = stats(sim)["sim_ms"] - t0_sim
            wall_ms = (time.monotonic() - t0_wall) * 1000
        assert 0.15 * wall_ms <= sim_ms <= 0.25 * wall_ms + 20, (sim_ms, wall_ms)  # behind only when starved of CPU
    finally:
        sim.close()


@pytest.mark.parametrize("firmware", PROGRAMS)
def test_seagr_host_sim_shows_an_answer_at_once_and_says_end_of_input(firmware):
    """Through `seagr-host sim`: a bad command's ERR appears before any later command; EOF on its stdin is said."""
    host = subprocess.Popen([str(HOST), "sim", "--firmware", firmware], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, bufsize=1)
    lines: queue.Queue[str] = queue.Queue()
    reader = threading.Thread(target=lambda: [lines.put(x.rstrip("\n")) for x in host.stdout], daemon=True)
    reader.start()
    try:
        assert lines.get(timeout=20).startswith("PTY /dev/")
        host.stdin.write("dance 3\n")
        host.stdin.flush()
        deadline, got = time.monotonic() + 5, []
        while not any(x.startswith("ERR ") for x in got) and time.monotonic() < deadline:
            try:
                got.append(lines.get(timeout=0.2))
            except queue.Empty:
                pass
        assert any(x.startswith("ERR unknown command") for x in got), got
        host.stdin.close()
        assert host.wait(20) == 0
        reader.join(10)  # its stdout's end
        rest = []
        while not lines.empty():
            rest.append(lines.get())
        assert "sim: end of input: stopping the simulator" in rest, rest
    finally:
        if host.poll() is None:
            host.kill()
        host.wait(10)
