import numpy as np
import pytest

from gcr.errors import GcrError
from gcr.reward.model import RewardModel, RewardModelConfig


def _model(**kw):
    return RewardModel(RewardModelConfig(image_size=32, embed_dim=16, **kw))


def test_potential_range_and_goal_modes(toy_videos):
    good, _ = toy_videos
    frames = good[0].frames
    for mode in ("mean", "max", "single"):
        m = _model(goal_mode=mode)
        with pytest.raises(GcrError, match="no goal"):
            m.potential(frames)
        m.set_goals(np.concatenate([v.frames[-2:] for v in good]))
        phi = m.potential(frames)
        assert phi.shape == (len(frames),) and phi.dtype == np.float32
        assert (phi >= 0).all() and (phi <= 1).all()
        assert m.goals.shape[0] == (12 if mode == "max" else 1)


def test_wrong_frame_size_is_named():
    m = _model()
    with pytest.raises(GcrError, match=r"\(B, 32, 32, 3\).*--image-size 32"):
        m.embed(np.zeros((2, 84, 84, 3), np.uint8))


def test_checkpoint_round_trip_needs_no_training_code(tmp_path, toy_videos):
    good, _ = toy_videos
    m = _model()
    m.set_goals(good[0].frames[-2:])
    m.step = 42
    path = m.save(tmp_path / "ckpt")
    assert path.suffix == ".safetensors" and path.with_suffix(".json").exists()
    back = RewardModel.load(path)
    assert back.step == 42 and back.config == m.config
    np.testing.assert_allclose(back.potential(good[1].frames), m.potential(good[1].frames), rtol=1e-6)
    path.with_suffix(".json").unlink()
    with pytest.raises(GcrError, match="json"):
        RewardModel.load(path)
    (tmp_path / "bad.safetensors").write_bytes(b"junk")
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(GcrError, match="bad.safetensors"):
        RewardModel.load(tmp_path / "bad.safetensors")


def test_pretrained_backbone_round_trips_without_the_original_file(tmp_path, toy_videos):
    """A VIP-style ResNet (shapes read from its file) comes back from the reward checkpoint alone."""
    import torch

    from gcr.reward.checkpoints import load_pretrained
    from gcr.reward.encoders import IMAGENET, ResNet

    src = ResNet(18, fc_out=24)
    torch.save({"vip": {f"module.convnet.{k}": v for k, v in src.state_dict().items()}}, tmp_path / "model.pt")
    m = RewardModel(RewardModelConfig(image_size=32), encoder=load_pretrained(None, tmp_path / "model.pt"))
    assert m.config.encoder == "resnet18" and m.config.embed_dim == 24
    good, _ = toy_videos
    m.set_goals(good[0].frames[-2:])
    path = m.save(tmp_path / "ckpt")
    (tmp_path / "model.pt").unlink()
    back = RewardModel.load(path)
    assert back.encoder.preprocess == IMAGENET and back.encoder.fc.out_features == 24
    # The backbone resizes, so any frame size is accepted; Φ matches the saved model.
    frames = good[1].frames
    np.testing.assert_allclose(back.potential(frames), m.potential(frames), rtol=1e-5)
    assert back.potential(np.zeros((2, 48, 40, 3), np.uint8)).shape == (2,)
