"""Ranges of record seqs for replays: the ones asked for (merged) and the ones sent again lately (RecentlySent)."""
from __future__ import annotations

RECENT_KEPT = 64  # ranges sent again lately kept at most (merged; past it the oldest is forgotten)


def merged(ranges: list[tuple[int, int]]) -> list[tuple[int, int]]:
    """(first, last) ranges as sorted, disjoint ones: overlapping or adjacent ranges joined."""
    out: list[tuple[int, int]] = []
    for f, t in sorted(ranges):
        if out and f <= out[-1][1] + 1:
            out[-1] = (out[-1][0], max(out[-1][1], t))
        else:
            out.append((f, t))
    return out


class RecentlySent:
    """Seq ranges sent again lately, each with when it was (the newest of what it joins): sorted, disjoint, merged,
    at most RECENT_KEPT, so a flood of replay requests costs each one a walk over a few dozen ranges."""

    def __init__(self) -> None:
        self.ranges: list[tuple[int, int, float]] = []  # (first, last, when), sorted by first, disjoint

    def not_recent(self, first: int, last: int, now: float, interval_s: float) -> list[tuple[int, int]]:
        """The pieces of first..last not sent again in the last interval_s (older ranges are forgotten here)."""
        self.ranges = [r for r in self.ranges if now - r[2] <= interval_s]
        pieces, at = [], first
        for a, b, _ in self.ranges:
            if b < at:
                continue
            if a > last:
                break
            if a > at:
                pieces.append((at, a - 1))
            at = b + 1
            if at > last:
                break
        if at <= last:
            pieces.append((at, last))
        return pieces

    def add(self, first: int, last: int, now: float) -> None:
        """first..last were sent again now."""
        out: list[tuple[int, int, float]] = []
        for f, t, when in sorted(self.ranges + [(first, last, now)]):
            if out and f <= out[-1][1] + 1:
                out[-1] = (out[-1][0], max(out[-1][1], t), max(out[-1][2], when))
            else:
                out.append((f, t, when))
        if len(out) > RECENT_KEPT:
            out.remove(min(out, key=lambda r: r[2]))
        self.ranges = out
