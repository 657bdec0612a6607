"""Arbitrary byte streams into the ASan/UBSan-built C decoder: no crash, and the same results as Python."""
from __future__ import annotations

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from native import CCodec

from seagr import _protocol as P
from seagr.board import frame

C = CCodec(sanitized=True)
FUZZ = settings(max_examples=10_000, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def framed_chunks() -> st.SearchStrategy[bytes]:
    """Valid frames, damaged frames, delimiters and runs of junk, concatenated."""
    valid = st.builds(frame.encode, st.integers(0, 255), st.integers(0, 255), st.binary(max_size=P.MAX_PAYLOAD_BYTES))
    damaged = st.tuples(valid, st.integers(0, 70), st.integers(0, 255)).map(
        lambda t: t[0][:t[1] % len(t[0])] + bytes([t[2]]) + t[0][t[1] % len(t[0]) + 1:])
    junk = st.binary(min_size=1, max_size=120)
    return st.lists(st.one_of(valid, damaged, junk, st.just(b"\x00")), max_size=12).map(b"".join)


@FUZZ
@given(data=st.binary(max_size=400))
def test_random_bytes_never_crash_and_match_python(data):
    assert C.decode_stream(data) == frame.Decoder().feed(data)


@settings(max_examples=3_000, deadline=None)
@given(data=framed_chunks())
def test_frame_shaped_streams_match_python(data):
    c = C.decode_stream(data)
    assert c == frame.Decoder().feed(data)
    for r in c:
        if isinstance(r, frame.Frame):
            assert len(r.payload) <= P.MAX_PAYLOAD_BYTES


@settings(max_examples=1_000, deadline=None)
@given(msg_id=st.integers(0, 255), seq=st.integers(0, 255), payload=st.binary(max_size=P.MAX_PAYLOAD_BYTES + 8))
def test_encoder_stays_in_bounds(msg_id, seq, payload):
    wire = C.encode(msg_id, seq, payload)
    if len(payload) > P.MAX_PAYLOAD_BYTES:
        assert wire == b""
    else:
        assert wire == frame.encode(msg_id, seq, payload)
