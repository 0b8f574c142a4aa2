import json
import threading
import time
from pathlib import Path

import pytest

ROLES = Path(__file__).with_name("roles.py")


def write_synthetic_demos(
    path: Path, *, episodes: int = 4, failures: int = 1, steps: int = 20, size: int = 32, seed: int = 0
) -> Path:
    """A tiny pick_cube-shaped dataset without a simulator: front frames brighten towards the goal.

    Right dims for pick_cube (4-d actions, 18-d proprio, 10-d object state), so the RL learner
    (RLPD demos) and the reward learner (videos) accept it; written in a fraction of a second.
    """
    import numpy as np

    from gcr.data.episode import Episode
    from gcr.data.hdf5 import DatasetWriter

    rng = np.random.default_rng(seed)
    with DatasetWriter(path, task="pick_cube", overwrite=True) as w:
        for i in range(episodes + failures):
            success = i < episodes
            ramp = np.linspace(0, 1, steps + 1)[:, None, None, None]
            base = rng.integers(0, 60, (1, size, size, 3))
            goal = 200 if success else 120
            frames = np.clip(base + ramp * goal + rng.integers(0, 20, (steps + 1, size, size, 3)), 0, 255)
            step_success = np.zeros(steps, bool)
            if success:
                step_success[-3:] = True
            w.add(
                Episode(
                    images={"front": frames.astype(np.uint8)},
                    task="pick_cube",
                    kind="expert" if success else "near_miss",
                    success=success,
                    proprio=rng.normal(size=(steps + 1, 18)).astype(np.float32),
                    privileged=rng.normal(size=(steps + 1, 10)).astype(np.float32),
                    actions=rng.uniform(-1, 1, (steps, 4)).astype(np.float32),
                    rewards=step_success.astype(np.float32),
                    step_success=step_success,
                    control_hz=10.0,
                )
            )
    return path


def tiny_train_config(demos: Path, **changes):
    """Every part of a real run, sized for a test: 32x32 frames, 20-step episodes, tiny networks."""
    from gcr.config import TrainConfig

    sections = {
        "env": {"image_size": 32, "episode_length": 20},
        "budget": {"env_steps": 100_000},
        "sac": {
            "num_critics": 2,
            "hidden_dims": [32, 32],
            "batch_size": 16,
            "random_steps": 20,
            "buffer_capacity": 4000,
        },
        "reward_model": {
            "pretrain_steps": 4,
            "publish_every": 4,
            "batch_size": 4,
            "embed_dim": 16,
            "max_steps_per_s": 4.0,
            "negatives_snapshot_s": 6.0,
            "augment_shift": 0,
        },
        "learner": {
            "start_after": 16,
            "checkpoint_every_s": 5.0,
            "weights_every": 5,
            "phi_batch": 64,
        },
        "actor": {"log_fsync_s": 0.5},
        "runtime": {"log_every_s": 1.0, "heartbeat_s": 0.5, "missed_beats": 8, "auto_restart": 0},
    }
    for key, value in changes.items():
        if isinstance(value, dict) and key in sections:
            sections[key] = {**sections[key], **value}
        else:
            sections[key] = value
    top = {"reward": "gcr", "agent": "rlpd", "demos": str(demos), "videos": (str(demos),)}
    top.update({k: sections.pop(k) for k in list(sections) if k in top})
    return TrainConfig.preset("pick_cube", cpu=True, **top, **sections)


@pytest.fixture(scope="session")
def synthetic_demos(tmp_path_factory):
    return write_synthetic_demos(tmp_path_factory.mktemp("data") / "demos.hdf5")


@pytest.fixture(scope="session")
def tiny_config():
    return tiny_train_config


# --- driving a live run from a test ------------------------------------------------------------


def wait_for(pred, timeout, what, run=None):
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            st = run.statuses() if run is not None else {}
            raise AssertionError(
                f"timed out after {timeout} s waiting for {what}; statuses: "
                + json.dumps(
                    {k: {kk: vv for kk, vv in v.items() if kk != "streams"} for k, v in st.items()}, default=str
                )[:3000]
            )
        time.sleep(0.2)


class Driver:
    """Calls run.tick() in the background, as TrainingRun.run() would."""

    def __init__(self, run):
        self.run, self._stop = run, threading.Event()
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def _loop(self):
        while not self._stop.is_set():
            self.run.tick()
            self._stop.wait(0.2)

    def stop(self):
        self._stop.set()
        self.thread.join(5)


def role_status(run, role, key, default=0):
    v = run.statuses().get(role, {}).get(key)
    return default if v is None else v


#: ``gcr train --set`` values that size a state-SAC run of the CLI for a test (20-step episodes, tiny nets).
TINY_SAC_SETS = (
    "env.episode_length=20",
    "sac.hidden_dims=[32,32]",
    "sac.batch_size=16",
    "sac.random_steps=20",
    "sac.buffer_capacity=4000",
    "learner.start_after=16",
    "runtime.log_every_s=1",
    "runtime.heartbeat_s=0.5",
)


@pytest.fixture(scope="session")
def rt():
    """Helpers for tests of a live TrainingRun: ``wait``, ``st`` (a role's status value), ``Driver``, and the
    CLI's ``TINY_SAC_SETS``."""
    import types

    return types.SimpleNamespace(wait=wait_for, st=role_status, Driver=Driver, TINY_SAC_SETS=TINY_SAC_SETS)
