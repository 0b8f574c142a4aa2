"""The oracle potential: Φ_oracle(s) in [0, 1] from the simulator's robot and object state, per task.

``--reward oracle`` is a control. It shapes the sparse reward exactly as GCR does,
R' = 10·R + 10·(Φ(s′) − Φ(s)) (:mod:`gcr.reward.shaping`, ``delta``), but Φ is written by hand from
privileged state instead of learned from images. It is the ceiling a learned potential can reach
with the same agent and budget; ``sparse`` is the floor.

Φ reads an observation's ``proprio`` and ``privileged`` vectors only (:mod:`gcr.envs`: the hand,
the fingers and the objects, in metres). So a frame gets its label the moment it is stored, from
the env or from a recorded demo alike. It needs no model, no videos and no checkpoint, and it is
never stale. :meth:`gcr.envs.GcrEnv.oracle_potential` gives the env's current Φ.

The terms, each in [0, 1] (d: the distance from the hand to the object's centre; r: the task's
grasp radius, within which the hand counts as at the object):

* reach = 1 − tanh(10·max(d − r, 0)): robosuite's reaching term, flat within r;
* grasp = closure · near: the fingers closed (:func:`closure`), the object between them (near: 1
  for d ≤ r, falling to 0 at 2r);
* lift = (z − z_rest) / h, clipped: the object's height above where it rests, over the height
  that counts (pick_cube and lift: their success heights);
* over = 1 − tanh(10·d_xy): the object's distance across the table to its target (can, stack);
* placed: the object where the task's success wants it; released: the hand moving clear of it
  (0 at 3 cm, 1 at 7 cm: robosuite's Can rule).

Pick tasks: Φ = 0.25·reach + 0.25·grasp + 0.5·grasp·lift.

Place tasks: Φ = max(0.2·reach + 0.2·grasp + 0.2·grasp·max(lift, above) + 0.3·grasp·over,
placed·(0.9 + 0.1·released)), where above is 1 while the object is over its target region (Can:
its quadrant of bin 2; Stack: within 2.5 cm of cube B's centre). Lift counts as full there, so
lowering the object onto the target loses nothing.

Each stage is worth more than any state of the stages before it: about 0.25 (pick) or 0.2
(place) for reaching, +0.25 / +0.2 for grasping, the rest for lifting and carrying, and 0.9 to 1
for placed and let go. A success state scores about 1. The heights and targets are robosuite's
and gym-hil's fixed scene values; tests check them against the envs.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from gcr.errors import GcrError

__all__ = ["ORACLES", "ORACLE_VERSION", "closure", "no_oracle_message", "oracle_potential", "require_oracle"]

#: robosuite's table top (Lift, Stack: ``table_offset``) and the Can target quadrant of bin 2
#: (``bin2_pos`` (0.1, 0.28, 0.8), ``bin_size`` (0.39, 0.49); ``not_in_bin`` for object id 3).
TABLE_Z = 0.8
CAN_TARGET = np.array([0.1975, 0.4025])
CAN_BIN_LOW, CAN_BIN_HIGH = np.array([0.1, 0.28, 0.8]), np.array([0.295, 0.525, 0.9])
#: Stack: cube A (half-size 2 cm) resting on cube B (2.5 cm) has its centre this far above B's.
STACK_DZ = 0.045
#: How far the hand must be from the object to count as having let go (robosuite Can: reach < 0.6).
RELEASED_D = 0.07
#: The version the oracle's labels carry in a run's label tables: one fixed potential, never stale.
ORACLE_VERSION = 0


def _ramp(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """0 at ``lo``, 1 at ``hi``, linear between (either order)."""
    return np.clip((np.asarray(x) - lo) / (hi - lo), 0.0, 1.0)


def _reach(d: np.ndarray, r: float) -> np.ndarray:
    return 1.0 - np.tanh(10.0 * np.maximum(d - r, 0.0))


def _over(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """1 − tanh(10·d) for the distance across the table (x, y) from ``a`` to ``b``."""
    return 1.0 - np.tanh(10.0 * np.linalg.norm(np.asarray(a)[..., :2] - np.asarray(b)[..., :2], axis=-1))


def closure(proprio: np.ndarray, task: str = "lift") -> np.ndarray:
    """How far the fingers have closed, 0 (open) to 1 (as far as on the task's object, or more).

    pick_cube's proprio carries the gripper command (0 open, 1 closed). robosuite's carries the
    finger joints between the hand's pose and the arm's 7 joint positions and velocities: the
    Panda's two fingers (open 4 cm apart each side; about 2 cm on a cube or a can) or the IIWA's
    Robotiq (6 joints; the first goes from 0.01 open to about 0.45 on a cube).
    """
    proprio = np.asarray(proprio, np.float64)
    if task == "pick_cube":
        return np.clip(proprio[..., 3], 0.0, 1.0)
    fingers = proprio[..., 7:-14]
    if fingers.shape[-1] == 2:  # Panda: the gap between the fingers, 0.078 open
        return _ramp(fingers[..., 0] - fingers[..., 1], 0.078, 0.053)
    if fingers.shape[-1] == 6:  # Robotiq 85 (IIWA)
        return _ramp(fingers[..., 0], 0.02, 0.32)
    raise GcrError(
        f"the oracle potential knows the Panda's and the IIWA's grippers (2 or 6 finger joints); this "
        f"robot's proprio ({proprio.shape[-1]} values) has {fingers.shape[-1]}"
    )


def _pick(eef: np.ndarray, obj: np.ndarray, close: np.ndarray, r: float, z_rest: float, h: float) -> tuple:
    """(d, reach, grasp, lift) of an object at ``obj`` for a hand at ``eef`` with fingers ``close``."""
    d = np.linalg.norm(np.asarray(obj) - np.asarray(eef), axis=-1)
    grasp = close * _ramp(d, 2 * r, r)
    return d, _reach(d, r), grasp, _ramp(np.asarray(obj)[..., 2], z_rest, z_rest + h)


def _pick_phi(reach: np.ndarray, grasp: np.ndarray, lift: np.ndarray) -> np.ndarray:
    return 0.25 * reach + 0.25 * grasp + 0.5 * grasp * lift


def _place_phi(d, reach, grasp, lift, over, above, placed) -> np.ndarray:  # all (...,) arrays
    carry = 0.2 * reach + 0.2 * grasp + 0.2 * grasp * np.maximum(lift, above) + 0.3 * grasp * over
    return np.maximum(carry, placed * (0.9 + 0.1 * _ramp(d, 0.03, RELEASED_D)))


def pick_cube(proprio: np.ndarray, privileged: np.ndarray) -> np.ndarray:
    """gym-hil's cube (privileged[0:3]) starts on the floor at z = 2 cm; success is 10 cm higher."""
    _, reach, grasp, lift = _pick(proprio[..., :3], privileged[..., :3], closure(proprio, "pick_cube"), 0.02, 0.02, 0.1)
    return _pick_phi(reach, grasp, lift)


def lift(proprio: np.ndarray, privileged: np.ndarray) -> np.ndarray:
    """robosuite Lift: the cube (privileged[0:3]) rests at about 0.82 m; success is above 0.84 m."""
    _, reach, grasp, up = _pick(proprio[..., :3], privileged[..., :3], closure(proprio), 0.02, TABLE_Z + 0.02, 0.02)
    return _pick_phi(reach, grasp, up)


def can(proprio: np.ndarray, privileged: np.ndarray) -> np.ndarray:
    """robosuite PickPlaceCan: the can (privileged[7:10]) rests at about 0.86 m in bin 1 and goes into
    its quadrant of bin 2 (below 0.9 m), the hand let go."""
    obj = privileged[..., 7:10]
    d, reach, grasp, up = _pick(proprio[..., :3], obj, closure(proprio), 0.03, 0.86, 0.1)
    inside = (obj > CAN_BIN_LOW) & (obj < CAN_BIN_HIGH)
    above, placed = np.all(inside[..., :2], axis=-1), np.all(inside, axis=-1)
    return _place_phi(d, reach, grasp, up, _over(obj, CAN_TARGET), above, placed)


def stack(proprio: np.ndarray, privileged: np.ndarray) -> np.ndarray:
    """robosuite Stack: cube A (privileged[0:3], rests at 0.82 m) goes on cube B (privileged[7:10])."""
    a, b = privileged[..., 0:3], privileged[..., 7:10]
    d, reach, grasp, up = _pick(proprio[..., :3], a, closure(proprio), 0.02, TABLE_Z + 0.02, 0.05)
    xy = np.linalg.norm(a[..., :2] - b[..., :2], axis=-1)
    above = xy < 0.025
    placed = above & (np.abs(a[..., 2] - b[..., 2] - STACK_DZ) < 0.01)
    return _place_phi(d, reach, grasp, up, _over(a, b), above, placed)


def franka_reach(proprio: np.ndarray, privileged: np.ndarray) -> np.ndarray:
    """gcr.robots.franka: the goal's offset from the hand is proprio[11:14]; success is within 2 cm."""
    return _reach(np.linalg.norm(proprio[..., 11:14], axis=-1), 0.02)


def franka_pick_cube(proprio: np.ndarray, privileged: np.ndarray) -> np.ndarray:
    """gcr.robots.franka: hand proprio[7:10], gripper width proprio[10] (8 cm open, 4 cm on the cube); the
    cell's cube privileged[0:3] rests on the floor at z = 2 cm; success is 5 cm higher."""
    close = _ramp(proprio[..., 10], 0.078, 0.045)
    _, reach, grasp, lift = _pick(proprio[..., 7:10], privileged[..., :3], close, 0.02, 0.02, 0.05)
    return _pick_phi(reach, grasp, lift)


#: task → Φ(proprio, privileged); both arrays (..., D), the result (...,).
ORACLES: dict[str, Callable[[np.ndarray, np.ndarray], np.ndarray]] = {
    "pick_cube": pick_cube,
    "lift": lift,
    "lift_fixed": lift,  # the same cube and success: only the actions differ
    "can": can,
    "stack": stack,
    "franka_reach": franka_reach,
    "franka_pick_cube": franka_pick_cube,
}


def no_oracle_message(task: str) -> str:
    return (
        f"reward oracle: task {task!r} has no oracle potential; the tasks with one are {', '.join(ORACLES)} "
        "(gcr.reward.oracle)"
    )


def require_oracle(task: str) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """The task's potential, or a GcrError that names the tasks that have one."""
    if task not in ORACLES:
        raise GcrError(no_oracle_message(task))
    return ORACLES[task]


def oracle_potential(task: str, proprio: np.ndarray, privileged: np.ndarray) -> np.ndarray:
    """Φ_oracle of observations (a single one or a batch), float32 in [0, 1]."""
    fn = require_oracle(task)
    p, q = np.asarray(proprio, np.float64), np.asarray(privileged, np.float64)
    return np.clip(fn(p, q), 0.0, 1.0).astype(np.float32)
