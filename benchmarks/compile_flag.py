"""Why a torch.compile beside other torch work changed what that work computed: the reward model's pre-training
on its own, and beside a thread that compiles (or only holds torch.compile's process-wide "compiling" flag).

    python benchmarks/compile_flag.py --demos D [--steps 100] [--modes alone flag dynamo alone]

Prints a digest of the reward model's weights after ``--steps`` pre-training steps in each mode, each in a fresh
process. ``alone`` repeats exactly; ``flag`` (a thread entering ``torch.compiler._compile_session_context()``
over and over, nothing else) and ``dynamo`` (a thread compiling a one-line function with the eager backend) do
not: while torch.compile works, ``torch.compiler.is_compiling()`` is true in every thread, and torch.optim's
AdamW then takes other code paths (its step count as a tensor, not a float). See compiled_determinism.md.
"""

from __future__ import annotations

import argparse
import hashlib
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path


def one(mode: str, demos: str, steps: int, work: Path) -> str:
    import torch

    from gcr.config import TrainConfig
    from gcr.runtime.inprocess import InProcessRun
    from gcr.runtime.run import create_run

    cfg = TrainConfig.preset(
        "pick_cube", cpu=True, reward="gcr", agent="rlpd", demos=demos, videos=(demos,),
        reward_model={"pretrain_steps": steps, "bf16": False}, runtime={"placement": "inprocess"},
    )  # fmt: skip
    run = InProcessRun(create_run(work / f"run-{mode}-{time.time_ns()}", cfg), progress=False)
    run._build()
    stop = threading.Event()

    def hold_flag():
        while not stop.is_set():
            with torch.compiler._compile_session_context():
                time.sleep(0.003)
            time.sleep(0.003)

    def compile_loop():
        i = 0
        while not stop.is_set():
            i += 1
            torch.compile(lambda x, k=i: (x * k).sin().sum(), backend="eager", dynamic=False)(torch.ones(8))
            torch._dynamo.reset()

    if mode != "alone":
        threading.Thread(target={"flag": hold_flag, "dynamo": compile_loop}[mode], daemon=True).start()
    run.reward.pretrain()
    stop.set()
    h = hashlib.sha256()
    for _, v in sorted(run.reward.trainer.model.state_dict().items()):
        h.update(v.detach().float().contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--demos", required=True, help="an HDF5 dataset of pick_cube episodes (gcr collect)")
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--modes", nargs="+", default=["alone", "flag", "dynamo", "alone"])
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        print(one(args.child, args.demos, args.steps, Path(tempfile.mkdtemp())))
        return 0
    for mode in args.modes:
        cmd = [sys.executable, __file__, "--demos", args.demos, "--steps", str(args.steps), "--child", mode]
        out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout.strip().splitlines()[-1]
        print(f"{mode:7s} {out}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
