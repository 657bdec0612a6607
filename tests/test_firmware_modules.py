"""What protocol/seagr.toml generates for both sides: the renamed slew key's old EEPROM images and backups still load."""
from __future__ import annotations

import json

import pytest
from fwsim import Sim

from seagr import _protocol as P
from seagr.board.config import load_backup, name_of, parse_assignment
from seagr.board.frame import crc16

K = P.ConfigKey


# --- slew_us_per_frame, renamed slew_us_per_period ---------------------------------------------------

# SEAGR_CONFIG_LAYOUT of the firmware before the rename (keys 1-14, key 14 named slew_us_per_frame): the
# layout id in every slot image it saved
FORMER_LAYOUT = 0x0024


def config_value(sim: Sim, key: int, index: int = 0) -> int:
    start = len(sim.frames)
    sim.command(P.ConfigGet(key, index))
    return sim.of_type(P.Config, start)[-1].value


def test_an_image_saved_under_the_former_key_name_keeps_its_values():
    assert (FORMER_LAYOUT, P.CONFIG_DATA_BYTES) in P.CONFIG_READABLE_LAYOUTS and FORMER_LAYOUT != P.CONFIG_LAYOUT
    sim = Sim()
    sim.hello()
    sim.command(P.ConfigSet(K.SLEW_US_PER_PERIOD, 0, 20))
    sim.command(P.ConfigSet(K.D_MIN_MM, 0, 650))
    seq = sim.send(P.ConfigSave())
    sim.run_until(lambda: sim.answer_to(seq, P.ConfigSave.ID), 1000)
    assert sim.answer_to(seq, P.ConfigSave.ID) == [P.Ack(seq, P.ConfigSave.ID)]
    slot = next(a for a in P.EEPROM_SLOTS if sim.eeprom(a) == P.EEPROM_MAGIC)
    image = bytearray(sim.eeprom(slot + i) for i in range(P.CONFIG_IMAGE_BYTES))
    assert image[1] | image[2] << 8 == P.CONFIG_LAYOUT

    def boot_on(layout: int) -> bool:
        """The saved data under another layout id, as the firmware of that layout writes it; True when booted on it."""
        image[1:3] = layout.to_bytes(2, "little")
        image[-2:] = crc16(bytes(image[:-2])).to_bytes(2, "big")
        for i, b in enumerate(image):
            sim.eeprom_poke(slot + i, b)
        start = len(sim.frames)
        sim.reset()
        sim.advance_ms(5)
        sim.hello()
        return not sim.events(P.EventKind.CONFIG_DEFAULTS, start)

    assert boot_on(FORMER_LAYOUT)
    assert (config_value(sim, K.SLEW_US_PER_PERIOD), config_value(sim, K.D_MIN_MM)) == (20, 650)
    assert not boot_on(0x1234)  # the control: a layout it does not know boots on defaults


def test_a_backup_or_set_under_the_former_key_name_means_the_key(tmp_path):
    backup = tmp_path / "calibration.json"
    backup.write_text(json.dumps({"d_min_mm": 650, "slew_us_per_frame": 20}), encoding="utf-8")
    assert load_backup(backup, P) == [(K.D_MIN_MM, 0, 650), (K.SLEW_US_PER_PERIOD, 0, 20)]
    assert parse_assignment("slew_us_per_frame=20", P) == parse_assignment("slew_us_per_period=20", P)
    assert name_of(P, K.SLEW_US_PER_PERIOD, 0) == "slew_us_per_period"
    with pytest.raises(ValueError, match="unknown key 'slew_us_per_servo_frame'"):
        parse_assignment("slew_us_per_servo_frame=20", P)
