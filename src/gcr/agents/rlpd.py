"""RLPD: demonstrations with actions in a buffer of their own, mixed into every batch.

Keeping demos apart (instead of pouring them into the online buffer) fixes their share of each
batch at ``demo_fraction`` however much online data arrives, which is RLPD's "symmetric
sampling", and they are never overwritten by the ring.

Human interventions (HIL-SERL). With ``interventions_to_demos`` the demo side of a batch is drawn
from the demonstrations *and* the online buffer's intervened transitions, uniformly over both,
as HIL-SERL adds every intervened step to its demo buffer as well as to its RL buffer. They are
not copied: they stay in the online buffer (and are drawn on the online side too), so they
share its ring and leave it when it wraps.
"""

from __future__ import annotations

import os

import numpy as np

from gcr.agents.config import ObsSpec
from gcr.agents.replay import ReplayBuffer
from gcr.errors import GcrError


def load_demonstrations(
    path: str | os.PathLike,
    spec: ObsSpec,
    *,
    successful_only: bool = True,
    end_on_success: bool = False,
    max_episodes: int | None = None,
    capacity: int | None = None,
    seed: int | None = None,
    phi_dim: int = 1,
) -> ReplayBuffer:
    """A :class:`ReplayBuffer` holding the episodes of a gcr (or robomimic) HDF5 dataset.

    ``end_on_success`` must match the online env: True cuts each demo at its first success
    and marks that step terminal (the env ends episodes there); False keeps whole episodes,
    ending on a time limit (truncation, bootstrapped). Actions are clipped to [-1, 1] as the
    env clips them. Rewards are the file's sparse ``rewards`` (else its ``step_success``).
    ``phi_dim``: reward-label channels per frame (2 for AIRL), as in the online buffer.
    """
    from gcr.data.hdf5 import Dataset

    with Dataset(path) as ds:
        episodes = ds.successful() if successful_only else list(ds)
        if not episodes:
            raise GcrError(
                f"{ds.path}: no successful episodes to use as demonstrations; collect some with "
                "`gcr collect --expert N` or pass successful_only=False"
            )
        if max_episodes is not None:
            episodes = episodes[:max_episodes]
        loaded = []
        for ev in episodes:
            if ev.actions is None:
                raise GcrError(
                    f"{ds.path}: episode {ev.name} has no actions, so it cannot be an RLPD demonstration "
                    "(passive videos train the reward model only); use a dataset recorded with actions, "
                    "e.g. `gcr collect --task TASK --expert N --out demos.hdf5`"
                )
            loaded.append(_episode_arrays(ds.path, ev, spec, end_on_success))
    frames = sum(len(e[1]) + 1 for e in loaded)
    buf = ReplayBuffer(spec, capacity=capacity or max(frames, 2), seed=seed, phi_dim=phi_dim)
    if frames > buf.capacity:
        raise GcrError(
            f"{frames} demonstration frames do not fit capacity {buf.capacity}; raise it or pass max_episodes"
        )
    for obs, actions, rewards, term, success in loaded:
        buf.add_episode(obs, actions, rewards, terminated=term, truncated=not term[-1], success=success)
    return buf


def _episode_arrays(path, ev, spec: ObsSpec, end_on_success: bool):
    ep = ev.load()
    t = ep.num_steps
    obs: dict = {"images": {}}
    for key in ("proprio", "privileged"):
        dim = getattr(spec, f"{key}_dim")
        if not dim:
            continue
        arr = getattr(ep, key)
        if arr is None:
            raise GcrError(
                f"{path}: episode {ev.name} has no {key} observations but the agent needs {key}_dim={dim}; "
                "use demos recorded by gcr collect, or an agent without that input"
            )
        if arr.shape[1] != dim:
            raise GcrError(
                f"{path}: episode {ev.name} has {key} of size {arr.shape[1]}, the agent expects {dim}; "
                f"the demos come from another task or robot ({ev.task}, {ev.embodiment})"
            )
        obs[key] = arr
    for cam in spec.cameras:
        if cam not in ep.images:
            raise GcrError(
                f"{path}: episode {ev.name} has no camera {cam!r} (it has {sorted(ep.images) or 'none'}); "
                f"collect demos with --cameras {','.join(spec.cameras)}"
            )
        frames = ep.images[cam]
        if frames.shape[1:] != spec.image_shape:
            raise GcrError(
                f"{path}: camera {cam!r} frames are {frames.shape[1]}x{frames.shape[2]}, the agent expects "
                f"{spec.image_size}x{spec.image_size}; collect demos at the agent's image_size"
            )
        obs["images"][cam] = frames
    actions = np.clip(np.asarray(ep.actions, np.float32), -1.0, 1.0)
    if actions.shape[1] != spec.action_dim:
        raise GcrError(
            f"{path}: episode {ev.name} has {actions.shape[1]}-d actions, the agent expects "
            f"{spec.action_dim}; the demos come from another task ({ev.task})"
        )
    if ep.rewards is not None:
        rewards = np.asarray(ep.rewards, np.float32)
    elif ep.step_success is not None:
        rewards = np.asarray(ep.step_success, np.float32)
    else:
        raise GcrError(
            f"{path}: episode {ev.name} has neither rewards nor step_success; the learner needs the sparse "
            "reward R of each demo step - re-record the demos with gcr collect"
        )
    success = ep.step_success.astype(bool) if ep.step_success is not None else rewards > 0
    term = np.zeros(t, bool)
    if end_on_success and success.any():
        t = int(np.argmax(success)) + 1
        term = np.zeros(t, bool)
        term[-1] = True
        obs = {k: ({c: a[: t + 1] for c, a in v.items()} if k == "images" else v[: t + 1]) for k, v in obs.items()}
        actions, rewards, success = actions[:t], rewards[:t], success[:t]
    return obs, actions, rewards, term, success


class MixedSampler:
    """Batches that are ``demo_fraction`` demonstrations and the rest online data, per critic slice.

    With UTD > 1 the agent splits a batch into ``utd`` slices; each slice keeps the mix, so no
    critic step sees only one source. The batch gains ``demo`` (True for rows of the demo side).
    ``interventions_to_demos``: the demo side also draws the online buffer's intervened
    transitions (see the module docstring); such rows have ``demo`` and ``intervened`` True.
    Until one is stored, batches are exactly those without the option.
    """

    def __init__(
        self,
        online: ReplayBuffer,
        demos: ReplayBuffer,
        demo_fraction: float = 0.5,
        *,
        interventions_to_demos: bool = False,
        seed: int | None = None,
    ):
        if not 0.0 < demo_fraction < 1.0:
            raise GcrError(
                f"demo_fraction must be in (0, 1) for a mixed sampler, got {demo_fraction}; "
                "sample the online buffer directly for plain SAC"
            )
        if online.spec != demos.spec:
            raise GcrError(
                f"online and demo buffers have different specs ({online.spec} vs {demos.spec}); "
                "load the demos with the online buffer's ObsSpec"
            )
        self.online, self.demos, self.demo_fraction = online, demos, demo_fraction
        self.interventions_to_demos = interventions_to_demos
        self._rng = np.random.default_rng(seed)

    def sample(self, batch_size: int, utd: int = 1, require_phi: bool = False) -> dict:
        """utd × batch_size transitions; slice i (rows i·batch_size…) is round(fraction·batch_size) demos."""
        n_demo = int(round(self.demo_fraction * batch_size))
        n_online = batch_size - n_demo
        parts = [
            (self.online.sample(utd * n_online, require_phi), n_online, False),
            (self._demo_side(utd * n_demo, require_phi), n_demo, True),
        ]
        parts = [(b, n, flag) for b, n, flag in parts if n > 0]
        for b, n, flag in parts:
            b["demo"] = np.full(utd * n, flag)
        return _interleave([p[0] for p in parts], [p[1] for p in parts], utd)

    def _demo_side(self, n: int, require_phi: bool) -> dict | None:
        if n <= 0:
            return None
        if not (self.interventions_to_demos and self.online.num_intervened):
            return self.demos.sample(n, require_phi)
        k_int = self.online.num_sampleable(require_phi, intervened_only=True)
        k_demo = self.demos.num_sampleable(require_phi)
        n_int = int(self._rng.binomial(n, k_int / (k_int + k_demo))) if k_int + k_demo else 0
        parts = [
            b
            for b in (
                self.demos.sample(n - n_int, require_phi) if n - n_int else None,
                self.online.sample(n_int, require_phi, intervened_only=True) if n_int else None,
            )
            if b
        ]
        if len(parts) == 1:
            return parts[0]
        return _take(_interleave(parts, [n - n_int, n_int], 1), self._rng.permutation(n))


def _take(batch: dict, rows: np.ndarray) -> dict:
    return {k: _take(v, rows) if isinstance(v, dict) else v[rows] for k, v in batch.items()}


def _interleave(batches: list[dict], sizes: list[int], utd: int) -> dict:
    def merge(values: list, key: str):
        if isinstance(values[0], dict):
            return {k: merge([v[k] for v in values], k) for k in values[0]}
        chunks = [v.reshape(utd, n, *v.shape[1:]) for v, n in zip(values, sizes)]
        out = np.concatenate(chunks, axis=1)
        return out.reshape(utd * sum(sizes), *out.shape[2:])

    return merge(batches, "")
