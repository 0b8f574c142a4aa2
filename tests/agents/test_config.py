import pytest

from gcr.agents import ObsSpec, SACConfig
from gcr.errors import GcrError


def test_defaults_are_the_papers_table():
    c = SACConfig()
    assert (c.num_critics, c.critic_subsample, c.discount, c.init_temperature) == (10, 2, 0.96, 1e-2)
    assert (c.actor_lr, c.critic_lr, c.temperature_lr, c.tau) == (3e-4, 3e-4, 3e-4, 5e-3)
    assert (c.batch_size, c.utd, c.random_steps, c.buffer_capacity) == (256, 4, 1000, 200_000)
    assert c.hidden_dims == (256, 256) and c.observation == "state" and c.reward == "sparse"
    assert c.target_entropy_for(4) == -2.0 and c.replace(target_entropy=-1.0).target_entropy_for(4) == -1.0


def test_presets_and_round_trip():
    assert SACConfig.preset("drq").observation == "pixels"
    import torch

    assert SACConfig.preset("auto").observation == ("pixels" if torch.cuda.is_available() else "state")
    assert SACConfig.preset("rlpd").demo_fraction == 0.5 and SACConfig.preset("rlpd").observation == "state"
    c = SACConfig.preset("rlpd_drq", num_critics=2, reward="shaped")
    assert SACConfig.from_dict(c.to_dict()) == c
    with pytest.raises(GcrError, match="unknown preset"):
        SACConfig.preset("ppo")
    spec = ObsSpec(4, 18, 10, ("front",), 64)
    assert ObsSpec.from_dict(spec.to_dict()) == spec


def test_bad_settings_name_the_field():
    with pytest.raises(GcrError, match="critic_subsample"):
        SACConfig(num_critics=2, critic_subsample=3)
    with pytest.raises(GcrError, match="discount"):
        SACConfig(discount=1.5)
    with pytest.raises(GcrError, match="observation"):
        SACConfig(observation="lidar")
    with pytest.raises(GcrError, match="unknown SACConfig field"):
        SACConfig.from_dict({"num_critic": 3})
    with pytest.raises(GcrError, match="twice"):
        ObsSpec(4, 3, cameras=("front", "front"))


def test_spec_from_env():
    import gcr.envs as E

    env = E.make("pick_cube", cameras=())
    s = ObsSpec.from_env(env, "state")
    assert (s.action_dim, s.proprio_dim, s.privileged_dim, s.cameras) == (4, 18, 10, ())
    with pytest.raises(GcrError, match="cameras"):
        ObsSpec.from_env(env, "pixels")
    env.close()
