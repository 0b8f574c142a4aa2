import numpy as np
import pytest

from gcr.agents import MixedSampler, ObsSpec, ReplayBuffer, SACAgent, SACConfig, load_demonstrations
from gcr.data.episode import Episode
from gcr.data.hdf5 import DatasetWriter
from gcr.errors import GcrError

SPEC = ObsSpec(action_dim=4, proprio_dim=5, privileged_dim=3, cameras=("front",), image_size=16)


def episode(t: int, success_at: int | None, value: float, actions: bool = True) -> Episode:
    step_success = np.zeros(t, bool)
    if success_at is not None:
        step_success[success_at:] = True
    return Episode(
        images={"front": np.full((t + 1, 16, 16, 3), int(value), np.uint8)},
        task="pick_cube",
        kind="expert",
        success=success_at is not None,
        proprio=np.full((t + 1, 5), value, np.float32) + np.arange(t + 1)[:, None],
        privileged=np.zeros((t + 1, 3), np.float32),
        actions=np.full((t, 4), 1.5, np.float32) if actions else None,
        rewards=step_success.astype(np.float32) if actions else None,
        step_success=step_success if actions else None,
        control_hz=10.0,
    )


@pytest.fixture
def demo_file(tmp_path):
    path = tmp_path / "demos.hdf5"
    with DatasetWriter(path, task="pick_cube") as w:
        w.add(episode(12, 6, 10))
        w.add(episode(9, None, 50))  # a failure: skipped by default
        w.add(episode(10, 3, 100))
    return path


def test_load_demonstrations(demo_file):
    buf = load_demonstrations(demo_file, SPEC)
    assert buf.num_frames == 13 + 11 and len(buf) == 22
    b = buf.sample(500)
    assert set(np.unique(b["obs"]["images"]["front"][:, 0, 0, 0])) == {10, 100}
    assert np.abs(b["action"]).max() == 1.0  # clipped as the env clips
    np.testing.assert_array_equal(b["next_obs"]["proprio"][:, 0], b["obs"]["proprio"][:, 0] + 1)
    assert not b["terminated"].any() and b["reward"].max() == 1.0
    # cut at the first success, which becomes terminal (online env with end_on_success)
    cut = load_demonstrations(demo_file, SPEC, end_on_success=True)
    assert len(cut) == 7 + 4
    b = cut.sample(500)
    np.testing.assert_array_equal(b["terminated"], b["reward"] == 1.0)
    assert load_demonstrations(demo_file, SPEC, successful_only=False).num_frames == 13 + 10 + 11


def test_demos_without_actions_or_with_the_wrong_spec_fail_clearly(tmp_path, demo_file):
    path = tmp_path / "videos.hdf5"
    with DatasetWriter(path, task="pick_cube") as w:
        w.add(episode(8, 4, 10, actions=False))
    with pytest.raises(GcrError, match="has no actions.*gcr collect"):
        load_demonstrations(path, SPEC, successful_only=False)
    with pytest.raises(GcrError, match="proprio of size 5, the agent expects 18"):
        load_demonstrations(demo_file, ObsSpec(4, 18, 3, ("front",), 16))
    with pytest.raises(GcrError, match="camera 'wrist'"):
        load_demonstrations(demo_file, ObsSpec(4, 5, 3, ("wrist",), 16))
    with pytest.raises(GcrError, match="expects 84x84"):
        load_demonstrations(demo_file, ObsSpec(4, 5, 3, ("front",), 84))
    with pytest.raises(GcrError, match="no such file"):
        load_demonstrations(tmp_path / "none.hdf5", SPEC)


def test_every_critic_slice_is_half_online_half_demos(demo_file):
    demos = load_demonstrations(demo_file, SPEC)
    online = ReplayBuffer(SPEC, capacity=100, seed=0)
    obs = {
        "proprio": np.full((21, 5), -7.0, np.float32),
        "privileged": np.zeros((21, 3), np.float32),
        "images": {"front": np.full((21, 16, 16, 3), 7, np.uint8)},
    }
    online.add_episode(obs, np.zeros((20, 4)), np.zeros(20))
    sampler = MixedSampler(online, demos, 0.5)
    b = sampler.sample(batch_size=10, utd=4)
    assert len(b["action"]) == 40 and b["obs"]["images"]["front"].shape == (40, 16, 16, 3)
    from_demo = b["obs"]["images"]["front"][:, 0, 0, 0] != 7
    np.testing.assert_array_equal(from_demo, b["demo"])
    for i in range(4):  # each of the agent's utd slices keeps the mix
        assert b["demo"][i * 10 : (i + 1) * 10].sum() == 5
    # the agent trains on the mixed batch as it is
    agent = SACAgent(SPEC, SACConfig.preset("rlpd_drq", hidden_dims=(16,), batch_size=10, utd=4, image_features=4))
    assert agent.update(b)["skipped"] == 0.0
    with pytest.raises(GcrError, match="demo_fraction"):
        MixedSampler(online, demos, 0.0)
    with pytest.raises(GcrError, match="different specs"):
        MixedSampler(ReplayBuffer(ObsSpec(4, 5, 3), 10), demos)


def _online_with_interventions(n_policy: int, n_operator: int) -> ReplayBuffer:
    online = ReplayBuffer(SPEC, capacity=200, seed=0)
    for i in range(n_policy + n_operator):
        intervened = i >= n_policy
        value = 200 if intervened else 7  # image value tells the source apart
        obs = {
            "proprio": np.full(5, i, np.float32),
            "privileged": np.zeros(3, np.float32),
            "images": {"front": np.full((16, 16, 3), value, np.uint8)},
        }
        nxt = {**obs, "proprio": np.full(5, i + 1, np.float32)}
        online.add(obs, np.zeros(4), 0.0, nxt, False, False, intervened=intervened, stream=int(intervened))
    return online


def test_intervened_transitions_are_drawn_on_the_demo_side_in_proportion(demo_file):
    demos = load_demonstrations(demo_file, SPEC)  # 22 transitions, image values 10 and 100
    online = _online_with_interventions(60, 22)
    sampler = MixedSampler(online, demos, 0.5, interventions_to_demos=True, seed=0)
    b = sampler.sample(batch_size=100, utd=4)
    value = b["obs"]["images"]["front"][:, 0, 0, 0]
    demo_side = b["demo"]
    for i in range(4):  # the 50/50 split per critic slice is kept
        assert demo_side[i * 100 : (i + 1) * 100].sum() == 50
    np.testing.assert_array_equal(b["intervened"], value == 200)
    # demo side: 22 demo + 22 intervened transitions, drawn uniformly over both
    frac = (value[demo_side] == 200).mean()
    assert 0.38 < frac < 0.62, frac
    assert set(np.unique(value[demo_side])) == {10, 100, 200}
    # online side: everything in the online buffer, the intervened steps included (22 of 82)
    assert set(np.unique(value[~demo_side])) == {7, 200}
    # the agent trains on it as it is
    agent = SACAgent(SPEC, SACConfig.preset("rlpd_drq", hidden_dims=(16,), batch_size=100, utd=4, image_features=4))
    assert agent.update(b)["skipped"] == 0.0

    # Without the option, or before any intervention, the demo side is the demos only, and the
    # draws are exactly those of a sampler without it.
    off = MixedSampler(_online_with_interventions(60, 22), load_demonstrations(demo_file, SPEC, seed=1), 0.5)
    assert not (off.sample(100, 2)["obs"]["images"]["front"][:, 0, 0, 0][off.sample(100, 2)["demo"]] == 200).any()
    plain = MixedSampler(_online_with_interventions(60, 0), load_demonstrations(demo_file, SPEC, seed=1), 0.5)
    hil = MixedSampler(
        _online_with_interventions(60, 0),
        load_demonstrations(demo_file, SPEC, seed=1),
        0.5,
        interventions_to_demos=True,
        seed=5,
    )
    x, y = plain.sample(32, 2), hil.sample(32, 2)
    for k in ("ids", "action", "demo"):
        np.testing.assert_array_equal(x[k], y[k])
