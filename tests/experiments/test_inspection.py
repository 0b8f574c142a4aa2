"""The reward-hacking inspection's goal-like rule, and the report that applies it to stored scores."""

from gcr.experiments.inspection import goal_like


def test_goal_like_is_measured_against_a_typical_success_not_the_lowest_one():
    # Three videos score 0.006, 0.80 and 0.90 where the task first holds: the bar is 0.80, so one
    # video whose score rises late cannot make every failure goal-like.
    bar, n = goal_like([0.85, 0.5, 0.8, 0.01], [0.006, 0.80, 0.90])
    assert bar == 0.80 and n == 2
    assert goal_like([0.2, 0.3], [0.1, 0.4, 0.5, 0.9]) == (0.45, 0)  # even count: the middle two's mean
    assert goal_like([-1.0], [-4.8, -1.7, -1.1]) == (-1.7, 1)  # any score scale (the IRL rewards' logits)


def test_the_report_counts_goal_like_failures_from_the_stored_scores():
    from gcr.experiments.comparison import _hacked

    insp = {"final_failed": [0.85, 0.5], "at_success": [0.006, 0.8, 0.9], "hacked": 2}  # counted by an older rule
    assert _hacked(insp) == 1
    assert _hacked({"hacked": 3}) == 3  # a file without the scores keeps its count
