"""Configuration on the simulated board: defaults, CONFIG_GET/SET all or nothing, CONFIG_SAVE to EEPROM with CRC and layout, corruption recovered."""
from __future__ import annotations

import pytest
from fwsim import CONFIG_IMAGE_BYTES, EEPROM_WRITE_US, Sim

from seagr import _protocol as P

K = P.ConfigKey
R = P.NackReason
SLOT0, SLOT1 = P.EEPROM_SLOTS  # the first save from a blank EEPROM goes to slot 1


def get(sim: Sim, key: int, index: int = 0) -> int:
    start = len(sim.frames)
    sim.command(P.ConfigGet(key, index))
    got = sim.of_type(P.Config, start)
    assert got and (got[-1].key, got[-1].index) == (key, index)
    return got[-1].value


def save(sim: Sim, limit_ms: float = 1000) -> P.Message:
    """CONFIG_SAVE; its one answer with the seq normalised to 0 (so tests compare only id and reason)."""
    start = len(sim.frames)
    seq = sim.send(P.ConfigSave())
    sim.run_until(lambda: sim.answer_to(seq, P.ConfigSave.ID, start), limit_ms, step_ms=1)
    (answer,) = sim.answer_to(seq, P.ConfigSave.ID, start)
    return type(answer)(0, *list(vars(answer).values())[1:])


def test_defaults_match_the_protocol(sim):
    for key, spec in P.CONFIG_SPECS.items():
        if spec.per_servo:
            assert [get(sim, key, ch) for ch in P.Servo] == list(spec.default), key
        else:
            assert get(sim, key) == spec.default, key


def test_refused_set_changes_nothing(sim):
    for key, index, value, reason in [(K.D_MAX_MM, 0, 600, R.BAD_VALUE),  # d_min + hysteresis >= d_max
                                      (K.SERVO_MIN_US, 0, 1600, R.BAD_VALUE),  # above its neutral
                                      (K.DWELL_MS, 3, 100, R.BAD_KEY),
                                      (99, 0, 1, R.BAD_KEY)]:
        start = len(sim.frames)
        seq = sim.send(P.ConfigSet(key, index, value))
        sim.advance_ms(15)
        assert sim.answer_to(seq, P.ConfigSet.ID, start) == [P.Nack(seq, P.ConfigSet.ID, reason)]
        assert not sim.of_type(P.Config, start)
    assert get(sim, K.D_MAX_MM) == P.CONFIG_SPECS[K.D_MAX_MM].default
    assert get(sim, K.SERVO_MIN_US, 0) == P.CONFIG_SPECS[K.SERVO_MIN_US].default[0]


def test_set_save_and_survive_reset(sim):
    sim.command(P.ConfigSet(K.D_MIN_MM, 0, 700))
    sim.command(P.ConfigSet(K.SERVO_MAX_US, 4, 2000))
    sim.command(P.ConfigSet(K.BASE_FITTED, 0, 1))
    assert save(sim) == P.Ack(0, P.ConfigSave.ID)
    assert not sim.status().flags & P.StatusFlag.CONFIG_DEFAULT
    sim.reset()
    sim.advance_ms(5)
    hello = sim.of_type(P.Hello)[-1]
    assert hello.capabilities & P.Capability.BASE_DRIVE
    boot_events = [m for m in sim.frames[-3:] if isinstance(m.msg, P.Event)]
    assert not [e for e in boot_events if e.msg.event == P.EventKind.CONFIG_DEFAULTS]
    sim.hello()
    assert get(sim, K.D_MIN_MM) == 700 and get(sim, K.SERVO_MAX_US, 4) == 2000 and get(sim, K.BASE_FITTED) == 1
    assert not sim.status().flags & P.StatusFlag.CONFIG_DEFAULT
    # the new d_min is what the gate uses: 600 mm is now too close
    sim.distance(600)
    sim.run(300)
    assert sim.gate() == P.GateState.TOO_CLOSE


def test_save_writes_only_changed_bytes_one_at_a_time(sim):
    for _slot in (SLOT1, SLOT0):  # blank EEPROM: each slot's first image is written whole, 3.4 ms a byte
        t0, w0 = sim.now_us, sim.eeprom_writes()
        save(sim)
        assert (sim.now_us - t0) / 1000 >= (sim.eeprom_writes() - w0) * EEPROM_WRITE_US / 1000 * 0.95
        assert sim.eeprom_writes() - w0 >= CONFIG_IMAGE_BYTES - 8  # a few bytes happen to be 0xFF already
    assert sim.problem("eeprom_write_busy") == 0
    sim.command(P.ConfigSet(K.DWELL_MS, 0, 400))
    w0 = sim.eeprom_writes()
    save(sim)
    # into slot 1 again: its sequence number, the value (300 -> 400: both bytes) and the CRC
    assert sim.eeprom_writes() - w0 <= 5
    sim.command(P.ConfigSet(K.DWELL_MS, 0, 401))
    w0 = sim.eeprom_writes()
    save(sim)
    assert sim.eeprom_writes() - w0 <= 5


@pytest.mark.parametrize("damage", ["blank", "bit_flip", "crc", "layout", "out_of_range"])
def test_eeprom_corruption_recovered(sim, damage):
    sim.command(P.ConfigSet(K.LEAVE_MS, 0, 2000))
    assert isinstance(save(sim), P.Ack)
    base = SLOT1  # the one slot written so far
    if damage == "blank":
        for a in range(CONFIG_IMAGE_BYTES):
            sim.eeprom_poke(base + a, 0xFF)
    elif damage == "bit_flip":
        sim.eeprom_poke(base + 10, sim.eeprom(base + 10) ^ 0x04)
    elif damage == "crc":
        sim.eeprom_poke(base + CONFIG_IMAGE_BYTES - 1, sim.eeprom(base + CONFIG_IMAGE_BYTES - 1) ^ 0xFF)
    elif damage == "layout":
        sim.eeprom_poke(base + 1, sim.eeprom(base + 1) ^ 1)  # an image written by another layout
    else:
        # a CRC-valid image holding a value out of range (d_min = 0) is refused too
        from seagr.board.frame import crc16
        image = bytearray(sim.eeprom(base + a) for a in range(CONFIG_IMAGE_BYTES))
        h = P.EEPROM_HEADER_BYTES
        image[h:h + 2] = (0).to_bytes(2, "little")
        image[-2:] = crc16(bytes(image[:-2])).to_bytes(2, "big")
        for a, b in enumerate(image):
            sim.eeprom_poke(base + a, b)
    sim.reset()
    boot_us = sim.now_us
    sim.advance_ms(5)
    assert sim.frames[-2].msg.__class__ is P.Hello
    assert sim.frames[-1].msg.event == P.EventKind.CONFIG_DEFAULTS
    sim.hello()
    assert get(sim, K.LEAVE_MS) == P.CONFIG_SPECS[K.LEAVE_MS].default
    assert sim.status().flags & P.StatusFlag.CONFIG_DEFAULT
    # and the robot works on its defaults (nobody was in front at boot: three pings without an echo)
    sim.run_until(lambda: sim.now_us - boot_us >= 150_000, 200)
    sim.engage()
    assert sim.gate() == P.GateState.ENGAGED


def test_write_failure_is_nacked(sim):
    sim.eeprom_fail(True)
    answer = save(sim)
    assert answer == P.Nack(0, P.ConfigSave.ID, R.EEPROM)
    assert sim.status().flags & P.StatusFlag.CONFIG_DEFAULT


def test_save_refused_unless_idle(sim):
    sim.engage()
    assert save(sim) == P.Nack(0, P.ConfigSave.ID, R.WRONG_STATE)


def test_duplicate_save_while_writing_gets_the_one_late_answer(sim):
    start = len(sim.frames)
    seq = sim.send(P.ConfigSave())
    sim.advance_ms(50)
    sim.send(P.ConfigSave(), seq=seq)  # retransmitted while the EEPROM is still being written
    sim.advance_ms(400)
    assert sim.answer_to(seq, P.ConfigSave.ID, start) == [P.Ack(seq, P.ConfigSave.ID)]
    sim.send(P.ConfigSave(), seq=seq)  # after the answer: re-answered from memory, not written again
    sim.advance_ms(10)
    assert sim.answer_to(seq, P.ConfigSave.ID, start) == [P.Ack(seq, P.ConfigSave.ID)] * 2
    assert sim.status().duplicates == 2


def test_config_defaults_restores(sim):
    sim.command(P.ConfigSet(K.HOST_TIMEOUT_MS, 0, 3000))
    sim.command(P.ConfigSet(K.SERVO_NEUTRAL_US, 1, 1700))
    sim.run(800)
    assert sim.servo_us(P.Servo.TORSO) == 1700
    sim.command(P.ConfigDefaults())
    sim.run(800)
    assert get(sim, K.HOST_TIMEOUT_MS) == P.CONFIG_SPECS[K.HOST_TIMEOUT_MS].default
    assert sim.servo_us(P.Servo.TORSO) == P.CONFIG_SPECS[K.SERVO_NEUTRAL_US].default[P.Servo.TORSO]
    assert sim.status().flags & P.StatusFlag.CONFIG_DEFAULT


def test_host_timeout_setting_is_used(sim):
    sim.command(P.ConfigSet(K.HOST_TIMEOUT_MS, 0, 500))
    sim.engage()
    engaged_us = next(t for t, _, to in sim.transitions if to == P.GateState.ENGAGED)
    sim.run_until(lambda: sim.gate() == P.GateState.GREETING, 1000, step_ms=1)
    greeting_us = next(t for t, _, to in sim.transitions if to == P.GateState.GREETING)
    assert 500 <= (greeting_us - engaged_us) / 1000 <= 501
