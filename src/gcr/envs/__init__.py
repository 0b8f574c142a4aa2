"""Simulated tasks behind one contract (see ``gcr.envs.base``).

Importing this package chooses a MuJoCo OpenGL backend first (``gcr.envs.gl``), because MuJoCo
reads ``MUJOCO_GL`` only once, when it is imported.
"""

from __future__ import annotations

from gcr.envs.gl import setup_gl

setup_gl()

from gcr.envs.base import CAMERAS, EnvConfig, GcrEnv, TaskSpec  # noqa: E402
from gcr.errors import GcrError  # noqa: E402


def _specs() -> dict[str, TaskSpec]:
    from gcr.envs.franka_tasks import SPECS as FRANKA
    from gcr.envs.pick_cube import SPEC as PICK
    from gcr.envs.robosuite_tasks import SPECS

    return {PICK.name: PICK, **SPECS, **FRANKA}


TASKS: dict[str, TaskSpec] = _specs()


def get_spec(name: str) -> TaskSpec:
    if name not in TASKS:
        import difflib

        close = difflib.get_close_matches(name, TASKS, n=1)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        raise GcrError(f"unknown task {name!r}.{hint} Available tasks: {', '.join(TASKS)} (see `gcr tasks`)")
    return TASKS[name]


def make(name: str, config: EnvConfig | None = None, **options) -> GcrEnv:
    """Build a task: ``make("lift", image_size=64, cameras=("front",), embodiment="iiwa")``."""
    spec = get_spec(name)
    if config is None:
        fields = EnvConfig.__dataclass_fields__
        bad = [k for k in options if k not in fields]
        if bad:
            raise GcrError(f"unknown option(s) {bad} for gcr.envs.make; valid options: {', '.join(fields)}")
        if "cameras" in options:
            options["cameras"] = tuple(options["cameras"])
        config = EnvConfig(**options)
    elif options:
        raise GcrError("pass either config= or keyword options to gcr.envs.make, not both")
    if spec.simulator == "franky":
        from gcr.envs.franka_tasks import robot_only_message

        raise GcrError(robot_only_message(name))
    if spec.simulator == "gym-hil":
        from gcr.envs.pick_cube import PickCubeEnv

        return PickCubeEnv(config)
    from gcr.envs.robosuite_tasks import RobosuiteEnv

    return RobosuiteEnv(name, config)


__all__ = ["CAMERAS", "EnvConfig", "GcrEnv", "TASKS", "TaskSpec", "get_spec", "make"]
