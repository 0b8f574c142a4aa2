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
