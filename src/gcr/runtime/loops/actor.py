"""The actor as a step loop: one env step per :meth:`ActorLoop.step`, whole episodes reported when they end.

The env, the policy and the goal function are passed in, so the same loop steps a simulator
in-process or a robot behind a server: the process placement's actor (:mod:`gcr.runtime.roles.actor`)
runs it too, with an operator's action passed in and the goal classifier asked in the background
(``goal=None``: the caller labels each step). Episode ``k`` starts from ``env.reset(seed=seed_base + k)``,
so a loop restored at an episode boundary (:meth:`state_dict` / :meth:`load_state_dict`) steps
exactly what the uninterrupted loop would have. The first ``random_steps`` env steps of the run
act uniformly at random (SAC's warm-up); every ``eval_every``-th episode acts deterministically
and is marked ``eval``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gcr.checkpoint_io import atomic_path

#: ``policy(obs, deterministic) -> action``
Policy = Callable[[dict, bool], np.ndarray]
#: ``goal(next_obs, info) -> bool``: did the task hold after this step?
Goal = Callable[[dict, dict], bool]


def sim_goal(next_obs: dict, info: dict) -> bool:
    """The simulator's own success flag as the goal classifier (the paper's simulated setting)."""
    return bool(info.get("sim_success", info["success"]))


def keep_failed(folder: Path, name: str, frames: np.ndarray, episode: int, env_steps: int, keep: int) -> None:
    """Save a failed episode's reward-camera frames as ``folder/name`` and keep the newest ``keep`` (names
    sort by age): ``gcr experiment report`` checks whether the agent found frames the reward takes for the
    goal (a reward hack)."""
    folder.mkdir(parents=True, exist_ok=True)
    with atomic_path(folder / name) as tmp:
        np.savez_compressed(tmp, frames=frames, episode=episode, env_steps=env_steps)
    kept = sorted(folder.glob("[0-9]*.npz"))
    for old in kept[: max(0, len(kept) - keep)]:
        old.unlink(missing_ok=True)


@dataclass
class Finished:
    """An episode that just ended: what the learner's CSV row and the reward learner need."""

    episode: int
    success: bool | None  # None: labelled by the caller (no goal function)
    ret: float | None
    length: int
    random_steps: int
    eval: bool
    frames: np.ndarray | None  # the reward camera's frames, obs 0 .. T (None without a reward camera)
    env_steps: int  # the actor's env steps when it ended


class ActorLoop:
    """Steps ``env`` with ``policy``; labels each step with ``goal``; hands transitions back to the caller."""

    def __init__(
        self,
        env,
        *,
        action_dim: int,
        seed_base: int,
        random_steps: int,
        eval_every: int = 0,
        reward_camera: str | None = None,
        goal: Goal | None = sim_goal,
        seed: int = 0,
        warming_up: Callable[[], bool] | None = None,
    ):
        """``warming_up``: whether the next non-eval step acts at random (default: the loop's own env steps
        are fewer than ``random_steps``; the process actor counts the whole run's, across incarnations)."""
        self.env, self.action_dim, self.seed_base = env, action_dim, seed_base
        self.random_steps, self.eval_every = random_steps, eval_every
        self.reward_camera, self.goal = reward_camera, goal
        self.rng = np.random.default_rng(seed)
        self.warming_up = warming_up or (lambda: self.steps < self.random_steps)
        self.last_info: dict = {}  # the env's info of the last step
        self.steps = 0  # env steps of the run
        self.episode = 0  # the episode in flight (or the next one)
        self._obs: dict | None = None  # None: between episodes (a checkpoint may be taken)

    # --- state -------------------------------------------------------------------------------
    @property
    def between_episodes(self) -> bool:
        return self._obs is None

    def state_dict(self) -> dict:
        if not self.between_episodes:
            raise RuntimeError("the actor's state can be saved only between episodes (the env's state is not)")
        return {
            "steps": self.steps,
            "episode": self.episode,
            "rng": self.rng.bit_generator.state,
        }

    def load_state_dict(self, state: dict) -> None:
        self.steps, self.episode = int(state["steps"]), int(state["episode"])
        self.rng.bit_generator.state = state["rng"]
        self._obs = None

    def stats(self) -> dict:
        """The actor's own scalars (logged as ``actor/KEY``). In one process nothing waits to be pulled or
        for a goal classifier, so those counts are zero."""
        return {
            "steps": self.steps,
            "episode": self.episode,
            "unacked": 0,
            "dropped": 0,
            "goal_pending": 0,
            "goal_fallbacks": 0,
        }

    # --- stepping ----------------------------------------------------------------------------
    @property
    def evaluating(self) -> bool:
        e = self.eval_every
        return bool(e) and self.episode % e == e - 1

    def _begin(self) -> None:
        self._obs, _ = self.env.reset(seed=self.seed_base + self.episode)
        self._frames = [self._frame(self._obs)]
        self._ret, self._len, self._random, self._success = 0.0, 0, 0, False

    def _frame(self, obs: dict):
        rc = self.reward_camera
        return obs["images"][rc] if rc is not None and rc in obs["images"] else None

    def step(self, policy: Policy, action: np.ndarray | None = None) -> tuple[dict, Finished | None]:
        """One env step: ``(transition, finished episode or None)``. ``action``: one chosen outside (an
        operator's), executed as it is. Without a goal function the caller labels the step: its ``reward``
        and ``success`` are None, and so are the finished episode's ``success`` and ``ret``."""
        if self._obs is None:
            self._begin()
        obs, evaluating = self._obs, self.evaluating
        random = action is None and not evaluating and self.warming_up()
        if random:
            action = self.rng.uniform(-1.0, 1.0, self.action_dim).astype(np.float32)
            self._random += 1
        elif action is None:
            action = policy(obs, evaluating)
        next_obs, _, terminated, truncated, info = self.env.step(action)
        self.last_info = info
        success = self.goal(next_obs, info) if self.goal is not None else None
        self.steps += 1
        self._len += 1
        if success is not None:
            self._ret += float(success)
            self._success = self._success or success
        self._frames.append(self._frame(next_obs))
        transition = {
            "obs": obs,
            "action": action,
            "reward": None if success is None else (1.0 if success else 0.0),
            "next_obs": next_obs,
            "terminated": bool(terminated),
            "truncated": bool(truncated),
            "success": success,
            "episode": self.episode,
            "random": random,
            "eval": evaluating,
        }
        self._obs = next_obs
        if not (terminated or truncated):
            return transition, None
        frames = None if self._frames[0] is None else np.stack(self._frames)
        labelled = self.goal is not None
        done = Finished(
            self.episode,
            self._success if labelled else None,
            self._ret if labelled else None,
            self._len,
            self._random,
            evaluating,
            frames,
            self.steps,
        )
        self.episode += 1
        self._obs = None
        return transition, done
