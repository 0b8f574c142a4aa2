"""Reward inspection: where Φ rises along successes, against a hand computation."""

import numpy as np
import pytest

from gcr.reward.diagnostics import evaluate, rise_profile, summary_markdown


def test_a_linear_rise_passes_half_at_the_middle_and_a_goal_detector_where_it_jumps():
    linear = np.linspace(0.2, 0.8, 11)  # rise 0.6, half (0.5) first reached at frame 5 of 10
    step = np.r_[np.zeros(7), np.ones(4)]  # 0 until frame 7 of 10, then 1
    lin, det = rise_profile([linear]), rise_profile([step])
    assert lin["rise_success"] == pytest.approx(0.6) and lin["half_rise_at"] == pytest.approx(0.5)
    assert lin["profile_success"] == pytest.approx({0.0: 0.2, 0.25: 0.35, 0.5: 0.5, 0.75: 0.65, 1.0: 0.8})
    assert det["rise_success"] == pytest.approx(1.0) and det["half_rise_at"] == pytest.approx(0.7)
    assert det["profile_success"][0.5] == 0.0 and det["profile_success"][0.75] == pytest.approx(1.0)
    both = rise_profile([linear, step])
    assert both["rise_success"] == pytest.approx(0.8) and both["half_rise_at"] == pytest.approx(0.6)
    assert both["profile_success"][0.0] == pytest.approx(0.1)
    assert np.isnan(rise_profile([np.ones(5)])["half_rise_at"])  # no rise: no half-way point


def test_the_inspection_summary_says_where_the_rise_is():
    class Curves:
        def score_curve(self, frames):
            return frames[:, 0, 0, 0].astype(np.float64) / 255

    def ep(values, success):
        return {"frames": np.asarray(values, np.uint8)[:, None, None, None], "success": success, "kind": "x"}

    result = evaluate(Curves(), [ep([0, 0, 0, 255, 255], True), ep([0, 51, 51, 51, 51], False)])
    assert result["rise_success"] == pytest.approx(1.0) and result["half_rise_at"] == pytest.approx(0.75)
    text = summary_markdown(result, "ckpt")
    assert "| median point where Φ first passes half its rise | 0.75 of the way |" in text
    assert (
        "| mean Φ on successes at 0% / 25% / 50% / 75% / 100% of the way | 0.000 / 0.000 / 0.000 / 1.000 / 1.000 |"
        in text
    )
