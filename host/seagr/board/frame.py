"""COBS + CRC-16/CCITT-FALSE framing of the host link, mirroring firmware/arduino/lib/seagr/seagr_frame.c."""
from __future__ import annotations

import enum
from dataclasses import dataclass

import crcmod.predefined
from cobs import cobs

from .. import _protocol as P

crc16 = crcmod.predefined.mkCrcFun("crc-ccitt-false")
"""CRC-16/CCITT-FALSE of a bytes object (poly 0x1021, init 0xFFFF, check 0x29B1)."""

_RAW_MIN = P.HEADER_BYTES + P.CRC_BYTES


class RxError(enum.Enum):
    """Why a received frame was dropped; the same kinds and order as seagr_rx_result_t."""

    OVERSIZE = 2
    COBS = 3
    SHORT = 4
    CRC = 5


@dataclass(frozen=True)
class Frame:
    """One intact frame; the payload's length is not yet checked against the message id."""

    msg_id: int
    seq: int
    payload: bytes

    def message(self) -> P.Message:
        """The payload decoded as its message; ValueError for an unknown id or a wrong length."""
        cls = P.MESSAGES.get(self.msg_id)
        if cls is None:
            raise ValueError(f"unknown message id 0x{self.msg_id:02X}")
        return cls.unpack(self.payload)


def encode(msg_id: int, seq: int, payload: bytes = b"") -> bytes:
    """One frame on the wire, delimiter included."""
    if len(payload) > P.MAX_PAYLOAD_BYTES:
        raise ValueError(f"payload of {len(payload)} B exceeds {P.MAX_PAYLOAD_BYTES} B")
    if not (0 <= msg_id <= 255 and 0 <= seq <= 255):
        raise ValueError("msg_id and seq must be bytes")
    raw = bytes((msg_id, seq)) + payload
    raw += crc16(raw).to_bytes(2, "big")
    return cobs.encode(raw) + b"\x00"


def encode_message(msg: P.Message, seq: int) -> bytes:
    """One message as a frame on the wire."""
    return encode(msg.ID, seq, msg.pack())


def decode(wire: bytes) -> Frame | RxError:
    """Decode the COBS bytes of one frame (without its delimiter)."""
    if len(wire) > P.MAX_WIRE_BYTES - 1:
        return RxError.OVERSIZE
    try:
        raw = cobs.decode(wire)
    except cobs.DecodeError:
        return RxError.COBS
    if len(raw) < _RAW_MIN:
        return RxError.SHORT
    if crc16(raw[:-2]) != int.from_bytes(raw[-2:], "big"):
        return RxError.CRC
    return Frame(raw[0], raw[1], bytes(raw[2:-2]))


class Decoder:
    """Streaming receiver: feed bytes, get frames and errors in order (empty frames are skipped)."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self._overflow = False

    def feed(self, data: bytes) -> list[Frame | RxError]:
        """Everything completed by these bytes, in order."""
        results: list[Frame | RxError] = []
        for b in data:
            if b:
                if len(self._buf) < P.MAX_WIRE_BYTES - 1:
                    self._buf.append(b)
                else:
                    self._overflow = True
                continue
            wire, overflow = bytes(self._buf), self._overflow
            self._buf.clear()
            self._overflow = False
            if overflow:
                results.append(RxError.OVERSIZE)
            elif wire:
                results.append(decode(wire))
        return results
