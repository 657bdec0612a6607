"""Reader of the golden vectors in protocol/vectors/frames.txt, shared by the Python tests."""
from __future__ import annotations

from pathlib import Path

from seagr.board.frame import Frame, RxError

FILE = Path(__file__).resolve().parent.parent / "protocol" / "vectors" / "frames.txt"


def render(results: list[Frame | RxError]) -> str:
    """Results in the file's third-column notation."""
    out = [f"F:{r.msg_id:02x}:{r.seq:02x}:{r.payload.hex() or '-'}" if isinstance(r, Frame) else f"E:{r.name}"
           for r in results]
    return " ".join(out) or "-"


def load() -> list[tuple[str, bytes, str]]:
    """Every vector as (name, wire bytes, expected results)."""
    rows = []
    for line in FILE.read_text().splitlines():
        if line and not line.startswith("#"):
            name, wire, want = line.split("|")
            rows.append((name, bytes.fromhex(wire), want))
    return rows
