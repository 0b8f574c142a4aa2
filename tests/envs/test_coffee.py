"""The coffee task: its success check in both directions, the D0 start, its options and its expert."""

import numpy as np
import pytest

import gcr.envs as E
from gcr.data.collect import CollectConfig, rollout
from gcr.envs import coffee as C
from gcr.envs.experts import ScriptedPolicy
from gcr.errors import GcrError


@pytest.fixture(scope="module")
def env():
    e = E.make("coffee", cameras=(), seed=0)
    e.reset(seed=0)
    yield e
    e.close()


def _set(env, pod, lid, steps=0):
    env.env.set_scene(pod, lid)
    env.observe()
    for _ in range(steps):
        env._sim_step(np.zeros(env.task.action_dim))
    return env.sim_success()


def test_spec_matches_the_paper_task():
    spec = E.TASKS["coffee"]
    assert spec.episode_length == 800 and spec.control_hz == 5.0
    assert spec.action_names == ("dx", "dy", "dz", "dyaw", "gripper") and spec.rotation == "yaw"
    assert spec.embodiments == ("panda",) and spec.has_expert


def test_success_needs_the_pod_in_the_holder_and_the_lid_closed(env):
    env.reset(seed=1)
    seated = env.env.seated_pod_pos()
    beside = seated + np.array([0.0, -0.1, 0.0])
    beside[2] = env.env.table_offset[2] + C.POD_HALF_HEIGHT
    assert _set(env, seated, 0.0)
    assert not _set(env, seated, C.LID_OPEN)  # pod in, lid open
    assert not _set(env, seated, 0.3)  # lid not closed far enough
    assert not _set(env, beside, 0.0)  # lid closed, pod beside the holder
    assert not _set(env, seated + np.array([0.0, 0.0, 0.05]), 0.0)  # pod above the rim
    # The contact model holds a seated pod and a closed lid still over several 5 Hz steps, and
    # the simulator's flag and reward agree with ours.
    assert _set(env, seated, 0.0, steps=3)
    assert env.env.lid_angle < C.LID_CLOSED_BELOW and env.env.pod_in_holder()
    assert env.env.reward() == 1.0
    obs = env.observe()
    np.testing.assert_allclose(obs["privileged"][:3], env.env.sim.data.body_xpos[env.env.pod_body_id], atol=1e-6)


def test_open_lid_stays_open_and_a_lid_past_vertical_falls_shut(env):
    env.reset(seed=2)
    for _ in range(5):
        env.step(np.zeros(env.task.action_dim))
    assert env.env.lid_angle > 1.8, "the open lid rests past vertical; it must not close by itself"
    _set(env, env.env.seated_pod_pos(), 1.2, steps=5)
    assert env.env.lid_angle < C.LID_CLOSED_BELOW and env.sim_success()


def test_d0_start_distribution(env):
    holders, pods = [], []
    for seed in range(6):
        _, info = env.reset(seed=seed)
        s = env.expert_state()
        assert not info["success"]
        assert s["lid_angle"][0] == pytest.approx(C.LID_OPEN, abs=0.03)
        holders.append(s["holder_pos"])
        pods.append(s["pod_pos"])
    pods, holders = np.array(pods), np.array(holders)
    np.testing.assert_allclose(holders, np.broadcast_to(holders[0], holders.shape), atol=1e-9)  # machine fixed
    centre = env.env.table_offset[:2] + np.array(C.POD_CENTRE)
    assert np.all(np.abs(pods[:, :2] - centre) <= C.POD_HALF_RANGE + 1e-6)
    assert np.ptp(pods[:, 0]) > 0.01 and np.ptp(pods[:, 1]) > 0.01
    np.testing.assert_allclose(pods[:, 2], env.env.table_offset[2] + C.POD_HALF_HEIGHT, atol=0.003)


def test_layout_and_bad_options():
    env = E.make("coffee", image_size=32, seed=0)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs) and set(obs["images"]) == {"front", "wrist"}
    assert obs["images"]["front"].shape == (32, 32, 3) and env.action_space.shape == (5,)
    img = obs["images"]["front"].astype(float)
    assert img.std() > 5 and img[-6:].mean() > img[:6].mean()  # upright, a scene
    env.close()
    with pytest.raises(GcrError, match="embodiment 'iiwa'"):
        E.make("coffee", embodiment="iiwa")
    with pytest.raises(GcrError, match="camera"):
        E.make("coffee", cameras=("top",))


def test_asset_ships_with_the_package():
    assert C.ASSET.is_file()
    from importlib.resources import files

    assert files("gcr.envs").joinpath("assets/coffee_machine.xml").is_file()


@pytest.mark.slow
def test_coffee_expert_and_near_misses():
    env = E.make("coffee", cameras=())
    ep = rollout(env, ScriptedPolicy("coffee", "expert"), 1000, CollectConfig(task="coffee", post_success_steps=2))
    assert ep.success and ep.step_success[-1]
    miss = ScriptedPolicy("coffee", "near_miss")
    for seed in range(1000, 1010):
        ep = rollout(env, miss, seed, CollectConfig(task="coffee"))
        if miss.mode == "lid_open":
            break
    assert miss.mode == "lid_open" and not ep.success
    s = env.expert_state()
    assert s["pod_in_holder"][0] and s["lid_angle"][0] > 1.0  # the pod went in; the lid stayed open
    env.close()
