"""A run's metrics, the same for both placements: each role's own scalars under its own name.

Every log interval the placement gathers ``{role: {key: value}}``: what the actor, the learner,
the reward learner, the reward predictor and the goal classifier report about themselves (in
processes, their heartbeat status; in-process, their loops), plus ``run`` for the run itself
(elapsed time, restarts, roles alive). :class:`MetricsLog` then

* logs every number of every role to TensorBoard (and W&B with ``runtime.wandb``) as
  ``role/key`` (``learner/agent_critic_loss``, ``reward_learner/loss_vip_td``), so a role's
  scalars keep its name whichever placement ran it (:func:`gcr.loggers.role_scalars`);
* writes one ``metrics.csv`` row whose fixed columns :data:`METRICS` maps from those keys, so
  the report, the experiment runner and old run folders read the same table as before.

Both go at the learner's env-step count, so curves line up with ``metrics.csv``.
"""

from __future__ import annotations

import csv
import logging
import os
from collections.abc import Callable, Mapping
from pathlib import Path

log = logging.getLogger(__name__)

#: metrics.csv columns: (column, role, that role's key). ``run`` is the placement itself.
METRICS: tuple[tuple[str, str, str], ...] = (
    ("time_s", "run", "time_s"),
    ("env_steps", "learner", "env_steps"),
    ("episodes", "learner", "episodes"),
    ("return_mean", "learner", "recent_return"),
    ("success_rate", "learner", "recent_success"),
    ("eval_success_rate", "learner", "recent_eval_success"),
    ("actor_steps_per_s", "actor", "steps_per_s"),
    ("actor_steps", "actor", "steps"),
    ("learner_env_steps_per_s", "learner", "env_steps_per_s"),
    ("updates", "learner", "updates"),
    ("updates_per_s", "learner", "updates_per_s"),
    ("steps_per_update", "run", "steps_per_update"),
    ("critic_loss", "learner", "agent_critic_loss"),
    ("actor_loss", "learner", "agent_actor_loss"),
    ("temperature", "learner", "agent_temperature"),
    ("q_mean", "learner", "agent_q_mean"),
    ("phi_mean", "learner", "phi_mean"),
    ("phi_std", "learner", "phi_std"),
    ("phi_labelled_frac", "learner", "phi_labelled_frac"),
    ("phi_version", "learner", "phi_version"),
    ("phi_lag_mean", "learner", "phi_lag_mean"),
    ("phi_lag_max", "learner", "phi_lag_max"),
    ("phi_stale_frac", "learner", "phi_stale_frac"),
    ("phi_used_lag_mean", "learner", "phi_used_lag_mean"),
    ("phi_latency_ms", "learner", "phi_latency_ms"),
    ("phi_discarded", "learner", "phi_discarded"),
    ("phi_waits", "learner", "phi_waits"),
    ("reward_step", "reward_learner", "step"),
    ("reward_version", "reward_learner", "version"),
    ("reward_loss", "reward_learner", "loss_loss"),
    ("reward_vip_td", "reward_learner", "loss_vip_td"),
    ("reward_gcr_sc", "reward_learner", "loss_gcr_sc"),
    ("reward_gcr_ic", "reward_learner", "loss_gcr_ic"),
    ("reward_pos_sim", "reward_learner", "loss_gcr_pos_sim"),
    ("reward_neg_sim", "reward_learner", "loss_gcr_neg_sim"),
    ("reward_steps_per_s", "reward_learner", "steps_per_s"),
    ("negatives", "reward_learner", "negatives"),
    ("predictor_version", "reward_predictor", "version"),
    ("predictor_ms_per_frame", "reward_predictor", "ms_per_frame"),
    ("reward_ckpt_age_s", "reward_predictor", "checkpoint_age_at_label_s"),
    ("actor_unacked", "actor", "unacked"),
    ("actor_dropped", "actor", "dropped"),
    ("goal_pending", "actor", "goal_pending"),
    ("goal_fallbacks", "actor", "goal_fallbacks"),
    ("rx_duplicates", "learner", "rx_duplicates"),
    ("rx_lost_by_sender", "learner", "rx_lost_by_sender"),
    ("restarts", "run", "restarts"),
    ("roles_alive", "run", "roles_alive"),
    # the baselines (r2r, gail, vice, airl): discriminator / ranking losses and the agent frames they see
    ("reward_disc_loss", "reward_learner", "loss_disc_loss"),
    ("reward_rank_loss", "reward_learner", "loss_r2r_rank"),
    ("agent_frames", "reward_learner", "agent_frames"),
)
METRIC_COLUMNS = tuple(m[0] for m in METRICS)
#: metrics.csv column -> the ``role/key`` tag its value has in TensorBoard and W&B.
COLUMN_TAGS = {col: f"{role}/{key}" for col, role, key in METRICS}


def _number(v):
    return v if isinstance(v, (int, float)) and not isinstance(v, bool) else None


def metrics_row(by_role: Mapping[str, Mapping]) -> dict:
    """The metrics.csv row of ``{role: {key: value}}`` (a column a role did not report is None)."""
    return {col: _number(by_role.get(role, {}).get(key)) for col, role, key in METRICS}


def append_csv(path: Path, row: Mapping, fields) -> None:
    """One row at the end of ``path`` (the header first when the file is new). A file written before columns
    were added (a resumed older run) is rewritten with them first (empty in its rows), so rows stay aligned."""
    new = not path.exists() or path.stat().st_size == 0
    if not new:
        with open(path, newline="") as f:
            header = next(csv.reader(f), [])
        if header != list(fields) and set(header) < set(fields):
            from gcr.checkpoint_io import atomic_path

            with open(path, newline="") as f:
                rows = list(csv.DictReader(f))
            with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=list(fields))
                w.writeheader()
                w.writerows(rows)
    with open(path, "a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(fields))
        if new:
            w.writeheader()
        w.writerow(row)


class MetricsLog:
    """``metrics.csv`` plus the sinks (TensorBoard always, W&B with ``runtime.wandb``) of one run start."""

    def __init__(
        self,
        run_dir: str | os.PathLike,
        cfg,
        *,
        say: Callable[[str], None] | None = None,
        purge_step: int | None = None,
    ):
        """``purge_step``: the first env step a resumed run logs again (see :class:`gcr.loggers.TensorBoardSink`)."""
        from gcr.errors import GcrError
        from gcr.loggers import TensorBoardSink, WandbSink

        self.path = Path(run_dir) / "metrics.csv"
        self.sinks: list = [TensorBoardSink(Path(run_dir) / "events", purge_step=purge_step)]
        if cfg.runtime.wandb:
            try:
                sink = WandbSink(run_dir, cfg)
            except GcrError:
                self.close()
                raise
            self.sinks.append(sink)
            if say is not None:
                say(f"gcr train: {sink.describe()}")

    def write(self, by_role: Mapping[str, Mapping]) -> dict:
        """Log every role's scalars as ``role/key`` and append their metrics.csv row; returns the row."""
        from gcr.loggers import role_scalars

        row = metrics_row(by_role)
        append_csv(
            self.path,
            {k: ("" if v is None else (round(v, 6) if isinstance(v, float) else v)) for k, v in row.items()},
            METRIC_COLUMNS,
        )
        step = int(row.get("env_steps") or 0)
        scalars = role_scalars(by_role)
        scalars.pop("run/time_s", None)  # a wall-clock reading, not a curve: it stays in metrics.csv only
        for sink in self.sinks:
            sink.log_scalars(step, scalars)
        return row

    def close(self) -> None:
        """Close every sink (W&B first logs the kept failed episodes as videos); one failing spares the rest."""
        for sink in self.sinks:
            try:
                sink.close()
            except Exception as e:  # noqa: BLE001 - the run's own files are complete already
                log.warning("closing %s failed: %s", type(sink).__name__, e)
        self.sinks = []
