"""Environment steps/s per task and render setting, and the wrapper's overhead over the raw simulator.

    python benchmarks/env_speed.py [--tasks pick_cube,lift,square:iiwa] [--steps 20] [--image-size 84]

A task written ``task:embodiment`` runs on that arm (default: the panda). By default every task
runs, and Square on the IIWA too.

Ratios are measured in one run, with raw and wrapped stepping interleaved block by block so
that load from other processes hits both alike. Writes benchmarks/results/env_speed.{md,csv}
and a PNG of what each geometry setting looks like.
"""

from __future__ import annotations

import argparse
import csv
import time
from pathlib import Path

import numpy as np

import gcr.envs as E
from gcr.envs.pick_cube import ACTION_SCALE
from machine import LoadGuard, add_force_arg

OUT = Path(__file__).parent / "results"
DEFAULT_TASKS = ",".join([*E.TASKS, "square:iiwa"])
CONFIGS = {
    "fast, 2 cameras": {},
    "fast, 1 camera": {"cameras": ("front",)},
    "no camera": {"cameras": ()},
    "stock, 2 cameras": {"fast_render": False},
    "fast collision geoms, 2 cameras": {"geometry": "collision"},
}


def _actions(env, n, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-0.3, 0.3, (n, env.task.action_dim))


def steps_per_s(env, n: int) -> float:
    env.reset(seed=0)
    acts = _actions(env, n)
    t0 = time.perf_counter()
    for a in acts:
        env.step(a)
    return n / (time.perf_counter() - t0)


def raw_step_fn(env):
    """One step of the underlying simulator with the same settings, without the wrapper."""
    if env.task.simulator == "gym-hil":
        cams = [env._cam_ids[c] for c in env.config.cameras]
        renderer = env._renderer_for()

        def step(a):
            full = np.zeros(7)
            full[:3] = a[:3] * ACTION_SCALE
            full[6] = a[3]
            env.base.step(full)
            for cam in cams:
                renderer.update_scene(env.data, camera=cam)
                renderer.render()

        return step
    full = np.zeros(7)

    def step(a):
        full[:3] = a[:3]
        full[6] = a[-1]
        env.env.step(full)

    return step


def overhead(env, n: int, reps: int, block: int = 5) -> tuple[float, float, float]:
    """Raw vs wrapped steps/s; short alternating blocks so that both see the same machine load."""
    raw = raw_step_fn(env)
    acts = _actions(env, block)
    totals = {"raw": 0.0, "wrap": 0.0}
    for _ in range(max(1, n * reps // block)):
        for kind in ("raw", "wrap"):
            env.reset(seed=0)
            t0 = time.perf_counter()
            for a in acts:
                (raw(a) if kind == "raw" else env.step(a))
            totals[kind] += time.perf_counter() - t0
    steps = max(1, n * reps // block) * block
    return steps / totals["raw"], steps / totals["wrap"], totals["wrap"] / totals["raw"] - 1.0


def geometry_sheet(size: int) -> None:
    import imageio.v2 as imageio

    rows = []
    for task in E.TASKS:
        tiles = []
        for geometry in ("visual", "collision"):
            env = E.make(task, cameras=("front",), image_size=size, geometry=geometry)
            obs, _ = env.reset(seed=0)
            tiles.append(obs["images"]["front"])
            env.close()
        rows.append(np.concatenate(tiles, axis=1))
    imageio.imwrite(OUT / "geometry_visual_vs_collision.png", np.concatenate(rows, axis=0))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", default=DEFAULT_TASKS)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--image-size", type=int, default=84)
    ap.add_argument("--tag", default="", help="write env_speed_TAG.{md,csv} (rows for some tasks) instead")
    add_force_arg(ap)
    args = ap.parse_args()
    guard = LoadGuard("env_speed", threads=1, force=args.force)
    OUT.mkdir(exist_ok=True)
    rows = []
    for item in args.tasks.split(","):
        task, _, embodiment = item.partition(":")
        row = {"task": item}
        for label, opts in CONFIGS.items():
            env = E.make(task, image_size=args.image_size, embodiment=embodiment or "panda", **opts)
            n = max(5, args.steps // 3) if not env.config.fast_render else args.steps
            row[label] = steps_per_s(env, n)
            if label == "fast, 2 cameras":
                raw, wrapped, ovh = overhead(env, args.steps, args.reps)
                row.update({"raw sim, 2 cameras": raw, "wrapped, 2 cameras": wrapped, "wrapper overhead": ovh})
            env.close()
            print(task, label, f"{row[label]:.1f} steps/s", flush=True)
        row["fast / stock"] = row["fast, 2 cameras"] / row["stock, 2 cameras"]
        # Rendering alone: per-camera time over the physics-only step.
        physics = 1.0 / row["no camera"]
        row["render ms/camera, fast"] = 1e3 * (1.0 / row["fast, 2 cameras"] - physics) / 2
        row["render ms/camera, stock"] = 1e3 * (1.0 / row["stock, 2 cameras"] - physics) / 2
        row["render fast / stock"] = row["render ms/camera, stock"] / max(row["render ms/camera, fast"], 1e-3)
        rows.append(row)
        print(row, flush=True)
    header = guard.header()  # exits here, before any file is written, if other jobs loaded the machine
    tag = f"_{args.tag}" if args.tag else ""
    if not tag:
        geometry_sheet(args.image_size)
    cols = list(rows[0])
    with open(OUT / f"env_speed{tag}.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        w.writerows(rows)

    def fmt(c, v):
        if c == "task":
            return v
        if c == "wrapper overhead":
            return f"{100 * v:+.1f}%"
        if c in ("fast / stock", "render fast / stock"):
            return f"{v:.1f}x"
        return f"{v:.1f}"

    lines = header + [
        f"Steps/s at {args.image_size}x{args.image_size}, `python benchmarks/env_speed.py"
        + (f" --tasks {args.tasks} --tag {args.tag}" if tag else "")
        + "`.",
        "",
        "| " + " | ".join(cols) + " |",
        "|" + "---|" * len(cols),
    ]
    lines += ["| " + " | ".join(fmt(c, r[c]) for c in cols) + " |" for r in rows]
    (OUT / f"env_speed{tag}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
