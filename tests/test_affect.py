"""Affect: coarse emotion -> alpha, beta (Q1.15) and tone, per DESIGN section 3."""
import pytest

from seagr import _protocol as P
from seagr.greeting.affect import affect, from_q15, to_q15


@pytest.mark.parametrize("category,scale,tone", [
    ("relaxed", 1.00, P.Tone.NORMAL), ("neutral", 0.85, P.Tone.NORMAL),
    ("stressed", 0.65, P.Tone.SOFTENED), ("unknown", 0.85, P.Tone.NORMAL)])
def test_table(category, scale, tone):
    a = affect(category)
    assert (a.alpha, a.beta, a.tone) == (scale, scale, tone)
    assert a.alpha_q15 == round(scale * 32768) and 1 <= a.alpha_q15 <= P.Q15_ONE
    assert abs(from_q15(a.beta_q15) - scale) < 1 / 32768


def test_q15_edges_and_bad_input():
    assert to_q15(1.0) == P.Q15_ONE == 32768
    assert to_q15(1e-9) == 1
    for bad in (0.0, -0.1, 1.01):
        with pytest.raises(ValueError):
            to_q15(bad)
    with pytest.raises(ValueError, match="not one of"):
        affect("happy")
