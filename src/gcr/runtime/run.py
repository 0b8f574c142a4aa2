"""The one-machine orchestrator of ``gcr train``: run folder, roles, heartbeats, metrics, progress.

:class:`TrainingRun` creates (or resumes) a run folder, starts the roles of the run as
supervised subprocesses (one torch thread each, background roles niced), listens to their
heartbeats, and every ``runtime.log_every_s`` writes a metrics row (``metrics.csv``, TensorBoard
events under ``events/`` and, with ``runtime.wandb``, Weights & Biases: gcr.loggers) and a
progress line. A role that exits unexpectedly
or stops beating is reported with its log file; it is restarted (``runtime.auto_restart``
times) and picks up its state from the run folder, or you restart it yourself with ``gcr
serve ROLE --run RUN --rejoin`` (also on another host). The run ends when the budget is spent
(env steps stored by the learner, or wall minutes summed over resumes), on Ctrl-C or SIGTERM:
the actor stops first and flushes, then the learner and the reward learner checkpoint. Then
``report/`` gets PNG learning curves and ``summary.md``.

Run folder::

    config.json         the TrainConfig every role reads
    run_state.json      orchestrator state: elapsed time, restarts, role pids, status
    metrics.csv         one row per log interval (gcr.runtime.metrics.METRICS)
    episodes.csv        one row per episode, written by the learner (exactly once per episode)
    events/             TensorBoard scalars (tensorboard --logdir RUN/events)
    wandb.json, wandb/  with runtime.wandb: the W&B run id (resumes continue it) and W&B's own files
    logs/<role>.log     each role's output
    actor/              transitions_log/, negatives_log/: what the actor sent, until a checkpoint holds it
    learner/            checkpoint (agent, replay buffer, Φ labels, counters, how far it pulled)
    reward_learner/     reward checkpoint, optimizer, negative buffer
    report/             curves.png, summary.md (gcr report RUN)
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import time
from pathlib import Path

from gcr.checkpoint_io import read_json
from gcr.config import TrainConfig
from gcr.errors import GcrError
from gcr.loggers import import_wandb
from gcr.messaging.heartbeat import HeartbeatMonitor, PeerEvent
from gcr.messaging.transport import Transport
from gcr.runtime.front import RunFront, fmt_num
from gcr.runtime.metrics import MetricsLog, metrics_row
from gcr.runtime.roles.common import ROLE_TARGETS, addresses_for
from gcr.runtime.state import pid_alive
from gcr.runtime.supervisor import RoleExit, RoleSpec, Supervisor

log = logging.getLogger(__name__)


def _port_free(host: str, port: int) -> bool:
    try:
        with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((host, port))
        return True
    except OSError:
        return False


#: ``LO-HI``: draw every run's ports from this range only (never the preferred 5555), so that
#: several launchers on one host (the test suite's workers) cannot pick the same ports at once.
PORT_RANGE_ENV = "GCR_PORT_RANGE"


def pick_base_port(host: str = "127.0.0.1", preferred: int = 5555, n: int = 8) -> int:
    """A base port whose ``n`` consecutive ports are free on ``host`` (the preferred one if it is).

    The random fallbacks stay below Linux's ephemeral range (32768+), where the OS hands out the
    ports of ``:0`` binds: a port checked free there could be taken before the roles bind it."""
    import random

    rng = random.Random(os.getpid() ^ time.time_ns())
    lo, hi, first = 20000, 32760, [preferred]
    if os.environ.get(PORT_RANGE_ENV):
        try:
            lo, hi = (int(x) for x in os.environ[PORT_RANGE_ENV].split("-"))
        except ValueError:
            raise GcrError(f"${PORT_RANGE_ENV}={os.environ[PORT_RANGE_ENV]!r} is not LO-HI, e.g. 10000-15000") from None
        first = []
    candidates = first + [rng.randrange(lo, hi - n) for _ in range(50)]
    for base in candidates:
        if all(_port_free(host, base + i) for i in range(n)):
            return base
    raise GcrError(f"no {n} consecutive free ports found on {host}; pass --base-port")


def create_run(run_dir: str | os.PathLike, cfg: TrainConfig, *, overwrite: bool = False) -> Path:
    """Validate ``cfg`` and write a new run folder's config.json; returns the folder."""
    run_dir = Path(run_dir)
    if (run_dir / "config.json").exists() and not overwrite:
        raise GcrError(
            f"{run_dir} already holds a run; continue it with `gcr train --resume {run_dir}` or choose "
            "another --run folder"
        )
    cfg.validate()
    from gcr.runtime.inprocess import resolve_placement

    resolve_placement(cfg)  # a forced in-process run that needs processes is refused now
    if not cfg.dims and cfg.env.robot:  # the arm's own sizes; fails now if no robot server answers
        from gcr.robots import robot_dims

        cfg.dims = robot_dims(cfg.env.robot, cfg.task, keys_dir=cfg.runtime.keys_dir)
    if not cfg.dims:
        from gcr.config import task_dims

        cfg.dims = task_dims(cfg.task)
    for attr in ("demos",):
        if getattr(cfg, attr):
            setattr(cfg, attr, str(Path(getattr(cfg, attr)).resolve()))
    cfg.videos = tuple(str(Path(v).resolve()) for v in cfg.videos)
    if cfg.reward_model.init:
        cfg.reward_model.init = str(Path(cfg.reward_model.init).resolve())
    if cfg.runtime.keys_dir:
        cfg.runtime.keys_dir = str(Path(cfg.runtime.keys_dir).resolve())
    if cfg.runtime.wandb:  # fail before the run folder exists, not when its roles are about to start
        import_wandb()
        if cfg.runtime.wandb_dir:
            cfg.runtime.wandb_dir = str(Path(cfg.runtime.wandb_dir).resolve())
    if cfg.runtime.base_port is None:
        cfg.runtime.base_port = pick_base_port(cfg.runtime.bind_host or cfg.runtime.host)
    run_dir.mkdir(parents=True, exist_ok=True)
    cfg.save(run_dir / "config.json")
    return run_dir


class TrainingRun(RunFront):
    """Start, watch and stop the roles of one run folder (see the module docstring)."""

    def __init__(self, run_dir: str | os.PathLike, *, progress: bool = True, stream=None):
        super().__init__(run_dir, progress=progress, stream=stream)
        self._count_unclean_stop()
        self.addresses = addresses_for(self.cfg)
        self.monitor: HeartbeatMonitor | None = None
        self.supervisor: Supervisor | None = None
        #: metrics.csv and its sinks (TensorBoard, W&B), open between start() and stop().
        self.metrics: MetricsLog | None = None
        self.transport: Transport | None = None
        self.events: list[str] = []
        self.exits: list[RoleExit] = []
        self._last_row = 0.0
        self._last_line = 0.0
        self._restarts: dict[str, int] = dict(self.state.get("restarts", {}))
        self._dead: set[str] = set()
        self._gave_up: str | None = None
        #: Roles that died past their restarts, and when the run stops unless they rejoin by then.
        self._awaiting: dict[str, float] = {}
        self._budget_at: float | None = None

    # --- lifecycle ------------------------------------------------------------------------------
    @property
    def local_roles(self) -> tuple[str, ...]:
        roles = self.cfg.roles
        return tuple(r for r in roles if not (r == "actor" and self.cfg.runtime.remote_actor))

    def _wait_for_old_roles(self, timeout: float = 20.0) -> None:
        pids = [int(p) for p in self.state.get("pids", {}).values() if p]
        deadline = time.monotonic() + timeout
        alive = pids
        while alive and time.monotonic() < deadline:
            alive = [p for p in alive if pid_alive(p)]
            if alive:
                time.sleep(0.2)
        if alive:
            raise GcrError(
                f"role processes {alive} of an earlier start of {self.run_dir} still run; stop them "
                f"(kill {' '.join(map(str, alive))}) and resume again"
            )

    def start(self) -> None:
        if "goal_classifier" in self.local_roles:
            from gcr.goals.base import check_classifier

            check_classifier(self.cfg.goal.classifier)
        self._wait_for_old_roles()
        self.open_loggers()
        rt = self.cfg.runtime
        host = rt.bind_host or rt.host
        if not all(_port_free(host, self.cfg.runtime.base_port + i) for i in range(8)):
            if rt.remote_actor:
                raise GcrError(
                    f"ports {rt.base_port}..{rt.base_port + 7} on {host} are busy; free them (the remote "
                    "actor connects there)"
                )
            self.cfg.runtime.base_port = pick_base_port(host)
            self.cfg.save(self.run_dir / "config.json")
            self.addresses = addresses_for(self.cfg)
            log.info("ports were busy; this start uses %d..%d", rt.base_port, rt.base_port + 7)
        keys = self.addresses.keys_dir
        self.transport = Transport(Path(keys) if keys else None)
        self.monitor = HeartbeatMonitor(
            self.addresses.bind_address("heartbeats"),
            missed=rt.missed_beats,
            transport=self.transport,
            on_event=self._on_peer_event,
        )
        specs = []
        for role in self.local_roles:
            specs.append(
                RoleSpec(
                    role,
                    ROLE_TARGETS[role],
                    {"run_dir": str(self.run_dir), "addresses": self.addresses.to_dict()},
                    threads=int(rt.threads.get(role, 1)),
                )
            )
        self.supervisor = Supervisor(specs, log_dir=self.run_dir / "logs", grace_s=20.0, on_exit=self._on_exit)
        self.state["segments"] = int(self.state.get("segments", 0)) + 1
        self.state["status"] = "running"
        self.started_at = time.monotonic()
        self.supervisor.start()
        self.state["pids"] = {r: self.supervisor.pid(r) for r in self.local_roles}
        self._save_state()
        what = ", ".join(self.local_roles)
        self._say(
            f"gcr train: {self.run_dir.name}: started {what}"
            + (" (waiting for the remote actor)" if rt.remote_actor else "")
            + f"; logs in {self.run_dir / 'logs'}"
        )

    def _on_peer_event(self, ev: PeerEvent) -> None:
        if self.stop_reason is not None:
            return  # roles stopping on request go silent; that is no news
        if ev.event == "dead":
            self._dead.add(ev.name)
            self.events.append(f"{time.strftime('%H:%M:%S')} role {ev.name} stopped beating (pid {ev.peer.pid})")
        elif ev.event in ("rejoined", "restarted"):
            self._dead.discard(ev.name)
            self._awaiting.pop(ev.name, None)
            self.events.append(f"{time.strftime('%H:%M:%S')} role {ev.name} {ev.event} (pid {ev.peer.pid})")
        elif ev.event == "joined":
            self._dead.discard(ev.name)

    def _on_exit(self, ex: RoleExit) -> None:
        self.exits.append(ex)
        self._say(f"gcr train: {time.strftime('%H:%M:%S')} {ex.describe()}")  # poll() calls this on tick()'s thread
        n = self._restarts.get(ex.name, 0)
        log_file = self.run_dir / "logs" / (ex.name + ".log")
        if self.stop_reason is None and not ex.restartable:
            self._gave_up = (
                f"{ex.name} stopped on an error that restarting it cannot fix (see {log_file}); the run stops"
            )
            self._say(f"gcr train: {self._gave_up}")
        elif self.stop_reason is None and n < self.cfg.runtime.auto_restart:
            self._restarts[ex.name] = n + 1
            pid = self.supervisor.rejoin(ex.name)
            self.state.setdefault("pids", {})[ex.name] = pid
            self._say(
                f"gcr train: restarted {ex.name} (pid {pid}, restart {n + 1} of {self.cfg.runtime.auto_restart}); "
                "it resumes from its state in the run folder"
            )
        elif self.stop_reason is None and self.cfg.runtime.stop_on_failed_role:
            self._gave_up = f"{ex.name} died {n + 1} times (see {log_file}); the run stops (stop_on_failed_role)"
            self._say(f"gcr train: {self._gave_up}")
        elif self.stop_reason is None:
            wait = self.cfg.runtime.rejoin_wait_s
            self._awaiting[ex.name] = time.monotonic() + wait
            self._say(
                f"gcr train: {ex.name} died {n + 1} times; not restarting it. Fix the cause (see {log_file}) and "
                f"run `gcr serve {ex.name} --run {self.run_dir} --rejoin` within {wait:g} s (runtime.rejoin_wait_s), "
                "or the run stops then"
            )
        self.state["restarts"] = self._restarts
        self._save_state()

    def rejoin(self, role: str) -> int:
        """Restart ``role`` now (it loads its state from the run folder)."""
        pid = self.supervisor.rejoin(role)
        self.state.setdefault("pids", {})[role] = pid
        self._restarts[role] = self._restarts.get(role, 0) + 1
        self.state["restarts"] = self._restarts
        self._save_state()
        return pid

    # --- watching ---------------------------------------------------------------------------------
    def statuses(self) -> dict[str, dict]:
        peers = self.monitor.peers() if self.monitor else {}
        return {name: (p.status or {}) for name, p in peers.items()}

    def env_steps(self) -> int:
        return int(self.statuses().get("learner", {}).get("env_steps") or 0)

    #: Past the env-step budget, how long the run waits for the actor to finish its episode (it stops at
    #: the first episode end at or past the budget): then every stored step belongs to an episodes.csv row.
    EPISODE_GRACE_S = 60.0

    def budget_spent(self) -> str | None:
        steps, cap = self.env_steps(), self.cfg.budget.env_steps
        why = self.budget_reason(steps)
        if cap is not None and steps >= cap:
            actor = self.statuses().get("actor", {})
            alive = self.monitor is not None and self.monitor.is_alive("actor")
            if alive and actor.get("phase") != "budget reached":
                if self._budget_at is None:
                    self._budget_at = time.monotonic()
                if time.monotonic() - self._budget_at < self.EPISODE_GRACE_S:
                    return None  # the episode in flight ends first (an actor rejoined by hand, too)
        return why

    def role_scalars(self) -> dict[str, dict]:
        """Each role's own scalars (its heartbeat status) and ``run``'s: what :class:`MetricsLog` logs."""
        by_role = dict(self.statuses())
        lr, ac = by_role.get("learner", {}), by_role.get("actor", {})
        ups, eps = lr.get("updates_per_s"), ac.get("steps_per_s")
        by_role["run"] = {
            "time_s": round(self.elapsed_s(), 1),
            "steps_per_update": (eps / ups) if ups and eps else None,
            "restarts": sum(self._restarts.values()),
            "roles_alive": sum(1 for r in self.cfg.roles if self.monitor and self.monitor.is_alive(r)),
        }
        return by_role

    def metrics_row(self) -> dict:
        return metrics_row(self.role_scalars())

    def write_row(self) -> dict:
        if self.metrics is None:
            self.open_loggers()
        return self.metrics.write(self.role_scalars())

    def open_loggers(self) -> None:
        """metrics.csv's sinks: TensorBoard always; W&B when ``runtime.wandb`` (before the roles start: a missing
        package stops here)."""
        self.metrics = MetricsLog(self.run_dir, self.cfg, say=self._say if self.progress else None)

    def close_loggers(self) -> None:
        if self.metrics is not None:
            self.metrics.close()
        self.metrics = None

    def _progress_extra(self, row: dict) -> list[str]:
        parts = []
        if self.cfg.interventions.device is not None:  # the operator sees their share, and a pause
            a = self.statuses().get("actor", {})
            parts.append(
                f"operator {fmt_num(a.get('intervention_steps') or 0)} steps"
                + (" PAUSED (stop)" if a.get("paused") else "")
            )
        parts.append(f"roles {row['roles_alive']}/{len(self.cfg.roles)}")
        if row.get("actor_dropped"):
            parts.append(f"DROPPED {row['actor_dropped']}")
        return parts

    def tick(self) -> None:
        """One watch step: exits, events, metrics row and progress line when due."""
        self.supervisor.poll()
        now = time.monotonic()
        tty = self._tty
        if now - self._last_row >= self.cfg.runtime.log_every_s:
            row = self.write_row()
            self._last_row = now
            if self.progress and not tty:
                self._say(self.progress_line(row))
            self.state["elapsed_s_live"] = round(self.elapsed_s(), 1)
            self._save_state()
        if tty and now - self._last_line >= 1.0:
            self.stream.write("\r\033[K" + self.progress_line(self.metrics_row()))
            self.stream.flush()
            self._last_line = now
        while self.events:
            ev = self.events.pop(0)
            self._say(f"gcr train: {ev}" if not ev.startswith("gcr") else ev)

    def run(self, *, max_wall_s: float | None = None) -> str:
        """Start, watch until the budget is spent (or Ctrl-C / SIGTERM), stop, report; returns why it stopped."""
        with self.warnings_clear_the_bar():
            return self._run(max_wall_s)

    def _run(self, max_wall_s: float | None) -> str:
        stop = {"why": None}

        def on_term(signum, frame):
            stop["why"] = f"stopped by signal {signal.Signals(signum).name}"

        old = signal.signal(signal.SIGTERM, on_term) if _main_thread() else None
        if self.supervisor is None:
            self.start()
        t0 = time.monotonic()
        try:
            while stop["why"] is None:
                self.tick()
                why = self.budget_spent() or self._gave_up or self._rejoin_overdue()
                if why:
                    stop["why"] = why
                elif max_wall_s is not None and time.monotonic() - t0 > max_wall_s:
                    stop["why"] = f"stopped after {max_wall_s:g} s (max_wall_s)"
                else:
                    time.sleep(0.25)
        except KeyboardInterrupt:
            stop["why"] = "interrupted (Ctrl-C)"
        try:
            self.stop(stop["why"])  # still under the handler: a second SIGTERM must not cut the checkpoints short
        finally:
            if old is not None:
                signal.signal(signal.SIGTERM, old)
        return stop["why"]

    def _rejoin_overdue(self) -> str | None:
        now = time.monotonic()
        late = [name for name, deadline in self._awaiting.items() if now >= deadline]
        if not late:
            return None
        return (
            f"{', '.join(late)} did not rejoin within {self.cfg.runtime.rejoin_wait_s:g} s "
            "(runtime.rejoin_wait_s); the run stops"
        )

    def stop(self, why: str | None = "stopped") -> None:
        """Actor first (it waits, briefly, for the learners to pull its log), then the learners checkpoint; then
        the report."""
        self.stop_reason = why or "stopped"
        beats = logging.getLogger("gcr.messaging.heartbeat")
        beats_level = beats.level
        beats.setLevel(logging.ERROR)  # roles going silent now is expected
        if self.supervisor is not None:
            if "actor" in self.local_roles:
                self.supervisor.stop("actor", grace_s=25.0)
            self.supervisor.stop("learner", grace_s=90.0)
            rest = [r for r in self.local_roles if r not in ("actor", "learner")]
            if rest:
                self.supervisor.stop(*rest, grace_s=60.0)
            self.supervisor.poll()
        if self.monitor is not None:
            try:
                self.write_row()
            except Exception:  # noqa: BLE001 - the row is a nicety; the report reads the CSVs
                log.debug("final metrics row failed", exc_info=True)
        self.state["elapsed_s"] = round(self.elapsed_s(), 1)
        self.started_at = 0.0
        self.state["status"] = "finished" if why and "budget" in why else "stopped"
        self.state["stop_reason"] = self.stop_reason
        self.state["pids"], self.state["pid"] = {}, None
        self._save_state()
        if self.monitor is not None:
            self.monitor.close()
        beats.setLevel(beats_level)  # a later run in this process reports its roles' silence again
        self.close_loggers()
        if self.transport is not None:
            self.transport.close(timeout=2.0)
        self.monitor = self.transport = None
        self._closing(self.stop_reason, self.env_steps_from_files())

    def env_steps_from_files(self) -> int:
        from gcr.checkpoint_io import CheckpointDir

        latest = CheckpointDir(self.run_dir / "learner").latest()
        return int(read_json(latest / "state.json", {}).get("env_steps", 0)) if latest is not None else 0


def _main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()
