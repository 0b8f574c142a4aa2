"""Scripted experts succeed; scripted failures do not."""

import numpy as np
import pytest

import gcr.envs as E
from gcr.data.collect import CollectConfig, rollout
from gcr.envs.experts import ScriptedPolicy
from gcr.errors import GcrError


@pytest.mark.slow
@pytest.mark.parametrize("task,seeds", [("pick_cube", 3), ("lift", 2), ("can", 2), ("stack", 2)])
def test_expert_succeeds(task, seeds):
    env = E.make(task, cameras=())
    policy = ScriptedPolicy(task, "expert")
    cfg = CollectConfig(task=task, post_success_steps=0)
    results = [rollout(env, policy, 100 + s, cfg) for s in range(seeds)]
    env.close()
    assert all(ep.success for ep in results)
    # Noise makes demos differ.
    assert not np.allclose(results[0].actions[:5], results[1].actions[:5])


def test_lift_fixed_holds_the_hand_and_its_expert_lifts_the_cube_without_turning_it():
    """lift_fixed (lift with the rotation held): 4 action dimensions, random actions move the hand but do not
    turn it (the same actions turn lift's), and the scripted expert still lifts the cube."""
    turned = {}
    for task, dim in (("lift_fixed", 4), ("lift", 7)):
        env = E.make(task, cameras=())
        assert env.action_space.shape == (dim,)
        env.reset(seed=4)
        yaw0 = float(env.expert_state()["eef_yaw"][0])
        rng = np.random.default_rng(0)
        for _ in range(20):
            env.step(rng.uniform(-1, 1, dim))
        turned[task] = abs(np.angle(np.exp(1j * (float(env.expert_state()["eef_yaw"][0]) - yaw0))))
        if task == "lift_fixed":
            ep = rollout(env, ScriptedPolicy(task, "expert"), 3, CollectConfig(task=task, post_success_steps=0))
            assert ep.success and ep.actions.shape[1] == 4
        env.close()
    assert turned["lift_fixed"] < 0.05 < turned["lift"], turned


@pytest.mark.slow
def test_iiwa_square_expert_puts_the_nut_on_the_peg_without_running_off():
    # Seed 1001 lowered the nut onto the peg's top, where it stuck: the hand then chased a
    # hand-to-nut offset that kept changing and walked 0.8 m away. Seed 1008's carry turn drove
    # the last wrist joint to its limit, where the arm stopped following the controller.
    env = E.make("square", embodiment="iiwa", cameras=())
    policy = ScriptedPolicy("square", "expert")
    eps = [rollout(env, policy, seed, CollectConfig(task="square", post_success_steps=0)) for seed in (1001, 1008)]
    env.close()
    for ep in eps:
        assert ep.success, ep.meta
        hand = ep.proprio[:, :3]
        assert np.abs(hand[:, 1]).max() < 0.35 and hand[:, 0].max() < 0.35  # over the table throughout


@pytest.mark.slow
def test_pick_cube_expert_still_holds_the_cube_when_the_episode_ends():
    # Seeds 202 and 206 pause at the top of the lift; the expert used to open the hand there and
    # drop the cube ten steps after success, so the demo's last frames showed a failure.
    env = E.make("pick_cube", cameras=())
    policy = ScriptedPolicy("pick_cube", "expert")
    eps = [rollout(env, policy, seed, CollectConfig(task="pick_cube", post_success_steps=10)) for seed in (202, 206)]
    env.close()
    for ep in eps:
        assert ep.success and ep.step_success[-1] and ep.meta["final_success"]
        assert ep.privileged[-1][2] > 0.1  # cube still up


def test_expert_keeps_the_hand_closed_through_a_pause_while_holding():
    env = E.make("pick_cube", cameras=())
    policy = ScriptedPolicy("pick_cube", "expert", action_noise=0.0)
    env.reset(seed=0)
    policy.reset(env, np.random.default_rng(0))
    for phase, gripper in (("hold", 1.0), ("lift", 1.0), ("approach", -1.0), ("retreat", -1.0)):
        policy.phase, policy.pause, policy.release_pos = phase, 2, env.expert_state()["eef_pos"]
        assert policy.act(env)[-1] == gripper, phase
    env.close()


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["near_miss", "random"])
def test_failures_fail(kind):
    env = E.make("pick_cube", cameras=())
    policy = ScriptedPolicy("pick_cube", kind)
    ep = rollout(env, policy, 7, CollectConfig(task="pick_cube"))
    env.close()
    assert not ep.success and not ep.step_success.any() and ep.rewards.sum() == 0
    if kind == "near_miss":
        # The hand ends where a successful lift ends: high above the table, cube left behind.
        tcp, cube_above_hand = ep.proprio[-1][:3], ep.privileged[-1][7:10]
        assert tcp[2] > 0.12 and np.linalg.norm(cube_above_hand) > 0.05


def test_unknown_policy():
    with pytest.raises(GcrError, match="no scripted expert"):
        ScriptedPolicy("nonexistent", "expert")
    with pytest.raises(GcrError, match="policy kind"):
        ScriptedPolicy("lift", "perfect")
