"""One observation/action contract for every simulated task.

Observations: ``images`` (dict of upright uint8 HxWx3 frames: ``front`` = shoulder camera,
``wrist``), ``proprio`` (float32 robot state), ``privileged`` (float32 object state, for
state-based agents on CPU). Reward is sparse: 1 while the goal condition holds, else 0.
Episodes have a fixed length; ``end_on_success`` ends them early.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from gcr.envs.gl import gl_problem
from gcr.errors import GcrError

CAMERAS = ("front", "wrist")
GEOMETRIES = ("visual", "collision", "lean")


@dataclass(frozen=True)
class EnvConfig:
    """Settings shared by all tasks. ``None`` means: the task's default."""

    image_size: int = 84
    #: Cameras rendered each step. A state-based agent needs only the reward camera ("front");
    #: an empty tuple renders nothing (physics only, the fastest).
    cameras: tuple[str, ...] = CAMERAS
    #: Shadows, multisampling and reflections off, offscreen buffer sized to the image.
    fast_render: bool = True
    #: "collision" draws the low-poly collision geoms instead of the visual meshes (cheaper); "lean" draws the
    #: visual meshes simplified to about a tenth of their faces (pick_cube: 2-3x cheaper frames that look the
    #: same at CPU image sizes; :func:`gcr.envs.render.lean_render_model`).
    geometry: str = "visual"
    #: Reset the simulation state in place instead of reloading the model (robosuite: ~10x faster).
    soft_reset: bool = True
    embodiment: str = "panda"
    end_on_success: bool = False
    episode_length: int | None = None
    control_hz: float | None = None
    seed: int | None = None
    #: Pixels (square) the cameras render before any crop; None: ``image_size``.
    render_size: int | None = None
    #: Per camera, (top, left, height, width) in pixels of the ``render_size`` frame, cropped and
    #: then resized to ``image_size`` (:mod:`gcr.envs.crop`); a {camera: crop} dict is accepted.
    crops: tuple[tuple[str, tuple[int, int, int, int]], ...] = ()

    def __post_init__(self):
        from gcr.envs.crop import normalise_crops

        object.__setattr__(self, "crops", normalise_crops(self.crops))

    @property
    def render_px(self) -> int:
        """The size the cameras render at: ``render_size``, or ``image_size`` when unset."""
        return self.render_size or self.image_size

    def crop_of(self, camera: str) -> tuple[int, int, int, int] | None:
        return dict(self.crops).get(camera)

    def validate(self, task: TaskSpec) -> None:
        unknown = [c for c in self.cameras if c not in CAMERAS]
        if unknown:
            raise GcrError(f"unknown camera(s) {unknown} for task {task.name!r}; choose from {list(CAMERAS)}")
        if len(set(self.cameras)) != len(self.cameras):
            raise GcrError(f"camera list {list(self.cameras)} names a camera twice")
        if not 16 <= self.image_size <= 1024:
            raise GcrError(f"image_size {self.image_size} is out of range; use 16..1024 (84 is the CPU default)")
        if self.geometry not in GEOMETRIES:
            raise GcrError(f"unknown geometry {self.geometry!r}; choose from {list(GEOMETRIES)}")
        if self.geometry == "lean" and task.simulator != "gym-hil":
            raise GcrError(
                f"geometry 'lean' simplifies the meshes gcr draws itself (pick_cube); task {task.name!r} is drawn by "
                f"{task.simulator}: use 'visual' or 'collision'"
            )
        if self.embodiment not in task.embodiments:
            raise GcrError(
                f"task {task.name!r} has no embodiment {self.embodiment!r}; available: {list(task.embodiments)}"
            )
        if self.episode_length is not None and self.episode_length < 1:
            raise GcrError(f"episode_length must be >= 1, got {self.episode_length}")
        if self.render_size is not None and not 16 <= self.render_size <= 2048:
            raise GcrError(f"render_size {self.render_size} is out of range; use 16..2048 (None: image_size)")
        from gcr.envs.crop import check_crop

        for camera, crop in self.crops:
            if camera not in CAMERAS:
                raise GcrError(f"crop for unknown camera {camera!r}; cameras are {list(CAMERAS)}")
            check_crop(camera, crop, self.render_px)


@dataclass(frozen=True)
class TaskSpec:
    """What a task is, independent of how it is simulated."""

    name: str
    description: str
    simulator: str
    episode_length: int
    control_hz: float
    #: Names of the action dimensions, in order; every entry is in [-1, 1].
    action_names: tuple[str, ...]
    rotation: str  # "fixed" | "free" | "yaw"
    embodiments: tuple[str, ...] = ("panda",)
    has_expert: bool = True
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def action_dim(self) -> int:
        return len(self.action_names)


class GcrEnv(gym.Env, ABC):
    """Base class: subclasses implement the ``_sim_*`` hooks; this class owns the contract."""

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, spec: TaskSpec, config: EnvConfig):
        config.validate(spec)
        if config.cameras and (problem := gl_problem()):
            raise GcrError(
                f"task {spec.name!r} renders cameras {list(config.cameras)} but {problem}; "
                "or pass cameras=() for physics only"
            )
        self.task = spec
        self.config = config
        self.episode_length = config.episode_length or spec.episode_length
        self.control_hz = config.control_hz or spec.control_hz
        self._rng = np.random.default_rng(config.seed)
        self._t = 0
        self._needs_reset = True
        self.render_mode = "rgb_array"
        self._build_sim()
        proprio_dim, privileged_dim = self._sim_state_dims()
        s = config.image_size
        img = spaces.Box(0, 255, (s, s, 3), dtype=np.uint8)
        self.observation_space = spaces.Dict(
            {
                "images": spaces.Dict({c: img for c in config.cameras}),
                "proprio": spaces.Box(-np.inf, np.inf, (proprio_dim,), dtype=np.float32),
                "privileged": spaces.Box(-np.inf, np.inf, (privileged_dim,), dtype=np.float32),
            }
        )
        self.action_space = spaces.Box(-1.0, 1.0, (spec.action_dim,), dtype=np.float32)

    # --- hooks for subclasses -------------------------------------------------------------
    @abstractmethod
    def _build_sim(self) -> None: ...

    @abstractmethod
    def _sim_state_dims(self) -> tuple[int, int]: ...

    @abstractmethod
    def _sim_reset(self, rng: np.random.Generator) -> None: ...

    @abstractmethod
    def _sim_step(self, action: np.ndarray) -> None: ...

    @abstractmethod
    def _sim_render(self, camera: str) -> np.ndarray: ...

    @abstractmethod
    def _sim_proprio(self) -> np.ndarray: ...

    @abstractmethod
    def _sim_privileged(self) -> np.ndarray: ...

    @abstractmethod
    def sim_success(self) -> bool:
        """The simulator's own success check for the current state."""
        ...

    @abstractmethod
    def expert_state(self) -> dict[str, np.ndarray]:
        """Named ground-truth quantities (positions in metres, world frame) for scripted policies."""
        ...

    def oracle_potential(self) -> float:
        """Φ_oracle in [0, 1] of the current state, the ``--reward oracle`` control's potential.

        It reads the proprio and privileged vectors the observation carries. So the learner can
        compute it again from any stored frame, and this equals that value exactly. The tasks'
        formulas are in :mod:`gcr.reward.oracle`; a task without one raises a GcrError that lists
        those that have one.
        """
        from gcr.reward.oracle import oracle_potential

        proprio = self._sim_proprio().astype(np.float32, copy=False)
        privileged = self._sim_privileged().astype(np.float32, copy=False)
        return float(oracle_potential(self.task.name, proprio, privileged))

    # --- gymnasium API --------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._sim_reset(self._rng)
        self._t = 0
        self._needs_reset = False
        success = self.sim_success()
        return self._observation(), {"success": success, "t": 0}

    def step(self, action):
        if self._needs_reset:
            raise GcrError("step() called before reset() or after the episode ended; call env.reset() first")
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (self.task.action_dim,):
            raise GcrError(
                f"task {self.task.name!r} takes actions of shape ({self.task.action_dim},) "
                f"[{', '.join(self.task.action_names)}], got {action.shape}"
            )
        if not np.all(np.isfinite(action)):
            raise GcrError(f"action contains NaN/inf: {action}")
        self._sim_step(np.clip(action, -1.0, 1.0))
        self._t += 1
        success = self.sim_success()
        reward = 1.0 if success else 0.0
        terminated = bool(success and self.config.end_on_success)
        truncated = self._t >= self.episode_length
        if terminated or truncated:
            self._needs_reset = True
        return self._observation(), reward, terminated, truncated, {"success": success, "t": self._t}

    def render(self):
        return self._sim_render("front")

    def frame(self, camera: str) -> np.ndarray:
        """``camera``'s observation image: rendered at ``render_size``, cropped, resized to ``image_size``."""
        from gcr.envs.crop import crop_and_resize

        frame = self._sim_render(camera)
        crop = self.config.crop_of(camera)
        if crop is None and frame.shape[0] == self.config.image_size:
            return frame
        return crop_and_resize(frame, crop, self.config.image_size)

    def _observation(self) -> dict[str, Any]:
        return {
            "images": {c: self.frame(c) for c in self.config.cameras},
            "proprio": self._sim_proprio().astype(np.float32, copy=False),
            "privileged": self._sim_privileged().astype(np.float32, copy=False),
        }

    @property
    def t(self) -> int:
        return self._t
