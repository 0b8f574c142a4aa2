"""gcr's SAC update against the lean JAX anchor (``../shared/bench/jax_sac_anchor.py``), side by side.

The paper's settings: 10 critics, batch 256, UTD 4 (4 critic steps + 1 actor/temperature step),
256x256 LayerNorm-tanh MLPs, one thread each, alone on the machine. gcr's fp32 paths (eager, as the
in-process placement runs it, and compiled, as the process learner does) and the anchor run in turns
(``--rounds``), so a change of load hits them alike; medians are reported.

    python benchmarks/learner_anchor.py --jax-python /path/to/jax-venv/bin/python

(the JAX venv: see ../shared/bench/README.md). Writes benchmarks/results/learner_anchor.md (``--out-name``).
On a CPU with bf16 units gcr's default (bf16) paths are timed too.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import re
import statistics
import subprocess
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch

from agents import STATE, filled_buffer, time_updates
from gcr.agents import SACAgent, SACConfig
from gcr.agents.speed import bf16_support
from machine import LoadGuard, add_force_arg

ROOT = Path(__file__).resolve().parent
ANCHOR = ROOT.parent.parent / "shared" / "bench" / "jax_sac_anchor.py"


def jax_ms(python: str, critics: int) -> float:
    env = {
        **os.environ,
        "OMP_NUM_THREADS": "1",
        "XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1",
    }
    out = subprocess.run([python, str(ANCHOR), str(critics)], capture_output=True, text=True, env=env, check=True)
    m = re.search(r"ms_per_update=([\d.]+)", out.stdout)
    if not m:
        raise SystemExit(f"the anchor printed no ms_per_update:\n{out.stdout}\n{out.stderr[-2000:]}")
    return float(m.group(1))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--jax-python", required=True, help="python of a venv with jax 0.4.28, flax 0.8.4, optax")
    ap.add_argument("--critics", type=int, default=10)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--reps", type=int, default=8, help="gcr updates per path per round")
    ap.add_argument("--out-name", default="learner_anchor", help="benchmarks/results/NAME.md (one per machine kind)")
    add_force_arg(ap)
    args = ap.parse_args(argv)
    if not ANCHOR.exists():
        raise SystemExit(f"{ANCHOR}: the anchor script is missing")
    torch.set_num_threads(1)
    guard = LoadGuard("learner_anchor", threads=1, force=args.force)
    buf = filled_buffer(STATE, 5000)
    base = SACConfig.preset("state", num_critics=args.critics, batch_size=256, utd=4)
    # fp32 (a CPU without bf16 units): the critic's GEMMs through torch's matmuls (MKL) or oneDNN (the default).
    paths = {
        f"gcr fp32 {how} ({lib})": dict(bf16=False, compile=how == "compiled", onednn=lib == "oneDNN")
        for how in ("eager", "compiled")
        for lib in ("MKL", "oneDNN")
    }
    if bf16_support(torch.device("cpu"))[0]:  # bf16 units: gcr's default path there (sac.bf16 resolves by the hardware)
        paths |= {"gcr bf16 eager": dict(bf16=True, compile=False), "gcr bf16 compiled": dict(bf16=True, compile=True)}
    agents = {k: SACAgent(STATE, dataclasses.replace(base, **v), seed=0) for k, v in paths.items()}
    times: dict[str, list[float]] = {k: [] for k in [*agents, "JAX anchor"]}
    for _ in range(args.rounds):
        for k, v in time_updates(agents, buf, args.reps).items():
            times[k] += [1000 * t for t in v]
        times["JAX anchor"].append(jax_ms(args.jax_python, args.critics))
    med = {k: statistics.median(v) for k, v in times.items()}
    lines = guard.header()
    cmd = "python benchmarks/learner_anchor.py " + " ".join(argv if argv is not None else sys.argv[1:])
    lines += [
        f"`{cmd.strip()}`: one UTD-4 update at the paper's settings ({args.critics} critics, batch 256, "
        "256x256 LayerNorm-tanh MLPs), one thread each, in turns; medians.",
        "",
        "| path | ms / update | anchor / path (above 1: faster than the anchor) | n |",
        "|---|---|---|---|",
    ]
    for k, v in med.items():
        lines.append(f"| {k} | {v:.1f} | {med['JAX anchor'] / v:.2f} | {len(times[k])} |")
    lines += ["", "The issue's target: at least 1.2 on both machine kinds.", ""]
    (ROOT / "results" / f"{args.out_name}.md").write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
