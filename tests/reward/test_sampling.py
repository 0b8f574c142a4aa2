import numpy as np
import pytest

from gcr.errors import GcrError
from gcr.reward.sampling import Video, VideoSampler, load_videos


def _video(vid, T, success=True, embodiment="panda"):
    # Pixel (0,0,0) = video id, (0,0,1) = frame index: lets tests read back where a frame came from.
    f = np.zeros((T, 4, 4, 3), np.uint8)
    f[:, 0, 0, 0] = vid
    f[:, 0, 0, 1] = np.arange(T)
    return Video(f, success, embodiment, f"v{vid}")


def test_vip_tuples_are_ordered_within_one_video():
    s = VideoSampler([_video(i, 40 + i) for i in range(3)], seed=0)
    b = s.sample_vip(500)
    vid = {k: b[k][:, 0, 0, 0] for k in b}
    idx = {k: b[k][:, 0, 0, 1].astype(int) for k in b}
    assert all((vid[k] == vid["init"]).all() for k in vid)
    T = 40 + vid["init"].astype(int)
    assert (idx["goal"] >= np.floor(0.95 * T)).all()  # goals from the last 5%
    assert (idx["init"] <= idx["t"]).all() and (idx["t"] < idx["goal"]).all()
    assert (idx["t1"] == np.minimum(idx["t"] + 1, idx["goal"])).all()


def test_failed_videos_are_not_used_and_none_successful_is_an_error():
    s = VideoSampler([_video(0, 20), _video(1, 20, success=False)], seed=0)
    assert set(s.sample_vip(100)["init"][:, 0, 0, 0]) == {0}
    with pytest.raises(GcrError, match="no successful video"):
        VideoSampler([_video(1, 20, success=False)])


def test_goal_pairs_come_from_different_videos():
    s = VideoSampler([_video(i, 20) for i in range(4)], seed=1)
    g, gp = s.sample_goal_pairs(300)
    assert (g[:, 0, 0, 0] != gp[:, 0, 0, 0]).all()
    with pytest.raises(GcrError, match="two successful"):
        VideoSampler([_video(0, 20)]).sample_goal_pairs(2)


def test_target_embodiment_is_oversampled_to_parity_and_gives_the_goals():
    videos = [_video(0, 20, embodiment="panda")] + [_video(i, 20, embodiment="human") for i in range(1, 9)]
    s = VideoSampler(videos, target_embodiment="panda", seed=0)
    share = (s.sample_vip(4000)["init"][:, 0, 0, 0] == 0).mean()
    assert 0.45 < share < 0.55  # one panda video weighs as much as eight human ones
    goals = s.goal_frames()
    assert set(goals[:, 0, 0, 0]) == {0} and len(goals) == 1
    with pytest.raises(GcrError, match="target robot"):
        s.goal_frames("iiwa")


def test_mixed_frame_sizes_are_an_error():
    bad = _video(1, 20)
    bad.frames = np.zeros((20, 8, 8, 3), np.uint8)
    with pytest.raises(GcrError, match="frame sizes"):
        VideoSampler([_video(0, 20), bad])


def test_load_videos_from_a_dataset(tmp_path):
    from gcr.data.episode import Episode
    from gcr.data.hdf5 import DatasetWriter

    with DatasetWriter(tmp_path / "d.hdf5", task="lift") as w:
        for i, ok in enumerate([True, False]):
            w.add(
                Episode(
                    images={"front": _video(i, 10).frames}, task="lift", kind="video", success=ok, embodiment="human"
                )
            )
    videos = load_videos([tmp_path / "d.hdf5"])
    assert [v.success for v in videos] == [True, False] and videos[0].frames.shape == (10, 4, 4, 3)
    with pytest.raises(GcrError, match="no camera 'wrist'"):
        load_videos([tmp_path / "d.hdf5"], camera="wrist")


def test_load_videos_warns_about_a_success_that_is_undone_at_the_end(tmp_path, caplog):
    from gcr.data.episode import Episode
    from gcr.data.hdf5 import DatasetWriter

    steps = {"kept": [0] * 6 + [1] * 3, "dropped": [0] * 6 + [1, 0, 0]}
    with DatasetWriter(tmp_path / "d.hdf5", task="lift") as w:
        for i, flags in enumerate(steps.values()):
            w.add(
                Episode(
                    images={"front": _video(i, 10).frames},
                    task="lift",
                    kind="expert",
                    success=True,
                    actions=np.zeros((9, 4), np.float32),
                    step_success=np.array(flags, bool),
                )
            )
    with caplog.at_level("WARNING", logger="gcr.reward.sampling"):
        videos = load_videos([tmp_path / "d.hdf5"])
    assert len(videos) == 2
    assert "1 successful video(s) no longer succeed" in caplog.text and "demo_1" in caplog.text
    assert "demo_0" not in caplog.text
