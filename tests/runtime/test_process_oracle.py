"""``--reward oracle`` in the process placement: the process learner labels each frame with the task's Φ of
its state as it stores it, as the in-process one does, and no reward role runs."""

import json
import subprocess
import sys

import h5py
import numpy as np
import pytest

from gcr.reward.oracle import ORACLE_VERSION, oracle_potential


@pytest.mark.slow
def test_the_process_learner_labels_every_stored_frame_with_the_oracle(tmp_path, rt):
    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "gcr.cli", "train", "--task", "pick_cube", "--reward", "oracle", "--agent", "sac"]
    cmd += ["--placement", "processes", "--run", str(run), "--cpu", "--env-steps", "40", "--quiet"]
    cmd += [a for s in rt.TINY_SAC_SETS for a in ("--set", s)]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    assert {p.stem for p in (run / "logs").glob("*.log")} == {"actor", "learner", "goal_classifier"}
    ckpt = run / "learner" / (run / "learner" / "LATEST").read_text().strip()
    with h5py.File(ckpt / "replay.h5") as f:
        proprio, privileged, phi, ids = (f[k][()] for k in ("proprio", "privileged", "phi", "frame_id"))
    assert len(ids) == 42  # two 20-step episodes: 21 frames each
    np.testing.assert_array_equal(phi, oracle_potential("pick_cube", proprio, privileged))
    assert phi.min() < phi.max()
    labels = np.load(ckpt / "labels_online.npz")
    np.testing.assert_array_equal(labels["phi"][: len(ids)], phi)
    assert set(labels["version"][: len(ids)]) == {ORACLE_VERSION}
    assert json.loads((ckpt / "state.json").read_text())["updates"] > 0  # its batches found every Φ it needs
