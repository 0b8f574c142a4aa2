"""``TrainConfig``: every knob of a ``gcr train`` run, with per-task presets and a CPU preset.

A run's ``config.json`` is this dataclass as JSON; every role process reads it, so the five
processes agree on one configuration and a run can be resumed (or one role restarted) from
its folder alone. Sections:

* top level: task, reward (``sparse``, the ``oracle`` control, ``vip-frozen``, ``vip-online``, ``gcr``,
  ``gcr-abs``, ``gcr-ic``, and the baselines ``r2r``, ``gail``, ``vice``, ``airl``), agent (``sac`` state,
  ``drq`` pixels, ``rlpd`` state + demos), data files, seed;
* :class:`EnvSection`: image size, reward camera, real-time pacing;
* :class:`BudgetSection`: env steps and/or wall minutes;
* ``sac``: overrides of :class:`gcr.agents.SACConfig` fields (the paper's DrQ/RLPD table is the
  default; the CPU preset shrinks the ensemble);
* :class:`RewardSection`: the reward model, its pre-training and online fine-tuning;
* :class:`LearnerSection`, :class:`ActorSection`, :class:`GoalSection`, :class:`RuntimeSection`;
* :class:`InterventionSection`: a human in the loop (HIL-SERL style), off by default.

Presets: :meth:`TrainConfig.preset` (task settings from the paper: episode length and image
size) and ``cpu=True`` (two cores: small images, the paper's 10 critics at half its batch, a smaller buffer,
one torch thread per role, background roles niced so the actor keeps the env's rate).
"""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gcr.errors import GcrError

BASELINE_REWARDS = ("r2r", "gail", "vice", "airl")
#: Rewards without a reward model (no videos, no reward roles): the sparse floor and the oracle ceiling.
NO_MODEL_REWARDS = ("sparse", "oracle")
REWARDS = ("sparse", "oracle", "vip-frozen", "vip-online", "gcr", "gcr-abs", "gcr-ic", *BASELINE_REWARDS)
AGENTS = ("sac", "drq", "rlpd")
ROLES = ("goal_classifier", "reward_learner", "reward_predictor", "learner", "actor")


@dataclass(frozen=True)
class RewardSettings:
    """What a reward choice trains. The baselines (gcr.reward.baselines) label frames with their own
    reward and are composed in the absolute form, R' = 10·R + c·r(s′) (AIRL: c·f(s, s′)); they learn
    from all agent frames."""

    #: The contrastive term of the GCR loss: ``none``, ``sc`` or ``ic`` (gcr.reward.losses).
    contrastive: str = "none"
    #: The shaping variant R' is composed with (gcr.reward.shaping): ``delta``, ``absolute``, ``airl``.
    shaping: str = "delta"
    #: The reward model keeps training on the agent's frames during the run.
    online: bool = False
    #: The actor sends failed episodes' frames as negatives.
    negatives: bool = False


#: reward choice → what it trains (``sparse`` uses no reward model: the defaults). ``oracle`` trains
#: nothing either: its Φ comes from the simulator's state (gcr.reward.oracle), shaped as GCR's is.
REWARD_SETTINGS: dict[str, RewardSettings] = {
    "oracle": RewardSettings("none", "delta", online=False, negatives=False),
    "vip-frozen": RewardSettings("none", "delta", online=False, negatives=False),
    "vip-online": RewardSettings("none", "delta", online=True, negatives=False),
    "gcr": RewardSettings("sc", "delta", online=True, negatives=True),
    "gcr-abs": RewardSettings("sc", "absolute", online=True, negatives=True),
    "gcr-ic": RewardSettings("ic", "delta", online=True, negatives=True),
    "r2r": RewardSettings("none", "absolute", online=True, negatives=False),
    "gail": RewardSettings("none", "absolute", online=True, negatives=False),
    "vice": RewardSettings("none", "absolute", online=True, negatives=False),
    "airl": RewardSettings("none", "airl", online=True, negatives=False),
}
#: Settings added after runs were saved, with what those runs did: a config.json without one gets that value,
#: and an experiment cell's settings hash leaves the key out at that value (gcr.experiments.spec).
SAVED_BEFORE = (
    ("reward_model", "pace_from", "start"),
    ("reward_model", "bf16", False),
    ("runtime", "compile_inprocess", False),
    ("env", "geometry", "visual"),
)
#: Settings that were removed (``section, key, default then``): an old config.json loses them, and an
#: experiment cell's settings hash keeps them at that default, so recorded cells keep their hash.
REMOVED = (
    ("learner", "wal_fsync_s", 2.0),  # the learner's write-ahead log: the actor's log replaced it
    ("actor", "outbox_size", 20_000),  # the actor's re-send outbox: likewise
)
#: agent choice → SACConfig preset
AGENT_PRESETS = {"sac": "state", "drq": "drq", "rlpd": "rlpd"}


@dataclass
class EnvSection:
    image_size: int = 84
    #: The camera the reward model sees (the paper: the shoulder camera only).
    reward_camera: str = "front"
    #: Cameras a pixel (DrQ) agent sees; state agents use proprio + object state.
    agent_cameras: tuple[str, ...] = ("front", "wrist")
    #: Pace the actor at the task's control rate (a real robot's pace); False: as fast as the sim.
    realtime: bool = False
    #: Override the task's fixed episode length (None: the paper's, e.g. 100 for pick_cube).
    episode_length: int | None = None
    #: A robot server's address (`gcr robot serve`, e.g. tcp://127.0.0.1:5710) the actor drives;
    #: None: the in-process simulator.
    robot: str | None = None
    #: Pixels (square) the simulator's cameras render before ``crop``; None: ``image_size``.
    render_size: int | None = None
    #: Per camera, [top, left, height, width] in pixels of the rendered frame: the workspace window
    #: that is resized to ``image_size`` (SERL's per-camera crop; gcr.envs.crop). Videos must be
    #: collected with the same crop (``gcr collect --crop``); the run checks their recorded one.
    crop: dict[str, list[int]] = field(default_factory=dict)
    #: What the simulator's cameras draw: "visual" meshes (as modelled), "lean" (pick_cube: the same meshes
    #: simplified to about a tenth of their faces, frames 2-3x cheaper on a CPU renderer and within a few
    #: grey levels of visual; the physics is untouched) or "collision" (the low-poly collision geoms). Videos
    #: must be collected with the same (``gcr collect --geometry``); the run checks their recorded one.
    geometry: str = "visual"


@dataclass
class BudgetSection:
    #: Stop after this many env steps stored by the learner (None: no limit).
    env_steps: int | None = 100_000
    #: Stop after this many wall-clock minutes of training (summed over resumes; None: no limit).
    minutes: float | None = None


@dataclass
class RewardSection:
    encoder: str = "small_conv"
    embed_dim: int = 128
    #: A reward checkpoint to start from (``gcr reward train`` output); None: pre-train first.
    init: str | None = None
    #: Pre-training steps on the passive videos when no ``init`` is given (failed episodes in
    #: the video files seed the negative buffer).
    pretrain_steps: int = 2000
    batch_size: int = 32  # paper
    #: None: 1e-4 from scratch, 1e-6 (paper) with a pretrained backbone.
    lr: float | None = None
    weight_decay: float = 1e-3  # paper
    negative_capacity: int = 20_000  # paper
    alpha: float = 0.95  # paper: negatives and goals are the frames after the first 95%
    omega1: float = 1.0
    omega2: float = 1.0
    augment_shift: int = 4
    target_embodiment: str = "panda"
    #: Publish (and checkpoint) the reward model every this many online training steps.
    publish_every: int = 100
    #: Cap on online reward-model steps per second (None: as fast as the CPU allows).
    max_steps_per_s: float | None = None
    #: Pace the online reward model by the agent's env steps instead: at most this many steps per
    #: env step (counted at each episode's end), with no wall-clock cap. With the actor in lock-step
    #: (``actor.max_steps_per_update``) a run's reward-step count then no longer depends on machine
    #: load, which a wall-clock cap does. None: ``max_steps_per_s`` alone.
    steps_per_env_step: float | None = None
    #: Where that pace counts env steps from: "online", the env step at which RL starts (the reward
    #: model's steps then follow the agent's from there); "start", env step 0, so that the first
    #: window owes ``steps_per_env_step`` x the warm-up at once (what cells recorded before this
    #: setting ran; it held the first agent update back ~8 s on two cores).
    pace_from: str = "online"
    #: bf16 autocast (and channels_last) for the reward model's training passes where the CPU or GPU has
    #: bf16 units (2-3x faster steps on AVX-512-BF16 / AMX); None: there, and fp32 elsewhere. Labelling
    #: stays fp32 (bf16 slows small-conv inference on CPU). GCR / VIP training; the baselines stay fp32.
    bf16: bool | None = None
    #: Snapshot the negative buffer this often (what comes between is pulled again from the actor's log).
    negatives_snapshot_s: float = 300.0
    #: vip-online: successful agent episodes join the passive videos (at most this many kept).
    online_videos: int = 50
    #: A VIP / LIV / R3M / torchvision file (one you have) to start the encoder from.
    pretrained: str | None = None
    pretrained_kind: str | None = None
    # --- the baselines (r2r, gail, vice, airl; gcr.reward.baselines) ---
    #: c in R' = 10·R + c·r(s′): the baselines' rewards are log-odds, used as they are (no clipping).
    irl_reward_scale: float = 1.0
    #: Rank2Reward's λ (weight of the discriminator's log-odds).
    irl_lambda: float = 1.0
    mixup: bool = True  # paper
    state_noise: float = 0.01  # paper: on
    #: Train the heads only on a frozen ``pretrained`` encoder (the paper's "frozen" R3M / LIV rows).
    freeze_encoder: bool = False
    #: None: the paper's batch by backbone (256 R3M frozen, 128 LIV frozen, 32 / 16 fine-tuned).
    irl_batch_size: int | None = None
    #: Frames of the agent's episodes (all of them) kept for the discriminators.
    agent_frames_capacity: int = 20_000


@dataclass
class LearnerSection:
    #: Online transitions stored before the first update.
    start_after: int = 256
    #: Publish actor weights every this many updates (and at least every weights_every_s).
    weights_every: int = 10
    weights_every_s: float = 2.0
    checkpoint_every_s: float = 300.0
    #: Frames per Φ request to the reward predictor, and at most this many frames in flight.
    phi_batch: int = 256
    phi_inflight: int = 2048
    #: A Φ label more than this many reward checkpoints behind the newest one the predictor
    #: used is discarded (the transition is not sampled until relabelled): staleness bound.
    phi_max_lag: int = 3
    #: Ask again for frames whose Φ did not come back within this many seconds.
    phi_request_timeout_s: float = 30.0
    #: Use at most this many demos (RLPD); None: all successful demos in the file.
    num_demos: int | None = None
    #: torch device of the learner ("auto": CUDA when available).
    device: str = "auto"


@dataclass
class ActorSection:
    #: Simulation lock-step (opt-in): the actor waits while it is more than this many env steps
    #: per learner update ahead (after the random/start-up steps). None: never waits, as on a
    #: robot. Useful for CPU benchmarks whose learner rate depends on machine load.
    max_steps_per_update: float | None = None
    #: Flush the actor's logs of what it sends (``RUN/actor/*_log``; gcr.messaging.stream_log) to disk at
    #: most this often: a power cut loses at most this much; a crash of any process loses nothing.
    log_fsync_s: float = 2.0
    #: Goal-classifier queries: deadline per call, and how many steps may wait for a label.
    goal_timeout_s: float = 2.0
    goal_pending_max: int = 2000
    #: Seconds to wait for the first policy weights before acting randomly (never blocks after).
    first_weights_wait_s: float = 0.0
    #: Every this many episodes, one with the deterministic (mean) policy, flagged ``eval`` in
    #: episodes.csv (its transitions are stored like any other); 0: never.
    eval_every: int = 0
    #: Keep the reward camera's frames of the last this many failed episodes (``actor/failed/``;
    #: reward-model runs only) for the reward-hacking check of ``gcr experiment report``.
    keep_failed_episodes: int = 4
    #: Stop acting and exit once the run's orchestrator (``gcr train``) has been unreachable this long: its run
    #: ended or died, so no actor, a rejoined one included, may go on commanding its robot.
    orphan_s: float = 10.0


@dataclass
class GoalSection:
    #: ``sim`` (the simulator's success check), a shipped plug-in (``detector``, ``vlm``,
    #: ``classifier``, ``human``: gcr.goals) or your own ``package.module:Class`` /
    #: ``path/to/file.py:Class`` (see gcr.goals.base).
    classifier: str = "sim"
    options: dict = field(default_factory=dict)


@dataclass
class InterventionSection:
    """Human interventions during training (HIL-SERL): the operator takes over from the policy.

    While the device reports ``intervening`` the actor executes the operator's action instead of
    the policy's and flags the transition ``intervened``; ``stop`` pauses the actor (nothing is
    lost) until it clears. See :mod:`gcr.teleop.operator`.
    """

    #: The operator's device; None: no human in the loop. A driver name for
    #: ``gcr.teleop.open_device`` (e.g. ``keyboard``, ``spacemouse``, ``gamepad``),
    #: ``scripted:FILE.json`` (a list of states replayed one per actor step: tests, replays), or
    #: ``package.module:function`` / ``path/to/file.py:function`` returning a device.
    device: str | None = None
    #: Keywords for the device factory (``open_device(name, **options)`` or the function).
    options: dict = field(default_factory=dict)
    #: HIL-SERL's choice: intervened transitions are drawn on the demo side of RLPD batches as
    #: well as with the online data. Agents without demos (sac, drq) have no demo side (HIL-SERL
    #: always trains with demos): there they are online data only, as with False.
    to_demos: bool = True


@dataclass
class RuntimeSection:
    #: Where the roles run (gcr.runtime.inprocess): ``inprocess`` (one process, a schedule counted in
    #: env steps: deterministic), ``processes`` (five processes over ZeroMQ: a robot PC + a GPU server),
    #: or ``auto``: in-process unless a robot, another host, a goal-classifier service or an
    #: intervention device needs the processes.
    placement: str = "auto"
    #: In-process: compile the learner's training passes (torch.compile, ahead in a child process during the
    #: warm-up's random steps) when ``sac.compile`` is unset. Off by default: eager needs no compile (a minute
    #: on two cores, cold), and the recorded grids ran eager. Both repeat exactly
    #: (benchmarks/results/compiled_determinism.md).
    compile_inprocess: bool = False
    #: In-process: env steps between checkpoints (taken at the next episode end); at most these are redone.
    checkpoint_every_env_steps: int = 2000
    #: In-process: env steps between metrics rows (CSV, TensorBoard, W&B).
    log_every_env_steps: int = 500
    #: In-process: the actor acts with a policy copy refreshed every this many env steps (and at each
    #: episode end) while the learner side works on the buffer as it was at the refresh.
    sync_every_env_steps: int = 10
    #: First of 8 consecutive ports (one per channel); None picks a free range on loopback.
    base_port: int | None = None
    #: Host peers connect to; non-loopback needs ``keys_dir`` (CURVE).
    host: str = "127.0.0.1"
    #: Interface to bind (e.g. 0.0.0.0 for a robot PC + GPU server); None: ``host``.
    bind_host: str | None = None
    keys_dir: str | None = None
    #: torch / BLAS threads per role (one per role keeps five processes within two cores).
    threads: dict = field(default_factory=lambda: {r: 1 for r in ROLES})
    #: Niceness added per role: background roles yield the CPU to the actor.
    nice: dict = field(
        default_factory=lambda: {
            "actor": 0,
            "goal_classifier": 0,
            "learner": 10,
            "reward_predictor": 10,
            "reward_learner": 15,
        }
    )
    heartbeat_s: float = 1.0
    missed_beats: int = 5
    #: Restart a role that dies (in the one-machine orchestrator), at most this many times.
    auto_restart: int = 3
    #: Seconds between metrics rows (CSV, TensorBoard) and progress lines.
    log_every_s: float = 10.0
    #: Do not start the actor locally; wait for one started with ``gcr serve actor`` elsewhere.
    remote_actor: bool = False
    #: Stop the run (exit code 1) once a role has died more than ``auto_restart`` times, instead of
    #: waiting for you to fix and rejoin it: unattended runs (``gcr experiment``) count it a crash.
    stop_on_failed_role: bool = False
    #: Otherwise wait this long for you to rejoin it (``gcr serve ROLE --run RUN --rejoin``), then stop the run
    #: cleanly: a role that keeps dying must not leave ``gcr train`` running forever.
    rejoin_wait_s: float = 120.0
    #: Weights & Biases (``pip install 'gcr[wandb]'``): the metrics.csv scalars at env steps, the config
    #: and the kept failed episodes as videos (gcr.loggers). Resumes continue the same W&B run.
    wandb: bool = False
    wandb_project: str = "gcr"
    #: None: the run folder's name.
    wandb_name: str | None = None
    #: online, offline or disabled; None: $WANDB_MODE, else online when WANDB_API_KEY is set, else offline.
    wandb_mode: str | None = None
    #: Where W&B writes its files; None: the run folder (``RUN/wandb/``).
    wandb_dir: str | None = None


@dataclass
class TrainConfig:
    task: str = "pick_cube"
    reward: str = "gcr"
    agent: str = "rlpd"
    seed: int = 0
    #: HDF5 demos with actions (RLPD); also passive videos for the reward unless ``videos`` is given.
    demos: str | None = None
    #: HDF5 datasets of passive videos (actions not needed) for the reward model.
    videos: tuple[str, ...] = ()
    env: EnvSection = field(default_factory=EnvSection)
    budget: BudgetSection = field(default_factory=BudgetSection)
    #: Overrides of gcr.agents.SACConfig fields, e.g. {"num_critics": 2}.
    sac: dict = field(default_factory=dict)
    reward_model: RewardSection = field(default_factory=RewardSection)
    learner: LearnerSection = field(default_factory=LearnerSection)
    actor: ActorSection = field(default_factory=ActorSection)
    goal: GoalSection = field(default_factory=GoalSection)
    interventions: InterventionSection = field(default_factory=InterventionSection)
    runtime: RuntimeSection = field(default_factory=RuntimeSection)
    #: The preset this config started from (for the record).
    preset_name: str = ""
    #: Action / proprio / privileged sizes of the task, filled in when a run is created (so roles
    #: need not build an env to learn them).
    dims: dict = field(default_factory=dict)

    # --- derived ---------------------------------------------------------------------------------
    @property
    def uses_reward_model(self) -> bool:
        return self.reward not in NO_MODEL_REWARDS

    @property
    def uses_oracle(self) -> bool:
        """The control: Φ of each stored frame from the simulator's state (gcr.reward.oracle)."""
        return self.reward == "oracle"

    @property
    def shapes_reward(self) -> bool:
        """The agent learns from R' = shaped(R, Φ(s), Φ(s′)): a learned reward or the oracle."""
        return self.uses_reward_model or self.uses_oracle

    @property
    def reward_settings(self) -> RewardSettings:
        return REWARD_SETTINGS.get(self.reward, RewardSettings())

    @property
    def trains_reward_online(self) -> bool:
        return self.uses_reward_model and self.reward_settings.online

    @property
    def sends_negatives(self) -> bool:
        return self.uses_reward_model and self.reward_settings.negatives

    @property
    def sends_videos(self) -> bool:
        return self.reward == "vip-online"

    @property
    def is_baseline(self) -> bool:
        return self.reward in BASELINE_REWARDS

    @property
    def sends_agent_frames(self) -> bool:
        """The baselines' discriminators learn from every frame of the agent's episodes."""
        return self.is_baseline

    @property
    def label_dim(self) -> int:
        """Reward-label channels per frame: 2 for AIRL's (g, h), else 1 (Φ or a baseline's r)."""
        return 2 if self.reward_settings.shaping == "airl" else 1

    @property
    def roles(self) -> tuple[str, ...]:
        """The roles this run starts: the reward roles only when a reward model is used."""
        if self.uses_reward_model:
            return ROLES
        return tuple(r for r in ROLES if not r.startswith("reward_"))

    @property
    def discount(self) -> float:
        """The RL discount (AIRL's shaping uses the same γ)."""
        from gcr.agents import SACConfig

        return float(self.sac.get("discount", SACConfig.preset(AGENT_PRESETS.get(self.agent, "state")).discount))

    def sac_config(self):
        from gcr.agents import SACConfig
        from gcr.reward.shaping import ShapingConfig

        shaping = ShapingConfig(
            variant=self.reward_settings.shaping,
            intrinsic_scale=self.reward_model.irl_reward_scale if self.is_baseline else 10.0,
            gamma=self.discount,
        )
        changes = {"reward": "shaped" if self.shapes_reward else "sparse", "shaping": shaping, **self.sac}
        if isinstance(changes.get("shaping"), dict):
            changes["shaping"] = ShapingConfig(**changes["shaping"])
        return SACConfig.preset(AGENT_PRESETS[self.agent], **changes)

    def env_cameras(self) -> tuple[str, ...]:
        """What the actor renders: the agent's cameras (pixels), the reward camera, and the camera a
        vision goal classifier looks at (option ``camera``, default front; a state-based sparse run
        would otherwise render nothing for it to see)."""
        cams = list(self.env.agent_cameras) if self.agent == "drq" else []
        if self.uses_reward_model and self.env.reward_camera not in cams:
            cams.append(self.env.reward_camera)
        if self.goal.classifier in ("detector", "vlm", "classifier") or (
            ":" in self.goal.classifier and "camera" in self.goal.options
        ):
            cam = str(self.goal.options.get("camera", "front"))
            if cam not in cams:
                cams.append(cam)
        return tuple(cams)

    def obs_spec(self):
        """The agent's ObsSpec, built from the task (no env needed)."""
        from gcr.agents import ObsSpec

        dims = self.dims or task_dims(self.task)
        pixels = self.agent == "drq"
        return ObsSpec(
            action_dim=dims["action"],
            proprio_dim=dims["proprio"],
            privileged_dim=0 if pixels else dims["privileged"],
            cameras=tuple(self.env.agent_cameras) if pixels else (),
            image_size=self.env.image_size,
        )

    def env_options(self) -> dict:
        """The keyword options of ``gcr.envs.make`` this run's env section sets (cameras and seed aside)."""
        return {
            "image_size": self.env.image_size,
            "render_size": self.env.render_size,
            "crops": self.env.crop,
            "episode_length": self.env.episode_length,
            "geometry": self.env.geometry,
        }

    def _camera_view_problems(self, check_files: bool) -> list[str]:
        """A crop inside the rendered frame and a geometry the task can draw; videos collected with the same crop,
        render size and geometry."""
        from gcr.data.hdf5 import Dataset
        from gcr.envs import EnvConfig, get_spec

        try:
            env = EnvConfig(
                image_size=self.env.image_size,
                render_size=self.env.render_size,
                crops=self.env.crop,
                geometry=self.env.geometry,
            )
            env.validate(get_spec(self.task))
        except GcrError as e:
            return [str(e)]
        if not check_files:
            return []
        problems = []
        want = env.crop_of(self.env.reward_camera)
        for path in self.reward_videos():
            if not str(path).endswith((".hdf5", ".h5")) or not Path(path).exists():
                continue
            try:
                with Dataset(path) as ds:
                    args = ds.env_args
            except GcrError:
                continue  # an unreadable file is reported where it is loaded
            if args.get("type") != "gcr" or args.get("env_name") != self.task:
                continue  # videos from elsewhere (another task, a robot, people): no crop on record
            kw = args.get("env_kwargs", {})
            got = dict(EnvConfig(crops=kw.get("crops") or ()).crops).get(self.env.reward_camera)
            got_px = kw.get("render_size") or kw.get("image_size")
            if got != want or (want is not None and got_px != env.render_px):
                fix = f"--crop {','.join(map(str, want))} --render-size {env.render_px}" if want else "no --crop"
                problems.append(
                    f"{path}: its {self.env.reward_camera!r} frames were collected with crop "
                    f"{list(got) if got else 'none'} of a {got_px} px render, but this run crops "
                    f"{list(want) if want else 'nothing'} of {env.render_px} px; "
                    f"the reward model would compare two different views. Collect the videos again with the "
                    f"run's crop (`gcr collect ... {fix}`), or set env.crop to match them"
                )
            drawn = kw.get("geometry") or "visual"
            if drawn != self.env.geometry:
                problems.append(
                    f"{path}: its frames were drawn with geometry {drawn!r}, but this run draws {self.env.geometry!r}; "
                    f"the reward model would compare two different views. Collect the videos again with "
                    f"`gcr collect ... --geometry {self.env.geometry}`, or set env.geometry={drawn}"
                )
        return problems

    def reward_videos(self) -> tuple[str, ...]:
        return tuple(self.videos) or ((self.demos,) if self.demos else ())

    def reward_train_config(self):
        from gcr.reward.baselines import BaselineConfig
        from gcr.reward.losses import GCRLossConfig
        from gcr.reward.model import RewardModelConfig
        from gcr.reward.train import RewardTrainConfig

        r = self.reward_model
        baseline = BaselineConfig(
            method=self.reward if self.is_baseline else "gail",
            lam=r.irl_lambda,
            mixup=r.mixup,
            state_noise=r.state_noise,
            gamma=self.discount,
            freeze_encoder=r.freeze_encoder,
            batch_size=r.irl_batch_size,
        )
        return RewardTrainConfig(
            model=RewardModelConfig(
                encoder=r.encoder, embed_dim=r.embed_dim, image_size=self.env.image_size, camera=self.env.reward_camera
            ),
            loss=GCRLossConfig(omega1=r.omega1, omega2=r.omega2, contrastive=self.reward_settings.contrastive),
            steps=r.pretrain_steps,
            batch_size=r.batch_size,
            lr=r.lr,
            weight_decay=r.weight_decay,
            checkpoint_every=max(1, r.publish_every),
            target_embodiment=r.target_embodiment,
            alpha=r.alpha,
            augment_shift=r.augment_shift,
            seed=self.seed,
            threads=int(self.runtime.threads.get("reward_learner", 1)),
            pretrained=r.pretrained,
            pretrained_kind=r.pretrained_kind,
            method=self.reward if self.is_baseline else "gcr",
            baseline=baseline,
            bf16=r.bf16,
        )

    # --- validation ------------------------------------------------------------------------------
    def validate(self, check_files: bool = True) -> TrainConfig:
        from gcr.envs import CAMERAS, get_spec

        get_spec(self.task)
        problems = []
        if self.reward not in REWARDS:
            problems.append(f"reward {self.reward!r} is not one of {', '.join(REWARDS)}")
        if self.agent not in AGENTS:
            problems.append(f"agent {self.agent!r} is not one of {', '.join(AGENTS)}")
        if self.agent == "rlpd" and not self.demos:
            problems.append(
                "agent rlpd needs demonstrations with actions: pass --demos FILE "
                "(e.g. from `gcr collect --task TASK --expert 5 --cameras front`)"
            )
        if self.uses_reward_model and not self.reward_videos() and not self.reward_model.init:
            problems.append(f"reward {self.reward} needs passive videos (--videos FILE ...) or demos to learn from")
        if self.uses_oracle:
            problems += self._oracle_problems()
        if self.env.reward_camera not in CAMERAS:
            problems.append(f"reward camera {self.env.reward_camera!r} is not one of {CAMERAS}")
        problems += self._camera_view_problems(check_files)
        if self.env.robot is not None and (self.env.crop or self.env.render_size):
            problems.append(
                "env.crop / env.render_size crop the simulator's cameras; a robot server sends its own "
                "frames: crop them there (or unset env.crop for this run)"
            )
        if self.env.robot is not None and self.env.geometry != "visual":
            problems.append(
                f"env.geometry={self.env.geometry} changes what the simulator draws; a robot server sends camera "
                "frames: leave env.geometry at visual for this run"
            )
        if self.env.robot is None and get_spec(self.task).simulator == "franky":
            from gcr.envs.franka_tasks import robot_only_message

            problems.append(robot_only_message(self.task))
        if self.env.robot is not None and "://" not in str(self.env.robot):
            problems.append(
                f"env.robot {self.env.robot!r} is not a ZeroMQ address; use e.g. tcp://127.0.0.1:5710 "
                "(where `gcr robot serve` listens)"
            )
        if self.budget.env_steps is None and self.budget.minutes is None:
            problems.append("the budget has neither env_steps nor minutes; give at least one")
        if self.budget.env_steps is not None and self.budget.env_steps < 1:
            problems.append(f"budget.env_steps must be >= 1, got {self.budget.env_steps}")
        unknown = set(self.runtime.threads) - set(ROLES)
        if unknown:
            problems.append(f"runtime.threads names unknown roles {sorted(unknown)}")
        if self.reward_model.freeze_encoder and not self.reward_model.pretrained:
            problems.append(
                "reward_model.freeze_encoder needs reward_model.pretrained (a VIP/LIV/R3M file): a frozen "
                "random encoder gives the discriminator random features"
            )
        if self.reward_model.pace_from not in ("online", "start"):
            problems.append(
                f"reward_model.pace_from {self.reward_model.pace_from!r} is not one of online, start (the env step "
                "the reward model's pace counts from: RL's start, or env step 0)"
            )
        if self.runtime.wandb_mode not in (None, "online", "offline", "disabled"):
            problems.append(
                f"runtime.wandb_mode {self.runtime.wandb_mode!r} is not one of online, offline, disabled "
                "(or null: online when WANDB_API_KEY is set, else offline)"
            )
        device = self.interventions.device
        if device is not None and (not isinstance(device, str) or not device.strip()):
            problems.append(
                f"interventions.device {device!r} is not a device name; give a driver name (keyboard, "
                "spacemouse, gamepad), scripted:FILE.json or module:function, or null for none"
            )
        elif not isinstance(self.interventions.options, dict):
            problems.append(
                f"interventions.options must be a JSON object of keywords for the device, got "
                f"{self.interventions.options!r}"
            )
        elif device is not None and device.startswith("scripted:") and check_files:
            if not Path(device.removeprefix("scripted:")).exists():
                problems.append(f"interventions.device {device!r}: the scripted states file does not exist")
        if check_files:
            for path in [self.demos, *self.videos, self.reward_model.init, self.reward_model.pretrained]:
                if path and not Path(path).exists():
                    problems.append(f"{path} does not exist")
        if problems:
            raise GcrError("invalid training config: " + "; ".join(problems))
        try:
            self.sac_config()
        except (TypeError, ValueError) as e:
            raise GcrError(f"invalid sac overrides {self.sac}: {e}") from None
        return self

    def _oracle_problems(self) -> list[str]:
        """The oracle needs a task with a potential (either learner labels a frame with it as it is stored)."""
        from gcr.reward.oracle import ORACLES, no_oracle_message

        return [] if self.task in ORACLES else [no_oracle_message(self.task)]

    # --- JSON ------------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        return json.loads(json.dumps(dataclasses.asdict(self)))

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        return _from_dict(cls, d)

    def save(self, path: str | os.PathLike) -> Path:
        from gcr.checkpoint_io import write_text_atomic

        return write_text_atomic(path, json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load(cls, path: str | os.PathLike) -> TrainConfig:
        path = Path(path)
        if path.is_dir():
            path = path / "config.json"
        if not path.exists():
            raise GcrError(f"{path}: no such run config; a run folder holds the config.json that `gcr train` wrote")
        try:
            d = json.loads(path.read_text())
            for section, key, before in SAVED_BEFORE:  # a run that predates a setting resumes as it ran
                if isinstance(d.get(section), dict):
                    d[section].setdefault(key, before)
            for section, key, _ in REMOVED:
                if isinstance(d.get(section), dict):
                    d[section].pop(key, None)
            return cls.from_dict(d)
        except (ValueError, TypeError) as e:
            raise GcrError(f"{path}: not a valid run config ({e})") from None

    # --- presets ---------------------------------------------------------------------------------
    @classmethod
    def preset(cls, task: str = "pick_cube", *, cpu: bool = False, **changes) -> TrainConfig:
        """The paper's settings for ``task`` (``cpu=True``: the two-core CPU variant), then ``changes``.

        ``changes`` are top-level fields or ``section={...}`` dicts that update a section.
        """
        from gcr.envs import get_spec

        spec = get_spec(task)
        cfg = cls(task=task, preset_name=f"{task}{'+cpu' if cpu else ''}")
        # Paper: 84x84 cameras, 20k negatives; budgets ~ a few hours of robot time at 5-10 Hz.
        cfg.budget.env_steps = {
            "pick_cube": 50_000,
            "lift": 100_000,
            "can": 200_000,
            "square": 300_000,
            "stack": 400_000,
        }.get(task, 100_000)
        if cpu:
            cfg.env.image_size = 48
            cfg.budget.env_steps = 20 * spec.episode_length * 10  # 200 episodes
            # Measured in the full five-process run on two cores (benchmarks/results/runtime*.md): with
            # the fast learner path, 10 critics at batch 128 keep up with the actor (1.08 env steps per
            # UTD-4 update); the paper's batch 256 does not (1.59), and 2 critics left it half idle (0.47).
            cfg.sac = {
                "num_critics": 10,
                "critic_subsample": 2,
                "batch_size": 128,
                "buffer_capacity": 30_000,
                "random_steps": 500,
            }
            cfg.reward_model.pretrain_steps = 300
            cfg.reward_model.publish_every = 50
            cfg.reward_model.negative_capacity = 5_000
            cfg.reward_model.max_steps_per_s = 2.0
            cfg.learner.checkpoint_every_s = 120.0
            cfg.learner.phi_max_lag = 3
        return cfg.update(**changes)

    def apply_overrides(self, pairs, flag: str = "--set") -> TrainConfig:
        """Apply ``section.field=value`` pairs (``--set``, a spec's ``set = [...]``), typed from the dataclasses:
        see :mod:`gcr.config_overrides`. ``sac.FIELD`` keys are :class:`gcr.agents.SACConfig` fields."""
        from gcr.config_overrides import apply_overrides

        return apply_overrides(self, pairs, flag, typed_dicts={"sac": _sac_config_class})

    def update(self, **changes) -> TrainConfig:
        """Set top-level fields, or update sections with dicts (``budget={"env_steps": 500}``)."""
        for key, value in changes.items():
            if key not in {f.name for f in dataclasses.fields(self)}:
                raise GcrError(f"unknown TrainConfig field {key!r}")
            current = getattr(self, key)
            if dataclasses.is_dataclass(current) and isinstance(value, dict):
                known = {f.name for f in dataclasses.fields(current)}
                bad = set(value) - known
                if bad:
                    raise GcrError(f"unknown {key} setting(s) {sorted(bad)}; known: {', '.join(sorted(known))}")
                for k, v in value.items():
                    setattr(current, k, tuple(v) if isinstance(getattr(current, k), tuple) else v)
            elif key == "sac" and isinstance(value, dict):
                self.sac = {**self.sac, **value}
            else:
                setattr(self, key, tuple(value) if isinstance(current, tuple) else value)
        return self


def _sac_config_class():
    from gcr.agents.config import SACConfig

    return SACConfig


def _from_dict(cls, d: dict):
    if not isinstance(d, dict):
        raise TypeError(f"{cls.__name__} needs a JSON object, got {type(d).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = set(d) - set(fields)
    if unknown:
        raise TypeError(f"unknown {cls.__name__} field(s) {sorted(unknown)}")
    kwargs: dict[str, Any] = {}
    defaults = cls()
    for name, value in d.items():
        current = getattr(defaults, name)
        if dataclasses.is_dataclass(current):
            kwargs[name] = _from_dict(type(current), value)
        elif isinstance(current, tuple):
            kwargs[name] = tuple(value)
        else:
            kwargs[name] = value
    return cls(**kwargs)


_DIMS: dict[str, dict[str, int]] = {}


def task_dims(task: str) -> dict[str, int]:
    """Action / proprio / privileged sizes of a task (from a physics-only env, cached)."""
    if task not in _DIMS:
        from gcr.envs import get_spec, make

        if "dims" in get_spec(task).extra:  # a task served by a robot backend only: its declared sizes
            return dict(get_spec(task).extra["dims"])
        env = make(task, cameras=())
        try:
            space = env.observation_space
            _DIMS[task] = {
                "action": int(env.action_space.shape[0]),
                "proprio": int(space["proprio"].shape[0]),
                "privileged": int(space["privileged"].shape[0]),
            }
        finally:
            env.close()
    return _DIMS[task]
