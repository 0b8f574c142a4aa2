"""pick_cube's env step with numpy's BLAS capped at one thread (what roles and in-process runs do through
``gcr.runtime.supervisor.cap_threads``) against uncapped, with ``--procs`` copies stepping at once, as the
experiment grid's ``--jobs 2`` cells do on two cores (benchmarks/results/blas_threads_*.md).

    python benchmarks/blas_threads.py [--procs 2] [--busy 1] [--steps 150] [--rounds 2]

Each copy steps the env of ``fig5_pick_cube_crop``'s cells (the front camera rendered at 128 px, cropped,
resized to 84 px) with fixed random actions, beside ``--busy`` threads of its own that multiply torch matrices
on one torch thread the whole time, as an in-process cell's learner and reward threads do beside its actor;
capped and uncapped rounds alternate. Every copy also hashes its
observations: the capped and uncapped hashes must be equal (the cap changes the speed, not the results).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

from machine import LoadGuard, add_force_arg

OUT = Path(__file__).parent / "results"
CELL_ENV = {"cameras": ("front",), "image_size": 84, "render_size": 128, "crops": {"front": (36, 28, 76, 76)}}


def _busy(stop) -> None:
    """A learner stand-in: torch matmuls (the GIL released) until ``stop`` is set."""
    import torch

    a = torch.randn(256, 256)
    while not stop.is_set():
        a = torch.tanh(a @ a.T / 256.0)


def child(capped: bool, steps: int, busy: int) -> None:
    """Step the env ``steps`` times after a warm-up; print one JSON line (ms per step, observation hash)."""
    import threading

    import numpy as np
    import torch

    from gcr.envs import make

    torch.set_num_threads(1)
    if capped:
        from gcr.runtime.supervisor import cap_threads

        cap_threads(1)
    stop = threading.Event()
    workers = [threading.Thread(target=_busy, args=(stop,)) for _ in range(busy)]
    for w in workers:
        w.start()
    env = make("pick_cube", **CELL_ENV)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (steps + 20, env.task.action_dim)).astype(np.float32)
    env.reset(seed=0)
    digest = hashlib.sha256()
    t0 = 0.0
    for i, a in enumerate(actions):
        if i == 20:  # the first steps build the renderer
            t0 = time.perf_counter()
        obs, _, terminated, truncated, _ = env.step(a)
        digest.update(obs["images"]["front"].tobytes())
        digest.update(obs["privileged"].tobytes())
        if terminated or truncated:
            env.reset(seed=i)
    ms = (time.perf_counter() - t0) / steps * 1e3
    stop.set()
    for w in workers:  # a thread still in torch at interpreter exit aborts the process
        w.join()
    print(json.dumps({"ms": ms, "hash": digest.hexdigest()[:16]}), flush=True)


def round_of(capped: bool, procs: int, steps: int, busy: int) -> list[dict]:
    """``procs`` copies at once; their JSON lines."""
    cmd = [sys.executable, __file__, "--child", "capped" if capped else "uncapped", "--steps", str(steps)]
    cmd += ["--busy", str(busy)]
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    env.pop("OPENBLAS_NUM_THREADS", None)
    running = [subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL) for _ in range(procs)]
    out = []
    for p in running:
        text, _ = p.communicate()
        if p.returncode != 0:
            raise SystemExit(f"a benchmark copy failed (exit {p.returncode})")
        out.append(json.loads(text.decode().strip().splitlines()[-1]))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--procs", type=int, default=2, help="copies stepping at once (the grid's --jobs)")
    ap.add_argument("--busy", type=int, default=1, help="busy torch threads beside each copy's env (a learner)")
    ap.add_argument("--steps", type=int, default=150)
    ap.add_argument("--rounds", type=int, default=2, help="capped/uncapped pairs, alternating")
    ap.add_argument("--child", choices=("capped", "uncapped"), help=argparse.SUPPRESS)
    ap.add_argument("--out", type=Path, default=None)
    add_force_arg(ap)
    args = ap.parse_args(argv)
    if args.child:
        child(args.child == "capped", args.steps, args.busy)
        return 0
    # Its own threads: each copy's env thread and busy threads, plus the renderer's and OpenBLAS's helpers.
    guard = LoadGuard("blas_threads", threads=args.procs * (2 + args.busy), force=args.force)
    ms: dict[str, list[float]] = {"uncapped": [], "capped": []}
    hashes: dict[str, set[str]] = {"uncapped": set(), "capped": set()}
    for r in range(args.rounds):
        for name in ("uncapped", "capped"):
            rows = round_of(name == "capped", args.procs, args.steps, args.busy)
            ms[name] += [row["ms"] for row in rows]
            hashes[name] |= {row["hash"] for row in rows}
            print(f"round {r + 1} {name}: " + ", ".join(f"{row['ms']:.1f}" for row in rows) + " ms/step", flush=True)
    same = hashes["uncapped"] == hashes["capped"] and len(hashes["capped"]) == 1
    med = {k: statistics.median(v) for k, v in ms.items()}
    lines = guard.header() + [
        f"`python benchmarks/blas_threads.py --procs {args.procs} --busy {args.busy} --steps {args.steps} "
        f"--rounds {args.rounds}`: pick_cube's env step as `fig5_pick_cube_crop`'s cells take it (front camera, "
        f"128 px render, crop, 84 px), {args.procs} copies at once, each beside {args.busy} busy torch thread(s) of "
        f"its own, {args.rounds} alternating rounds each.",
        "",
        "| numpy's BLAS | ms per env step, every copy | median | observation hash |",
        "|---|---|---|---|",
    ]
    for name, label in (("uncapped", "uncapped (OpenBLAS's own 2 threads)"), ("capped", "capped at 1 (`cap_threads`)")):
        lines.append(
            f"| {label} | {', '.join(f'{v:.1f}' for v in ms[name])} | {med[name]:.1f} | {', '.join(sorted(hashes[name]))} |"
        )
    lines += [
        "",
        f"Capped is **{med['uncapped'] / med['capped']:.2f}x** as fast; the observations are "
        + ("the same bit for bit." if same else "**not** the same (see the hashes)."),
    ]
    out = args.out or OUT / f"blas_threads_{guard.start['cpu'].split()[0].lower()}.md"
    out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines[-3:]))
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
