"""Typed settings for the SAC family (state SAC, DrQ, RLPD) and the observation spec they check.

Every knob of the paper's DrQ / RLPD table is a named field with the paper's value as its
default, so a run's JSON records exactly what was used and a checkpoint rebuilds the same
networks. Presets differ only in what they observe and whether demonstrations are mixed in.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from gcr.errors import GcrError
from gcr.reward.shaping import ShapingConfig

OBSERVATIONS = ("state", "pixels")
REWARDS = ("sparse", "shaped")
PRESETS = ("auto", "state", "drq", "rlpd", "rlpd_drq")


@dataclass(frozen=True)
class ObsSpec:
    """What an observation holds; the agent and the replay buffer refuse anything else.

    ``proprio_dim``/``privileged_dim`` are the float vector lengths (0: absent), ``cameras``
    the image keys, each uint8 ``image_size``×``image_size``×3. Actions are ``action_dim``
    floats in [-1, 1] (every gcr task's range).
    """

    action_dim: int
    proprio_dim: int
    privileged_dim: int = 0
    cameras: tuple[str, ...] = ()
    image_size: int = 84

    def __post_init__(self):
        object.__setattr__(self, "cameras", tuple(self.cameras))
        if self.action_dim < 1:
            raise GcrError(f"ObsSpec.action_dim must be >= 1, got {self.action_dim}")
        if self.proprio_dim < 0 or self.privileged_dim < 0:
            raise GcrError(
                f"ObsSpec dims must be >= 0, got proprio {self.proprio_dim}, privileged {self.privileged_dim}"
            )
        if self.cameras and self.image_size < 16:
            raise GcrError(
                f"ObsSpec.image_size {self.image_size} is too small for the conv encoder; use >= 16 (84 default)"
            )
        if len(set(self.cameras)) != len(self.cameras):
            raise GcrError(f"ObsSpec.cameras {list(self.cameras)} names a camera twice")

    @property
    def image_shape(self) -> tuple[int, int, int]:
        return (self.image_size, self.image_size, 3)

    @classmethod
    def from_env(cls, env: Any, observation: str = "state") -> ObsSpec:
        """The spec of a gcr env: ``state`` keeps proprio + privileged, ``pixels`` cameras + proprio."""
        if observation not in OBSERVATIONS:
            raise GcrError(f"unknown observation {observation!r}; choose from {OBSERVATIONS}")
        space = env.observation_space
        cams = tuple(space["images"].spaces) if observation == "pixels" else ()
        if observation == "pixels" and not cams:
            raise GcrError(
                "a pixel agent needs cameras, but the env renders none; make it with cameras=('front', 'wrist')"
            )
        size = space["images"][cams[0]].shape[0] if cams else 84
        return cls(
            action_dim=int(env.action_space.shape[0]),
            proprio_dim=int(space["proprio"].shape[0]),
            privileged_dim=int(space["privileged"].shape[0]) if observation == "state" else 0,
            cameras=cams,
            image_size=int(size),
        )

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["cameras"] = list(self.cameras)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> ObsSpec:
        return cls(**{**d, "cameras": tuple(d.get("cameras", ()))})


@dataclass(frozen=True)
class SACConfig:
    """SAC with an ensemble of critics (REDQ-style target), as DrQ / RLPD in SERL and the paper.

    Defaults are the paper's DrQ / RLPD table (appendix): buffer 200k, batch 256, UTD 4, 1000
    random start steps, 10 critics with a subsample of 2 for the target minimum, discount 0.96,
    initial temperature 1e-2, Adam 3e-4, soft target rate 5e-3. The target entropy −|A|/2 and
    the Dense → LayerNorm → tanh 256×256 networks are SERL's.
    """

    # --- what the agent sees -------------------------------------------------------------
    #: "state": proprio + privileged object state (the CPU default); "pixels": DrQ.
    observation: str = "state"
    # --- networks ------------------------------------------------------------------------
    hidden_dims: tuple[int, ...] = (256, 256)
    num_critics: int = 10
    #: Critics drawn (without replacement) for each target minimum: fewer than all keeps the
    #: ensemble's optimism in check without the full min's pessimism.
    critic_subsample: int = 2
    #: Bounds on the actor's pre-tanh log std: the low end keeps log-probs finite.
    log_std_min: float = -10.0
    log_std_max: float = 2.0
    # --- learning ------------------------------------------------------------------------
    discount: float = 0.96
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    temperature_lr: float = 3e-4
    #: Soft target update rate (Polyak), applied after every critic step.
    tau: float = 5e-3
    batch_size: int = 256
    #: Critic updates per actor update; one ``update()`` call takes utd × batch_size samples.
    utd: int = 4
    #: Uniform random actions for the first env steps (``SACAgent.explore``).
    random_steps: int = 1000
    init_temperature: float = 1e-2
    #: None: −|A|/2 (SERL). The temperature is a Lagrange multiplier pushing entropy to it.
    target_entropy: float | None = None
    #: Subtract α·log π(a′|s′) in the target (SERL's default is off).
    backup_entropy: bool = False
    #: Global gradient-norm clip per network; None: off (the paper's setting).
    grad_clip: float | None = None
    # --- reward --------------------------------------------------------------------------
    #: "sparse": R' = c_ext·R; "shaped": R' from R, Φ(s), Φ(s′) via gcr.reward.shaping.
    reward: str = "sparse"
    shaping: ShapingConfig = field(default_factory=ShapingConfig)
    # --- pixels (DrQ) --------------------------------------------------------------------
    #: "small_conv" (trained through the critic) or any gcr.reward.encoders name.
    encoder: str = "small_conv"
    #: Path to a pretrained encoder file (VIP / R3M / LIV / torchvision, read by
    #: gcr.reward.checkpoints.load_pretrained); it is frozen and only a linear bottleneck trains.
    pretrained_encoder: str | None = None
    #: Features per camera (after the bottleneck); proprio joins them.
    image_features: int = 50
    #: Random-shift augmentation: replicate-pad by this many pixels and crop back; 0 disables.
    augment_pad: int = 4
    # --- speed (gcr.agents.speed) ----------------------------------------------------------
    #: bf16 autocast on the training passes' matmuls and convs (+ channels_last convs); the
    #: last layers, LayerNorm statistics, losses, parameters and Adam state stay fp32. None:
    #: on where the hardware has bf16 units (AMX / AVX-512-BF16 CPUs, CUDA), off elsewhere.
    bf16: bool | None = None
    #: torch.compile the critic and actor losses (forward + backward). None: on unless the
    #: environment sets GCR_COMPILE=0. A compile failure falls back to eager fp32 with a warning.
    compile: bool | None = None
    #: The critic ensemble's fp32 GEMMs through oneDNN instead of MKL (MKL's slower path on AMD CPUs; the
    #: same numbers to float rounding). None: on for a CPU learner without bf16. gcr.agents.speed.
    onednn: bool | None = None
    #: Adam as one fused kernel where torch has one for the device (else foreach).
    fused_optim: bool = True
    # --- RLPD ----------------------------------------------------------------------------
    #: Fraction of every batch drawn from the demonstration buffer (RLPD: 0.5; 0 = plain SAC).
    demo_fraction: float = 0.0
    #: Replay capacity in transitions, for the runtime that builds the buffer.
    buffer_capacity: int = 200_000

    def __post_init__(self):
        object.__setattr__(self, "hidden_dims", tuple(int(h) for h in self.hidden_dims))
        if isinstance(self.shaping, dict):
            object.__setattr__(self, "shaping", ShapingConfig(**self.shaping))
        problems = []
        if self.observation not in OBSERVATIONS:
            problems.append(f"observation {self.observation!r} is not one of {OBSERVATIONS}")
        if self.reward not in REWARDS:
            problems.append(f"reward {self.reward!r} is not one of {REWARDS}")
        if self.num_critics < 1:
            problems.append(f"num_critics must be >= 1, got {self.num_critics}")
        if not 1 <= self.critic_subsample <= self.num_critics:
            problems.append(
                f"critic_subsample must be in 1..num_critics ({self.num_critics}), got {self.critic_subsample}"
            )
        if not 0.0 <= self.discount < 1.0:
            problems.append(f"discount must be in [0, 1), got {self.discount}")
        if not 0.0 < self.tau <= 1.0:
            problems.append(f"tau must be in (0, 1], got {self.tau}")
        if self.batch_size < 1 or self.utd < 1:
            problems.append(f"batch_size and utd must be >= 1, got {self.batch_size}, {self.utd}")
        if self.init_temperature <= 0:
            problems.append(f"init_temperature must be > 0, got {self.init_temperature}")
        if not 0.0 <= self.demo_fraction < 1.0:
            problems.append(f"demo_fraction must be in [0, 1), got {self.demo_fraction}")
        if self.augment_pad < 0:
            problems.append(f"augment_pad must be >= 0, got {self.augment_pad}")
        if not self.hidden_dims or min(self.hidden_dims) < 1:
            problems.append(f"hidden_dims must be positive layer widths, got {self.hidden_dims}")
        if self.log_std_min >= self.log_std_max:
            problems.append(f"log_std_min ({self.log_std_min}) must be below log_std_max ({self.log_std_max})")
        if min(self.actor_lr, self.critic_lr, self.temperature_lr) <= 0:
            problems.append("learning rates must be > 0")
        if self.random_steps < 0 or self.buffer_capacity < 2 or self.image_features < 1:
            problems.append("random_steps must be >= 0, buffer_capacity >= 2 and image_features >= 1")
        if problems:
            raise GcrError("invalid SACConfig: " + "; ".join(problems) + " - fix these fields")

    def target_entropy_for(self, action_dim: int) -> float:
        return -action_dim / 2.0 if self.target_entropy is None else float(self.target_entropy)

    def replace(self, **changes) -> SACConfig:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["hidden_dims"] = list(self.hidden_dims)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> SACConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise GcrError(f"unknown SACConfig field(s) {unknown}; this file was written by another gcr version")
        return cls(**{**d, "shaping": ShapingConfig(**d["shaping"]) if "shaping" in d else ShapingConfig()})

    @classmethod
    def preset(cls, name: str, **changes) -> SACConfig:
        """``state`` (SAC on proprio + object state), ``drq`` (pixels), ``rlpd`` / ``rlpd_drq``
        (the same with half of every batch from demonstrations); ``auto`` is ``drq`` where CUDA
        is available and ``state`` on a CPU-only machine."""
        if name == "auto":
            name = "drq" if default_observation() == "pixels" else "state"
        base = {
            "state": {},
            "drq": {"observation": "pixels"},
            "rlpd": {"demo_fraction": 0.5},
            "rlpd_drq": {"observation": "pixels", "demo_fraction": 0.5},
        }
        if name not in base:
            raise GcrError(f"unknown preset {name!r}; choose from {PRESETS}")
        return cls(**{**base[name], **changes})


def default_observation() -> str:
    """Pixels need a GPU to train at a useful rate; on a CPU-only machine state is the default."""
    import torch

    return "pixels" if torch.cuda.is_available() else "state"
