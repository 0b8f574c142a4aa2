"""Observation and action checks shared by the agent and the replay buffer.

A wrong shape caught here names the key, the expected and the received shape; caught later it
is an opaque matmul error deep inside an update, or worse, a silent broadcast.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from gcr.agents.config import ObsSpec
from gcr.errors import GcrError


def _shape(x) -> tuple:
    return tuple(getattr(x, "shape", np.shape(x)))


def check_obs(spec: ObsSpec, obs, *, batched: bool | None, what: str = "observation") -> tuple[dict, int | None]:
    """Validate ``obs`` against ``spec`` and return (NumPy obs dict, batch size or None).

    ``batched`` None accepts either (decided by the proprio/privileged/image rank). Keys the
    spec does not use (e.g. ``privileged`` for a pixel agent) are ignored; images stay uint8,
    vectors become float32.
    """
    if not isinstance(obs, Mapping):
        raise GcrError(
            f"{what} must be a dict with 'proprio', 'privileged' and 'images' "
            f"(gcr's observation layout), got {type(obs).__name__}"
        )
    out: dict = {"images": {}}
    batch: int | None = None
    decided = batched

    def lead(name: str, shape: tuple, core: tuple) -> None:
        nonlocal batch, decided
        if decided is None:
            decided = len(shape) == len(core) + 1
        want = ("B", *core) if decided else core
        ok = len(shape) == len(want) and tuple(shape[len(shape) - len(core) :]) == core
        if not ok:
            raise GcrError(
                f"{what}: {name} has shape {shape}, expected {want} from the agent's ObsSpec; "
                "build the agent/buffer with ObsSpec.from_env(env) for this env, or fix the observation"
            )
        if decided:
            if batch is None:
                batch = int(shape[0])
            elif shape[0] != batch:
                raise GcrError(
                    f"{what}: {name} has {shape[0]} rows but other keys have {batch}; "
                    "every key of a batch needs the same leading size"
                )

    for key in ("proprio", "privileged"):
        dim = getattr(spec, f"{key}_dim")
        if not dim:
            continue
        if key not in obs or obs[key] is None:
            raise GcrError(
                f"{what} has no {key!r} but the agent's ObsSpec needs {key}_dim={dim}; "
                "pass the env's full observation dict"
            )
        arr = np.asarray(obs[key])
        if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
            raise GcrError(f"{what}: {key} must be numeric, got dtype {arr.dtype}")
        lead(key, arr.shape, (dim,))
        out[key] = arr.astype(np.float32, copy=False)
    if spec.cameras:
        images = obs.get("images")
        if not isinstance(images, Mapping):
            raise GcrError(
                f"{what} has no 'images' dict but the agent's ObsSpec needs cameras {list(spec.cameras)}; "
                f"make the env with cameras={tuple(spec.cameras)}"
            )
        for cam in spec.cameras:
            if cam not in images:
                raise GcrError(
                    f"{what}: camera {cam!r} is missing (got {sorted(images)}); "
                    f"make the env with cameras={tuple(spec.cameras)}"
                )
            arr = np.asarray(images[cam])
            if arr.dtype != np.uint8:
                raise GcrError(
                    f"{what}: camera {cam!r} has dtype {arr.dtype}; pass the raw uint8 HxWx3 frames "
                    "(the buffer stores uint8 and the encoder scales them)"
                )
            lead(f"images[{cam!r}]", arr.shape, spec.image_shape)
            out["images"][cam] = arr
    if decided is None:
        raise GcrError(f"{what}: the ObsSpec uses no observation key (all dims 0 and no cameras)")
    return out, (batch if decided else None)


def check_action(spec: ObsSpec, action, *, batched: bool, what: str = "action") -> np.ndarray:
    arr = np.asarray(action, dtype=np.float32)
    want = (arr.shape[0], spec.action_dim) if batched and arr.ndim == 2 else (spec.action_dim,)
    if (batched and (arr.ndim != 2 or arr.shape[1] != spec.action_dim)) or (not batched and arr.shape != want):
        raise GcrError(
            f"{what} has shape {arr.shape}, expected {('B', spec.action_dim) if batched else want} "
            f"(the agent's ObsSpec.action_dim is {spec.action_dim}); check the env's action space"
        )
    return arr


def index_obs(obs: dict, idx) -> dict:
    """Rows ``idx`` of every array of an obs dict (nested images included)."""
    return {k: ({c: a[idx] for c, a in v.items()} if k == "images" else v[idx]) for k, v in obs.items()}
