"""ctypes access to the native builds of the firmware's C codec (build/native), plain or sanitized."""
from __future__ import annotations

import ctypes
from pathlib import Path

from seagr import _protocol as P
from seagr.board.frame import Frame, RxError

NATIVE = Path(__file__).resolve().parent.parent / "build" / "native"


class CCodec:
    """The C codec of firmware/arduino/lib/seagr/seagr_frame.c, loaded from a shared library."""

    def __init__(self, sanitized: bool = False) -> None:
        path = NATIVE / ("libcodec_asan.so" if sanitized else "libcodec.so")
        if not path.exists():
            raise FileNotFoundError(f"{path} is missing: run make native")
        self.lib = ctypes.CDLL(str(path))
        self.lib.shim_decode_stream.restype = ctypes.c_long
        self.lib.shim_decode_stream.argtypes = [ctypes.c_char_p, ctypes.c_size_t, ctypes.c_char_p, ctypes.c_size_t]
        self.lib.shim_encode.restype = ctypes.c_int
        self.lib.shim_encode.argtypes = [ctypes.c_uint8, ctypes.c_uint8, ctypes.c_char_p, ctypes.c_uint8, ctypes.c_char_p]
        self.lib.shim_crc16.restype = ctypes.c_uint
        self.lib.shim_crc16.argtypes = [ctypes.c_char_p, ctypes.c_uint8]

    def decode_stream(self, data: bytes) -> list[Frame | RxError]:
        """Every result of feeding data through one C receiver, as the Python types."""
        cap = 4 * len(data) + 64
        out = ctypes.create_string_buffer(cap)
        n = self.lib.shim_decode_stream(data, len(data), out, cap)
        assert n >= 0, "result buffer too small"
        raw, i, results = out.raw[:n], 0, []
        while i < n:
            kind, msg_id, seq, length = raw[i], raw[i + 1], raw[i + 2], raw[i + 3]
            results.append(Frame(msg_id, seq, raw[i + 4:i + 4 + length]) if kind == 1 else RxError(kind))
            i += 4 + length
        return results

    def encode(self, msg_id: int, seq: int, payload: bytes) -> bytes:
        """One frame on the wire; b"" when the C encoder refuses it."""
        out = ctypes.create_string_buffer(P.MAX_WIRE_BYTES)
        n = self.lib.shim_encode(msg_id, seq, payload, len(payload), out)
        return out.raw[:n]

    def crc16(self, data: bytes) -> int:
        """CRC-16/CCITT-FALSE."""
        return self.lib.shim_crc16(data, len(data))
