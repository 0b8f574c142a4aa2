from __future__ import annotations

import argparse
import json

import av
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from gcr.data import cli as data_cli
from gcr.data import lerobot
from gcr.data.hdf5 import Dataset, DatasetWriter
from gcr.data.lerobot import export_lerobot, import_lerobot
from gcr.errors import GcrError

TOL = 8.0  # mean absolute pixel error allowed for H.264 at 32x32


def err(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a.astype(int) - b.astype(int)).mean())


def run(*argv: str) -> int:
    parser = argparse.ArgumentParser(prog="gcr")
    data_cli.add_dataset_commands(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["dataset", *argv])
    return args.func(args)


@pytest.fixture
def store(tmp_path, make_episode):
    """3 episodes with actions (one failed), 9 actions / 10 frames of 32x32, two cameras."""
    eps = [make_episode(9, seed=i, success=i != 1, h=32, w=32) for i in range(3)]
    eps[2].task = "push harder"
    path = tmp_path / "store.hdf5"
    with DatasetWriter(path, "push") as w:
        for e in eps:
            w.add(e)
    return path, eps


def test_round_trip_keeps_frames_actions_success_and_boundaries(store, tmp_path):
    path, eps = store
    out = tmp_path / "lr"
    summary = export_lerobot(path, out, episodes_per_file=2, progress=False)  # 2 files: packing and rollover
    assert (summary.episodes, summary.frames, summary.cameras) == (3, 30, ["front", "wrist"])
    back = tmp_path / "back.hdf5"
    got = import_lerobot(out, back, progress=False)
    assert (got.episodes, got.successes, got.has_actions, got.success_rule) == (3, 2, True, "gcr/success")
    with Dataset(back) as ds:
        assert ds.env_args["type"] == "lerobot" and ds.env_args["env_kwargs"]["has_actions"] is True
        for e, v in zip(eps, ds, strict=True):
            ep = v.load()
            assert ep.num_steps == 9 and ep.num_frames == 10  # exactly the stored episode, no repeated frame
            for cam in ("front", "wrist"):
                assert err(ep.images[cam], e.images[cam]) < TOL
                # each frame is nearer its own source than its neighbours: no shift across episode boundaries
                d = [[err(g, s) for s in e.images[cam]] for g in ep.images[cam]]
                assert list(np.argmin(d, axis=1)) == list(range(10))
            np.testing.assert_array_equal(ep.actions, e.actions)
            np.testing.assert_array_equal(ep.proprio, e.proprio)
            np.testing.assert_array_equal(ep.privileged, e.privileged)
            np.testing.assert_array_equal(ep.rewards, e.rewards)
            np.testing.assert_array_equal(ep.step_success, e.step_success)
            assert (ep.success, ep.task, ep.kind, ep.embodiment, ep.control_hz) == (
                e.success,
                e.task,
                e.kind,
                e.embodiment,
                20.0,
            )


def test_exported_files_read_with_plain_pyarrow(store, tmp_path):
    path, eps = store
    out = tmp_path / "lr"
    export_lerobot(path, out, episodes_per_file=2, progress=False)
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 20
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"]) == (3, 30, 2)
    assert info["features"]["observation.images.front"]["shape"] == [32, 32, 3]
    assert info["features"]["action"]["shape"] == [4]
    files = sorted((out / "data").rglob("*.parquet"))
    assert [f.relative_to(out).as_posix() for f in files] == [
        "data/chunk-000/file-000.parquet",
        "data/chunk-000/file-001.parquet",
    ]
    data = pa.concat_tables([pq.read_table(f) for f in files])
    assert data.num_rows == 30
    assert data["index"].to_pylist() == list(range(30))
    assert data["episode_index"].to_pylist() == [0] * 10 + [1] * 10 + [2] * 10
    assert data["frame_index"].to_pylist() == list(range(10)) * 3
    assert data["task_index"].to_pylist() == [0] * 20 + [1] * 10
    np.testing.assert_allclose(data["timestamp"].to_numpy()[:10], np.arange(10) / 20, atol=1e-6)
    actions = np.asarray(data["action"].to_pylist(), np.float32)
    np.testing.assert_array_equal(actions[:9], eps[0].actions)
    np.testing.assert_array_equal(actions[9], eps[0].actions[-1])  # the final-observation row repeats it
    assert data["next.done"].to_pylist() == ([False] * 9 + [True]) * 3
    episodes = pq.read_table(out / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pylist()
    assert [(e["dataset_from_index"], e["dataset_to_index"], e["data/file_index"]) for e in episodes] == [
        (0, 10, 0),
        (10, 20, 0),
        (20, 30, 1),
    ]
    key = "videos/observation.images.front"
    assert [(e[f"{key}/from_timestamp"], e[f"{key}/to_timestamp"]) for e in episodes] == [
        (0.0, 0.5),
        (0.5, 1.0),
        (0.0, 0.5),
    ]
    with av.open(str(out / "videos" / "observation.images.front" / "chunk-000" / "file-000.mp4")) as c:
        assert sum(1 for _ in c.decode(video=0)) == 20
    tasks = pq.read_table(out / "meta" / "tasks.parquet")
    assert tasks.to_pylist() == [{"task_index": 0, "task": "push"}, {"task_index": 1, "task": "push harder"}]
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["task"]  # pandas reads it as LeRobot
    stats = json.loads((out / "meta" / "stats.json").read_text())
    assert stats["action"]["count"] == [30]
    np.testing.assert_allclose(stats["action"]["mean"], actions.mean(0), rtol=1e-6)
    np.testing.assert_allclose(stats["action"]["std"], actions.std(0), rtol=1e-5)
    np.testing.assert_allclose(stats["action"]["min"], actions.min(0))
    front = np.concatenate([e.images["front"] for e in eps]) / 255.0
    np.testing.assert_allclose(
        np.asarray(stats["observation.images.front"]["mean"]).reshape(3), front.reshape(-1, 3).mean(0), rtol=1e-6
    )
    assert np.asarray(stats["observation.images.front"]["max"]).shape == (3, 1, 1)
    try:
        import datasets  # only checked where it happens to be installed
    except ImportError:
        return
    loaded = datasets.Dataset.from_parquet([str(f) for f in files])
    assert len(loaded) == 30


def test_v30_without_gcr_columns_imports_as_lerobot_data(store, tmp_path):
    """A v3.0 folder that LeRobot wrote: no gcr/ columns, so the last row is a transition and success a column."""
    path, eps = store
    out = tmp_path / "lr"
    export_lerobot(path, out, camera="wrist", progress=False)
    meta = out / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
    table = pq.read_table(meta)
    pq.write_table(table.select([c for c in table.column_names if not c.startswith("gcr/")]), meta)
    summary = import_lerobot(out, tmp_path / "b.hdf5", progress=False)
    assert (summary.success_rule, summary.successes) == ("column next.success", 2)
    with Dataset(tmp_path / "b.hdf5") as ds:
        ep = ds[0].load()
        assert (ep.num_steps, ep.num_frames, ep.kind, ds[0].cameras) == (10, 11, "teleop", ["wrist"])
        np.testing.assert_array_equal(ep.actions[:9], eps[0].actions)
        assert err(ep.images["wrist"][:10], eps[0].images["wrist"]) < TOL


def test_passive_videos_round_trip(tmp_path, make_episode):
    eps = [make_episode(8, passive=True, seed=i, success=bool(i), h=32, w=32, cams=("front",)) for i in range(2)]
    path = tmp_path / "videos.hdf5"
    with DatasetWriter(path, "push") as w:
        for e in eps:
            w.add(e)
    export_lerobot(path, tmp_path / "lr", progress=False)
    info = json.loads((tmp_path / "lr" / "meta" / "info.json").read_text())
    assert "action" not in info["features"] and info["fps"] == 15
    import_lerobot(tmp_path / "lr", tmp_path / "back.hdf5", progress=False)
    with Dataset(tmp_path / "back.hdf5") as ds:
        for e, v in zip(eps, ds, strict=True):
            assert v.actions is None and v.kind == "video" and v.success == e.success
            assert err(v.frames("front"), e.images["front"]) < TOL and v.num_steps == 8


def test_mixed_store_needs_no_actions(store, tmp_path, make_episode):
    path, _ = store
    with DatasetWriter(path, "push", append=True) as w:
        w.add(make_episode(5, passive=True, h=32, w=32))
    with pytest.raises(GcrError, match="1 of 4 episodes have no actions.*--no-actions"):
        export_lerobot(path, tmp_path / "lr", progress=False)
    assert not (tmp_path / "lr").exists()
    with pytest.raises(GcrError, match=r"different control rates \(15, 20 Hz\).*pass --fps"):
        export_lerobot(path, tmp_path / "lr", actions=False, progress=False)
    with pytest.warns(UserWarning, match="proprio and privileged missing from some episodes.*observation.state"):
        export_lerobot(path, tmp_path / "lr", actions=False, camera="front", fps=20, progress=False)
    import_lerobot(tmp_path / "lr", tmp_path / "b.hdf5", progress=False)
    with Dataset(tmp_path / "b.hdf5") as ds:
        assert [v.num_steps for v in ds] == [10, 10, 10, 5] and ds[0].cameras == ["front"]


# ------------------------------------------------------------------------------- a v2.1 folder by hand


def _write_mp4(path, frames, fps):
    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as c:
        s = c.add_stream("libx264", rate=fps, options={"crf": "10"})
        s.width, s.height, s.pix_fmt = frames.shape[2], frames.shape[1], "yuv420p"
        for f in frames:
            c.mux(s.encode(av.VideoFrame.from_ndarray(f, format="rgb24")))
        c.mux(s.encode())


def make_v21(root, moving_square, lengths=(6, 7), fps=10):
    """What LeRobot 0.2/0.3 wrote: one parquet and one mp4 per episode, jsonl metadata."""
    feats = {
        "observation.images.top": {
            "dtype": "video",
            "shape": [24, 32, 3],
            "names": ["height", "width", "channel"],
            "info": {"video.fps": fps, "video.codec": "h264"},
        },
        "observation.state": {"dtype": "float32", "shape": [2], "names": ["x", "y"]},
        "action": {"dtype": "float32", "shape": [2], "names": ["x", "y"]},
        "next.reward": {"dtype": "float32", "shape": [1], "names": None},
        "next.done": {"dtype": "bool", "shape": [1], "names": None},
        **{
            k: {"dtype": "float32" if k == "timestamp" else "int64", "shape": [1], "names": None}
            for k in ("timestamp", "frame_index", "episode_index", "index", "task_index")
        },
    }
    info = {
        "codebase_version": "v2.1",
        "robot_type": "so100",
        "total_episodes": len(lengths),
        "total_frames": sum(lengths),
        "total_tasks": 2,
        "total_videos": len(lengths),
        "total_chunks": 1,
        "chunks_size": 1000,
        "fps": fps,
        "splits": {"train": f"0:{len(lengths)}"},
        "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
        "video_path": "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4",
        "features": feats,
    }
    (root / "meta").mkdir(parents=True)
    (root / "meta" / "info.json").write_text(json.dumps(info))
    tasks = ["pick the cube", "place the cube"]
    (root / "meta" / "tasks.jsonl").write_text(
        "".join(json.dumps({"task_index": i, "task": t}) + "\n" for i, t in enumerate(tasks))
    )
    (root / "meta" / "episodes.jsonl").write_text(
        "".join(
            json.dumps({"episode_index": i, "tasks": [tasks[i]], "length": n}) + "\n" for i, n in enumerate(lengths)
        )
    )
    (root / "meta" / "episodes_stats.jsonl").write_text(
        "".join(json.dumps({"episode_index": i, "stats": {}}) + "\n" for i in range(len(lengths)))
    )
    frames, offset = [], 0
    for i, n in enumerate(lengths):
        f = moving_square(n, 24, 32, seed=3 * i)
        frames.append(f)
        _write_mp4(root / f"videos/chunk-000/observation.images.top/episode_{i:06d}.mp4", f, fps)
        state = np.stack([np.arange(n), np.full(n, i)], 1).astype(np.float32)
        reward = np.zeros(n, np.float32)
        reward[-1] = 1.0 if i == 0 else 0.0  # episode 0 succeeds at its last frame
        table = pa.table(
            {
                "observation.state": pa.FixedSizeListArray.from_arrays(pa.array(state.reshape(-1)), 2),
                "action": pa.FixedSizeListArray.from_arrays(pa.array((state + 0.5).reshape(-1)), 2),
                "next.reward": reward,
                "next.done": np.arange(n) == n - 1,
                "timestamp": (np.arange(n) / fps).astype(np.float32),
                "frame_index": np.arange(n),
                "episode_index": np.full(n, i),
                "index": np.arange(offset, offset + n),
                "task_index": np.full(n, i),
            }
        )
        (root / "data" / "chunk-000").mkdir(parents=True, exist_ok=True)
        pq.write_table(table, root / f"data/chunk-000/episode_{i:06d}.parquet")
        offset += n
    return frames


def test_v21_folder_imports(tmp_path, moving_square):
    src = tmp_path / "v21"
    frames = make_v21(src, moving_square)
    out = tmp_path / "v21.hdf5"
    summary = import_lerobot(src, out, camera="top", progress=False)
    assert (summary.version, summary.success_rule, summary.successes) == ("v2.1", "last-reward", 1)
    with Dataset(out) as ds:
        assert len(ds) == 2
        for i, v in enumerate(ds):
            ep = v.load()
            n = len(frames[i])
            assert ep.num_steps == n and ep.num_frames == n + 1  # LeRobot has no observation after the last action
            assert err(ep.images["top"][:n], frames[i]) < TOL
            np.testing.assert_array_equal(ep.images["top"][-1], ep.images["top"][-2])
            np.testing.assert_array_equal(ep.actions[:, 0], np.arange(n) + 0.5)
            np.testing.assert_array_equal(ep.proprio[:n, 0], np.arange(n))
            assert ep.rewards[-1] == (1.0 if i == 0 else 0.0)
            assert (ep.success, ep.task, ep.embodiment, ep.kind) == (
                i == 0,
                ["pick the cube", "place the cube"][i],
                "so100",
                "teleop",
            )
            assert ep.meta["lerobot_final_obs_repeated"] is True and ep.control_hz == 10.0
    # resize on request, passive import, success flags
    import_lerobot(src, out, size=16, actions=False, success="all", overwrite=True, progress=False)
    with Dataset(out) as ds:
        assert ds[0].frames("top").shape == (6, 16, 16, 3) and ds[0].actions is None
        assert [v.success for v in ds] == [True, True] and ds[0].kind == "video"


def test_image_features_embedded_in_parquet_import(tmp_path, moving_square):
    import imageio.v3 as iio

    src = tmp_path / "v21"
    frames = make_v21(src, moving_square)
    info = json.loads((src / "meta" / "info.json").read_text())
    info["features"]["observation.images.side"] = {
        "dtype": "image",
        "shape": [24, 32, 3],
        "names": ["height", "width", "channel"],
    }
    (src / "meta" / "info.json").write_text(json.dumps(info))
    for i, f in enumerate(frames):
        path = src / f"data/chunk-000/episode_{i:06d}.parquet"
        cells = [{"bytes": iio.imwrite("<bytes>", 255 - x, extension=".png"), "path": None} for x in f]
        pq.write_table(pq.read_table(path).append_column("observation.images.side", pa.array(cells)), path)
    import_lerobot(src, tmp_path / "o.hdf5", camera="side", success="all", actions=False, progress=False)
    with Dataset(tmp_path / "o.hdf5") as ds:
        np.testing.assert_array_equal(ds[1].frames("side"), 255 - frames[1])  # PNG is lossless


# ----------------------------------------------------------------------------------------- bad input


def test_bad_folders_get_clear_errors(tmp_path, moving_square):
    with pytest.raises(GcrError, match="not a LeRobot dataset folder: no meta/info.json"):
        import_lerobot(tmp_path, tmp_path / "o.hdf5", progress=False)
    src = tmp_path / "v21"
    make_v21(src, moving_square)
    info = json.loads((src / "meta" / "info.json").read_text())
    (src / "meta" / "info.json").write_text(json.dumps({**info, "codebase_version": "v1.6"}))
    with pytest.raises(GcrError, match=r"codebase_version 'v1.6' is not supported; gcr reads v3.0, v2.1, v2.0"):
        import_lerobot(src, tmp_path / "o.hdf5", progress=False)
    (src / "meta" / "info.json").write_text(json.dumps(info))
    with pytest.raises(GcrError, match=r"no camera 'wrist'; cameras there are: top \(observation.images.top\)"):
        import_lerobot(src, tmp_path / "o.hdf5", camera="wrist", progress=False)
    video = src / "videos/chunk-000/observation.images.top/episode_000001.mp4"
    good = video.read_bytes()
    video.write_bytes(good[: len(good) // 3])
    with pytest.raises(GcrError, match="episode_000001.mp4: .*(corrupt|truncated)"):
        import_lerobot(src, tmp_path / "o.hdf5", progress=False)
    video.unlink()
    with pytest.raises(GcrError, match="episode_000001.mp4: missing video file"):
        import_lerobot(src, tmp_path / "o.hdf5", progress=False)
    assert not (tmp_path / "o.hdf5").exists() and not list(tmp_path.glob(".o.hdf5*"))  # no half-written store
    video.write_bytes(good)
    data = src / "data/chunk-000/episode_000000.parquet"
    data.write_bytes(b"PAR1 this is not parquet")
    with pytest.raises(GcrError, match="episode_000000.parquet: cannot read as parquet"):
        import_lerobot(src, tmp_path / "o.hdf5", progress=False)
    (src / "meta" / "episodes.jsonl").write_text("")
    with pytest.raises(GcrError, match="empty dataset"):
        import_lerobot(src, tmp_path / "o.hdf5", progress=False)


def test_failed_import_keeps_the_existing_store(store, tmp_path, moving_square):
    path, _ = store
    src = tmp_path / "v21"
    make_v21(src, moving_square)
    (src / "videos/chunk-000/observation.images.top/episode_000001.mp4").unlink()  # fails on the 2nd episode
    before = path.read_bytes()
    with pytest.raises(GcrError, match="already exists.*--overwrite"):
        import_lerobot(src, path, progress=False)
    with pytest.raises(GcrError, match="missing video file"):
        import_lerobot(src, path, overwrite=True, progress=False)
    assert path.read_bytes() == before


def test_success_must_be_known(tmp_path, moving_square):
    src = tmp_path / "v21"
    make_v21(src, moving_square)
    info = json.loads((src / "meta" / "info.json").read_text())
    del info["features"]["next.reward"]
    (src / "meta" / "info.json").write_text(json.dumps(info))
    with pytest.raises(GcrError, match="no success information .*--success all"):
        import_lerobot(src, tmp_path / "x.hdf5", progress=False)
    with pytest.raises(GcrError, match="last-reward needs a next.reward column"):
        import_lerobot(src, tmp_path / "x.hdf5", success="last-reward", progress=False)
    with pytest.raises(GcrError, match="no column 'done' for --success-column; columns: .*next.done"):
        import_lerobot(src, tmp_path / "x.hdf5", success_column="done", progress=False)
    summary = import_lerobot(src, tmp_path / "x.hdf5", success_column="next.done", progress=False)
    assert summary.successes == 2 and summary.success_rule == "column next.done"


def test_export_refuses_to_overwrite_and_replaces_atomically(store, tmp_path):
    path, _ = store
    out = tmp_path / "lr"
    export_lerobot(path, out, camera="front", progress=False)
    with pytest.raises(GcrError, match="already exists; pass --overwrite"):
        export_lerobot(path, out, progress=False)
    with pytest.raises(GcrError, match="has no camera 'top'; it has front, wrist"):
        export_lerobot(path, out, camera="top", overwrite=True, progress=False)
    assert (out / "meta" / "info.json").exists()  # the failed export left the old folder alone
    export_lerobot(path, out, episodes=[0], overwrite=True, progress=False)
    assert json.loads((out / "meta" / "info.json").read_text())["total_episodes"] == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lr", "store.hdf5"]


# ------------------------------------------------------------------------------------------------ CLI


def test_cli_round_trip_and_help(store, tmp_path, capsys):
    path, _ = store
    assert run("export-lerobot", str(path), "--out", str(tmp_path / "lr"), "--camera", "front") == 0
    assert "Wrote LeRobot v3.0 dataset" in capsys.readouterr().out
    assert (
        run(
            "import-lerobot",
            str(tmp_path / "lr"),
            "--out",
            str(tmp_path / "b.hdf5"),
            "--success",
            "none",
            "--embodiment",
            "so100",
        )
        == 0
    )
    assert "Imported 3 LeRobot v3.0 episodes" in capsys.readouterr().out
    with Dataset(tmp_path / "b.hdf5") as ds:
        assert [(v.success, v.embodiment) for v in ds] == [(False, "so100")] * 3
    with pytest.raises(SystemExit):
        run("import-lerobot", "--help")
    text = capsys.readouterr().out
    assert "last-reward" in text and "v2.1" in text and "RLPD" in text
    assert data_cli.LEROBOT_SUCCESS_RULES == lerobot.SUCCESS_RULES
    assert data_cli.LEROBOT_READ_VERSIONS == lerobot.READ_VERSIONS
