"""HIL tests on the real AVR binary: the D7 e-stop loop, one greeting per visit across a boot, a CONFIG_SAVE that survives a reset at any instant, the slew limit."""
from __future__ import annotations

import time

from hil import SERVO_JITTER_US, RawClient, Simavr, largest_joint_step, record
from seagr import _protocol as P

S = P.Servo
E = P.EventKind
K = P.ConfigKey
JOINTS = (S.HEAD, S.TORSO, S.LEFT_SHOULDER, S.RIGHT_SHOULDER, S.RIGHT_ELBOW)
SLEW = P.CONFIG_SPECS[K.SLEW_US_PER_PERIOD].default
HOLD_MS = 40  # no joint's pulse changes later than this after the loop opens
T_OPEN, T_CLOSE = 580, 2500  # the e-stop scenario: the loop opens while the fallback nod goes down (about 484-653 ms)


def events_of(c: RawClient) -> list[P.Event]:
    return [m for _, m in c.messages(P.Event)]


def kinds(events: list[P.Event]) -> list[int]:
    return [e.event for e in events]


def moved_after(sim: Simavr, t_ms: float, t_end_ms: float | None = None) -> list[tuple[int, int, int]]:
    """Joint pulse changes after t_ms (until t_end_ms) beyond the edge jitter of the value held at t_ms."""
    out = []
    for ch in JOINTS:
        series = sim.servo_series(ch)
        held = [us for t, us in series if t <= t_ms]
        base = held[-1] if held else None
        for t, us in series:
            if t > t_ms and (t_end_ms is None or t <= t_end_ms) and base is not None and abs(us - base) > SERVO_JITTER_US:
                out.append((t, ch, us))
    return out


def test_estop_on_the_avr_latches_holds_and_releases_to_idle():
    """A silent host, a visitor walks in and gets the fallback nod; the loop opens in the middle of it: STOP
    with reason e-stop, the head holds within 40 ms, STATUS says so and RESUME does not release it; the loop
    closes and after about 1 s the board is idle again, moves nothing, and does not greet the visitor who
    is still there until they leave and come back."""
    scenario = (f"0 distance 3500\n80 distance 1500\n{T_OPEN} estop open\n{T_CLOSE} estop closed\n"
                "6000 distance 3500\n7500 distance 1500\n")
    with Simavr(scenario, speed=0.0, label="estop") as sim, RawClient(sim.pty) as c:
        c.wait_for(lambda m: isinstance(m, P.Hello))
        c.wait_for(lambda m: isinstance(m, P.Event) and m.event == E.ESTOP_OPEN, 30)
        status = c.request(P.StatusReq(), 1, P.Status)
        assert status.flags & P.StatusFlag.ESTOP_OPEN and status.gate_state == P.GateState.STOPPED
        c.send(P.Resume(), 2)
        c.wait_for(lambda m: isinstance(m, P.Ack) and m.acked_seq == 2)
        c.send(P.ConfigSet(K.SERVO_NEUTRAL_US, S.HEAD, 1600), 3)
        nack = c.wait_for(lambda m: isinstance(m, (P.Ack, P.Nack)) and m.acked_seq == 3)
        assert isinstance(nack, P.Nack) and nack.reason == P.NackReason.STOPPED
        status = c.request(P.StatusReq(), 4, P.Status)
        assert status.flags & P.StatusFlag.ESTOP_OPEN and status.gate_state == P.GateState.STOPPED
        sim.wait_sim_ms(9500)
        events = events_of(c)
    names = [E(k).name for k in kinds(events)]
    opened = next(e for e in events if e.event == E.ESTOP_OPEN)
    stopped = [e for e in events if e.event == E.STOPPED]
    released = next(e for e in events if e.event == E.ESTOP_RELEASED)
    assert stopped and stopped[0].detail == P.StopReason.ESTOP, names
    assert E.GESTURE_ABORTED in kinds(events), names  # the nod was cut short
    assert T_OPEN - 5 <= opened.time_ms <= T_OPEN + P.ESTOP_DEBOUNCE_MS + 5
    # every joint holds: no change beyond the edge jitter from 40 ms after the opening until the release
    late = moved_after(sim, T_OPEN + HOLD_MS, released.time_ms)
    assert not late, late
    last_change = T_OPEN  # the last pulse, after the opening, further than the jitter from the pulse held at the release
    for ch in JOINTS:
        series = [(t, us) for t, us in sim.servo_series(ch) if t <= released.time_ms]
        held = series[-1][1]
        last_change = max([last_change] + [t for t, us in series if t > T_OPEN and abs(us - held) > SERVO_JITTER_US])
    assert last_change - T_OPEN <= HOLD_MS
    assert T_CLOSE + P.ESTOP_RELEASE_MS - 5 <= released.time_ms <= T_CLOSE + P.ESTOP_RELEASE_MS + 20  # firmware clock vs harness clock
    assert released.gate_state == P.GateState.IDLE
    # released: nothing moves and nobody is greeted while the visitor stays
    assert not moved_after(sim, released.time_ms, 6000)
    assert kinds([e for e in events if released.time_ms < e.time_ms < 6000]).count(E.GESTURE_STARTED) == 0
    # they leave (6.0 s) and come back (7.5 s): greeted again
    back = [e for e in events if e.time_ms >= 7500]
    assert E.ZONE_ENTERED in kinds(back) and E.GESTURE_STARTED in kinds(back), names
    record("estop", estop_event_ms=opened.time_ms - T_OPEN, estop_last_change_ms=last_change - T_OPEN,
           estop_release_ms=released.time_ms - T_CLOSE)


def test_estop_open_at_boot_and_short_glitches_on_the_avr():
    """A loop that is open when the board starts stops it before anything moves; a 3 ms opening is ignored."""
    with Simavr("0 distance 3500\n0 estop open\n", speed=0.0, label="estop-boot") as sim, RawClient(sim.pty) as c:
        c.wait_for(lambda m: isinstance(m, P.Event) and m.event == E.ESTOP_OPEN, 30)
        sim.wait_sim_ms(1500)
        status = c.request(P.StatusReq(), 1, P.Status)
    assert status.gate_state == P.GateState.STOPPED and status.flags & P.StatusFlag.ESTOP_OPEN
    assert not moved_after(sim, 0)
    scenario = "0 distance 3500\n80 distance 1500\n700 estop open\n703 estop closed\n"
    with Simavr(scenario, speed=0.0, label="estop-glitch") as sim, RawClient(sim.pty) as c:
        c.wait_for(lambda m: isinstance(m, P.Hello))
        sim.wait_sim_ms(2500)
        events = events_of(c)
    assert E.ESTOP_OPEN not in kinds(events) and E.GESTURE_DONE in kinds(events)


def test_visitor_inside_at_boot_is_not_greeted_on_the_avr():
    """The board starts with a visitor at 1.5 m and no host: no greeting until they leave and come back."""
    scenario = "0 distance 1500\n4000 distance 3500\n5500 distance 1500\n"
    with Simavr(scenario, speed=0.0, label="boot-in-zone") as sim, RawClient(sim.pty) as c:
        c.wait_for(lambda m: isinstance(m, P.Hello))
        sim.wait_sim_ms(7500)
        events = events_of(c)
    early = [e for e in events if e.time_ms < 4000]
    assert E.ZONE_ENTERED not in kinds(early) and E.GESTURE_STARTED not in kinds(early), kinds(early)
    assert not moved_after(sim, 0, 4000)
    late = [e for e in events if e.time_ms >= 5500]
    assert E.ZONE_ENTERED in kinds(late) and E.FALLBACK_USED in kinds(late), kinds(events)


def config_for(k: int) -> dict:
    """The configuration of save k: three values that differ from save k - 1's and k - 2's."""
    return {(K.D_MIN_MM, 0): 600 + k, (K.DWELL_MS, 0): 350 + 3 * k, (K.SERVO_MAX_US, S.BASE): 2100 + 5 * k}


SLOW = 0.1  # simulated time per wall-clock time in the reset test: 1 ms of wall clock is 100 us on the board


def read_config(c: RawClient, keys, seq: int) -> dict:
    return {(key, index): c.request(P.ConfigGet(key, index), (seq + i) & 0xFF, P.Config, timeout_s=30).value
            for i, (key, index) in enumerate(keys)}


def test_reset_during_config_save_on_the_avr_leaves_old_or_new():
    """Save a changed configuration and close the port (the Uno resets and is held until it opens again) at
    60 points, every 0.5 ms from 0 to 29.5 ms of the board's time after CONFIG_SAVE left the host (its frame
    takes 0.5 ms on the wire; the harness programs an EEPROM byte in 3.4 ms as the chip does, so this save of
    about 6 changed bytes lasts about 20 ms; the board runs at 1/10 of real time here). After each reset the
    board boots on the old or the new image, never on defaults, also when the reset cut a byte's programming
    short (the cell left erased)."""
    keys = list(config_for(0))
    delays_ms = [k * 5 for k in range(60)]  # wall clock: 0 .. 29.5 ms of simulated time, plus the close
    outcomes = []
    with Simavr("0 distance 3500\n", speed=SLOW, label="eeprom-reset") as sim:
        with RawClient(sim.pty) as c:  # both slots hold save 0
            c.wait_for(lambda m: isinstance(m, P.Hello), 30)
            for i, ((key, index), value) in enumerate(config_for(0).items()):
                c.request(P.ConfigSet(key, index, value), i, P.Config, timeout_s=30)
            for seq in (100, 101):
                c.send(P.ConfigSave(), seq)
                c.wait_for(lambda m, seq=seq: isinstance(m, P.Ack) and m.acked_seq == seq, 60)
        time.sleep(0.1)
        old, new, seq = config_for(0), None, 0
        for k, delay in enumerate(delays_ms, start=1):
            with RawClient(sim.pty) as c:  # opening the port starts the board again
                c.wait_for(lambda m: isinstance(m, P.Hello), 30)
                where = f"after a reset {delays_ms[k - 2]} ms (wall) into a save"
                got = read_config(c, keys, seq)
                seq = (seq + len(keys)) & 0xFF
                assert E.CONFIG_DEFAULTS not in kinds(events_of(c)), f"defaults {where}"
                assert got in (old, new), f"neither the old nor the new configuration {where}: {got}"
                if new is not None:
                    outcomes.append("new" if got == new else "old")
                old, new = got, config_for(k)
                for (key, index), value in new.items():
                    c.request(P.ConfigSet(key, index, value), seq, P.Config, timeout_s=30)
                    seq = (seq + 1) & 0xFF
                c.send(P.ConfigSave(), seq)
                seq = (seq + 1) & 0xFF
                time.sleep(delay / 1000)
            time.sleep(0.1)  # closed: the harness holds the board in reset (within 0.2 ms simulated) until the next open
        with RawClient(sim.pty) as c:
            c.wait_for(lambda m: isinstance(m, P.Hello), 30)
            got = read_config(c, keys, seq)
            assert E.CONFIG_DEFAULTS not in kinds(events_of(c))
            assert got in (old, new)
            outcomes.append("new" if got == new else "old")
        cut = sim.stats()["eeprom_writes_cut"]
    assert len(outcomes) == len(delays_ms) and "old" in outcomes and "new" in outcomes, outcomes
    assert cut >= 20, f"only {cut} of the resets landed while a byte was being programmed"
    record("eeprom-reset", reset_points=len(outcomes), kept_old=outcomes.count("old"), got_new=outcomes.count("new"),
           bytes_cut=cut)


def test_slew_limit_over_a_run_with_calibration_changes_on_the_avr():
    """The fallback nod, a step-back, then calibration changes (one while the head glides to a changed
    neutral), STOP and RESUME, CONFIG_DEFAULTS: no joint moves more than the slew limit (plus the edge
    jitter of two pulses) from one frame to the next."""
    scenario = "0 distance 3500\n80 distance 1500\n1500 distance 300\n2300 distance 3500\n"
    with Simavr(scenario, speed=0.0, label="slew") as sim, RawClient(sim.pty) as c:
        c.wait_for(lambda m: isinstance(m, P.Event) and m.event == E.ZONE_LEFT, 30)
        c.request(P.ConfigSet(K.SERVO_MIN_US, S.TORSO, 1450), 1, P.Config)
        c.request(P.ConfigSet(K.SERVO_NEUTRAL_US, S.HEAD, 2000), 2, P.Config)
        c.send(P.Stop(), 3)
        c.send(P.Resume(), 4)
        c.request(P.ConfigSet(K.SERVO_MIN_US, S.HEAD, 1900), 5, P.Config)  # while the head glides up from 1500
        sim.wait_sim_ms(sim.sim_ms() + 300)
        c.send(P.ConfigDefaults(), 6)
        c.wait_for(lambda m: isinstance(m, P.Ack) and m.acked_seq == 6)
        sim.wait_sim_ms(sim.sim_ms() + 1500)
    worst = largest_joint_step(sim.run)
    assert worst <= SLEW + 2 * SERVO_JITTER_US, worst
    assert abs(sim.servo_series(S.HEAD)[-1][1] - 1500) <= SERVO_JITTER_US
    record("slew", largest_joint_step_us=worst)
