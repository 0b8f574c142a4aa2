"""``env.geometry=lean`` against ``visual``: pick_cube's env step, and the placement benchmark's in-process run.

    python benchmarks/render_geometry.py [--steps 150] [--env-steps 1000] [--rounds 2]

1. The env step of the CPU preset (front camera, 48 px) and of ``fig5_pick_cube_crop``'s cells (128 px render,
   crop, 84 px), one process, visual and lean alternating; each also hashes its proprio and object state, which
   must be equal (lean draws a simplified copy of the meshes; the physics is untouched).
2. The placement benchmark's run (GCR + state RLPD on pick_cube, CPU preset, lock-step 1.0, reward learner at
   0.2 steps per env step, in-process) with each geometry, on demos collected with that geometry, alternating.

Writes benchmarks/results/render_geometry_<cpu>.md; refuses on a busy machine (benchmarks/machine.py).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from machine import LoadGuard, add_force_arg
from placement import one_run

OUT = Path(__file__).parent / "results"
ENVS = {
    "CPU preset (48 px)": {"cameras": ("front",), "image_size": 48},
    "fig5 cells (128 px, crop, 84 px)": {
        "cameras": ("front",),
        "image_size": 84,
        "render_size": 128,
        "crops": {"front": (36, 28, 76, 76)},
    },
}


def child(env_name: str, geometry: str, steps: int) -> None:
    """Step the env ``steps`` times after a warm-up; print ms per step and a hash of the physics state."""
    import numpy as np
    import torch

    from gcr.envs import make
    from gcr.runtime.supervisor import cap_threads

    torch.set_num_threads(1)
    cap_threads(1)
    env = make("pick_cube", geometry=geometry, seed=0, **ENVS[env_name])
    actions = np.random.default_rng(0).uniform(-1, 1, (steps + 10, env.task.action_dim)).astype(np.float32)
    env.reset(seed=0)
    digest, t0 = hashlib.sha256(), 0.0
    for i, a in enumerate(actions):
        if i == 10:  # the first steps build the renderer (and, for lean, the simplified meshes)
            t0 = time.perf_counter()
        obs, _, terminated, truncated, _ = env.step(a)
        digest.update(obs["proprio"].tobytes() + obs["privileged"].tobytes())
        if terminated or truncated:
            env.reset(seed=i)
    print(json.dumps({"ms": (time.perf_counter() - t0) / steps * 1e3, "hash": digest.hexdigest()[:16]}), flush=True)


def _step_round(env_name: str, geometry: str, steps: int) -> dict:
    cmd = [sys.executable, __file__, "--child", env_name, geometry, "--steps", str(steps)]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise SystemExit(f"env step ({env_name}, {geometry}) failed:\n{res.stderr[-2000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def _demos(work: Path, geometry: str) -> Path:
    from gcr.data.collect import CollectConfig, collect
    from gcr.envs import EnvConfig

    path = work / f"pick_cube_48_{geometry}.hdf5"
    env = EnvConfig(image_size=48, cameras=("front",), seed=0, geometry=geometry)
    collect(CollectConfig(task="pick_cube", expert=5, near_miss=2, seed=0, env=env), str(path), progress=False)
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=150, help="env steps per env-step round")
    ap.add_argument("--env-steps", type=int, default=1000, help="budget of each training run")
    ap.add_argument("--rounds", type=int, default=2, help="visual/lean pairs, alternating")
    ap.add_argument("--child", nargs=2, metavar=("ENV", "GEOMETRY"), help=argparse.SUPPRESS)
    ap.add_argument("--out", type=Path, default=None)
    add_force_arg(ap)
    args = ap.parse_args(argv)
    if args.child:
        child(args.child[0], args.child[1], args.steps)
        return 0
    guard = LoadGuard("render_geometry", threads=4, force=args.force)  # the roles and the renderer's threads
    order = ("visual", "lean")
    steps: dict[tuple[str, str], list[dict]] = {}
    for r in range(args.rounds):
        for env_name in ENVS:
            for g in order if r % 2 == 0 else order[::-1]:
                steps.setdefault((env_name, g), []).append(_step_round(env_name, g, args.steps))
                print(f"round {r + 1} {env_name} {g}: {steps[env_name, g][-1]['ms']:.1f} ms/step", flush=True)
    runs: dict[str, list[dict]] = {g: [] for g in order}
    with tempfile.TemporaryDirectory(prefix="gcr_geometry_") as tmp:
        work = Path(tmp)
        demos = {g: _demos(work, g) for g in order}
        for r in range(args.rounds):
            for g in order if r % 2 == 0 else order[::-1]:
                row = one_run("inprocess", demos[g], work, args.env_steps, 0, ["--set", f"env.geometry={g}"])
                runs[g].append(row)
                print(f"round {r + 1} training {g}: {row['env_steps_per_s']} env steps/s", flush=True)
    lines = guard.header() + [
        f"`python benchmarks/render_geometry.py --steps {args.steps} --env-steps {args.env_steps} --rounds "
        f"{args.rounds}`: `env.geometry` lean (pick_cube's meshes simplified to about a tenth of their faces, "
        "for drawing only) against visual, in alternating order.",
        "",
        "## The env step (one process, one thread)",
        "",
        "| env | visual, ms per step | lean, ms per step | speed-up | physics the same |",
        "|---|---|---|---|---|",
    ]
    for env_name in ENVS:
        v, lean = steps[env_name, "visual"], steps[env_name, "lean"]
        mv, ml = statistics.median(x["ms"] for x in v), statistics.median(x["ms"] for x in lean)
        same = len({x["hash"] for x in v + lean}) == 1
        vs, ls = (", ".join(f"{x['ms']:.1f}" for x in xs) for xs in (v, lean))
        lines.append(f"| {env_name} | {vs} | {ls} | {mv / ml:.2f}x | {'yes' if same else '**no**'} |")
    lines += [
        "",
        f"## Training in-process ({args.env_steps:,} env steps, GCR + state RLPD, CPU preset, lock-step 1.0)",
        "",
        "| geometry | env steps/s (training) | env steps/s (from the first update) | first update at s | wall s |",
        "|---|---|---|---|---|",
    ]
    for g in order:
        for row in runs[g]:
            lines.append(
                f"| {g} | {row['env_steps_per_s']} | {row['rl_env_steps_per_s']} | {row['first_update_s']} "
                f"| {row['wall_s']} |"
            )
    med = {g: statistics.median(r["env_steps_per_s"] for r in runs[g]) for g in order}
    lines += ["", f"Lean trains at **{med['lean'] / med['visual']:.2f}x** the env steps/s of visual (medians)."]
    out = args.out or OUT / f"render_geometry_{guard.start['cpu'].split()[0].lower()}.md"
    out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines[-1:]))
    same_all = all(len({x["hash"] for x in steps[e, "visual"] + steps[e, "lean"]}) == 1 for e in ENVS)
    return 0 if same_all else 1


if __name__ == "__main__":
    raise SystemExit(main())
