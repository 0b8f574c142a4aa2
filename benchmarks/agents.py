"""Agent speed on this machine: SAC updates/s (state, ensemble 10 and 2; DrQ 84×84 × 2 cameras),
the batched critic ensemble against a Python loop over 10 modules, and the replay buffer.

    python benchmarks/agents.py [--threads 1] [--reps 10] [--drq-reps 3]

One *update* is the paper's UTD-4 step: 4 critic steps (each with its target) on 4 slices of
256 and 1 actor + temperature step, i.e. what one env step costs the learner at UTD 4. The
batched-vs-loop rows run in the same process, alternating short blocks so that load from
other processes hits both alike; medians are reported. Writes benchmarks/results/<out-name>.{md,csv} (agents by default).
"""

from __future__ import annotations

import argparse
import csv
import os
import platform
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
import torch

from gcr.agents import LoopCritic, ObsSpec, ReplayBuffer, SACAgent, SACConfig

OUT = Path(__file__).parent / "results"
STATE = ObsSpec(action_dim=4, proprio_dim=18, privileged_dim=10)  # pick_cube's state
PIXELS = ObsSpec(action_dim=4, proprio_dim=18, cameras=("front", "wrist"), image_size=84)


def filled_buffer(spec: ObsSpec, frames: int, seed: int = 0) -> ReplayBuffer:
    rng = np.random.default_rng(seed)
    buf = ReplayBuffer(spec, capacity=max(frames, 2), seed=seed)
    t = 100
    while buf.num_frames + t + 1 <= frames:
        obs = {"proprio": rng.normal(size=(t + 1, spec.proprio_dim)).astype(np.float32),
               "images": {c: rng.integers(0, 256, (t + 1, *spec.image_shape), dtype=np.uint8) for c in spec.cameras}}
        if spec.privileged_dim:
            obs["privileged"] = rng.normal(size=(t + 1, spec.privileged_dim)).astype(np.float32)
        buf.add_episode(obs, rng.uniform(-1, 1, (t, spec.action_dim)), (rng.random(t) < 0.1).astype(np.float32))
    return buf


def with_loop_critic(agent: SACAgent) -> SACAgent:
    """The same agent with its ensemble replaced by 10 nn.Modules called in a loop (same weights)."""
    agent.critic = LoopCritic.from_ensemble(agent.critic).to(agent.device)
    agent.target_critic = LoopCritic.from_ensemble(agent.target_critic).to(agent.device)
    for p in agent.target_critic.parameters():
        p.requires_grad_(False)
    enc = [p for p in agent.encoder.parameters() if p.requires_grad]
    agent.critic_opt = torch.optim.Adam([*agent.critic.parameters(), *enc], lr=agent.config.critic_lr)
    pairs = [*zip(agent.critic.parameters(), agent.target_critic.parameters()),
             *((p, t) for p, t in zip(agent.encoder.parameters(), agent.target_encoder.parameters()) if p.requires_grad)]
    agent._online, agent._target = [p for p, _ in pairs], [t for _, t in pairs]
    return agent


def time_updates(agents: dict[str, SACAgent], buf: ReplayBuffer, reps: int, block: int = 2) -> dict[str, list[float]]:
    """Seconds per update() for each agent, alternating blocks of ``block`` updates."""
    times: dict[str, list[float]] = {k: [] for k in agents}
    batches = [buf.sample(next(iter(agents.values())).sample_size) for _ in range(block)]
    for agent in agents.values():  # warm-up
        agent.update(batches[0])
    done = 0
    while done < reps:
        for name, agent in agents.items():
            for b in batches:
                t0 = time.perf_counter()
                agent.update(b)
                times[name].append(time.perf_counter() - t0)
        done += block
    return times


def replay_numbers(reps: int = 20) -> list[tuple[str, str]]:
    buf = filled_buffer(PIXELS, 5050)
    full = ReplayBuffer(PIXELS, capacity=200_000)
    sample_ms = []
    for _ in range(reps):
        t0 = time.perf_counter()
        buf.sample(1024)
        sample_ms.append(1e3 * (time.perf_counter() - t0))
    rng = np.random.default_rng(0)
    o = {"proprio": np.zeros(18, np.float32), "images": {c: rng.integers(0, 256, (84, 84, 3), dtype=np.uint8) for c in PIXELS.cameras}}
    add_us = []
    for i in range(200):
        n = {"proprio": np.full(18, i + 1, np.float32), "images": o["images"]}
        t0 = time.perf_counter()
        buf.add(o, np.zeros(4), 0.0, n, False, i % 100 == 99)
        add_us.append(1e6 * (time.perf_counter() - t0))
        o = n
    per = full.bytes_per_transition(100)
    naive = 2 * full.frame_nbytes()  # obs and next_obs each stored in full
    return [("bytes per transition, 2×84×84 cameras + 18-d proprio, 100-step episodes", f"{per:,.0f} B"),
            ("same, storing obs and next_obs separately", f"{naive:,.0f} B"),
            ("200k-frame buffer (the default capacity), fully used", f"{full.frame_nbytes() * 200_000 / 2**30:.2f} GiB"),
            ("sample 1024 transitions (2 cameras, obs + next_obs)", f"{np.median(sample_ms):.1f} ms"),
            ("insert one step (add, 2 cameras)", f"{np.median(add_us):.0f} µs")]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--reps", type=int, default=10)
    ap.add_argument("--drq-reps", type=int, default=3)
    ap.add_argument("--skip-drq", action="store_true")
    ap.add_argument("--out-name", default="agents", help="results file stem under benchmarks/results/")
    ap.add_argument("--compare-threads", type=lambda v: [int(x) for x in v.split(",")], default=[1, 2],
                    help="thread counts for the batched-vs-loop comparison")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    OUT.mkdir(exist_ok=True)
    rows = []
    load_before = os.getloadavg()[0]

    def row(name, secs, note=""):
        med = float(np.median(secs))
        rows.append({"setting": name, "ms_per_update": round(1e3 * med, 1), "updates_per_s": round(1 / med, 2),
                     "critic_steps_per_s": round(4 / med, 1), "n": len(secs), "note": note})
        print(rows[-1], flush=True)

    state_buf = filled_buffer(STATE, 20_200)
    agents = {"batched": SACAgent(STATE, SACConfig(), seed=0),
              "loop": with_loop_critic(SACAgent(STATE, SACConfig(), seed=0)),
              "batched2": SACAgent(STATE, SACConfig(num_critics=2), seed=0)}
    t = time_updates(agents, state_buf, args.reps)
    row(f"state, 10 critics (batched ensemble), {args.threads} thread(s)", t["batched"])
    row(f"state, 10 critics (Python loop over 10 modules), {args.threads} thread(s)", t["loop"], "same weights, same run")
    row(f"state, 2 critics (batched ensemble), {args.threads} thread(s)", t["batched2"])
    speedups = {args.threads: np.median(t["loop"]) / np.median(t["batched"])}
    for threads in args.compare_threads:
        if threads == args.threads:
            continue
        torch.set_num_threads(threads)
        t = time_updates({k: agents[k] for k in ("batched", "loop")}, state_buf, args.reps)
        row(f"state, 10 critics (batched ensemble), {threads} thread(s)", t["batched"])
        row(f"state, 10 critics (Python loop over 10 modules), {threads} thread(s)", t["loop"], "same weights, same run")
        speedups[threads] = np.median(t["loop"]) / np.median(t["batched"])
        torch.set_num_threads(args.threads)
    if not args.skip_drq:
        pix_buf = filled_buffer(PIXELS, 3030)
        drq = {"fp32": SACAgent(PIXELS, SACConfig.preset("drq"), seed=0),
               "bf16": SACAgent(PIXELS, SACConfig.preset("drq", bf16=True), seed=0)}
        t = time_updates(drq, pix_buf, args.drq_reps, block=1)
        row("DrQ 84×84, 2 cameras, 10 critics, fp32", t["fp32"])
        row("DrQ 84×84, 2 cameras, 10 critics, bf16 autocast + channels_last", t["bf16"])
    replay = replay_numbers()
    with open(OUT / f"{args.out_name}.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    cpu = platform.processor() or platform.machine()
    lines = [f"`python benchmarks/agents.py --threads {args.threads} --reps {args.reps} --drq-reps {args.drq_reps}"
             f"{' --skip-drq' if args.skip_drq else ''}{'' if args.out_name == 'agents' else ' --out-name ' + args.out_name}` "
             f"(torch {torch.__version__}, {args.threads} thread(s), {os.cpu_count()}-core {cpu} CPU shared with other jobs; "
             f"medians). Load average (1 min) {load_before:.1f} at the start, {os.getloadavg()[0]:.1f} at the end: "
             "other processes were running, so absolute times are pessimistic; ratios come from the same run.", "",
             "One update = the paper's UTD-4 step (4 critic steps on slices of 256 + 1 actor/temperature step), so "
             "updates/s is also the env steps/s a synchronous UTD-4 learner sustains.", "",
             "| setting | ms / update | updates/s | critic steps/s | n |", "|---|---|---|---|---|"]
    lines += [f"| {r['setting']} | {r['ms_per_update']} | {r['updates_per_s']} | {r['critic_steps_per_s']} | {r['n']} |"
              for r in rows]
    lines += ["", "Batched ensemble vs a loop over 10 modules (full UTD-4 update), same run: "
              + ", ".join(f"**{v:.2f}×** at {k} thread(s)" for k, v in speedups.items()) + " (target ≥ 1.5×).", "",
              "## Replay buffer", "", "| | |", "|---|---|"] + [f"| {k} | {v} |" for k, v in replay]
    (OUT / f"{args.out_name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
