"""STOP means nothing moves, the e-stop's release restarts nothing (RESUME, or with no host an empty zone), and an intermittent e-stop loop is a wiring fault: written once, run on the native core and on the AVR binary (tests/board.py); the LED pattern and the flag's hold on the native core."""
from __future__ import annotations

from board import NEUTRAL_US
from fwsim import FAULT_NOECHO, FAULT_NONE, Sim

from seagr import _protocol as P

G = P.GateState
E = P.EventKind
F = P.StatusFlag
JOINTS = range(P.Servo.BASE)  # every channel but the base drive
LEAVE_MS = P.CONFIG_SPECS[P.ConfigKey.LEAVE_MS].default


def joint_changes(board, after_ms: float, until_ms: float | None = None) -> list[tuple[float, int, int]]:
    """(t_ms, channel, pulse) of every joint pulse that differs by more than the board's jitter from the one held
    at after_ms, recorded after after_ms (until until_ms)."""
    out = []
    for ch in JOINTS:
        series = board.servo_history(ch)
        held = [us for t, us in series if t <= after_ms]
        base = held[-1] if held else NEUTRAL_US
        out += [(t, ch, us) for t, us in series
                if after_ms < t and (until_ms is None or t <= until_ms) and abs(us - base) > board.jitter_us]
    return sorted(out)


def test_a_visitor_too_close_under_stop_is_not_stepped_back_from(open_board):
    """STOP latched with nobody near; a visitor comes to 300 mm (inside d_min): no step-back, no too_close, no servo
    change, the gate stays stopped; RESUME restarts and the step-back follows."""
    board = open_board()
    board.hello()
    board.advance(300)
    assert isinstance(board.request(P.Stop()), P.Ack)
    stopped = board.wait_event(E.STOPPED, 500)
    assert stopped.detail == P.StopReason.HOST
    t_close = board.distance(300)
    board.advance(1500)
    status = board.status()
    assert status.gate_state == G.STOPPED and status.step_backs == 0 and status.flags & F.LATCHED, status
    assert 280 <= status.distance_mm <= 320, status  # the visitor was seen, readings and all
    assert not board.events(E.TOO_CLOSE)
    assert not joint_changes(board, stopped.time_ms), "a joint moved under STOP"
    assert board.now_ms() - t_close >= 1500
    assert isinstance(board.request(P.Resume()), P.Ack)
    assert board.wait_event(E.RESUMED, 500).detail == P.ResumeReason.HOST
    board.wait_event(E.TOO_CLOSE, 1000)


def test_estop_release_at_400_mm_stays_stopped_until_resume(open_board):
    """A visitor at 400 mm through an e-stop; the loop closes: estop_released, the gate stays stopped with
    resume_needed and no joint's pulse changes for more than estop_release_ms + 1 s of the board's clock after it;
    RESUME: resumed (host), and motion is allowed again (the step-back from the visitor still too close)."""
    board = open_board("0 distance 3500\n200 estop open\n400 distance 400\n1000 estop closed\n")
    board.hello()
    opened = board.wait_event(E.ESTOP_OPEN, 1000)
    released = board.wait_event(E.ESTOP_RELEASED, 1000 + P.ESTOP_RELEASE_MS + 500)
    board.advance(P.ESTOP_RELEASE_MS + 1000)
    status = board.status()
    assert board.now_ms() - released.time_ms > P.ESTOP_RELEASE_MS + 1000
    assert status.gate_state == G.STOPPED and status.flags & F.RESUME_NEEDED, status
    assert not status.flags & F.ESTOP_OPEN and status.step_backs == 0 and 380 <= status.distance_mm <= 420, status
    assert not board.events(E.TOO_CLOSE) and not board.events(E.RESUMED)
    assert not joint_changes(board, opened.time_ms + 40), "a joint moved after the release"
    assert isinstance(board.request(P.Resume()), P.Ack)
    resumed = board.wait_event(E.RESUMED, 500)
    assert resumed.detail == P.ResumeReason.HOST
    assert not board.status().flags & (F.RESUME_NEEDED | F.LATCHED)
    too_close = board.wait_event(E.TOO_CLOSE, 1000)
    board.advance(200)
    assert joint_changes(board, too_close.time_ms - 1), "the step-back should move the torso"
    board.record("estop-release-400mm", held_after_release_ms=status.uptime_ms - released.time_ms)


def test_estop_release_with_no_host_resumes_after_the_zone_is_empty(open_board):
    """No host: after the release the board waits while the visitor stands at 400 mm, and resumes on its own (resumed,
    auto) only once nobody has been in range for estop_auto_resume_ms; nothing moves before then."""
    t_empty = 1000 + P.ESTOP_RELEASE_MS + 1500
    board = open_board(f"0 distance 3500\n200 estop open\n400 distance 400\n1000 estop closed\n{t_empty} distance 0\n")
    released = board.wait_event(E.ESTOP_RELEASED, 1000 + P.ESTOP_RELEASE_MS + 500)
    resumed = board.wait_event(E.RESUMED, t_empty + P.ESTOP_AUTO_RESUME_MS + 1000 - released.time_ms)
    assert resumed.detail == P.ResumeReason.AUTO
    slack = board.clock_slack_ms + 40  # the first nobody-in-range reading comes one ping (~38 ms) after the move
    assert t_empty + P.ESTOP_AUTO_RESUME_MS - slack <= resumed.time_ms <= t_empty + P.ESTOP_AUTO_RESUME_MS + 100 + slack
    assert not joint_changes(board, 240, resumed.time_ms), "a joint moved before the auto resume"
    assert not board.events(E.TOO_CLOSE) and not board.events(E.HOST_FOUND)
    status = board.status()
    assert status.gate_state == G.IDLE and not status.flags & F.RESUME_NEEDED, status


def glitching_loop(start_ms: int, cycles: int, *others: tuple[int, str], open_ms: int = 9, period_ms: int = 50) -> str:
    """Scenario lines in time order: the loop open open_ms in every period_ms, cycles times from start_ms, and others."""
    lines = [(start_ms + i * period_ms + d, f"estop {state}") for i in range(cycles)
             for d, state in ((0, "open"), (open_ms, "closed"))]
    return "".join(f"{t} {command}\n" for t, command in sorted(lines + list(others)))


def test_an_intermittent_estop_loop_is_a_wiring_fault_not_a_trip(open_board):
    """The loop open 9 ms in every 50 ms (shorter than the debounce, so it never trips): EVENT estop_wiring once and
    the STATUS flag estop_wiring; no estop_open, no stop, and the fallback greets the visitor on."""
    board = open_board(glitching_loop(300, 40, (0, "distance 3500"), (500, "distance 1500")), speed=1)
    wiring = board.wait_event(E.ESTOP_WIRING, 1500)
    assert 300 + 2 * 50 <= wiring.time_ms <= 300 + 3 * 50 + board.clock_slack_ms, wiring
    board.wait_event(E.FALLBACK_USED, 3000)
    status = board.status()
    assert status.flags & F.ESTOP_WIRING and not status.flags & F.ESTOP_OPEN, status
    assert len(board.events(E.ESTOP_WIRING)) == 1
    assert not board.events(E.ESTOP_OPEN) and not board.events(E.STOPPED)


def test_estop_wiring_flag_holds_10_s_and_the_led_has_its_own_pattern():
    """Native: three glitches raise the flag; the LED gives a double blink every second (not the e-stop's 10 Hz, nor
    the stopped 2 Hz); the flag clears
    estop_wiring_hold_ms after the last glitch; a lone glitch later raises nothing."""
    sim = Sim()
    sim.distance(3500)
    sim.hello()
    for _ in range(P.ESTOP_WIRING_GLITCHES):
        sim.estop(False)
        sim.advance_ms(5)
        sim.estop(True)
        sim.run(100)
    assert len(sim.events(E.ESTOP_WIRING)) == 1 and sim.status().flags & F.ESTOP_WIRING
    t_last = sim.now_us
    levels = []
    for _ in range(200):
        sim.advance_ms(10)
        levels.append(sim.led())
    runs: list[list] = []  # [level, samples] of each run of equal levels, 10 ms a sample
    for level in levels:
        if runs and runs[-1][0] == level:
            runs[-1][1] += 1
        else:
            runs.append([level, 1])
    inner = runs[1:-1]  # the first and last runs are cut by the window
    assert len(inner) >= 6, runs  # 2 s: at least one and a half double blinks
    for level, samples in inner:  # 100 ms on, 100 ms off, 100 ms on, 700 ms off (not a plain 2 Hz blink)
        assert abs(samples - 10) <= 1 or (not level and abs(samples - 70) <= 1), runs
    long_offs = [i for i, (level, samples) in enumerate(inner) if not level and samples > 20]
    assert long_offs and all(b - a == 4 for a, b in zip(long_offs, long_offs[1:])), runs  # on, off, on, long off
    sim.run_until(lambda: not sim.status().flags & F.ESTOP_WIRING, P.ESTOP_WIRING_HOLD_MS + 500, step_ms=100)
    assert (sim.now_us - t_last) / 1000 >= P.ESTOP_WIRING_HOLD_MS - 150  # t_last: 100 ms after the last glitch
    sim.estop(False)
    sim.advance_ms(5)
    sim.estop(True)
    sim.run(500)
    assert len(sim.events(E.ESTOP_WIRING)) == 1 and not sim.status().flags & F.ESTOP_WIRING
    assert not sim.events(E.ESTOP_OPEN)


def test_a_visitor_too_close_who_steps_out_of_the_beam_clears_the_step_back(open_board):
    """A visitor at 300 mm (stepped back from) steps aside out of the beam: nobody in range is no sonar fault any
    more, so the step-back ends by itself (EVENT clear, gate idle), it is not left waiting in too_close for good."""
    board = open_board("0 distance 3500\n300 distance 300\n")
    board.hello()
    board.wait_event(E.TOO_CLOSE, 1500)
    board.advance(500)  # the filter holds only the visitor's 300 mm
    t_gone = board.distance(0)
    clear = board.wait_event(E.CLEAR, LEAVE_MS + 1500)
    assert clear.time_ms >= t_gone + LEAVE_MS - board.clock_slack_ms  # out of the beam for leave_ms, not a few pings
    board.advance(200)
    status = board.status()
    assert status.gate_state == G.IDLE and not status.flags & F.SENSOR_FAULT, status
    assert not board.events(E.SENSOR_FAULT)


def test_a_few_absorbed_pings_of_a_visitor_too_close_do_not_end_the_step_back(open_board):
    """A visitor at 300 mm whose echoes are absorbed for 300 ms (nobody in range, the filter empties) and who is then
    seen at 300 mm again: the step-back goes on (no clear: the beam was empty for less than leave_ms)."""
    board = open_board("0 distance 3500\n300 distance 300\n1500 distance 0\n1800 distance 300\n")
    board.hello()
    board.wait_event(E.TOO_CLOSE, 1500)
    board.advance_until(lambda: board.now_ms() >= 1800 + LEAVE_MS + 500, 1800 + LEAVE_MS + 1000)
    status = board.status()
    assert status.gate_state == G.TOO_CLOSE and 280 <= status.distance_mm <= 320, status
    assert status.uptime_ms >= 1800 + LEAVE_MS + 500 - board.clock_slack_ms
    assert not board.events(E.CLEAR) and len(board.events(E.TOO_CLOSE)) == 1


def test_a_resume_with_a_visitor_still_too_close_moves_nothing_towards_them(open_board):
    """Stepped back from a visitor at 300 mm, STOP holds the lean; RESUME with the visitor still there: no glide to
    rest (towards them) first: every joint holds until the fresh readings' step-back, which keeps the lean."""
    board = open_board("0 distance 3500\n300 distance 300\n")
    board.hello()
    board.wait_event(E.TOO_CLOSE, 1500)
    board.advance(1000)  # the lean is complete
    assert isinstance(board.request(P.Stop()), P.Ack)
    stopped = board.wait_event(E.STOPPED, 500)
    board.advance(300)
    assert isinstance(board.request(P.Resume()), P.Ack)
    resumed = board.wait_event(E.RESUMED, 500)
    board.wait_event(E.TOO_CLOSE, 1000, lambda e: e.time_ms >= resumed.time_ms)
    board.advance(500)
    moved = [(t, ch, us) for t, ch, us in joint_changes(board, stopped.time_ms)
             if abs(us - board.servo_history(ch)[-1][1]) > 2 or t < resumed.time_ms]
    assert not moved, "a joint moved (towards the visitor) after the RESUME"  # 2 us: the pose taken back from pulses
    assert board.servo_history(P.Servo.TORSO)[-1][1] < NEUTRAL_US - 100, "the lean is kept"
    assert board.status().gate_state == G.TOO_CLOSE


def test_the_auto_resume_waits_for_no_host_no_stop_and_an_unbroken_empty_zone():
    """Native: after an e-stop release with an empty zone, a host online keeps the board stopped past
    estop_auto_resume_ms; a host STOP latch (the host lost since) also blocks it; with neither, a miss restarts the
    empty timer, so the auto resume comes estop_auto_resume_ms after the last miss."""
    def release(sim: Sim, heartbeat_ms: float | None) -> float:
        sim.estop(False)
        sim.run(100, heartbeat_ms)
        sim.estop(True)
        sim.run_until(lambda: sim.events(E.ESTOP_RELEASED), P.ESTOP_RELEASE_MS + 500, heartbeat_ms=heartbeat_ms)
        return sim.events(E.ESTOP_RELEASED)[0].time_ms

    sim = Sim()
    sim.distance(0)
    sim.hello()
    t = release(sim, 200)
    sim.run(P.ESTOP_AUTO_RESUME_MS + 1000)
    st = sim.status()
    assert st.gate_state == G.STOPPED and st.flags & F.RESUME_NEEDED and st.flags & F.HOST_ONLINE, st
    assert st.uptime_ms - t >= P.ESTOP_AUTO_RESUME_MS + 1000 and not sim.events(E.RESUMED)

    sim = Sim()
    sim.distance(0)
    sim.hello()
    sim.command(P.Stop())
    release(sim, 200)
    sim.run_until(lambda: sim.events(E.HOST_LOST), P.HOST_LOST_MS + 500, heartbeat_ms=None)
    t_lost = sim.events(E.HOST_LOST)[0].time_ms
    sim.advance_ms(P.ESTOP_AUTO_RESUME_MS + 1000)
    st = sim.status()
    assert st.gate_state == G.STOPPED and st.flags & F.LATCHED and st.flags & F.RESUME_NEEDED, st
    assert st.uptime_ms - t_lost >= P.ESTOP_AUTO_RESUME_MS + 1000 and not sim.events(E.RESUMED)

    sim = Sim()
    sim.distance(0)
    t = release(sim, None)  # no host at all: nothing here asks for STATUS
    sim.advance_ms(P.ESTOP_AUTO_RESUME_MS - 1000)
    t_fault = sim.now_us / 1000
    sim.fault(FAULT_NOECHO)  # pings without an echo for 100 ms (a ping every ~35 ms): the zone is not known empty
    sim.advance_ms(100)
    sim.fault(FAULT_NONE)
    sim.run_until(lambda: sim.events(E.RESUMED), P.ESTOP_AUTO_RESUME_MS + 500, heartbeat_ms=None)
    resumed = sim.events(E.RESUMED)[0]
    assert resumed.detail == P.ResumeReason.AUTO and not sim.events(E.HOST_FOUND)
    assert t_fault + P.ESTOP_AUTO_RESUME_MS <= resumed.time_ms <= t_fault + 100 + P.ESTOP_AUTO_RESUME_MS + 100, (t, resumed)
