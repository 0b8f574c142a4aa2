"""The workspace crop: what a camera renders, cut and resized; refused outside the frame; videos must match."""

import argparse

import numpy as np
import pytest

from gcr.cli import _crop_arg
from gcr.config import TrainConfig
from gcr.data.collect import CollectConfig, collect
from gcr.envs import EnvConfig, make
from gcr.envs.crop import crop_and_resize
from gcr.errors import GcrError

CROP = {"front": [36, 28, 64, 64]}


def test_crop_then_resize_is_the_window_averaged_down():
    frame = np.arange(8 * 8 * 3, dtype=np.uint8).reshape(8, 8, 3)
    assert np.array_equal(crop_and_resize(frame, (2, 4, 4, 4), 4), frame[2:6, 4:8])  # no resize needed
    out = crop_and_resize(frame, (0, 0, 8, 8), 4)
    expect = frame.reshape(4, 2, 4, 2, 3).astype(float).mean((1, 3))  # area averaging of 2x2 blocks
    assert out.shape == (4, 4, 3) and np.abs(out - expect).max() <= 1


@pytest.mark.parametrize(
    "crop, words",
    [
        ((100, 0, 64, 64), ["128x128", "top + height = 164"]),
        ((0, 70, 64, 64), ["128x128", "left + width = 134"]),
        ((-1, 0, 8, 8), ["starts outside"]),
        ((0, 0, 0, 8), ["empty"]),
    ],
)
def test_a_crop_outside_the_rendered_frame_is_refused_with_its_size(crop, words):
    with pytest.raises(GcrError) as e:
        make("pick_cube", image_size=48, render_size=128, crops={"front": crop}, cameras=("front",))
    assert all(w in str(e.value) for w in words), str(e.value)


def test_a_crop_must_be_four_whole_pixels():
    with pytest.raises(GcrError, match="4 whole pixel counts"):
        EnvConfig(crops={"front": [1, 2, 3]})
    with pytest.raises(GcrError, match="4 whole pixel counts"):
        EnvConfig(crops={"front": [1, 2, 3, 4.5]})
    cfg = TrainConfig.preset("pick_cube", cpu=True, reward="sparse", agent="sac")
    cfg.apply_overrides(["env.crop.front=36,28,76,76", "env.render_size=128"])  # gcr train --set, one key
    assert EnvConfig(crops=cfg.env.crop, render_size=128).crop_of("front") == (36, 28, 76, 76)
    with pytest.raises(GcrError, match="unknown camera"):
        EnvConfig(render_size=64, crops={"side": [0, 0, 8, 8]}).validate(make("pick_cube", cameras=()).task)


def test_the_env_observes_the_cropped_window_of_its_render():
    env = make("pick_cube", image_size=32, render_size=128, crops=CROP, cameras=("front",), seed=0)
    try:
        obs, _ = env.reset(seed=3)
        raw = env._sim_render("front")
        assert raw.shape == (128, 128, 3)
        assert obs["images"]["front"].shape == (32, 32, 3)
        assert np.array_equal(obs["images"]["front"], crop_and_resize(raw, (36, 28, 64, 64), 32))
        assert env.observation_space["images"]["front"].shape == (32, 32, 3)
    finally:
        env.close()


def test_crop_flag_parses_and_names_the_format():
    assert _crop_arg("front=36,28,76,76") == ("front", (36, 28, 76, 76))
    assert _crop_arg("1,2,3,4") == ("front", (1, 2, 3, 4))
    with pytest.raises(argparse.ArgumentTypeError, match="CAMERA=TOP,LEFT,HEIGHT,WIDTH"):
        _crop_arg("front=1,2,3")


def _videos(path, crops):
    env = EnvConfig(
        image_size=32, render_size=128 if crops else None, crops=crops, cameras=("front",), seed=0, episode_length=10
    )
    collect(
        CollectConfig(task="pick_cube", expert=0, random=1, env=env, post_success_steps=None),
        str(path),
        progress=False,
    )
    return str(path)


def test_a_run_refuses_videos_collected_with_another_crop(tmp_path):
    plain, cropped = _videos(tmp_path / "plain.hdf5", {}), _videos(tmp_path / "crop.hdf5", CROP)

    def cfg(videos, crop, render):
        c = TrainConfig.preset("pick_cube", cpu=True, reward="gcr", agent="sac", videos=(videos,))
        c.update(env={"image_size": 32, "crop": crop, "render_size": render})
        return c

    cfg(cropped, CROP, 128).validate()
    cfg(plain, {}, None).validate()
    with pytest.raises(GcrError, match=r"collected with crop none.*this run crops \[36, 28, 64, 64\]") as e:
        cfg(plain, CROP, 128).validate()
    assert "gcr collect ... --crop 36,28,64,64 --render-size 128" in str(e.value)
    with pytest.raises(GcrError, match="of a 128 px render, but this run crops"):
        cfg(cropped, CROP, 160).validate()  # the same pixels of a larger render: another view
    with pytest.raises(GcrError, match="runs outside"):
        cfg(cropped, {"front": [100, 100, 64, 64]}, 128).validate()
