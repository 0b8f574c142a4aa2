"""What every foundation-model goal classifier shares: typed options, frame checks, counters.

A goal classifier must never take the goal-classifier role down: one malformed query (a camera
the actor did not send, a frame of the wrong shape) is counted, logged at a bounded rate and
labelled "not reached", while configuration mistakes fail loudly once, at setup.
"""

from __future__ import annotations

import collections
import dataclasses
import hashlib
import logging
import threading
import types
import typing
from collections.abc import Sequence
from typing import Any

import numpy as np

from gcr.errors import GcrError
from gcr.goals.base import GoalClassifier
from gcr.messaging.queues import RateLimitedLog

__all__ = ["PluginBase", "options_to_config", "parse_fractions"]


def parse_fractions(value: Any, n: int, what: str) -> tuple[float, ...]:
    """``"0.2,0.5,0.8,1"`` or ``[0.2, 0.5, 0.8, 1]`` → n floats in [0, 1]; a GcrError otherwise."""
    items = value.strip("[]() ").replace(" ", "").split(",") if isinstance(value, str) else value
    try:
        out = tuple(float(v) for v in items)
    except (TypeError, ValueError):
        out = ()
    if len(out) != n or not all(0.0 <= v <= 1.0 for v in out):
        raise GcrError(f"{what} must be {n} comma-separated fractions of the image in [0, 1], got {value!r}")
    return out


def _coerce(value: Any, hint: Any, name: str, plugin: str) -> Any:
    """Convert an option (from JSON or a bare string on the command line) to the field's type."""
    args = typing.get_args(hint)
    if value is None and (hint is None or type(None) in args):
        return None
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        hint = next(a for a in args if a is not type(None))
    try:
        if hint is bool:
            if isinstance(value, str):
                if value.lower() not in ("true", "false", "1", "0", "yes", "no"):
                    raise ValueError(value)
                return value.lower() in ("true", "1", "yes")
            return bool(value)
        if hint in (int, float):
            if isinstance(value, bool):
                raise ValueError(value)
            return hint(value)
        if hint is str:
            return str(value)
    except (TypeError, ValueError):
        raise GcrError(f"{plugin} option {name}={value!r}: expected {hint.__name__}") from None
    return value


def options_to_config(cls: type, options: dict, plugin: str):
    """Build the dataclass ``cls`` from ``goal.options``, naming unknown keys and the known ones."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(options) - set(fields))
    if unknown:
        raise GcrError(f"{plugin} goal classifier: unknown option(s) {', '.join(unknown)}; known: {', '.join(fields)}")
    hints = typing.get_type_hints(cls)
    kwargs = {k: _coerce(v, hints[k], k, plugin) for k, v in options.items()}
    return cls(**kwargs)


class PluginBase(GoalClassifier):
    """A goal classifier with a typed config, counted input problems and ``describe``/``stats``."""

    #: Short name in ``load_classifier`` (``--goal-classifier NAME``).
    name: str = "plugin"
    #: Counter names beyond the common ones.
    extra_counters: tuple[str, ...] = ()
    #: Answers remembered by (episode, t, image digest). The actor re-sends a batch whose reply
    #: missed ``actor.goal_timeout_s``; a slow model then answers the repeat from here instead of
    #: starting over, so the backlog drains rather than grows.
    cache_size: int = 0

    def __init__(self) -> None:
        self.cfg: Any = None
        self.task = ""
        self.log = logging.getLogger(f"gcr.goals.{self.name}")
        self._warn = RateLimitedLog(self.log)
        self._lock = threading.Lock()
        self.counters = dict.fromkeys(
            (
                "queries",
                "positives",
                "bad_input",
                "errors",
                "cached",
                "sim_tp",
                "sim_fp",
                "sim_fn",
                "sim_tn",
                *self.extra_counters,
            ),
            0,
        )
        self._answers: collections.OrderedDict[tuple, bool] = collections.OrderedDict()

    def count(self, key: str, n: int = 1) -> None:
        with self._lock:
            self.counters[key] = self.counters.get(key, 0) + n

    def stats(self) -> dict:
        with self._lock:
            return dict(self.counters)

    def describe(self) -> dict:
        options = dataclasses.asdict(self.cfg) if self.cfg is not None else {}
        return {**super().describe(), "name": self.name, "options": options}

    def frame(self, step: dict, camera: str) -> np.ndarray | None:
        """The query's ``camera`` image as uint8 (H, W, 3), or None (counted and logged) if unusable."""
        images = step.get("images") if isinstance(step, dict) else None
        img = images.get(camera) if isinstance(images, dict) else None
        if img is None:
            have = sorted(images) if isinstance(images, dict) else []
            self._bad(
                f"query (episode {_get(step, 'episode')}, t {_get(step, 't')}) has no {camera!r} image "
                f"(it has {have or 'none'}); the actor sends the cameras in describe()['cameras'] - check "
                f"that the task renders camera {camera!r}"
            )
            return None
        arr = np.asarray(img)
        if arr.dtype != np.uint8 or arr.ndim != 3 or arr.shape[-1] != 3 or min(arr.shape[:2]) < 1:
            self._bad(
                f"camera {camera!r} image has shape {arr.shape} and dtype {arr.dtype}; expected uint8 (H, W, 3) RGB"
            )
            return None
        return arr

    @staticmethod
    def answer_key(step: dict, image: np.ndarray) -> tuple:
        digest = hashlib.blake2b(np.ascontiguousarray(image).data, digest_size=12).digest()
        return (_get(step, "episode"), _get(step, "t"), image.shape, digest)

    def recall(self, key: tuple) -> bool | None:
        """A remembered answer (counted as ``cached``), or None."""
        with self._lock:
            answer = self._answers.get(key)
            if answer is not None:
                self._answers.move_to_end(key)
                self.counters["cached"] += 1
            return answer

    def remember(self, key: tuple, answer: bool) -> None:
        if self.cache_size <= 0:
            return
        with self._lock:
            self._answers[key] = bool(answer)
            while len(self._answers) > self.cache_size:
                self._answers.popitem(last=False)

    def _bad(self, message: str) -> None:
        self.count("bad_input")
        self._warn(
            "%s goal classifier: %s; labelled as not reached (bad_input %d)",
            self.name,
            message,
            self.counters["bad_input"],
        )

    def failed(self, what: str, error: BaseException) -> None:
        """A model or service failure inside classify: counted and logged, the steps labelled False."""
        self.count("errors")
        self._warn(
            "%s goal classifier: %s failed (%s: %s); labelled as not reached (errors %d)",
            self.name,
            what,
            type(error).__name__,
            error,
            self.counters["errors"],
        )

    def finish(self, labels: Sequence[bool], steps: Sequence[dict] = ()) -> list[bool]:
        """Count the labels; where a query carries the simulator's flag (a plug-in tried in
        simulation), also how the labels agree with it: ``sim_tp``, ``sim_fp``, ``sim_fn``, ``sim_tn``."""
        out = [bool(x) for x in labels]
        self.count("queries", len(out))
        self.count("positives", sum(out))
        for label, step in zip(out, steps):
            flag = step.get("sim_success") if isinstance(step, dict) else None
            if flag is not None:
                self.count(f"sim_{'t' if label == bool(flag) else 'f'}{'p' if label else 'n'}")
        return out


def _get(step: Any, key: str) -> Any:
    return step.get(key, "?") if isinstance(step, dict) else "?"
