"""The in-process placement: all five roles in one process, on a schedule counted in env steps.

The default for simulated tasks on one host (``runtime.placement``; :func:`resolve_placement`).
The run advances in *windows* of at most ``runtime.sync_every_env_steps`` env steps, cut short
at an episode's end. During a window the actor steps the env with a frozen copy of the policy
(the main thread) while two threads work on the state of the window's start: the learner thread
labels stored frames with the reward checkpoint published last (:class:`gcr.reward.labelling.PhiLabeller`,
staleness counted in checkpoint versions), then takes one agent update per
``actor.max_steps_per_update`` env steps (lock-step 1.0 by default) past the warm-up
(``sac.random_steps`` and ``learner.start_after``); the reward thread takes
``reward_model.steps_per_env_step`` reward steps per env step and publishes every
``reward_model.publish_every``. The reward model's pre-training runs in the reward thread while
the actor takes its first, random, steps, and so does, where the learner is compiled
(``runtime.compile_inprocess``, opt-in), the compile of its training passes (in a child process that
fills torch.compile's disk cache: :class:`CompileCache`); the first update waits for both, and runs
alone while it loads the compiled code. At the window's end the
actor's transitions are stored, finished episodes go to the CSV and the reward learner, and the
actor takes the new weights. The threads touch disjoint state between those points, so no result
depends on the machine: the same settings and seed give the same ``episodes.csv`` and
``metrics.csv`` (all but the wall-clock columns, :data:`WALL_COLUMNS`).

Every ``runtime.checkpoint_every_env_steps`` (at an episode's end, where the env needs no saving)
the whole state is written to ``RUN/learner/ckpt-N`` (agent, replay, labels, RNGs, schedule;
the reward learner under ``reward_learner/``). ``gcr train --resume`` after kill -9 restarts
from it, drops the CSV rows written after it (TensorBoard hides their events: ``purge_step``), and
redoes the same steps: the result equals an uninterrupted run's. At most the work since the last checkpoint is lost.

A budget in env steps stops the run at the first episode end at or past it (the episode in
flight is finished), so a run stores at most its budget plus that episode.
"""

from __future__ import annotations

import contextlib
import csv
import logging
import os
import signal
import sys
import threading
import time
from collections import deque
from pathlib import Path

import numpy as np

from gcr.checkpoint_io import CheckpointDir, read_json, write_json
from gcr.config import TrainConfig
from gcr.errors import GcrError
from gcr.runtime.front import RunFront
from gcr.runtime.loops import ActorLoop, Finished, LearnerLoop, RewardLoop, sim_goal
from gcr.runtime.loops.actor import keep_failed
from gcr.runtime.loops.learner import deterministic_sac
from gcr.runtime.metrics import MetricsLog, append_csv
from gcr.runtime.state import die_with_parent, pid_alive

log = logging.getLogger(__name__)

PLACEMENTS = ("auto", "inprocess", "processes")
#: runtime settings that only the in-process schedule reads (part of an in-process cell's settings hash).
INPROCESS_SETTINGS = ("checkpoint_every_env_steps", "log_every_env_steps", "sync_every_env_steps", "compile_inprocess")
#: metrics.csv columns that measure the machine, not the run (left out of determinism checks).
WALL_COLUMNS = (
    "time_s",
    "actor_steps_per_s",
    "learner_env_steps_per_s",
    "updates_per_s",
    "reward_steps_per_s",
    "predictor_ms_per_frame",
    "reward_ckpt_age_s",
    "phi_latency_ms",
)
#: episodes.csv columns of the same kind.
WALL_EPISODE_COLUMNS = ("time_s",)


def processes_needed(cfg: TrainConfig) -> list[str]:
    """Why ``cfg`` needs the process placement (empty: it can run in-process)."""
    why = []
    if cfg.env.robot:
        why.append(f"env.robot is set ({cfg.env.robot}): the arm is behind a robot server")
    if cfg.runtime.remote_actor:
        why.append("runtime.remote_actor: the actor runs on another host")
    if cfg.runtime.bind_host:
        why.append(f"runtime.bind_host {cfg.runtime.bind_host}: roles are reached from other hosts")
    if cfg.goal.classifier != "sim":
        why.append(f"goal classifier {cfg.goal.classifier!r} runs as its own service")
    if cfg.interventions.device is not None:
        why.append(f"interventions from {cfg.interventions.device!r} come through the actor process")
    return why


def resolve_placement(cfg: TrainConfig) -> str:
    """``runtime.placement``, with ``auto`` made concrete; a forced in-process run that cannot be is refused."""
    p = cfg.runtime.placement
    if p not in PLACEMENTS:
        raise GcrError(f"runtime.placement {p!r} is not one of {', '.join(PLACEMENTS)}")
    why = processes_needed(cfg)
    if p == "auto":
        return "processes" if why else "inprocess"
    if p == "inprocess" and why:
        raise GcrError(
            "this run cannot run in one process: " + "; ".join(why) + ". Use --placement processes (or leave "
            "--placement out: it is chosen for you)"
        )
    return p


class _Worker:
    """One background thread that runs one job at a time; ``join`` returns its result or re-raises."""

    def __init__(self, threads: int, name: str):
        self.threads = threads
        self._job = self._result = self._error = None
        self._go, self._done = threading.Event(), threading.Event()
        self._done.set()
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        import torch

        torch.set_num_threads(self.threads)
        while True:
            self._go.wait()
            self._go.clear()
            job = self._job
            if job is None:
                return
            try:
                self._result, self._error = job(), None
            except BaseException as e:  # noqa: BLE001 - handed to the main thread in join()
                self._result, self._error = None, e
            self._done.set()

    def submit(self, job) -> None:
        self._done.wait()
        self._done.clear()
        self._job = job
        self._go.set()

    def join(self):
        self._done.wait()
        if self._error is not None:
            e, self._error = self._error, None
            raise e
        return self._result

    def close(self) -> None:
        self._done.wait()
        self._job = None
        self._go.set()
        self._thread.join(5)


class CompileCache:
    """torch.compile of ``cfg``'s learner passes in a child process, on a throwaway agent: it fills torch.compile's
    on-disk caches (FX graph, AOTAutograd), so the run's own first compiled update loads the code instead of
    compiling it (~10 s against ~60 s cold on two cores). Not a thread: while torch.compile runs it holds a
    process-wide flag (``torch.compiler.is_compiling()``) that switches torch.optim in every other thread to
    other arithmetic, and a compile beside the reward model's pre-training changed its weights
    (benchmarks/results/compiled_determinism.md). :meth:`join` waits for the child; a child that fails only
    costs the run its own compile."""

    #: The child's command line after the interpreter (the folder with config.json follows).
    CHILD = ("-m", "gcr.runtime.inprocess")

    def __init__(self, cfg: TrainConfig):
        import subprocess
        import tempfile

        self.sweep(Path(tempfile.gettempdir()))
        self.dir = Path(tempfile.mkdtemp(prefix=f"gcr-compile-{os.getpid()}-"))
        cfg.save(self.dir / "config.json")
        self._log = open(self.dir / "compile.log", "wb")  # noqa: SIM115 - closed in close()
        self.proc = subprocess.Popen(
            [sys.executable, *self.CHILD, str(self.dir)],
            stdout=self._log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            preexec_fn=die_with_parent,  # a run killed with -9 takes its compile with it
        )

    @staticmethod
    def sweep(tmp: Path) -> None:
        """Remove the folders of compile children whose run died without closing them (kill -9): each folder's
        name carries its run's pid."""
        import shutil

        for d in tmp.glob("gcr-compile-*-*"):
            pid = d.name.split("-")[2]
            if pid.isdigit() and not pid_alive(int(pid)):
                shutil.rmtree(d, ignore_errors=True)

    def join(self, timeout_s: float = 900.0) -> bool:
        """Wait (at most ``timeout_s``) for the child; True when it compiled."""
        import subprocess

        try:
            rc = self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            log.warning("the compile-ahead child ran past %g s; the first update compiles by itself", timeout_s)
            self.close()
            return False
        if rc != 0:
            tail = (self.dir / "compile.log").read_text(errors="replace").strip().splitlines()[-3:]
            log.warning("the compile-ahead child failed (%s); the first update compiles by itself", " | ".join(tail))
        return rc == 0

    def close(self) -> None:
        import shutil

        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self._log.close()
        shutil.rmtree(self.dir, ignore_errors=True)


def _compiled_graphs() -> int:
    """Graphs torch.compile has made in this process so far (0 where it never ran): one that grows past the
    first compiled update means a compile that ran beside the other roles."""
    dynamo = sys.modules.get("torch._dynamo.utils")
    return int(dynamo.counters["stats"]["unique_graphs"]) if dynamo is not None else 0


def compile_in_background(cfg: TrainConfig) -> CompileCache | None:
    """Start compiling ``cfg``'s learner passes (:class:`CompileCache`); None where the in-process learner runs
    eager. ``gcr quickstart`` hides the compile behind its reward pre-training this way."""
    from gcr.agents.speed import compile_wanted

    return CompileCache(cfg) if compile_wanted(deterministic_sac(cfg).compile) else None


def _compile_child(folder: str) -> None:
    """The child of :class:`CompileCache`: one update of a throwaway agent on a batch of zeros."""
    from gcr.agents import SACAgent
    from gcr.runtime.supervisor import cap_threads

    cap_threads(1)
    cfg = TrainConfig.load(folder)
    agent = SACAgent(cfg.obs_spec(), deterministic_sac(cfg), device="cpu", seed=cfg.seed + 104_729)
    agent.update(agent.dummy_batch())
    if any(f.failed for f in (agent._critic_fn, agent._actor_fn)):
        raise SystemExit("torch.compile failed in the compile-ahead child")


class InProcessRun(RunFront):
    """Create or resume the state of one run folder and drive it to its budget (see the module docstring)."""

    def __init__(self, run_dir: str | os.PathLike, *, progress: bool = True, stream=None):
        super().__init__(run_dir, progress=progress, stream=stream)
        self.checkpoints = CheckpointDir(self.run_dir / "learner", required=("engine.json",))
        self.episode_csv, self.metrics_csv = self.run_dir / "episodes.csv", self.run_dir / "metrics.csv"
        self._signals = 0

    # --- building -------------------------------------------------------------------------------
    def _build(self) -> None:
        from gcr.agents import SACAgent
        from gcr.runtime.supervisor import cap_threads

        cfg = self.cfg
        self.threads = int(cfg.runtime.threads.get("learner", 1))
        cap_threads(int(cfg.runtime.threads.get("actor", 1)))
        latest = self.checkpoints.latest()
        self._say_phase("loading" if latest is None else f"resuming from {latest.name}")
        self.reward: RewardLoop | None = None
        if latest is None:
            self._truncate_csvs(0, 0)  # rows of a start killed before its first checkpoint are redone
            self.learner = LearnerLoop.create(cfg)
            if cfg.uses_reward_model:
                self.reward = RewardLoop.create(cfg, self.run_dir / "reward_learner" / "staging")
        else:
            self.learner = LearnerLoop.load(cfg, latest)
            if cfg.uses_reward_model:
                self.reward = RewardLoop.load(cfg, latest / "reward_learner")
        from gcr.envs import make

        self.env = make(cfg.task, cameras=cfg.env_cameras(), seed=cfg.seed * 1_000_003, **cfg.env_options())
        spec, sac = cfg.obs_spec(), deterministic_sac(cfg)
        self.policy_agent = SACAgent(spec, sac, device="cpu", seed=cfg.seed + 7919)
        self.actor = ActorLoop(
            self.env,
            action_dim=spec.action_dim,
            seed_base=cfg.seed * 1_000_003,
            random_steps=sac.random_steps,
            eval_every=cfg.actor.eval_every,
            reward_camera=cfg.env.reward_camera if cfg.env.reward_camera in cfg.env_cameras() else None,
            goal=sim_goal,
            seed=cfg.seed * 1_000_003 + 17,
        )
        self.recent: deque[dict] = deque(maxlen=30)
        self.sched = {"last_ckpt": 0, "last_row": 0, "row_updates": 0, "ckpt_index": 0}
        if latest is not None:
            import torch

            st = read_json(latest / "engine.json")
            self.actor.load_state_dict(st["actor"])
            self.policy_agent.generator.set_state(torch.tensor(st["policy_generator"], dtype=torch.uint8))
            self.sched = st["schedule"]
            self.recent.extend(st["recent"])
            torch.set_rng_state(torch.tensor(st["torch_rng"], dtype=torch.uint8))
            self._truncate_csvs(int(st["env_steps"]), int(st["actor"]["episode"]))
            self.purge_step = int(st["env_steps"]) + 1  # the row at the checkpoint stays; later ones are redone
            self.train_time_s = float(st["train_time_s"])
        else:
            self.purge_step = None
            self.train_time_s = 0.0
        self._sync_policy()

    def _truncate_csvs(self, env_steps: int, episodes: int) -> None:
        """Rows written after the checkpoint are redone by the resumed run: drop them (and their failed frames)."""
        for path in (self.episode_csv, self.metrics_csv):
            if not path.exists():
                continue
            with open(path, newline="") as f:
                reader = csv.DictReader(f)
                rows, fields = list(reader), reader.fieldnames
            keep = [r for r in rows if int(float(r["env_steps"] or 0)) <= env_steps]
            if len(keep) != len(rows):
                from gcr.checkpoint_io import atomic_path

                with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
                    w = csv.DictWriter(f, fieldnames=fields)
                    w.writeheader()
                    w.writerows(keep)
                log.info("%s: dropped %d rows written after the checkpoint", path.name, len(rows) - len(keep))
        for f in (self.run_dir / "actor" / "failed").glob("[0-9]*.npz"):
            if f.stem.isdigit() and int(f.stem) >= episodes:
                f.unlink()

    def _sync_policy(self) -> None:
        self.policy_agent.load_policy_state_dict(self.learner.agent.policy_state_dict())

    def _policy(self, obs: dict, deterministic: bool) -> np.ndarray:
        return self.policy_agent.act(obs, deterministic=deterministic)

    # --- the schedule ---------------------------------------------------------------------------
    @property
    def warmup(self) -> int:
        """Env steps before the first agent update: SAC's random steps and ``learner.start_after``, as the
        process placement's lock-step counts them."""
        return max(self.learner.sac.random_steps, self.cfg.learner.start_after)

    def _updates_due(self, env_steps: int) -> int:
        lr = self.learner
        if env_steps < self.warmup or not lr.ready():
            return 0
        ratio = self.cfg.actor.max_steps_per_update or 1.0
        return max(0, int((env_steps - self.warmup) / ratio) - lr.updates)

    def _learner_job(self, env_steps: int, predictor) -> dict:
        """The learner thread's work for one window: Φ labels with the predictor of the window's start,
        then the agent updates the env steps allow."""
        out = {"labelled": 0, "updates": 0, "label_s": 0.0}
        if predictor is not None:
            t0 = time.perf_counter()
            out["labelled"] = self.learner.label(predictor, now=float(env_steps + 1))
            out["label_s"] = time.perf_counter() - t0
        for _ in range(self._updates_due(env_steps)):
            if not self.learner.update():
                break
            out["updates"] += 1
        return out

    def _reward_job(self, env_steps: int) -> int:
        """The reward thread's work for one window: the reward steps the env steps allow (it may publish)."""
        n = 0
        for _ in range(self.reward.steps_due(env_steps)):
            if not self.reward.train_step():
                break
            n += 1
        return n

    def _pretrain_job(self) -> None:
        self.reward.pretrain(on_step=self._pretrain_progress)
        self.reward.go_online()

    def _end_pretraining(self) -> None:
        """Wait for the reward model's pre-training, then hand it the episodes that ended meanwhile."""
        self._rw.join()
        self._pretraining = False
        for ep in self._inbox:
            self.reward.add_episode(ep.frames, ep.success, ep.episode)
        self._inbox = []

    def _window(self) -> list[Finished]:
        """Act for one window while the learner and reward threads learn; then store, hand over episodes,
        sync the policy. The threads see the state of the window's start, so timing changes nothing."""
        env_steps, rw = self.learner.env_steps, self.reward
        if self._pretraining and env_steps >= self.warmup:
            self._end_pretraining()  # updates start here: they need Φ from the pre-trained model
        if self._cw is not None and env_steps >= self.warmup:
            self._cw.join()  # the compiled training passes wait in the on-disk cache for the first update
            self._cw.close()
            self._cw = None
        online = rw is not None and not self._pretraining
        predictor = rw.predictor if online else None
        # The first compiled update runs alone: while torch.compile works it sets a process-wide flag
        # (torch.compiler.is_compiling()) under which torch.optim in the other threads computes otherwise.
        alone, graphs = self.learner.agent.compile_pending, _compiled_graphs()
        self._lw.submit(lambda: self._learner_job(env_steps, predictor))
        if alone:
            self._lw.join()
        if online and rw.online:
            self._rw.submit(lambda: self._reward_job(env_steps))
        staged, finished = [], []
        t0 = time.perf_counter()
        for _ in range(max(1, self.cfg.runtime.sync_every_env_steps)):
            t, done = self.actor.step(self._policy)
            staged.append(t)
            if done is not None:
                finished.append(done)
                break
        self._act_s += time.perf_counter() - t0
        t1 = time.perf_counter()
        out = self._lw.join()
        if online and rw.online:
            self._rw.join()
        self._wait_s += time.perf_counter() - t1
        if not alone and _compiled_graphs() != graphs and not self._recompiled:
            self._recompiled = True
            log.warning(
                "torch.compile compiled the learner's passes again at env step %d, beside the other roles: from "
                "here this run may not repeat exactly (benchmarks/results/compiled_determinism.md)",
                env_steps,
            )
        self._label_s += out["label_s"]
        self._labelled += out["labelled"]
        for t in staged:
            self.learner.store(t)
        for ep in finished:
            self._finish_episode(ep)
        self._sync_policy()
        return finished

    def _finish_episode(self, ep: Finished) -> None:
        row = {
            "env_steps": self.learner.env_steps,
            "episode": ep.episode,
            "actor_epoch": "inprocess",
            "return": round(ep.ret, 4),
            "success": int(ep.success),
            "length": ep.length,
            "policy_version": self.learner.updates,
            "random_frac": round(ep.random_steps / max(1, ep.length), 3),
            "eval": int(ep.eval),
            "time_s": round(self.train_time_s + time.monotonic() - self.started_at, 1),
            "intervened_steps": 0,
            "intervened_frac": 0,
            "actor_episode": ep.episode,
            "interrupted": 0,  # a resume redoes the steps since the checkpoint: no episode is cut short
        }
        append_csv(self.episode_csv, row, _episode_fields())
        self.recent.append({k: row[k] for k in ("return", "success", "eval")})
        if self.reward is not None and self._pretraining:
            self._inbox.append(ep)  # the reward thread is busy pre-training: these wait for it
        elif self.reward is not None:
            self.reward.add_episode(ep.frames, ep.success, ep.episode)
        keep = self.cfg.actor.keep_failed_episodes
        if ep.frames is not None and not ep.success and keep > 0:
            self._keep_failed(ep)

    def _keep_failed(self, ep: Finished) -> None:
        name, keep = f"{ep.episode:09d}.npz", self.cfg.actor.keep_failed_episodes  # names sort by episode
        keep_failed(self.run_dir / "actor" / "failed", name, ep.frames, ep.episode, ep.env_steps, keep)

    # --- checkpoints ------------------------------------------------------------------------------
    def checkpoint(self) -> Path:
        import torch

        t0 = time.monotonic()
        self.sched["ckpt_index"] += 1
        self.sched["last_ckpt"] = self.learner.env_steps

        def fill(folder: Path) -> None:
            self.learner.save(folder)
            if self.reward is not None:
                self.reward.save(folder / "reward_learner")
            write_json(
                folder / "engine.json",
                {
                    "env_steps": self.learner.env_steps,
                    "updates": self.learner.updates,
                    "actor": self.actor.state_dict(),
                    "policy_generator": self.policy_agent.generator.get_state().tolist(),
                    "torch_rng": torch.get_rng_state().tolist(),
                    "schedule": self.sched,
                    "recent": list(self.recent),
                    "train_time_s": self.train_time_s + time.monotonic() - self.started_at,
                    "time": time.time(),
                },
            )
            write_json(folder / "state.json", {"env_steps": self.learner.env_steps, "updates": self.learner.updates})

        final = self.checkpoints.write(self.sched["ckpt_index"], fill)
        log.info("checkpoint %s at %d env steps (%.1f s)", final.name, self.learner.env_steps, time.monotonic() - t0)
        return final

    # --- metrics ------------------------------------------------------------------------------------
    def role_scalars(self) -> dict[str, dict]:
        """Each role's own scalars (its loop's ``stats()``, rates over the last row) and ``run``'s."""
        lr, now = self.learner, time.monotonic()
        dt = max(1e-9, now - self._row_t)
        d_env = lr.env_steps - self.sched["last_row"]
        d_upd = lr.updates - self.sched["row_updates"]
        rec = [r for r in self.recent if not r["eval"]]
        ev = [r for r in self.recent if r["eval"]]
        learner = lr.stats() | {
            "episodes": self.actor.episode,
            "recent_return": float(np.mean([r["return"] for r in rec])) if rec else None,
            "recent_success": float(np.mean([r["success"] for r in rec])) if rec else None,
            "recent_eval_success": float(np.mean([r["success"] for r in ev])) if ev else None,
            "env_steps_per_s": d_env / dt,
            "updates_per_s": d_upd / dt,
            "rx_duplicates": 0,  # nothing crosses a socket in one process
            "rx_lost_by_sender": 0,
        }
        by_role = {
            "actor": self.actor.stats() | {"steps_per_s": d_env / dt},
            "learner": learner,
            "run": {
                "time_s": round(self.elapsed_s(), 1),
                "steps_per_update": d_env / d_upd if d_upd else None,
                "restarts": 0,
                "roles_alive": len(self.cfg.roles),
            },
        }
        # While it pre-trains, the reward thread changes the reward loop at its own pace: a row then reads
        # nothing of it (its step would depend on the machine's speed, and its losses change as they are read).
        if self.reward is not None and not self._pretraining:
            rs = self.reward.stats()
            by_role["reward_learner"] = rs | {"steps_per_s": (rs["step"] - self._row_reward_step) / dt}
            by_role["reward_predictor"] = {
                "version": rs["version"],
                "ms_per_frame": 1000 * self._label_s / self._labelled if self._labelled else None,
            }
        return by_role

    def write_row(self) -> dict:
        row = self.metrics.write(self.role_scalars())
        self.sched.update(last_row=self.learner.env_steps, row_updates=self.learner.updates)
        self._row_t = time.monotonic()
        if self.reward is not None and not self._pretraining:
            self._row_reward_step = self.reward.model.step
        return row

    def _say(self, text: str) -> None:
        if self.progress:
            super()._say(text)

    def _say_phase(self, what: str) -> None:
        self._say(f"gcr train: {self.run_dir.name}: {what} (in-process)")

    # --- the run ------------------------------------------------------------------------------------
    def budget_spent(self) -> str | None:
        return self.budget_reason(self.learner.env_steps)

    def _on_signal(self, signum, frame) -> None:
        if signum == signal.SIGINT:
            self._signals += 1
            if self._signals > 1:
                raise KeyboardInterrupt  # Ctrl-C twice: stop now, the last checkpoint stands
        if self.stop_reason is not None:
            return  # SIGTERM after Ctrl-C (a runner passing the stop on): the same request
        name = signal.Signals(signum).name
        self.stop_reason = "interrupted (Ctrl-C)" if signum == signal.SIGINT else f"stopped by signal {name}"
        again = " (Ctrl-C again: stop now)" if signum == signal.SIGINT else ""
        self._say(f"\ngcr train: {name}: finishing the episode in flight, then a checkpoint{again}")

    def run(self, *, max_wall_s: float | None = None) -> str:
        """Build or resume, run to the budget (or a signal), checkpoint, report; returns why it stopped."""
        self.started_at = self._row_t = time.monotonic()
        pid = int(self.state.get("pid") or 0)
        if self.state.get("status") == "running" and pid != os.getpid() and pid_alive(pid):
            raise GcrError(f"{self.run_dir} is being trained by process {pid}; stop it first")
        self._count_unclean_stop()
        main = threading.current_thread() is threading.main_thread()
        old = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)} if main else {}
        self._act_s = self._wait_s = self._label_s = 0.0
        self._labelled = 0
        try:
            self._build()
            self._row_reward_step = self.reward.model.step if self.reward is not None else 0
            self.metrics = MetricsLog(
                self.run_dir, self.cfg, say=self._say if self.progress else None, purge_step=self.purge_step
            )
            self._save_state(status="running", placement="inprocess", segments=int(self.state["segments"]) + 1)
            return self._drive(max_wall_s)
        except BaseException as e:
            self._save_state(status="failed", stop_reason=f"{type(e).__name__}: {e}", pid=None)
            raise
        finally:
            for s, h in old.items():
                signal.signal(s, h)

    def _drive(self, max_wall_s: float | None) -> str:
        cfg, rw = self.cfg, self.reward
        self._lw = _Worker(self.threads, "gcr-learner")
        self._rw = _Worker(self.threads, "gcr-reward-learner") if rw is not None else None
        self._pretraining, self._inbox, self._recompiled = False, [], False
        if rw is not None and rw.online_from is None:  # pre-training overlaps the actor's first random steps
            if not cfg.reward_model.init:
                self._say_phase(f"pre-training the reward model ({cfg.reward_model.pretrain_steps} steps) while acting")
            self._rw.submit(self._pretrain_job)
            self._pretraining = True
        self._cw = self._compile_ahead()
        self._say_phase(f"training ({', '.join(cfg.roles)} as step loops)")
        every_ckpt = max(1, cfg.runtime.checkpoint_every_env_steps)
        every_row = max(1, cfg.runtime.log_every_env_steps)
        last_line = 0.0
        why = None
        try:
            while True:
                if self.actor.between_episodes:
                    why = self.budget_spent() or self.stop_reason
                    if why is None and max_wall_s is not None and time.monotonic() - self.started_at > max_wall_s:
                        why = f"stopped after {max_wall_s:g} s (max_wall_s)"
                    if why:
                        break
                self._window()
                steps = self.learner.env_steps
                if steps - self.sched["last_row"] >= every_row:
                    row = self.write_row()
                    self._save_state(elapsed_s_live=round(self.elapsed_s(), 1))
                    if self.progress and time.monotonic() - last_line > 1.0:
                        self._say(self.progress_line(row))
                        last_line = time.monotonic()
                # the first checkpoint at the first episode end with the reward model online, then periodic
                due = steps - self.sched["last_ckpt"] >= every_ckpt or self.sched["ckpt_index"] == 0
                if due and self.actor.between_episodes and not self._pretraining:
                    self.checkpoint()
            if self._pretraining and "budget" in why:
                self._end_pretraining()  # a budget inside the warm-up: the run still ends with its reward model
        except KeyboardInterrupt:
            why = "interrupted twice: stopped without a final checkpoint (the last one stands)"
        finally:
            for w in (self._lw, self._rw, self._cw):
                if w is not None:
                    with contextlib.suppress(BaseException):  # a worker's own error was raised already
                        w.close()
        clean = self.actor.between_episodes and "twice" not in why and not self._pretraining
        if clean:
            if self.learner.env_steps != self.sched["last_row"]:
                self.write_row()
            self.checkpoint()
        self._finish(why)
        return why

    def _compile_ahead(self) -> CompileCache | None:
        """Compile the agent's training passes in a child process while the warm-up's random steps are taken (a
        cold compile cache took ~60 s on two cores); None when the learner runs eager, is compiled already, or
        the warm-up is over."""
        if self.learner.env_steps >= self.warmup or not self.learner.agent.compile_pending:
            return None
        return CompileCache(self.cfg)

    def _pretrain_progress(self, step: int) -> None:
        if self.progress and step % 50 == 0:
            self._say(f"gcr train: reward pre-training step {step}/{self.cfg.reward_model.pretrain_steps}")
        if self.stop_reason:
            raise KeyboardInterrupt

    def _finish(self, why: str) -> None:
        self.metrics.close()
        self.env.close()
        status = "finished" if "budget" in why else "stopped"
        self._save_state(
            status=status, stop_reason=why, elapsed_s=round(self.elapsed_s(), 1), pid=None, placement="inprocess"
        )
        busy = self._act_s + self._wait_s
        waited = f" (actor waited for the learner {100 * self._wait_s / busy:.0f}% of the time)" if busy else ""
        self._closing(why, self.learner.env_steps, waited)


def _episode_fields() -> tuple[str, ...]:
    from gcr.runtime.roles.learner import EPISODE_FIELDS

    return EPISODE_FIELDS


if __name__ == "__main__":  # CompileCache's child
    _compile_child(sys.argv[1])
