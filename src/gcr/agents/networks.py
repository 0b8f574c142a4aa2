"""Networks of the SAC family: a batched critic ensemble, a tanh-Gaussian actor, observation encoders.

The critic ensemble holds every member's weights in one (E, in, out) tensor and runs all of
them with one batched matmul per layer: ten small MLPs as ten Python calls spend most of
their time in dispatch, not arithmetic (see ``benchmarks/agents.py`` for the measured gap).
"""

from __future__ import annotations

import contextlib
import math

import torch
import torch.nn.functional as F
from torch import nn

from gcr.agents.config import ObsSpec, SACConfig
from gcr.agents.speed import onednn_bmm
from gcr.errors import GcrError

LOG2 = math.log(2.0)


# --- plain MLP (actor) -------------------------------------------------------------------------


def _sigmoid_tanh_(z2: torch.Tensor) -> torch.Tensor:
    """tanh(z) from z2 = 2z, in place: 2·σ(2z) − 1 is the same function, and ATen's CPU σ is ~3.5×
    faster than its tanh on AVX2 (and inductor's tanh ~6× slower than its σ): measured in
    ``benchmarks/agents.py``."""
    return z2.sigmoid_().mul_(2.0).sub_(1.0)


class _FastTanh(torch.autograd.Function):
    """tanh as 2·σ(2x) − 1 in eager mode, with tanh's own backward g·(1 − y²)."""

    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:
        y = _sigmoid_tanh_(x * 2.0)
        ctx.save_for_backward(y)
        return y

    @staticmethod
    def backward(ctx, g: torch.Tensor) -> torch.Tensor:
        (y,) = ctx.saved_tensors
        return torch.ops.aten.tanh_backward(g, y)


class _NormTanh(torch.autograd.Function):
    """tanh(γ ⊙ LN(h) + β) for an ensemble ((E, B, H) h, (E, 1, H) γ and β) in five passes over h
    instead of autograd's nine: the affine writes 2z directly, σ and the rescale run in place, and
    the backward reuses the saved output. LayerNorm runs in fp32 for a bf16/fp16 h, as autocast does."""

    @staticmethod
    def forward(ctx, h: torch.Tensor, gamma: torch.Tensor, beta: torch.Tensor, eps: float) -> torch.Tensor:
        in_dtype = h.dtype
        if h.dtype in (torch.bfloat16, torch.float16):
            h = h.float()
        n, mean, rstd = torch.native_layer_norm(h, (h.shape[-1],), None, None, eps)
        y = _sigmoid_tanh_(torch.addcmul(beta * 2.0, n, gamma * 2.0))
        ctx.in_dtype = in_dtype
        ctx.save_for_backward(h, mean, rstd, n, gamma, y)
        return y

    @staticmethod
    def backward(ctx, g: torch.Tensor):
        h, mean, rstd, n, gamma, y = ctx.saved_tensors
        gz = torch.ops.aten.tanh_backward(g.to(y.dtype), y)  # ∂L/∂z = g·(1 − y²)
        need_h, need_gamma, need_beta = ctx.needs_input_grad[:3]
        g_gamma = (gz * n).sum_to_size(gamma.shape) if need_gamma else None
        g_beta = gz.sum_to_size(gamma.shape) if need_beta else None
        g_h = None
        if need_h:
            g_h = torch.ops.aten.native_layer_norm_backward(
                gz.mul_(gamma), h, (h.shape[-1],), mean, rstd, None, None, [True, False, False]
            )[0].to(ctx.in_dtype)
        return g_h, g_gamma, g_beta, None


class Tanh(nn.Tanh):
    """tanh, computed as 2·σ(2x) − 1 (the same function, see :func:`_sigmoid_tanh_`): eagerly by
    :class:`_FastTanh`, inside torch.compile as plain ops that inductor fuses."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if torch.compiler.is_compiling():
            return 2.0 * torch.sigmoid(2.0 * x) - 1.0
        return _FastTanh.apply(x)


def mlp(in_dim: int, hidden: tuple[int, ...], out_dim: int | None = None) -> nn.Sequential:
    """Dense → LayerNorm → tanh per hidden layer (SERL's choice; LayerNorm keeps high-UTD critics stable)."""
    layers: list[nn.Module] = []
    for h in hidden:
        layers += [nn.Linear(in_dim, h), nn.LayerNorm(h), Tanh()]
        in_dim = h
    if out_dim is not None:
        layers.append(nn.Linear(in_dim, out_dim))
    return nn.Sequential(*layers)


# --- the batched ensemble ----------------------------------------------------------------------


class EnsembleLinear(nn.Module):
    """E independent Linear layers as one (E, in, out) weight; each member initialised like nn.Linear.

    ``onednn`` (set by the agent, :func:`gcr.agents.speed.resolve_onednn`): the fp32 products through
    oneDNN instead of torch's batched matmul (MKL's), the same numbers to float rounding.
    """

    onednn = False

    def __init__(self, members: int, in_features: int, out_features: int):
        super().__init__()
        self.members, self.in_features, self.out_features = members, in_features, out_features
        bound = 1.0 / math.sqrt(in_features)  # nn.Linear's default (kaiming_uniform, a=√5)
        self.weight = nn.Parameter(torch.empty(members, in_features, out_features).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(members, 1, out_features).uniform_(-bound, bound))

    def forward(self, x: torch.Tensor, members: torch.Tensor | None = None) -> torch.Tensor:
        """(B, in) shared by all members, or (E', B, in) per member → (E', B, out).

        ``members`` runs only those members (their weight slices are gathered, nothing else is
        computed): the target needs 2 of 10 critics.
        """
        w, b = (self.weight, self.bias) if members is None else (self.weight[members], self.bias[members])
        if self.out_features == 1:  # Q's head: a batched GEMV is ~10× slower in MKL than a multiply-sum
            return torch.sum(x * w.transpose(1, 2), dim=-1, keepdim=True) + b
        if x.dim() == 2:
            x = x.expand(w.shape[0], *x.shape)
        if self.onednn and x.dtype == torch.float32 and not torch.is_autocast_enabled(x.device.type):
            return onednn_bmm(x, w) + b
        return torch.baddbmm(b, x, w)


class EnsembleLayerNorm(nn.Module):
    def __init__(self, members: int, features: int):
        super().__init__()
        self.features, self.eps = features, 1e-5  # F.layer_norm's default
        self.weight = nn.Parameter(torch.ones(members, 1, features))
        self.bias = nn.Parameter(torch.zeros(members, 1, features))

    def forward(self, x: torch.Tensor, members: torch.Tensor | None = None) -> torch.Tensor:
        w, b = (self.weight, self.bias) if members is None else (self.weight[members], self.bias[members])
        return torch.addcmul(b, F.layer_norm(x, (self.features,)), w)  # one pass for the affine

    def tanh(self, x: torch.Tensor, members: torch.Tensor | None = None) -> torch.Tensor:
        """tanh(forward(x)): one fused autograd node eagerly (:class:`_NormTanh`); plain ops when
        compiling, so that inductor fuses them itself."""
        if torch.compiler.is_compiling():
            return Tanh()(self(x, members))
        w, b = (self.weight, self.bias) if members is None else (self.weight[members], self.bias[members])
        return _NormTanh.apply(x, w, b, self.eps)


class EnsembleCritic(nn.Module):
    """E Q-functions Q_i(s, a) → (E, B); each member is Dense → LayerNorm → tanh, …, Dense(1)."""

    def __init__(self, members: int, in_dim: int, hidden: tuple[int, ...]):
        super().__init__()
        self.members = members
        layers: list[nn.Module] = []
        for h in hidden:
            layers += [EnsembleLinear(members, in_dim, h), EnsembleLayerNorm(members, h), Tanh()]
            in_dim = h
        layers.append(EnsembleLinear(members, in_dim, 1))
        self.net = nn.Sequential(*layers)

    def use_onednn(self, on: bool) -> None:
        """Run the hidden layers' fp32 products through oneDNN (:class:`EnsembleLinear`)."""
        for m in self.net:
            if isinstance(m, EnsembleLinear):
                m.onednn = bool(on)

    def forward(
        self, features: torch.Tensor, action: torch.Tensor, members: torch.Tensor | None = None
    ) -> torch.Tensor:
        """(E, B) Q-values, or (len(members), B) for the chosen members only.

        Under bf16 autocast the hidden matmuls run in bf16; the last layer (256 → 1, cheap)
        runs in fp32 so that Q-values, and so the TD targets, keep fp32 precision.
        """
        x = torch.cat([features, action], dim=-1)
        for i in range(0, len(self.net) - 1, 3):  # (EnsembleLinear, EnsembleLayerNorm, Tanh) per hidden layer
            x = self.net[i + 1].tanh(self.net[i](x, members), members)
        with torch.autocast(x.device.type, enabled=False):
            return self.net[-1](x.float(), members).squeeze(-1)


class LoopCritic(nn.Module):
    """The same ensemble as E separate nn.Modules called in a Python loop.

    Only for ``benchmarks/agents.py`` and the equivalence test: it is what the batched
    ensemble replaces.
    """

    def __init__(self, members: int, in_dim: int, hidden: tuple[int, ...]):
        super().__init__()
        self.members = members
        self.nets = nn.ModuleList(mlp(in_dim, hidden, 1) for _ in range(members))

    def forward(
        self, features: torch.Tensor, action: torch.Tensor, members: torch.Tensor | None = None
    ) -> torch.Tensor:
        x = torch.cat([features, action], dim=-1)
        nets = self.nets if members is None else [self.nets[int(i)] for i in members]
        return torch.stack([net(x).squeeze(-1) for net in nets])

    @classmethod
    def from_ensemble(cls, ens: EnsembleCritic) -> LoopCritic:
        """A loop critic holding exactly the ensemble's weights (member i ↔ nets[i])."""
        lins = [m for m in ens.net if isinstance(m, EnsembleLinear)]
        norms = [m for m in ens.net if isinstance(m, EnsembleLayerNorm)]
        hidden = tuple(lin.out_features for lin in lins[:-1])
        out = cls(ens.members, lins[0].in_features, hidden)
        with torch.no_grad():
            for i, net in enumerate(out.nets):
                dense = [m for m in net if isinstance(m, nn.Linear)]
                lns = [m for m in net if isinstance(m, nn.LayerNorm)]
                for d, lin in zip(dense, lins):
                    d.weight.copy_(lin.weight[i].T)
                    d.bias.copy_(lin.bias[i, 0])
                for ln, en in zip(lns, norms):
                    ln.weight.copy_(en.weight[i, 0])
                    ln.bias.copy_(en.bias[i, 0])
        return out


# --- actor -------------------------------------------------------------------------------------


class TanhGaussianActor(nn.Module):
    """π(a|s) = tanh(N(μ(s), σ(s))): bounded actions in [-1, 1] with an exact log-density."""

    def __init__(self, in_dim: int, action_dim: int, hidden: tuple[int, ...], log_std_min: float, log_std_max: float):
        super().__init__()
        self.trunk = mlp(in_dim, hidden)
        self.head = nn.Linear(hidden[-1] if hidden else in_dim, 2 * action_dim)
        self.log_std_min, self.log_std_max = log_std_min, log_std_max

    def dist_params(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.trunk(features)
        with torch.autocast(h.device.type, enabled=False):  # the head (and so log π) in fp32
            mean, log_std = self.head(h.float()).chunk(2, dim=-1)
        return mean, log_std.clamp(self.log_std_min, self.log_std_max)

    def forward(
        self,
        features: torch.Tensor,
        generator: torch.Generator | None = None,
        deterministic: bool = False,
        noise: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(action, log π(action|s)); the sample is reparameterised, so gradients flow through it.

        ``noise``: the standard-normal draw to use (B, A), so a compiled caller can draw it outside.
        """
        mean, log_std = self.dist_params(features)
        if deterministic:
            u = mean
        else:
            if noise is None:
                noise = torch.randn(mean.shape, generator=generator, device=mean.device, dtype=mean.dtype)
            u = mean + noise * log_std.exp()
        normal_lp = (-0.5 * ((u - mean) / log_std.exp()) ** 2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        # log(1 − tanh(u)²) = 2·(log 2 − u − softplus(−2u)), stable for large |u|.
        squash = (2.0 * (LOG2 - u - F.softplus(-2.0 * u))).sum(-1)
        return torch.tanh(u), normal_lp - squash


# --- observation encoders ----------------------------------------------------------------------


def draw_shifts(batch: int, pad: int, generator: torch.Generator | None, device) -> torch.Tensor:
    """Random-shift offsets (B, 2) in [0, 2·pad], for :func:`random_shift`."""
    dev = device if generator is None else generator.device
    return torch.randint(0, 2 * pad + 1, (batch, 2), generator=generator, device=dev).to(device)


def random_shift(
    images: torch.Tensor, pad: int, generator: torch.Generator | None = None, shift: torch.Tensor | None = None
) -> torch.Tensor:
    """DrQ's augmentation on uint8 (B, H, W, C): replicate-pad by ``pad`` and crop a random H×W window.

    Done as one gather with clamped indices (clamping an index *is* replicate padding), so no
    padded copy is made and no Python loop runs per image. ``shift`` (B, 2): offsets drawn
    beforehand (:func:`draw_shifts`), so that compiled code can fuse the gather into the
    encoder's preprocessing.
    """
    if pad <= 0:
        return images
    b, h, w = images.shape[:3]
    dev = images.device
    if shift is None:
        shift = draw_shifts(b, pad, generator, dev)
    rows = (torch.arange(h, device=dev)[None] + shift[:, :1] - pad).clamp_(0, h - 1)  # (B, H)
    cols = (torch.arange(w, device=dev)[None] + shift[:, 1:] - pad).clamp_(0, w - 1)  # (B, W)
    bidx = torch.arange(b, device=dev)[:, None, None]
    return images[bidx, rows[:, :, None], cols[:, None, :]]


class StateEncoder(nn.Module):
    """proprio ⊕ privileged object state, unchanged: the MLPs' first LayerNorm does the scaling."""

    def __init__(self, spec: ObsSpec):
        super().__init__()
        self.spec = spec
        self.out_dim = spec.proprio_dim + spec.privileged_dim
        if self.out_dim == 0:
            raise GcrError("a state agent needs proprio and/or privileged dims > 0 in its ObsSpec")

    def forward(
        self, obs: dict, augment: bool = False, generator: torch.Generator | None = None, shifts: dict | None = None
    ) -> torch.Tensor:
        parts = [obs[k] for k in ("proprio", "privileged") if getattr(self.spec, f"{k}_dim")]
        return parts[0] if len(parts) == 1 else torch.cat(parts, dim=-1)


class PixelEncoder(nn.Module):
    """One conv encoder per camera → bottleneck (Linear → LayerNorm → tanh), joined by proprio.

    The small conv trains from scratch (through the critic only; the actor sees detached
    features). With ``pretrained_encoder`` a loaded backbone is frozen and runs under no_grad,
    and only its bottleneck trains.
    """

    def __init__(self, spec: ObsSpec, config: SACConfig, bf16: bool = False):
        super().__init__()
        from gcr.reward.encoders import build_encoder, channels_last

        if not spec.cameras:
            raise GcrError("a pixel (DrQ) agent needs cameras in its ObsSpec, e.g. cameras=('front', 'wrist')")
        self.spec, self.pad, self.bf16 = spec, config.augment_pad, bf16
        self.frozen = config.pretrained_encoder is not None
        backbones, necks = {}, {}
        for cam in spec.cameras:
            if self.frozen:
                from gcr.reward.checkpoints import load_pretrained

                enc = load_pretrained(None, config.pretrained_encoder)
                for p in enc.parameters():
                    p.requires_grad_(False)
            else:
                enc = build_encoder(config.encoder, embed_dim=config.image_features * 2, image_size=spec.image_size)
            if self.bf16:
                channels_last(enc)
            backbones[cam] = enc
            necks[cam] = nn.Sequential(
                nn.Linear(enc.embed_dim, config.image_features), nn.LayerNorm(config.image_features), nn.Tanh()
            )
        self.backbones, self.necks = nn.ModuleDict(backbones), nn.ModuleDict(necks)
        self.out_dim = config.image_features * len(spec.cameras) + spec.proprio_dim

    def train(self, mode: bool = True):
        super().train(mode)
        if self.frozen:  # BatchNorm statistics of a frozen backbone must not drift
            for b in self.backbones.values():
                b.eval()
        return self

    def forward(
        self, obs: dict, augment: bool = False, generator: torch.Generator | None = None, shifts: dict | None = None
    ) -> torch.Tensor:
        """Features of ``obs``; ``shifts`` (camera → (B, 2) offsets) applies DrQ's random shift."""
        from gcr.reward.encoders import bf16_autocast

        feats = []
        for cam in self.spec.cameras:
            frames = obs["images"][cam]
            if shifts is not None:
                frames = random_shift(frames, self.pad, shift=shifts[cam])
            elif augment:
                frames = random_shift(frames, self.pad, generator)
            enc = self.backbones[cam]
            x = enc.preprocess(frames)
            if self.bf16:
                x = x.contiguous(memory_format=torch.channels_last)
            ctx = torch.no_grad() if self.frozen else contextlib.nullcontext()
            with ctx, bf16_autocast(self.bf16 and torch.is_grad_enabled(), x.device.type):
                h = enc(x)
            feats.append(self.necks[cam](h.float()))
        if self.spec.proprio_dim:
            feats.append(obs["proprio"])
        return torch.cat(feats, dim=-1)


def build_obs_encoder(spec: ObsSpec, config: SACConfig, bf16: bool = False) -> nn.Module:
    """``bf16``: the resolved setting (gcr.agents.speed.resolve_bf16), used by the conv encoder."""
    return PixelEncoder(spec, config, bf16) if config.observation == "pixels" else StateEncoder(spec)
