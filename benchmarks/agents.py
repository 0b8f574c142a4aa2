"""Agent speed on this machine: SAC updates/s at the paper's settings, each fast path against the
fp32 eager reference, the batched critic ensemble against a Python loop, DrQ, and the replay buffer.

    python benchmarks/agents.py [--threads 1] [--reps 16] [--drq-reps 3] [--device cpu|cuda] [--force]

One *update* is the paper's UTD-4 step: 4 critic steps (each with its target) on 4 slices of
256 and 1 actor + temperature step, i.e. what one env step costs the learner at UTD 4. All the
state rows run in one process, alternating short blocks so that any load hits them alike;
medians are reported. Each fast path also reports how far its losses and weights drift from the
fp32 eager reference over the same updates. The FLOPs of an update (torch's FlopCounterMode) and
this CPU's measured GEMM rate at the critic's shapes give the floor a path could reach.
Writes benchmarks/results/<out-name>.{md,csv} (agents by default); refuses when the machine is
busy (see benchmarks/machine.py).
"""

from __future__ import annotations

import argparse
import csv
import os
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
import torch

from gcr.agents import ObsSpec, ReplayBuffer, SACAgent, SACConfig
from gcr.agents.networks import LoopCritic
from machine import LoadGuard, add_force_arg

OUT = Path(__file__).parent / "results"
STATE = ObsSpec(action_dim=4, proprio_dim=18, privileged_dim=10)  # pick_cube's state
PIXELS = ObsSpec(action_dim=4, proprio_dim=18, cameras=("front", "wrist"), image_size=84)


def filled_buffer(spec: ObsSpec, frames: int, seed: int = 0) -> ReplayBuffer:
    rng = np.random.default_rng(seed)
    buf = ReplayBuffer(spec, capacity=max(frames, 2), seed=seed)
    t = 100
    while buf.num_frames + t + 1 <= frames:
        obs = {
            "proprio": rng.normal(size=(t + 1, spec.proprio_dim)).astype(np.float32),
            "images": {c: rng.integers(0, 256, (t + 1, *spec.image_shape), dtype=np.uint8) for c in spec.cameras},
        }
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
    pairs = [
        *zip(agent.critic.parameters(), agent.target_critic.parameters()),
        *((p, t) for p, t in zip(agent.encoder.parameters(), agent.target_encoder.parameters()) if p.requires_grad),
    ]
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
    o = {
        "proprio": np.zeros(18, np.float32),
        "images": {c: rng.integers(0, 256, (84, 84, 3), dtype=np.uint8) for c in PIXELS.cameras},
    }
    add_us = []
    for i in range(200):
        n = {"proprio": np.full(18, i + 1, np.float32), "images": o["images"]}
        t0 = time.perf_counter()
        buf.add(o, np.zeros(4), 0.0, n, False, i % 100 == 99)
        add_us.append(1e6 * (time.perf_counter() - t0))
        o = n
    per = full.bytes_per_transition(100)
    naive = 2 * full.frame_nbytes()  # obs and next_obs each stored in full
    return [
        ("bytes per transition, 2×84×84 cameras + 18-d proprio, 100-step episodes", f"{per:,.0f} B"),
        ("same, storing obs and next_obs separately", f"{naive:,.0f} B"),
        ("200k-frame buffer (the default capacity), fully used", f"{full.frame_nbytes() * 200_000 / 2**30:.2f} GiB"),
        ("sample 1024 transitions (2 cameras, obs + next_obs)", f"{np.median(sample_ms):.1f} ms"),
        ("insert one step (add, 2 cameras)", f"{np.median(add_us):.0f} µs"),
    ]


#: the state rows: name → SACConfig changes (paper settings otherwise)
STATE_VARIANTS = {
    "fp32 eager, plain Adam (the reference: the old path)": dict(bf16=False, compile=False, fused_optim=False),
    "fp32 eager, fused Adam": dict(bf16=False, compile=False),
    "bf16 eager": dict(bf16=True, compile=False),
    "fp32 compiled": dict(bf16=False, compile=True),
    "bf16 compiled (the default where bf16 units exist)": dict(bf16=True, compile=True),
}


def drift(ref: list[dict], got: list[dict], p_ref: torch.Tensor, p: torch.Tensor) -> str:
    """Largest relative difference of the critic / actor losses over the run, and of the weights."""
    worst = max(
        abs(g[k] - r[k]) / max(1e-3, abs(r[k])) for r, g in zip(ref, got) for k in ("critic_loss", "actor_loss")
    )
    return f"losses ≤ {worst:.1e}, weights {float((p - p_ref).norm() / p_ref.norm()):.1e}"


def weights(agent: SACAgent) -> torch.Tensor:
    return torch.cat([q.detach().flatten().float().cpu() for m in (agent.critic, agent.actor) for q in m.parameters()])


def update_flops(agent: SACAgent, batch: dict) -> float:
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        agent.update(batch)
    return float(counter.get_total_flops())


def gemm_rate(device: str, dtype: torch.dtype, reps: int = 30) -> float:
    """GFLOP/s of the critic's hidden layer, (10, 256, 256) @ (10, 256, 256), on this device."""
    x = torch.randn(10, 256, 256, device=device, dtype=dtype)
    w = torch.randn(10, 256, 256, device=device, dtype=dtype)
    for _ in range(5):
        torch.bmm(x, w)
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        torch.bmm(x, w)
        if device == "cuda":
            torch.cuda.synchronize()
        ts.append(time.perf_counter() - t0)
    return 2 * 10 * 256**3 / np.median(ts) / 1e9


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--reps", type=int, default=16)
    ap.add_argument("--drq-reps", type=int, default=3)
    ap.add_argument("--skip-drq", action="store_true")
    ap.add_argument("--device", default="cpu", help="cpu (default) or cuda")
    ap.add_argument("--out-name", default="agents", help="results file stem under benchmarks/results/")
    add_force_arg(ap)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    guard = LoadGuard(args.out_name, threads=args.threads, force=args.force)
    OUT.mkdir(exist_ok=True)
    dev = args.device
    rows = []

    def row(name, secs, note=""):
        med = float(np.median(secs))
        rows.append(
            {
                "setting": name,
                "ms_per_update": round(1e3 * med, 1),
                "updates_per_s": round(1 / med, 2),
                "critic_steps_per_s": round(4 / med, 1),
                "n": len(secs),
                "note": note,
            }
        )
        print(rows[-1], flush=True)

    state_buf = filled_buffer(STATE, 20_200)
    agents = {k: SACAgent(STATE, SACConfig(**v), device=dev, seed=0) for k, v in STATE_VARIANTS.items()}
    agents["fp32 eager, Python loop over 10 critic modules"] = with_loop_critic(
        SACAgent(STATE, SACConfig(bf16=False, compile=False), device=dev, seed=0)
    )
    agents["CPU preset: 2 critics, batch 128, default path"] = SACAgent(
        STATE, SACConfig(num_critics=2, batch_size=128), device=dev, seed=0
    )
    # Numerics: the same 8 updates from the same weights, each path against the reference.
    check = [state_buf.sample(1024) for _ in range(8)]
    ref_name = next(iter(STATE_VARIANTS))
    runs = {}
    for name in STATE_VARIANTS:
        a = SACAgent(STATE, SACConfig(**STATE_VARIANTS[name]), device=dev, seed=1)
        t0 = time.time()
        infos = [a.update(b) for b in check]
        runs[name] = (infos, weights(a), time.time() - t0)
    notes = {
        name: drift(runs[ref_name][0], infos, runs[ref_name][1], w)
        + (f"; first update {secs:.0f} s (compiling)" if STATE_VARIANTS[name].get("compile") else "")
        for name, (infos, w, secs) in runs.items()
        if name != ref_name
    }
    t = time_updates(agents, state_buf, args.reps)
    for name, secs in t.items():
        row(f"state, 10 critics: {name}" if "preset" not in name else f"state, {name}", secs, notes.get(name, ""))
    flops = update_flops(agents[ref_name], state_buf.sample(1024))
    rate32, rate16 = gemm_rate(dev, torch.float32), gemm_rate(dev, torch.bfloat16)
    drq_rows = []
    if not args.skip_drq:
        pix_buf = filled_buffer(PIXELS, 3030)
        drq = {
            "fp32 eager": SACAgent(PIXELS, SACConfig.preset("drq", bf16=False, compile=False), device=dev, seed=0),
            "bf16 eager + channels_last": SACAgent(
                PIXELS, SACConfig.preset("drq", bf16=True, compile=False), device=dev, seed=0
            ),
            "bf16 compiled (the default where bf16 units exist)": SACAgent(
                PIXELS, SACConfig.preset("drq", bf16=True, compile=True), device=dev, seed=0
            ),
        }
        t = time_updates(drq, pix_buf, args.drq_reps, block=1)
        for name, secs in t.items():
            row(f"DrQ 84×84, 2 cameras, 10 critics: {name}", secs)
            drq_rows.append(rows[-1])
    replay = replay_numbers()
    header = guard.header()  # exits here, before any file is written, if other jobs loaded the machine
    with open(OUT / f"{args.out_name}.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    by = {r["setting"]: r for r in rows}
    ref_ms = by[f"state, 10 critics: {ref_name}"]["ms_per_update"]
    best = min((r for r in rows if r["setting"].startswith("state, 10")), key=lambda r: r["ms_per_update"])
    lines = header + [
        f"`python benchmarks/agents.py --threads {args.threads} --reps {args.reps} --drq-reps {args.drq_reps}"
        f"{' --skip-drq' if args.skip_drq else ''}{' --device ' + dev if dev != 'cpu' else ''}"
        f"{'' if args.out_name == 'agents' else ' --out-name ' + args.out_name}` "
        f"({args.threads} thread(s), device {dev}; medians of alternating blocks).",
        "",
        "One update = the paper's UTD-4 step (4 critic steps on slices of 256 + 1 actor/temperature step) with "
        "10 critics (target min over 2), 256×256 LayerNorm-tanh MLPs: updates/s is also the env steps/s a "
        'synchronous UTD-4 learner sustains. "drift" is the largest relative difference from the fp32 eager '
        "reference over the same 8 updates from the same weights.",
        "",
        "| setting | ms / update | updates/s | critic steps/s | n | vs reference | drift from fp32 |",
        "|---|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {r['setting']} | {r['ms_per_update']} | {r['updates_per_s']} | {r['critic_steps_per_s']} | {r['n']} | "
        f"{ref_ms / r['ms_per_update']:.2f}× | {r['note']} |"
        if r["setting"].startswith("state")
        else f"| {r['setting']} | {r['ms_per_update']} | {r['updates_per_s']} | {r['critic_steps_per_s']} | {r['n']} | | |"
        for r in rows
    ]
    lines += [
        "",
        f"**The floor.** One update is {flops / 1e9:.2f} GFLOP (FlopCounterMode, forward + backward). This "
        f"{dev.upper()} runs the critic's (10, 256, 256) batched GEMM at {rate32:.0f} GFLOP/s in fp32 and "
        f"{rate16:.0f} in bf16 on {args.threads} thread(s), so the GEMMs alone need ≥ {flops / rate32 / 1e6:.0f} ms "
        f"in fp32 and ≥ {flops / rate16 / 1e6:.0f} ms in bf16. The fastest path ({best['setting'].split(': ')[-1]}) "
        f"takes {best['ms_per_update']} ms: the rest is elementwise work (LayerNorm, tanh, Adam, the soft target "
        "update) over activations larger than the L2 cache.",
        "",
        "## Replay buffer",
        "",
        "| | |",
        "|---|---|",
    ] + [f"| {k} | {v} |" for k, v in replay]
    (OUT / f"{args.out_name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
