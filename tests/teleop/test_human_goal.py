"""The operator's success key as goal classifier, through load_classifier's short name."""

from __future__ import annotations

import pytest

from gcr.errors import GcrError
from gcr.goals.base import GoalClassifier, describe, load_classifier
from gcr.teleop import ScriptedDevice, TeleopState
from gcr.teleop.human_goal import HumanGoal
from gcr.teleop.keyboard import KeyboardDevice


def q(episode, t):
    return {"episode": episode, "t": t, "images": {}, "proprio": None, "sim_success": None}


def test_newest_press_marks_its_episode_from_the_press_on():
    # One poll per classify call: the press is seen by the third call.
    polls = [
        TeleopState(),
        TeleopState(),
        TeleopState(success=True),
        TeleopState(),
        TeleopState(success=True),
        TeleopState(),
    ]
    clf = load_classifier("human", "pick_cube", {"device": ScriptedDevice(polls)})
    assert isinstance(clf, HumanGoal) and isinstance(clf, GoalClassifier)
    assert describe(clf)["device"] == "ScriptedDevice" and describe(clf)["cameras"] == []
    assert clf.classify([q(0, 1), q(0, 2)]) == [False, False]
    assert clf.classify([q(0, 3)]) == [False]
    # Press seen now: placed at the newest query of this batch (episode 0, t=5).
    assert clf.classify([q(0, 4), q(0, 5)]) == [False, True]
    # Later queries of that episode stay successes; another episode's do not.
    assert clf.classify([q(0, 6), q(1, 1)]) == [True, False]
    # A press in episode 1 replaces the old one.
    assert clf.classify([q(1, 2), q(1, 3)]) == [False, True]
    assert clf.classify([q(0, 7), q(1, 4)]) == [False, True]
    assert clf.presses == 2


def test_a_press_before_any_query_marks_the_first_query():
    clf = load_classifier("human", "lift", {"device": ScriptedDevice([TeleopState(success=True), TeleopState()])})
    assert clf.classify([]) == []
    assert clf.classify([q(3, 10), q(3, 11)]) == [False, True]  # placed at this batch's newest step
    assert clf.classify([q(3, 12)]) == [True]


def test_keyboard_device_through_options():
    kb = KeyboardDevice()  # handlers fed directly; no listener
    clf = load_classifier("human", "pick_cube", {"device": kb})
    assert clf.classify([q(0, 0)]) == [False]
    kb.on_press("enter")
    assert clf.classify([q(0, 1)]) == [True]
    kb.on_press("esc")  # the e-stop is not a success
    assert clf.classify([q(1, 0)]) == [False]


def test_device_option_errors_are_clear(monkeypatch):
    with pytest.raises(GcrError, match="unknown teleop device 'mouse'"):
        load_classifier("human", "pick_cube", {"device": "mouse"})
    with pytest.raises(GcrError, match="poll"):
        load_classifier("human", "pick_cube", {"device": 3})
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("PYNPUT_BACKEND", raising=False)
    with pytest.raises(GcrError, match="DISPLAY"):
        load_classifier("human", "pick_cube")  # default: keyboard
