from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import h5py
import numpy as np
import pytest

from gcr.data.episode import Episode
from gcr.data.hdf5 import Dataset, DatasetWriter, dataset_info, info_markdown
from gcr.errors import GcrError


def write(path: Path, eps: list[Episode], **kw) -> list[str]:
    with DatasetWriter(path, "push", env_args={"env_kwargs": {"seed": 1}}, **kw) as w:
        return [w.add(e) for e in eps]


def test_round_trip(tmp_path, episodes):
    path = tmp_path / "d.hdf5"
    assert write(path, episodes) == ["demo_0", "demo_1", "demo_2"]
    with Dataset(path) as ds:
        assert len(ds) == 3 and ds.episode_names == ["demo_0", "demo_1", "demo_2"]
        assert ds.env_args == {"env_name": "push", "type": "gcr", "env_kwargs": {"seed": 1}}
        assert ds.masks == {"successful": ["demo_0", "demo_2"], "failed": ["demo_1"]}
        for view, ep in zip(ds, episodes, strict=True):
            got = view.load()
            got.validate()
            assert view.cameras == ["front", "wrist"] and not view.success_inferred
            assert (view.num_steps, view.success, view.task, view.embodiment, view.kind, view.control_hz) == (
                ep.num_steps,
                ep.success,
                ep.task,
                ep.embodiment,
                ep.kind,
                ep.control_hz,
            )
            for cam in ep.images:
                np.testing.assert_array_equal(got.images[cam], ep.images[cam])
            for name in ("proprio", "privileged", "actions", "rewards", "step_success"):
                a, b = getattr(got, name), getattr(ep, name)
                assert (a is None) == (b is None), name
                if a is not None:
                    np.testing.assert_array_equal(a, b)
                    assert a.dtype == b.dtype
            assert got.meta == ep.meta
        view = ds[0]
        np.testing.assert_array_equal(view.frames("wrist", 2, 5), episodes[0].images["wrist"][2:5])
        # the frame after the last action lives in final_obs and is reachable through the same index
        np.testing.assert_array_equal(view.frames("front", 5), episodes[0].images["front"][5:])
        assert len(view.frames("front", include_final=False)) == 6
        assert ds[-1].actions is None and ds[-1].proprio is None
        assert [v.name for v in ds.successful()] == ["demo_0", "demo_2"]
        assert [v.name for v in ds.failed()] == ["demo_1"]
        assert [v.name for v in ds.with_embodiment("ur5")] == ["demo_1"]
        assert [v.name for v in ds.select(kind="video", success=True)] == ["demo_2"]
        with pytest.raises(GcrError, match="no camera 'side'.*front, wrist"):
            view.frames("side")
        with pytest.raises(GcrError, match="out of range"):
            ds[7]
    with h5py.File(path) as f:  # the robomimic-facing layout itself
        d = f["data"]
        assert d.attrs["total"] == 6 + 4 + 9
        assert json.loads(d.attrs["env_args"])["env_name"] == "push"
        g = d["demo_0"]
        assert g["obs/front_image"].shape == (6, 24, 32, 3) and g["final_obs/front_image"].shape == (1, 24, 32, 3)
        assert g["obs/front_image"].chunks == (1, 24, 32, 3) and g["obs/front_image"].compression == "gzip"
        assert g["actions"].shape == (6, 4) and g["dones"][()].tolist() == [0] * 5 + [1]
        assert g.attrs["num_samples"] == 6 and g["rewards"].dtype == np.float32
        assert "final_obs" not in d["demo_2"] and d["demo_2/obs/front_image"].shape[0] == 9
        assert list(f["mask/failed"][()]) == [b"demo_1"]


def test_numeric_episode_order_and_stray_groups(tmp_path):
    path = tmp_path / "d.hdf5"
    with h5py.File(path, "w") as f:
        for n in (10, 2, 1):
            g = f.create_group(f"data/demo_{n}")
            g.create_dataset("obs/agentview_image", data=np.zeros((n, 4, 4, 3), np.uint8))
            g.attrs["num_samples"] = n
        f.create_group("data/_incomplete_11")
    with Dataset(path) as ds:
        assert ds.episode_names == ["demo_1", "demo_2", "demo_10"]
        assert [v.num_steps for v in ds] == [1, 2, 10]


def test_append_and_overwrite(tmp_path, episodes):
    path = tmp_path / "d.hdf5"
    write(path, episodes[:2])
    with pytest.raises(GcrError, match=r"d\.hdf5 already exists.*--overwrite"):
        write(path, episodes)
    assert write(path, episodes[2:], append=True) == ["demo_2"]
    with Dataset(path) as ds:
        assert len(ds) == 3 and ds.masks["successful"] == ["demo_0", "demo_2"]
        assert ds._data.attrs["total"] == 19
    write(path, episodes[:1], overwrite=True)
    with Dataset(path) as ds:
        assert ds.episode_names == ["demo_0"]


def test_invalid_episode_names_index(tmp_path, episodes, make_episode):
    bad = make_episode(5, seed=3)
    bad.rewards = bad.rewards[:2]
    with DatasetWriter(tmp_path / "d.hdf5", "push") as w:
        w.add(episodes[0])
        with pytest.raises(GcrError, match=r"episode 1 \(demo_1\) is invalid: rewards"):
            w.add(bad)
        clash = make_episode(3, seed=4)
        clash.meta["success"] = 1
        with pytest.raises(GcrError, match=r"episode 1 \(demo_1\): meta keys \['success'\] clash"):
            w.add(clash)
        assert w.add(episodes[1]) == "demo_1"  # the failed adds left nothing behind
    with Dataset(tmp_path / "d.hdf5") as ds:
        assert ds.episode_names == ["demo_0", "demo_1"] and list(ds._data) == ["demo_0", "demo_1"]


WRITER_SCRIPT = textwrap.dedent("""
    import importlib.util, sys
    spec = importlib.util.spec_from_file_location("synth", sys.argv[2])
    synth = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(synth)
    from gcr.data.hdf5 import DatasetWriter
    with DatasetWriter(sys.argv[1], "push") as w:
        for i in range(10_000):
            w.add(synth.make_episode(40, seed=i, h=64, w=64))
            print("wrote", i, flush=True)
""")


def test_sigint_leaves_readable_file(tmp_path, make_episode):
    path = tmp_path / "interrupted.hdf5"
    synth = Path(__file__).with_name("conftest.py")
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER_SCRIPT, str(path), str(synth)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        for _ in range(3):
            assert proc.stdout.readline().startswith("wrote"), proc.stderr.read()
        proc.send_signal(signal.SIGINT)  # lands mid-episode most of the time
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert "KeyboardInterrupt" in err
    with Dataset(path) as ds:
        n = len(ds)
        assert n >= 3 and ds.episode_names == [f"demo_{i}" for i in range(n)]
        assert ds._data.attrs["total"] == 40 * n
        for i, view in enumerate(ds):
            np.testing.assert_array_equal(view.load().actions, make_episode(40, seed=i, h=64, w=64).actions)
        assert not [k for k in ds._data if not k.startswith("demo_")]


def test_ctrl_c_during_add_commits_the_episode_then_interrupts(tmp_path, episodes, monkeypatch):
    real = DatasetWriter._write_group

    def write_then_ctrl_c(group, ep):
        real(group, ep)
        os.kill(os.getpid(), signal.SIGINT)  # as if Ctrl-C came while h5py was writing

    path = tmp_path / "d.hdf5"
    with DatasetWriter(path, "push") as w:
        w.add(episodes[0])
        monkeypatch.setattr(DatasetWriter, "_write_group", staticmethod(write_then_ctrl_c))
        with pytest.raises(KeyboardInterrupt):
            w.add(episodes[1])
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    with Dataset(path) as ds:
        assert ds.episode_names == ["demo_0", "demo_1"] and ds[1].num_steps == 4


def build_robomimic(path: Path, next_obs: bool = True) -> None:
    """A file in robomimic's exact layout: no gcr attributes at all."""
    rng = np.random.default_rng(0)
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["total"] = 10
        data.attrs["env_args"] = json.dumps(
            {"env_name": "Lift", "type": 1, "env_kwargs": {"robots": ["Panda"], "control_freq": 20}}
        )
        for i, (t, last_reward) in enumerate([(6, 1.0), (4, 0.0)]):
            g = data.create_group(f"demo_{i}")
            g.attrs["num_samples"] = t
            obs = {
                "agentview_image": rng.integers(0, 255, (t + 1, 8, 8, 3), dtype=np.uint8),
                "robot0_eye_in_hand_image": rng.integers(0, 255, (t + 1, 8, 8, 3), dtype=np.uint8),
                "robot0_eef_pos": rng.normal(size=(t + 1, 3)),
                "robot0_eef_quat": rng.normal(size=(t + 1, 4)),
                "robot0_gripper_qpos": rng.normal(size=(t + 1, 2)),
                "object": rng.normal(size=(t + 1, 10)),
            }
            for k, v in obs.items():
                g.create_dataset(f"obs/{k}", data=v[:-1])
                if next_obs:
                    g.create_dataset(f"next_obs/{k}", data=v[1:])
            g.create_dataset("actions", data=rng.uniform(-1, 1, (t, 7)))
            g.create_dataset("rewards", data=np.r_[np.zeros(t - 1), last_reward])
            g.create_dataset("dones", data=np.r_[np.zeros(t - 1), last_reward].astype(np.int64))
            g.create_dataset("states", data=rng.normal(size=(t, 32)))
        f.create_dataset("mask/train", data=np.array([b"demo_0"]))
        f.create_dataset("mask/valid", data=np.array([b"demo_1"]))


def test_robomimic_file_loads(tmp_path):
    path = tmp_path / "lift_ph.hdf5"
    build_robomimic(path)
    with Dataset(path) as ds:
        assert ds.format_version is None and ds.masks == {"train": ["demo_0"], "valid": ["demo_1"]}
        v = ds[0]
        assert v.cameras == ["front", "wrist"]
        assert (v.task, v.embodiment, v.control_hz, v.kind, v.num_steps) == ("Lift", "panda", 20.0, "unknown", 6)
        assert v.success and v.success_inferred and not ds[1].success
        assert v.proprio.shape == (7, 9) and v.proprio.dtype == np.float32
        assert v.privileged.shape == (7, 10)
        with h5py.File(path) as f:
            g = f["data/demo_0"]
            np.testing.assert_allclose(v.proprio[:6, :3], g["obs/robot0_eef_pos"][()])
            np.testing.assert_array_equal(v.frames("front", 6), g["next_obs/agentview_image"][-1:])
        ep = v.load()
        ep.validate()
        assert ep.actions.shape == (6, 7) and ep.images["front"].shape == (7, 8, 8, 3)
        assert ep.meta["success_inferred"] is True
    info = dataset_info(path)
    assert info["format"] == "robomimic" and info["success_rate"] == 0.5 and info["success_inferred"] == 2


def test_robomimic_without_next_obs_drops_last_transition(tmp_path):
    path = tmp_path / "lift_noobs.hdf5"
    build_robomimic(path, next_obs=False)
    with Dataset(path) as ds:
        ep = ds[0].load()
        ep.validate()
        assert ep.actions.shape == (5, 7) and ep.meta["dropped_last_transition"]


def test_dataset_info(tmp_path, episodes):
    path = tmp_path / "d.hdf5"
    write(path, episodes)
    info = dataset_info(path)
    assert info["episodes"] == 3 and info["total_steps"] == 19
    assert (info["length_min"], info["length_max"]) == (4, 9)
    assert info["success_rate"] == pytest.approx(2 / 3)
    assert info["kinds"] == {"expert": 1, "near_miss": 1, "video": 1}
    assert info["cameras"] == {"front": ["24x32"], "wrist": ["24x32"]}
    assert info["embodiments"] == {"panda": 1, "ur5": 1, "human": 1}
    assert info["tasks"] == {"push": 3} and info["control_hz"] == [15.0, 20.0]
    assert info["file_size_bytes"] == path.stat().st_size and info["format"] == "gcr v1"
    md = info_markdown(info)
    assert "| Episodes | 3 |" in md and "66.7%" in md


def test_open_errors_name_the_file(tmp_path, episodes):
    with pytest.raises(GcrError, match="missing.hdf5: no such file"):
        Dataset(tmp_path / "missing.hdf5")
    text = tmp_path / "notes.hdf5"
    text.write_text("hello, not hdf5\n")
    with pytest.raises(GcrError, match="notes.hdf5: not an HDF5 file"):
        Dataset(text)
    good = tmp_path / "good.hdf5"
    write(good, episodes)
    cut = tmp_path / "cut.hdf5"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(GcrError, match="cut.hdf5: cannot open as HDF5.*truncated"):
        Dataset(cut)
    nodata = tmp_path / "nodata.hdf5"
    with h5py.File(nodata, "w") as f:
        f.create_dataset("x", data=[1])
    with pytest.raises(GcrError, match="nodata.hdf5: not a gcr/robomimic dataset: no 'data' group"):
        Dataset(nodata)
    empty = tmp_path / "empty.hdf5"
    DatasetWriter(empty, "push").close()
    with pytest.raises(GcrError, match="empty.hdf5: empty dataset"):
        Dataset(empty)


def test_mismatched_camera_sizes(tmp_path):
    path = tmp_path / "mixed.hdf5"
    with h5py.File(path, "w") as f:
        f.create_dataset("data/demo_0/obs/front_image", data=np.zeros((3, 8, 8, 3), np.uint8))
        f.create_dataset("data/demo_0/obs/wrist_image", data=np.zeros((3, 16, 16, 3), np.uint8))
    with Dataset(path) as ds:
        with pytest.raises(
            GcrError,
            match=r"mixed.hdf5: episode demo_0: cameras have mismatched image sizes "
            r"\(front 3 frames of 8x8, wrist 3 frames of 16x16\)",
        ):
            ds[0].load()
    with pytest.raises(GcrError, match="demo_0.*mismatched"):
        dataset_info(path)


def test_writer_unwritable_output(tmp_path):
    (tmp_path / "afile").write_text("x")
    with pytest.raises(GcrError, match="afile/d.hdf5: cannot create its folder"):
        DatasetWriter(tmp_path / "afile" / "d.hdf5", "push")
    (tmp_path / "dir.hdf5").mkdir()
    with pytest.raises(GcrError, match="dir.hdf5: cannot write the file"):
        DatasetWriter(tmp_path / "dir.hdf5", "push", overwrite=True)
