"""``gcr eval RUN``: roll out the run's latest policy; success rate, returns and videos.

The policy is the learner's latest checkpoint (``RUN/learner/ckpt-*/agent``), acting
deterministically (the mean action) unless ``stochastic``. Episodes use seeds no training
episode used. Writes ``eval.json``, ``eval.md`` and ``episode_NN.mp4`` (the front camera).
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

from gcr.errors import GcrError


def latest_agent(run_dir: Path) -> Path:
    from gcr.checkpoint_io import CheckpointDir

    folder = CheckpointDir(run_dir / "learner").latest()
    if folder is None:
        raise GcrError(
            f"{run_dir} has no learner checkpoint yet (learner/LATEST is missing); train longer, or wait for "
            "the first checkpoint (learner.checkpoint_every_s)"
        )
    path = folder / "agent.safetensors"
    if not path.exists():
        raise GcrError(f"{path} is missing; the run folder is damaged")
    return path


def evaluate(
    run_dir: str | os.PathLike,
    *,
    episodes: int = 10,
    videos: int = 3,
    out: str | os.PathLike | None = None,
    seed: int = 10_000,
    stochastic: bool = False,
    video_camera: str = "front",
    progress: bool = True,
) -> dict:
    from gcr.agents import SACAgent
    from gcr.config import TrainConfig
    from gcr.data.video import write_video
    from gcr.envs import make

    run_dir = Path(run_dir)
    cfg = TrainConfig.load(run_dir)
    out = Path(out) if out else run_dir / "eval"
    out.mkdir(parents=True, exist_ok=True)
    ckpt = latest_agent(run_dir)
    agent = SACAgent.load(ckpt, device="cpu")
    meta = json.loads(ckpt.with_suffix(".json").read_text())
    cams = list(agent.spec.cameras)
    if videos and video_camera not in cams:
        cams.append(video_camera)
    env = make(cfg.task, cameras=tuple(cams), seed=seed, **cfg.env_options())
    results = []
    t0 = time.time()
    try:
        for i in range(episodes):
            obs, info = env.reset(seed=seed + i)
            frames = [obs["images"][video_camera]] if i < videos else None
            ret, success, first = 0.0, False, None
            done = False
            while not done:
                action = agent.act(obs, deterministic=not stochastic)
                obs, reward, terminated, truncated, info = env.step(action)
                ret += float(reward)
                if info["success"] and first is None:
                    first = info["t"]
                success = success or bool(info["success"])
                if frames is not None:
                    frames.append(obs["images"][video_camera])
                done = terminated or truncated
            row = {"episode": i, "seed": seed + i, "success": success, "return": ret, "first_success_step": first}
            if frames is not None:
                path = write_video(out / f"episode_{i:02d}.mp4", np.stack(frames), fps=env.control_hz)
                row["video"] = path.name
            results.append(row)
            if progress:
                print(
                    f"eval episode {i + 1}/{episodes}: {'success' if success else 'failure'}, return {ret:.1f}",
                    flush=True,
                )
    finally:
        env.close()
    summary = {
        "run": str(run_dir),
        "checkpoint": str(ckpt),
        "env_steps": meta.get("env_steps"),
        "updates": meta.get("updates"),
        "episodes": episodes,
        "deterministic": not stochastic,
        "success_rate": float(np.mean([r["success"] for r in results])) if results else 0.0,
        "return_mean": float(np.mean([r["return"] for r in results])) if results else 0.0,
        "seconds": time.time() - t0,
        "results": results,
    }
    (out / "eval.json").write_text(json.dumps(summary, indent=1))
    lines = [
        f"# Evaluation of {run_dir.name}",
        "",
        f"Checkpoint `{ckpt.parent.name}` ({meta.get('env_steps')} env steps, {meta.get('updates')} updates), "
        f"{episodes} episodes, {'deterministic' if not stochastic else 'stochastic'} policy.",
        "",
        f"**Success rate {100 * summary['success_rate']:.0f}%**, mean return {summary['return_mean']:.1f}.",
        "",
        "| episode | seed | success | return | first success step | video |",
        "|---|---|---|---|---|---|",
    ]
    for r in results:
        lines.append(
            f"| {r['episode']} | {r['seed']} | {'yes' if r['success'] else 'no'} | {r['return']:.1f} | "
            f"{r['first_success_step'] if r['first_success_step'] is not None else '–'} | {r.get('video', '')} |"
        )
    (out / "eval.md").write_text("\n".join(lines) + "\n")
    return summary
