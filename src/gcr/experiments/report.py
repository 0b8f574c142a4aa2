"""``gcr report RUN``: learning curves (PNG) and a Markdown summary from a run folder's CSVs.

Reads ``episodes.csv`` (one row per episode: env steps, return, success) and ``metrics.csv``
(one row per log interval: rates, Φ statistics and staleness, reward-model losses, drops) and
writes ``report/curves.png``, ``report/runtime.png`` and ``report/summary.md``. Runs with a
human in the loop (``interventions.device``, or ``intervened_steps`` > 0 in episodes.csv) also get
the intervention rate: a curve on the success panel and rows in the summary; other runs' reports
are as before (files from before the column have none).
"""

from __future__ import annotations

import csv
import json
import math
import os
from pathlib import Path

import numpy as np

from gcr.errors import GcrError
from gcr.runtime.state import run_status


def read_csv(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    out = []
    for r in rows:
        conv = {}
        for k, v in r.items():
            try:
                conv[k] = float(v) if v not in ("", None) else math.nan
            except ValueError:
                conv[k] = v
        out.append(conv)
    return out


def moving(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over the last ``window`` values (fewer at the start)."""
    values = np.asarray(values, float)
    if len(values) == 0:
        return values
    c = np.cumsum(np.insert(values, 0, 0.0))
    idx = np.arange(1, len(values) + 1)
    lo = np.maximum(0, idx - window)
    return (c[idx] - c[lo]) / (idx - lo)


def _col(rows: list[dict], key: str) -> np.ndarray:
    return np.array([r.get(key, math.nan) if isinstance(r.get(key), float) else math.nan for r in rows], float)


def _last(rows: list[dict], key: str):
    for r in reversed(rows):
        v = r.get(key)
        if isinstance(v, float) and math.isfinite(v):
            return v
    return None


def _split_eval(episodes: list[dict]) -> tuple[list[dict], list[dict]]:
    """(training episodes, deterministic eval episodes), each without the episodes an actor's death cut short
    (``interrupted``: they count in the env steps, not in success rates); older files have neither column."""
    flags = _col(episodes, "eval") > 0  # NaN (no column) is not > 0
    whole = ~(_col(episodes, "interrupted") > 0)
    return (
        [e for e, f, w in zip(episodes, flags, whole) if w and not f],
        [e for e, f, w in zip(episodes, flags, whole) if w and f],
    )


def _intervention_rate(episodes: list[dict]) -> np.ndarray | None:
    """Per episode, the fraction of steps the operator made; None for runs without interventions."""
    steps, length = _col(episodes, "intervened_steps"), _col(episodes, "length")
    if not len(steps) or not np.isfinite(steps).any():
        return None
    return np.where(np.isfinite(steps), steps, 0.0) / np.maximum(1.0, np.nan_to_num(length, nan=1.0))


def _has_interventions(cfg: dict, episodes: list[dict]) -> bool:
    if (cfg.get("interventions") or {}).get("device") is not None:
        return True
    return bool(np.nansum(_col(episodes, "intervened_steps")) > 0) if episodes else False


def summarize(run_dir: str | os.PathLike) -> dict:
    run_dir = Path(run_dir)
    episodes = read_csv(run_dir / "episodes.csv")
    metrics = read_csv(run_dir / "metrics.csv")
    cfg = json.loads((run_dir / "config.json").read_text()) if (run_dir / "config.json").exists() else {}
    state = json.loads((run_dir / "run_state.json").read_text()) if (run_dir / "run_state.json").exists() else {}
    status, reason = run_status(state, run_dir)  # "dead": it says "running", but its trainer is gone
    train, evals = _split_eval(episodes)
    ev_succ = _col(evals, "success")
    succ = _col(train, "success")
    ret = _col(train, "return")
    steps = _col(train, "env_steps")
    window = 10
    out = {
        "task": cfg.get("task"),
        "reward": cfg.get("reward"),
        "agent": cfg.get("agent"),
        "seed": cfg.get("seed"),
        "episodes": len(episodes),
        "interrupted_episodes": int(np.sum(_col(episodes, "interrupted") > 0)),
        "env_steps": int(np.nanmax(_col(episodes, "env_steps"))) if episodes else 0,  # eval and cut-short included
        "elapsed_s": state.get("elapsed_s", _last(metrics, "time_s")),
        "status": status,
        "stop_reason": reason,
        "restarts": state.get("restarts", {}),
        "success_rate_all": float(np.nanmean(succ)) if len(succ) else None,
        f"success_rate_last{window}": float(np.nanmean(succ[-window:])) if len(succ) else None,
        "best_success_rate": float(np.nanmax(moving(succ, window))) if len(succ) else None,
        "return_mean_last10": float(np.nanmean(ret[-window:])) if len(ret) else None,
        "first_success_env_step": int(steps[np.argmax(succ > 0)]) if len(succ) and (succ > 0).any() else None,
        "eval_episodes": len(evals),
        "eval_success_rate_last5": float(np.mean(ev_succ[-5:])) if len(ev_succ) else None,
        "eval_success_rate_all": float(np.mean(ev_succ)) if len(ev_succ) else None,
    }
    out["episodes"] = len(train)
    rate = _intervention_rate(episodes)
    if _has_interventions(cfg, episodes):
        steps_int = _col(episodes, "intervened_steps")
        out.update(
            intervention_steps=int(np.nansum(steps_int)) if rate is not None else 0,
            intervened_episodes=int(np.nansum(steps_int > 0)) if rate is not None else 0,
            intervention_rate_all=float(np.mean(rate)) if rate is not None else None,
            intervention_rate_last10=float(np.mean(rate[-window:])) if rate is not None else None,
        )
    for key in (
        "updates",
        "updates_per_s",
        "actor_steps_per_s",
        "phi_lag_mean",
        "phi_lag_max",
        "phi_used_lag_mean",
        "phi_labelled_frac",
        "reward_step",
        "reward_loss",
        "negatives",
        "predictor_ms_per_frame",
        "reward_ckpt_age_s",
        "actor_dropped",
        "rx_lost_by_sender",
        "rx_duplicates",
        "phi_discarded",
        "reward_disc_loss",
        "reward_rank_loss",
        "agent_frames",
    ):
        out[key] = _last(metrics, key)
    if metrics:
        for key in ("actor_steps_per_s", "updates_per_s", "phi_lag_mean", "reward_ckpt_age_s"):
            col = _col(metrics, key)
            if np.isfinite(col).any():
                out[f"{key}_median"] = float(np.nanmedian(col))
        col = _col(metrics, "phi_lag_max")
        if np.isfinite(col).any():
            out["phi_lag_max_overall"] = float(np.nanmax(col))
    return out


def _fmt(v) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        if not math.isfinite(v):
            return "–"
        return f"{v:.3g}" if abs(v) < 1000 else f"{v:,.0f}"
    if isinstance(v, dict):
        return ", ".join(f"{k} {n}" for k, n in v.items()) or "none"
    return str(v)


def plot_curves(run_dir: Path, out: Path) -> list[Path]:
    from matplotlib.figure import Figure

    episodes = read_csv(run_dir / "episodes.csv")
    metrics = read_csv(run_dir / "metrics.csv")
    cfg = json.loads((run_dir / "config.json").read_text()) if (run_dir / "config.json").exists() else {}
    rate = _intervention_rate(episodes) if _has_interventions(cfg, episodes) else None
    all_steps = _col(episodes, "env_steps")
    paths = []
    fig = Figure(figsize=(11, 7), dpi=100)
    axes = fig.subplots(2, 2)
    episodes, evals = _split_eval(episodes)
    steps = _col(episodes, "env_steps")
    if evals:
        axes[0, 0].plot(
            _col(evals, "env_steps"),
            moving(_col(evals, "success"), 5),
            "o-",
            label="deterministic policy (last 5 eval episodes)",
        )
    if len(steps):
        axes[0, 0].plot(steps, moving(_col(episodes, "success"), 10), label="training episodes (last 10)")
        axes[0, 0].set_ylim(-0.05, 1.05)
        axes[0, 1].plot(steps, moving(_col(episodes, "return"), 10), label="sparse return (last 10)")
    if rate is not None:  # HIL-SERL's view: success rises as the operator's share of steps falls
        axes[0, 0].plot(all_steps, moving(rate, 10), "r--", label="intervention rate (operator steps, last 10)")
    axes[0, 0].set_title("success rate" if rate is None else "success rate and intervention rate")
    axes[0, 1].set_title("episode return (sparse, 1 per step at the goal)")
    msteps = _col(metrics, "env_steps")
    for key in ("phi_mean", "phi_std", "phi_labelled_frac"):
        col = _col(metrics, key)
        if np.isfinite(col).any():
            axes[1, 0].plot(msteps, col, label=key)
    lag = _col(metrics, "phi_lag_mean")
    if np.isfinite(lag).any():
        ax2 = axes[1, 0].twinx()
        ax2.plot(msteps, lag, "k--", label="phi_lag_mean (checkpoints)")
        ax2.set_ylabel("label lag (checkpoints)")
        ax2.legend(loc="lower right", fontsize=7)
    axes[1, 0].set_title("Φ of stored frames")
    for key in ("reward_loss", "reward_vip_td", "reward_gcr_sc", "reward_gcr_ic", "reward_pos_sim", "reward_neg_sim"):
        col = _col(metrics, key)
        if np.isfinite(col).any():
            axes[1, 1].plot(msteps, col, label=key)
    axes[1, 1].set_title("reward model (EMA of training terms)")
    for ax in axes.flat:
        ax.set_xlabel("env steps")
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.tight_layout()
    path = out / "curves.png"
    fig.savefig(path)
    paths.append(path)

    fig = Figure(figsize=(11, 3.5), dpi=100)
    axes = fig.subplots(1, 3)
    t = _col(metrics, "time_s") / 60
    for key in ("actor_steps_per_s", "updates_per_s", "reward_steps_per_s"):
        col = _col(metrics, key)
        if np.isfinite(col).any():
            axes[0].plot(t, col, label=key)
    axes[0].set_title("rates (per second)")
    for key in ("phi_used_lag_mean", "phi_lag_max", "reward_ckpt_age_s"):
        col = _col(metrics, key)
        if np.isfinite(col).any():
            axes[1].plot(t, col, label=key)
    axes[1].set_title("staleness")
    for key in ("actor_unacked", "actor_dropped", "goal_pending", "rx_lost_by_sender"):
        col = _col(metrics, key)
        if np.isfinite(col).any():
            axes[2].plot(t, col, label=key)
    axes[2].set_title("backpressure and drops")
    for ax in axes:
        ax.set_xlabel("minutes")
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.tight_layout()
    path = out / "runtime.png"
    fig.savefig(path)
    paths.append(path)
    return paths


def write_report(run_dir: str | os.PathLike) -> Path:
    """Write ``RUN/report/{curves.png,runtime.png,summary.md}``; returns the report folder."""
    run_dir = Path(run_dir)
    if not (run_dir / "config.json").exists():
        raise GcrError(f"{run_dir} is not a run folder (no config.json); pass the --run folder of `gcr train`")
    out = run_dir / "report"
    out.mkdir(exist_ok=True)
    s = summarize(run_dir)
    plot_curves(run_dir, out)
    lines = [
        f"# {run_dir.name}: {s['task']}, reward {s['reward']}, agent {s['agent']}, seed {s['seed']}",
        "",
        f"Status: {s['status'] or 'unknown'} ({s['stop_reason'] or '–'}); "
        f"{_fmt(s['env_steps'])} env steps, {s['episodes']} episodes in {_fmt((s['elapsed_s'] or 0) / 60)} min.",
        "",
        "| metric | value |",
        "|---|---|",
    ]
    labels = {
        "success_rate_all": "success rate, all episodes",
        "success_rate_last10": "success rate, last 10 episodes",
        "best_success_rate": "best success rate over 10 episodes",
        "return_mean_last10": "return, last 10 episodes",
        "first_success_env_step": "env steps to the first success",
        "updates": "learner updates",
        "eval_episodes": "deterministic (eval) episodes",
        "eval_success_rate_all": "eval success rate, all",
        "eval_success_rate_last5": "eval success rate, last 5",
        "actor_steps_per_s_median": "actor env steps/s (median)",
        "updates_per_s_median": "learner updates/s (median)",
        "phi_labelled_frac": "stored frames with a Φ label",
        "phi_lag_mean_median": "Φ label lag, mean (checkpoints)",
        "phi_lag_max_overall": "Φ label lag, max (checkpoints)",
        "phi_used_lag_mean": "Φ lag of labels used in updates",
        "phi_discarded": "Φ labels discarded as too stale",
        "reward_step": "reward-model steps",
        "reward_loss": "reward loss (EMA)",
        "negatives": "negative-buffer frames",
        "reward_disc_loss": "baseline discriminator loss (EMA)",
        "reward_rank_loss": "Rank2Reward ranking loss (EMA)",
        "agent_frames": "agent frames held for the discriminator",
        "predictor_ms_per_frame": "reward predictor ms/frame",
        "reward_ckpt_age_s_median": "reward checkpoint age at labelling, s",
        "actor_dropped": "torn records cut from the actor's log after a crash",
        "rx_lost_by_sender": "transitions reported lost",
        "rx_duplicates": "duplicate deliveries dropped",
        "restarts": "role restarts",
        "intervention_steps": "operator (intervention) steps",
        "intervened_episodes": "episodes with an intervention",
        "intervention_rate_all": "intervention rate, all episodes",
        "intervention_rate_last10": "intervention rate, last 10 episodes",
    }
    for key, label in labels.items():
        if key in s and s[key] is not None:
            lines.append(f"| {label} | {_fmt(s[key])} |")
    lines += [
        "",
        "Curves: `curves.png` (success, return, Φ, reward losses), `runtime.png` (rates, staleness, drops).",
        f"Data: `{run_dir / 'episodes.csv'}`, `{run_dir / 'metrics.csv'}`; "
        f"TensorBoard: `tensorboard --logdir {run_dir / 'events'}`.",
        "",
    ]
    (out / "summary.md").write_text("\n".join(lines))
    (out / "summary.json").write_text(json.dumps(s, indent=1, default=str))
    return out
