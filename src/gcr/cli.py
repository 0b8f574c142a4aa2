"""The ``gcr`` command line. Every subcommand explains itself with ``--help``."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from gcr.errors import GcrError

_FMT = argparse.RawDescriptionHelpFormatter


def _cameras(text: str) -> tuple[str, ...]:
    if text.strip().lower() in ("", "none"):
        return ()
    return tuple(c.strip() for c in text.split(",") if c.strip())


def _env_config(args: argparse.Namespace):
    from gcr.envs import EnvConfig

    return EnvConfig(
        image_size=args.image_size,
        cameras=args.cameras,
        fast_render=not args.stock_render,
        geometry=args.geometry,
        soft_reset=not args.hard_reset,
        embodiment=args.embodiment,
        episode_length=args.episode_length,
        seed=args.seed,
        render_size=args.render_size,
        crops=dict(args.crop or ()),
    )


def _crop_arg(text: str) -> tuple[str, tuple[int, ...]]:
    """``front=36,28,76,76`` (camera=top,left,height,width) → ("front", (36, 28, 76, 76))."""
    camera, sep, box = text.partition("=")
    if not sep:
        camera, box = "front", text
    try:
        values = tuple(int(v) for v in box.split(","))
    except ValueError:
        values = ()
    if len(values) != 4:
        raise argparse.ArgumentTypeError(
            f"{text!r}: give CAMERA=TOP,LEFT,HEIGHT,WIDTH in pixels of the rendered frame, e.g. front=36,28,76,76"
        )
    return camera.strip(), values


def _add_env_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("environment")
    g.add_argument("--image-size", type=int, default=84, help="square image size in pixels (default 84)")
    g.add_argument(
        "--cameras",
        type=_cameras,
        default=("front", "wrist"),
        help="comma-separated cameras to render: front,wrist (default), front, or none",
    )
    g.add_argument("--embodiment", default="panda", help="robot arm: panda (default) or iiwa (lift, can, square)")
    g.add_argument(
        "--stock-render",
        action="store_true",
        help="keep the simulator's slow stock render settings (shadows, multisampling, reflections)",
    )
    g.add_argument(
        "--geometry",
        choices=("visual", "lean", "collision"),
        default="visual",
        help="draw the visual meshes (default), the same meshes simplified to a tenth of their faces (lean: "
        "pick_cube, 2-3x cheaper frames on a CPU renderer), or the low-poly collision geoms",
    )
    g.add_argument("--hard-reset", action="store_true", help="reload the model at every reset (robosuite; slow)")
    g.add_argument(
        "--render-size",
        type=int,
        help="square size in pixels the cameras render before --crop (default: --image-size)",
    )
    g.add_argument(
        "--crop",
        type=_crop_arg,
        action="append",
        metavar="CAMERA=TOP,LEFT,HEIGHT,WIDTH",
        help="crop a camera to the workspace (pixels of the --render-size frame), then resize it to "
        "--image-size; repeat per camera. Train on the videos with the same env.crop",
    )
    g.add_argument("--episode-length", type=int, help="override the task's fixed episode length")


def cmd_tasks(args: argparse.Namespace) -> int:
    from gcr.envs import TASKS

    rows = [
        {
            "task": s.name,
            "simulator": s.simulator,
            "steps": s.episode_length,
            "hz": s.control_hz,
            "actions": ",".join(s.action_names),
            "rotation": s.rotation,
            "embodiments": ",".join(s.embodiments),
            "expert": s.has_expert,
            "description": s.description,
        }
        for s in TASKS.values()
    ]
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    from gcr.tables import new_table, print_table

    # rotation is left to --json: the action names say it (droll/dpitch/dyaw); lists get spaces so they can wrap.
    table = new_table(
        ("task", "simulator", "steps", "Hz", "embodiments", "actions", "description"),
        names=("task", "simulator"),
        title="gcr tasks (build one with gcr.envs.make(name, **options))",
    )
    for r in rows:
        table.add_row(
            r["task"],
            r["simulator"],
            str(r["steps"]),
            f"{r['hz']:g}",
            r["embodiments"].replace(",", ", "),
            r["actions"].replace(",", ", "),
            r["description"],
        )
    print_table(table)
    return 0


def cmd_collect(args: argparse.Namespace) -> int:
    from gcr.data.collect import CollectConfig, collect
    from gcr.envs import get_spec

    get_spec(args.task)  # unknown task: fail before anything is built
    out = args.out or Path("data") / f"{args.task}_demos.hdf5"
    if args.teleop:
        from gcr.teleop.record import RecordConfig, collect_teleop

        rcfg = RecordConfig(
            episodes=args.episodes,
            seed=args.seed,
            post_success_steps=None if args.full_length else args.post_success_steps,
        )
        summary = collect_teleop(
            args.teleop,
            str(out),
            args.task,
            _env_config(args),
            rcfg,
            overwrite=args.overwrite,
            append=args.append,
            view=not args.no_view,
            device_options={"speed": args.speed},
        )
        _print_collect(summary)
        return 130 if summary["interrupted"] else 0
    cfg = CollectConfig(
        task=args.task,
        expert=args.expert,
        near_miss=args.near_miss,
        random=args.random,
        seed=args.seed,
        post_success_steps=None if args.full_length else args.post_success_steps,
        action_noise=args.action_noise,
        env=_env_config(args),
    )
    summary = collect(cfg, str(out), overwrite=args.overwrite, append=args.append, progress=not args.quiet)
    _print_collect(summary)
    return 130 if summary["interrupted"] else 0


def _print_collect(summary: dict) -> None:
    parts = [
        f"{k}: {v['success']}/{v['episodes']} succeeded"
        + (f" ({v['lost']} no longer at the end: their last frames show a failure)" if v.get("lost") else "")
        for k, v in summary["per_kind"].items()
    ]
    state = "interrupted; kept" if summary["interrupted"] or summary.get("stopped") else "wrote"
    print(
        f"{state} {summary['episodes']} episodes ({summary['steps']} steps, "
        f"{summary['steps_per_s']:.1f} steps/s) to {summary['out']} — " + "; ".join(parts)
    )


def cmd_quickstart(args: argparse.Namespace) -> int:
    """Demos → GCR pre-training → online GCR + RLPD with all five processes → report and eval."""
    from gcr.data.collect import CollectConfig, collect
    from gcr.data.hdf5 import dataset_info, info_markdown
    from gcr.data.video import export_videos
    from gcr.envs import EnvConfig

    out_dir = Path(args.out)
    demos = out_dir / "pick_cube_demos.hdf5"
    reward_dir = out_dir / "reward"
    run_dir = out_dir / "run"
    n_exp, n_miss, n_rand, size = args.expert, args.near_miss, args.random, args.image_size
    if not args.overwrite:
        for p in (demos, run_dir / "config.json"):
            if p.exists():
                raise GcrError(
                    f"{p} exists from an earlier quickstart; pass --overwrite to start over, or continue "
                    f"that run with `gcr train --resume {run_dir}`"
                )
    # Costs measured on the slower 2-core kind (AMD EPYC, fp32), alone: 13 episodes collected and exported
    # in ~35 s, 300 reward steps in 43-48 s, 1,500 env steps in-process in 140 s (one update per two env
    # steps), 3 evaluation episodes and the report in ~20 s: 4.0 min in all, with visual meshes. Lean ones
    # collected at 1.5-1.9x and trained at 1.25-1.4x visual's rate on the AVX-512 EPYC
    # (quickstart_epyc_avx512.md): the lower ends scale the env's share here.
    lean = args.geometry == "lean"
    sim_rate = 20 * (1.5 if lean else 1.0)  # env steps/s while collecting and evaluating
    collect_s = 15 + (45 * (n_exp + n_miss) + 100 * n_rand) / sim_rate
    pretrain_s = 5 + 0.14 * args.pretrain_steps
    train_s = min(args.env_steps / (11 * (1.25 if lean else 1.0)) + 15, 60 * args.minutes + 30)
    eval_s = 10 + args.eval_episodes * 100 / sim_rate
    total = (collect_s + pretrain_s + train_s + eval_s) / 60
    print(
        f"gcr quickstart: (1) collect {n_exp} scripted expert demos, {n_miss} near-miss and {n_rand} random failures "
        f"of pick_cube ({size}x{size} front camera, {args.geometry} meshes) into {demos}, with mp4s; "
        f"(2) pre-train the GCR reward model for "
        f"{args.pretrain_steps} steps on them (near-misses as negatives); (3) train state-based RLPD with {args.demos} "
        f"demos and the GCR reward online: actor, learner, reward learner, reward predictor and goal classifier "
        f"{'as five processes' if args.placement == 'processes' else 'in one process'}, for "
        f"{args.env_steps:,} env steps (at most {args.minutes:g} min); (4) write learning "
        f"curves, a summary and {args.eval_episodes} evaluation episodes to {run_dir}. Expect about "
        f"{total:.0f} minutes on a 2-core CPU (the short budget shows the system working; learning pick_cube "
        "takes far more steps).",
        flush=True,
    )
    t0 = time.time()
    print("[1/4] collecting demonstrations", flush=True)
    cfg = CollectConfig(
        task="pick_cube",
        expert=n_exp,
        near_miss=n_miss,
        random=n_rand,
        seed=args.seed,
        env=EnvConfig(seed=args.seed, image_size=size, cameras=("front",), geometry=args.geometry),
    )
    summary = collect(cfg, str(demos), overwrite=args.overwrite)
    _print_collect(summary)
    if summary["interrupted"]:
        return 130
    export_videos(demos, out_dir / "videos", camera="front", overwrite=True)
    info = dataset_info(demos)
    (out_dir / "dataset.md").write_text(info_markdown(info) + "\n")

    tcfg = _quickstart_config(args, demos, reward_dir, size)
    compiling = None
    if tcfg.runtime.placement == "inprocess":
        from gcr.runtime.inprocess import compile_in_background

        compiling = compile_in_background(tcfg)  # the agent's compile (a minute, cold) overlaps the pre-training
    print(f"[2/4] pre-training the GCR reward model ({args.pretrain_steps} steps)", flush=True)
    from gcr.reward.losses import GCRLossConfig
    from gcr.reward.model import RewardModelConfig
    from gcr.reward.negatives import NegativeBuffer
    from gcr.reward.sampling import load_videos
    from gcr.reward.train import RewardTrainConfig, RewardTrainer

    videos = load_videos([str(demos)], camera="front")
    negatives = NegativeBuffer(20_000, (size, size, 3))
    for v in videos:
        negatives.add_episode(v.frames, v.success)
    rcfg = RewardTrainConfig(
        model=RewardModelConfig(image_size=size),
        loss=GCRLossConfig(contrastive="sc"),
        steps=args.pretrain_steps,
        checkpoint_every=max(50, args.pretrain_steps),
        seed=args.seed,
    )
    if reward_dir.exists() and args.overwrite:
        import shutil

        shutil.rmtree(reward_dir)
    result = RewardTrainer(rcfg, videos, negatives, reward_dir).train(progress=True)
    print(
        f"reward model: {result['steps']} steps in {result['seconds']:.0f} s, final loss {result['final_loss']:.3f}",
        flush=True,
    )

    if compiling is not None:
        compiling.join()  # the run's own compile then loads this one's code from the disk cache
        compiling.close()
    print(f"[3/4] online RL with GCR ({args.env_steps:,} env steps, at most {args.minutes:g} min)", flush=True)
    from gcr.runtime.cli import open_run
    from gcr.runtime.run import create_run

    if run_dir.exists() and args.overwrite:
        import shutil

        shutil.rmtree(run_dir)
    create_run(run_dir, tcfg)
    why = open_run(run_dir).run()
    print(f"training: {why}", flush=True)

    print(f"[4/4] evaluating the policy ({args.eval_episodes} episodes)", flush=True)
    from gcr.experiments.evaluate import evaluate

    ev = evaluate(run_dir, episodes=args.eval_episodes, videos=min(2, args.eval_episodes), progress=False)
    print((run_dir / "report" / "summary.md").read_text())
    print(
        f"evaluation: success rate {100 * ev['success_rate']:.0f}% over {ev['episodes']} episodes "
        f"(deterministic policy at {ev['env_steps']} env steps)"
    )
    print(
        f"done in {(time.time() - t0) / 60:.1f} min. Look at: {run_dir / 'report' / 'curves.png'}, "
        f"{run_dir / 'report' / 'summary.md'}, {run_dir / 'eval'}, {out_dir / 'videos'}; "
        f"TensorBoard: tensorboard --logdir {run_dir / 'events'}; continue training with "
        f"`gcr train --resume {run_dir} --set budget.env_steps=20000`."
    )
    return 0


def _quickstart_config(args, demos: Path, reward_dir: Path, size: int):
    """The quickstart's RL run: state RLPD with the pre-trained GCR reward fine-tuned online."""
    from gcr.config import TrainConfig

    return TrainConfig.preset(
        "pick_cube",
        cpu=True,
        reward="gcr",
        agent="rlpd",
        seed=args.seed,
        demos=str(demos),
        videos=(str(demos),),
        env={"image_size": size, "geometry": args.geometry},
        budget={"env_steps": args.env_steps, "minutes": args.minutes},
        reward_model={"init": str(reward_dir / "reward_latest.safetensors")},
        learner={"num_demos": args.demos, "checkpoint_every_s": 60.0},
        # One UTD-4 update per two env steps: the demo's learner keeps pace with its actor on two cores.
        actor={"max_steps_per_update": 2.0},
        runtime={"log_every_s": 15.0, "placement": args.placement, "log_every_env_steps": 250},
    )


def build_parser() -> argparse.ArgumentParser:
    from gcr import __version__
    from gcr.data.cli import add_dataset_commands

    parser = argparse.ArgumentParser(
        prog="gcr",
        formatter_class=_FMT,
        description="Goal-Contrastive Rewards: turn a few passive videos of a task into a dense, "
        "self-correcting reward for robot RL.",
        epilog="start here:\n"
        "  gcr quickstart            demos, GCR pre-training, online RL with GCR, report (~15 min)\n"
        "  gcr train --help          a training run (its roles in one process, or five for a robot)\n"
        "  gcr experiment --help     the paper's comparisons as one resumable command\n"
        "  gcr tasks                 list the simulated tasks\n"
        "  gcr COMMAND --help        details of one command",
    )
    parser.add_argument("--version", action="version", version=f"gcr {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser(
        "tasks",
        help="list the simulated tasks and their settings",
        formatter_class=_FMT,
        description="List every task with its simulator, fixed episode length, control rate, "
        "action dimensions (all in [-1, 1]), end-effector rotation mode and robots.",
    )
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=cmd_tasks)

    p = sub.add_parser(
        "collect",
        help="roll out scripted experts/failures and write an HDF5 dataset",
        formatter_class=_FMT,
        description="Run noisy scripted experts (and optionally near-miss and random failures) in a task and "
        "store every episode with images, proprioception, actions, rewards and success. "
        "Near-miss episodes end with the arm at the goal pose without the task done: the reward "
        "hack a learned reward must not fall for. Ctrl-C keeps the episodes already written.",
        epilog="examples:\n  gcr collect --task lift --expert 20 --near-miss 10 --out data/lift.hdf5\n"
        "  gcr collect --task can --expert 10 --embodiment iiwa --cameras front --out data/can_iiwa.hdf5\n"
        "  gcr collect --task pick_cube --teleop keyboard --episodes 5 --append --out data/pick_cube_demos.hdf5\n"
        "teleop (--teleop): the operator drives the arm at the task's control rate; the success key marks\n"
        "the episode (and every step from the press on) a success, the e-stop key ends recording and\n"
        "discards the episode in progress. Controls: keyboard w/s a/d r/f move, c/o close/open, t takeover,\n"
        "enter success, esc e-stop (see gcr.teleop.keyboard, .spacemouse, .gamepad for the others).",
    )
    p.add_argument("--task", required=True, help="task name (see `gcr tasks`)")
    p.add_argument("--out", type=Path, help="output .hdf5 (default data/<task>_demos.hdf5)")
    p.add_argument("--expert", type=int, default=10, help="number of expert episodes (default 10)")
    p.add_argument("--near-miss", type=int, default=0, help="number of near-miss failure episodes")
    p.add_argument("--random", type=int, default=0, help="number of random-motion episodes")
    p.add_argument("--seed", type=int, default=0, help="first seed; episode i uses seed+i")
    p.add_argument("--action-noise", type=float, default=0.1, help="std of Gaussian noise on expert actions")
    p.add_argument(
        "--post-success-steps",
        type=int,
        default=10,
        help="end a successful episode this many steps after the first success (default 10)",
    )
    p.add_argument("--full-length", action="store_true", help="never end early: record the full fixed length")
    p.add_argument(
        "--teleop",
        choices=("keyboard", "spacemouse", "gamepad"),
        help="record operator demos with this device instead of scripted experts",
    )
    p.add_argument("--episodes", type=int, default=10, help="with --teleop: episodes to record (default 10)")
    p.add_argument("--speed", type=float, default=1.0, help="with --teleop: motion scale in (0, 1] (default 1)")
    p.add_argument("--no-view", action="store_true", help="with --teleop: no camera window")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--overwrite", action="store_true", help="replace an existing output file")
    g.add_argument("--append", action="store_true", help="add episodes to an existing output file")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_env_options(p)
    p.set_defaults(func=cmd_collect)

    p = sub.add_parser(
        "quickstart",
        help="the main job end to end: demos, GCR pre-training, online RL with GCR, report",
        formatter_class=_FMT,
        description="On pick_cube: collect scripted demos (plus near-miss and random failures) with mp4s, pre-train "
        "the GCR reward model on them, train state-based RLPD with the GCR reward for a short budget with "
        "all five roles (in one process; --placement processes: as five), then write learning curves, a "
        "summary and evaluation videos. A few minutes on a 2-core CPU; it prints its plan and estimate first.",
    )
    p.add_argument("--out", default="outputs/quickstart", help="output folder (default outputs/quickstart)")
    p.add_argument("--expert", type=int, default=8, help="scripted expert demos to collect (default 8)")
    p.add_argument("--near-miss", type=int, default=4, help="near-miss failures (reward negatives; default 4)")
    p.add_argument("--random", type=int, default=1)
    p.add_argument("--demos", type=int, default=5, help="demos RLPD uses (default 5)")
    p.add_argument("--image-size", type=int, default=48)
    p.add_argument(
        "--geometry",
        choices=("lean", "visual"),
        default="lean",
        help="what the camera draws: the Franka's meshes simplified to a tenth of their faces (lean, default: the "
        "env step 2x as fast on a CPU renderer, frames within a grey level) or as modelled (visual)",
    )
    p.add_argument("--pretrain-steps", type=int, default=300, help="GCR pre-training steps (default 300)")
    p.add_argument("--env-steps", type=int, default=1500, help="online budget in env steps (default 1500)")
    p.add_argument("--minutes", type=float, default=6.0, help="online budget cap in minutes (default 6)")
    p.add_argument("--eval-episodes", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--placement",
        choices=("inprocess", "processes"),
        default="inprocess",
        help="the roles in one process (default) or as five over ZeroMQ",
    )
    p.add_argument("--overwrite", action="store_true", help="replace outputs of an earlier run")
    p.set_defaults(func=cmd_quickstart)

    add_dataset_commands(sub)
    from gcr.reward.cli import add_reward_commands

    add_reward_commands(sub)
    from gcr.robots.cli import add_robot_commands

    add_robot_commands(sub)
    from gcr.goals.cli import add_goal_commands

    add_goal_commands(sub)
    from gcr.runtime.cli import add_runtime_commands

    add_runtime_commands(sub)
    from gcr.experiments.cli import add_experiment_commands

    add_experiment_commands(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    from gcr.runtime.supervisor import cap_blas

    cap_blas(1)  # gcr's heavy algebra is torch's; numpy's is small matrices, slower on two threads
    try:
        return int(args.func(args) or 0)
    except GcrError as e:
        print(f"gcr: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("gcr: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `gcr ... | head`: the reader left; nothing to report
        sys.stderr = open(os.devnull, "w")  # noqa: SIM115 - Python flushes stderr at exit
        return 0


if __name__ == "__main__":
    sys.exit(main())
