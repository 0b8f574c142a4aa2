"""``gcr reward train`` and ``gcr reward inspect``."""

from __future__ import annotations

import argparse
from pathlib import Path

_FMT = argparse.RawDescriptionHelpFormatter


def cmd_train(args: argparse.Namespace) -> int:
    from gcr.errors import GcrError
    from gcr.reward.agent_frames import AgentFrameBuffer
    from gcr.reward.baselines import BaselineConfig
    from gcr.reward.losses import GCRLossConfig
    from gcr.reward.methods import make_trainer
    from gcr.reward.model import RewardModelConfig
    from gcr.reward.negatives import NegativeBuffer
    from gcr.reward.sampling import load_videos
    from gcr.reward.train import RewardTrainConfig

    videos = load_videos(args.data, camera=args.camera)
    negatives = agent_frames = None
    size = args.image_size
    if args.method != "gcr" and args.negatives:
        # The baselines' "agent frames" offline: every frame of the failed episodes in --negatives.
        agent_frames = AgentFrameBuffer(args.negative_capacity, (size, size, 3), args.alpha)
        for path in args.negatives:
            if str(path).endswith(".safetensors"):
                raise GcrError(
                    f"{path}: the baselines take HDF5 datasets as agent frames (whole episodes, in order); "
                    "a saved negative buffer holds only episode tails"
                )
            for v in load_videos([path], camera=args.camera):
                if not v.success:
                    agent_frames.add_episode(v.frames)
    elif args.negatives:
        negatives = NegativeBuffer(args.negative_capacity, (size, size, 3), args.alpha)
        for path in args.negatives:
            if str(path).endswith(".safetensors"):
                loaded = NegativeBuffer.load(path)
                negatives.add_frames(loaded.ordered())
            else:
                for v in load_videos([path], camera=args.camera):
                    negatives.add_episode(v.frames, v.success)
        if not len(negatives):
            raise GcrError(
                f"--negatives {[str(p) for p in args.negatives]} hold no failed episode; "
                "collect failures with `gcr collect --near-miss N`"
            )
    cfg = RewardTrainConfig(
        model=RewardModelConfig(
            encoder=args.encoder,
            embed_dim=args.embed_dim,
            image_size=args.image_size,
            goal_mode=args.goal_mode,
            camera=args.camera,
        ),
        loss=GCRLossConfig(omega1=args.omega1, omega2=args.omega2, contrastive=args.loss),
        method=args.method,
        baseline=BaselineConfig(
            method=args.method if args.method != "gcr" else "gail",
            mixup=not args.no_mixup,
            state_noise=args.state_noise,
            freeze_encoder=args.freeze_encoder,
            batch_size=args.batch_size if args.method != "gcr" else None,
        ),
        steps=args.steps,
        batch_size=args.batch_size or 32,
        lr=args.lr,
        checkpoint_every=args.checkpoint_every,
        target_embodiment=args.target_embodiment,
        alpha=args.alpha,
        seed=args.seed,
        threads=args.threads,
        pretrained=str(args.pretrained) if args.pretrained else None,
        pretrained_kind=args.pretrained_kind,
        augment_shift=args.augment_shift,
        bf16={"auto": None, "on": True, "off": False}[args.bf16],
    )
    trainer = make_trainer(cfg, videos, args.out, negatives=negatives, agent_frames=agent_frames)
    if args.resume:
        trainer.resume()
    result = trainer.train(progress=not args.quiet)
    print(
        f"trained {result['steps']} steps in {result['seconds']:.0f} s; final loss {result['final_loss']:.4f}; "
        f"checkpoint {result['checkpoint']}; curve {Path(args.out) / 'reward_loss.png'}"
    )
    return 0


def cmd_inspect(args: argparse.Namespace) -> int:
    from gcr.reward.diagnostics import inspect_checkpoint, summary_markdown

    out = args.out or Path(args.checkpoint).parent / "inspect"
    result = inspect_checkpoint(args.checkpoint, args.data, out, camera=args.camera)
    print(summary_markdown(result, str(args.checkpoint), result.get("score_name", "Φ")))
    print(f"plots: {Path(out) / 'phi_curves.png'}, {Path(out) / 'embedding.png'}")
    return 0


def add_reward_commands(subparsers) -> argparse.ArgumentParser:
    rw = subparsers.add_parser(
        "reward",
        help="train and inspect the GCR reward model",
        formatter_class=_FMT,
        description="Learn Φ(s) = (cos(φ(s), φ(goal)) + 1) / 2 from passive videos "
        "(VIP temporal loss) plus goal-contrastive terms that pull goals of "
        "successful videos together and push failures' final frames away.",
    )
    rw.set_defaults(func=lambda a: (rw.print_help(), 2)[1])
    sub = rw.add_subparsers(dest="reward_command", metavar="COMMAND")

    p = sub.add_parser(
        "train",
        help="pre-train / fine-tune a reward model",
        formatter_class=_FMT,
        description="Train on the successful episodes of --data (actions are not needed) and, "
        "for GCR, the final frames of the failed episodes in --negatives. Writes "
        "reward_latest.safetensors/.json, reward_history.csv and reward_loss.png.",
        epilog="example:\n  gcr reward train --data data/lift.hdf5 --negatives data/lift.hdf5 "
        "--out runs/reward_lift --steps 2000",
    )
    p.add_argument("--data", nargs="+", type=Path, required=True, help="datasets with successful episodes")
    p.add_argument(
        "--negatives",
        nargs="*",
        type=Path,
        default=[],
        help="datasets whose failed episodes give negatives, or saved negative buffers (.safetensors)",
    )
    p.add_argument("--out", type=Path, required=True, help="run folder for checkpoints and plots")
    p.add_argument(
        "--method",
        choices=("gcr", "r2r", "gail", "vice", "airl"),
        default="gcr",
        help="gcr (default; --loss picks the variant) or a baseline: r2r (Rank2Reward), gail, vice, airl, "
        "whose discriminator takes every frame of the failed episodes in --negatives as agent frames",
    )
    p.add_argument(
        "--loss",
        choices=("sc", "ic", "none"),
        default="sc",
        help="goal-contrastive term: sc (default), ic (InfoNCE) or none (VIP only)",
    )
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument(
        "--batch-size",
        type=int,
        default=None,
        help="paper: 32 for GCR; the baselines' by backbone (256 R3M frozen, 128 LIV frozen, 32 / 16 fine-tuned)",
    )
    p.add_argument("--lr", type=float, help="default 1e-4 from scratch (the paper's 1e-6 is for pretrained backbones)")
    p.add_argument("--omega1", type=float, default=1.0, help="weight of the positive goal term (paper: 1)")
    p.add_argument("--omega2", type=float, default=1.0, help="weight of the negative goal term (paper: 1)")
    p.add_argument(
        "--encoder", default="small_conv", help="small_conv (CPU default), resnet18, resnet34, resnet50, clip_rn50"
    )
    p.add_argument(
        "--pretrained",
        type=Path,
        metavar="FILE",
        help="start the encoder from a VIP/LIV/R3M model.pt or a torchvision ResNet state dict you have "
        "(architecture read from the file; lr defaults to the paper's 1e-6)",
    )
    p.add_argument(
        "--pretrained-kind",
        choices=("vip", "liv", "r3m", "torchvision"),
        help="format of --pretrained (default: detected from the file)",
    )
    p.add_argument("--embed-dim", type=int, default=128)
    p.add_argument("--image-size", type=int, default=84)
    p.add_argument("--goal-mode", choices=("mean", "max", "single"), default="mean")
    p.add_argument("--camera", default="front", help="the reward camera (paper: the shoulder camera)")
    p.add_argument("--target-embodiment", default="panda", help="robot whose goals define the reward")
    p.add_argument("--alpha", type=float, default=0.95, help="goals/negatives are frames after this fraction")
    p.add_argument("--negative-capacity", type=int, default=20_000, help="negative buffer size (paper: 20000)")
    p.add_argument(
        "--augment-shift",
        type=int,
        default=0,
        metavar="PX",
        help="random-shift augmentation of every frame by up to PX pixels (default 0: off)",
    )
    p.add_argument(
        "--freeze-encoder",
        action="store_true",
        help="baselines: train the heads only, on the frozen --pretrained encoder",
    )
    p.add_argument("--no-mixup", action="store_true", help="baselines: no mixup (paper: mixup on)")
    p.add_argument(
        "--state-noise",
        type=float,
        default=0.01,
        help="baselines: std of the Gaussian noise on the heads' features (paper: on, 0.01)",
    )
    p.add_argument(
        "--bf16",
        choices=("auto", "on", "off"),
        default="auto",
        help="bf16 autocast for GCR / VIP training steps (auto: where the CPU or GPU has bf16 units; "
        "2-3x faster there); labels are always computed in fp32",
    )
    p.add_argument("--checkpoint-every", type=int, default=250)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch threads (one per process when sharing cores)")
    p.add_argument("--resume", action="store_true", help="continue from --out's latest checkpoint")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser(
        "inspect",
        help="plots and metrics of a reward checkpoint",
        formatter_class=_FMT,
        description="Φ along successful, near-miss and random episodes (PNG), ROC AUC of the final "
        "Φ for success vs failure, Spearman of Φ with time on successes, and a 2-D "
        "embedding plot by time and embodiment; a Markdown summary.",
        epilog="example:\n  gcr reward inspect runs/reward_lift/reward_latest.safetensors "
        "--data data/lift_heldout.hdf5",
    )
    p.add_argument("checkpoint", type=Path)
    p.add_argument("--data", nargs="+", type=Path, required=True, help="datasets with successes and failures")
    p.add_argument("--out", type=Path, help="output folder (default: <checkpoint folder>/inspect)")
    p.add_argument("--camera", default="front")
    p.set_defaults(func=cmd_inspect)
    return rw
