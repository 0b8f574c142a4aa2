import dataclasses

import numpy as np
import pytest
import torch

from gcr.errors import GcrError
from gcr.reward.diagnostics import evaluate, inspect_checkpoint, roc_auc, spearman
from gcr.reward.losses import GCRLossConfig
from gcr.reward.model import RewardModelConfig
from gcr.reward.negatives import NegativeBuffer
from gcr.reward.train import RewardTrainConfig, RewardTrainer


def _cfg(steps, contrastive="sc", **kw):
    return RewardTrainConfig(
        model=RewardModelConfig(image_size=32, embed_dim=16),
        loss=GCRLossConfig(contrastive=contrastive),
        steps=steps,
        batch_size=16,
        checkpoint_every=10,
        log_every=1,
        **kw,
    )


def _negatives(bad):
    buf = NegativeBuffer(1000, (32, 32, 3))
    for v in bad:
        buf.add_episode(v.frames, v.success)
    return buf


def test_metrics_by_hand():
    assert roc_auc([0.9, 0.8], [0.1, 0.85]) == pytest.approx(0.75)
    assert roc_auc([0.5], [0.5]) == pytest.approx(0.5)
    assert spearman([0.1, 0.2, 0.3, 0.4]) == pytest.approx(1.0)
    assert spearman([0.4, 0.3, 0.2, 0.1]) == pytest.approx(-1.0)


def test_training_lowers_the_loss_and_separates_near_misses(tmp_path, toy_videos):
    good, bad = toy_videos
    trainer = RewardTrainer(_cfg(60), good, _negatives(bad), tmp_path)
    result = trainer.train(progress=False)
    losses = [r["loss"] for r in trainer.history]
    assert np.mean(losses[-10:]) < np.mean(losses[:10])
    assert (tmp_path / "reward_latest.safetensors").exists() and (tmp_path / "reward_loss.png").exists()
    assert (tmp_path / "reward_history.csv").exists() and result["steps"] == 60
    episodes = [
        {"frames": v.frames, "success": v.success, "kind": "expert" if v.success else "near_miss"} for v in good + bad
    ]
    metrics = evaluate(trainer.model, episodes)
    assert metrics["auc_success_vs_near_miss"] > 0.9
    assert metrics["spearman_success"] > 0.5


def test_resume_continues_exactly(tmp_path, toy_videos):
    good, bad = toy_videos
    straight = RewardTrainer(_cfg(20), good, _negatives(bad), tmp_path / "a")
    straight.train(progress=False)
    first = RewardTrainer(_cfg(10), good, _negatives(bad), tmp_path / "b")
    first.train(progress=False)
    resumed = RewardTrainer(_cfg(20), good, _negatives(bad), tmp_path / "b")
    resumed.resume()
    assert resumed.model.step == 10
    resumed.train(progress=False)
    for (k, a), b in zip(straight.model.state_dict().items(), resumed.model.state_dict().values()):
        torch.testing.assert_close(a, b, msg=k)


def test_nan_loss_stops_with_the_step_and_keeps_the_checkpoint(tmp_path, toy_videos, monkeypatch):
    good, bad = toy_videos
    trainer = RewardTrainer(_cfg(30), good, _negatives(bad), tmp_path)
    original = trainer.model.embed

    def poisoned(frames):  # the 13th training step goes bad
        out = original(frames)
        return out * float("nan") if trainer.model.training and trainer.model.step >= 12 else out

    monkeypatch.setattr(trainer.model, "embed", poisoned)
    with pytest.raises(GcrError, match="NaN/inf at step 13.*reward_latest"):
        trainer.train(progress=False)
    assert (tmp_path / "reward_latest.safetensors").exists()  # saved at step 10


def test_bad_inputs(tmp_path, toy_videos):
    good, bad = toy_videos
    with pytest.raises(GcrError, match="no successful video"):
        RewardTrainer(_cfg(5), bad, None, tmp_path)
    with pytest.raises(GcrError, match="--image-size 32"):
        RewardTrainer(RewardTrainConfig(model=RewardModelConfig(image_size=84)), good, None, tmp_path)
    with pytest.raises(GcrError, match="nothing to resume"):
        RewardTrainer(_cfg(5), good, None, tmp_path / "empty").resume()


def test_inspect_writes_plots_and_summary(tmp_path, toy_videos):
    from gcr.data.episode import Episode
    from gcr.data.hdf5 import DatasetWriter

    good, bad = toy_videos
    trainer = RewardTrainer(_cfg(5), good, _negatives(bad), tmp_path / "run")
    trainer.train(progress=False)
    with DatasetWriter(tmp_path / "held.hdf5", task="toy") as w:
        for v, kind in [(good[0], "expert"), (good[1], "expert"), (bad[0], "near_miss")]:
            w.add(
                Episode(
                    images={"front": v.frames},
                    task="toy",
                    kind="video" if kind == "expert" else kind,
                    success=v.success,
                )
            )
    result = inspect_checkpoint(
        tmp_path / "run" / "reward_latest.safetensors", [tmp_path / "held.hdf5"], tmp_path / "insp"
    )
    for name in ("phi_curves.png", "embedding.png", "summary.md"):
        assert (tmp_path / "insp" / name).exists()
    assert 0.0 <= result["auc_success_vs_failed"] <= 1.0


def test_augment_is_drqs_random_shift_with_the_offsets_earlier_runs_drew(tmp_path, toy_videos):
    good, bad = toy_videos
    trainer = RewardTrainer(_cfg(1, augment_shift=4), good, _negatives(bad), tmp_path / "a")
    frames = np.zeros((64, 16, 16, 3), np.uint8)
    frames[:, 6:10, 6:10] = 255
    frames[:, 0, :, 1] = np.arange(16)  # a ramp along the top row: edge replication shows in it
    out = trainer.augment(frames)
    # By hand, as the trainer's numpy version did before: pad by the edge pixels, crop at offsets (rows, cols).
    oy, ox = np.random.default_rng(_cfg(1).seed + 2).integers(0, 9, size=(2, 64))
    padded = np.pad(frames, ((0, 0), (4, 4), (4, 4), (0, 0)), mode="edge")
    want = np.stack([padded[i, oy[i] : oy[i] + 16, ox[i] : ox[i] + 16] for i in range(64)])
    np.testing.assert_array_equal(out, want)
    assert out.dtype == np.uint8 and len({(a, b) for a, b in zip(oy, ox)}) > 10  # shifted by different offsets


def test_augmented_training_changes_the_batches_not_the_api(tmp_path, toy_videos):
    good, bad = toy_videos
    plain = RewardTrainer(_cfg(1), good, _negatives(bad), tmp_path / "a")
    shifted = RewardTrainer(_cfg(1, augment_shift=3), good, _negatives(bad), tmp_path / "b")
    a, b = plain.step(), shifted.step()
    assert np.isfinite(b["loss"]) and a["loss"] != b["loss"]  # same samples, shifted frames


def test_pretrained_backbone_trains_at_the_paper_lr(tmp_path, toy_videos):
    from gcr.reward.encoders import ResNet
    from gcr.reward.train import LR_PRETRAINED

    torch.save({"r3m": {f"module.convnet.{k}": v for k, v in ResNet(18).state_dict().items()}}, tmp_path / "r3m.pt")
    good, bad = toy_videos
    # Batch 2: R3M's preprocessing feeds the ResNet 224x224 frames, which at batch 16 took a minute on two cores.
    cfg = dataclasses.replace(_cfg(2, pretrained=str(tmp_path / "r3m.pt")), batch_size=2)
    assert cfg.learning_rate == LR_PRETRAINED
    trainer = RewardTrainer(cfg, good, _negatives(bad), tmp_path / "run")
    assert trainer.model.config.encoder == "resnet18" and trainer.model.config.embed_dim == 512
    trainer.train(progress=False)
    from gcr.reward.model import RewardModel

    assert RewardModel.load(tmp_path / "run" / "reward_latest.safetensors").step == 2


def test_ic_and_sc_differ_because_each_goal_sees_all_negatives(tmp_path, toy_videos):
    """With one negative per goal InfoNCE would equal SC exactly; the trainer gives each goal B."""
    good, bad = toy_videos
    negatives = _negatives(bad)  # the toy near-misses are all alike: add frames that differ
    negatives.add_frames(np.random.default_rng(0).integers(0, 255, (8, 32, 32, 3), dtype=np.uint8))
    sc = RewardTrainer(_cfg(1, "sc"), good, negatives, tmp_path / "sc")
    ic = RewardTrainer(_cfg(1, "ic"), good, negatives, tmp_path / "ic")
    a, b = sc.step(), ic.step()
    assert b["gcr/ic"] > a["gcr/sc"] + 1e-3  # Jensen: IC >= SC, strictly when negatives differ
    assert a["gcr/neg_sim"] == pytest.approx(b["gcr/neg_sim"], rel=1e-5)  # same samples, same weights


def test_bf16_training_steps_where_the_cpu_has_bf16_units_and_fp32_elsewhere(tmp_path, toy_videos):
    """``bf16`` None trains in bf16 exactly where the CPU has the units (2-3x faster steps there); the loss
    of a bf16 step stays near the fp32 one, and the published labels come from an fp32 model either way."""
    from gcr.agents.speed import SpeedFallbackWarning, bf16_support
    from gcr.runtime.loops.reward import PhiPredictor

    good, bad = toy_videos
    fast, _ = bf16_support(torch.device("cpu"))
    auto = RewardTrainer(_cfg(1), good, _negatives(bad), tmp_path / "auto")
    assert auto.bf16 == fast
    conv = next(m for m in auto.model.encoder.modules() if isinstance(m, torch.nn.Conv2d))
    assert conv.weight.is_contiguous(memory_format=torch.channels_last) == fast
    fp32 = RewardTrainer(_cfg(1, bf16=False), good, _negatives(bad), tmp_path / "fp32")
    assert not fp32.bf16
    fp32.model.load_state_dict(auto.model.state_dict())
    a, b = auto.step()["loss"], fp32.step()["loss"]
    assert a == pytest.approx(b, rel=0.05, abs=0.05) and (a != b) == fast
    if not fast:
        with pytest.warns(SpeedFallbackWarning, match="bf16 was asked for"):
            assert not RewardTrainer(_cfg(1, bf16=True), good, _negatives(bad), tmp_path / "ask").bf16
    published = PhiPredictor(auto.model, 1)
    assert all(p.is_contiguous() for p in published.model.parameters())
