"""The losses of Goal-Contrastive Rewards, as the paper writes them (Sections IV and V-A).

Notation. ``S(a, b)`` is the cosine similarity of two embeddings φ(a), φ(b). The value of an
observation o for goal g is LIV's ``V(o; g) = k·S(o, g)`` with k = 1 / (1 − γ): the scaling turns
the cosine, which lives in [−1, 1], into the scale of a discounted return with reward −1 per step.

The paper writes S_φ in both L_VIP and the goal-contrastive terms, so we read its S_φ as one
similarity, LIV's scaled one, and apply the same k to the contrastive terms (``value_scale``).
Two literal alternatives fail, measured: with k = 1 everywhere (Eq. (1) as printed) L_T stops
ordering frames (free-embedding toy: Spearman 1.00 → 0.78 at 300 steps, 0.52 at 1000); with k
on L_T only, its gradient outweighs the contrastive term's fifty to one and in our pick_cube
pilots GCR could not separate even its *training* near-misses (AUC ≈ 0.5).

    L_VIP      = (1 − γ) · E[−V(o_0; g)]
                 + log E[exp(V(o_t; g) − r − γ·V(o_{t+1}; g))],  r = −1 (δ(o) = 0 away from g)
                 + log E_neg[exp(V(o′_t; g) − r − γ·V(o′_{t+1}; g))]  over all rounds' negatives
    L_GCR(SC)  = L_VIP + E[−ω1·k·S(g, g′) + ω2·k·S(g, g_neg)]
    L_GCR(IC)  = L_VIP + E[−log( exp(ω1·k·S(g, g′)) / E_gneg[exp(ω2·k·S(g, g_neg))] )]

g and g′ are goal frames of two *different* successful videos; g_neg are final frames of the
agent's failed episodes. Everything is computed in float32 with log-sum-exp: with the ×50 value
scale at γ = 0.98 a plain exp overflows in half precision.

On the SC/IC bound: the paper calls SC an upper bound on IC. By Jensen's inequality
log E[exp(ω2·S)] ≥ E[ω2·S], so the IC loss is *at least* the SC loss: SC is a lower bound of IC,
equal when every negative is equally similar. The tests check the direction the mathematics gives.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

__all__ = [
    "GCRLossConfig",
    "cosine",
    "gcr_loss",
    "goal_contrastive_ic",
    "goal_contrastive_sc",
    "log_mean_exp",
    "potential",
    "value_scale",
    "vip_loss",
]


@dataclass(frozen=True)
class GCRLossConfig:
    """Loss settings with the paper's defaults (its hyper-parameter table)."""

    gamma: float = 0.98  # VIP/LIV discount
    num_negatives: int = 3  # VIP's random-goal negative rounds
    omega1: float = 1.0  # weight of the positive (goal-goal) term
    omega2: float = 1.0  # weight of the negative (goal-failure) term
    contrastive: str = "sc"  # "sc" (simple contrastive), "ic" (InfoNCE) or "none" (VIP only)
    #: k in V = k·S, for every term; None is LIV's 1 / (1 − γ) (50 at γ = 0.98).
    value_scale: float | None = None

    def __post_init__(self):
        if not 0.0 < self.gamma < 1.0:
            raise ValueError(f"gamma must be in (0, 1), got {self.gamma}")
        if self.num_negatives < 0:
            raise ValueError(f"num_negatives must be >= 0, got {self.num_negatives}")
        if self.contrastive not in ("sc", "ic", "none"):
            raise ValueError(f"contrastive must be 'sc', 'ic' or 'none', got {self.contrastive!r}")


def cosine(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """S(a, b): cosine similarity along the last dimension, in float32 (broadcasts)."""
    return F.cosine_similarity(a.float(), b.float(), dim=-1, eps=1e-8)


def potential(similarity: torch.Tensor) -> torch.Tensor:
    """Φ = (S + 1) / 2 ∈ [0, 1], the shaping potential."""
    return (similarity + 1.0) / 2.0


def log_mean_exp(x: torch.Tensor, dim: int | None = None) -> torch.Tensor:
    """log E[exp(x)] as logsumexp − log N: finite for any finite x."""
    x = x.float()
    if dim is None:
        x, dim = x.reshape(-1), 0
    return torch.logsumexp(x, dim=dim) - math.log(x.shape[dim])


def value_scale(gamma: float, scale: float | None = None) -> float:
    """k in V = k·S: ``scale`` itself, or LIV's 1 / (1 − γ) for None."""
    return 1.0 / (1.0 - gamma) if scale is None else float(scale)


def _td_exponent(e_t, e_next, e_goal, gamma: float, k: float | None = None) -> torch.Tensor:
    """−(r + γ·V(o_{t+1}; g) − V(o_t; g)) with r = −1 and V = k·S."""
    scale = value_scale(gamma, k)
    v_t = scale * cosine(e_t, e_goal)
    v_next = scale * cosine(e_next, e_goal)
    return -(-1.0 + gamma * v_next - v_t)


def vip_loss(
    e_init: torch.Tensor,
    e_goal: torch.Tensor,
    e_t: torch.Tensor,
    e_next: torch.Tensor,
    gamma: float = 0.98,
    num_negatives: int = 3,
    generator: torch.Generator | None = None,
    scale: float | None = None,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """L_T: VIP's temporal loss in LIV's cosine form; all inputs are (B, D) embeddings.

    Row i holds one sample of one video: its initial frame o_0, a goal g from the video's end,
    and a transition (o_t, o_{t+1}) between them. Each negative round scores the transitions of
    a random permutation of the batch (other videos, mostly) against row i's goal; the rounds'
    exponents share one log-mean-exp, as in the public VIP and LIV trainers.
    """
    if not (e_init.shape == e_goal.shape == e_t.shape == e_next.shape) or e_init.ndim != 2:
        raise ValueError(
            "vip_loss takes four (B, D) tensors of one shape, got "
            f"{[tuple(x.shape) for x in (e_init, e_goal, e_t, e_next)]}"
        )
    k = value_scale(gamma, scale)
    init_term = -(1.0 - gamma) * k * cosine(e_init, e_goal).mean()  # (1 − γ)·E[−V(o_0; g)]; −E[S] at LIV's k
    td_term = log_mean_exp(_td_exponent(e_t, e_next, e_goal, gamma, k))
    # VIP's and LIV's trainers concatenate the rounds and take ONE log-mean-exp over all B·rounds
    # exponents; a term per round would weigh the negatives ``num_negatives`` times as much.
    exps = []
    for _ in range(num_negatives):
        perm = torch.randperm(e_t.shape[0], generator=generator, device=e_t.device)
        exps.append(_td_exponent(e_t[perm], e_next[perm], e_goal, gamma, k))
    neg_term = log_mean_exp(torch.cat(exps)) if exps else torch.zeros((), device=e_t.device)
    loss = init_term + td_term + neg_term
    return loss, {"vip/init": init_term.detach(), "vip/td": td_term.detach(), "vip/negatives": neg_term.detach()}


def _negatives(g: torch.Tensor, g_neg: torch.Tensor) -> torch.Tensor:
    """Similarities (B, K) of each goal to its negatives; g_neg is (B, D), (B, K, D) or shared (K, D)."""
    if g_neg.ndim == 2 and g_neg.shape[0] == g.shape[0]:
        return cosine(g, g_neg).unsqueeze(1)
    if g_neg.ndim == 2:
        return cosine(g.unsqueeze(1), g_neg.unsqueeze(0))
    if g_neg.ndim == 3 and g_neg.shape[0] == g.shape[0]:
        return cosine(g.unsqueeze(1), g_neg)
    raise ValueError(
        f"negatives must be (B, D), (B, K, D) or (K, D) for goals {tuple(g.shape)}, got {tuple(g_neg.shape)}"
    )


def goal_contrastive_sc(g, g_pos, g_neg, omega1: float = 1.0, omega2: float = 1.0, scale: float = 1.0) -> torch.Tensor:
    """E[−ω1·k·S(g, g′) + ω2·k·S(g, g_neg)] (averaged over negatives when there are several)."""
    return scale * (-omega1 * cosine(g, g_pos) + omega2 * _negatives(g, g_neg).mean(dim=1)).mean()


def goal_contrastive_ic(g, g_pos, g_neg, omega1: float = 1.0, omega2: float = 1.0, scale: float = 1.0) -> torch.Tensor:
    """E[−ω1·k·S(g, g′) + log E_gneg exp(ω2·k·S(g, g_neg))], the InfoNCE-like form."""
    return (-omega1 * scale * cosine(g, g_pos) + log_mean_exp(omega2 * scale * _negatives(g, g_neg), dim=1)).mean()


def gcr_loss(
    e_init: torch.Tensor,
    e_goal: torch.Tensor,
    e_t: torch.Tensor,
    e_next: torch.Tensor,
    g: torch.Tensor | None = None,
    g_pos: torch.Tensor | None = None,
    g_neg: torch.Tensor | None = None,
    config: GCRLossConfig = GCRLossConfig(),
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """L = L_VIP + the goal-contrastive term chosen by ``config.contrastive``.

    Without negatives (an empty negative buffer at the start of a run) the contrastive term
    keeps only its positive part, −ω1·k·S(g, g′).
    """
    k = value_scale(config.gamma, config.value_scale)
    loss, stats = vip_loss(e_init, e_goal, e_t, e_next, config.gamma, config.num_negatives, generator, k)
    if config.contrastive == "none" or g is None or g_pos is None:
        return loss, stats
    if g_neg is None or g_neg.numel() == 0:
        term = -config.omega1 * k * cosine(g, g_pos).mean()
    elif config.contrastive == "sc":
        term = goal_contrastive_sc(g, g_pos, g_neg, config.omega1, config.omega2, k)
    else:
        term = goal_contrastive_ic(g, g_pos, g_neg, config.omega1, config.omega2, k)
    stats = {**stats, f"gcr/{config.contrastive}": term.detach(), "gcr/pos_sim": cosine(g, g_pos).mean().detach()}
    if g_neg is not None and g_neg.numel():
        stats["gcr/neg_sim"] = _negatives(g, g_neg).mean().detach()
    return loss + term, stats
