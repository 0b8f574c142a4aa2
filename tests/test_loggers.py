"""Metric sinks: TensorBoard events (tensorboardX) and Weights & Biases, against metrics.csv."""

import csv
import json
import struct
import sys
import types
import zlib
from pathlib import Path

import numpy as np
import pytest

from gcr.errors import GcrError
from gcr.loggers import (
    STEP_TAG,
    TensorBoardSink,
    WandbSink,
    import_wandb,
    log_eval_to_wandb,
    wandb_mode,
)

# --- readers (test only) --------------------------------------------------------------------------


def read_events(logdir: Path, purged: bool = False) -> list[tuple[int, str, float]]:
    """(step, tag, value) of every scalar in ``logdir``'s events files, checking every TFRecord checksum.

    ``purged``: as TensorBoard shows them: a file that starts with a SessionLog START at step P (tensorboardX's
    ``purge_step``) hides what the earlier files logged at P and later. A record cut short at a file's end
    (its writer was killed -9 mid-write) is skipped, as TensorBoard skips it; one cut short elsewhere fails."""
    from tensorboardX.proto import event_pb2
    from tensorboardX.record_writer import masked_crc32c

    out: list[tuple[int, str, float]] = []
    for path in sorted(Path(logdir).glob("events.out.tfevents.*")):
        data, pos = path.read_bytes(), 0
        while pos < len(data):
            if pos + 12 > len(data) or pos + 16 + struct.unpack_from("<Q", data, pos)[0] > len(data):
                break  # the last record, cut short by a kill -9 of its writer (nothing follows it in this file)
            header = data[pos : pos + 8]
            (length,) = struct.unpack("<Q", header)
            assert struct.unpack_from("<I", data, pos + 8)[0] == masked_crc32c(header), f"{path}: bad length crc"
            payload = data[pos + 12 : pos + 12 + length]
            assert struct.unpack_from("<I", data, pos + 12 + length)[0] == masked_crc32c(payload), f"{path}: bad crc"
            pos += 16 + length
            event = event_pb2.Event.FromString(payload)
            if purged and event.HasField("session_log") and event.session_log.status == event.session_log.START:
                out = [e for e in out if e[0] < event.step]
            out += [(event.step, v.tag, v.simple_value) for v in event.summary.value]
    return out


def read_wandb_records(path: Path) -> list:
    """The records of an offline ``run-ID.wandb`` file: W&B's header, then LevelDB-log blocks of protobufs."""
    from wandb.proto import wandb_internal_pb2

    data = path.read_bytes()
    assert data[:4] == b":W&B"
    records, pos, block, pending = [], 7, 32768, b""
    while pos + 7 <= len(data):
        if block - pos % block < 7:  # a block's tail too short for a header is padding
            pos += block - pos % block
            continue
        crc, length, kind = struct.unpack_from("<IHB", data, pos)
        if length == 0 and kind == 0:
            pos += block - pos % block
            continue
        chunk = data[pos + 7 : pos + 7 + length]
        assert crc == zlib.crc32(bytes([kind]) + chunk), f"{path}: bad checksum at byte {pos}"
        pending += chunk
        pos += 7 + length
        if kind in (1, 4):  # FULL or LAST
            records.append(wandb_internal_pb2.Record.FromString(pending))
            pending = b""
    return records


# --- a fake wandb module, to check exactly what is sent ---------------------------------------------


class FakeRun:
    def __init__(self, kwargs):
        self.kwargs, self.logged, self.metrics, self.finished = kwargs, [], [], False
        self.dir = str(Path(kwargs["dir"]) / "wandb" / f"offline-run-x-{kwargs['id']}" / "files")

    def define_metric(self, name, step_metric=None):
        self.metrics.append((name, step_metric))

    def log(self, data):
        assert not self.finished
        self.logged.append(data)

    def finish(self):
        self.finished = True


class FakeVideo:
    def __init__(self, path, caption=None, format=None):
        assert format == "mp4" and Path(path).stat().st_size > 0  # wandb reads the file when it is made
        self.path, self.caption = path, caption


@pytest.fixture
def fake_wandb(monkeypatch):
    mod = types.ModuleType("wandb")
    mod.runs = []

    def init(**kwargs):
        mod.runs.append(FakeRun(kwargs))
        return mod.runs[-1]

    mod.init, mod.Video = init, FakeVideo
    monkeypatch.setitem(sys.modules, "wandb", mod)
    for var in ("WANDB_API_KEY", "WANDB_MODE"):
        monkeypatch.delenv(var, raising=False)
    return mod


def _sparse_cfg(**runtime):
    from gcr.config import TrainConfig

    cfg = TrainConfig.preset("pick_cube", cpu=True, agent="sac", reward="sparse")
    cfg.dims = {"action": 4, "proprio": 18, "privileged": 10}  # no env needed to create the run
    cfg.update(runtime=runtime)
    return cfg


def _statuses(i: int) -> dict:
    """What the roles' heartbeats would report at row ``i``."""
    return {
        "learner": {
            "env_steps": 100 * i,
            "episodes": 5 * i,
            "recent_return": 0.5 * i,
            "recent_success": 0.25,
            "updates": 40 * i,
            "updates_per_s": 2.0,
            "agent_critic_loss": 1.0 / (i + 1),
        },
        "actor": {"steps_per_s": 8.0, "steps": 100 * i + 3, "unacked": 0, "dropped": 0, "goal_pending": None},
    }


def _rows(run_dir: Path) -> list[dict]:
    with open(run_dir / "metrics.csv") as f:
        return list(csv.DictReader(f))


def _expected(rows: list[dict]) -> list[tuple[int, str, float]]:
    """metrics.csv rows as TensorBoard scalars: every filled column but time_s, tagged with its role's own
    name for it (role/key)."""
    from gcr.runtime.metrics import COLUMN_TAGS

    return [
        (int(r["env_steps"]), COLUMN_TAGS[k], float(v)) for r in rows for k, v in r.items() if v != "" and k != "time_s"
    ]


def _same(events, expected) -> bool:
    """Equal up to order within a row and float32 (events) against 6 decimals (metrics.csv)."""
    got = {(s, t): v for s, t, v in events}
    want = {(s, t): v for s, t, v in expected}
    assert len(got) == len(events) and len(want) == len(expected)  # one value per tag and step
    return got.keys() == want.keys() and all(got[k] == pytest.approx(want[k], rel=1e-6, abs=1e-6) for k in want)


# --- TensorBoard ------------------------------------------------------------------------------------


def test_tensorboard_sink_round_trip_skips_what_is_not_a_number(tmp_path):
    sink = TensorBoardSink(tmp_path)
    sink.log_scalars(
        10,
        {
            "train/success": 0.5,
            "phi/mean": 0.25,
            "skip/nan": float("nan"),
            "skip/none": None,
            "skip/bool": True,
            "train/count": 3,
        },
    )
    sink.log_scalars(20, {"train/success": 1.0})
    sink.close()
    assert read_events(tmp_path) == [
        (10, "train/success", 0.5),
        (10, "phi/mean", 0.25),
        (10, "train/count", 3.0),
        (20, "train/success", 1.0),
    ]
    assert len(list(tmp_path.glob("events.out.tfevents.*"))) == 1


def test_tensorboard_reads_the_events_when_installed(tmp_path):
    ea = pytest.importorskip("tensorboard.backend.event_processing.event_accumulator")
    sink = TensorBoardSink(tmp_path)
    for step in range(3):
        sink.log_scalars(step, {"train/return": float(step)})
    sink.close()
    acc = ea.EventAccumulator(str(tmp_path))
    acc.Reload()
    assert [(e.step, e.value) for e in acc.Scalars("train/return")] == [(0, 0.0), (1, 1.0), (2, 2.0)]


def test_training_run_events_equal_metrics_rows_and_wandb_gets_the_same_scalars(tmp_path, fake_wandb):
    from gcr.runtime.run import TrainingRun, create_run

    run_dir = create_run(tmp_path / "run", _sparse_cfg(wandb=True, wandb_project="proj"))
    failed = run_dir / "actor" / "failed"
    failed.mkdir(parents=True)
    frames = np.random.default_rng(0).integers(0, 255, (6, 16, 16, 3), dtype=np.uint8)
    np.savez_compressed(failed / "1-e0-episode000003.npz", frames=frames, episode=3, env_steps=150)

    run = TrainingRun(run_dir, progress=False)
    run.open_loggers()
    for i in range(3):
        run.statuses = lambda i=i: _statuses(i)
        run.write_row()
    run.close_loggers()

    rows = _rows(run_dir)
    assert len(rows) == 3 and _same(read_events(run_dir / "events"), _expected(rows))
    # W&B: one run, named after the folder, offline (no API key), files in the run folder, the whole config
    (wb,) = fake_wandb.runs
    kw = wb.kwargs
    assert (kw["project"], kw["name"], kw["mode"], kw["dir"], kw["resume"]) == (
        "proj",
        "run",
        "offline",
        str(run_dir),
        "allow",
    )
    assert kw["config"] == run.cfg.to_dict() and kw["id"] == json.loads((run_dir / "wandb.json").read_text())["id"]
    assert wb.metrics == [(STEP_TAG, None), ("*", STEP_TAG)] and wb.finished
    scalars, (video,) = wb.logged[:3], wb.logged[3:]
    for row, logged in zip(rows, scalars, strict=True):
        step = int(row["env_steps"])
        assert _same([(step, k, v) for k, v in logged.items()], _expected([row]))  # env_steps is STEP_TAG
    assert scalars[2]["learner/recent_return"] == 1.0
    assert scalars[2]["learner/agent_critic_loss"] == pytest.approx(1 / 3)
    assert scalars[2]["actor/steps_per_s"] == 8.0 and scalars[2]["run/roles_alive"] == 0
    assert video[STEP_TAG] == 150 and "failed episode 3" in video["media/failed_episode"].caption

    # --resume: the same W&B run, no second config, the logged episode is not logged again
    run = TrainingRun(run_dir, progress=False)
    run.open_loggers()
    run.statuses = lambda: _statuses(4)
    run.write_row()
    run.close_loggers()
    second = fake_wandb.runs[1]
    assert second.kwargs["id"] == kw["id"] and second.kwargs["config"] is None
    assert [set(d) for d in second.logged] == [set(scalars[2])] and second.finished
    assert len(list((run_dir / "events").glob("events.out.tfevents.*"))) == 2
    assert _same(read_events(run_dir / "events"), _expected(_rows(run_dir)))


def test_eval_results_and_videos_go_to_the_runs_wandb_run(tmp_path, fake_wandb):
    from gcr.data.video import write_video
    from gcr.runtime.run import create_run

    run_dir = create_run(tmp_path / "run", _sparse_cfg(wandb=True))
    out = run_dir / "eval"
    write_video(out / "episode_00.mp4", np.zeros((4, 16, 16, 3), np.uint8), fps=5)
    summary = {
        "env_steps": 500,
        "success_rate": 0.5,
        "return_mean": 2.0,
        "results": [
            {"episode": 0, "seed": 7, "success": True, "video": "episode_00.mp4"},
            {"episode": 1, "seed": 8, "success": False},
        ],
    }
    assert log_eval_to_wandb(run_dir, summary, out)
    (wb,) = fake_wandb.runs
    assert wb.kwargs["job_type"] == "eval" and wb.finished
    assert wb.logged[0] == {"eval/success_rate": 0.5, "eval/return_mean": 2.0, STEP_TAG: 500}
    assert wb.logged[1][STEP_TAG] == 500 and wb.logged[1]["media/eval_episode"].path == str(out / "episode_00.mp4")


def test_runs_without_wandb_do_not_touch_it(tmp_path, monkeypatch):
    from gcr.runtime.run import TrainingRun, create_run

    monkeypatch.setitem(sys.modules, "wandb", None)  # any import of wandb would fail
    run_dir = create_run(tmp_path / "run", _sparse_cfg())
    run = TrainingRun(run_dir, progress=False)
    run.open_loggers()
    run.close_loggers()
    assert not log_eval_to_wandb(run_dir, {}, run_dir / "eval") and not (run_dir / "wandb.json").exists()


def test_missing_wandb_package_is_a_clear_error(tmp_path, monkeypatch):
    from gcr.runtime.run import create_run

    monkeypatch.setitem(sys.modules, "wandb", None)
    with pytest.raises(GcrError, match="pip install wandb"):
        import_wandb()
    with pytest.raises(GcrError, match="pip install wandb"):
        create_run(tmp_path / "run", _sparse_cfg(wandb=True))
    assert not (tmp_path / "run").exists()


def test_wandb_mode_defaults_offline_without_an_api_key(monkeypatch):
    monkeypatch.delenv("WANDB_MODE", raising=False)
    monkeypatch.delenv("WANDB_API_KEY", raising=False)
    assert wandb_mode(None) == "offline" and wandb_mode("disabled") == "disabled"
    monkeypatch.setenv("WANDB_API_KEY", "x" * 40)
    assert wandb_mode(None) == "online"
    monkeypatch.setenv("WANDB_MODE", "offline")
    assert wandb_mode(None) == "offline"
    with pytest.raises(GcrError, match="online, offline, disabled"):
        wandb_mode("cloud")
    with pytest.raises(GcrError, match="runtime.wandb_mode"):
        _sparse_cfg(wandb_mode="cloud").validate()


def test_train_cli_wandb_options_set_the_runtime_config(tmp_path, capsys):
    from gcr.cli import main

    assert (
        main(
            [
                "train",
                "--reward",
                "sparse",
                "--agent",
                "sac",
                "--cpu",
                "--wandb",
                "--wandb-project",
                "p",
                "--wandb-name",
                "n",
                "--wandb-mode",
                "offline",
                "--wandb-dir",
                str(tmp_path / "wb"),
                "--print-config",
            ]
        )
        == 0
    )
    rt = json.loads(capsys.readouterr().out)["runtime"]
    assert (rt["wandb"], rt["wandb_project"], rt["wandb_name"], rt["wandb_mode"], rt["wandb_dir"]) == (
        True,
        "p",
        "n",
        "offline",
        str(tmp_path / "wb"),
    )


# --- the real wandb, offline ------------------------------------------------------------------------


def test_real_wandb_offline_run_holds_the_scalars_and_resumes_the_same_id(tmp_path, monkeypatch):
    pytest.importorskip("wandb")
    for var in ("WANDB_API_KEY", "WANDB_MODE", "WANDB_DIR", "WANDB_RUN_ID"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("WANDB_SILENT", "true")
    for var in ("WANDB_CONFIG_DIR", "WANDB_CACHE_DIR", "WANDB_DATA_DIR", "WANDB_ARTIFACT_DIR"):
        monkeypatch.setenv(var, str(tmp_path / "home" / var.lower()))
    from gcr.runtime.run import create_run

    run_dir = create_run(tmp_path / "run", _sparse_cfg(wandb=True))
    cfg = type(_sparse_cfg()).load(run_dir)
    failed = run_dir / "actor" / "failed"
    failed.mkdir(parents=True)
    np.savez_compressed(
        failed / "1-e0-episode000002.npz", frames=np.zeros((5, 16, 16, 3), np.uint8), episode=2, env_steps=150
    )
    sink = WandbSink(run_dir, cfg)
    try:
        sink.log_scalars(100, {"train/success_rate": 0.25, "train/return_mean": float("nan")})
        sink.log_scalars(200, {"train/success_rate": 0.5})
    finally:
        sink.close()  # logs the failed episode as a video, then finishes
    run_id = json.loads((run_dir / "wandb.json").read_text())["id"]
    (path,) = (run_dir / "wandb").glob(f"offline-run-*-{run_id}/run-{run_id}.wandb")
    import time

    time.sleep(1.0)  # offline run folders are named by the second
    resumed = WandbSink(run_dir, cfg)  # a resume: the same W&B run id, its own offline folder (`wandb sync` both)
    try:
        resumed.log_scalars(300, {"train/success_rate": 0.75})
    finally:
        resumed.close()
    assert len(list((run_dir / "wandb").glob(f"offline-run-*-{run_id}/run-{run_id}.wandb"))) == 2
    records = read_wandb_records(path)
    history = []
    for r in records:
        if r.WhichOneof("record_type") == "history":
            items = {(i.key or "/".join(i.nested_key)): json.loads(i.value_json) for i in r.history.item}
            history.append({k: v for k, v in items.items() if not k.startswith("_")})
    assert history[:2] == [{"train/success_rate": 0.25, STEP_TAG: 100}, {"train/success_rate": 0.5, STEP_TAG: 200}]
    (video,) = history[2:]  # a media value's fields are stored flattened under its key
    assert video[STEP_TAG] == 150 and video["media/failed_episode/_type"] == "video-file"
    assert video["media/failed_episode/caption"] == "failed episode 2 (actor step 150)"
    assert (path.parent / "files" / video["media/failed_episode/path"]).stat().st_size > 0
    (run,) = [r.run for r in records if r.WhichOneof("record_type") == "run"]
    assert run.run_id == run_id and run.display_name == "run"
    config = {u.key: json.loads(u.value_json) for u in run.config.update}
    assert config["task"] == "pick_cube" and config["runtime"]["wandb"] is True


def test_a_wandb_run_that_cannot_start_is_a_clear_error_and_eval_only_warns(tmp_path, fake_wandb, caplog):
    from gcr.runtime.run import TrainingRun, create_run

    def init(**kwargs):
        raise TimeoutError("no answer from api.wandb.ai")

    fake_wandb.init = init
    run_dir = create_run(tmp_path / "run", _sparse_cfg(wandb=True, wandb_mode="online"))
    run = TrainingRun(run_dir, progress=False)
    with pytest.raises(GcrError, match="--wandb-mode offline"):
        run.open_loggers()
    assert run.metrics is None  # the TensorBoard writer it had opened is closed again
    assert not log_eval_to_wandb(run_dir, {"env_steps": 1}, run_dir / "eval")
    assert "not sent to W&B" in caplog.text
