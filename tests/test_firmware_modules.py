"""The firmware's command rules and what protocol/seagr.toml generates for both sides: each command's NACK under
STOP, the e-stop, a save and the gate; a gesture without its GESTURES row fails the build; GREET's per-gesture flag
decides the host and the board alike; the renamed slew key's old EEPROM images and backups still load."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from fwsim import Sim

from seagr import _protocol as P
from seagr.board.config import load_backup, name_of, parse_assignment
from seagr.board.frame import crc16

ROOT = Path(__file__).resolve().parent.parent
K, R = P.ConfigKey, P.NackReason
ACK = "ack"
LATE = "ack, late"  # CONFIG_SAVE: no answer until the image is written, then ACK


# --- the gesture enum and its two consumers --------------------------------------------------------

WAVE_ROW = '  ["wave", 10, "one arm raised and waved (a gesture added by a test)", {greet = %s}],\n'
NOD_ROW = "    {15u, 3u, 0u, 500u, {{102u, EASE_SMOOTH, {15, 0, 0, 0, 0}}, {26u, EASE_SMOOTH, {15, 0, 0, 0, 0}}, {128u, EASE_SMOOTH, {0, 0, 0, 0, 0}}}},\n"


def copy_with_wave(tmp_path: Path, greet: bool, row: bool) -> Path:
    """A copy of the definition, generator, core, simulator and host with gesture 10 "wave" appended to the
    enum (GREET may name it when greet) and regenerated; with row, GESTURES gets its row (a nod's keyframes)."""
    repo = tmp_path / "repo"
    for rel in ("protocol", "tools", "host/seagr", "firmware/arduino/lib/seagr", "firmware/arduino/sim"):
        shutil.copytree(ROOT / rel, repo / rel, ignore=shutil.ignore_patterns("__pycache__"))
    toml = repo / "protocol" / "seagr.toml"
    text = toml.read_text()
    last = text.index("\n", text.index('["step_back", 9,')) + 1
    toml.write_text(text[:last] + WAVE_ROW % ("true" if greet else "false") + text[last:])
    gen = subprocess.run([sys.executable, str(repo / "tools" / "gen_protocol.py")], capture_output=True, text=True)
    assert gen.returncode == 0, gen.stderr
    if row:
        src = repo / "firmware/arduino/lib/seagr/seagr_gesture.c"
        text = src.read_text()
        end = text.index("};\nSEAGR_GESTURE_TABLE_CHECK(GESTURES);")
        src.write_text(text[:end] + NOD_ROW + text[end:])
    return repo


def compile_gestures(repo: Path, compiler: list[str]) -> subprocess.CompletedProcess:
    core = repo / "firmware/arduino/lib/seagr"
    return subprocess.run([*compiler, "-Wall", "-Wextra", "-Werror", "-fsyntax-only", f"-I{core}", str(core / "seagr_gesture.c")],
                          capture_output=True, text=True)


COMPILERS = {"gcc": [os.environ.get("CC", "gcc"), "-std=c11"],
             "avr-gcc": ["avr-gcc", "-mmcu=atmega328p", "-DF_CPU=16000000L", "-Os", "-std=gnu11"]}


@pytest.mark.parametrize("compiler", COMPILERS)
def test_a_gesture_without_its_gestures_row_fails_the_build(tmp_path, compiler):
    missing = compile_gestures(copy_with_wave(tmp_path / "missing", greet=True, row=False), COMPILERS[compiler])
    assert missing.returncode != 0
    assert "GESTURES needs one row per gesture of protocol/seagr.toml" in missing.stderr
    assert compile_gestures(copy_with_wave(tmp_path / "with_row", greet=True, row=True), COMPILERS[compiler]).returncode == 0


# Run in a process of its own with the copy's host package and simulator library: the host's catalogue and
# registry checks and the board's answer to GREET naming gesture 10, as JSON.
WAVE_PROBE = r'''
import json, sys
from pathlib import Path
import seagr
from seagr import _protocol as P
from seagr.greeting.culture import Catalogue, CatalogueError, parse_gesture
from seagr.greeting.registry import Registry, RegistryError
from fwsim import Sim

tmp = Path(sys.argv[1])
out = {"package": seagr.__file__, "gesture": P.Gesture.WAVE.value}
try:
    out["parse"] = parse_gesture("wave") == P.Gesture.WAVE
except ValueError:
    out["parse"] = False
venue = tmp / "venue.toml"
venue.write_text('[[culture]]\nkey = "neutral"\ngesture = "wave"\n', encoding="utf-8")
try:
    out["catalogue"] = Catalogue.default().extend(venue).cultures[0].gesture_override == P.Gesture.WAVE
except CatalogueError:
    out["catalogue"] = False
registry = tmp / "registry.csv"
registry.write_text("badge_id,name,nationality,preferred_language,greeting_preference,face_analysis_consent\n"
                    "A1,Ann,Japan,ja,wave,yes\n", encoding="utf-8")
try:
    out["registry"] = Registry.load(registry).lookup("A1").greeting_preference == P.Gesture.WAVE
except RegistryError:
    out["registry"] = False
sim = Sim()
sim.hello()
sim.engage()
seq = sim.send(P.Greet(0, P.Gesture.WAVE, P.Q15_ONE, P.Q15_ONE, P.Tone.NORMAL))
sim.advance_ms(20)
got = sim.answer_to(seq, P.Greet.ID)
out["board"] = "ack" if got == [P.Ack(seq, P.Greet.ID)] else [P.NackReason(m.reason).name.lower() for m in got if isinstance(m, P.Nack)]
out["started"] = [e.detail for e in sim.events(P.EventKind.GESTURE_STARTED)]
print(json.dumps(out))
'''


@pytest.mark.parametrize("greet", [False, True], ids=["flag off", "flag on"])
def test_greet_flag_decides_the_host_and_the_board_alike(tmp_path, greet):
    """Gesture 10 appended with its greet flag: off, the host's catalogue, registry and preference parsing refuse it
    as the board NACKs it (bad_gesture); on, both accept it and the board plays it."""
    repo = copy_with_wave(tmp_path, greet=greet, row=True)
    core, sim_dir, build = repo / "firmware/arduino/lib/seagr", repo / "firmware/arduino/sim", repo / "build"
    build.mkdir()
    cc = subprocess.run([os.environ.get("CC", "gcc"), "-std=c11", "-O1", "-Wall", "-Wextra", "-Werror", f"-I{core}", f"-I{sim_dir}",
                         "-fPIC", "-shared", *map(str, sorted(core.glob("*.c"))), str(sim_dir / "sim_hal.c"),
                         str(sim_dir / "sim_model.c"), "-o", str(build / "libseagr_sim.so")], capture_output=True, text=True)
    assert cc.returncode == 0, cc.stderr
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(repo / "host"), str(ROOT / "tests")]), SEAGR_NATIVE_DIR=str(build))
    probe = subprocess.run([sys.executable, "-c", WAVE_PROBE, str(tmp_path)], capture_output=True, text=True, env=env, timeout=120)
    assert probe.returncode == 0, probe.stderr
    out = json.loads(probe.stdout)
    assert Path(out["package"]).is_relative_to(repo) and out["gesture"] == 10
    assert (out["parse"], out["catalogue"], out["registry"]) == (greet, greet, greet)
    assert out["board"] == ("ack" if greet else ["bad_gesture"])
    assert out["started"] == ([10] if greet else [])


def test_greet_gestures_are_the_flagged_rows_and_the_host_derives_from_them():
    from seagr.greeting.culture import GREET_GESTURES as CATALOGUE_GESTURES
    assert P.GREET_GESTURES == frozenset(P.Gesture) - {P.Gesture.REST, P.Gesture.STEP_BACK}
    assert set(CATALOGUE_GESTURES.values()) == P.GREET_GESTURES - {P.Gesture.DEFAULT}


# --- slew_us_per_frame, renamed slew_us_per_period ---------------------------------------------------

# SEAGR_CONFIG_LAYOUT of the firmware before the rename (keys 1-14, key 14 named slew_us_per_frame): the
# layout id in every slot image it saved, and that image's data bytes (followup_ms, key 15, came later)
FORMER_LAYOUT = 0x0024
FORMER_DATA_BYTES = P.CONFIG_DATA_BYTES - 2


def config_value(sim: Sim, key: int, index: int = 0) -> int:
    start = len(sim.frames)
    sim.command(P.ConfigGet(key, index))
    return sim.of_type(P.Config, start)[-1].value


def test_an_image_saved_under_the_former_key_name_keeps_its_values():
    assert (FORMER_LAYOUT, FORMER_DATA_BYTES) in P.CONFIG_READABLE_LAYOUTS and FORMER_LAYOUT != P.CONFIG_LAYOUT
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
        """The saved data of keys 1-14 under another layout id, as the firmware of that layout writes it; True when
        booted on it."""
        old = image[:P.EEPROM_HEADER_BYTES + FORMER_DATA_BYTES]
        old[1:3] = layout.to_bytes(2, "little")
        old[4] = FORMER_DATA_BYTES
        old += crc16(bytes(old)).to_bytes(2, "big")
        for i, b in enumerate(old):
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
    assert load_backup(backup) == [(K.D_MIN_MM, 0, 650), (K.SLEW_US_PER_PERIOD, 0, 20)]
    assert parse_assignment("slew_us_per_frame=20") == parse_assignment("slew_us_per_period=20")
    assert name_of(K.SLEW_US_PER_PERIOD, 0) == "slew_us_per_period"
    with pytest.raises(ValueError, match="unknown key 'slew_us_per_servo_frame'"):
        parse_assignment("slew_us_per_servo_frame=20")


# --- each command under each condition ------------------------------------------------------------

def fresh(condition: str) -> tuple[Sim, int | None]:
    """A board, host online, in one condition; the seq of the CONFIG_SAVE that is writing, if one is."""
    sim = Sim()
    save_seq = None
    sim.hello()
    if condition == "engaged":
        sim.engage()
    elif condition in ("follow-up", "done"):  # greeted: the follow-up's window open, or the follow-up already run
        sim.engage()
        for _ in range(1 if condition == "follow-up" else 2):
            sim.command(NOD_FAST)
            sim.run_until(lambda: sim.gate() == G.DONE, 500, step_ms=1)
    elif condition == "stopped":
        sim.command(P.Stop())
    elif condition == "estop":
        sim.estop(False)
        sim.run_until(lambda: sim.events(P.EventKind.ESTOP_OPEN), 100, step_ms=1)
    elif condition == "loop open":  # open for less than the debounce: nothing latched yet
        sim.estop(False)
        sim.advance_ms(2)
    elif condition in ("saving", "saving, engaged"):
        sim.command(P.ConfigSet(K.DWELL_MS, 0, 0))  # engaged at the next ping, well within the save (240 ms)
        save_seq = sim.send(P.ConfigSave())
        sim.advance_ms(5)
        if condition == "saving, engaged":
            sim.engage()
    assert sim.gate() == GATE_IN[condition]
    return sim, save_seq


def answer(sim: Sim, msg: P.Message, save_seq: int | None) -> str:
    """ACK, LATE or the NACK reason's name of one command; while a save writes, its late ACK must come after
    that answer (the command was answered while the save was writing)."""
    start = len(sim.frames)
    seq = sim.send(msg)
    sim.advance_ms(10)
    got = sim.answer_to(seq, msg.ID, start)
    if not got and isinstance(msg, P.ConfigSave):
        sim.run_until(lambda: sim.answer_to(seq, msg.ID, start), 1000)
        got = sim.answer_to(seq, msg.ID, start)
        return LATE if got == [P.Ack(seq, msg.ID)] else f"late {got}"
    assert len(got) == 1, got
    if save_seq is not None:
        answered = next(i for i in range(start, len(sim.frames)) if sim.frames[i].msg == got[0])
        sim.run_until(lambda: sim.answer_to(save_seq, P.ConfigSave.ID, answered + 1), 1000)
    return ACK if isinstance(got[0], P.Ack) else R(got[0].reason).name.lower()


G = P.GateState
GATE_IN = {"idle": G.IDLE, "engaged": G.ENGAGED, "stopped": G.STOPPED, "estop": G.STOPPED, "loop open": G.IDLE,
           "saving": G.IDLE, "saving, engaged": G.ENGAGED, "follow-up": G.DONE, "done": G.DONE}
CONDITIONS = tuple(GATE_IN)
N = len(CONDITIONS)
GREET = P.Greet(0, P.Gesture.DEFAULT, P.Q15_ONE, P.Q15_ONE, P.Tone.NORMAL)
NOD_FAST = P.Greet(0, P.Gesture.DEFAULT, P.Q15_ONE, P.Q15_ONE // 10, P.Tone.NORMAL)  # a nod in 50 ms
WS, STOP = "wrong_state", "stopped"
# what each command gets in each condition (PROTOCOL.md: "When a command may run")
EXPECTED = {
    "greet": (GREET, (WS, ACK, STOP, STOP, WS, WS, ACK, ACK, WS)),
    "set servo key": (P.ConfigSet(K.SERVO_NEUTRAL_US, P.Servo.HEAD, 1500), (ACK, WS, STOP, STOP, ACK, ACK, WS, WS, WS)),
    "set base_fitted": (P.ConfigSet(K.BASE_FITTED, 0, 0), (ACK, WS, STOP, STOP, ACK, ACK, WS, WS, WS)),
    "set slew": (P.ConfigSet(K.SLEW_US_PER_PERIOD, 0, 60), (ACK, WS, STOP, STOP, ACK, ACK, WS, WS, WS)),
    "e-stop loop off": (P.ConfigSet(K.ESTOP_ENABLED, 0, 0), (ACK, WS, STOP, STOP, STOP, ACK, WS, WS, WS)),
    "e-stop loop on": (P.ConfigSet(K.ESTOP_ENABLED, 0, 1), (ACK,) * N),
    "set d_min": (P.ConfigSet(K.D_MIN_MM, 0, 600), (ACK,) * N),
    "set followup_ms": (P.ConfigSet(K.FOLLOWUP_MS, 0, 0), (ACK,) * N),
    "bad value first": (P.ConfigSet(K.SERVO_NEUTRAL_US, P.Servo.HEAD, 3000), ("bad_value",) * N),
    "bad key first": (P.ConfigSet(99, 0, 0), ("bad_key",) * N),
    "bad gesture first": (P.Greet(0, P.Gesture.REST, P.Q15_ONE, P.Q15_ONE, 0), ("bad_gesture",) * N),
    "save": (P.ConfigSave(), (LATE, WS, WS, WS, LATE, WS, WS, WS, WS)),
    "defaults": (P.ConfigDefaults(), (ACK, WS, STOP, STOP, ACK, WS, WS, WS, WS)),
    "get": (P.ConfigGet(K.D_MIN_MM, 0), (ACK,) * N),
    "status": (P.StatusReq(), (ACK,) * N),
    "heartbeat": (P.Heartbeat(0), (ACK,) * N),
    "stop": (P.Stop(), (ACK,) * N),
    "resume": (P.Resume(), (ACK, ACK, ACK, STOP, STOP, ACK, ACK, ACK, ACK)),
    "hello": (P.HelloReq(), (ACK,) * N),
}


@pytest.mark.parametrize("condition", CONDITIONS)
def test_each_command_gets_its_rule_s_answer(condition):
    """One rule per command row, enforced by dispatch: payload reasons first, then saving, STOP, the e-stop, the gate."""
    got = {}
    for name, (msg, _expected) in EXPECTED.items():
        sim, save_seq = fresh(condition)
        got[name] = answer(sim, msg, save_seq)
    want = {name: expected[CONDITIONS.index(condition)] for name, (_msg, expected) in EXPECTED.items()}
    assert got == want
