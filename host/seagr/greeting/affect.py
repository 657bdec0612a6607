"""Affect (paper Eqs. 3-5, DESIGN section 3): coarse emotion -> alpha, beta and vocal tone, in Q1.15 for GREET."""
from __future__ import annotations

from dataclasses import dataclass

from .. import _protocol as P

CATEGORIES = ("relaxed", "neutral", "stressed", "unknown")

# alpha = beta per coarse emotion (DESIGN section 3, paper Table 2).
SCALE = {"relaxed": 1.00, "neutral": 0.85, "stressed": 0.65, "unknown": 0.85}


@dataclass(frozen=True)
class Affect:
    """What the emotion changes in one greeting: amplitude scale, duration scale and tone."""

    category: str
    alpha: float
    beta: float
    tone: P.Tone

    @property
    def alpha_q15(self) -> int:
        """alpha as GREET carries it."""
        return to_q15(self.alpha)

    @property
    def beta_q15(self) -> int:
        """beta as GREET carries it."""
        return to_q15(self.beta)


def to_q15(value: float) -> int:
    """A scale in (0, 1] as Q1.15 (32768 = 1.0); ValueError outside (0, 1]."""
    if not 0.0 < value <= 1.0:
        raise ValueError(f"scale {value!r} is outside (0, 1]")
    return max(1, min(P.Q15_ONE, round(value * P.Q15_ONE)))


def from_q15(value_q15: int) -> float:
    """A Q1.15 scale back as a float."""
    return value_q15 / P.Q15_ONE


def affect(category: str) -> Affect:
    """alpha, beta and tone for a coarse emotion; ValueError for anything but the four categories."""
    if category not in SCALE:
        raise ValueError(f"emotion category {category!r} is not one of {', '.join(CATEGORIES)}")
    scale = SCALE[category]
    tone = P.Tone.SOFTENED if category == "stressed" else P.Tone.NORMAL
    return Affect(category, scale, scale, tone)
