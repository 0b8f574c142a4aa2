"""The envs' oracle potential: it rises along the scripted experts' successes, and its scene constants are the sims'."""

import numpy as np
import pytest
from scipy.stats import spearmanr

import gcr.envs as E
from gcr.data.collect import CollectConfig, rollout
from gcr.envs.experts import ScriptedPolicy
from gcr.errors import GcrError
from gcr.reward import oracle as O


def _phi_along(env, policy, seed):
    """Φ of every state of one scripted episode from the env, and again from the observations it returned."""
    seen = []

    def recording(method):
        def call(*args, **kw):
            out = method(*args, **kw)
            seen.append(env.oracle_potential())
            return out

        return call

    env.reset, env.step = recording(env.reset), recording(env.step)
    try:
        ep = rollout(env, policy, seed, CollectConfig(task=env.task.name, post_success_steps=5))
    finally:
        del env.reset, env.step
    from_obs = O.oracle_potential(env.task.name, ep.proprio, ep.privileged)
    return ep, np.array(seen, np.float32), from_obs


@pytest.mark.parametrize("task, seeds", [("pick_cube", (100, 101, 102)), ("lift", (100,))])
def test_the_potential_rises_along_expert_successes_and_not_along_near_misses(task, seeds):
    env = E.make(task, cameras=())
    try:
        for seed in seeds:
            ep, phi, from_obs = _phi_along(env, ScriptedPolicy(task, "expert"), seed)
            assert ep.success
            np.testing.assert_array_equal(phi, from_obs)  # the env's value is the one a stored frame gets
            rho = spearmanr(phi, np.arange(len(phi)))[0]
            assert rho > 0.8, (seed, rho, phi)
            assert phi[0] < 0.2 and phi[-1] > 0.95, (seed, phi)
            assert phi[1:][ep.step_success.astype(bool)].min() > 0.9  # wherever the task holds
            miss, miss_phi, _ = _phi_along(env, ScriptedPolicy(task, "near_miss"), seed)
            assert not miss.success and miss_phi[-1] < 0.3, miss_phi
    finally:
        env.close()


def test_the_scene_constants_are_the_simulators():
    lift = E.make("lift", cameras=())
    can = E.make("can", cameras=())
    stack = E.make("stack", cameras=())
    try:
        assert lift.env.table_offset[2] == stack.env.table_offset[2] == O.TABLE_Z
        e = can.env
        target = e.target_bin_placements[e.object_to_id["can"]]
        np.testing.assert_allclose(target[:2], O.CAN_TARGET)
        for x, y, z in ((0.11, 0.29, 0.85), (0.29, 0.52, 0.89), (0.09, 0.3, 0.85), (0.2, 0.4, 0.91)):
            inside = bool(np.all((np.array([x, y, z]) > O.CAN_BIN_LOW) & (np.array([x, y, z]) < O.CAN_BIN_HIGH)))
            assert inside == (not e.not_in_bin(np.array([x, y, z]), e.object_to_id["can"]))
        sizes = [stack.env.cubeA.size[2], stack.env.cubeB.size[2]]
        assert sum(sizes) == pytest.approx(O.STACK_DZ)
        # the object the potential reads is the one the sim names
        for env, key in ((lift, "cube_pos"), (can, "Can_pos"), (stack, "cubeA_pos")):
            env.reset(seed=0)
            obs = env.observe()
            sl = {"cube_pos": slice(0, 3), "Can_pos": slice(7, 10), "cubeA_pos": slice(0, 3)}[key]
            np.testing.assert_allclose(obs["privileged"][sl], env.expert_state()[key], atol=1e-6)
            np.testing.assert_allclose(obs["proprio"][:3], env.expert_state()["eef_pos"], atol=1e-6)
        np.testing.assert_allclose(stack.observe()["privileged"][7:10], stack.expert_state()["cubeB_pos"], atol=1e-6)
    finally:
        for env in (lift, can, stack):
            env.close()


def test_an_env_without_a_potential_says_which_have_one():
    env = E.make("square", cameras=())
    try:
        env.reset(seed=0)
        with pytest.raises(GcrError, match="the tasks with one are pick_cube, lift, lift_fixed, can, stack"):
            env.oracle_potential()
    finally:
        env.close()
