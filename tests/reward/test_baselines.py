"""The reward baselines (Rank2Reward, GAIL, VICE, AIRL): losses by hand, labels, training on toy videos, bad input."""

import dataclasses
import math

import numpy as np
import pytest
import torch

from gcr.errors import GcrError
from gcr.reward.agent_frames import AgentFrameBuffer
from gcr.reward.baselines import (
    BaselineConfig,
    BaselineRewardModel,
    airl_f,
    bce_with_mixup,
    paper_batch_size,
)
from gcr.reward.diagnostics import roc_auc, spearman
from gcr.reward.methods import load_reward_model, make_trainer
from gcr.reward.model import RewardModelConfig
from gcr.reward.sampling import Video
from gcr.reward.train import RewardTrainConfig

SMALL = RewardModelConfig(embed_dim=16, image_size=32)


def _bce(logit, y):
    p = 1 / (1 + math.exp(-logit))
    return -(y * math.log(p) + (1 - y) * math.log(1 - p))


def test_bce_with_mixup_matches_a_hand_computation():
    x = torch.tensor([[1.0], [3.0], [-2.0]])
    y = torch.tensor([1.0, 0.0, 1.0])
    perm = torch.tensor([2, 0, 1])
    lam = 0.3
    loss, mixed_y = bce_with_mixup(lambda x: 2 * x[:, 0], [x], y, (lam, perm))
    xm = [lam * x[i, 0].item() + (1 - lam) * x[perm[i], 0].item() for i in range(3)]
    expected = (
        sum(lam * _bce(2 * v, y[i].item()) + (1 - lam) * _bce(2 * v, y[perm[i]].item()) for i, v in enumerate(xm)) / 3
    )
    assert loss.item() == pytest.approx(expected, rel=1e-6)
    assert mixed_y.tolist() == pytest.approx([lam * 1 + 0.7 * 1, lam * 0 + 0.7 * 1, lam * 1 + 0.7 * 0])
    plain, _ = bce_with_mixup(lambda x: 2 * x[:, 0], [x], y, None)
    assert plain.item() == pytest.approx(sum(_bce(2 * x[i, 0].item(), y[i].item()) for i in range(3)) / 3, rel=1e-6)


def test_airl_f_is_g_plus_discounted_shaping():
    assert airl_f(torch.tensor(1.0), torch.tensor(2.0), torch.tensor(5.0), 0.9).item() == pytest.approx(1 + 4.5 - 2)


def test_paper_batch_sizes_by_backbone():
    assert paper_batch_size("resnet18", frozen=True) == 256  # R3M frozen
    assert paper_batch_size("clip_rn50", frozen=True) == 128  # LIV frozen
    assert paper_batch_size("resnet50", frozen=False) == 32
    assert paper_batch_size("clip_rn50", frozen=False) == 16
    assert paper_batch_size("small_conv", frozen=False) == 32


def _model(method, **kw):
    torch.manual_seed(0)
    return BaselineRewardModel(SMALL, BaselineConfig(method=method, **kw))


def test_labels_per_method_follow_their_formulas():
    frames = np.random.default_rng(0).integers(0, 255, (5, 32, 32, 3), dtype=np.uint8)
    for method in ("gail", "vice"):
        m = _model(method).eval()
        with torch.no_grad():
            d = m.disc_logits(m.preprocess(frames)).numpy()
        want = d if method == "gail" else -np.log1p(np.exp(-d))  # logit D, log D
        assert np.allclose(m.labels(frames), want, atol=1e-5)
    r2r = _model("r2r").eval()
    with torch.no_grad():
        x = r2r.preprocess(frames)
        rank, d = r2r.rank_logits(x).numpy(), r2r.disc_logits(x).numpy()
    log_sig = -np.log1p(np.exp(-rank))
    assert np.allclose(r2r.labels(frames), log_sig, atol=1e-5)  # no discriminator update yet: ranking only
    r2r.disc_steps = 1
    assert np.allclose(r2r.labels(frames), log_sig + 1.0 * d, atol=1e-5)
    airl = _model("airl").eval()
    lab = airl.labels(frames)
    assert lab.shape == (5, 2) and airl.label_dim == 2
    curve = airl.score_curve(frames)  # f(s_t, s_t+1) per transition
    assert curve.shape == (4,)
    assert np.allclose(curve, lab[:-1, 0] + 0.96 * lab[1:, 1] - lab[:-1, 1], atol=1e-6)
    with torch.no_grad():
        f = airl.airl_logits(airl.preprocess(frames[:-1]), airl.preprocess(frames[1:])).numpy()
    assert np.allclose(curve, f, atol=1e-5)


def _agent_frames(videos) -> AgentFrameBuffer:
    """The failed toy videos as the agent's frames (offline, as the reward-quality benchmark does)."""
    agent = AgentFrameBuffer(2000, (32, 32, 3))
    for v in videos:
        agent.add_episode(v.frames)
    return agent


def _trainer(method, videos, agent, tmp_path, steps=80, **baseline):
    cfg = RewardTrainConfig(model=SMALL, method=method, steps=steps, log_every=20, checkpoint_every=10_000)
    cfg.baseline = dataclasses.replace(cfg.baseline, batch_size=8, **baseline)
    return make_trainer(cfg, videos, tmp_path / method, agent_frames=agent)


@pytest.mark.parametrize("method", ["r2r", "gail", "vice", "airl"])
def test_each_baseline_learns_to_tell_toy_successes_from_near_misses(method, tmp_path, toy_videos):
    good, bad = toy_videos
    agent = _agent_frames(bad)
    t = _trainer(method, good + bad, agent, tmp_path)
    t.train(progress=False)
    ok = [t.model.score_curve(v.frames)[-1] for v in good]
    miss = [t.model.score_curve(v.frames)[-1] for v in bad]
    assert roc_auc(ok, miss) > 0.9, (method, ok, miss)
    assert t.model.disc_steps == 80
    if method == "r2r":  # the ranking orders a success's frames in time
        assert np.mean([spearman(t.model.score_curve(v.frames)) for v in good]) > 0.6
    # the checkpoint loads without this run's code and gives the same labels
    loaded = load_reward_model(tmp_path / method / "reward_latest.safetensors")
    assert type(loaded) is BaselineRewardModel and loaded.disc_steps == 80
    assert np.allclose(loaded.labels(good[0].frames), t.model.labels(good[0].frames), atol=1e-6)


def test_resume_continues_exactly(tmp_path, toy_videos):
    good, bad = toy_videos
    agent = _agent_frames(bad)
    a = _trainer("r2r", good + bad, agent, tmp_path, steps=6)
    for _ in range(3):
        a.step()
    a.save()
    rows_a = [a.step() for _ in range(3)]
    b = _trainer("r2r", good + bad, agent, tmp_path, steps=6)  # same folder: a's checkpoint at step 3
    b.resume()
    assert b.model.step == 3 and b.model.disc_steps == 3
    rows_b = [b.step() for _ in range(3)]
    assert [r["loss"] for r in rows_b] == pytest.approx([r["loss"] for r in rows_a], rel=1e-5)


def test_rank2reward_keeps_its_ranking_during_rl_and_trains_it_without_agent_frames(tmp_path, toy_videos):
    good, _ = toy_videos
    agent = AgentFrameBuffer(100, (32, 32, 3))
    t = _trainer("r2r", good, agent, tmp_path, steps=3)
    row = t.step()  # no agent frames: the ranking trains alone, the discriminator waits (counted)
    assert "r2r/rank" in row and "disc/loss" not in row and t.skipped_empty == 1 and t.model.disc_steps == 0
    t.online = True  # RL has started: the ranking stays as pre-trained
    rank_before = [p.clone() for p in t.model.rank_head.parameters()]
    assert t.step() == {"step": 1, "skipped": 1.0}
    agent.add_episode(good[0].frames)
    row = t.step()
    assert "disc/loss" in row and "r2r/rank" not in row
    assert all(torch.equal(a, b) for a, b in zip(rank_before, t.model.rank_head.parameters()))


def test_a_frozen_encoder_trains_the_heads_only(tmp_path, toy_videos):
    from gcr.reward.encoders import build_encoder

    good, bad = toy_videos
    agent = _agent_frames(bad)
    torch.manual_seed(0)
    enc = build_encoder("small_conv", 16, 32)
    cfg = RewardTrainConfig(model=SMALL, method="gail", steps=5)
    cfg.baseline = dataclasses.replace(cfg.baseline, batch_size=8, freeze_encoder=True)
    t = make_trainer(
        cfg, good + bad, tmp_path / "f", agent_frames=agent, model=BaselineRewardModel(SMALL, cfg.baseline, encoder=enc)
    )
    before = [p.clone() for p in t.model.encoder.parameters()]
    head_before = [p.clone() for p in t.model.disc_head.parameters()]
    for _ in range(3):
        t.step()
    assert all(torch.equal(a, b) for a, b in zip(before, t.model.encoder.parameters()))
    assert not all(torch.equal(a, b) for a, b in zip(head_before, t.model.disc_head.parameters()))
    assert t.batch == 8
    with pytest.raises(GcrError, match="frozen encoder needs pretrained"):
        make_trainer(cfg, good + bad, tmp_path / "g", agent_frames=agent)


def test_bad_input_gets_clear_errors(tmp_path, toy_videos):
    good, bad = toy_videos
    with pytest.raises(GcrError, match="no successful video"):
        _trainer("gail", bad, AgentFrameBuffer(10, (32, 32, 3)), tmp_path)
    # No agent frames offline: the discriminator has nothing to learn from, said before any step.
    with pytest.raises(GcrError, match="agent frames"):
        _trainer("gail", good, AgentFrameBuffer(10, (32, 32, 3)), tmp_path).train(progress=False)
    # Frames of another size are refused when they are added, naming the expected shape.
    with pytest.raises(GcrError, match=r"uint8 \('N', 32, 32, 3\)"):
        AgentFrameBuffer(10, (32, 32, 3)).add_episode(np.zeros((5, 48, 48, 3), np.uint8))
    mixed = good[:2] + [Video(np.zeros((10, 48, 48, 3), np.uint8), True, "panda")]
    with pytest.raises(GcrError, match="different frame sizes"):
        _trainer("vice", mixed, None, tmp_path)
    # One video is enough for Rank2Reward's pairs (they come from one video); a 1-frame video is not.
    agent = AgentFrameBuffer(100, (32, 32, 3))
    agent.add_episode(bad[0].frames)
    _trainer("r2r", good[:1], agent, tmp_path / "one", steps=2).train(progress=False)
    with pytest.raises(GcrError, match="at least 2 frames"):
        _trainer("r2r", [Video(good[0].frames[:1], True, "panda")], agent, tmp_path)
    # AIRL needs consecutive agent frames: lone frames are refused with the reason.
    lone = AgentFrameBuffer(100, (32, 32, 3))
    lone.add_frames(bad[0].frames[:3])
    with pytest.raises(GcrError, match="consecutive"):
        _trainer("airl", good, lone, tmp_path).step()


def test_a_nan_loss_stops_offline_training_and_keeps_the_last_checkpoint(tmp_path, toy_videos):
    good, bad = toy_videos
    agent = _agent_frames(bad)
    t = _trainer("gail", good + bad, agent, tmp_path, steps=4)
    t.cfg.checkpoint_every = 2
    calls = {"n": 0}
    real = t.model.disc_logits

    def poisoned(x, generator=None):
        calls["n"] += 1
        out = real(x, generator)
        return out * float("nan") if calls["n"] == 3 else out

    t.model.disc_logits = poisoned
    with pytest.raises(GcrError, match="NaN/inf at step 3"):
        t.train(progress=False)
    assert load_reward_model(tmp_path / "gail" / "reward_latest.safetensors").step == 2


def test_unknown_method_is_refused():
    with pytest.raises(GcrError, match="unknown reward method"):
        RewardTrainConfig(method="irl")
    with pytest.raises(GcrError, match="unknown baseline"):
        BaselineConfig(method="gcr")
