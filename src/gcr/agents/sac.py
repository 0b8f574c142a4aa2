"""SAC with a critic ensemble: the learner of state SAC, DrQ and RLPD (paper appendix, SERL's agents).

The agent never sees a shaped reward stored anywhere: a batch carries the sparse R and the
potentials Φ(s), Φ(s′), and :meth:`SACAgent.compose_reward` applies
:func:`gcr.reward.shaping.shaped_reward` at update time. A reward-model update only relabels
Φ in the buffer.

One :meth:`SACAgent.update` is SERL's high-UTD step: a batch of utd × batch_size transitions is
split into ``utd`` slices, the critic takes one step on each (with a soft target update after
each), then the actor and the temperature take one step on the last slice.

Speed (:mod:`gcr.agents.speed`): where the hardware has bf16 units the training passes run their
matmuls in bf16 (``SACConfig.bf16``), the critic and actor losses are compiled with
torch.compile (``SACConfig.compile``; a failure falls back to eager fp32 with one warning), and
Adam is fused. Random draws (action noise, target critics) are made outside the compiled code,
so every path draws the same numbers from the agent's generator.

Not thread-safe: give the acting thread its own agent and copy weights into it with
:meth:`policy_state_dict` / :meth:`load_policy_state_dict`.
"""

from __future__ import annotations

import copy
import json
import os
import warnings
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from gcr import __version__
from gcr.agents import speed
from gcr.agents.config import ObsSpec, SACConfig
from gcr.agents.networks import EnsembleCritic, TanhGaussianActor, build_obs_encoder, draw_shifts, random_shift
from gcr.agents.obs import check_action, check_obs
from gcr.checkpoint_io import load_optimizer, optimizer_tensors, write_safetensors_and_json
from gcr.errors import GcrError
from gcr.reward.shaping import shaped_reward

FORMAT = "gcr-agent-1"
_OPTIMIZERS = ("actor", "critic", "temperature")


class NonFiniteBatchWarning(RuntimeWarning):
    """An update was skipped because its batch or its loss held NaN/inf."""


def resolve_device(device: str | torch.device | None) -> torch.device:
    if device is None or device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise GcrError(
            f"device {device} was asked for but this torch has no CUDA (torch {torch.__version__}); "
            "use device='cpu' or install a CUDA build of torch"
        )
    return device


class SACAgent:
    """SAC / DrQ / RLPD learner and policy.

    ``spec`` says what observations hold (:class:`ObsSpec`), ``config`` every setting
    (:class:`SACConfig`). ``seed`` fixes the initial weights and every random draw the agent
    makes (action noise, critic subsets, augmentation, random start actions): the same seed
    and the same batches give the same run on CPU.
    """

    def __init__(
        self,
        spec: ObsSpec,
        config: SACConfig = SACConfig(),  # noqa: B008  (frozen: one shared default is safe)
        device: str | torch.device | None = None,
        seed: int = 0,
    ):
        self.spec, self.config, self.seed = spec, config, int(seed)
        self.device = resolve_device(device)
        if config.observation == "state" and spec.proprio_dim + spec.privileged_dim == 0:
            raise GcrError("a state agent needs proprio_dim and/or privileged_dim > 0 in its ObsSpec")
        #: The resolved speed settings: bf16 matmuls in training passes, compiled losses.
        self.bf16 = speed.resolve_bf16(config.bf16, self.device)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed)
            self.encoder = build_obs_encoder(spec, config, self.bf16).to(self.device)
            feat = self.encoder.out_dim
            self.actor = TanhGaussianActor(
                feat, spec.action_dim, config.hidden_dims, config.log_std_min, config.log_std_max
            ).to(self.device)
            self.critic = EnsembleCritic(config.num_critics, feat + spec.action_dim, config.hidden_dims).to(self.device)
        self.target_encoder = copy.deepcopy(self.encoder)
        self.target_critic = copy.deepcopy(self.critic)
        #: The critics' fp32 GEMMs through oneDNN (:func:`gcr.agents.speed.resolve_onednn`).
        self._set_onednn(speed.resolve_onednn(config.onednn, self.device, self.bf16))
        for p in (*self.target_encoder.parameters(), *self.target_critic.parameters()):
            p.requires_grad_(False)
        self.log_alpha = torch.tensor(float(np.log(config.init_temperature)), device=self.device, requires_grad=True)
        self.target_entropy = config.target_entropy_for(spec.action_dim)
        enc_params = [p for p in self.encoder.parameters() if p.requires_grad]
        # The encoder trains only through the critic (DrQ): it is in the critic's optimizer.
        adam = lambda params, lr: speed.adam(params, lr, self.device, config.fused_optim)  # noqa: E731
        self.critic_opt = adam([*self.critic.parameters(), *enc_params], config.critic_lr)
        self.actor_opt = adam(self.actor.parameters(), config.actor_lr)
        self.temperature_opt = adam([self.log_alpha], config.temperature_lr)
        if self.device.type == "cpu":
            speed.keep_freed_memory()
        compiled = speed.compile_wanted(config.compile)
        self._critic_fn = speed.MaybeCompiled(
            self._critic_loss_fast, self._critic_loss_fp32, "critic loss", compiled, self._fast_path_failed
        )
        self._actor_fn = speed.MaybeCompiled(
            self._actor_loss_fast, self._actor_loss_fp32, "actor loss", compiled, self._fast_path_failed
        )
        # Soft-updated pairs; a frozen pretrained backbone is equal in both and is skipped.
        pairs = [
            *zip(self.critic.parameters(), self.target_critic.parameters()),
            *((p, t) for p, t in zip(self.encoder.parameters(), self.target_encoder.parameters()) if p.requires_grad),
        ]
        self._online, self._target = [p for p, _ in pairs], [t for _, t in pairs]
        self.generator = torch.Generator(device=self.device).manual_seed(self.seed + 1)
        self.np_rng = np.random.default_rng(self.seed + 2)
        self.critic_updates = 0
        self.actor_updates = 0
        self.skipped_batches = 0
        #: Critic ids used by the last target minimum (for inspection and tests).
        self.last_target_members: list[int] = []

    # --- properties ----------------------------------------------------------------------------
    @property
    def temperature(self) -> float:
        return float(self.log_alpha.detach().exp())

    @property
    def sample_size(self) -> int:
        """Transitions one :meth:`update` takes: utd × batch_size."""
        return self.config.utd * self.config.batch_size

    @property
    def compile_pending(self) -> bool:
        """True while this agent's training passes are to be compiled and are not yet: its next :meth:`update`
        compiles them (a minute on two cores with a cold cache; :class:`gcr.runtime.inprocess.CompileCache`)."""
        return all(f.enabled and f.compiled is None and not f.failed for f in (self._critic_fn, self._actor_fn))

    def dummy_batch(self) -> dict:
        """One update's worth of zero transitions in this agent's shapes (labels included)."""
        n, spec = self.sample_size, self.spec
        obs = {"proprio": np.zeros((n, spec.proprio_dim), np.float32)}
        if spec.privileged_dim:
            obs["privileged"] = np.zeros((n, spec.privileged_dim), np.float32)
        if spec.cameras:
            obs["images"] = {c: np.zeros((n, spec.image_size, spec.image_size, 3), np.uint8) for c in spec.cameras}
        zeros = np.zeros(n, np.float32)
        return {
            "obs": obs,
            "next_obs": copy.deepcopy(obs),
            "action": np.zeros((n, spec.action_dim), np.float32),
            "reward": zeros,
            "terminated": np.zeros(n, bool),
            "phi": zeros,
            "phi_next": zeros,
        }

    # --- batches -------------------------------------------------------------------------------
    def _obs_tensors(self, obs: dict) -> dict:
        out = {
            "images": {
                c: torch.from_numpy(np.ascontiguousarray(a)).to(self.device, non_blocking=True)
                for c, a in obs["images"].items()
            }
        }
        for k in ("proprio", "privileged"):
            if k in obs:
                out[k] = torch.from_numpy(np.ascontiguousarray(obs[k], np.float32)).to(self.device)
        return out

    def compose_reward(self, reward, phi=None, phi_next=None):
        """R' for a batch: c_ext·R (sparse) or shaped_reward(R, Φ(s), Φ(s′)) (shaped)."""
        if self.config.reward == "sparse":
            return shaped_reward(reward, None, None, self.config.shaping)
        if phi is None or phi_next is None:
            raise GcrError(
                "the agent is configured with reward='shaped' but the batch has no 'phi'/'phi_next'; "
                "sample with buffer.sample(n, require_phi=True) or use reward='sparse'"
            )
        return shaped_reward(reward, phi, phi_next, self.config.shaping)

    def prepare_batch(self, batch: dict) -> dict | None:
        """Validate a NumPy batch and move it to the device; None (counted, warned) if it holds NaN/inf."""
        if not isinstance(batch, dict) or "obs" not in batch or "next_obs" not in batch:
            raise GcrError(
                "a batch is a dict with obs, next_obs, action, reward (+ phi, phi_next, terminated); "
                "use ReplayBuffer.sample or MixedSampler.sample"
            )
        obs, b = check_obs(self.spec, batch["obs"], batched=True, what="batch obs")
        nobs, b2 = check_obs(self.spec, batch["next_obs"], batched=True, what="batch next_obs")
        action = check_action(self.spec, batch["action"], batched=True, what="batch action")
        missing = [k for k in ("reward",) if k not in batch]
        if missing:
            raise GcrError(f"batch has no {missing}; it needs the sparse task reward R per transition")
        reward = np.asarray(batch["reward"], np.float32).reshape(-1)
        term = np.asarray(batch.get("terminated", np.zeros(b, bool)), np.float32).reshape(-1)
        phi = phi_next = None
        if self.config.reward == "shaped":
            if "phi" not in batch or "phi_next" not in batch:
                self.compose_reward(reward)  # raises the explanatory error
            # (B,) labels, or (B, 2) for AIRL's (g, h): keep the channels, the shaping variant checks them
            phi, phi_next = (_labels(batch[k]) for k in ("phi", "phi_next"))
        sizes = {len(x) for x in (action, reward, term, *(p for p in (phi, phi_next) if p is not None))} | {b, b2}
        if len(sizes) != 1:
            raise GcrError(
                f"batch fields have different lengths {sorted(sizes)}; every field needs one row per transition"
            )
        r = self.compose_reward(reward, phi, phi_next)
        floats = [("action", action), ("reward", r)] + [
            (f"{w}.{k}", o[k])
            for w, o in (("obs", obs), ("next_obs", nobs))
            for k in ("proprio", "privileged")
            if k in o
        ]
        bad = [name for name, x in floats if not np.isfinite(x).all()]
        if bad:
            self._skip(f"NaN/inf in {', '.join(bad)}")
            return None
        return {
            "obs": self._obs_tensors(obs),
            "next_obs": self._obs_tensors(nobs),
            "action": torch.from_numpy(action).to(self.device),
            "reward": torch.from_numpy(np.asarray(r, np.float32)).to(self.device),
            "discount": torch.from_numpy(self.config.discount * (1.0 - term)).to(self.device),
        }

    def _skip(self, why: str) -> None:
        self.skipped_batches += 1
        warnings.warn(
            f"skipped an update: {why} ({self.skipped_batches} skipped so far); the networks were not "
            "changed - check the env, the reward labels and the learning rate",
            NonFiniteBatchWarning,
            stacklevel=3,
        )

    def _shifts(self, obs: dict) -> dict | None:
        """DrQ's random-shift offsets per camera (drawn here, applied inside the encoder), or None."""
        if self.config.observation != "pixels" or self.config.augment_pad <= 0:
            return None
        return {
            c: draw_shifts(len(a), self.config.augment_pad, self.generator, self.device)
            for c, a in obs["images"].items()
        }

    def _augment(self, obs: dict) -> dict:
        """``obs`` with DrQ's random shift applied to its images (what the encoder sees in training)."""
        shifts = self._shifts(obs)
        if shifts is None:
            return obs
        return {
            **obs,
            "images": {c: random_shift(a, self.config.augment_pad, shift=shifts[c]) for c, a in obs["images"].items()},
        }

    @staticmethod
    def _slice(b: dict, sl: slice) -> dict:
        return {k: (SACAgent._slice(v, sl) if isinstance(v, dict) else v[sl]) for k, v in b.items()}

    # --- the learning steps ----------------------------------------------------------------------
    def _target_members(self) -> torch.Tensor:
        """``critic_subsample`` distinct critic ids, drawn without replacement."""
        members = torch.randperm(self.config.num_critics, generator=self.generator, device=self.device)
        members = members[: self.config.critic_subsample]
        self.last_target_members = members.tolist()
        return members

    def _noise(self, n: int) -> torch.Tensor:
        """The actor's standard-normal draw for n samples, from the agent's generator."""
        return torch.randn((n, self.spec.action_dim), generator=self.generator, device=self.device)

    def _autocast(self, bf16: bool):
        return torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=bf16)

    def _fast_path_failed(self, why: str) -> None:
        """A compile failed: both losses run eagerly in fp32 from now on (warned once by MaybeCompiled)."""
        for fn in (self._critic_fn, self._actor_fn):
            fn.failed = fn.failed or f"the other loss failed to compile ({why})"
        self.bf16 = False
        self._set_onednn(speed.resolve_onednn(self.config.onednn, self.device, bf16=False))  # as an fp32 agent

    def _set_onednn(self, on: bool) -> None:
        self.onednn = on
        for critic in (self.critic, self.target_critic):
            critic.use_onednn(on)

    @torch.no_grad()
    def target_q(self, b: dict, next_obs_aug: dict | None = None) -> torch.Tensor:
        """r + γ(1 − terminated)·min_{subsample} Q_target(s′, a′), a′ ~ π(·|s′).

        Only the drawn target critics are evaluated (2 of 10 by default), not all of them.
        """
        nxt = next_obs_aug if next_obs_aug is not None else b["next_obs"]
        noise = self._noise(len(b["reward"]))
        return self._td_target(nxt, None, b["reward"], b["discount"], noise, self._target_members(), self.bf16)

    def _td_target(self, nxt, nxt_shift, reward, discount, noise, members, bf16: bool) -> torch.Tensor:
        with torch.no_grad(), self._autocast(bf16):
            next_a, next_logp = self.actor(self.encoder(nxt, shifts=nxt_shift), noise=noise)
            q = self.target_critic(self.target_encoder(nxt, shifts=nxt_shift), next_a, members).min(0).values
            if self.config.backup_entropy:
                q = q - self.log_alpha.exp() * next_logp.float()
            return reward + discount * q

    def _critic_loss(self, bf16: bool, obs, obs_shift, action, reward, discount, nxt, nxt_shift, noise, members):
        """(loss, mean Q, mean target, features): the TD loss of every critic against one target."""
        target = self._td_target(nxt, nxt_shift, reward, discount, noise, members, bf16)
        with self._autocast(bf16):
            features = self.encoder(obs, shifts=obs_shift)
            q = self.critic(features, action)
        loss = F.mse_loss(q, target.unsqueeze(0).expand_as(q))
        return loss, q.detach().mean(), target.mean(), features.detach().float()

    def _critic_loss_fast(self, *args):
        return self._critic_loss(self.bf16, *args)

    def _critic_loss_fp32(self, *args):
        return self._critic_loss(False, *args)

    def _actor_loss(self, bf16: bool, features, noise):
        """(actor loss, log π): α·log π(a|s) − mean_i Q_i(s, a), a ~ π(·|s) reparameterised."""
        with self._autocast(bf16):
            action, logp = self.actor(features, noise=noise)
            q = self.critic(features, action).mean(0)
        alpha = self.log_alpha.detach().exp()
        return (alpha * logp - q).mean(), logp.detach()

    def _actor_loss_fast(self, features, noise):
        return self._actor_loss(self.bf16, features, noise)

    def _actor_loss_fp32(self, features, noise):
        return self._actor_loss(False, features, noise)

    def _clip(self, params) -> float:
        if self.config.grad_clip is None:
            return float("nan")
        return float(torch.nn.utils.clip_grad_norm_(params, self.config.grad_clip))

    def _critic_step(self, b: dict) -> tuple[dict, torch.Tensor] | None:
        obs_shift, nxt_shift = self._shifts(b["obs"]), self._shifts(b["next_obs"])
        noise, members = self._noise(len(b["reward"])), self._target_members()
        loss, q_mean, target_mean, features = self._critic_fn(
            b["obs"], obs_shift, b["action"], b["reward"], b["discount"], b["next_obs"], nxt_shift, noise, members
        )
        if self.device.type == "cuda":  # CUDA-graph outputs are reused by the next replay: keep copies
            q_mean, target_mean, features = q_mean.clone(), target_mean.clone(), features.clone()
        if not torch.isfinite(loss):
            self._skip("the critic loss is NaN/inf")
            return None
        self.critic_opt.zero_grad(set_to_none=True)
        loss.backward()
        self._clip(self.critic_opt.param_groups[0]["params"])
        self.critic_opt.step()
        with torch.no_grad():
            torch._foreach_lerp_(self._target, self._online, self.config.tau)
        self.critic_updates += 1
        return {"critic_loss": loss.detach(), "q_mean": q_mean, "target_mean": target_mean}, features

    def _actor_step(self, features: torch.Tensor) -> dict | None:
        noise = self._noise(len(features))
        for p in self.critic.parameters():
            p.requires_grad_(False)
        try:
            actor_loss, logp = self._actor_fn(features, noise)
        finally:
            for p in self.critic.parameters():
                p.requires_grad_(True)
        entropy = -logp.float().mean()
        # A Lagrange multiplier: α grows while entropy is below its target, shrinks above it.
        temp_loss = self.log_alpha.exp() * (entropy - self.target_entropy)
        if not (torch.isfinite(actor_loss) and torch.isfinite(temp_loss)):
            self._skip("the actor or temperature loss is NaN/inf")
            return None
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        self._clip(self.actor.parameters())
        self.actor_opt.step()
        self.temperature_opt.zero_grad(set_to_none=True)
        temp_loss.backward()
        self.temperature_opt.step()
        self.actor_updates += 1
        return {"actor_loss": actor_loss.detach(), "entropy": entropy, "temperature_loss": temp_loss.detach()}

    def update(self, batch: dict) -> dict:
        """One high-UTD step on ``utd`` × batch_size transitions (see the module docstring).

        Returns floats: critic_loss, q_mean, target_mean (last critic step), actor_loss,
        entropy, temperature; ``skipped`` is 1.0 when the batch held NaN/inf (nothing changed).
        """
        b = self.prepare_batch(batch)
        if b is None:
            return {"skipped": 1.0}
        n = len(b["action"])
        utd = self.config.utd
        if n % utd:
            raise GcrError(
                f"update() splits its batch into utd={utd} critic steps, but got {n} transitions; "
                f"sample agent.sample_size ({self.sample_size}) or a multiple of {utd}"
            )
        step = n // utd
        info: dict = {}
        features = None
        for i in range(utd):
            out = self._critic_step(self._slice(b, slice(i * step, (i + 1) * step)))
            if out is None:
                return {"skipped": 1.0}
            info, features = out
        actor_info = self._actor_step(features)
        if actor_info is None:
            return {"skipped": 1.0}
        info.update(actor_info)
        result = {k: float(v) for k, v in info.items()}
        result.update(temperature=self.temperature, skipped=0.0)
        return result

    def update_critic(self, batch: dict) -> dict:
        """One critic step (and soft target update) on a whole batch; no actor step."""
        b = self.prepare_batch(batch)
        out = None if b is None else self._critic_step(b)
        return {"skipped": 1.0} if out is None else {**{k: float(v) for k, v in out[0].items()}, "skipped": 0.0}

    def update_actor(self, batch: dict) -> dict:
        """One actor + temperature step on a batch's observations (features detached)."""
        b = self.prepare_batch(batch)
        if b is None:
            return {"skipped": 1.0}
        with torch.no_grad():
            features = self.encoder(self._augment(b["obs"]))
        out = self._actor_step(features)
        return (
            {"skipped": 1.0}
            if out is None
            else {**{k: float(v) for k, v in out.items()}, "temperature": self.temperature, "skipped": 0.0}
        )

    # --- acting ----------------------------------------------------------------------------------
    @torch.no_grad()
    def act(self, obs, deterministic: bool = False) -> np.ndarray:
        """Action(s) in [-1, 1] for one observation (→ (A,)) or a batch (→ (B, A)); no augmentation."""
        o, batch = check_obs(self.spec, obs, batched=None)
        if batch is None:
            o = {k: ({c: a[None] for c, a in v.items()} if k == "images" else v[None]) for k, v in o.items()}
        bad = [k for k in ("proprio", "privileged") if k in o and not np.isfinite(o[k]).all()]
        if bad:
            raise GcrError(f"observation {bad} holds NaN/inf; the policy cannot act on it - check the env's state")
        action, _ = self.actor(self.encoder(self._obs_tensors(o)), self.generator, deterministic)
        action = action.float().cpu().numpy()
        return action[0] if batch is None else action

    def explore(self, obs, env_step: int) -> np.ndarray:
        """Uniform random actions for the first ``random_steps`` env steps, then a policy sample."""
        if env_step < self.config.random_steps:
            _, batch = check_obs(self.spec, obs, batched=None)
            shape = (self.spec.action_dim,) if batch is None else (batch, self.spec.action_dim)
            return self.np_rng.uniform(-1.0, 1.0, shape).astype(np.float32)
        return self.act(obs)

    # --- weights for an acting copy ----------------------------------------------------------------
    def policy_state_dict(self) -> dict[str, torch.Tensor]:
        """What an acting copy needs (encoder + actor), as CPU tensors safe to send to another thread."""
        sd = {f"encoder.{k}": v for k, v in self.encoder.state_dict().items()}
        sd.update({f"actor.{k}": v for k, v in self.actor.state_dict().items()})
        return {k: v.detach().to("cpu", copy=True) for k, v in sd.items()}

    def load_policy_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        for name, module in (("encoder", self.encoder), ("actor", self.actor)):
            part = {k[len(name) + 1 :]: v for k, v in state.items() if k.startswith(name + ".")}
            module.load_state_dict(part)

    # --- checkpoints ---------------------------------------------------------------------------------
    def _modules(self) -> dict[str, torch.nn.Module]:
        return {
            "encoder": self.encoder,
            "target_encoder": self.target_encoder,
            "actor": self.actor,
            "critic": self.critic,
            "target_critic": self.target_critic,
        }

    def _optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"actor": self.actor_opt, "critic": self.critic_opt, "temperature": self.temperature_opt}

    def save(self, path: str | os.PathLike, extra: dict | None = None) -> Path:
        """``path``.safetensors (weights, targets, Adam moments, temperature, RNG) + ``path``.json
        (config, spec, counters); both written atomically. Returns the .safetensors path."""
        tensors: dict[str, torch.Tensor] = {}
        for name, module in self._modules().items():
            tensors.update({f"{name}.{k}": v for k, v in module.state_dict().items()})
        tensors["log_alpha"] = self.log_alpha.detach()
        groups, scalars = {}, {}
        for name, opt in self._optimizers().items():
            part, meta = optimizer_tensors(opt, prefix=f"optim.{name}.")
            tensors.update(part)
            groups[name] = meta["param_groups"]
            if meta["scalars"]:
                scalars[name] = meta["scalars"]
        tensors["rng.torch"] = self.generator.get_state()
        tensors = {k: v.detach().contiguous().cpu().clone() for k, v in tensors.items()}
        meta = {
            "format": FORMAT,
            "gcr_version": __version__,
            "config": self.config.to_dict(),
            "spec": self.spec.to_dict(),
            "seed": self.seed,
            "critic_updates": self.critic_updates,
            "actor_updates": self.actor_updates,
            "skipped_batches": self.skipped_batches,
            "param_groups": groups,
            **({"optim_scalars": scalars} if scalars else {}),
            "rng_numpy": self.np_rng.bit_generator.state,
            **(extra or {}),
        }
        return write_safetensors_and_json(path, tensors, meta, default=int)

    @classmethod
    def load(cls, path: str | os.PathLike, device: str | torch.device | None = None) -> SACAgent:
        """Rebuild an agent from :meth:`save`'s files, optimizers and RNG included, on ``device``."""
        from safetensors.torch import load_file

        path = Path(path).with_suffix(".safetensors")
        meta_path = path.with_suffix(".json")
        for p in (path, meta_path):
            if not p.exists():
                raise GcrError(
                    f"{p}: missing; an agent checkpoint is a .safetensors file with a .json beside it "
                    "(written by SACAgent.save)"
                )
        try:
            meta = json.loads(meta_path.read_text())
            state = load_file(str(path))
        except Exception as e:  # corrupt JSON or safetensors
            raise GcrError(f"{path}: unreadable agent checkpoint ({e}); use another checkpoint") from e
        if meta.get("format") != FORMAT:
            raise GcrError(f"{meta_path}: not a gcr agent checkpoint (format {meta.get('format')!r}, want {FORMAT!r})")
        agent = cls(ObsSpec.from_dict(meta["spec"]), SACConfig.from_dict(meta["config"]), device, meta["seed"])
        for name, module in agent._modules().items():
            part = {k[len(name) + 1 :]: v for k, v in state.items() if k.startswith(name + ".")}
            try:
                module.load_state_dict(part)
            except RuntimeError as e:
                raise GcrError(
                    f"{path}: weights of {name} do not fit the config in {meta_path.name} ({e}); "
                    "the two files come from different runs"
                ) from e
        with torch.no_grad():
            agent.log_alpha.copy_(state["log_alpha"])
        for name, opt in agent._optimizers().items():
            load_optimizer(
                opt,
                state,
                {"param_groups": meta["param_groups"][name], "scalars": meta.get("optim_scalars", {}).get(name)},
                prefix=f"optim.{name}.",
                device=agent.device,
            )
        agent.generator.set_state(state["rng.torch"])
        agent.np_rng.bit_generator.state = meta["rng_numpy"]
        agent.critic_updates, agent.actor_updates = meta["critic_updates"], meta["actor_updates"]
        agent.skipped_batches = meta["skipped_batches"]
        return agent


def _labels(x) -> np.ndarray:
    """Reward labels as (B,) float32, or (B, C) when a frame has several channels (AIRL: C = 2)."""
    x = np.asarray(x, np.float32)
    if x.ndim == 2 and x.shape[1] == 1:
        return x[:, 0]
    return x.reshape(-1) if x.ndim <= 1 else x
