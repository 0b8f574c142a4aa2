"""Where a run's metrics go besides ``metrics.csv``: TensorBoard events and, on request, Weights & Biases.

Every sink receives the same thing per metrics row: ``{tag: number}`` at the learner's env-step
count, each role's scalars under its own name (``role/key``, e.g. ``learner/agent_critic_loss``,
``reward_learner/loss_vip_td``: :func:`role_scalars`, gathered by
:class:`gcr.runtime.metrics.MetricsLog`), so curves line up with ``metrics.csv`` whichever viewer
draws them and whichever placement ran the roles. A sink that fails logs one warning and
goes quiet: a dashboard must never stop a run that is collecting robot data.

* :class:`TensorBoardSink`: tensorboardX's ``SummaryWriter`` writing ``RUN/events/``, one
  events file per start of the run (``tensorboard --logdir RUN/events``).
* :class:`WandbSink` (``gcr train --wandb``, ``runtime.wandb``): the config once, the scalars
  with ``learner/env_steps`` as the x axis, and episode videos as media. ``wandb`` is an optional
  extra (``pip install 'gcr[wandb]'``), imported only when asked for. Without
  ``WANDB_API_KEY`` it runs offline (never waits on the network; upload later with ``wandb
  sync RUN/wandb/offline-run-*``). The W&B run id is kept in ``RUN/wandb.json``, so ``gcr
  train --resume`` and ``gcr eval`` continue the same W&B run.
"""

from __future__ import annotations

import itertools
import logging
import math
import os
import secrets
import string
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from gcr.checkpoint_io import read_json, write_json
from gcr.errors import GcrError

__all__ = [
    "STEP_TAG",
    "WANDB_MODES",
    "TensorBoardSink",
    "WandbSink",
    "finite_scalars",
    "import_wandb",
    "log_eval_to_wandb",
    "role_scalars",
    "wandb_mode",
]

log = logging.getLogger(__name__)

#: The scalar every W&B chart is drawn against (the learner's stored env steps).
STEP_TAG = "learner/env_steps"
WANDB_MODES = ("online", "offline", "disabled")
#: Run-folder file holding the W&B run id (and which kept failed episodes were already logged).
WANDB_STATE = "wandb.json"
_WRITERS = itertools.count()


def finite_scalars(scalars: Mapping[str, Any]) -> dict[str, float]:
    """The real, finite numbers of ``scalars`` (None, NaN, bools and strings are dropped)."""
    return {
        k: float(v)
        for k, v in scalars.items()
        if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    }


def role_scalars(by_role: Mapping[str, Mapping[str, Any]]) -> dict[str, float]:
    """``{role: {key: value}}`` as one ``{"role/key": number}`` dict: every role's finite numbers under its name."""
    return {f"{role}/{k}": v for role, scalars in by_role.items() for k, v in finite_scalars(scalars).items()}


class TensorBoardSink:
    """Scalars into ``logdir`` through tensorboardX (a new events file per sink)."""

    def __init__(self, logdir: str | os.PathLike, purge_step: int | None = None):
        """``purge_step``: a resumed run redoes the steps from there on; TensorBoard then hides what earlier
        events files logged at those steps (tensorboardX's ``purge_step``), so no curve shows them twice."""
        from tensorboardX import SummaryWriter

        self.logdir = Path(logdir)
        self.logdir.mkdir(parents=True, exist_ok=True)
        # tensorboardX names files by second and host and truncates an existing one: pid and a counter keep
        # two starts within one second (two processes, or one resuming) in files of their own.
        self.writer = SummaryWriter(
            str(self.logdir), purge_step=purge_step, flush_secs=30, filename_suffix=f".{os.getpid()}.{next(_WRITERS)}"
        )
        self._failed = False

    def log_scalars(self, step: int, scalars: Mapping[str, Any], wall_time: float | None = None) -> None:
        if self._failed:
            return
        try:
            for tag, value in finite_scalars(scalars).items():
                self.writer.add_scalar(tag, value, int(step), walltime=wall_time)
            self.writer.flush()  # a killed run keeps all but (at most) the last row
        except Exception as e:  # noqa: BLE001 - see the module docstring
            self._failed = True
            log.warning("TensorBoard events stopped (%s); metrics.csv still has every row", e)

    def close(self) -> None:
        self.writer.close()


# --- Weights & Biases ---------------------------------------------------------------------------


def import_wandb():
    """The ``wandb`` module, or a GcrError that says how to install it."""
    try:
        import wandb
    except ImportError:
        raise GcrError(
            "Weights & Biases logging (--wandb, runtime.wandb) needs the wandb package: pip install wandb "
            "(or pip install 'gcr[wandb]'); or run without --wandb"
        ) from None
    return wandb


def wandb_mode(mode: str | None) -> str:
    """``mode``, or by default online when ``WANDB_API_KEY`` is set and offline otherwise (never blocks)."""
    if mode is None:
        mode = os.environ.get("WANDB_MODE") or ("online" if os.environ.get("WANDB_API_KEY") else "offline")
    if mode not in WANDB_MODES:
        raise GcrError(f"W&B mode {mode!r} is not one of {', '.join(WANDB_MODES)} (runtime.wandb_mode, --wandb-mode)")
    return mode


def _new_run_id() -> str:
    alphabet = string.ascii_lowercase + string.digits
    return "".join(secrets.choice(alphabet) for _ in range(8))


class WandbSink:
    """One W&B run per run folder: created on the first start, resumed by every later one.

    ``cfg`` is the run's :class:`~gcr.config.TrainConfig` (``runtime.wandb_*``
    fields). The config is sent when the W&B run is created; on a resume it is already there.
    """

    def __init__(self, run_dir: str | os.PathLike, cfg, *, job_type: str = "train"):
        self._wandb = import_wandb()
        self.run_dir = Path(run_dir)
        self.cfg = cfg
        rt = cfg.runtime
        self.state_path = self.run_dir / WANDB_STATE
        self.state: dict = read_json(self.state_path, {})
        new = "id" not in self.state
        run_id = self.state.get("id") or _new_run_id()
        self.mode = wandb_mode(rt.wandb_mode)
        wdir = Path(rt.wandb_dir) if rt.wandb_dir else self.run_dir
        wdir.mkdir(parents=True, exist_ok=True)
        # console="off": the orchestrator's progress line and the roles' logs stay as they are.
        try:
            self.run = self._wandb.init(
                project=rt.wandb_project,
                name=rt.wandb_name or self.run_dir.name,
                id=run_id,
                resume="allow",
                mode=self.mode,
                dir=str(wdir),
                job_type=job_type,
                config=cfg.to_dict() if new else None,
                settings={"console": "off"},
            )
        except Exception as e:  # noqa: BLE001 - wandb raises many kinds (network, auth, settings)
            raise GcrError(
                f"W&B could not start run {run_id} in {self.mode} mode ({type(e).__name__}: {e}); check "
                "WANDB_API_KEY and the network, or use --wandb-mode offline (runtime.wandb_mode)"
            ) from None
        self.run.define_metric(STEP_TAG)
        self.run.define_metric("*", step_metric=STEP_TAG)
        self.state.update(id=run_id, project=rt.wandb_project, mode=self.mode)
        self.state.setdefault("logged_episodes", [])
        write_json(self.state_path, self.state)
        self._failed = False
        self._tmp = tempfile.TemporaryDirectory(prefix="gcr-wandb-")

    def describe(self) -> str:
        """Where this W&B run lives, for the start-up line."""
        if self.mode == "online":
            return f"W&B run {getattr(self.run, 'url', None) or self.state['id']}"
        if self.mode == "disabled":
            return "W&B disabled (runtime.wandb_mode)"
        files = getattr(self.run, "dir", None)
        folder = Path(files).parent if files else Path(self.cfg.runtime.wandb_dir or self.run_dir) / "wandb"
        return f"W&B offline run {self.state['id']} in {folder}; upload it with `wandb sync {folder}`"

    def _log(self, data: dict) -> None:
        if self._failed:
            return
        try:
            self.run.log(data)
        except Exception as e:  # noqa: BLE001 - see the module docstring
            self._failed = True
            log.warning("W&B logging stopped (%s); metrics.csv still has every row", e)

    def log_scalars(self, step: int, scalars: Mapping[str, Any], wall_time: float | None = None) -> None:
        self._log({**finite_scalars(scalars), STEP_TAG: int(step)})

    def log_video(self, key: str, path: str | os.PathLike, step: int, caption: str) -> None:
        """An mp4 file as W&B media at env step ``step``."""
        self._log({key: self._wandb.Video(str(path), caption=caption, format="mp4"), STEP_TAG: int(step)})

    def log_failed_episodes(self) -> int:
        """The actor's kept failed episodes (``actor/failed/*.npz``, reward camera) as videos; returns how many.

        Training itself writes no videos; these frames are what the reward-hacking check looks
        at, so they are the ones worth seeing next to the curves.
        """
        import numpy as np

        from gcr.data.video import write_video

        n = 0
        for f in sorted((self.run_dir / "actor" / "failed").glob("[0-9]*.npz")):
            name = os.path.relpath(f, self.run_dir)
            if name in self.state["logged_episodes"]:
                continue
            try:
                with np.load(f) as z:
                    frames, episode, steps = z["frames"], int(z["episode"]), int(z["env_steps"])
                mp4 = write_video(Path(self._tmp.name) / f"{f.stem}.mp4", frames, fps=_control_hz(self.cfg))
            except (OSError, ValueError, KeyError, GcrError) as e:  # the actor may rotate it away meanwhile
                log.debug("skipping %s: %s", f, e)
                continue
            self.log_video("media/failed_episode", mp4, steps, f"failed episode {episode} (actor step {steps})")
            self.state["logged_episodes"].append(name)
            n += 1
        write_json(self.state_path, self.state)
        return n

    def close(self, *, videos: bool = True) -> None:
        """Log the kept failed episodes (``videos``), then finish the W&B run (stops its service process)."""
        try:
            if videos and not self._failed:
                self.log_failed_episodes()
        finally:
            try:
                self.run.finish()
            finally:
                self._tmp.cleanup()


def _control_hz(cfg) -> float:
    try:
        from gcr.envs import get_spec

        return float(get_spec(cfg.task).control_hz or 10.0)
    except Exception:  # noqa: BLE001 - only the playback speed depends on it
        return 10.0


def log_eval_to_wandb(run_dir: str | os.PathLike, summary: Mapping[str, Any], out: str | os.PathLike) -> bool:
    """After ``gcr eval``: its success rate, return and videos into the run's W&B run (if the run uses W&B)."""
    from gcr.config import TrainConfig

    run_dir = Path(run_dir)
    cfg = TrainConfig.load(run_dir)
    if not cfg.runtime.wandb:
        return False
    try:
        sink = WandbSink(run_dir, cfg, job_type="eval")
    except GcrError as e:  # the evaluation itself is written already; W&B is the extra
        log.warning("eval results not sent to W&B: %s", e)
        return False
    try:
        step = int(summary.get("env_steps") or 0)
        sink.log_scalars(
            step, {"eval/success_rate": summary.get("success_rate"), "eval/return_mean": summary.get("return_mean")}
        )
        for r in summary.get("results", []):
            if r.get("video"):
                sink.log_video(
                    "media/eval_episode",
                    Path(out) / r["video"],
                    step,
                    f"eval episode {r['episode']} (seed {r['seed']}): " + ("success" if r["success"] else "failure"),
                )
    finally:
        sink.close(videos=False)
    return True
