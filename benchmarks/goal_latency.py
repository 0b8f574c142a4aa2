"""Goal-classifier latency: wall time of one ``classify`` call per plug-in, at batch 1 and batch 8.

    python benchmarks/goal_latency.py [--image-size 84] [--calls 20] [--threads 1]
        [--detector-path DIR --sam-path DIR] [--classifier-path DIR] [--vlm-url URL --vlm-model M]

Without paths it times tiny random stand-ins (``gcr.goals.testing``): a ~130k-parameter
Grounding DINO + a tiny SAM, a small-conv classifier trained for a few steps on random frames, and
the vlm plug-in against a local stub server, so the numbers are the plug-ins' own overhead (image
encoding, pre/post-processing, HTTP) rather than the real models'. Pass real folders / a real
endpoint to time those. Writes benchmarks/results/goal_latency.md unless --no-write; refuses to
write under load (see machine.LoadGuard).

The actor sends up to 64 steps per request and waits ``actor.goal_timeout_s`` (2 s) for the answer;
it halves a batch that timed out, so only a plug-in slower than that per single step needs it raised.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from machine import LoadGuard, add_force_arg

OUT = Path(__file__).parent / "results"


def steps(n: int, size: int, seed: int = 0) -> list[dict]:
    rng = np.random.default_rng(seed)
    return [
        {
            "images": {"front": rng.integers(0, 255, (size, size, 3), dtype=np.uint8)},
            "proprio": None,
            "sim_success": None,
            "episode": 0,
            "t": t,
        }
        for t in range(n)
    ]


def time_calls(clf, batch: int, size: int, calls: int) -> tuple[float, float]:
    """Median and max ms per classify call (after 2 warm-up calls), each call on new frames
    (the plug-ins remember answers to steps they have seen)."""
    for seed in range(2):
        clf.classify(steps(batch, size, seed=10_000 + seed))
    times = []
    for seed in range(calls):
        queries = steps(batch, size, seed)
        t0 = time.perf_counter()
        clf.classify(queries)
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times)), 1e3 * float(np.max(times))


def tiny_classifier(folder: Path, size: int) -> Path:
    from gcr.data.episode import Episode
    from gcr.data.hdf5 import DatasetWriter
    from gcr.goals.classifier import GoalTrainConfig, train_success_classifier

    rng = np.random.default_rng(0)
    data = folder / "frames.hdf5"
    with DatasetWriter(data, task="bench") as w:
        for i in range(4):
            flags = np.arange(8) >= (4 if i % 2 == 0 else 99)
            w.add(
                Episode(
                    images={"front": rng.integers(0, 255, (9, size, size, 3), dtype=np.uint8)},
                    task="bench",
                    kind="expert",
                    success=bool(flags.any()),
                    proprio=np.zeros((9, 2), np.float32),
                    actions=np.zeros((8, 2), np.float32),
                    rewards=flags.astype(np.float32),
                    step_success=flags,
                )
            )
    train_success_classifier([data], folder / "clf", GoalTrainConfig(steps=2, batch_size=4, val_fraction=0.0))
    return folder / "clf"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--image-size", type=int, default=84)
    ap.add_argument("--calls", type=int, default=20, help="timed calls per plug-in and batch size")
    ap.add_argument("--batches", default="1,8", help="batch sizes (steps per classify call)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--plugins", default="detector,vlm,classifier")
    ap.add_argument("--detector-path"), ap.add_argument("--sam-path")
    ap.add_argument("--classifier-path")
    ap.add_argument("--vlm-url"), ap.add_argument("--vlm-model", default="gpt-4o"), ap.add_argument("--vlm-key-env")
    ap.add_argument("--no-write", action="store_true", help="print only; write no results file")
    add_force_arg(ap)
    args = ap.parse_args()
    guard = LoadGuard(
        "goal_latency", threads=args.threads, force=args.force or args.no_write, enforce=not args.no_write
    )
    torch.set_num_threads(args.threads)
    from gcr.goals.base import load_classifier
    from gcr.goals.testing import StubChatServer, save_tiny_grounding_dino, save_tiny_sam

    size, batches = args.image_size, [int(b) for b in args.batches.split(",")]
    rows, stub = [], None
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        plugins = {}
        for name in args.plugins.split(","):
            if name == "detector":
                tiny = not args.detector_path
                gd = args.detector_path or save_tiny_grounding_dino(tmp / "gdino")
                sam = args.sam_path or (save_tiny_sam(tmp / "sam") if tiny else None)
                opts = {"detector_path": str(gd), "prompt": "a cube", "box_threshold": 0.0 if tiny else 0.35}
                if sam:
                    opts["sam_path"] = str(sam)
                plugins["detector (tiny random)" if tiny else f"detector ({Path(gd).name})"] = ("detector", opts)
            elif name == "vlm":
                if args.vlm_url:
                    opts = {"url": args.vlm_url, "model": args.vlm_model, "api_key_env": args.vlm_key_env}
                    label = f"vlm ({args.vlm_model} at {args.vlm_url})"
                else:
                    stub = StubChatServer()
                    opts, label = {"url": stub.url("yes")}, "vlm (local stub)"
                plugins[label] = ("vlm", {**opts, "max_calls_per_s": 0})
            elif name == "classifier":
                path = args.classifier_path or tiny_classifier(tmp, size)
                plugins["classifier" + ("" if args.classifier_path else " (small conv, 2 training steps)")] = (
                    "classifier",
                    {"path": str(path)},
                )
        try:
            for label, (name, opts) in plugins.items():
                clf = load_classifier(name, "bench", opts)
                for b in batches:
                    med, worst = time_calls(clf, b, size, args.calls)
                    rows.append((label, b, med, worst))
                    print(
                        f"{label}: batch {b}: {med:.1f} ms per call ({med / b:.1f} ms per step), max {worst:.1f}",
                        flush=True,
                    )
        finally:
            if stub is not None:
                stub.close()
    lines = [
        f"`python benchmarks/goal_latency.py --image-size {size} --calls {args.calls} --threads {args.threads}` "
        f"({size}×{size} frames, CPU, {args.threads} torch thread(s)); median of {args.calls} calls after 2 "
        "warm-up calls.",
        "",
        "| plug-in | steps per call | ms per call (median) | ms per step | max ms |",
        "|---|---|---|---|---|",
    ]
    lines += [f"| {label} | {b} | {med:.1f} | {med / b:.1f} | {worst:.1f} |" for label, b, med, worst in rows]
    print("\n".join(lines))
    if not args.no_write:
        OUT.mkdir(exist_ok=True)
        (OUT / "goal_latency.md").write_text("\n".join(guard.header() + lines) + "\n")


if __name__ == "__main__":
    main()
