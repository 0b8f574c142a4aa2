"""Seconds from ``gcr train``'s start to its first learner update, in-process: eager, compiled with a cold
compile cache, compiled with a warm one (benchmarks/results/first_update_*.md).

    python benchmarks/first_update.py --demos D [--env-steps 700]

Each run is placement.py's setting (GCR + state RLPD, pick_cube, CPU preset, lock-step 1.0) with a metrics row
every 10 env steps; ``metrics.csv`` is polled every 0.25 s for the first row with an update. Run it alone.
"""

from __future__ import annotations

import argparse
import csv
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from placement import train_cmd  # noqa: E402


def first_update(demos: Path, env_steps: int, extra: list[str], env: dict | None = None) -> tuple[float, float]:
    run = Path(tempfile.mkdtemp(prefix="gcr-first-update-")) / "run"
    cmd = train_cmd("inprocess", demos, run, env_steps, 0, ["--set", "runtime.log_every_env_steps=10", *extra])
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, env={**os.environ, **(env or {})}, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    first = None
    while proc.poll() is None:
        if first is None and (run / "metrics.csv").exists():
            with open(run / "metrics.csv", newline="") as f:
                if any(float(r.get("updates") or 0) > 0 for r in csv.DictReader(f)):
                    first = time.monotonic() - t0
        time.sleep(0.25)
    if proc.returncode != 0:
        raise SystemExit(f"gcr train failed:\n{proc.stderr.read().decode()[-2000:]}")
    return first if first is not None else float("nan"), time.monotonic() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--demos", type=Path, required=True, help="pick_cube demos (placement.py collects them)")
    ap.add_argument("--env-steps", type=int, default=700)
    args = ap.parse_args(argv)
    print("load", open("/proc/loadavg").read().strip(), flush=True)
    compiled = ["--set", "runtime.compile_inprocess=true"]
    for name, extra, env in (
        ("eager", [], None),
        ("compiled, cold cache", compiled, {"TORCHINDUCTOR_CACHE_DIR": tempfile.mkdtemp()}),
        ("compiled, warm cache", compiled, None),
    ):
        first, total = first_update(args.demos, args.env_steps, extra, env)
        print(f"{name}: first update {first:.1f} s after the start; run {total:.1f} s", flush=True)
    print("load", open("/proc/loadavg").read().strip(), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
