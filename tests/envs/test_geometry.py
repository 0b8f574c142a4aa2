"""env.geometry "lean": pick_cube's meshes simplified for drawing only; the physics and the view stay the same."""

import numpy as np
import pytest

from gcr.config import TrainConfig
from gcr.data.collect import CollectConfig, collect
from gcr.envs import EnvConfig, get_spec, make
from gcr.envs.render import lean_render_model
from gcr.errors import GcrError


def _rollout(geometry: str, steps: int = 30):
    env = make("pick_cube", cameras=("front",), image_size=48, geometry=geometry, seed=0)
    obs, _ = env.reset(seed=3)
    rng = np.random.default_rng(0)
    frames, states = [obs["images"]["front"]], [np.concatenate([obs["proprio"], obs["privileged"]])]
    for _ in range(steps):
        obs, *_ = env.step(rng.uniform(-1, 1, env.task.action_dim).astype(np.float32))
        frames.append(obs["images"]["front"])
        states.append(np.concatenate([obs["proprio"], obs["privileged"]]))
    model = env.model
    env.close()
    return np.stack(frames), np.stack(states), model


def test_lean_geometry_draws_the_same_scene_with_a_fraction_of_the_faces_and_leaves_the_physics_alone():
    visual_frames, visual_states, model = _rollout("visual")
    lean_frames, lean_states, _ = _rollout("lean")
    assert np.array_equal(visual_states, lean_states)  # a drawing-only copy: the dynamics are bit for bit the same
    diff = np.abs(visual_frames.astype(int) - lean_frames.astype(int))
    assert diff.mean() < 3.0, diff.mean()  # grey levels; a cracked mesh (unwelded soup) gave 16
    assert (diff.max(-1) > 32).mean() < 0.03
    lean = lean_render_model(model)
    assert lean.mesh_facenum.sum() < 0.35 * model.mesh_facenum.sum()
    assert int(model.mesh_facenum.max()) == 34248  # the physics model keeps its meshes
    # The lean env above decimated these meshes already: this copy reused them, and is the same as a fresh one.
    from gcr.envs.render import _simplified

    hits = _simplified.cache_info().hits
    again = lean_render_model(model)
    assert _simplified.cache_info().hits > hits
    for name in ("mesh_vert", "mesh_face", "mesh_normal", "mesh_facenum", "mesh_vertnum"):
        assert np.array_equal(getattr(again, name), getattr(lean, name)), name


def test_lean_geometry_is_for_the_meshes_gcr_draws_itself():
    EnvConfig(geometry="lean").validate(get_spec("pick_cube"))
    with pytest.raises(GcrError, match="drawn by robosuite: use 'visual' or 'collision'"):
        EnvConfig(geometry="lean").validate(get_spec("lift"))
    with pytest.raises(GcrError, match="unknown geometry 'low'"):
        EnvConfig(geometry="low").validate(get_spec("pick_cube"))


def test_a_run_refuses_videos_drawn_with_another_geometry(tmp_path):
    env = EnvConfig(image_size=32, cameras=("front",), seed=0, episode_length=10, geometry="lean")
    path = str(tmp_path / "lean.hdf5")
    collect(CollectConfig(task="pick_cube", expert=0, random=1, env=env, post_success_steps=None), path, progress=False)

    def cfg(geometry):
        c = TrainConfig.preset("pick_cube", cpu=True, reward="gcr", agent="sac", videos=(path,))
        c.update(env={"image_size": 32, "geometry": geometry})
        return c

    cfg("lean").validate()
    with pytest.raises(GcrError, match="drawn with geometry 'lean', but this run draws 'visual'") as e:
        cfg("visual").validate()
    assert "gcr collect ... --geometry visual" in str(e.value)
    assert cfg("lean").env_options()["geometry"] == "lean"
