"""Potential-based reward shaping: R' = c_ext·R + c_int·(α·Φ(s′) − β·Φ(s)) (paper Section V-B).

Both the RL learner (when it samples a batch) and the reward predictor (when it labels new
frames) call :func:`shaped_reward`, so a reward-model update never requires rewriting stored
rewards: the buffer keeps R, Φ(s) and Φ(s′) and the shaped reward is composed on the fly.

Variants: ``delta`` (α = β = 1, the paper's choice) and ``absolute`` (α = 1, β = 0, the
next-state potential alone as in prior inverse-RL work; the baselines r2r, gail and vice label
each frame with their reward r(s) and use it so, with c_int = 1). ``airl`` composes AIRL's
f(s, s′) = g(s) + γ·h(s′) − h(s) from two labels per frame, Φ = (g, h). The paper's ablation text says
"α = 0, β = 1" for GCR (abs); that would reward −Φ(s), i.e. punish progress, so we read it as
the absolute variant its Section V-B lists (α = 1, β = 0).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

VARIANTS = {"delta": (1.0, 1.0), "absolute": (1.0, 0.0), "airl": (1.0, 1.0)}


@dataclass(frozen=True)
class ShapingConfig:
    variant: str = "delta"
    #: Both rewards are multiplied by 10 in the paper, to make the first successes count.
    extrinsic_scale: float = 10.0
    intrinsic_scale: float = 10.0
    #: ``airl`` only: the γ of f's shaping term (the RL discount, paper 0.96).
    gamma: float = 0.96

    def __post_init__(self):
        if self.variant not in VARIANTS:
            raise ValueError(f"unknown shaping variant {self.variant!r}; choose from {list(VARIANTS)}")

    @property
    def alpha_beta(self) -> tuple[float, float]:
        return VARIANTS[self.variant]


def shaped_reward(reward, phi, phi_next, config: ShapingConfig = ShapingConfig()):
    """Batched R' for NumPy arrays or torch tensors (Φ ∈ [0, 1] for GCR; any real for the baselines).

    ``phi``/``phi_next`` have the reward's shape (B,), or (B, 2) = (g, h) for ``airl``. They may
    be None for a sparse-only run: R' = c_ext·R.
    """
    if phi is None or phi_next is None:
        return config.extrinsic_scale * reward
    alpha, beta = config.alpha_beta
    if isinstance(reward, torch.Tensor):
        phi, phi_next = torch.as_tensor(phi, dtype=reward.dtype), torch.as_tensor(phi_next, dtype=reward.dtype)
    else:
        reward, phi, phi_next = (np.asarray(x, dtype=np.float32) for x in (reward, phi, phi_next))
    want = (*reward.shape, 2) if config.variant == "airl" else reward.shape
    if phi.shape != want or phi_next.shape != want:
        raise ValueError(
            f"{config.variant} shaping needs phi and phi_next of shape {want} for rewards {reward.shape}, "
            f"got {phi.shape}, {phi_next.shape}"
        )
    if config.variant == "airl":
        intrinsic = phi[..., 0] + config.gamma * phi_next[..., 1] - phi[..., 1]
    else:
        intrinsic = alpha * phi_next - beta * phi
    return config.extrinsic_scale * reward + config.intrinsic_scale * intrinsic
