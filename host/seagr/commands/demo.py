"""Run SEAGR on its built-in default. Until the firmware simulator lands, this shows the link: each culture's GREET as framed on the wire."""
from __future__ import annotations

import argparse

from .. import _protocol as P
from .. import frame

HELP = "run SEAGR end to end on its built-in default, no hardware"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """No options yet."""


def run(args: argparse.Namespace) -> int:
    """Print the catalogue's GREET frames and decode them back."""
    print(f"SEAGR protocol v{P.PROTO_VERSION}, schema 0x{P.SCHEMA_HASH:08X}, {P.CRC_NAME} "
          f"(check 0x{frame.crc16(b'123456789'):04X})")
    print("demo: the firmware simulator and the perception pipeline are not built yet; "
          "showing each culture's GREET on the wire (relaxed visitor, alpha = beta = 1.00):")
    for seq, culture in enumerate(P.CULTURES):
        msg = P.Greet(culture["id"], P.Gesture.DEFAULT, P.Q15_ONE, P.Q15_ONE, P.Tone.NORMAL)
        wire = frame.encode_message(msg, seq)
        (decoded,) = frame.Decoder().feed(wire)
        assert decoded.message() == msg
        print(f"  {culture['key']:<9} {culture['gesture']:<9} {culture['phrase']:<20} "
              f"{len(wire):2d} B  {wire.hex(' ')}")
    return 0
