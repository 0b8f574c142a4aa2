"""`gcr goal train` and the `classifier` goal plug-in: labelled frames → held-out accuracy → success flags."""

import json
import subprocess
import sys

import numpy as np
import pytest

from gcr.cli import main
from gcr.data.episode import Episode
from gcr.data.hdf5 import DatasetWriter
from gcr.errors import GcrError
from gcr.goals.base import describe, load_classifier
from gcr.goals.classifier import (
    GoalTrainConfig,
    LabelledEpisode,
    LearnedGoal,
    load_success_net,
    metrics,
    split_episodes,
    train_success_classifier,
)


def square_frame(rng, success: bool, size: int = 16) -> np.ndarray:
    """A grey floor with noise; the 'object' is a green square in the goal corner once the goal holds,
    a red one anywhere in the top half before."""
    f = np.clip(rng.normal(90, 12, (size, size, 3)), 0, 255).astype(np.uint8)
    s = size // 4
    if success:
        y, x = size - s - 1, size - s - 1
        f[y : y + s, x : x + s] = (40, 220, 40)
    else:
        y, x = rng.integers(0, size // 2 - s), rng.integers(0, size - s)
        f[y : y + s, x : x + s] = (220, 40, 40)
    return f


def synthetic_episode(rng, success: bool, steps: int = 12) -> Episode:
    flags = np.zeros(steps, bool)
    if success:
        flags[steps // 2 :] = True  # the goal holds from the middle on
    # Frame t+1 is the observation after action t: it shows what step_success[t] says.
    frames = np.stack([square_frame(rng, False)] + [square_frame(rng, f) for f in flags])
    return Episode(
        images={"front": frames, "wrist": frames[..., ::-1].copy()},
        task="toy",
        kind="expert" if success else "near_miss",
        success=success,
        proprio=np.zeros((steps + 1, 3), np.float32),
        actions=np.zeros((steps, 4), np.float32),
        rewards=flags.astype(np.float32),
        step_success=flags,
    )


@pytest.fixture(scope="module")
def toy_data(tmp_path_factory):
    path = tmp_path_factory.mktemp("goal") / "toy.hdf5"
    rng = np.random.default_rng(0)
    with DatasetWriter(path, task="toy") as w:
        for i in range(8):
            w.add(synthetic_episode(rng, success=i % 2 == 0))
    return path


def test_metrics_and_confusion_counts():
    m = metrics(np.array([1, 1, 0, 0, 0, 1], bool), np.array([1, 0, 0, 0, 0, 1], bool))
    assert (m["tp"], m["fp"], m["tn"], m["fn"]) == (2, 1, 3, 0)
    assert m["accuracy"] == pytest.approx(5 / 6) and m["balanced_accuracy"] == pytest.approx((1 + 3 / 4) / 2)
    assert m["majority_baseline"] == pytest.approx(4 / 6)


def test_split_holds_out_whole_episodes_of_both_outcomes():
    eps = [
        LabelledEpisode("f", f"demo_{i}", np.zeros((3, 4, 4, 3), np.uint8), np.array([0, 0, i < 3], bool))
        for i in range(7)
    ]
    train, val = split_episodes(eps, 0.25, seed=0)
    assert len(train) + len(val) == 7 and not {e.name for e in train} & {e.name for e in val}
    assert any(e.has_success for e in val) and any(not e.has_success for e in val)
    with pytest.raises(GcrError, match="val_fraction"):
        split_episodes(eps, 1.0, 0)


def test_cli_trains_and_reports_held_out_accuracy(toy_data, tmp_path, capsys):
    out = tmp_path / "clf"
    assert (
        main(
            [
                "goal",
                "train",
                "--data",
                str(toy_data),
                "--out",
                str(out),
                "--camera",
                "front",
                "--steps",
                "60",
                "--batch-size",
                "32",
                "--quiet",
            ]
        )
        == 0
    )
    printed = capsys.readouterr().out
    assert "held-out accuracy" in printed and "--goal-option path=" in printed
    summary = json.loads((out / "summary.json").read_text())
    assert summary["episodes"] == {**summary["episodes"], "train": 6, "val": 2}
    val = summary["val"]
    assert val["frames"] == 24 and val["positives"] == 6
    assert val["accuracy"] >= 0.9 and val["balanced_accuracy"] >= 0.9  # chance: 0.75 / 0.5
    assert "held-out" in (out / "summary.md").read_text()
    assert sorted(p.name for p in out.iterdir()) == [
        "goal_classifier.json",
        "goal_classifier.safetensors",
        "summary.json",
        "summary.md",
    ]

    # The plug-in loads the folder and labels fresh frames as the held-out metrics promise.
    clf = load_classifier("classifier", "toy", {"path": str(out)})
    assert isinstance(clf, LearnedGoal) and describe(clf)["cameras"] == ["front"]
    assert describe(clf)["options"]["threshold"] == 0.5 and describe(clf)["trained"]["image_size"] == 16
    rng = np.random.default_rng(5)
    truth = [bool(i % 2) for i in range(20)]
    steps = [{"images": {"front": square_frame(rng, t)}, "episode": 0, "t": i} for i, t in enumerate(truth)]
    labels = clf.classify(steps)
    assert np.mean(np.array(labels) == np.array(truth)) >= 0.9
    # In simulation the queries carry the simulator's flag: the plug-in counts how it agrees.
    sim = [{**s, "t": 100 + i, "sim_success": t} for i, (s, t) in enumerate(zip(steps, truth))]
    sim_labels = clf.classify(sim)
    st = clf.stats()
    assert st["sim_tp"] == sum(a and b for a, b in zip(sim_labels, truth))
    assert st["sim_tp"] + st["sim_fp"] + st["sim_fn"] + st["sim_tn"] == 20
    assert st["sim_fp"] == sum(a and not b for a, b in zip(sim_labels, truth))
    # Frames of another size are resized; bad ones are counted, not raised.
    big = np.repeat(np.repeat(square_frame(rng, True), 2, axis=0), 2, axis=1)
    assert clf.classify([{"images": {"front": big}}, {"images": {}}, {"images": {"front": big[..., :2]}}]) == [
        True,
        False,
        False,
    ]
    assert clf.stats()["bad_input"] == 2
    never = load_classifier("classifier", "toy", {"path": str(out), "threshold": 1.0})
    assert never.classify(steps) == [False] * 20


def test_checkpoint_errors(tmp_path, toy_data):
    with pytest.raises(GcrError, match="path=DIR"):
        load_classifier("classifier", "toy", {})
    with pytest.raises(GcrError, match="no goal classifier checkpoint"):
        load_classifier("classifier", "toy", {"path": str(tmp_path)})
    (tmp_path / "goal_classifier.safetensors").write_bytes(b"")
    (tmp_path / "goal_classifier.json").write_text(json.dumps({"format": "gcr-reward"}))
    with pytest.raises(GcrError, match="not a goal classifier checkpoint"):
        load_success_net(tmp_path)
    with pytest.raises(GcrError, match="no training episodes"):
        train_success_classifier([toy_data], tmp_path / "x", GoalTrainConfig(steps=1, val_fraction=0.9))
    with pytest.raises(GcrError, match="no camera 'side'"):
        train_success_classifier([toy_data], tmp_path / "x", GoalTrainConfig(steps=1, camera="side"))


def test_goal_help(capsys):
    from gcr.cli import build_parser

    with pytest.raises(SystemExit) as e:
        build_parser().parse_args(["goal", "train", "--help"])
    text = capsys.readouterr().out
    assert e.value.code == 0 and "--data" in text and "held-out" in text.replace("\n", " ")


@pytest.mark.slow
def test_pick_cube_frames_through_the_cli(tmp_path):
    """3 expert + 3 near-miss pick_cube episodes at 32 px (~20 s of rollouts on a busy CPU): the held-out
    episodes' success frames are told from failure frames well above chance (balanced accuracy 0.5)."""
    from gcr.data.collect import CollectConfig, collect
    from gcr.envs import EnvConfig

    data = tmp_path / "cube.hdf5"
    collect(
        CollectConfig(
            task="pick_cube", expert=3, near_miss=3, seed=0, env=EnvConfig(image_size=32, cameras=("front",))
        ),
        str(data),
        progress=False,
    )
    out = tmp_path / "clf"
    cmd = [
        sys.executable,
        "-m",
        "gcr.cli",
        "goal",
        "train",
        "--data",
        str(data),
        "--out",
        str(out),
        "--steps",
        "200",
        "--val-fraction",
        "0.34",
        "--quiet",
    ]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    val = json.loads((out / "summary.json").read_text())["val"]
    assert val["positives"] > 0 and val["frames"] > val["positives"]
    assert val["balanced_accuracy"] >= 0.7, val
    bad = subprocess.run(
        [*cmd[:6], str(tmp_path / "missing.hdf5"), "--out", str(out)], capture_output=True, text=True, timeout=300
    )
    assert bad.returncode == 2 and "no such file" in bad.stderr and "Traceback" not in bad.stderr
