"""The operator's controls against the firmware simulator over a real pty: STOP/RESUME by key, by seagr-host stop/resume (socket or port), orderly and killed exits, ports."""
from __future__ import annotations

import os
import re
import signal
import socket
import stat
import subprocess
import sys
import termios
import time
from pathlib import Path

import pytest
from hostproc import Host, host
from polling import wait_until

from seagr import _protocol as P
from seagr.board import ports
from seagr.board.blocking import BlockingLink
from seagr.board.link import Link
from seagr.records.log import read_log
from seagr.session import control
from seagr.session.keys import KeyReader
from seagr.session.operator import Operator
from seagr.sim.simulator import Simulator, exists

# a greeting of the board's own needs the dwell, the host timeout and a nod: this much of its clock is plenty
GREETING_OF_ITS_OWN_MS = (P.CONFIG_SPECS[P.ConfigKey.DWELL_MS].default + P.CONFIG_SPECS[P.ConfigKey.HOST_TIMEOUT_MS].default
                          + 1000)

needs_fwsim = pytest.mark.skipif(not exists("native"), reason="build/native/seagr-fwsim is not built (make sim)")


@pytest.fixture(autouse=True)
def own_runtime_dir(monkeypatch):
    """A control-socket folder of this test's own (short: AF_UNIX paths), so other sessions of this user do not count."""
    import shutil
    import tempfile
    folder = tempfile.mkdtemp(prefix="seagr-rt-")
    monkeypatch.setenv("XDG_RUNTIME_DIR", folder)
    yield Path(folder)
    shutil.rmtree(folder, ignore_errors=True)


def board_status(sim: Simulator) -> P.Status:
    """STATUS read over a fresh link (the simulator runs with --no-reset-on-open, so the board keeps its state)."""
    link = BlockingLink(sim.pty, reconnect=False)
    try:
        link.open()
        return link.status()
    finally:
        link.close()


def wait_for_board(sim: Simulator, ok, what: str, timeout_s: float = 10.0) -> P.Status:
    """The board's STATUS once ok(status) holds (the positive event a test waits for first)."""
    deadline = time.monotonic() + timeout_s
    while True:
        st = board_status(sim)
        if ok(st):
            return st
        assert time.monotonic() < deadline, f"not within {timeout_s} s: {what} (last STATUS {st})"
        time.sleep(0.05)


def head_moves_after(sim: Simulator, since_line: int) -> list[int]:
    """Head servo pulses traced since line number since_line."""
    return [int(x.split()[4]) for x in sim.trace()[since_line:] if x.startswith("T ") and x.split()[2:4] == ["servo", "0"]]


def no_leak_no_traceback(text: str) -> None:
    """No nanobind leak report and no traceback in a command's output."""
    assert "nanobind" not in text and "leaked" not in text and "Traceback" not in text, text


# --- STOP/RESUME through the control socket of a running run ------------------------------------

@needs_fwsim
def test_stop_and_resume_reach_a_running_run_and_ctrl_c_exits_in_order(tmp_path, frames):
    with Simulator("native", reset_on_open=False) as sim:
        run = Host("run", "--port", sim.pty, "--video", frames, "--no-voice", "--log", tmp_path / "run.jsonl")
        try:
            run.wait_for("run: link up")
            sock = control.socket_path(sim.pty)
            assert stat.S_IMODE(sock.stat().st_mode) == 0o600 and stat.S_IMODE(sock.parent.stat().st_mode) == 0o700
            p = host("stop")
            assert p.returncode == 0, p.stdout + p.stderr
            assert f"the seagr-host session on {sim.pty} answered: ok: STOP latched" in p.stdout
            assert control.ask_session(sim.pty, "status")[1].startswith("ok: STOP latched, gate stopped")
            run.wait_for("STOP: the robot is stopped: nothing moves, every joint holds. To greet again, press r or run "
                         "`seagr-host resume`")
            p = host("resume", "--port", sim.pty)
            assert p.returncode == 0 and "answered: ok: resumed" in p.stdout, p.stdout + p.stderr
            assert control.ask_session(sim.pty, "status")[1].startswith("ok: running")
            run.wait_for("resumed: the robot greets again")
            run.proc.send_signal(signal.SIGINT)
            assert run.finish() == 0
            out = run.output()
            assert "run: stopping" in out and "STOP sent before closing" in out
            assert re.search(r"run: \d+ visit\(s\), \d+ greeted, \d+ fallback\(s\) in", out), out
            no_leak_no_traceback(out)
            assert not sock.exists(), "the socket goes with the session"
            notices = [r for r in read_log(tmp_path / "run.jsonl") if r["kind"] == "notice" and r["source"] == "operator"]
            assert [n["message"].split(":")[1].strip() for n in notices] == ["STOP sent", "RESUME sent"], notices
        finally:
            run.close()
        assert board_status(sim).flags & P.StatusFlag.LATCHED, "STOP reached the board before the port closed"


@needs_fwsim
def test_on_exit_standalone_leaves_the_board_greeting_on_its_own(tmp_path, frames):
    with Simulator("native", reset_on_open=False, trace=True) as sim:
        run = Host("run", "--port", sim.pty, "--video", frames, "--no-voice", "--log", tmp_path / "run.jsonl",
                   "--on-exit", "standalone")
        try:
            run.wait_for("run: link up")
            run.proc.send_signal(signal.SIGTERM)
            assert run.finish() == 0
            assert "left standalone: the board greets on its own" in run.output()
            no_leak_no_traceback(run.output())
        finally:
            run.close()
        mark = len(sim.trace())
        sim.send("distance 1500")
        deadline = time.monotonic() + 8.0
        while time.monotonic() < deadline and len(set(head_moves_after(sim, mark))) < 3:
            time.sleep(0.1)
        assert len(set(head_moves_after(sim, mark))) >= 3, "the board nodded on its own (offline fallback)"
        st = board_status(sim)
        assert not st.flags & P.StatusFlag.LATCHED and st.fallbacks >= 1


@needs_fwsim
def test_a_second_ctrl_c_ends_the_close_at_once_and_still_sends_stop(tmp_path, frames, monkeypatch):
    import shutil
    slow = tmp_path / "bin"  # the real espeak-ng behind an 8 s delay: speech is still being made when the run ends
    slow.mkdir()
    (slow / "espeak-ng").write_text(f"#!/bin/sh\nsleep 8\nexec {shutil.which('espeak-ng')} \"$@\"\n")
    (slow / "espeak-ng").chmod(0o755)
    monkeypatch.setenv("PATH", f"{slow}:{os.environ['PATH']}")
    scenario = tmp_path / "walk.txt"
    scenario.write_text("0 distance 3900\n300 walk 1400 600\n", encoding="utf-8")
    with Simulator("native", scenario=scenario) as sim:
        run = Host("run", "--port", sim.pty, "--video", frames, "--wav", tmp_path / "wav", "--log", tmp_path / "run.jsonl")
        try:
            run.wait_for("gesture nod started")  # the board's fallback nod: its phrase is being made now
            run.proc.send_signal(signal.SIGINT)
            run.wait_for("run: stopping (Ctrl-C again to quit at once)")
            t0 = time.monotonic()
            run.proc.send_signal(signal.SIGINT)
            assert run.finish() == 0
            assert time.monotonic() - t0 < 3.0, "the second Ctrl-C did not wait for the speech"
            out = run.output()
            assert "STOP sent before closing" in out, out
            no_leak_no_traceback(out)
        finally:
            run.close()


@needs_fwsim
def test_a_killed_run_leaves_the_board_to_its_fallback(tmp_path, frames):
    with Simulator("native", reset_on_open=False, trace=True) as sim:
        run = Host("run", "--port", sim.pty, "--video", frames, "--no-voice", "--log", tmp_path / "run.jsonl")
        try:
            run.wait_for("run: link up")
            sock = control.socket_path(sim.pty)
            run.proc.kill()
            run.finish()
        finally:
            run.close()
        assert sock.exists(), "a killed run cannot clean up"
        mark = len(sim.trace())
        sim.send("distance 1500")
        deadline = time.monotonic() + 8.0
        while time.monotonic() < deadline and len(set(head_moves_after(sim, mark))) < 3:
            time.sleep(0.1)
        assert len(set(head_moves_after(sim, mark))) >= 3, "the board greets on its own"
        assert sim.pty not in control.sessions(), "a stale socket is no session"
        os.utime(sock, (time.time() - 60, time.time() - 60))
        control.sessions()
        assert not sock.exists(), "and one older than a few seconds is cleared away"
        assert board_status(sim).fallbacks >= 1


# --- stop/resume with no run: the command opens the port ------------------------------------------

@needs_fwsim
def test_stop_without_a_run_opens_the_port_and_latches_then_resume_clears_it():
    with Simulator("native", reset_on_open=False, trace=True) as sim:
        p = host("stop", "--port", sim.pty)
        assert p.returncode == 0, p.stdout + p.stderr
        assert f"no seagr-host run holds {sim.pty}: opening it. Opening an Uno's port resets the board" in p.stdout
        assert f"STOP latched on {sim.pty}" in p.stdout
        mark = len(sim.trace())
        sim.send("distance 1500")
        arrived = wait_for_board(sim, lambda st: abs(st.distance_mm - 1500) <= 100, "the visitor in the zone")
        assert arrived.gate_state == P.GateState.STOPPED and arrived.flags & P.StatusFlag.LATCHED
        # long enough on the board's own clock for a greeting of its own: dwell, host timeout and a nod
        wait_for_board(sim, lambda st: st.uptime_ms >= arrived.uptime_ms + GREETING_OF_ITS_OWN_MS, "the board's clock")
        assert len(set(head_moves_after(sim, mark))) <= 1, "latched: no greeting of its own"
        assert board_status(sim).flags & P.StatusFlag.LATCHED
        p = host("resume", "--port", sim.pty)
        assert p.returncode == 0 and f"{sim.pty} resumed" in p.stdout, p.stdout + p.stderr
        assert "which clears STOP by itself" in p.stdout
        assert not board_status(sim).flags & P.StatusFlag.LATCHED


# --- keys on a terminal ---------------------------------------------------------------------------

@needs_fwsim
def test_keys_on_a_terminal_stop_resume_and_quit(tmp_path, frames):
    with Simulator("native", reset_on_open=False) as sim:
        run = Host("run", "--port", sim.pty, "--video", frames, "--no-voice", "--log", tmp_path / "run.jsonl", tty=True)
        try:
            run.wait_for("run: link up")
            assert "keys: s or space = STOP (latched), r = resume, q = quit" in run.output()
            run.key("s")
            run.wait_for("operator: key 's': STOP sent")
            out = run.wait_for("STOP: the robot is stopped: nothing moves")
            assert "STOP latched: nothing moves" not in out, "one STOP, one line saying what the robot does"
            assert board_flags_via_socket(sim.pty).startswith("ok: STOP latched")
            run.key("r")
            run.wait_for("operator: key 'r': RESUME sent")
            run.key(" ")
            run.wait_for("operator: key space: STOP sent")
            run.key("q")
            assert run.finish() == 0
            out = run.output()
            assert "STOP sent before closing" in out and "visit(s)" in out
            no_leak_no_traceback(out)
            assert termios.tcgetattr(run.slave)[3] & termios.ICANON, "the terminal is given back in line mode"
        finally:
            run.close()


def board_flags_via_socket(port: str) -> str:
    """The running session's answer to status."""
    return control.ask_session(port, "status")[1]


@needs_fwsim
def test_demo_stop_key_holds_the_robot_and_quit_ends_it(tmp_path):
    demo = Host("demo", "--short", "--no-voice", "--out", tmp_path / "demo", tty=True)
    try:
        demo.wait_for("demo: link up", timeout_s=120)
        demo.key("s")
        demo.wait_for("operator: key 's': STOP sent")
        # the visitor walks in at about 1.4 s: wait until the board has seen them in the zone (the log's STATUS
        # records), then long enough on its own clock for a greeting, which must not come while latched
        log = tmp_path / "demo" / "interaction.jsonl"
        arrived = wait_for_record(log, lambda r: r["kind"] == "status" and 0 < r["distance_mm"] <= 2500, "the visitor")
        wait_for_record(log, lambda r: r["kind"] == "status" and r["fw_ms"] >= arrived["fw_ms"] + GREETING_OF_ITS_OWN_MS,
                        "the board's clock")
        demo.key("q")
        assert demo.finish(60) == 0
        out = demo.output()
        assert "zone entered at" not in out and "gesture bow started" not in out and "greeting 1:" not in out
        assert "demo: ended by the operator before any greeting" in out
        no_leak_no_traceback(out)
    finally:
        demo.close()


PYSERIAL_WORDS = ("readiness to read", "SerialException", "could not open port", "multiple access on port")


@needs_fwsim
def test_a_stopped_demo_ends_with_its_scene_in_one_line(tmp_path):
    """STOP (seagr-host stop) at once: visitors who come later are never in the zone, so the demo cannot end on
    their leaving; the scene's end ends it."""
    demo = Host("demo", "--no-voice", "--out", tmp_path / "demo")
    try:
        demo.wait_for("demo: link up", timeout_s=120)
        p = host("stop")
        assert p.returncode == 0 and "STOP latched: nothing moves" in p.stdout, p.stdout + p.stderr
        assert demo.finish(90) == 0  # no key, no signal: the simulator's exit at the scene's end ends it
        out = demo.output()
        assert out.count("demo: the scene is over: seagr-fwsim exited (status 0); closing") == 1, out
        assert "link down:" not in out and "nothing sent" not in out, out
        assert "demo: no visitor was greeted: the robot was stopped (STOP)" in out or "greeting 1:" in out
        assert not any(w in out for w in PYSERIAL_WORDS), out
        no_leak_no_traceback(out)
    finally:
        demo.close()


@needs_fwsim
def test_a_demo_whose_simulator_dies_ends_and_says_so(tmp_path):
    demo = Host("demo", "--short", "--no-voice", "--out", tmp_path / "demo")
    try:
        demo.wait_for("demo: link up", timeout_s=120)
        children = Path(f"/proc/{demo.proc.pid}/task/{demo.proc.pid}/children").read_text().split()
        sims = [int(c) for c in children if Path(f"/proc/{c}/comm").read_text().strip() == "seagr-fwsim"]
        assert len(sims) == 1, children
        os.kill(sims[0], signal.SIGKILL)
        assert demo.finish(60) == 1
        out = demo.output()
        assert out.count("demo: the simulator failed: seagr-fwsim was ended by SIGKILL; closing") == 1, out
        assert "demo: FAILED: seagr-fwsim was ended by SIGKILL before the scene was over" in out
        assert "link down:" not in out and not any(w in out for w in PYSERIAL_WORDS), out
        no_leak_no_traceback(out)
    finally:
        demo.close()


def wait_for_record(log: Path, ok, what: str, timeout_s: float = 60.0) -> dict:
    """The first record of a log being written that satisfies ok (read again until it comes)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for rec in (read_log(log) if log.exists() else []):
            if ok(rec):
                return rec
        time.sleep(0.1)
    raise AssertionError(f"not within {timeout_s} s: {what} in {log}")


# --- the control socket's folder ------------------------------------------------------------------

def test_a_client_with_no_session_creates_no_folder(own_runtime_dir):
    """seagr-host stop / resume --port with no session: nothing made, even when the usual folder cannot be used."""
    (own_runtime_dir / "seagr").mkdir(mode=0o755)  # open to others (as one another user planted would be)
    assert control.socket_path("/dev/ttyACM0") == own_runtime_dir / "seagr" / "run-dev_ttyACM0.sock"
    assert control.ask_session("/dev/ttyACM0", "stop") is None and control.ask_session(None, "stop") is None
    assert sorted(p.name for p in own_runtime_dir.iterdir()) == ["seagr"], "no private folder made by a client"
    (own_runtime_dir / "seagr").rmdir()
    assert control.ask_session("/dev/ttyACM0", "stop") is None
    assert list(own_runtime_dir.iterdir()) == [], "nor the usual folder"


def test_control_folder_is_owner_only_and_one_not_ours_is_never_used(own_runtime_dir, tmp_path):
    folder = control.runtime_dir()
    assert folder == own_runtime_dir / "seagr" and stat.S_IMODE(folder.stat().st_mode) == 0o700
    assert control.socket_path("/dev/ttyACM0").name == "run-dev_ttyACM0.sock"
    folder.chmod(0o755)
    fallback, note = control.choose_dir()
    assert note == f"{folder} is open to other users (mode 755): control socket in {fallback} instead (seagr-host stop " \
                   "and resume look there)"
    assert fallback.parent == own_runtime_dir and fallback.name.startswith("seagr-") and fallback.stat().st_uid == os.getuid()
    assert stat.S_IMODE(fallback.stat().st_mode) == 0o700
    assert control.socket_dirs() == [fallback], "an open folder is not looked in: another user may have put sockets there"
    assert control.choose_dir()[0] == fallback, "the private folder is used again, not one more each time"
    (own_runtime_dir / "seagr-planted").symlink_to(tmp_path)
    assert control.socket_dirs() == [fallback], "a symbolic link beside it is no folder of ours"
    folder.chmod(0o700)
    assert control.choose_dir() == (folder, None) and control.socket_dirs() == [folder, fallback]


@needs_fwsim
@pytest.mark.skipif(os.getuid() != 0, reason="needs root to give a folder to another user")
@pytest.mark.parametrize("bad", ["another user's", "a symbolic link"])
def test_a_control_folder_another_user_made_gets_a_private_one_that_stop_finds(own_runtime_dir, tmp_path, frames, bad):
    """/tmp/seagr-UID (here $XDG_RUNTIME_DIR/seagr: the same code) made beforehand by someone else, or a link to
    their folder: the session says so, listens in a private folder beside it, and stop/resume find it there."""
    usual = own_runtime_dir / "seagr"
    theirs = usual if bad == "another user's" else tmp_path / "theirs"
    theirs.mkdir(mode=0o700)
    os.chown(theirs, 65534, 65534)
    if bad == "a symbolic link":
        usual.symlink_to(theirs)
    with Simulator("native", reset_on_open=False) as sim:
        run = Host("run", "--port", sim.pty, "--video", frames, "--no-voice", "--log", tmp_path / "run.jsonl")
        try:
            out = run.wait_for("run: link up")
            why = "belongs to another user (uid 65534)" if bad == "another user's" else "is a symbolic link"
            assert f"control: {usual} {why}: control socket in {own_runtime_dir}/seagr-" in out, out
            sock = control.socket_path(sim.pty)
            assert sock.parent.parent == own_runtime_dir and sock.parent != usual and sock.exists()
            assert sock.parent.stat().st_uid == os.getuid() and stat.S_IMODE(sock.parent.stat().st_mode) == 0o700
            assert not list(theirs.iterdir()), "nothing of the session's in their folder"
            p = host("stop")
            assert p.returncode == 0 and "answered: ok: STOP latched" in p.stdout, p.stdout + p.stderr
            p = host("resume", "--port", sim.pty)
            assert p.returncode == 0 and "answered: ok: resumed" in p.stdout, p.stdout + p.stderr
            run.proc.send_signal(signal.SIGINT)
            assert run.finish() == 0
            no_leak_no_traceback(run.output())
        finally:
            run.close()


@needs_fwsim
def test_idle_clients_do_not_hold_up_stop_and_a_held_up_run_is_not_taken_for_none(tmp_path, frames):
    with Simulator("native", reset_on_open=False) as sim:
        run = Host("run", "--port", sim.pty, "--video", frames, "--no-voice", "--log", tmp_path / "run.jsonl")
        idle = []
        try:
            run.wait_for("run: link up")
            sock = control.socket_path(sim.pty)
            for _ in range(3):  # connected, sending nothing
                idle.append(socket.socket(socket.AF_UNIX, socket.SOCK_STREAM))
                idle[-1].connect(str(sock))
            t0 = time.monotonic()
            p = host("stop")
            assert p.returncode == 0 and "answered: ok: STOP latched" in p.stdout, p.stdout + p.stderr
            assert time.monotonic() - t0 < control.SOCKET_TIMEOUT_S + 10, "not behind the idle ones"
            assert idle[0].recv(100) == b"", "an idle client is let go after its time"
            for s in idle:
                s.close()
            os.kill(run.proc.pid, signal.SIGSTOP)  # the session lives but its loop does not run
            try:
                for args in ((), ("--port", sim.pty)):
                    p = host("resume", *args)
                    said = p.stdout + p.stderr
                    assert p.returncode != 0 and f"a seagr-host run listens on {sock} but did not answer" in said, said
                    assert "no seagr-host run" not in said and "opening it" not in said, "never taken for no run"
            finally:
                os.kill(run.proc.pid, signal.SIGCONT)
            p = host("resume")
            assert p.returncode == 0 and "answered: ok: resumed" in p.stdout, p.stdout + p.stderr
            run.proc.send_signal(signal.SIGINT)
            assert run.finish() == 0
            no_leak_no_traceback(run.output())
        finally:
            for s in idle:
                s.close()
            run.close()


@needs_fwsim
def test_the_control_socket_lives_through_running_out_of_file_handles(tmp_path, frames):
    """The run's file handles used up by connections (its limit lowered with prlimit), then released: said once,
    with a count, no traceback; stop says the run is there meanwhile and reaches it afterwards."""
    import resource
    with Simulator("native", reset_on_open=False) as sim:
        run = Host("run", "--port", sim.pty, "--video", frames, "--no-voice", "--log", tmp_path / "run.jsonl")
        held: list[socket.socket] = []
        try:
            run.wait_for("run: link up")
            sock = control.socket_path(sim.pty)
            pid = run.proc.pid
            limits = resource.prlimit(pid, resource.RLIMIT_NOFILE)
            top = max(int(fd) for fd in os.listdir(f"/proc/{pid}/fd"))
            resource.prlimit(pid, resource.RLIMIT_NOFILE, (top + 4, limits[1]))
            try:
                for _ in range(60):
                    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
                    held.append(s)
                    s.settimeout(2.0)
                    try:
                        s.connect(str(sock))
                    except OSError:  # the listening queue is full
                        break
                run.wait_for("out of system resources (Too many open files)", timeout_s=30)
                p = host("stop")
                assert "no seagr-host run" not in p.stdout + p.stderr, p.stdout + p.stderr
            finally:
                for s in held:
                    s.close()
                held.clear()
            out = run.wait_for("system resources are back: accepting connections again (", timeout_s=60)
            assert re.search(r"again \((\d+) accept\(\) failure\(s\) while they lacked\)", out), out
            p = host("stop")
            assert p.returncode == 0 and "answered: ok: STOP latched" in p.stdout, p.stdout + p.stderr
            resource.prlimit(pid, resource.RLIMIT_NOFILE, limits)
            run.proc.send_signal(signal.SIGINT)
            assert run.finish() == 0
            out = run.output()
            assert out.count("out of system resources") == 1, out
            assert "Traceback" not in out and "socket.accept() out of system resource" not in out, out
        finally:
            for s in held:
                s.close()
            run.close()


def test_loop_errors_count_kinds_in_a_bounded_table_and_say_what_is_pending_at_close(caplog):
    """Only a failed accept() is a resource shortage (another EMFILE is an error of its own kind); errors whose
    messages differ in a repr share a kind, at most KINDS_KEPT kinds then "other"; close() says the counts."""
    import asyncio
    import errno
    import logging
    said: list[str] = []
    errors = control.LoopErrors(said.append, "run")
    loop = asyncio.new_event_loop()
    try:
        emfile = OSError(errno.EMFILE, "Too many open files")
        with caplog.at_level(logging.ERROR, logger="asyncio"):
            errors(loop, {"message": "Exception in callback Handle(<bound method X.y of <X at 0x7f01>>)", "exception": emfile})
            errors(loop, {"message": "Exception in callback Handle(<bound method X.y of <X at 0x7f02>>)", "exception": emfile})
            assert not any("out of system resources" in line for line in said), said
            for i in range(100):  # 100 messages that differ early: 31 kinds (the 32nd is the OSError), then "other" (69: 1 said, 68 counted)
                errors(loop, {"message": f"{i:03d} task exception was never retrieved", "exception": ValueError(i)})
            assert len(errors._said_at) == control.LoopErrors.KINDS_KEPT + 1
            tracebacks = len(caplog.records)
            assert tracebacks == control.LoopErrors.KINDS_KEPT + 1, tracebacks  # the first of each kind only
            errors(loop, {"message": "socket.accept() out of system resource", "exception": emfile,
                          "socket": socket.socket(socket.AF_UNIX)})
            errors(loop, {"message": "socket.accept() out of system resource", "exception": emfile})
            tracebacks = len(caplog.records)
            for _ in range(5):  # asyncio's accept() retries left pending when their server closed: counted, no traceback
                errors(loop, {"message": "Exception in callback BaseSelectorEventLoop._start_serving(<function S>)",
                              "exception": ValueError("Invalid file descriptor: -1")})
            assert len(caplog.records) == tracebacks
        assert [line for line in said if "out of system resources" in line] == [
            "run: out of system resources (Too many open files): the control socket stops accepting connections and "
            "tries again every second (repeats are counted, not printed)"]
        said.clear()
        errors.close()
    finally:
        loop.close()
    assert "run: the loop's error 'Exception in callback Handle(<bound method X.y of <X at 0x7f01>>)' (OSError) " \
           "came again 1 time(s) in 0 s" in said, said
    assert any(line.startswith("run: the loop's other errors came again 68 time(s)") for line in said), said
    assert "run: the loop's accept() retry after its server had closed came again 5 time(s) in 0 s" in said, said
    assert said[-1] == "run: at close the control socket still lacked system resources (2 accept() failure(s) since " \
                       "the shortage began)", said
    assert len(said) == 4, said


# --- finding the board ----------------------------------------------------------------------------

def _port(device, vid=None, pid=None, description="n/a"):
    """A pyserial ListPortInfo as list_ports makes them."""
    from serial.tools.list_ports_common import ListPortInfo
    info = ListPortInfo(device, skip_link_detection=True)
    info.vid, info.pid, info.description = vid, pid, description
    return info


def test_likely_boards_are_marked_and_auto_picks_the_only_one():
    found = ports.listing([_port("/dev/ttyS0"), _port("/dev/ttyUSB0", 0x1A86, 0x7523, "USB2.0-Serial"),
                           _port("/dev/ttyACM1", 0x046D, 0xC52B, "a mouse receiver")])
    assert [p.device for p in found][0] == "/dev/ttyUSB0", "likely boards first"
    assert "1A86:7523" in ports.describe(found[0]) and "likely board: CH340 clone" in ports.describe(found[0])
    assert "not a known Uno id" in ports.describe(found[1])
    assert ports.resolve("auto", found) == "/dev/ttyUSB0"
    assert ports.resolve("/dev/ttyX", found) == "/dev/ttyX"
    two = ports.listing([_port("/dev/ttyACM0", 0x2341, 0x0043, "Arduino Uno"), _port("/dev/ttyUSB0", 0x0403, 0x6001)])
    with pytest.raises(ports.PortError, match=r"2 likely boards .*/dev/ttyACM0 2341:0043.*/dev/ttyUSB0 0403:6001.*give one with --port"):
        ports.resolve("auto", two)
    with pytest.raises(ports.PortError, match=r"no port with a known Uno or clone USB id \(ports: /dev/ttyS0 -\)"):
        ports.resolve("auto", ports.listing([_port("/dev/ttyS0")]))


def test_port_problems_are_worded_once():
    import errno

    import serial
    denied = serial.SerialException(errno.EACCES, "could not open port /dev/ttyACM0: [Errno 13] Permission denied: '/dev/ttyACM0'")
    assert str(ports.open_error("/dev/ttyACM0", denied)) == (
        "/dev/ttyACM0: permission denied: add your user to the dialout group (sudo usermod -aG dialout $USER), "
        "then log out and back in")
    busy = serial.SerialException(errno.EAGAIN, "Could not exclusively lock port /dev/ttyACM0: [Errno 11] Resource temporarily unavailable")
    assert ports.open_error("/dev/ttyACM0", busy).kind == "busy"
    gone = serial.SerialException(errno.ENOENT, "could not open port /dev/ttyACM9: [Errno 2] No such file or directory")
    assert ports.open_error("/dev/ttyACM9", gone).kind == "missing"


@needs_fwsim
def test_every_command_words_a_port_problem_the_same(frames):
    missing = "/dev/ttyNOPE0: no such port: is the board plugged in? (seagr-host ports lists the serial ports)"
    for argv in (["run", "--port", "/dev/ttyNOPE0", "--video", frames, "--no-voice"],
                 ["calibrate", "--port", "/dev/ttyNOPE0"], ["doctor", "--port", "/dev/ttyNOPE0"],
                 ["stop", "--port", "/dev/ttyNOPE0"], ["resume", "--port", "/dev/ttyNOPE0"]):
        p = host(*argv)
        assert p.returncode == 2 and missing in p.stderr, (argv, p.stdout, p.stderr)
    master, slave = os.openpty()
    silent = os.ttyname(slave)
    try:
        for argv in (["calibrate", "--port", silent], ["doctor", "--port", silent], ["stop", "--port", silent]):
            p = host(*argv)
            assert p.returncode == 2 and f"{silent}: not a SEAGR board: no HELLO within" in p.stderr, (argv, p.stderr)
    finally:
        os.close(master)
        os.close(slave)


def test_ports_command_lists_and_says_what_auto_picks():
    p = host("ports")
    assert p.returncode == 0, p.stderr
    assert "ports: --port auto" in p.stdout


@needs_fwsim
def test_the_e_stop_is_shown_in_a_run_resume_is_refused_under_it_and_needed_after_it(tmp_path, frames):
    with Simulator("native", reset_on_open=False) as sim:
        run = Host("run", "--port", sim.pty, "--video", frames, "--no-voice", "--log", tmp_path / "run.jsonl")
        try:
            run.wait_for("run: link up")
            sim.send("estop open")
            run.wait_for("e-stop: the emergency stop loop is open: every joint holds. Close the loop (twist the button "
                         "out); then press r or run `seagr-host resume`")
            p = host("resume")  # refused by the board while its e-stop holds
            assert p.returncode == 1 and "the e-stop loop on D7 is open: the robot stays stopped" in p.stdout, p.stdout
            assert "e-stop loop open" in control.ask_session(sim.pty, "status")[1]
            sim.send("estop closed")
            out = run.wait_for("e-stop released: the loop is closed again, but the robot stays stopped until a resume")
            assert "STOP: the robot is stopped" not in out, "the e-stop's stopped event is said once, as the e-stop"
            p = host("resume")  # released, still stopped: a RESUME restarts it
            assert p.returncode == 0 and "answered: ok: resumed" in p.stdout, p.stdout
            run.wait_for("resumed: the robot greets again")
            run.proc.send_signal(signal.SIGINT)
            assert run.finish() == 0
        finally:
            run.close()
    with Simulator("native", reset_on_open=False, estop="open") as sim:
        p = host("resume", "--port", sim.pty)
        assert p.returncode == 1 and "RESUME refused on" in p.stdout and "e-stop loop on D7 is open" in p.stdout, p.stdout


@needs_fwsim
def test_a_run_says_when_the_board_is_lost_and_when_it_is_back(tmp_path, frames):
    port = tmp_path / "ttyACM-seagr"  # a stable name, like /dev/serial/by-id/..., for a board that is replugged
    sim = Simulator("native")
    port.symlink_to(sim.pty)
    run = Host("run", "--port", port, "--video", frames, "--no-voice", "--log", tmp_path / "run.jsonl")
    try:
        run.wait_for("run: link up")
        sim.stop()  # the cable is pulled: udev removes the link
        port.unlink()
        run.wait_for("link down: board lost, reconnecting... (")
        sim = Simulator("native")
        port.symlink_to(sim.pty)
        out = run.wait_for("link up: board back after ")
        assert re.search(r"link up: board back after \d+\.\d s \(HELLO after \d+ ms\)", out), out
        run.proc.send_signal(signal.SIGINT)
        assert run.finish() == 0
        no_leak_no_traceback(run.output())
    finally:
        run.close()
        sim.stop()


@needs_fwsim
@pytest.mark.skipif(os.getuid() != 0 or not Path("/usr/bin/setpriv").exists(), reason="needs root and setpriv to act as another user")
def test_another_user_cannot_reach_the_control_socket(tmp_path, frames):
    with Simulator("native") as sim:
        run = Host("run", "--port", sim.pty, "--video", frames, "--no-voice", "--log", tmp_path / "run.jsonl")
        try:
            run.wait_for("run: link up")
            sock = control.socket_path(sim.pty)
            probe = ("import socket,sys\ns=socket.socket(socket.AF_UNIX)\n"
                     "try:\n s.connect(sys.argv[1]); s.sendall(b'stop\\n'); print('ANSWER', s.recv(200))\n"
                     "except OSError as e:\n print('REFUSED', e.errno)\n")
            p = subprocess.run(["/usr/bin/setpriv", "--reuid=65534", "--regid=65534", "--clear-groups", sys.executable,
                                "-I", "-c", probe, str(sock)], capture_output=True, text=True, timeout=30)
            assert p.stdout.startswith("REFUSED 13"), p.stdout + p.stderr
            assert control.ask_session(sim.pty, "status")[1].startswith("ok: running"), "nothing was stopped"
        finally:
            run.proc.send_signal(signal.SIGINT)
            run.finish()
            run.close()


@needs_fwsim
def test_a_stop_latched_before_the_board_resets_is_sent_again_when_it_is_back(tmp_path, frames):
    port = tmp_path / "ttyACM-seagr"  # the board browns out or is replugged: a fresh board that forgot STOP
    sim = Simulator("native", reset_on_open=False)
    port.symlink_to(sim.pty)
    run = Host("run", "--port", port, "--video", frames, "--no-voice", "--log", tmp_path / "run.jsonl")
    try:
        run.wait_for("run: link up")
        assert control.ask_session(str(port), "stop")[1].startswith("ok: STOP latched")
        sim.stop()
        port.unlink()
        run.wait_for("link down: board lost, reconnecting... (")
        sim = Simulator("native", reset_on_open=False)
        port.symlink_to(sim.pty)
        out = run.wait_for("had forgotten STOP: sent it again (seagr-host stop)")
        assert "link up: board back after " in out, out
        assert control.ask_session(str(port), "status")[1].startswith("ok: STOP latched")
        assert control.ask_session(str(port), "resume")[1].startswith("ok: resumed")
        run.proc.send_signal(signal.SIGINT)
        assert run.finish() == 0
        no_leak_no_traceback(run.output())
    finally:
        run.close()
    try:
        assert board_status(sim).flags & P.StatusFlag.LATCHED, "the exit STOP reached the fresh board"
    finally:
        sim.stop()


def sim_stat(sim: Simulator, name: str) -> int:
    """One of the simulator's measurements now (its `stats` command's M lines)."""
    seen = len(sim.trace())
    sim.send("stats")
    found: list[int] = []

    def answered() -> bool:
        found[:] = [int(x.split()[2]) for x in sim.trace()[seen:] if x.startswith(f"M {name} ")]
        return bool(found)
    assert wait_until(answered, 10), f"the simulator did not answer stats ({name})"
    return found[0]


def torso_pulses(sim: Simulator) -> list[int]:
    """Every torso servo pulse the simulator traced (its changes), in order."""
    return [int(x.split()[4]) for x in sim.trace() if x.startswith("T ") and x.split()[2:4] == ["servo", "1"]]


@needs_fwsim
def test_an_estop_latch_is_held_by_the_host_and_sent_again_after_a_reset(tmp_path, frames):
    port = tmp_path / "ttyACM-seagr"  # e-stop pressed and released (resume_needed), then the board resets: it forgot
    sim = Simulator("native", reset_on_open=False)  # that latch, so the host's STOP must hold it until a RESUME
    port.symlink_to(sim.pty)
    run = Host("run", "--port", port, "--video", frames, "--no-voice", "--log", tmp_path / "run.jsonl")
    try:
        run.wait_for("run: link up")
        sim.send("estop open")
        run.wait_for("e-stop: the emergency stop loop is open")
        sim.send("estop closed")
        run.wait_for("e-stop released: the loop is closed again")
        sim.stop()
        port.unlink()
        run.wait_for("link down: board lost, reconnecting... (")
        sim = Simulator("native", reset_on_open=False, trace=True)
        port.symlink_to(sim.pty)
        run.wait_for("had forgotten STOP: sent it again (e-stop)")
        assert control.ask_session(str(port), "status")[1].startswith("ok: STOP latched")
        rest = torso_pulses(sim)
        sim.send("distance 400")  # a visitor inside d_min: a board with no latch would step back at once
        assert wait_until(lambda: "distance 4" in control.ask_session(str(port), "status")[1], 10)
        pings = sim_stat(sim, "sonar_pings")
        assert wait_until(lambda: sim_stat(sim, "sonar_pings") >= pings + 5, 10), "the board stopped pinging"
        status = control.ask_session(str(port), "status")[1]
        assert status.startswith("ok: STOP latched") and "gate stopped" in status, status
        assert torso_pulses(sim) == rest, "the torso moved before a RESUME"
        assert control.ask_session(str(port), "resume")[1].startswith("ok: resumed")
        assert wait_until(lambda: torso_pulses(sim) != rest, 10), "after RESUME the step-back should move the torso"
        run.proc.send_signal(signal.SIGINT)
        assert run.finish() == 0
        no_leak_no_traceback(run.output())
    finally:
        run.close()
        sim.stop()


class FaultyLink(Link):
    """A real Link whose command() hits a bug below the operator (not a link error): the socket and keys must live on."""

    async def command(self, *args, **kwargs):
        """Fail as a bug would."""
        raise RuntimeError("a bug below the operator")


def test_a_bug_behind_stop_is_said_and_the_socket_and_keys_keep_working():
    import asyncio
    import threading
    said: list[str] = []
    loop = asyncio.new_event_loop()
    runner = threading.Thread(target=loop.run_forever, daemon=True)
    runner.start()

    def on_loop(fn):
        """fn() on the loop, waited for."""
        async def call():
            result = fn()
            return await result if asyncio.iscoroutine(result) else result
        return asyncio.run_coroutine_threadsafe(call(), loop).result(5.0)
    operator = Operator(FaultyLink("/dev/null-seagr"), lambda: None, said.append)
    operator.loop = loop
    server = control.ControlServer("/dev/null-seagr", operator)
    on_loop(server.open)
    master, slave = os.openpty()
    stream = os.fdopen(slave, "r")
    keys = on_loop(lambda: KeyReader(operator, loop, stream))
    try:
        answer = control._ask(server.path, "stop")
        assert answer.startswith("error: RuntimeError: a bug below the operator"), answer
        assert control._ask(server.path, "port") == "ok: /dev/null-seagr", "the control socket still answers"
        os.write(master, b"s")
        deadline = time.monotonic() + 5.0
        while sum("failed: RuntimeError" in line for line in said) < 2 and time.monotonic() < deadline:
            time.sleep(0.02)
        os.write(master, b"s")
        while sum("failed: RuntimeError" in line for line in said) < 3 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert sum("failed: RuntimeError" in line for line in said) == 3, said
        assert control._ask(server.path, "port") == "ok: /dev/null-seagr", "and still answers after the keys' failures"
    finally:
        on_loop(keys.close)
        on_loop(server.close)
        loop.call_soon_threadsafe(loop.stop)
        runner.join(5.0)
        stream.close()
        os.close(master)
