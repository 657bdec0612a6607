"""The link protocol on both sides: CRC check value, golden vectors, round trips, generated code."""
from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import vectors
from hypothesis import given, settings
from hypothesis import strategies as st
from native import CCodec

from seagr import _protocol as P
from seagr.board import frame

ROOT = Path(__file__).resolve().parent.parent
C_HEADER = ROOT / "firmware" / "arduino" / "lib" / "seagr" / "seagr_protocol.h"


@pytest.fixture(scope="module")
def ccodec() -> CCodec:
    return CCodec()


def test_crc_check_value_python_and_c(ccodec):
    assert P.CRC_NAME == "CRC-16/CCITT-FALSE"
    assert frame.crc16(b"123456789") == P.CRC_CHECK == 0x29B1
    assert ccodec.crc16(b"123456789") == 0x29B1


def test_protocol_md_states_the_check_value():
    text = (ROOT / "protocol" / "PROTOCOL.md").read_text()
    assert "CRC-16/CCITT-FALSE" in text and "0x29B1" in text


@pytest.mark.parametrize("name,wire,want", vectors.load(), ids=[v[0] for v in vectors.load()])
def test_vector_decodes_identically_in_python_and_c(ccodec, name, wire, want):
    assert vectors.render(frame.Decoder().feed(wire)) == want
    assert vectors.render(ccodec.decode_stream(wire)) == want


def test_vectors_cover_every_message_and_every_error():
    rows = vectors.load()
    names = {n for n, _w, _e in rows}
    for cls in P.MESSAGES.values():
        assert f"msg_{cls.__name__.lower()}" in names
    kinds = " ".join(e for _n, _w, e in rows)
    for err in frame.RxError:
        assert f"E:{err.name}" in kinds, err


def message_strategy() -> st.SearchStrategy[P.Message]:
    """Any message of any type with any field values."""
    ranges = {"B": (0, 0xFF), "H": (0, 0xFFFF), "I": (0, 0xFFFFFFFF), "h": (-0x8000, 0x7FFF)}
    return st.one_of(*[
        st.tuples(*[st.integers(*ranges[c]) for c in cls.FORMAT.format[1:]]).map(lambda t, cls=cls: cls(*t))
        for cls in P.MESSAGES.values()
    ])


@settings(max_examples=500, deadline=None)
@given(msg=message_strategy(), seq=st.integers(0, 255))
def test_every_message_round_trips_python_and_c(ccodec, msg, seq):
    wire = frame.encode_message(msg, seq)
    assert len(wire) <= P.MAX_WIRE_BYTES and wire.count(0) == 1 and wire.endswith(b"\x00")
    assert ccodec.encode(msg.ID, seq, msg.pack()) == wire
    (py,) = frame.Decoder().feed(wire)
    (c,) = ccodec.decode_stream(wire)
    assert py == c == frame.Frame(msg.ID, seq, msg.pack())
    assert py.message() == msg


@settings(max_examples=300, deadline=None)
@given(msg_id=st.integers(0, 255), seq=st.integers(0, 255), payload=st.binary(max_size=P.MAX_PAYLOAD_BYTES))
def test_any_frame_round_trips(ccodec, msg_id, seq, payload):
    wire = frame.encode(msg_id, seq, payload)
    assert ccodec.encode(msg_id, seq, payload) == wire
    assert ccodec.decode_stream(wire) == [frame.Frame(msg_id, seq, payload)]


def test_oversize_payload_refused_on_both_sides(ccodec):
    with pytest.raises(ValueError, match="exceeds"):
        frame.encode(1, 0, bytes(P.MAX_PAYLOAD_BYTES + 1))
    assert ccodec.encode(1, 0, bytes(P.MAX_PAYLOAD_BYTES + 1)) == b""


def test_unpack_rejects_wrong_length_and_unknown_id():
    with pytest.raises(ValueError, match="expected 7"):
        P.Greet.unpack(b"\x01\x02")
    with pytest.raises(ValueError, match="unknown message id"):
        frame.Frame(0xEE, 0, b"").message()


def test_schema_hash_and_constants_agree_between_c_and_python():
    header = C_HEADER.read_text()
    assert re.search(r"#define SEAGR_SCHEMA_HASH 0x([0-9A-F]{8})UL", header).group(1) == f"{P.SCHEMA_HASH:08X}"
    for msg in P.MESSAGES.values():
        name = re.sub(r"(?<!^)(?=[A-Z])", "_", msg.__name__).upper()
        assert f"#define SEAGR_MSG_{name} 0x{msg.ID:02X}u" in header
        assert f"#define SEAGR_MSG_{name}_LEN {msg.SIZE}u" in header
    for enum in (P.Gesture, P.GateState, P.EventKind, P.NackReason, P.ConfigKey):
        prefix = re.sub(r"(?<!^)(?=[A-Z])", "_", enum.__name__).upper()
        for member in enum:
            assert f"SEAGR_{prefix}_{member.name} = {member.value}," in header


def test_every_message_fits_a_frame():
    for msg in P.MESSAGES.values():
        assert msg.SIZE <= P.MAX_PAYLOAD_BYTES
        assert msg.FROM in ("host", "firmware", "both")


def test_culture_catalogue_matches_design_table():
    by_key = {c["key"]: c for c in P.CULTURES}
    expect = {"japan": ("JP", "bow"), "india": ("IN", "namaste"), "usa": ("US", "handshake"),
              "germany": ("DE", "handshake"), "france": ("FR", "nod"), "uae": ("AE", "verbal"),
              "brazil": ("BR", "handshake"), "thailand": ("TH", "wai"), "nigeria": ("NG", "nod")}
    for key, (iso2, gesture) in expect.items():
        assert by_key[key]["countries"][0][0] == iso2
        assert by_key[key]["gesture"] == gesture
    assert P.CULTURES[0]["key"] == "neutral" and P.CULTURES[0]["gesture"] == "nod"
    assert by_key["japan"]["phrase"] == "こんにちは"  # espeak-ng reads Japanese in kana


def copy_tree(tmp_path: Path) -> Path:
    """A copy of the definition, the generator and the generated files, to edit safely."""
    dst = tmp_path / "repo"
    for rel in ("protocol", "tools", "host/seagr", "firmware/arduino/lib/seagr"):
        shutil.copytree(ROOT / rel, dst / rel)
    return dst


def run_gen(repo: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(repo / "tools" / "gen_protocol.py"), *args],
                          capture_output=True, text=True)


def test_editing_the_definition_without_regenerating_is_caught(tmp_path):
    repo = copy_tree(tmp_path)
    assert run_gen(repo, "--check").returncode == 0
    toml = repo / "protocol" / "seagr.toml"
    toml.write_text(toml.read_text().replace('["tone", "enum:tone", "vocal tone', '["tone", "u16", "vocal tone'))
    check = run_gen(repo, "--check")
    assert check.returncode == 1
    assert "stale: firmware/arduino/lib/seagr/seagr_protocol.h" in check.stderr
    assert "stale: host/seagr/_protocol.py" in check.stderr
    assert run_gen(repo).returncode == 0 and run_gen(repo, "--check").returncode == 0


def test_editing_the_culture_catalogue_changes_the_schema_hash(tmp_path):
    repo = copy_tree(tmp_path)
    cultures = repo / "protocol" / "cultures.toml"
    cultures.write_text(cultures.read_text().replace("duration_ms = 1800", "duration_ms = 1900"))
    assert run_gen(repo).returncode == 0
    header = (repo / "firmware/arduino/lib/seagr/seagr_protocol.h").read_text()
    assert f"0x{P.SCHEMA_HASH:08X}UL" not in header


@pytest.mark.parametrize("edit,message", [
    (('id = 0x03', 'id = 0x02'), "duplicate or invalid id"),
    (('["uptime_ms", "u32"', '["uptime_ms", "u64"'), "unknown type u64"),
    (('"enum:tone"', '"enum:nope"'), "unknown enum nope"),
])
def test_inconsistent_definition_is_refused_clearly(tmp_path, edit, message):
    repo = copy_tree(tmp_path)
    toml = repo / "protocol" / "seagr.toml"
    toml.write_text(toml.read_text().replace(*edit, 1))
    result = run_gen(repo)
    assert result.returncode == 2 and message in result.stderr
