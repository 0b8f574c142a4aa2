"""``gcr goal train``: a success classifier for the ``classifier`` goal plug-in."""

from __future__ import annotations

import argparse
from pathlib import Path

_FMT = argparse.RawDescriptionHelpFormatter


def cmd_train(args: argparse.Namespace) -> int:
    from gcr.goals.classifier import GoalTrainConfig, train_success_classifier

    cfg = GoalTrainConfig(
        camera=args.camera,
        steps=args.steps,
        batch_size=args.batch_size,
        lr=args.lr,
        val_fraction=args.val_fraction,
        augment_shift=args.augment_shift,
        image_size=args.image_size,
        threshold=args.threshold,
        seed=args.seed,
        threads=args.threads,
    )
    s = train_success_classifier(args.data, args.out, cfg, progress=not args.quiet)
    val = s["val"]
    held = (
        f"held-out accuracy {val['accuracy']:.3f}, balanced {val['balanced_accuracy']:.3f} on {val['frames']} "
        f"frames of {s['episodes']['val']} episodes (TP {val['tp']} FN {val['fn']} TN {val['tn']} FP {val['fp']})"
        if val
        else "no held-out episodes (accuracy on training frames only)"
    )
    print(f"trained {cfg.steps} steps in {s['seconds']:.0f} s; {held}; {Path(args.out) / 'summary.md'}")
    print(f"use it: gcr train ... --goal-classifier classifier --goal-option path={args.out}")
    return 0


def add_goal_commands(subparsers) -> argparse.ArgumentParser:
    gp = subparsers.add_parser(
        "goal",
        help="train goal (success) classifiers for real robots",
        formatter_class=_FMT,
        description="Goal classifiers answer 'did this step reach the goal?' where no "
        "simulator says so: --goal-classifier detector (Grounding DINO + SAM), "
        "vlm (a yes/no question to a vision-language model) or classifier (a "
        "small conv net trained here on labelled frames).",
        epilog="options (--goal-option KEY=VALUE of gcr train):\n"
        "  detector    detector_path sam_path prompt camera region=x0,y0,x1,y1 min_area\n"
        "              max_area min_inside box_threshold text_threshold max_detections device\n"
        "  vlm         url model question api_key_env camera timeout_s retries\n"
        "              retry_backoff_s max_calls_per_s image_format detail max_tokens temperature strict\n"
        "  classifier  path threshold camera device\n"
        "each plug-in's config dataclass in src/gcr/goals/ documents the defaults",
    )
    gp.set_defaults(func=lambda a: (gp.print_help(), 2)[1])
    sub = gp.add_subparsers(dest="goal_command", metavar="COMMAND")
    p = sub.add_parser(
        "train",
        help="train a binary success classifier on labelled frames",
        formatter_class=_FMT,
        description="Label every frame of the episodes in --data by the per-step success flag "
        "(step_success; sparse rewards > 0 where a file has none), hold out whole "
        "episodes, train gcr's small conv encoder + a logit on class-balanced batches, "
        "and write goal_classifier.safetensors/.json, summary.md and summary.json "
        "(held-out accuracy, balanced accuracy, confusion counts) to --out.",
        epilog="example:\n  gcr collect --task pick_cube --expert 20 --near-miss 20 --out data/cube.hdf5\n"
        "  gcr goal train --data data/cube.hdf5 --out runs/goal_cube --camera front\n"
        "  gcr train --task pick_cube --goal-classifier classifier "
        "--goal-option path=runs/goal_cube",
    )
    p.add_argument(
        "--data", nargs="+", type=Path, required=True, help="HDF5 datasets with successful and failed episodes"
    )
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--camera", default="front", help="camera to classify (default front)")
    p.add_argument("--steps", type=int, default=600, help="training steps (default 600)")
    p.add_argument("--batch-size", type=int, default=64, help="frames per step, half successes (default 64)")
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument(
        "--val-fraction",
        type=float,
        default=0.25,
        help="fraction of the episodes of each outcome held out (default 0.25)",
    )
    p.add_argument("--augment-shift", type=int, default=2, metavar="PX", help="random-shift augmentation (default 2)")
    p.add_argument("--image-size", type=int, help="resize frames to N×N (default: the datasets' size)")
    p.add_argument("--threshold", type=float, default=0.5, help="P(success) threshold stored with the model")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_train)
    return gp
