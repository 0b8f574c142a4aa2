import numpy as np
import pytest

from gcr.errors import GcrError
from gcr.messaging.messages import decode, encode
from gcr.robots import RobotSpec, SafetyFilter, SafetyLimits

NAMES = ("dx", "dy", "dz", "gripper")


def test_spec_and_an_observation_survive_the_wire():
    spec = RobotSpec(
        task="pick_cube",
        action_names=NAMES,
        cameras=("front", "wrist"),
        image_size=48,
        proprio_dim=18,
        privileged_dim=10,
        control_hz=10.0,
        episode_length=100,
        simulator=True,
        action_scale_m=0.03,
        safety=SafetyLimits(0.5, (0, -1, 0), (1, 1, 1)).to_dict(),
    )
    back = RobotSpec.from_dict(decode(encode("reply", spec.to_dict())).body)
    assert back == spec and back.control_period_s == pytest.approx(0.1)
    obs = {
        "images": {"front": np.arange(48 * 48 * 3, dtype=np.uint8).reshape(48, 48, 3)},
        "proprio": np.linspace(0, 1, 18, dtype=np.float32),
        "privileged": np.zeros(0, np.float32),
    }
    got = decode(encode("reply", {"obs": obs, "success": None, "ee_pos": None})).body
    assert np.array_equal(got["obs"]["images"]["front"], obs["images"]["front"])
    assert got["obs"]["proprio"].dtype == np.float32 and np.array_equal(got["obs"]["proprio"], obs["proprio"])
    assert got["obs"]["privileged"].shape == (0,) and got["success"] is None


def test_a_describe_reply_from_another_version_is_a_clear_error():
    with pytest.raises(GcrError, match="lacks.*image_size"):
        RobotSpec.from_dict({"task": "x", "action_names": [], "cameras": []})


def test_action_limits_clip_non_gripper_dims_and_count():
    f = SafetyFilter(SafetyLimits(max_action=0.5), NAMES, 0.03)
    a = f(np.array([0.9, -0.2, -1.0, 1.0]), None)
    assert np.allclose(a, [0.5, -0.2, -0.5, 1.0]) and a.dtype == np.float32
    f(np.array([0.1, 0.1, 0.1, -1.0]), None)
    assert f.counters.snapshot() == {"action_clips": 1, "workspace_clips": 0}


def test_workspace_box_shortens_moves_out_of_it_and_lets_the_arm_come_back():
    f = SafetyFilter(SafetyLimits(workspace_low=(0.0, 0.0, 0.1), workspace_high=(1.0, 1.0, 1.0)), NAMES, 0.1)
    a = f(np.array([0.0, 0.0, -1.0, 0.3]), np.array([0.5, 0.5, 0.15]))  # would go to z=0.05
    assert np.allclose(a, [0.0, 0.0, -0.5, 0.3])
    inside = f(np.array([0.2, 0.2, 0.2, 0.0]), np.array([0.5, 0.5, 0.5]))
    assert np.allclose(inside, [0.2, 0.2, 0.2, 0.0])
    below = f(np.array([0.0, 0.0, -1.0, 0.0]), np.array([0.5, 0.5, 0.0]))  # already outside: only back up
    assert below[2] > 0
    assert f.counters["workspace_clips"] == 2


def test_bad_limits_are_clear_errors():
    with pytest.raises(GcrError, match="max_action"):
        SafetyLimits(max_action=0.0).validate()
    with pytest.raises(GcrError, match="both"):
        SafetyLimits(workspace_low=(0, 0, 0)).validate()
    with pytest.raises(GcrError, match="six numbers"):
        SafetyLimits.parse_box("0,0,1")
    with pytest.raises(GcrError, match="start with"):
        SafetyFilter(SafetyLimits(workspace_low=(0, 0, 0), workspace_high=(1, 1, 1)), ("droll", "gripper"), 0.1)
    assert SafetyLimits.parse_box("0,0,0,1,1,1") == ((0, 0, 0), (1, 1, 1))
