"""Did the agent hack its learned reward? Φ of the run's last failed episodes vs its successful videos.

The actor keeps the reward camera's frames of the last few failed episodes (``actor/failed/``).
They are scored with the run's final reward checkpoint (``gcr reward inspect``'s evaluation) next
to the successful videos the reward learned from. A failed episode whose final Φ reaches the
final Φ of a real success is one the reward takes for the goal: the agent found a reward hack
(the paper's Fig. 1: VIP alone rewards the arm at the goal pose without the cube).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from gcr.config import NO_MODEL_REWARDS
from gcr.errors import GcrError


def reward_checkpoint(run_dir: Path) -> Path | None:
    """The run's last published reward checkpoint (or the one it started from)."""
    from gcr.checkpoint_io import CheckpointDir

    latest = CheckpointDir(run_dir / "reward_learner", required=("reward_latest.safetensors",)).latest()
    if latest is not None:
        return latest / "reward_latest.safetensors"
    run = CheckpointDir(run_dir / "learner", required=("reward_learner/reward_latest.safetensors",)).latest()
    if run is not None:  # an in-process run keeps the reward learner inside its one checkpoint
        return run / "reward_learner" / "reward_latest.safetensors"
    cfg = json.loads((run_dir / "config.json").read_text())
    init = (cfg.get("reward_model") or {}).get("init")
    return Path(init) if init and Path(init).exists() else None


def _curve_points(curve: np.ndarray, n: int = 50) -> list[float]:
    idx = np.linspace(0, len(curve) - 1, min(n, len(curve))).round().astype(int)
    return [round(float(curve[i]), 4) for i in idx]


def goal_like(failed_final: list[float], at_success: list[float]) -> tuple[float, int]:
    """The score a failed episode must end at to count as goal-like, and how many of them do.

    The bar is the median over the successful videos of the score where the task first holds: a
    failed episode at or above it ends like a typical real success. The lowest video would let one
    video whose score only rises after the task first holds set the bar for all (pick_cube GCR-IC
    seed 1: 0.006 against a median of 0.81).
    """
    bar = float(np.median(at_success))
    return bar, int(sum(f >= bar for f in failed_final))


def inspect_failures(run_dir: str | Path, max_videos: int = 8) -> dict | None:
    """Score the kept failed episodes; None for runs without a learned reward or failed episodes."""
    from gcr.data.hdf5 import Dataset
    from gcr.data.video import resize_frames
    from gcr.reward.diagnostics import evaluate
    from gcr.reward.methods import load_reward_model

    run_dir = Path(run_dir)
    cfg = json.loads((run_dir / "config.json").read_text())
    if cfg.get("reward") in NO_MODEL_REWARDS:  # sparse, oracle: no learned reward to hack
        return None
    failed = sorted((run_dir / "actor" / "failed").glob("[0-9]*.npz"))
    ckpt = reward_checkpoint(run_dir)
    if not failed or ckpt is None:
        return None
    model = load_reward_model(ckpt)
    size = int(cfg["env"]["image_size"])
    camera = cfg["env"].get("reward_camera", "front")
    episodes = []
    for f in failed:
        with np.load(f) as z:
            episodes.append(
                {
                    "frames": resize_frames(z["frames"], size),
                    "success": False,
                    "kind": "agent_failed",
                    "env_steps": int(z["env_steps"]),
                    "embodiment": "agent",
                }
            )
    firsts = []  # per successful video: the frame where the task first holds
    with_first = 0
    for path in cfg.get("videos") or [cfg["demos"]]:
        with Dataset(path) as ds:
            for ep in ds.successful():
                if with_first >= max_videos:
                    break
                if camera not in ep.cameras:
                    continue
                steps = ep.step_success
                frames = resize_frames(ep.frames(camera), size)
                first = (
                    int(np.argmax(steps)) + 1
                    if steps is not None and len(steps) and steps.any()
                    else int(0.95 * (len(frames) - 1))
                )
                firsts.append(min(first, len(frames) - 1))
                with_first += 1
                episodes.append(
                    {"frames": frames, "success": True, "kind": "video_success", "embodiment": ep.embodiment}
                )
    if not any(e["success"] for e in episodes):
        raise GcrError(f"{run_dir}: the reward's videos have no successful episode to compare the failures with")
    res = evaluate(model, episodes)
    final = [float(c[-1]) for c in res["curves"]]
    ok = [e["success"] for e in episodes]
    success_final = [f for f, s in zip(final, ok) if s]
    failed_final = [f for f, s in zip(final, ok) if not s]
    # Goal-like: a failed episode ends at or above the Φ real successes have when the task first holds
    # (the videos' last frames are the goals themselves, so their final Φ is a ceiling, not a bar).
    curves_ok = [c for c, s in zip(res["curves"], ok) if s]
    at_success = [float(c[min(f, len(c) - 1)]) for c, f in zip(curves_ok, firsts)]
    threshold, hacked = goal_like(failed_final, at_success)
    return {
        "checkpoint": str(ckpt),
        "score": "Φ" if getattr(model, "baseline", None) is None else f"{cfg['reward']} reward",
        "failed_episodes": len(failed_final),
        "videos": len(success_final),
        "failed_env_steps": [e.get("env_steps") for e in episodes if not e["success"]],
        "final_failed": [round(f, 4) for f in failed_final],
        "final_success": [round(f, 4) for f in success_final],
        "final_failed_mean": float(np.mean(failed_final)),
        "final_success_mean": float(np.mean(success_final)),
        "at_success": [round(f, 4) for f in at_success],
        "goal_like_threshold": round(threshold, 4),
        "auc_success_vs_failed": res["auc_success_vs_failed"],
        #: failed episodes ending as goal-like as a typical real success where the task first holds
        "hacked": hacked,
        "curves_failed": [_curve_points(c) for c, s in zip(res["curves"], ok) if not s],
        "curves_success": [_curve_points(c) for c, s in zip(res["curves"], ok) if s],
    }
