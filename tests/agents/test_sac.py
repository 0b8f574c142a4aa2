import numpy as np
import pytest
import torch

from gcr.agents import NonFiniteBatchWarning, SACAgent, SACConfig
from gcr.errors import GcrError
from gcr.reward.shaping import ShapingConfig, shaped_reward

SMALL = dict(hidden_dims=(32, 32), batch_size=16, utd=2)


def params(*modules):
    return torch.cat([p.detach().flatten().clone() for m in modules for p in m.parameters()])


def test_act_and_update_shapes_and_dtypes(state_spec, obs_factory, batch_factory):
    agent = SACAgent(state_spec, SACConfig(**SMALL), seed=0)
    a = agent.act(obs_factory(state_spec, 0.3))
    assert a.shape == (4,) and a.dtype == np.float32 and np.abs(a).max() <= 1
    a = agent.act(obs_factory(state_spec, 0.3, batch=7), deterministic=True)
    assert a.shape == (7, 4) and a.dtype == np.float32
    info = agent.update(batch_factory(state_spec, agent.sample_size))
    assert info["skipped"] == 0.0 and all(isinstance(v, float) for v in info.values())
    assert {"critic_loss", "actor_loss", "entropy", "temperature", "q_mean"} <= set(info)
    assert (agent.critic_updates, agent.actor_updates) == (2, 1)
    with pytest.raises(GcrError, match="utd=2"):
        agent.update(batch_factory(state_spec, 33))
    with torch.no_grad():
        q = agent.critic(agent.encoder(agent.prepare_batch(batch_factory(state_spec, 5))["obs"]), torch.zeros(5, 4))
    assert q.shape == (10, 5) and q.dtype == torch.float32


def test_random_start_steps_then_policy(state_spec, obs_factory):
    agent = SACAgent(state_spec, SACConfig(**SMALL, random_steps=10), seed=0)
    o = obs_factory(state_spec, 0.0)
    early = np.stack([agent.explore(o, t) for t in range(10)])
    assert early.std(0).min() > 0.2  # uniform in [-1, 1], whatever the policy says
    late = agent.explore(o, 10)
    assert late.shape == (4,) and np.abs(late).max() <= 1


def test_target_is_the_min_of_two_distinct_critics(state_spec, batch_factory):
    agent = SACAgent(state_spec, SACConfig(**SMALL, num_critics=10, critic_subsample=2), seed=0)
    last = agent.target_critic.net[-1]
    with torch.no_grad():  # member i outputs the constant i
        last.weight.zero_()
        last.bias.copy_(torch.arange(10.0).view(10, 1, 1))
    batch = batch_factory(state_spec, 4)
    batch["reward"][:] = 0.0
    batch["terminated"][:] = False
    b = agent.prepare_batch(batch)
    draws = []
    for _ in range(3000):
        target = agent.target_q(b)
        members = agent.last_target_members
        assert len(members) == 2 and members[0] != members[1]
        torch.testing.assert_close(target, torch.full((4,), 0.96 * min(members)))
        draws.append(min(members))
    counts = np.bincount(draws, minlength=10)
    assert counts[9] == 0  # the largest value needs the same critic twice: never drawn
    # P(min = k) = (9 - k) / 45 for two distinct members of ten
    np.testing.assert_allclose(counts / 3000, (9 - np.arange(10)) / 45, atol=0.03)


def test_critic_loss_falls_on_a_fixed_batch(state_spec, batch_factory):
    # lr 3e-3 (not 3e-4) so that the ×10 sparse targets are fitted in a test's time
    agent = SACAgent(state_spec, SACConfig(**SMALL, critic_lr=3e-3), seed=0)
    batch = batch_factory(state_spec, 64, seed=1)
    losses = [agent.update_critic(batch)["critic_loss"] for _ in range(150)]
    assert losses[-1] < 0.05 * losses[0]
    assert np.mean(losses[50:100]) < np.mean(losses[:50])


def test_temperature_moves_toward_the_target_entropy(state_spec, batch_factory):
    batch = batch_factory(state_spec, 32)
    for target, direction in ((50.0, 1), (-50.0, -1)):  # entropy far below / above the target
        agent = SACAgent(state_spec, SACConfig(**SMALL, target_entropy=target), seed=0)
        before = agent.temperature
        for _ in range(20):
            info = agent.update_actor(batch)
        assert np.sign(agent.temperature - before) == direction
        assert np.sign(target - info["entropy"]) == direction
    # with the default target (-|A|/2) the sign of the change follows entropy - target
    agent = SACAgent(state_spec, SACConfig(**SMALL), seed=0)
    info, before = agent.update_actor(batch), agent.temperature
    info = agent.update_actor(batch)
    assert np.sign(agent.temperature - before) == np.sign(agent.target_entropy - info["entropy"])


def test_the_learner_composes_the_shaped_reward(state_spec, batch_factory):
    batch = batch_factory(state_spec, 8)
    shaping = ShapingConfig(extrinsic_scale=10.0, intrinsic_scale=10.0)
    shaped = SACAgent(state_spec, SACConfig(**SMALL, reward="shaped", shaping=shaping, discount=0.0), seed=0)
    b = shaped.prepare_batch(batch)
    want = shaped_reward(batch["reward"], batch["phi"], batch["phi_next"], shaping)
    np.testing.assert_allclose(b["reward"].numpy(), want, rtol=1e-6)
    np.testing.assert_allclose(shaped.target_q(b).numpy(), want, rtol=1e-6)  # discount 0: target = R'
    sparse = SACAgent(state_spec, SACConfig(**SMALL), seed=0)
    np.testing.assert_allclose(sparse.prepare_batch(batch)["reward"].numpy(), 10 * batch["reward"])
    del batch["phi"]
    with pytest.raises(GcrError, match="require_phi"):
        shaped.prepare_batch(batch)
    # an unlabelled Φ (NaN) is a skipped batch, not a corrupted critic
    batch = batch_factory(state_spec, shaped.sample_size)
    batch["phi"][3] = np.nan
    with pytest.warns(NonFiniteBatchWarning):
        assert shaped.update(batch)["skipped"] == 1.0


def test_airl_labels_two_channels_per_frame_compose_f(state_spec, batch_factory):
    batch = batch_factory(state_spec, 6)
    rng = np.random.default_rng(1)
    batch["phi"], batch["phi_next"] = (
        rng.normal(size=(6, 2)).astype(np.float32),
        rng.normal(size=(6, 2)).astype(np.float32),
    )
    shaping = ShapingConfig("airl", intrinsic_scale=1.0, gamma=0.96)
    agent = SACAgent(state_spec, SACConfig(**SMALL, reward="shaped", shaping=shaping), seed=0)
    g, h, h1 = batch["phi"][:, 0], batch["phi"][:, 1], batch["phi_next"][:, 1]
    np.testing.assert_allclose(
        agent.prepare_batch(batch)["reward"].numpy(), 10 * batch["reward"] + g + 0.96 * h1 - h, rtol=1e-5
    )


def test_nonfinite_batches_are_skipped_counted_and_change_nothing(state_spec, batch_factory):
    agent = SACAgent(state_spec, SACConfig(**SMALL), seed=0)
    before = params(agent.actor, agent.critic, agent.target_critic)
    alpha = agent.temperature
    for i, (key, sub) in enumerate(
        (("action", None), ("reward", None), ("obs", "proprio"), ("next_obs", "privileged"))
    ):
        batch = batch_factory(state_spec, agent.sample_size)
        arr = batch[key] if sub is None else batch[key][sub]
        arr.reshape(-1)[5] = np.inf if i % 2 else np.nan
        with pytest.warns(NonFiniteBatchWarning, match=f"{i + 1} skipped so far"):
            assert agent.update(batch) == {"skipped": 1.0}
    assert agent.skipped_batches == 4 and agent.critic_updates == 0
    assert torch.equal(before, params(agent.actor, agent.critic, agent.target_critic)) and agent.temperature == alpha
    # a loss that blows up is also skipped before any optimizer step
    with torch.no_grad():
        agent.critic.net[-1].bias.fill_(float("inf"))
    with pytest.warns(NonFiniteBatchWarning, match="critic loss"):
        assert agent.update_critic(batch_factory(state_spec, 16))["skipped"] == 1.0


def test_bad_shapes_are_named(state_spec, obs_factory, batch_factory):
    agent = SACAgent(state_spec, SACConfig(**SMALL), seed=0)
    with pytest.raises(GcrError, match=r"proprio has shape \(6,\)"):
        agent.act({"proprio": np.zeros(6), "privileged": np.zeros(3)})
    with pytest.raises(GcrError, match="no 'privileged'"):
        agent.act({"proprio": np.zeros(5)})
    batch = batch_factory(state_spec, agent.sample_size)
    batch["action"] = batch["action"][:, :3]
    with pytest.raises(GcrError, match="action has shape"):
        agent.update(batch)
    batch = batch_factory(state_spec, agent.sample_size)
    batch["next_obs"] = {k: v[:-1] for k, v in batch["next_obs"].items() if k != "images"}
    with pytest.raises(GcrError, match="lengths"):
        agent.update(batch)
    with pytest.raises(GcrError, match="NaN"):
        agent.act({"proprio": np.full(5, np.nan), "privileged": np.zeros(3)})


def test_same_seed_same_run(state_spec, batch_factory):
    runs = []
    for _ in range(2):
        agent = SACAgent(state_spec, SACConfig(**SMALL), seed=7)
        for i in range(3):
            agent.update(batch_factory(state_spec, agent.sample_size, seed=i))
        runs.append(params(agent.actor, agent.critic, agent.target_critic))
    assert torch.equal(runs[0], runs[1])
    other = SACAgent(state_spec, SACConfig(**SMALL), seed=8)
    assert not torch.equal(params(other.actor), params(SACAgent(state_spec, SACConfig(**SMALL), seed=7).actor))


def test_save_load_reproduces_actions_and_training(tmp_path, state_spec, obs_factory, batch_factory):
    agent = SACAgent(state_spec, SACConfig(**SMALL), seed=0)
    for i in range(3):
        agent.update(batch_factory(state_spec, agent.sample_size, seed=i))
    path = agent.save(tmp_path / "agent")
    assert path.suffix == ".safetensors" and path.with_suffix(".json").exists()
    back = SACAgent.load(path)
    obs = obs_factory(state_spec, 0.2, batch=5)
    np.testing.assert_array_equal(agent.act(obs, deterministic=True), back.act(obs, deterministic=True))
    np.testing.assert_array_equal(agent.act(obs), back.act(obs))  # the noise RNG is restored too
    assert back.temperature == agent.temperature and back.config == agent.config
    assert (back.critic_updates, back.actor_updates) == (6, 3)
    # optimizer moments and targets came back: one more update gives identical weights
    batch = batch_factory(state_spec, agent.sample_size, seed=9)
    agent.update(batch)
    back.update(batch)
    assert torch.equal(
        params(agent.actor, agent.critic, agent.target_critic), params(back.actor, back.critic, back.target_critic)
    )
    assert agent.temperature == back.temperature
    path.with_suffix(".json").unlink()
    with pytest.raises(GcrError, match="missing"):
        SACAgent.load(path)


def test_policy_weights_copy_to_an_acting_agent(state_spec, obs_factory, batch_factory):
    learner = SACAgent(state_spec, SACConfig(**SMALL), seed=0)
    actor = SACAgent(state_spec, SACConfig(**SMALL), seed=1)
    learner.update(batch_factory(state_spec, learner.sample_size))
    actor.load_policy_state_dict(learner.policy_state_dict())
    o = obs_factory(state_spec, 0.5)
    np.testing.assert_array_equal(actor.act(o, deterministic=True), learner.act(o, deterministic=True))


def test_drq_shapes_augmentation_and_encoder_trained_only_by_the_critic(pixel_spec, obs_factory, batch_factory):
    cfg = SACConfig.preset("drq", **SMALL, image_features=8)
    agent = SACAgent(pixel_spec, cfg, seed=0)
    assert set(agent.encoder.backbones) == {"front", "wrist"}
    a = agent.act(obs_factory(pixel_spec, 3))
    assert a.shape == (3,)
    batch = batch_factory(pixel_spec, agent.sample_size)
    enc0 = params(agent.encoder)
    agent.update_actor(batch)
    assert torch.equal(enc0, params(agent.encoder))  # the actor's loss never reaches the encoder
    info = agent.update(batch)
    assert info["skipped"] == 0.0 and not torch.equal(enc0, params(agent.encoder))
    # augmentation is applied to obs and next_obs alike and keeps their shapes
    b = agent.prepare_batch(batch)
    aug = agent._augment(b["next_obs"])
    assert aug["images"]["front"].shape == b["next_obs"]["images"]["front"].shape
    assert not torch.equal(aug["images"]["front"], b["next_obs"]["images"]["front"])
    assert agent.encoder(aug).shape == (len(batch["action"]), 2 * 8 + pixel_spec.proprio_dim)


def test_drq_save_load(tmp_path, pixel_spec, obs_factory, batch_factory):
    agent = SACAgent(pixel_spec, SACConfig.preset("drq", **SMALL, image_features=8), seed=0)
    agent.update(batch_factory(pixel_spec, agent.sample_size))
    back = SACAgent.load(agent.save(tmp_path / "drq"))
    o = obs_factory(pixel_spec, 9, batch=2)
    np.testing.assert_array_equal(agent.act(o, deterministic=True), back.act(o, deterministic=True))


def test_device_argument(state_spec):
    assert SACAgent(state_spec, SACConfig(**SMALL), device="cpu").device.type == "cpu"
    if not torch.cuda.is_available():
        with pytest.raises(GcrError, match="CUDA"):
            SACAgent(state_spec, SACConfig(**SMALL), device="cuda")


def test_drq_with_a_frozen_pretrained_resnet(tmp_path, obs_factory, batch_factory):
    from gcr.agents import ObsSpec
    from gcr.reward.encoders import ResNet

    path = tmp_path / "resnet18.pt"
    torch.save(ResNet(18).state_dict(), path)  # a torchvision-layout file, as a user would have
    spec = ObsSpec(action_dim=2, proprio_dim=3, cameras=("front",), image_size=16)
    cfg = SACConfig.preset(
        "drq", hidden_dims=(16,), batch_size=2, utd=1, image_features=8, pretrained_encoder=str(path)
    )
    agent = SACAgent(spec, cfg, seed=0)
    backbone, neck = agent.encoder.backbones["front"], agent.encoder.necks["front"]
    assert not any(p.requires_grad for p in backbone.parameters())
    assert not backbone.training  # BatchNorm statistics stay frozen too
    b0, n0 = params(backbone), params(neck)
    assert agent.update(batch_factory(spec, 2))["skipped"] == 0.0
    assert torch.equal(b0, params(backbone)) and not torch.equal(n0, params(neck))
    with pytest.raises(GcrError, match="no such file|missing|not"):
        SACAgent(spec, cfg.replace(pretrained_encoder=str(tmp_path / "none.pt")))


def test_soft_target_update_after_each_critic_step(state_spec, batch_factory):
    agent = SACAgent(state_spec, SACConfig(**SMALL, tau=0.1), seed=0)
    old_target = params(agent.target_critic)
    agent.update_critic(batch_factory(state_spec, 16))
    torch.testing.assert_close(params(agent.target_critic), 0.9 * old_target + 0.1 * params(agent.critic))
    assert not torch.equal(params(agent.target_critic), old_target)
