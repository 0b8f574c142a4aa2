"""The observation/action contract of every task, success agreement, and bad options."""

import os
import subprocess
import sys

import numpy as np
import pytest

import gcr.envs as E
from gcr.envs.experts import ScriptedPolicy
from gcr.errors import GcrError

ALL_TASKS = ["pick_cube", "lift", "can", "square", "stack", "coffee"]


@pytest.fixture(scope="module", params=ALL_TASKS)
def env(request):
    e = E.make(request.param, image_size=48, episode_length=6, seed=0)
    yield e
    e.close()


def test_registry_lists_the_paper_tasks():
    assert set(ALL_TASKS) <= set(E.TASKS)
    assert E.TASKS["pick_cube"].episode_length == 100
    assert {E.TASKS[t].episode_length for t in ("lift", "can", "square")} == {400}
    assert E.TASKS["stack"].episode_length == E.TASKS["coffee"].episode_length == 800
    assert E.TASKS["can"].rotation == "fixed" and E.TASKS["lift"].rotation == "free"
    assert E.TASKS["square"].rotation == "yaw"


def test_contract(env):
    obs, info = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    assert set(obs["images"]) == {"front", "wrist"}
    for img in obs["images"].values():
        assert img.dtype == np.uint8 and img.shape == (48, 48, 3)
        assert img.flags["C_CONTIGUOUS"]
    assert obs["proprio"].dtype == np.float32 and obs["privileged"].dtype == np.float32
    assert info["success"] is False
    assert env.action_space.shape == (env.task.action_dim,)
    assert np.all(env.action_space.low == -1) and np.all(env.action_space.high == 1)
    rewards = []
    for t in range(6):
        obs, reward, terminated, truncated, info = env.step(np.zeros(env.task.action_dim))
        assert env.observation_space.contains(obs)
        rewards.append(reward)
        assert not terminated
        assert truncated == (t == 5), "episodes have a fixed length"
    assert set(rewards) <= {0.0, 1.0}
    with pytest.raises(GcrError, match="reset"):
        env.step(np.zeros(env.task.action_dim))


def test_images_are_upright(env):
    # The shoulder camera looks down at a table/floor: the bottom of an upright frame is the
    # well-lit surface, the top the darker background.
    obs, _ = env.reset(seed=0)
    img = obs["images"]["front"].astype(float)
    assert img[-12:].mean() > img[:12].mean()


def test_seed_makes_reset_repeatable(env):
    a, _ = env.reset(seed=11)
    b, _ = env.reset(seed=11)
    c, _ = env.reset(seed=12)
    np.testing.assert_allclose(a["privileged"], b["privileged"])
    assert not np.allclose(a["privileged"][:3], c["privileged"][:3])


def test_bad_actions_are_named(env):
    env.reset(seed=0)
    with pytest.raises(GcrError, match="shape"):
        env.step(np.zeros(env.task.action_dim + 1))
    with pytest.raises(GcrError, match="NaN"):
        env.step(np.full(env.task.action_dim, np.nan))


@pytest.mark.parametrize("task", ["pick_cube", "lift"])
def test_success_agrees_with_simulator_every_step(task):
    """Our flag vs the simulator's own check (gym-hil `succeed`, robosuite `_check_success`)."""
    env = E.make(task, cameras=(), seed=0)
    policy = ScriptedPolicy(task, "expert")
    env.reset(seed=5)
    policy.reset(env, np.random.default_rng(5))
    flags = []
    for _ in range(80):
        _, reward, _, _, info = env.step(policy.act(env))
        flags.append(info["success"])
        assert reward == float(info["success"])
        if task == "pick_cube":
            s = env.expert_state()
            lifted = s["cube_pos"][2] - s["cube_z_init"][0] > 0.1
            assert info["success"] == lifted
        else:
            assert info["success"] == bool(env.env._check_success()) == (env.sim_reward > 0)
    assert not flags[0] and any(flags), "the rollout must cover both outcomes"
    env.close()


def test_end_on_success_terminates():
    env = E.make("pick_cube", cameras=(), end_on_success=True)
    policy = ScriptedPolicy("pick_cube", "expert")
    env.reset(seed=1)
    policy.reset(env, np.random.default_rng(1))
    for _ in range(100):
        _, reward, terminated, truncated, info = env.step(policy.act(env))
        if terminated:
            break
    assert terminated and info["success"] and reward == 1.0 and not truncated


def test_only_requested_cameras_are_rendered():
    env = E.make("lift", cameras=("front",), image_size=32)
    obs, _ = env.reset(seed=0)
    assert list(obs["images"]) == ["front"]
    env.close()
    env = E.make("pick_cube", cameras=())
    obs, _ = env.reset(seed=0)
    assert obs["images"] == {}


def test_collision_geometry_and_stock_render_differ_from_fast_visual():
    frames = {}
    for key, opts in {"fast": {}, "stock": {"fast_render": False}, "collision": {"geometry": "collision"}}.items():
        env = E.make("pick_cube", cameras=("front",), image_size=48, **opts)
        obs, _ = env.reset(seed=2)
        frames[key] = obs["images"]["front"].astype(int)
        env.close()
    assert np.abs(frames["fast"] - frames["collision"]).mean() > 1.0
    # Stock and fast draw the same scene; only lighting effects differ.
    assert np.abs(frames["fast"] - frames["stock"]).mean() < 40


@pytest.mark.parametrize("task", ["lift", "square"])
def test_iiwa_embodiment(task):
    env = E.make(task, embodiment="iiwa", cameras=(), seed=0)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert "IIWA" in type(env.env.robots[0].robot_model).__name__.upper()
    env.close()


def test_unknown_task_and_options():
    with pytest.raises(GcrError, match="unknown task 'lfit'.*lift"):
        E.make("lfit")
    with pytest.raises(GcrError, match="unknown option"):
        E.make("lift", imagesize=84)
    with pytest.raises(GcrError, match="camera"):
        E.make("pick_cube", cameras=("top",))
    with pytest.raises(GcrError, match="embodiment"):
        E.make("pick_cube", embodiment="iiwa")


def test_no_renderer_is_a_clear_error(monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "disable")
    with pytest.raises(GcrError, match="no OpenGL backend.*apt-get install"):
        E.make("pick_cube")
    env = E.make("pick_cube", cameras=())  # physics only still works
    env.reset(seed=0)
    env.close()


def test_mujoco_imported_first_is_a_clear_error():
    code = (
        "import os; os.environ.pop('MUJOCO_GL', None); os.environ.pop('DISPLAY', None)\n"
        "import mujoco\nimport gcr.envs as E\nfrom gcr.errors import GcrError\n"
        "try:\n    E.make('pick_cube')\nexcept GcrError as e:\n    print('GCRERROR', e)\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY")}
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env)
    assert "GCRERROR" in res.stdout and "import gcr.envs before mujoco" in res.stdout, res.stdout + res.stderr


def test_gl_probe_reports_missing_backend(monkeypatch):
    from gcr.envs import gl

    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.setattr(gl, "_probe", lambda backend, timeout=60.0: False)
    monkeypatch.setattr(gl, "_mujoco_imported", lambda: False)
    with pytest.raises(GcrError, match="no OpenGL backend renders"):
        gl.setup_gl(required=True)


def _front(env, seed=0):
    obs, _ = env.reset(seed=seed)
    return obs["images"]["front"]


def test_frames_survive_other_envs_closing_and_interleaving():
    """GL resources of one env must never leak into another's (robosuite binds its context once)."""
    solo = {}
    for task in ("lift", "can"):
        env = E.make(task, cameras=("front",), image_size=32)
        solo[task] = _front(env)
        env.close()  # the next env is built after this one is freed
    assert solo["lift"].std() > 5 and solo["can"].std() > 5, "frames must show a scene, not a blank buffer"
    lift = E.make("lift", cameras=("front",), image_size=32)
    can = E.make("can", cameras=("front",), image_size=32)
    cube = E.make("pick_cube", cameras=("front",), image_size=32)

    def same(a, b):  # a leaked buffer shows up as a black/noise frame, ~100 levels off
        return np.mean(a != b) < 0.01 and np.abs(a.astype(int) - b).mean() < 1.0

    for _ in range(2):  # interleaved renders, three live contexts
        assert same(_front(lift), solo["lift"])
        assert same(_front(can), solo["can"])
        _front(cube)
    for env in (lift, can, cube):
        env.close()


@pytest.mark.parametrize("task", ["can", "square"])
def test_object_state_is_fresh_after_reset(task):
    # robosuite's own reset() reports a zero object-state for these tasks.
    env = E.make(task, cameras=())
    obs, _ = env.reset(seed=4)
    np.testing.assert_allclose(
        obs["privileged"], env.env._get_observations(force_update=True)["object-state"], rtol=1e-6
    )
    assert np.abs(obs["privileged"]).max() > 0.01
    env.close()
