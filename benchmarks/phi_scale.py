"""Can the CPU-scale reward see the task? Φ along held-out episodes for each recipe tried, with the gates.

    python benchmarks/phi_scale.py                 # every setting not yet in results/phi_scale.csv
    python benchmarks/phi_scale.py --redo          # all of them again

Each setting (task, image size, camera crop, training videos, random shift, pre-training steps, seed)
trains GCR (SC) from scratch (small conv, alpha 0.95, as a run's pre-training does) on expert videos +
near-misses (seed 0; 5 + 3 unless the row says otherwise)
and scores held-out episodes: 10 experts + 6 near-misses (seed 7000), collected with the same
camera settings. Reported on the held-out successes: the median Φ at the first and last frame, the
median rise (what delta shaping pays over a successful episode, ÷ 10) and the median Spearman(Φ, t);
and the ROC AUC of the final frame's Φ, successes against near-misses. The gates (issue 24): rise
≥ 0.3, Spearman ≥ 0.8, AUC ≥ 0.9. A crop is (top, left, height, width) in pixels of a 128 px render
(gcr.envs.crop), around where the object and the gripper move. Rows are appended to
results/phi_scale.csv as they finish, so a stopped run resumes at the setting it was on; data and
models are kept under --work and reused.
"""

from __future__ import annotations

import argparse
import csv
import os
import statistics
import subprocess
import time
from pathlib import Path

import numpy as np

from gcr.reward.diagnostics import episodes_from, roc_auc, spearman
from gcr.reward.methods import load_reward_model
from machine import cpu_model

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
#: Where the object and gripper move in the front camera's 128 px render (measured over 12 expert
#: episodes each: the pixels that change), as (top, left, height, width).
CROPS = {"pick_cube": (36, 28, 76, 76), "lift": (16, 28, 64, 64)}
# (task, image px, cropped, pre-training steps, seed[, training videos "E+N", random-shift px, precision])
SETTINGS = [
    ("pick_cube", 48, False, 300, 0),
    ("pick_cube", 48, False, 1500, 0),
    ("pick_cube", 48, True, 1500, 0),
    ("pick_cube", 64, True, 1500, 0),
    ("pick_cube", 48, True, 3000, 0),
    # On its 5 + 3 training episodes the 48 px crop model is perfect (Φ 0.1 → 1.0 on successes,
    # → 0.01 on near-misses) and on held-out ones it is not: it memorises. More videos (Fig. 5 has
    # 20) and DrQ's random shift are the levers against that.
    ("pick_cube", 48, True, 1500, 0, "20+5"),
    ("pick_cube", 48, True, 1500, 0, "5+3", 2),
    ("pick_cube", 48, True, 3000, 0, "20+5", 2),
    ("lift", 48, False, 1500, 0),
    ("lift", 48, True, 1500, 0),
    ("lift", 64, True, 1500, 0),
    # The shift makes the final frame a clean detector (AUC 1.0) but flattens Φ along successes at 1;
    # without it, 64 px with the crop rose most (0.42). 64 px with more videos:
    ("pick_cube", 64, True, 1500, 0, "20+5"),
    # More pixels for the cube (84 px, the paper's size), and a 1 px shift: between none (memorises)
    # and 2 px (a goal detector, flat along successes).
    ("pick_cube", 84, True, 1500, 0),
    ("pick_cube", 64, True, 1500, 0, "5+3", 1),
    # The lift recipe of the grids with the reward model trained in bf16 (autocast + channels_last), the
    # default since, where the CPU has bf16 units: do its gates still hold? (Earlier rows: fp32.)
    ("lift", 48, True, 1500, 0, "5+3", 0, "bf16"),
    # Model-free pick_cube (Fig. 5) learns with the oracle (pilot_model_free: 50% of 20 at 8,600 env steps):
    # its reward sees Fig. 5's 20 videos. The crop at 64 and 84 px with 20 + 5, in bf16 as the grids train:
    ("pick_cube", 64, True, 1500, 0, "20+5", 0, "bf16"),
    ("pick_cube", 84, True, 1500, 0, "20+5", 0, "bf16"),
    # 84 px passes the Spearman gate but not the AUC one: its near-misses also end high (Φ 0.91). GCR's
    # contrastive term pushes failures' frames from the goal, so give it as many near-misses as experts:
    ("pick_cube", 84, True, 1500, 0, "20+20", 0, "bf16"),
]
GATES = {"rise": 0.3, "spearman": 0.8, "auc": 0.9}
FIELDS = [
    "task",
    "image_px",
    "crop",
    "steps",
    "seed",
    "train_videos",
    "shift_px",
    "precision",
    "phi_start_success",
    "phi_end_success",
    "rise_success",
    "spearman_success",
    "rise_near_miss",
    "phi_end_near_miss",
    "auc_success_vs_near_miss",
    "passes",
    "train_s",
    "machine",
]


def _sh(*args) -> None:
    subprocess.run([str(a) for a in args], check=True, stdout=subprocess.DEVNULL)


def _key(task, px, crop, steps, seed, train="5+3", shift=0, precision="fp32") -> tuple:
    return (task, int(px), str(crop), int(steps), int(seed), str(train or "5+3"), int(shift or 0), precision or "fp32")


def camera_args(task: str, cropped: bool) -> list:
    if not cropped:
        return []
    return ["--render-size", 128, "--crop", "front=" + ",".join(map(str, CROPS[task]))]


def crop_label(task: str, cropped: bool) -> str:
    return " ".join(map(str, CROPS[task])) if cropped else "none"


def data(root: Path, task: str, px: int, cropped: bool, train: str) -> tuple[Path, Path]:
    files = []
    n_exp, n_near = (int(x) for x in train.split("+"))
    for name, seed, expert, near in (("train", 0, n_exp, n_near), ("held", 7000, 10, 6)):
        size = "" if name == "held" or train == "5+3" else f"_{n_exp}e{n_near}n"
        f = root / f"{task}_{name}{size}_{px}{'_crop' if cropped else ''}.hdf5"
        if not f.exists():
            _sh("gcr", "collect", "--task", task, "--out", f, "--expert", expert, "--near-miss", near, "--seed", seed,
                "--image-size", px, "--cameras", "front", "--quiet", *camera_args(task, cropped))  # fmt: skip
        files.append(f)
    return files[0], files[1]


def measure(
    root: Path,
    task: str,
    px: int,
    cropped: bool,
    steps: int,
    seed: int,
    train_set: str,
    shift: int,
    precision: str,
    threads: int,
) -> dict:
    train, held = data(root, task, px, cropped, train_set)
    extra = (
        ("" if train_set == "5+3" else f"_{train_set.replace('+', 'e')}n")
        + (f"_shift{shift}" if shift else "")
        + ("_bf16" if precision == "bf16" else "")
    )
    out = root / f"m_{task}_{px}{'_crop' if cropped else ''}_{steps}_s{seed}{extra}"
    if not (out / "reward_latest.safetensors").exists():
        t = time.time()
        _sh("gcr", "reward", "train", "--data", train, "--negatives", train, "--out", out, "--steps", steps,
            "--image-size", px, "--alpha", 0.95, "--threads", threads, "--seed", seed, "--augment-shift", shift,
            "--bf16", "on" if precision == "bf16" else "off", "--quiet")  # fmt: skip
        (out / "train_s.txt").write_text(f"{time.time() - t:.0f}\n")  # kept for a rerun that reuses it
    model = load_reward_model(out / "reward_latest.safetensors")
    eps = episodes_from([held], "front")
    curves = [np.asarray(model.score_curve(ep["frames"]), float) for ep in eps]
    ok = np.array([bool(ep["success"]) for ep in eps])
    start, end = np.array([c[0] for c in curves]), np.array([c[-1] for c in curves])
    rho = [spearman(c) for c, s in zip(curves, ok) if s]
    row = {
        "task": task,
        "image_px": px,
        "crop": crop_label(task, cropped),
        "steps": steps,
        "seed": seed,
        "train_videos": train_set,
        "shift_px": shift,
        "precision": precision,
        "phi_start_success": float(np.median(start[ok])),
        "phi_end_success": float(np.median(end[ok])),
        "rise_success": float(np.median((end - start)[ok])),
        "spearman_success": float(statistics.median([r for r in rho if r == r] or [float("nan")])),
        "rise_near_miss": float(np.median((end - start)[~ok])),
        "phi_end_near_miss": float(np.median(end[~ok])),
        "auc_success_vs_near_miss": roc_auc(end[ok], end[~ok]),
        "train_s": int((out / "train_s.txt").read_text()),
        "machine": f"{cpu_model()}, {os.cpu_count()} cores",
    }
    passed = [
        row["rise_success"] >= GATES["rise"],
        row["spearman_success"] >= GATES["spearman"],
        row["auc_success_vs_near_miss"] >= GATES["auc"],
    ]
    row["passes"] = f"{sum(passed)}/3" + (" all" if all(passed) else "")
    return row


def read_rows() -> list[dict]:
    path = RESULTS / "phi_scale.csv"
    if not path.exists():
        return []
    rows = list(csv.DictReader(open(path)))
    rows = [r for r in rows if "spearman_success" in r and r.get("task")]  # rows of the first table lack these
    for r in rows:  # rows from before these columns: the first training set, no shift
        r["train_videos"] = r.get("train_videos") or "5+3"
        r["shift_px"] = r.get("shift_px") or 0
        r["precision"] = r.get("precision") or "fp32"  # the reward trainer had no bf16 path then
    return rows


def write(rows: list[dict]) -> None:
    with open(RESULTS / "phi_scale.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=FIELDS)
        w.writeheader()
        for r in rows:
            w.writerow({k: round(float(v), 3) if isinstance(v, float | np.floating) else v for k, v in r.items()})
    md = [
        "`python benchmarks/phi_scale.py`: GCR (SC) trained from scratch on its row's training videos "
        "(experts + near-misses, seed 0), scored on held-out 10 experts + 6 near-misses (seed 7000) collected with the same camera "
        "settings. Medians over the held-out successes; AUC: final-frame Φ, successes against near-misses. "
        f"Gates: rise ≥ {GATES['rise']}, Spearman(Φ, t) ≥ {GATES['spearman']}, AUC ≥ {GATES['auc']}. "
        "Crop: top left height width of a 128 px render.",
        "",
        "| task | image | crop | training videos (experts + near-misses) | random shift | precision | pre-training steps | seed "
        "| Φ start → end, successes | rise | Spearman(Φ, t) | rise, near-misses | final Φ near-misses | AUC "
        "| gates passed | training s | machine |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        f = {
            k: (float(r[k]) if k not in ("task", "crop", "passes", "machine", "train_videos", "precision") else r[k])
            for k in FIELDS
        }
        md.append(
            f"| {f['task']} | {int(f['image_px'])} px | {f['crop']} | {f['train_videos']} | {int(f['shift_px'])} px | "
            f"{f['precision']} | "
            f"{int(f['steps']):,} | {int(f['seed'])} | "
            f"{f['phi_start_success']:.2f} → {f['phi_end_success']:.2f} | {f['rise_success']:+.2f} | "
            f"{f['spearman_success']:.2f} | {f['rise_near_miss']:+.2f} | {f['phi_end_near_miss']:.2f} | "
            f"{f['auc_success_vs_near_miss']:.2f} | {f['passes']} | {int(f['train_s'])} | {f['machine']} |"
        )
    (RESULTS / "phi_scale.md").write_text("\n".join(md) + "\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", type=Path, default=Path("outputs/phi_scale"), help="data and models (reused)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--redo", action="store_true", help="measure every setting again")
    ap.add_argument("--only", help="comma-separated tasks to measure (default: all)")
    args = ap.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    rows = [] if args.redo else read_rows()
    done = {
        _key(
            r["task"], r["image_px"], r["crop"], r["steps"], r["seed"], r["train_videos"], r["shift_px"], r["precision"]
        )
        for r in rows
    }
    for task, px, cropped, steps, seed, *rest in SETTINGS:
        train_set, shift, precision = (rest + ["5+3", 0, "fp32"][len(rest) :])[:3]
        if args.only and task not in args.only.split(","):
            continue
        if _key(task, px, crop_label(task, cropped), steps, seed, train_set, shift, precision) in done:
            continue
        row = measure(args.work, task, px, cropped, steps, seed, train_set, shift, precision, args.threads)
        print(row, flush=True)
        rows.append(row)
        write(rows)


if __name__ == "__main__":
    main()
