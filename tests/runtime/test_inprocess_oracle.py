"""``gcr train --reward oracle`` in process: every stored frame is labelled with the env's Φ, and resume keeps them."""

import csv
import json

import h5py
import numpy as np
import pytest

import gcr.envs
from gcr.cli import main
from gcr.reward.oracle import ORACLE_VERSION, oracle_potential
from gcr.runtime.loops import LearnerLoop

#: A short state-SAC run on the real pick_cube env, sized for a test: 20-step episodes, tiny networks.
TINY = [
    "env.episode_length=20",
    "sac.num_critics=2",
    "sac.hidden_dims=[32,32]",
    "sac.batch_size=16",
    "sac.random_steps=20",
    "sac.buffer_capacity=4000",
    "learner.start_after=16",
    "runtime.checkpoint_every_env_steps=40",
    "runtime.log_every_env_steps=20",
]


@pytest.fixture
def recorded_phi(monkeypatch):
    """The env's own oracle_potential() after every reset and step of the run, by the state's bytes."""
    seen: dict[bytes, float] = {}
    make = gcr.envs.make

    def recording_make(*args, **kw):
        env = make(*args, **kw)

        def record(method):
            def call(*a, **k):
                out = method(*a, **k)
                obs = out[0]
                seen[obs["proprio"].tobytes() + obs["privileged"].tobytes()] = env.oracle_potential()
                return out

            return call

        env.reset, env.step = record(env.reset), record(env.step)
        return env

    monkeypatch.setattr(gcr.envs, "make", recording_make)
    return seen


def _stored(run):
    """(frame keys, Φ) of every frame in the last checkpoint's replay buffer, and its label table."""
    ckpt = run / "learner" / (run / "learner" / "LATEST").read_text().strip()
    with h5py.File(ckpt / "replay.h5") as f:
        keys = [p.tobytes() + q.tobytes() for p, q in zip(f["proprio"][()], f["privileged"][()])]
        phi, ids = f["phi"][()], f["frame_id"][()]
    labels = np.load(ckpt / "labels_online.npz")
    return keys, phi, ids, labels, json.loads((ckpt / "state.json").read_text())


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_an_oracle_run_labels_every_frame_with_the_envs_potential_and_resumes(tmp_path, recorded_phi, capsys):
    run = tmp_path / "run"
    sets = [x for s in TINY for x in ("--set", s)]
    args = ["train", "--task", "pick_cube", "--reward", "oracle", "--agent", "sac", "--run", str(run), "--quiet"]
    assert main([*args, "--env-steps", "40", *sets]) == 0
    ep = _rows(run / "episodes.csv")
    assert [int(r["env_steps"]) for r in ep] == [20, 40]
    metrics = _rows(run / "metrics.csv")
    assert float(metrics[-1]["phi_labelled_frac"]) == 1.0 and int(metrics[-1]["updates"]) > 0
    keys, phi, ids, labels, state = _stored(run)
    assert state["env_steps"] == 40 and len(keys) == 42  # two 20-step episodes: 21 frames each
    assert not (run / "reward_learner").exists()  # no reward model was trained
    np.testing.assert_array_equal(phi, [recorded_phi[k] for k in keys])  # Φ of exactly those states
    assert phi.min() < phi.max()
    np.testing.assert_array_equal(labels["phi"][: len(ids)], phi)
    assert set(labels["version"][: len(ids)]) == {ORACLE_VERSION}

    assert main(["train", "--resume", str(run), "--quiet", "--set", "budget.env_steps=80"]) == 0
    assert "resuming" in capsys.readouterr().err
    assert [int(r["env_steps"]) for r in _rows(run / "episodes.csv")] == [20, 40, 60, 80]
    keys2, phi2, _, labels2, state2 = _stored(run)
    assert state2["env_steps"] == 80 and len(keys2) == 84
    np.testing.assert_array_equal(phi2[:42], phi)  # the labels stored before the resume are kept
    np.testing.assert_array_equal(phi2, [recorded_phi[k] for k in keys2])
    assert float(_rows(run / "metrics.csv")[-1]["phi_labelled_frac"]) == 1.0


def test_rlpd_demos_get_the_oracle_potential_of_the_state_the_file_records(synthetic_demos, tiny_config):
    from gcr.data.hdf5 import Dataset

    cfg = tiny_config(synthetic_demos, reward="oracle", videos=())
    assert cfg.validate().agent == "rlpd"
    learner = LearnerLoop.create(cfg)
    with Dataset(synthetic_demos) as ds:
        want = np.concatenate([oracle_potential("pick_cube", ev.proprio, ev.privileged) for ev in ds.successful()])
    n = learner.demos.num_frames
    assert n == len(want)
    np.testing.assert_array_equal(learner.demo_labels.phi[:n], want)
    batch = learner.demos.sample(64, require_phi=True)  # every demo transition is drawable
    np.testing.assert_array_equal(batch["phi"], want[batch["ids"]])
    assert not np.isnan(batch["phi_next"]).any()
