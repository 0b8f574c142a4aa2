"""Goal classifiers: the simulator's flag, and plug-ins loaded by path for real robots."""

import re

import numpy as np
import pytest

from gcr.errors import GcrError
from gcr.goals.base import (
    GoalClassifier,
    SimSuccess,
    check_classifier,
    describe,
    load_classifier,
)

PLUGIN = """
from gcr.goals.base import GoalClassifier

class BrightFront(GoalClassifier):
    cameras = ("front",)
    def setup(self, task, threshold=100):
        self.task, self.threshold = task, threshold
    def classify(self, steps):
        return [float(s["images"]["front"].mean()) > self.threshold for s in steps]
"""


def test_sim_classifier_needs_the_flag():
    clf = load_classifier("sim", "pick_cube")
    assert isinstance(clf, SimSuccess) and describe(clf)["needs_sim_success"] is True
    assert clf.classify([{"sim_success": True}, {"sim_success": False}]) == [True, False]
    with pytest.raises(GcrError, match="real robot"):
        clf.classify([{"sim_success": None}])


def test_plugin_by_path_with_options(tmp_path):
    path = tmp_path / "detector.py"
    path.write_text(PLUGIN)
    clf = load_classifier(f"{path}:BrightFront", "lift", {"threshold": 50})
    assert isinstance(clf, GoalClassifier) and clf.task == "lift" and describe(clf)["cameras"] == ["front"]
    steps = [{"images": {"front": np.full((8, 8, 3), v, np.uint8)}} for v in (10, 200)]
    assert clf.classify(steps) == [False, True]
    with pytest.raises(GcrError, match="no function|has no"):
        load_classifier(f"{path}:Missing", "lift")


def test_a_plugin_without_classify_gets_a_clear_error():
    class Empty(GoalClassifier):
        pass

    with pytest.raises(GcrError, match="does not define classify"):
        Empty().classify([{}])


def test_a_classifier_that_does_not_exist_is_refused_by_name_without_importing_anything(tmp_path):
    for ok in ("sim", "detector", "gcr.runtime.roles.goal_classifier:SimSuccess"):
        check_classifier(ok)
    path = tmp_path / "mine.py"
    path.write_text("raise SystemExit('imported')\n")  # a check that imported the plug-in would exit here
    check_classifier(f"{path}:Mine")
    for bad, needle in [
        ("detectr", "unknown goal classifier 'detectr'"),
        ("no_such_pkg.sub:Cls", "no module named 'no_such_pkg.sub'"),
        ("gcr.no_such_module:Cls", "no module named 'gcr.no_such_module'"),
        (f"{tmp_path / 'missing.py'}:Cls", f"no such file {tmp_path / 'missing.py'}"),
        ("mod:", "unknown goal classifier"),
    ]:
        with pytest.raises(GcrError, match=re.escape(needle)):
            check_classifier(bad)
