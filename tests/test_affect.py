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


@pytest.mark.parametrize("policy", ["consent", "signage"])
def test_an_explicit_no_to_face_analysis_means_no_emotion_estimate_under_any_policy(tmp_path, policy):
    from seagr.greeting.culture import Catalogue
    from seagr.greeting.decide import consent_for, decide
    from seagr.greeting.registry import Registry
    p = tmp_path / "a.csv"
    p.write_text("badge_id,nationality,greeting_preference,face_analysis_consent\n"
                 "NO1,Japan,bow,no\nNO2,India,,いいえ\nYES,Japan,,yes\nBLANK,Japan,,\n", encoding="utf-8")
    reg = Registry.load(p)
    happy = [0.0, 0.0, 0.0, 0.97, 0.01, 0.01, 0.01]
    for badge in ("NO1", "NO2"):
        d = decide(reg.lookup(badge), policy, happy, Catalogue.default(), "en")
        assert (d.consent, d.emotion, d.affect.alpha, d.affect.beta) == (False, "unknown", 0.85, 0.85)
        assert consent_for(reg.lookup(badge), policy) == (False, "attendee record: no face analysis")
    assert decide(reg.lookup("NO1"), policy, happy, Catalogue.default(), "en").selection.gesture == P.Gesture.BOW
    assert decide(reg.lookup("YES"), policy, happy, Catalogue.default(), "en").affect.alpha == 1.0
    blank = decide(reg.lookup("BLANK"), policy, happy, Catalogue.default(), "en")
    assert blank.consent is (policy == "signage") and blank.affect.alpha == (1.0 if policy == "signage" else 0.85)
