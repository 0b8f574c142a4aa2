"""Learning checks for the SAC agents (long benchmarks, not tests).

    python benchmarks/agent_learning.py pendulum  [--steps 20000] [--seed 0] [--discount 0.99]
    python benchmarks/agent_learning.py pick_cube [--steps 30000] [--budget-min 30] [--demos 20] [--seed 0]

pendulum: state SAC (paper settings: 10 critics, subsample 2, UTD 4, batch 256, 1000 random
steps) on gymnasium's Pendulum-v1 until the mean return of 10 deterministic evaluation
episodes exceeds -300 (the check) or the step limit. Pendulum's torque range [-2, 2] is the
agent's [-1, 1] scaled by 2; its dense reward is used as R with scale 1.

pick_cube: state RLPD (the same SAC, half of every batch from scripted expert demos) on gcr's
pick_cube with the sparse reward only (R' = 10·R), physics only (cameras=()), 100-step episodes
at 10 Hz ending on success. Stops at --budget-min minutes of process CPU time or --steps env steps, and
reports the success rate of 20 deterministic evaluation episodes every --eval-every steps.

Writes benchmarks/results/agent_learning_<check><tag>.{csv,md,png}. One torch thread (the CPU is shared).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
import torch

from gcr.agents import MixedSampler, ObsSpec, ReplayBuffer, SACAgent, SACConfig, load_demonstrations
from gcr.reward.shaping import ShapingConfig
from machine import LoadGuard

OUT = Path(__file__).parent / "results"
GUARD: LoadGuard | None = None


def _write(
    name: str,
    rows: list[dict],
    summary: list[str],
    ykey: str,
    ylabel: str,
    target: float | None,
    train_key: str | None = None,
) -> None:
    OUT.mkdir(exist_ok=True)
    with open(OUT / f"agent_learning_{name}.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    (OUT / f"agent_learning_{name}.md").write_text("\n".join(GUARD.header() + summary) + "\n")
    plot(name, rows, ykey, ylabel, target, train_key)


def plot(name: str, rows: list[dict], ykey: str, ylabel: str, target: float | None, train_key: str | None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6))
    x = [r["env_steps"] for r in rows]
    ax.plot(x, [r[ykey] for r in rows], marker="o", ms=3, label="evaluation (deterministic)")
    if train_key:
        ax.plot(x, [r[train_key] for r in rows], marker=".", ms=3, alpha=0.6, label=f"training ({train_key})")
    if target is not None:
        ax.axhline(target, color="k", ls="--", lw=1, label=f"target {target:g}")
    ax.set_xlabel("env steps")
    ax.set_ylabel(ylabel)
    ax.set_title(f"{name}: {ylabel} vs env steps")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(OUT / f"agent_learning_{name}.png", dpi=120)
    plt.close(fig)


def _fmt(v) -> str:
    if isinstance(v, float) and not float(v).is_integer():
        return f"{v:.4g}" if abs(v) < 1 else f"{v:.1f}"
    return str(int(v)) if isinstance(v, float) else str(v)


def _table(rows: list[dict], keys: list[str]) -> list[str]:
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    for r in rows:
        lines.append("| " + " | ".join(_fmt(r[k]) for k in keys) + " |")
    return lines


# --- Pendulum ----------------------------------------------------------------------------------


def pendulum(args) -> int:
    import gymnasium as gym

    env, eval_env = gym.make("Pendulum-v1"), gym.make("Pendulum-v1")
    spec = ObsSpec(action_dim=1, proprio_dim=3)
    cfg = SACConfig.preset("state", discount=args.discount, shaping=ShapingConfig(extrinsic_scale=1.0))
    agent = SACAgent(spec, cfg, seed=args.seed)
    buf = ReplayBuffer(spec, capacity=max(args.steps + 2000, 2), seed=args.seed)

    def ob(x):
        return {"proprio": np.asarray(x, np.float32)}

    def evaluate(n=10) -> tuple[float, float]:
        rets = []
        for i in range(n):
            o, _ = eval_env.reset(seed=10_000 + i)
            done, ret = False, 0.0
            while not done:
                o, r, term, trunc, _ = eval_env.step(2.0 * agent.act(ob(o), deterministic=True))
                ret += r
                done = term or trunc
            rets.append(ret)
        return float(np.mean(rets)), float(np.std(rets))

    rows, t0, c0 = [], time.perf_counter(), time.process_time()
    o, _ = env.reset(seed=args.seed)
    info: dict = {}
    ep_ret, last_ret, solved_at = 0.0, float("nan"), None
    for step in range(args.steps):
        a = agent.explore(ob(o), step)
        o2, r, term, trunc, _ = env.step(2.0 * a)
        buf.add(ob(o), a, float(r), ob(o2), term, trunc)
        ep_ret += r
        o = o2
        if term or trunc:
            last_ret, ep_ret = ep_ret, 0.0
            o, _ = env.reset()
        if step + 1 >= cfg.random_steps:
            info = agent.update(buf.sample(agent.sample_size))
        if (step + 1) % args.eval_every == 0:
            mean, std = evaluate()
            rows.append(
                {
                    "env_steps": step + 1,
                    "updates": agent.actor_updates,
                    "wall_s": round(time.perf_counter() - t0, 1),
                    "cpu_s": round(time.process_time() - c0, 1),
                    "eval_return_mean": round(mean, 1),
                    "eval_return_std": round(std, 1),
                    "train_return": round(float(last_ret), 1),
                    "temperature": info.get("temperature", cfg.init_temperature),
                    "critic_loss": info.get("critic_loss", float("nan")),
                }
            )
            print(json.dumps(rows[-1]), flush=True)
            if mean > -300 and solved_at is None:
                solved_at = rows[-1]
                if not args.keep_going:
                    break
    cmd = ("python benchmarks/agent_learning.py pendulum " + " ".join(sys.argv[2:])).strip()
    verdict = (
        f"**Solved** (mean return {solved_at['eval_return_mean']} > -300 over 10 episodes) after "
        f"{solved_at['env_steps']} env steps, {solved_at['updates']} UTD-{cfg.utd} updates, {solved_at['cpu_s']} s CPU ({solved_at['wall_s']} s wall)."
        if solved_at
        else f"**Not solved** within {args.steps} env steps."
    )
    summary = [
        "# Pendulum-v1, state SAC",
        "",
        f"`{cmd}`",
        "",
        f"Settings: {cfg.num_critics} critics (subsample {cfg.critic_subsample}), UTD {cfg.utd}, batch {cfg.batch_size}, "
        f"{cfg.random_steps} random steps, discount {cfg.discount}, lr 3e-4, tau {cfg.tau}, initial temperature "
        f"{cfg.init_temperature}, target entropy -|A|/2; torch threads 1, shared 2-core CPU, seed {args.seed}; "
        f"learner path: bf16 matmuls {agent.bf16}, compiled losses {agent._critic_fn.enabled}.",
        "",
        verdict,
        "",
        *_table(rows, list(rows[0])),
        "",
        f"Curve: `agent_learning_pendulum{args.tag}.png`.",
    ]
    _write(
        "pendulum" + args.tag, rows, summary, "eval_return_mean", "mean eval return (10 episodes)", -300, "train_return"
    )
    return 0 if solved_at else 1


# --- pick_cube RLPD --------------------------------------------------------------------------------


def pick_cube(args) -> int:
    import gcr.envs as E
    from gcr.data.collect import CollectConfig, collect
    from gcr.envs import EnvConfig

    demo_path = Path(args.demo_file)
    if not demo_path.exists():
        t = time.perf_counter()
        summary = collect(
            CollectConfig(task="pick_cube", expert=args.demos, seed=1000, env=EnvConfig(cameras=())),
            str(demo_path),
            overwrite=True,
            progress=False,
        )
        print(
            f"collected {summary['episodes']} demos ({summary['per_kind']}) in {time.perf_counter() - t:.0f} s",
            flush=True,
        )
    env = E.make("pick_cube", cameras=(), end_on_success=True, seed=args.seed)
    eval_env = E.make("pick_cube", cameras=(), end_on_success=True)
    spec = ObsSpec.from_env(env, "state")
    cfg = SACConfig.preset("rlpd", discount=args.discount, num_critics=args.num_critics, utd=args.utd)
    demos = load_demonstrations(demo_path, spec, end_on_success=True, max_episodes=args.demos, seed=args.seed)
    online = ReplayBuffer(spec, capacity=cfg.buffer_capacity, seed=args.seed + 1)
    sampler = MixedSampler(online, demos, cfg.demo_fraction)
    agent = SACAgent(spec, cfg, seed=args.seed)

    def evaluate(n: int) -> float:
        wins = 0
        for i in range(n):
            o, info = eval_env.reset(seed=50_000 + i)
            done = False
            while not done:
                o, r, term, trunc, info = eval_env.step(agent.act(o, deterministic=True))
                done = term or trunc
            wins += bool(info["success"])
        return wins / n

    rows, t0, c0 = [], time.perf_counter(), time.process_time()
    o, _ = env.reset(seed=args.seed)
    info: dict = {}
    train_succ: list[bool] = []
    reached = None
    step = 0
    for step in range(args.steps):
        a = agent.explore(o, step)
        o2, r, term, trunc, inf = env.step(a)
        online.add(o, a, r, o2, term, trunc, success=inf["success"])
        o = o2
        if term or trunc:
            train_succ.append(bool(inf["success"]))
            o, _ = env.reset()
        if step + 1 >= cfg.random_steps:
            info = agent.update(sampler.sample(cfg.batch_size, cfg.utd))
        over = time.process_time() - c0 > 60 * args.budget_min
        if (step + 1) % args.eval_every == 0 or over:
            rate = evaluate(args.eval_episodes)
            recent = train_succ[-20:]
            rows.append(
                {
                    "env_steps": step + 1,
                    "updates": agent.actor_updates,
                    "wall_s": round(time.perf_counter() - t0, 1),
                    "cpu_s": round(time.process_time() - c0, 1),
                    "eval_success": rate,
                    "train_success_last20": round(float(np.mean(recent)) if recent else 0.0, 2),
                    "episodes": len(train_succ),
                    "temperature": round(info.get("temperature", cfg.init_temperature), 5),
                    "critic_loss": round(info.get("critic_loss", float("nan")), 4),
                }
            )
            print(json.dumps(rows[-1]), flush=True)
            if rate >= 0.5 and reached is None:
                reached = rows[-1]
                if not args.keep_going:
                    break
        if over:
            break
    cmd = ("python benchmarks/agent_learning.py pick_cube " + " ".join(sys.argv[2:])).strip()
    verdict = (
        f"**Reached** {reached['eval_success']:.0%} success ({args.eval_episodes} deterministic episodes) after "
        f"{reached['env_steps']} env steps, {reached['updates']} UTD-{cfg.utd} updates, {reached['cpu_s']} s CPU ({reached['wall_s']} s wall)."
        if reached
        else f"**Not reached**: best {max(r['eval_success'] for r in rows):.0%} within "
        f"{rows[-1]['env_steps']} env steps / {rows[-1]['cpu_s']} s CPU ({rows[-1]['wall_s']} s wall)."
    )
    summary = [
        "# pick_cube, state RLPD, sparse reward",
        "",
        f"`{cmd}`",
        "",
        f"Settings: {args.demos} scripted expert demos (cut at first success, terminal), half of every batch from "
        f"them; {cfg.num_critics} critics (subsample {cfg.critic_subsample}), UTD {cfg.utd}, batch {cfg.batch_size}, "
        f"{cfg.random_steps} random steps, discount {cfg.discount}, R' = 10·R (sparse only); env cameras=(), 100 steps at "
        f"10 Hz, end_on_success; torch threads 1, shared 2-core CPU, budget {args.budget_min} CPU min, seed {args.seed}.",
        "",
        verdict,
        "",
        *_table(rows, list(rows[0])),
        "",
        f"Curve: `agent_learning_pick_cube{args.tag}.png`.",
    ]
    _write(
        "pick_cube" + args.tag,
        rows,
        summary,
        "eval_success",
        f"success rate ({args.eval_episodes} eval episodes)",
        0.5,
        "train_success_last20",
    )
    return 0 if reached else 1


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="check", required=True)
    p = sub.add_parser("pendulum")
    p.add_argument("--steps", type=int, default=20_000)
    p.add_argument("--eval-every", type=int, default=1000)
    p.add_argument("--discount", type=float, default=0.99)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--keep-going", action="store_true", help="train to --steps even after the target is met")
    p.add_argument("--tag", default="", help="suffix for the result files")
    q = sub.add_parser("pick_cube")
    q.add_argument("--steps", type=int, default=30_000)
    q.add_argument("--budget-min", type=float, default=30.0)
    q.add_argument("--eval-every", type=int, default=1000)
    q.add_argument("--eval-episodes", type=int, default=20)
    q.add_argument("--demos", type=int, default=20)
    q.add_argument("--demo-file", default="/tmp/gcr_pick_cube_demos.hdf5")
    q.add_argument("--discount", type=float, default=0.96)
    q.add_argument("--num-critics", type=int, default=10)
    q.add_argument("--utd", type=int, default=4)
    q.add_argument("--seed", type=int, default=0)
    q.add_argument("--keep-going", action="store_true")
    q.add_argument("--tag", default="", help="suffix for the result files")
    args = ap.parse_args()
    torch.set_num_threads(1)
    global GUARD
    GUARD = LoadGuard(f"agent_learning {args.check}", threads=1, enforce=False)  # learning, not speed: recorded
    return pendulum(args) if args.check == "pendulum" else pick_cube(args)


if __name__ == "__main__":
    sys.exit(main())
