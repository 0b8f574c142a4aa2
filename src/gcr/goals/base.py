"""The goal classifier (extrinsic reward): did this step reach the goal? A plug-in interface.

In simulation the answer is the simulator's own success check, which the actor forwards with
each query (:class:`SimSuccess`). On a real robot there is no such flag: a detector
(Grounding DINO + SAM and a mask rule) or a vision-language model looks at the cameras; gcr
ships those and a trained success classifier as ``detector``, ``vlm`` and ``classifier``
(:mod:`gcr.goals`). Any other classifier is a class with this interface, named in the run config as
``goal.classifier = "package.module:Class"`` or ``"path/to/file.py:Class"`` (``gcr train
--goal-classifier``) with keyword options ``goal.options`` (``--goal-option key=value``)::

    class DrawerOpen(GoalClassifier):
        cameras = ("side",)                  # images the actor sends with each query
        def setup(self, task, threshold=0.2):  # once, with goal.options as keywords
            self.model, self.threshold = load_my_detector(), threshold
        def classify(self, steps):             # a batch of queries → one bool per query
            return [self.model.open_fraction(s["images"]["side"]) > self.threshold for s in steps]

Each query ``s`` has ``images`` (the cameras asked for), ``proprio``, ``sim_success`` (None
off simulation), ``episode`` and ``t``. Queries arrive in batches, in step order; a slow model
(seconds per call) does not slow the robot: the actor keeps stepping and sends transitions
once their reward is known, at most ``actor.goal_pending_max`` steps behind.
"""

from __future__ import annotations

import importlib.util
import os
import sys
from collections.abc import Sequence
from typing import Any

from gcr.errors import GcrError

__all__ = ["GoalClassifier", "SimSuccess", "check_classifier", "describe", "load_classifier"]


class GoalClassifier:
    """Base class of goal classifiers; see the module docstring."""

    #: Cameras whose frames each query must carry (none for the simulator's flag).
    cameras: tuple[str, ...] = ()
    #: Whether queries must carry the simulator's success flag.
    needs_sim_success: bool = False

    def setup(self, task: str, **options: Any) -> None:
        """Called once before the first query with the run's task and ``goal.options``."""

    def classify(self, steps: Sequence[dict]) -> list[bool]:
        """One success flag per step (see the module docstring); every plug-in must define it."""
        raise GcrError(
            f"goal classifier {type(self).__name__} does not define classify(steps) -> list[bool]; "
            "add it to the plug-in class"
        )

    def describe(self) -> dict:
        return {
            "name": type(self).__name__,
            "cameras": list(self.cameras),
            "needs_sim_success": bool(self.needs_sim_success),
        }


class SimSuccess(GoalClassifier):
    """The simulator's success check (robosuite ``_check_success``, gym-hil ``succeed``)."""

    needs_sim_success = True

    def classify(self, steps: Sequence[dict]) -> list[bool]:
        out = []
        for s in steps:
            flag = s.get("sim_success")
            if flag is None:
                raise GcrError(
                    "the 'sim' goal classifier needs the simulator's success flag, but the actor sent "
                    "none (a real robot?): configure a detector or VLM plug-in as goal.classifier"
                )
            out.append(bool(flag))
        return out


def check_classifier(spec: str) -> None:
    """Fail before any role starts if ``goal.classifier`` names no plug-in that exists.

    Only looks the module up (no import: a VLM plug-in may take a minute to load), so a typo costs a
    clear error in a second instead of a goal-classifier role that crashes and is restarted in vain.
    """
    from gcr.goals import PLUGINS
    from gcr.runtime.launch import names_a_file

    if spec == "sim" or spec in PLUGINS:
        return
    fix = f"use sim, {', '.join(PLUGINS)}, or a plug-in as package.module:Class / path/to/file.py:Class"
    module, sep, cls = spec.rpartition(":")
    if not sep or not module or not cls:
        raise GcrError(f"unknown goal classifier {spec!r}; {fix}")
    if names_a_file(module):
        if not os.path.isfile(module):
            raise GcrError(f"goal classifier {spec!r}: no such file {os.path.abspath(module)}; {fix}")
        return
    try:
        found = importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):  # a parent package that does not exist, or a malformed name
        found = False
    if not found:
        raise GcrError(
            f"goal classifier {spec!r}: no module named {module!r} in this Python ({sys.executable}); "
            f"install the package that provides it, or {fix}"
        )


def load_classifier(spec: str, task: str, options: dict | None = None) -> GoalClassifier:
    """``"sim"``, a short name of :data:`gcr.goals.PLUGINS` or a ``module:Class`` / ``file.py:Class`` plug-in."""
    from gcr.goals import PLUGINS

    check_classifier(spec)
    if spec == "sim":
        clf: GoalClassifier = SimSuccess()
    else:
        from gcr.runtime.launch import resolve

        cls = resolve(PLUGINS.get(spec, spec))
        clf = cls()
        if not hasattr(clf, "classify"):
            raise GcrError(
                f"goal classifier {spec!r} has no classify(steps) method; subclass gcr.goals.base.GoalClassifier"
            )
    clf.setup(task, **(options or {}))
    return clf


def describe(clf: GoalClassifier) -> dict:
    if hasattr(clf, "describe"):
        return clf.describe()
    return {
        "name": type(clf).__name__,
        "cameras": list(getattr(clf, "cameras", ())),
        "needs_sim_success": bool(getattr(clf, "needs_sim_success", False)),
    }
