"""Tasks on a Franka behind ``gcr robot serve --backend franka`` (:mod:`gcr.robots.franka`), not simulated here.

A run on one of them sets ``env.robot`` to the server's address; the arm (or franky-sim, the
libfranka protocol over MuJoCo) is driven only through franky. Their sizes are the backend's, so
that a run can be configured before a robot answers; the server's own ``describe`` is checked
against them when the run starts (:func:`gcr.robots.client.robot_dims`).
"""

from __future__ import annotations

from gcr.envs.base import TaskSpec

#: proprio: 7 joint angles, the end effector's position (3), the gripper's width (1), then per task
#: the goal's offset from the hand (reach, 3). privileged: the cube's position (pick, from the cell).
DIMS = {
    "franka_reach": {"action": 4, "proprio": 14, "privileged": 0},
    "franka_pick_cube": {"action": 4, "proprio": 11, "privileged": 3},
}
SIMULATOR = "franky"


def _spec(name: str, description: str, episode_length: int) -> TaskSpec:
    return TaskSpec(
        name=name,
        description=f"{description} (gcr robot serve --backend franka)",
        simulator=SIMULATOR,
        episode_length=episode_length,
        control_hz=10.0,
        action_names=("dx", "dy", "dz", "gripper"),
        rotation="fixed",
        embodiments=("panda", "fr3"),  # franky drives both Franka arms (franky-sim simulates an FR3)
        has_expert=False,
        extra={"dims": DIMS[name]},
    )


SPECS = {
    "franka_reach": _spec("franka_reach", "Franka moves its hand within 2 cm of a goal drawn near home", 50),
    "franka_pick_cube": _spec("franka_pick_cube", "Franka picks a 4 cm cube off the floor and lifts it 5 cm", 100),
}


def robot_only_message(task: str) -> str:
    return (
        f"task {task!r} runs on a Franka behind a robot server, not in gcr's simulators: start "
        "`gcr robot serve --backend franka --franka-host ADDRESS` (franky-sim's address for a simulated arm) and "
        "pass --set env.robot=tcp://HOST:PORT"
    )
