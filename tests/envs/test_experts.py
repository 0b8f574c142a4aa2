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
