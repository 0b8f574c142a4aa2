"""`gcr collect`: scripted rollouts into the store, and Ctrl-C keeps what was written."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from gcr.data.collect import CollectConfig, collect
from gcr.data.hdf5 import Dataset
from gcr.envs import EnvConfig


def test_collect_writes_labelled_episodes(tmp_path):
    out = tmp_path / "pc.hdf5"
    cfg = CollectConfig(
        task="pick_cube",
        expert=2,
        near_miss=1,
        random=1,
        seed=3,
        env=EnvConfig(image_size=32, cameras=("front", "wrist")),
    )
    summary = collect(cfg, str(out), progress=False)
    assert summary["episodes"] == 4 and not summary["interrupted"]
    with Dataset(out) as ds:
        kinds = [ep.kind for ep in ds]
        assert kinds == ["expert", "expert", "near_miss", "random"]
        assert [ep.success for ep in ds] == [True, True, False, False]
        ep = ds[0]
        assert ep.cameras == ["front", "wrist"]
        frames = ep.frames("front")
        assert frames.shape == (ep.num_steps + 1, 32, 32, 3) and frames.dtype == np.uint8
        assert ep.actions.shape == (ep.num_steps, 4)
        assert ep.step_success[-1] and ep.rewards[-1] == 1.0
        assert ep.task == "pick_cube" and ep.embodiment == "panda" and ep.control_hz == 10.0
        # Different seeds, different demos.
        assert not np.allclose(ds[0].privileged[0], ds[1].privileged[0])


@pytest.mark.slow
def test_ctrl_c_keeps_finished_episodes(tmp_path):
    out = tmp_path / "interrupted.hdf5"
    cmd = [
        sys.executable,
        "-m",
        "gcr.cli",
        "collect",
        "--task",
        "pick_cube",
        "--expert",
        "50",
        "--cameras",
        "front",
        "--image-size",
        "32",
        "--out",
        str(out),
    ]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ, PYTHONUNBUFFERED="1")
    )
    deadline = time.time() + 240
    seen = ""
    while time.time() < deadline:  # wait until tqdm reports two finished episodes
        chunk = proc.stderr.read1(4096) if hasattr(proc.stderr, "read1") else os.read(proc.stderr.fileno(), 4096)
        seen += chunk.decode() if isinstance(chunk, bytes) else chunk
        if "2/50" in seen:
            break
    assert "2/50" in seen, seen[-2000:]
    proc.send_signal(signal.SIGINT)
    stdout, _ = proc.communicate(timeout=120)
    assert proc.returncode == 130
    assert "interrupted; kept" in stdout
    with Dataset(out) as ds:
        assert 2 <= len(ds) < 50
        assert all(ep.success for ep in ds)
        assert ds[len(ds) - 1].frames("front").shape[1:] == (32, 32, 3)
