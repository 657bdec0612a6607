#!/usr/bin/env python3
"""Encode and decode time per frame of the host's Python link codec (make bench)."""
from __future__ import annotations

import statistics
import sys
import timeit
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "host"))

from seagr import _protocol as P  # noqa: E402
from seagr.board import frame  # noqa: E402


def per_call_us(fn, number: int = 20000) -> float:
    """Median over 5 repeats of the time per call, in microseconds."""
    return statistics.median(timeit.repeat(fn, number=number, repeat=5)) / number * 1e6


def main() -> int:
    """Print one line per message shape."""
    for msg in (P.Greet(1, 0, P.Q15_ONE, 27853, 1), P.Status(*([0] * 16))):
        wire = frame.encode_message(msg, 1)
        dec = frame.Decoder()
        enc_us = per_call_us(lambda: frame.encode_message(msg, 1))
        dec_us = per_call_us(lambda: dec.feed(wire))
        print(f"Python codec: {type(msg).__name__.upper():<6} {len(wire):2d} B wire: "
              f"encode {enc_us:.1f} us/frame, decode {dec_us:.1f} us/frame; wire time at "
              f"{P.BAUD} baud {len(wire) * 10 / P.BAUD * 1e6:.0f} us")
    return 0


if __name__ == "__main__":
    sys.exit(main())
