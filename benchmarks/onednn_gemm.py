"""fp32 GEMMs of the critic ensemble: torch's matmuls (MKL) against oneDNN, one thread, side by side.

The products of one UTD-4 update at the paper's settings (10 critics, batch 256, 256x256 hidden
layers): the hidden layer's forward (E, B, 256) @ (E, 256, 256) and its two backward products, as
torch's batched matmul runs them and as ``gcr::onednn_bmm`` (``gcr.agents.speed``) does, plus a
single 256^3 product through ``torch.mm``. MKL decides its code path by the CPU's vendor; on an
AMD CPU it does not use AVX-512, which oneDNN does.

    python benchmarks/onednn_gemm.py [--rounds 5] [--out-name onednn_gemm]

Writes benchmarks/results/NAME.md. Refuses to run on a loaded machine (``--force`` records it anyway).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch

from gcr.agents.speed import onednn_bmm
from machine import LoadGuard, add_force_arg

ROOT = Path(__file__).resolve().parent


def _ms(fn, reps: int) -> float:
    fn()
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return 1000 * statistics.median(ts)


def cases(e: int, b: int, h: int) -> dict[str, tuple[float, object, object]]:
    """name → (GFLOP, torch's way, oneDNN's way)."""
    x, w, g = torch.randn(e, b, h), torch.randn(e, h, h), torch.randn(e, b, h)
    a, m = torch.randn(h, h), torch.randn(h, h)
    fl = 2 * e * b * h * h / 1e9
    return {
        "forward x @ W": (fl, lambda: torch.bmm(x, w), lambda: onednn_bmm(x, w)),
        "grad x: g @ W^T": (fl, lambda: torch.bmm(g, w.transpose(1, 2)), lambda: onednn_bmm(g, w.transpose(1, 2))),
        "grad W: x^T @ g": (fl, lambda: torch.bmm(x.transpose(1, 2), g), lambda: onednn_bmm(x.transpose(1, 2), g)),
        f"one {h}^3 product": (2 * h**3 / 1e9, lambda: a @ m, lambda: onednn_bmm(a[None], m[None])),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--reps", type=int, default=20)
    ap.add_argument("--critics", type=int, default=10)
    ap.add_argument("--out-name", default="onednn_gemm")
    add_force_arg(ap)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    guard = LoadGuard("onednn_gemm", threads=1, force=args.force)
    runs = cases(args.critics, 256, 256)
    times: dict[str, dict[str, list[float]]] = {k: {"torch": [], "oneDNN": []} for k in runs}
    for _ in range(args.rounds):  # in turns, so that a change of load hits both alike
        for name, (_, ours, theirs) in runs.items():
            times[name]["torch"].append(_ms(ours, args.reps))
            times[name]["oneDNN"].append(_ms(theirs, args.reps))
    lines = guard.header()
    lines += [
        f"`python benchmarks/onednn_gemm.py --rounds {args.rounds}`: fp32, one thread, {args.critics} critics, batch "
        "256, 256x256 layers; medians of the rounds' medians.",
        "",
        "| product | torch (MKL) ms | GFLOP/s | oneDNN ms | GFLOP/s | oneDNN / torch speed |",
        "|---|---|---|---|---|---|",
    ]
    for name, (gflop, _, _) in runs.items():
        t, o = statistics.median(times[name]["torch"]), statistics.median(times[name]["oneDNN"])
        lines.append(f"| {name} | {t:.2f} | {gflop / t * 1e3:.0f} | {o:.2f} | {gflop / o * 1e3:.0f} | {t / o:.2f}x |")
    (ROOT / "results" / f"{args.out_name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
