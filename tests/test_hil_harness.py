"""The simavr harness's own parts (the e-stop pin, the TIFR1 fix, the servo check, LED, the EEPROM's programming time) and the board layer's pins doing what the HAL promises, a save cut by a reset included; the process contract both simulators share is tests/test_sim_contract.py's."""
from __future__ import annotations

import collections
import subprocess
import time

import pytest
from hil import AVR_DIR, SERVO_JITTER_US, SIMAVR, RawClient, Simavr, record, require_binaries

from seagr import _protocol as P
from seagr.board import frame
from seagr.sim.simulator import Simulator

S = P.Servo
E = P.EventKind
K = P.ConfigKey


def test_a_missing_elf_is_a_clear_error(tmp_path):
    """A missing ELF: exit 2 and a message naming it (the contract's own options: tests/test_sim_contract.py); run
    directly, not through the launcher, which would only say that no pty came."""
    require_binaries()
    r = subprocess.run([str(SIMAVR), "--elf", str(tmp_path / "none.elf")], capture_output=True, text=True, timeout=10)
    assert r.returncode == 2 and "none.elf" in r.stderr and r.stdout == ""


@pytest.mark.parametrize("start", ["closed", "open"])
def test_estop_loop_drives_d7_low_when_closed_and_high_when_open(start):
    """`--estop` sets D7 at every (re)start, `estop open|closed` changes it; a closed loop stays low while the
    program has D7's pull-up on and writes PORTD (a test ELF that prints D7's level on every change)."""
    import serial

    elf = AVR_DIR / "test_estop.elf"
    assert elf.exists(), "build/avr/test_estop.elf is missing: run make test"
    with Simulator("avr", extra_args=["--elf", str(elf)], estop=start) as sim:
        with serial.Serial(sim.pty, P.BAUD, timeout=1.0) as port:
            assert port.read(1) == (b"0" if start == "closed" else b"1")
            steps = ["open", "closed", "open"] if start == "closed" else ["closed", "open"]
            for state in steps:
                sim.send(f"estop {state}")
                assert port.read(1) == (b"0" if state == "closed" else b"1"), state
        sim.send("stats")
        sim.send("quit")
        assert sim.proc.wait(10) == 0
        sim.stop()
        assert "M estop_closed 0" in sim.trace() and "M estop_pin 1" in sim.trace()


@pytest.mark.parametrize("stock", [False, True], ids=["fixed", "stock-simavr"])
def test_tifr1_write_clears_only_the_flags_written_as_1(stock, monkeypatch):
    """A test ELF raises OCF1A (its interrupt enabled, pending) and OCF1B, writes TIFR1 = _BV(OCF1B) and reports:
    with the harness's handler OCF1A and its interrupt survive; with simavr's stock handler (SEAGR_SIMAVR_STOCK_TIFR1)
    both flags are gone and compare A never runs, which is what stretched servo pulses by 32,768 us."""
    import serial

    elf = AVR_DIR / "test_tifr1.elf"
    assert elf.exists(), "build/avr/test_tifr1.elf is missing: run make test"
    monkeypatch.delenv("SEAGR_SIMAVR_STOCK_TIFR1", raising=False)
    if stock:
        monkeypatch.setenv("SEAGR_SIMAVR_STOCK_TIFR1", "1")  # the harness reads it at its start
    with Simulator("avr", extra_args=["--elf", str(elf)]) as sim:
        with serial.Serial(sim.pty, P.BAUD, timeout=5.0) as port:
            line = port.readline().decode().strip()
    if stock:
        assert line == "TIFR1 FAIL before=06 after=00 compa_runs=00", line
    else:
        assert line == "TIFR1 ok before=06 after=02 compa_runs=01", line


def test_hil_fails_on_a_servo_pulse_longer_than_2500_us():
    """The harness's central check (run by Simavr.close on every HIL run) refuses a stretched pulse."""
    from hil import SERVO_MAX_PULSE_US, Run, check_servo_pulses

    check_servo_pulses(Run(servo=[(10, 0, 1500), (30, 0, SERVO_MAX_PULSE_US)], measures={"servo0_max_us": 2500}))
    with pytest.raises(AssertionError, match="longer than"):
        check_servo_pulses(Run(servo=[(10, 0, 1500), (30, 0, 1500 + 32768)]))
    with pytest.raises(AssertionError, match="longer than"):
        check_servo_pulses(Run(measures={"servo3_max_us": 34268}))


def test_servo_pulses_are_exact_and_the_base_is_off_until_fitted():
    """At rest every joint pulses exactly its 1500 us neutral every 20 ms; channel 5 (base) sends no pulse
    until base_fitted is set, then pulses at its neutral, and a step-back drives it back and stops it."""
    with Simavr(speed=0.0, label="servo-base") as sim, RawClient(sim.pty) as c:
        c.wait_for(lambda m: isinstance(m, P.Hello))
        sim.wait_sim_ms(500)
        m = sim.stats()
        for ch in range(5):
            assert 1500 - SERVO_JITTER_US <= m[f"servo{ch}_min_us"] <= m[f"servo{ch}_max_us"] <= 1500 + SERVO_JITTER_US
            assert m[f"servo{ch}_pulses"] == pytest.approx(m["sim_ms"] / 20, abs=3)
            series = sim.servo_series(ch)
            held_ms = collections.Counter()  # how long each width was held; a delayed edge is a lone blip
            for (t, us), (t_next, _) in zip(series, series[1:] + [(m["sim_ms"], 0)]):
                held_ms[us] += t_next - t
            assert held_ms.most_common(1)[0][0] == 1500, series
        assert m["servo5_pulses"] == 0
        t_fit = m["sim_ms"]  # before the request: the first 1500 us base pulse may come before the reply is read
        cfg = c.request(P.ConfigSet(P.ConfigKey.BASE_FITTED, 0, 1), 1, P.Config)
        assert cfg.value == 1
        sim.send("distance 300")
        sim.wait_sim_ms(t_fit + 1500)
    base = [(t, us) for t, us in sim.servo_series(P.Servo.BASE) if t >= t_fit]
    assert base and abs(base[0][1] - 1500) <= SERVO_JITTER_US, base  # a delayed edge can move it, as any pulse
    driving = [(t, us) for t, us in base if us and abs(us - 1500) > SERVO_JITTER_US]
    assert driving, f"the base never drove back: {base}"
    drive_ms = max(t for t, _ in driving) - min(t for t, _ in driving)
    assert 600 <= drive_ms <= 1000, f"base drove back for {drive_ms} ms"
    assert abs(base[-1][1] - 1500) <= SERVO_JITTER_US, "the base did not stop after driving back"


def test_trigger_pulse_is_at_least_10_us_and_led_blinks_while_host_is_offline():
    """The HAL's TRIG pulse (ended by a timer compare, not a busy wait) is 10-20 us; with no host the LED blinks."""
    with Simavr("0 distance 0\n", speed=0.0, label="trig-led") as sim, RawClient(sim.pty) as c:
        c.wait_for(lambda m: isinstance(m, P.Hello))
        sim.wait_sim_ms(600)
        a = sim.stats()
        sim.wait_sim_ms(a["sim_ms"] + 1500)
        b = sim.stats()
    assert 10 <= a["trig_min_us"] <= a["trig_max_us"] <= 20
    assert a["sonar_pings"] >= 600 / 45  # the empty scene: a ping after each ~38 ms out-of-range echo
    toggles_per_s = (b["led_changes"] - a["led_changes"]) / ((b["sim_ms"] - a["sim_ms"]) / 1000)
    assert toggles_per_s > 0.5, "the status LED did not blink with the host offline"


def test_config_saved_to_eeprom_survives_a_reset():
    """CONFIG_SET + CONFIG_SAVE write the ATmega328P's EEPROM through the HAL (one byte at a time, never
    blocking); after a reset the board boots with the saved value and without the defaults event. The harness
    programs a byte in 3.4 ms as the chip does (simavr alone: at once), so the save takes that long a byte and
    the loop never waits on it."""
    with Simavr(speed=0.0, trace_uart=True, label="eeprom") as sim:
        with RawClient(sim.pty) as c:
            c.wait_for(lambda m: isinstance(m, P.Event) and m.event == P.EventKind.CONFIG_DEFAULTS)  # blank EEPROM
            assert c.request(P.ConfigSet(P.ConfigKey.D_MIN_MM, 0, 620), 1, P.Config).value == 620
            start = c.count()
            c.send(P.ConfigSave(), 2)
            ans = c.wait_for(lambda m: isinstance(m, (P.Ack, P.Nack)) and m.acked_seq == 2, 10, start)
            assert isinstance(ans, P.Ack), ans
            status = c.request(P.StatusReq(), 3, P.Status)
            assert not status.flags & P.StatusFlag.CONFIG_DEFAULT
        saved = sim.stats()
        sim.wait_held()
        with RawClient(sim.pty) as c:
            c.wait_for(lambda m: isinstance(m, P.Hello))
            assert c.request(P.ConfigGet(P.ConfigKey.D_MIN_MM, 0), 4, P.Config).value == 620
            # the boot's frames (HELLO, then CONFIG_DEFAULTS on a blank or bad EEPROM) came before this answer
            assert P.EventKind.CONFIG_DEFAULTS not in [m.event for _, m in c.messages(P.Event)]
        m = sim.stats()
    assert m["resets"] == 1
    written = saved["eeprom_writes"]
    assert 0.9 * P.CONFIG_IMAGE_BYTES <= written <= P.CONFIG_IMAGE_BYTES, f"{written} bytes: a blank slot takes " \
        "every byte of the image that is not 0xFF already"
    save = next(u for u in sim.uart_frames("rx") if isinstance(u.decoded(), frame.Frame)
                and u.decoded().msg_id == P.ConfigSave.ID)
    ack = next(u for u in sim.uart_frames("tx") if u.start_us > save.end_us and isinstance(u.decoded(), frame.Frame)
               and u.decoded().msg_id == P.Ack.ID and u.decoded().message().acked_seq == 2)
    took_ms = (ack.start_us - save.end_us) / 1000
    assert written * 3.4 <= took_ms <= written * 3.4 + 60, f"{written} bytes saved in {took_ms:.1f} ms"
    record("eeprom-save", bytes_written=written, save_ms=round(took_ms, 1), loop_max_us=m["loop_max_us"])
    assert m["loop_max_us"] < 3400, "the loop waited on the EEPROM (longer than one byte's programming)"


def events_of(c: RawClient) -> list[P.Event]:
    return [m for _, m in c.messages(P.Event)]


def kinds(events: list[P.Event]) -> list[int]:
    return [e.event for e in events]


# AVR only: the reset is the port's close, as on an Uno, timed by the wall clock at a tenth of real time (the native
# board resets at every 0.5 ms of a save in virtual time: test_firmware_safety.py), and the EEPROM is the chip's model.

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
        sim.wait_held()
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
            sim.wait_held()  # closed: the harness holds the board in reset (within 0.2 ms simulated) until the next open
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
