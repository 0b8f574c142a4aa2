"""The oracle potential (``--reward oracle``): in [0, 1], rising stage by stage, refused where a task has none."""

import numpy as np
import pytest

from gcr.config import ROLES, TrainConfig
from gcr.errors import GcrError
from gcr.reward.oracle import (
    CAN_TARGET,
    ORACLES,
    STACK_DZ,
    TABLE_Z,
    closure,
    oracle_potential,
    require_oracle,
)

#: (proprio size, privileged size) per task and robot: pick_cube's gym-hil Panda, robosuite's Panda and IIWA.
SHAPES = {
    ("pick_cube", "panda"): (18, 10),
    ("lift", "panda"): (23, 10),
    ("lift", "iiwa"): (27, 10),
    ("can", "panda"): (23, 14),
    ("can", "iiwa"): (27, 14),
    ("stack", "panda"): (23, 23),
}
#: Where each task keeps the object to pick (and stack's cube B) in the privileged vector.
OBJ = {"pick_cube": slice(0, 3), "lift": slice(0, 3), "can": slice(7, 10), "stack": slice(0, 3)}


def state(task: str, eef, obj, close: float, cube_b=None):
    """(proprio, privileged) of a Panda hand at ``eef`` with fingers closed by ``close`` (0 open, 1 on the
    object), the object at ``obj`` and (stack) cube B at ``cube_b``; the other entries are arbitrary."""
    p_dim, q_dim = SHAPES[(task, "panda")]
    proprio, privileged = np.full(p_dim, 0.3), np.full(q_dim, 0.3)
    proprio[:3] = eef
    if task == "pick_cube":
        proprio[3] = close
    else:
        half_gap = 0.04 - 0.02 * close  # 4 cm each side open, 2 cm on a 4 cm cube
        proprio[7:9] = (half_gap, -half_gap)
    privileged[OBJ[task]] = obj
    if cube_b is not None:
        privileged[7:10] = cube_b
    return proprio, privileged


def phi(task, *args, **kw) -> float:
    return float(oracle_potential(task, *state(task, *args, **kw)))


@pytest.mark.parametrize("task, robot", sorted(SHAPES))
def test_the_potential_is_in_the_unit_interval_for_random_states(task, robot):
    rng = np.random.default_rng(0)
    p_dim, q_dim = SHAPES[(task, robot)]
    centre = np.array([0.0, 0.0, 0.0 if task == "pick_cube" else TABLE_Z])
    proprio = rng.normal(0, 0.3, (2000, p_dim))
    privileged = rng.normal(0, 0.3, (2000, q_dim))
    proprio[:, :3] += centre
    privileged[:, OBJ[task]] += centre
    # a tenth of the states have the object in the hand, the hand closed: the stages past reaching
    near = slice(0, 200)
    privileged[near, OBJ[task]] = proprio[near, :3] + rng.normal(0, 0.01, (200, 3))
    values = oracle_potential(task, proprio, privileged)
    assert values.shape == (2000,) and values.dtype == np.float32
    assert np.all((values >= 0) & (values <= 1)) and np.isfinite(values).all()
    assert values.std() > 0.01  # it varies with the state
    one = oracle_potential(task, proprio[7], privileged[7])  # one observation as a batch of one
    assert one.shape == () and one == values[7]


def test_pick_cube_rises_stage_by_stage_to_one_at_success():
    cube = np.array([0.4, 0.1, 0.02])
    at = cube + [0.0, 0.0, 0.005]
    stages = [
        phi("pick_cube", [0.3, -0.1, 0.25], cube, 0.0),  # far away
        phi("pick_cube", cube + [0, 0, 0.06], cube, 0.0),  # above it
        phi("pick_cube", at, cube, 0.0),  # at it, open
        phi("pick_cube", at, cube, 1.0),  # grasped
        phi("pick_cube", at + [0, 0, 0.05], cube + [0, 0, 0.05], 1.0),  # half lifted
        phi("pick_cube", at + [0, 0, 0.1], cube + [0, 0, 0.1], 1.0),  # lifted 10 cm: success
    ]
    assert all(a < b for a, b in zip(stages, stages[1:])), stages
    assert stages[0] < 0.05 and stages[-1] == pytest.approx(1.0)
    # closing the hand beside the cube (a near-miss grasp) is no grasp
    assert phi("pick_cube", at + [0.07, 0, 0], cube, 1.0) < stages[2]


def test_lift_grasped_and_lifted_four_centimetres_is_success():
    cube = np.array([0.0, 0.0, TABLE_Z + 0.021])
    on_table = phi("lift", cube, cube, 1.0)
    lifted = phi("lift", cube + [0, 0, 0.03], cube + [0, 0, 0.03], 1.0)
    assert 0.45 < on_table < 0.6 and lifted == pytest.approx(1.0)


def test_can_rises_through_carry_and_place_and_a_can_beside_the_bin_scores_low():
    start = np.array([0.1, -0.25, 0.86])
    goal = np.array([*CAN_TARGET, 0.86])
    high = np.array([0.0, 0.0, 0.2])
    stages = [
        phi("can", [0.0, 0.0, 1.1], start, 0.0),  # far away
        phi("can", start, start, 0.0),  # at the can, open
        phi("can", start, start, 1.0),  # grasped
        phi("can", start + high, start + high, 1.0),  # lifted
        phi("can", goal + high + [0.02, 0, 0], goal + high + [0.02, 0, 0], 1.0),  # carried over its quadrant
        phi("can", goal, goal, 1.0),  # lowered into the bin, still held
        phi("can", goal + [0, 0, 0.1], goal, 0.0),  # let go, the hand 10 cm clear: success
    ]
    assert all(a < b for a, b in zip(stages, stages[1:])), stages
    assert stages[0] < 0.01 and stages[-1] == pytest.approx(1.0)
    beside = np.array([CAN_TARGET[0], 0.2, 0.86])  # put down outside the quadrant (the near-miss)
    assert phi("can", beside + [0, 0, 0.1], beside, 0.0) < 0.25
    # carried high, lowering it onto the target loses nothing: lift counts as full over the quadrant
    mid = goal + [0, 0, 0.06]
    assert phi("can", mid, mid, 1.0) >= stages[4] - 0.02


def test_stack_rises_through_carry_and_place_and_a_cube_beside_b_scores_low():
    a0, b = np.array([0.0, 0.1, TABLE_Z + 0.02]), np.array([0.05, -0.05, TABLE_Z + 0.025])
    on_b = b + [0, 0, STACK_DZ]
    high = np.array([0.0, 0.0, 0.08])
    stages = [
        phi("stack", [-0.1, 0.0, 1.0], a0, 0.0, cube_b=b),
        phi("stack", a0, a0, 0.0, cube_b=b),
        phi("stack", a0, a0, 1.0, cube_b=b),
        phi("stack", a0 + high, a0 + high, 1.0, cube_b=b),
        phi("stack", on_b + high + [0.01, 0, 0], on_b + high + [0.01, 0, 0], 1.0, cube_b=b),  # over B
        phi("stack", on_b, on_b, 1.0, cube_b=b),  # on B, still held
        phi("stack", on_b + [0, 0, 0.09], on_b, 0.0, cube_b=b),  # let go, the hand clear: success
    ]
    assert all(x < y for x, y in zip(stages, stages[1:])), stages
    assert stages[-1] == pytest.approx(1.0)
    beside = b + [0.06, 0.0, -0.005]
    assert phi("stack", beside + [0, 0, 0.09], beside, 0.0, cube_b=b) < 0.25


def test_closure_reads_each_gripper():
    panda = np.zeros(23)
    panda[7:9] = (0.039, -0.039)
    assert closure(panda) == 0.0
    panda[7:9] = (0.02, -0.02)  # on a 4 cm cube
    assert closure(panda) == 1.0
    iiwa = np.zeros(27)
    iiwa[7] = 0.012
    assert closure(iiwa) == 0.0
    iiwa[7] = 0.45  # the Robotiq on the Lift cube
    assert closure(iiwa) == 1.0
    assert closure(np.array([0, 0, 0, 0.7, *np.zeros(14)]), "pick_cube") == pytest.approx(0.7)
    with pytest.raises(GcrError, match="2 or 6 finger joints"):
        closure(np.zeros(24))


def test_a_task_without_a_potential_is_refused_with_the_tasks_that_have_one(tmp_path):
    listed = ", ".join(ORACLES)
    assert listed == "pick_cube, lift, lift_fixed, can, stack, franka_reach, franka_pick_cube"
    with pytest.raises(GcrError, match=f"'square' has no oracle potential; the tasks with one are {listed}"):
        require_oracle("square")
    with pytest.raises(GcrError, match=f"invalid training config: reward oracle: task 'coffee'.*{listed}"):
        TrainConfig.preset("coffee", reward="oracle", agent="sac").validate()


def test_the_oracle_run_needs_no_reward_model_and_shapes_as_gcr_does():
    cfg = TrainConfig.preset("pick_cube", cpu=True, reward="oracle", agent="sac").validate()
    gcr = TrainConfig.preset("pick_cube", cpu=True, reward="gcr", agent="sac")
    assert not cfg.uses_reward_model and cfg.uses_oracle and cfg.shapes_reward
    assert cfg.roles == tuple(r for r in ROLES if not r.startswith("reward_"))
    assert cfg.env_cameras() == ()  # physics only: no reward camera to render
    sac = cfg.sac_config()
    assert sac.reward == "shaped" and sac.shaping == gcr.sac_config().shaping  # 10·R + 10·(Φ(s′) − Φ(s))
    assert sac.shaping.variant == "delta" and sac.shaping.intrinsic_scale == sac.shaping.extrinsic_scale == 10.0
    assert cfg.label_dim == 1 and not cfg.trains_reward_online and not cfg.sends_negatives


def test_the_process_placement_takes_the_oracle_too():
    """Either learner labels a frame with Φ as it stores it (tests/runtime/test_process_oracle.py runs one)."""
    forced = TrainConfig.preset("lift", reward="oracle", agent="sac", runtime={"placement": "processes"})
    assert forced.validate().roles == tuple(r for r in ROLES if not r.startswith("reward_"))
    TrainConfig.preset("lift", reward="oracle", agent="sac", goal={"classifier": "vlm"}).validate()


def _franka(ee, width=0.08, goal_offset=(0.0, 0.0, 0.0)):
    """A gcr.robots.franka proprio: 7 joints, hand, gripper width, then (reach) the goal's offset."""
    return np.r_[np.zeros(7), ee, width, goal_offset]


def test_franka_reach_is_flat_within_the_success_radius_and_falls_with_distance():
    at, near, far = (_franka((0.45, 0, 0.35), goal_offset=o) for o in ((0.01, 0, 0), (0, 0.07, 0), (0, 0, 0.22)))
    none = np.zeros(0)
    assert float(oracle_potential("franka_reach", at, none)) == 1.0
    assert float(oracle_potential("franka_reach", near, none)) == pytest.approx(1 - np.tanh(0.5), abs=1e-6)
    assert float(oracle_potential("franka_reach", far, none)) == pytest.approx(1 - np.tanh(2.0), abs=1e-6)


def test_franka_pick_cube_rises_from_reach_to_grasp_to_lift():
    cube = np.array([0.45, 0.0, 0.02])
    above = oracle_potential("franka_pick_cube", _franka(cube + [0, 0, 0.10])[:11], cube)
    at_open = oracle_potential("franka_pick_cube", _franka(cube)[:11], cube)
    grasped = oracle_potential("franka_pick_cube", _franka(cube, width=0.04)[:11], cube)
    up = cube + [0, 0, 0.05]
    lifted = oracle_potential("franka_pick_cube", _franka(up, width=0.04)[:11], up)
    assert float(above) == pytest.approx(0.25 * (1 - np.tanh(0.8)), abs=1e-6)  # 10 cm away, 2 cm radius
    assert float(at_open) == pytest.approx(0.25) and float(grasped) == pytest.approx(0.5)
    assert float(lifted) == pytest.approx(1.0)
