"""The RL learner as a step loop: store transitions, keep Φ labels fresh, update SAC/DrQ/RLPD.

:meth:`LearnerLoop.store` takes the actor's transitions, :meth:`update` takes one agent update
(UTD × batch) when the buffer allows it, and :attr:`phi` (a :class:`gcr.reward.labelling.PhiLabeller`)
says which stored frames want a label from the newest reward checkpoint within the staleness
bound. :meth:`save` / :meth:`load` write and restore everything a resumed run needs to make the
same draws: agent (weights, optimizers, RNG), replay buffer (RNG included), label tables, the
RLPD sampler's RNG and the labeller's versions.

``--reward oracle`` (:mod:`gcr.reward.oracle`) has no reward model: :meth:`LearnerLoop.store` labels
both frames of a transition with the oracle's Φ of their proprio and privileged state as it stores
them, and the demos get theirs from the state the file records. The labels carry
:data:`~gcr.reward.oracle.ORACLE_VERSION` and are never asked for again, so batches use the shaped
reward path as they would with a learned Φ, and resume restores them with the tables.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gcr.checkpoint_io import read_json, write_json
from gcr.errors import GcrError
from gcr.reward.labelling import LabelTable, PhiLabeller
from gcr.reward.oracle import ORACLE_VERSION, oracle_potential

STREAM = "actor"


def load_demo_side(cfg, spec, shaped: bool):
    """RLPD's demonstrations as a replay buffer, and (shaped rewards) a label table of their reward-camera frames."""
    from gcr.agents import load_demonstrations
    from gcr.data.hdf5 import Dataset
    from gcr.data.video import resize_frames

    lcfg, rc = cfg.learner, cfg.env.reward_camera
    demos = load_demonstrations(
        cfg.demos,
        spec,
        successful_only=True,
        end_on_success=False,
        max_episodes=lcfg.num_demos,
        seed=cfg.seed + 2,
        phi_dim=cfg.label_dim,
    )
    if not shaped:
        return demos, None
    if cfg.uses_oracle:
        return demos, _oracle_demo_labels(cfg, demos)
    with Dataset(cfg.demos) as ds:
        episodes = ds.successful()[: lcfg.num_demos] if lcfg.num_demos else ds.successful()
        parts = []
        for ev in episodes:
            if rc not in ev.cameras:
                raise GcrError(
                    f"{cfg.demos}: demo {ev.name} has no {rc!r} camera, which the reward model "
                    f"needs; collect demos with --cameras {rc}"
                )
            parts.append(resize_frames(ev.frames(rc), cfg.env.image_size))
    frames = np.concatenate(parts)
    if len(frames) != demos.num_frames:
        raise GcrError(
            f"{cfg.demos}: {len(frames)} {rc} frames for {demos.num_frames} demo frames; the file is inconsistent"
        )
    size = cfg.env.image_size
    table = LabelTable(demos.capacity, (size, size, 3), cfg.label_dim)
    for i, f in enumerate(frames):
        table.new_frame(i, f)
    return demos, table


def _oracle_demo_labels(cfg, demos) -> LabelTable:
    """The oracle's Φ of every demo frame, from the proprio and privileged state the file records, put
    into the demo buffer; the table that keeps them (with the versions) for the checkpoints."""
    from gcr.data.hdf5 import Dataset

    with Dataset(cfg.demos) as ds:
        n = cfg.learner.num_demos
        parts = []
        for ev in ds.successful()[:n] if n else ds.successful():
            proprio, privileged = ev.proprio, ev.privileged  # the state alone: no frames are read
            if proprio is None or privileged is None:
                raise GcrError(
                    f"{cfg.demos}: demo {ev.name} records no proprio or privileged state, which the oracle "
                    "potential reads; use demos recorded by `gcr collect`"
                )
            t = ev.num_steps + 1
            parts.append(oracle_potential(cfg.task, proprio[:t], privileged[:t]))
    phi = np.concatenate(parts)
    if len(phi) != demos.num_frames:
        raise GcrError(
            f"{cfg.demos}: {len(phi)} demo states for {demos.num_frames} demo frames; the file is inconsistent"
        )
    demos.set_phi(np.arange(len(phi)), phi)
    table = LabelTable(demos.capacity, None)
    for i, v in enumerate(phi):
        table.new_frame(i, None, phi=float(v), version=ORACLE_VERSION)
    return table


def sample_batch(agent, buffer, sampler=None, phi: PhiLabeller | None = None) -> dict | None:
    """A batch from ``buffer`` (or RLPD's mixed ``sampler``); with ``phi`` (a shaped reward) only Φ-labelled
    transitions are drawn and their label lag is noted. None: no batch yet. A copy: the buffer may take new
    transitions while the agent learns."""
    sac = agent.config
    try:
        if sampler is not None:
            batch = sampler.sample(sac.batch_size, sac.utd, require_phi=phi is not None)
        else:
            batch = buffer.sample(agent.sample_size, require_phi=phi is not None)
    except GcrError:
        return None
    if phi is not None:
        ids = batch["ids"]
        # Demo-side rows that are intervened transitions come from the online buffer.
        demo = batch.get("demo", np.zeros(len(ids), bool)) & ~batch.get("intervened", np.zeros(len(ids), bool))
        phi.note_used(ids, demo)
    return batch


def deterministic_sac(cfg):
    """The run's SACConfig for the in-process learner: ``sac.compile`` unset runs eager unless
    ``runtime.compile_inprocess`` is on (then compiled, unless ``GCR_COMPILE=0``)."""
    import dataclasses

    sac = cfg.sac_config()
    if sac.compile is None and not cfg.runtime.compile_inprocess:
        return dataclasses.replace(sac, compile=False)
    return sac


class LearnerLoop:
    """Agent, replay buffer, optional RLPD demo side and the Φ labeller of one run (see the module docstring)."""

    def __init__(
        self,
        cfg,
        agent,
        buffer,
        labels: LabelTable,
        demos=None,
        demo_labels: LabelTable | None = None,
        *,
        phi_timeout_s: float = float("inf"),
        log=None,
    ):
        """``phi_timeout_s``: when the labeller asks again for frames whose Φ did not come back (in-process
        the answer comes back in the same call, so never; the process learner's predictor may die)."""
        from gcr.agents import MixedSampler

        self.cfg, self.agent, self.buffer, self.labels = cfg, agent, buffer, labels
        self.sac = agent.config
        self.shaped = self.sac.reward == "shaped"
        self.rc = cfg.env.reward_camera
        self.own_frames = labels.frames is not None
        self.demos, self.demo_labels = demos, demo_labels
        self.sampler = (
            MixedSampler(
                buffer,
                demos,
                self.sac.demo_fraction,
                interventions_to_demos=cfg.interventions.to_demos,
                seed=cfg.seed + 3,
            )
            if demos is not None
            else None
        )
        tables = {"online": (labels, buffer)}
        if demo_labels is not None:
            tables["demo"] = (demo_labels, demos)
        lc = cfg.learner
        self.phi = PhiLabeller(
            tables,
            batch=lc.phi_batch,
            inflight=lc.phi_inflight,
            max_lag=lc.phi_max_lag,
            request_timeout_s=phi_timeout_s,
            camera=self.rc,
            log=log,
        )
        self.oracle = cfg.uses_oracle
        if self.oracle:
            self.phi.versions = [ORACLE_VERSION]  # the one "checkpoint" every label comes from
        self.updates = 0
        self.phi_waits = 0
        self.last_info: dict = {}
        #: Per actor stream, the buffer id of its last stored next-frame while its episode goes on: the
        #: next transition's first frame is that one, so it gets no second label slot.
        self.last_nid: dict[str, int] = {}

    @classmethod
    def create(cls, cfg, device: str = "cpu", sac=None, **kw) -> LearnerLoop:
        """A fresh learner for ``cfg`` (reads the demo file for RLPD). ``sac``: the agent's settings
        (default :func:`deterministic_sac`; the process learner passes ``cfg.sac_config()``); ``kw`` go to
        the constructor."""
        from gcr.agents import ReplayBuffer, SACAgent

        spec, sac = cfg.obs_spec(), sac or deterministic_sac(cfg)
        shaped = sac.reward == "shaped"
        demos, demo_labels = load_demo_side(cfg, spec, shaped) if cfg.agent == "rlpd" else (None, None)
        agent = SACAgent(spec, sac, device=device, seed=cfg.seed)
        buffer = ReplayBuffer(spec, capacity=sac.buffer_capacity, seed=cfg.seed + 1, phi_dim=cfg.label_dim)
        size = cfg.env.image_size
        own = cfg.uses_reward_model and cfg.env.reward_camera not in spec.cameras  # frames for the predictor
        labels = LabelTable(buffer.capacity, (size, size, 3) if own else None, cfg.label_dim)
        return cls(cfg, agent, buffer, labels, demos, demo_labels, **kw)

    # --- storing -------------------------------------------------------------------------------
    def store(self, t: dict, stream: str = STREAM) -> None:
        """Add one transition (the actor's dict) of actor ``stream``; its reward-camera frames become unlabelled
        label slots (the oracle: slots labelled with Φ of the frames' state). A transition an operator made
        (``intervened``, HIL-SERL) is stored flagged."""
        cams = self.agent.spec.cameras
        obs, nobs = t["obs"], t["next_obs"]
        phi = phi_next = None
        if self.oracle:
            phi, phi_next = (float(oracle_potential(self.cfg.task, o["proprio"], o["privileged"])) for o in (obs, nobs))
        oid, nid = self.buffer.add(
            {**obs, "images": {c: obs["images"][c] for c in cams}},
            t["action"],
            float(t["reward"]),
            {**nobs, "images": {c: nobs["images"][c] for c in cams}},
            t["terminated"],
            t["truncated"],
            success=t["success"],
            phi=np.nan if phi is None else phi,
            phi_next=np.nan if phi_next is None else phi_next,
            stream=stream,
            intervened=bool(t.get("intervened", False)),
        )
        if self.shaped:
            if self.last_nid.get(stream) != oid:
                self.labels.new_frame(oid, obs["images"].get(self.rc), phi, ORACLE_VERSION)
            self.labels.new_frame(nid, nobs["images"].get(self.rc), phi_next, ORACLE_VERSION)
        if t["terminated"] or t["truncated"]:
            self.last_nid.pop(stream, None)
        else:
            self.last_nid[stream] = nid

    @property
    def env_steps(self) -> int:
        return self.buffer.total_added

    # --- learning ------------------------------------------------------------------------------
    def ready(self) -> bool:
        return len(self.buffer) >= max(1, self.cfg.learner.start_after)

    def update(self, run=None) -> bool:
        """One agent update; False when no batch can be drawn yet (too few Φ-labelled transitions).
        ``run(agent.update, batch)`` takes the step (default: here and now; the process learner runs it in
        a thread and goes on storing meanwhile)."""
        batch = sample_batch(self.agent, self.buffer, self.sampler, self.phi if self.shaped else None)
        if batch is None:
            self.phi_waits += 1
            return False
        self.last_info = self.agent.update(batch) if run is None else run(self.agent.update, batch)
        self.updates += 1
        return True

    def label(self, predictor, now: float) -> int:
        """Answer the labeller's requests with ``predictor`` (a :class:`~gcr.runtime.loops.PhiPredictor`);
        returns frames labelled. ``now`` is the schedule's clock (env steps), not the wall clock."""
        if not self.shaped or predictor is None:
            return 0
        n = 0
        for req in self.phi.next_requests(now=now):
            phi = predictor.label(req["frames"])
            self.phi.apply([{"buf": req["buf"], "ids": req["ids"], "phi": phi, "version": predictor.version}])
            n += len(req["ids"])
        return n

    # --- checkpoints ---------------------------------------------------------------------------
    def save(self, folder: Path) -> None:
        self.agent.save(folder / "agent", extra={"env_steps": self.env_steps, "updates": self.updates})
        self.buffer.save(folder / "replay.h5", compression=None)
        np.savez(folder / "labels_online.npz", **self.labels.arrays())
        if self.demo_labels is not None:
            np.savez(folder / "labels_demo.npz", phi=self.demo_labels.phi, version=self.demo_labels.version)
        p = self.phi
        write_json(
            folder / "learner.json",
            {
                "updates": self.updates,
                "phi_waits": self.phi_waits,
                "last_nid": self.last_nid,
                "sampler_rng": self.sampler._rng.bit_generator.state if self.sampler is not None else None,
                "demos_rng": self.demos._rng.bit_generator.state if self.demos is not None else None,
                "phi": {
                    "versions": p.versions,
                    "requests": p.requests,
                    "answers": p.answers,
                    "discarded": p.discarded,
                    "used_lag": p.used_lag,
                },
            },
        )

    @classmethod
    def load(cls, cfg, folder: Path, device: str = "cpu", **kw) -> LearnerLoop:
        """The learner :meth:`save` wrote to ``folder``. A process learner's checkpoint from before it kept
        ``learner.json`` restores what it holds (counters and labeller versions come from its own state)."""
        from gcr.agents import ReplayBuffer, SACAgent

        spec, sac = cfg.obs_spec(), cfg.sac_config()
        shaped = sac.reward == "shaped"
        demos, demo_labels = load_demo_side(cfg, spec, shaped) if cfg.agent == "rlpd" else (None, None)
        agent = SACAgent.load(folder / "agent", device=device)
        buffer = ReplayBuffer.load(folder / "replay.h5")
        labels = LabelTable.load(folder / "labels_online.npz", buffer.capacity)
        if demo_labels is not None and (folder / "labels_demo.npz").exists():
            demo_labels.restore_labels(folder / "labels_demo.npz", demos)
        self = cls(cfg, agent, buffer, labels, demos, demo_labels, **kw)
        st = read_json(folder / "learner.json")
        if st is None:
            return self
        last = st["last_nid"]  # one stream's id (or None) before the process learner shared this loop
        self.last_nid = dict(last) if isinstance(last, dict) else ({} if last is None else {STREAM: int(last)})
        self.updates, self.phi_waits = st["updates"], st["phi_waits"]
        if self.sampler is not None:
            self.sampler._rng.bit_generator.state = st["sampler_rng"]
            self.demos._rng.bit_generator.state = st["demos_rng"]
        for k, v in st["phi"].items():
            setattr(self.phi, k, v)
        return self

    # --- what it reports -----------------------------------------------------------------------
    def stats(self) -> dict:
        info = {f"agent_{k}": float(v) for k, v in self.last_info.items() if np.isfinite(v)}
        out = {"env_steps": self.env_steps, "updates": self.updates, "phi_waits": self.phi_waits, **info}
        if self.shaped:
            out.update(self.phi.stats())
        return out
