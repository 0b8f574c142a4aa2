"""Operator demos into the HDF5 store, driven by a ScriptedDevice on pick_cube at 16 px."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest

from gcr.data.hdf5 import Dataset, DatasetWriter
from gcr.envs import EnvConfig, make
from gcr.teleop import ScriptedDevice, TeleopState
from gcr.teleop.record import RecordConfig, collect_teleop, record_demos

LEN = 8


@pytest.fixture(scope="module")
def env():
    e = make("pick_cube", EnvConfig(image_size=16, cameras=("front", "wrist"), episode_length=LEN))
    yield e
    e.close()


def scripted(n, success_at=None, stop_at=None, seed=0):
    rng = np.random.default_rng(seed)
    states = []
    for i in range(n):
        a = rng.uniform(-1, 1, 4).astype(np.float32)
        states.append(TeleopState(action=a, success=i == success_at, stop=i == stop_at, stamp=float(i)))
    return states


def test_record_demos_writes_operator_episodes(env, tmp_path):
    out = tmp_path / "teleop.hdf5"
    first = scripted(LEN, success_at=3, seed=1)
    second = scripted(LEN, seed=2)  # never marked: a failure of full length
    device = ScriptedDevice(first + second)
    cfg = RecordConfig(episodes=2, post_success_steps=2, realtime=False)
    with DatasetWriter(out, task="pick_cube") as writer:
        summary = record_demos(env, device, writer, cfg, log=lambda m: None)
    assert summary["episodes"] == 2 and summary["per_kind"]["teleop"]["success"] == 1 and not summary["stopped"]
    with Dataset(out) as ds:
        a, b = ds[0], ds[1]
        assert a.kind == "teleop" and a.success and not b.success
        # Marked at tick 3, two more ticks: actions 0..5 are the device's first six.
        assert a.num_steps == 6 and b.num_steps == LEN
        np.testing.assert_array_equal(a.actions, np.stack([s.action for s in first[:6]]))
        np.testing.assert_array_equal(b.actions, np.stack([s.action for s in first[6:] + second[: LEN - 2]]))
        np.testing.assert_array_equal(a.step_success, [0, 0, 0, 1, 1, 1])
        np.testing.assert_array_equal(a.rewards, a.step_success.astype(np.float32))
        assert not b.step_success.any()
        m = a.meta
        assert m["operator_success_step"] == 3 and m["device"] == "ScriptedDevice"
        # The simulator's own flag is kept for comparison (random motion does not lift the cube).
        assert m["sim_success"] is False and len(m["sim_step_success"]) == 6
        assert a.frames("front").shape == (7, 16, 16, 3) and a.frames("wrist").shape == (7, 16, 16, 3)
        assert a.proprio.shape[0] == 7


def test_estop_discards_the_current_episode_and_keeps_earlier_ones(env, tmp_path):
    out = tmp_path / "teleop.hdf5"
    states = scripted(4, success_at=2) + scripted(LEN, stop_at=5)  # episode 1 takes 4 polls
    cfg = RecordConfig(episodes=3, post_success_steps=1, realtime=False)
    messages = []
    with DatasetWriter(out, task="pick_cube") as writer:
        summary = record_demos(env, ScriptedDevice(states), writer, cfg, log=messages.append)
    assert summary["stopped"] and summary["episodes"] == 1
    assert any("e-stop" in m and "discarded" in m for m in messages)
    # Append a second session to the same store.
    with DatasetWriter(out, task="pick_cube", append=True) as writer:
        record_demos(
            env,
            ScriptedDevice(scripted(LEN, success_at=0)),
            writer,
            RecordConfig(episodes=1, post_success_steps=0, realtime=False),
            log=lambda m: None,
        )
    with Dataset(out) as ds:
        assert len(ds) == 2 and [e.num_steps for e in ds] == [4, 1] and all(e.success for e in ds)


def test_none_action_holds_the_gripper_and_the_loop_keeps_the_rate(env, tmp_path):
    grip = np.array([0.5, 0, 0, 1.0], np.float32)
    device = ScriptedDevice([TeleopState(action=grip), TeleopState(action=None)])
    cfg = RecordConfig(episodes=1, realtime=True, hz=40.0, post_success_steps=None)
    with DatasetWriter(tmp_path / "t.hdf5", task="pick_cube") as writer:
        t0 = time.monotonic()
        summary = record_demos(env, device, writer, cfg, log=lambda m: None)
        elapsed = time.monotonic() - t0
    # LEN ticks at 40 Hz: at least LEN - 1 periods (the last tick does not wait).
    assert elapsed >= (LEN - 1) / 40 - 0.01
    with Dataset(tmp_path / "t.hdf5") as ds:
        acts = ds[0].actions
        np.testing.assert_array_equal(acts[0], grip)
        np.testing.assert_array_equal(acts[1:], np.tile([0, 0, 0, 1.0], (LEN - 1, 1)))
        assert ds[0].control_hz == 40.0
    assert summary["per_kind"]["teleop"]["steps"] == LEN


def test_wrong_action_shape_is_a_clear_error(env, tmp_path):
    device = ScriptedDevice([TeleopState(action=np.zeros(7, np.float32))])
    with DatasetWriter(tmp_path / "t.hdf5", task="pick_cube") as writer:
        with pytest.raises(Exception, match="takes \\(4,\\).*action_names"):
            record_demos(env, device, writer, RecordConfig(episodes=1, realtime=False), log=lambda m: None)


def test_collect_teleop_opens_the_task_and_checks_the_output(tmp_path):
    out = tmp_path / "c.hdf5"
    out.write_bytes(b"")
    with pytest.raises(Exception, match="already exists"):
        collect_teleop(ScriptedDevice([]), str(out), "pick_cube")
    out.unlink()
    summary = collect_teleop(
        ScriptedDevice(scripted(3, success_at=1)),
        str(out),
        "pick_cube",
        EnvConfig(image_size=16, cameras=("front",), episode_length=3),
        RecordConfig(episodes=1, realtime=False),
        view=False,
    )
    assert summary["episodes"] == 1
    with Dataset(out) as ds:
        assert ds.env_args["env_name"] == "pick_cube" and ds[0].cameras == ["front"]


def test_cli_teleop_without_display_fails_cleanly(tmp_path):
    env = {k: v for k, v in __import__("os").environ.items() if k not in ("DISPLAY", "PYNPUT_BACKEND")}
    out = tmp_path / "k.hdf5"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "gcr.cli",
            "collect",
            "--teleop",
            "keyboard",
            "--task",
            "pick_cube",
            "--image-size",
            "16",
            "--cameras",
            "front",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert r.returncode == 2 and "DISPLAY" in r.stderr and "Traceback" not in r.stderr
    assert not out.exists()
