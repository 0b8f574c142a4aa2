"""Reward-model speed on this machine: training steps/s (batch 32, GCR SC) and single-frame latency.

    python benchmarks/reward_speed.py [--threads 2] [--encoders small_conv,resnet18,...]

Writes benchmarks/results/reward_speed.{md,csv}. Inference runs in fp32 (bf16 slows small-conv
inference on this CPU); training is measured in fp32 and with bf16 autocast + channels_last.
Each encoder at the input size it is used at: 84×84 from scratch, 224×224 for the pretrained
VIP / R3M / LIV backbones (their preprocessing resizes to 224).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from gcr.reward.encoders import bf16_autocast, build_encoder, channels_last
from gcr.reward.losses import GCRLossConfig, gcr_loss
from machine import LoadGuard, add_force_arg

OUT = Path(__file__).parent / "results"
SIZES = {"small_conv": 84, "resnet18": 84, "resnet34": 224, "resnet50": 224, "clip_rn50": 224}
#: Timed training steps per encoder (after one warm-up step): the 224-px backbones take ~10 s+ a step.
STEPS = {"small_conv": 5, "resnet18": 3}


def latency_ms(enc, size, n=20) -> float:
    frame = np.random.default_rng(0).integers(0, 255, (1, size, size, 3), dtype=np.uint8)
    enc.eval()
    with torch.inference_mode():
        for _ in range(3):
            enc.embed(frame)
        times = []
        for _ in range(n):
            t0 = time.perf_counter()
            enc.embed(frame)
            times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def train_steps_per_s(enc, size, bf16: bool, n=5, batch=32) -> float:
    enc.train()
    if bf16:
        channels_last(enc)
    opt = torch.optim.AdamW(enc.parameters(), lr=1e-4, weight_decay=1e-3)
    frames = np.random.default_rng(0).integers(0, 255, (7 * batch, size, size, 3), dtype=np.uint8)
    cfg = GCRLossConfig()

    def step():
        with bf16_autocast(bf16):
            emb = enc.embed(frames)
        chunks = torch.split(emb.float(), batch)
        loss, _ = gcr_loss(*chunks[:4], chunks[4], chunks[5], chunks[6], cfg)
        opt.zero_grad()
        loss.backward()
        opt.step()

    step()
    t0 = time.perf_counter()
    for _ in range(n):
        step()
    return n / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--encoders", default="small_conv,resnet18,resnet34,resnet50,clip_rn50")
    ap.add_argument("--latency-only", default="", help="encoders to time for inference only")
    ap.add_argument(
        "--bf16-encoders",
        default="small_conv",
        help="encoders whose training is also timed with bf16 autocast (slow without bf16 hardware)",
    )
    add_force_arg(ap)
    args = ap.parse_args()
    guard = LoadGuard("reward_speed", threads=args.threads, force=args.force)
    torch.set_num_threads(args.threads)
    OUT.mkdir(exist_ok=True)
    cmd = f"--threads {args.threads} --encoders {args.encoders}"
    cmd += f" --latency-only {args.latency_only}" if args.latency_only else ""
    lines = [
        f"`python benchmarks/reward_speed.py {cmd}` (batch 32 = 224 frames per GCR step: "
        "o_0, g, o_t, o_t+1, g, g', g_neg).",
        "",
        "| encoder | input | params | 1-frame inference (fp32, 1 thread) | train steps/s fp32 | train steps/s bf16+channels_last |",
        "|---|---|---|---|---|---|",
    ]
    names = args.encoders.split(",") + [e for e in args.latency_only.split(",") if e]
    rows = []
    for name in names:
        size = SIZES[name]
        enc = build_encoder(name, embed_dim=128, image_size=size)
        torch.set_num_threads(1)
        lat = latency_ms(enc, size)
        torch.set_num_threads(args.threads)
        if name in args.encoders.split(","):
            n = STEPS.get(name, 1)
            fp32 = train_steps_per_s(build_encoder(name, embed_dim=128, image_size=size), size, bf16=False, n=n)
            if name in args.bf16_encoders.split(","):
                bf16 = train_steps_per_s(build_encoder(name, embed_dim=128, image_size=size), size, bf16=True, n=n)
                tr = f"{fp32:.2f} | {bf16:.2f}"
            else:
                tr = f"{fp32:.2f} | –"
        else:
            tr = "– | –"
        row = (
            f"| {name} | {size}x{size} | {sum(p.numel() for p in enc.parameters()) / 1e6:.1f} M | {lat:.1f} ms | {tr} |"
        )
        print(row, flush=True)
        lines.append(row)
        rows.append(
            {
                "encoder": name,
                "input": size,
                "params_m": sum(p.numel() for p in enc.parameters()) / 1e6,
                "latency_ms_1thread": lat,
                "train_steps_per_s_fp32": tr.split(" | ")[0],
                "train_steps_per_s_bf16": tr.split(" | ")[1],
            }
        )
    lines += ["", "Target: small encoder inference ≤ 5 ms/frame."]
    (OUT / "reward_speed.md").write_text("\n".join(guard.header() + lines) + "\n")
    import csv

    with open(OUT / "reward_speed.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
