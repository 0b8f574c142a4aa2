import numpy as np
import pytest
import torch

from gcr.agents import ObsSpec

torch.set_num_threads(1)

STATE = ObsSpec(action_dim=4, proprio_dim=5, privileged_dim=3)
PIXELS = ObsSpec(action_dim=3, proprio_dim=4, cameras=("front", "wrist"), image_size=20)


def make_obs(spec: ObsSpec, value: float, batch: int | None = None) -> dict:
    """An observation whose every entry encodes ``value`` (so tests can tell frames apart)."""
    lead = () if batch is None else (batch,)
    obs = {"images": {c: np.full((*lead, *spec.image_shape), int(value) % 256, np.uint8) for c in spec.cameras}}
    if spec.proprio_dim:
        obs["proprio"] = np.full((*lead, spec.proprio_dim), value, np.float32)
    if spec.privileged_dim:
        obs["privileged"] = np.full((*lead, spec.privileged_dim), -value, np.float32)
    return obs


def random_batch(spec: ObsSpec, n: int, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)

    def obs():
        o = {"images": {c: rng.integers(0, 256, (n, *spec.image_shape), dtype=np.uint8) for c in spec.cameras}}
        if spec.proprio_dim:
            o["proprio"] = rng.normal(size=(n, spec.proprio_dim)).astype(np.float32)
        if spec.privileged_dim:
            o["privileged"] = rng.normal(size=(n, spec.privileged_dim)).astype(np.float32)
        return o

    return {
        "obs": obs(),
        "next_obs": obs(),
        "action": rng.uniform(-1, 1, (n, spec.action_dim)).astype(np.float32),
        "reward": (rng.random(n) < 0.3).astype(np.float32),
        "phi": rng.random(n).astype(np.float32),
        "phi_next": rng.random(n).astype(np.float32),
        "terminated": rng.random(n) < 0.1,
        "truncated": np.zeros(n, bool),
    }


@pytest.fixture
def state_spec():
    return STATE


@pytest.fixture
def pixel_spec():
    return PIXELS


@pytest.fixture
def obs_factory():
    return make_obs


@pytest.fixture
def batch_factory():
    return random_batch
