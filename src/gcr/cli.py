"""The ``gcr`` command line. Every subcommand explains itself with ``--help``."""

from __future__ import annotations

import argparse
import json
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
    )


def _add_env_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("environment")
    g.add_argument("--image-size", type=int, default=84, help="square image size in pixels (default 84)")
    g.add_argument("--cameras", type=_cameras, default=("front", "wrist"),
                   help="comma-separated cameras to render: front,wrist (default), front, or none")
    g.add_argument("--embodiment", default="panda", help="robot arm: panda (default) or iiwa (lift, can)")
    g.add_argument("--stock-render", action="store_true",
                   help="keep the simulator's slow stock render settings (shadows, multisampling, reflections)")
    g.add_argument("--geometry", choices=("visual", "collision"), default="visual",
                   help="draw visual meshes (default) or the cheaper low-poly collision geoms")
    g.add_argument("--hard-reset", action="store_true", help="reload the model at every reset (robosuite; slow)")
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
    from rich.console import Console
    from rich.table import Table

    table = Table(title="gcr tasks (build one with gcr.envs.make(name, **options))")
    for col in ("task", "simulator", "steps", "hz", "actions", "rotation", "embodiments", "description"):
        table.add_column(col)
    for r in rows:
        table.add_row(*(str(r[c]) for c in ("task", "simulator", "steps", "hz", "actions", "rotation",
                                             "embodiments", "description")))
    Console().print(table)
    return 0


def cmd_collect(args: argparse.Namespace) -> int:
    from gcr.data.collect import CollectConfig, collect
    from gcr.envs import get_spec

    get_spec(args.task)  # unknown task: fail before anything is built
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
    out = args.out or Path("data") / f"{args.task}_demos.hdf5"
    summary = collect(cfg, str(out), overwrite=args.overwrite, append=args.append, progress=not args.quiet)
    _print_collect(summary)
    return 130 if summary["interrupted"] else 0


def _print_collect(summary: dict) -> None:
    parts = [f"{k}: {v['success']}/{v['episodes']} succeeded" for k, v in summary["per_kind"].items()]
    state = "interrupted; kept" if summary["interrupted"] else "wrote"
    print(f"{state} {summary['episodes']} episodes ({summary['steps']} steps, "
          f"{summary['steps_per_s']:.1f} steps/s) to {summary['out']} — " + "; ".join(parts))


def cmd_quickstart(args: argparse.Namespace) -> int:
    from gcr.data.collect import CollectConfig, collect
    from gcr.data.hdf5 import dataset_info, info_markdown
    from gcr.data.video import export_videos
    from gcr.envs import EnvConfig

    out_dir = Path(args.out)
    demos = out_dir / "pick_cube_demos.hdf5"
    n_exp, n_miss, n_rand = args.expert, args.near_miss, args.random
    # ~40 steps per scripted episode, 100 per random one, ~6 steps/s with two cameras, plus start-up.
    est_min = max(1, round((20 + (40 * (n_exp + n_miss) + 100 * n_rand) / 6) / 60))
    print(f"gcr quickstart: collecting {n_exp} scripted expert demos, {n_miss} near-miss and {n_rand} random "
          f"failures for pick_cube (84x84 front+wrist cameras) into {demos}, then writing one mp4 per episode "
          f"and a contact sheet to {out_dir / 'videos'}. Expect about {est_min} minute{'s' * (est_min > 1)} "
          "on a 2-core CPU.", flush=True)
    t0 = time.time()
    cfg = CollectConfig(task="pick_cube", expert=n_exp, near_miss=n_miss, random=n_rand, seed=args.seed,
                        env=EnvConfig(seed=args.seed))
    summary = collect(cfg, str(demos), overwrite=args.overwrite)
    _print_collect(summary)
    if summary["interrupted"]:
        return 130
    export_videos(demos, out_dir / "videos", camera="front", overwrite=args.overwrite)
    info = dataset_info(demos)
    (out_dir / "dataset.md").write_text(info_markdown(info) + "\n")
    print(info_markdown(info))
    print(f"done in {time.time() - t0:.0f} s: {demos}, {out_dir / 'videos'}, {out_dir / 'dataset.md'}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from gcr import __version__
    from gcr.data.cli import add_dataset_commands

    parser = argparse.ArgumentParser(
        prog="gcr",
        formatter_class=_FMT,
        description="Goal-Contrastive Rewards: turn a few passive videos of a task into a dense, "
                    "self-correcting reward for robot RL.",
        epilog="start here:\n  gcr quickstart            collect demos for pick_cube and write their videos\n"
               "  gcr tasks                 list the simulated tasks\n"
               "  gcr COMMAND --help        details of one command",
    )
    parser.add_argument("--version", action="version", version=f"gcr {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("tasks", help="list the simulated tasks and their settings", formatter_class=_FMT,
                       description="List every task with its simulator, fixed episode length, control rate, "
                                   "action dimensions (all in [-1, 1]), end-effector rotation mode and robots.")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=cmd_tasks)

    p = sub.add_parser(
        "collect", help="roll out scripted experts/failures and write an HDF5 dataset", formatter_class=_FMT,
        description="Run noisy scripted experts (and optionally near-miss and random failures) in a task and "
                    "store every episode with images, proprioception, actions, rewards and success. "
                    "Near-miss episodes end with the arm at the goal pose without the task done: the reward "
                    "hack a learned reward must not fall for. Ctrl-C keeps the episodes already written.",
        epilog="examples:\n  gcr collect --task lift --expert 20 --near-miss 10 --out data/lift.hdf5\n"
               "  gcr collect --task can --expert 10 --embodiment iiwa --cameras front --out data/can_iiwa.hdf5")
    p.add_argument("--task", required=True, help="task name (see `gcr tasks`)")
    p.add_argument("--out", type=Path, help="output .hdf5 (default data/<task>_demos.hdf5)")
    p.add_argument("--expert", type=int, default=10, help="number of expert episodes (default 10)")
    p.add_argument("--near-miss", type=int, default=0, help="number of near-miss failure episodes")
    p.add_argument("--random", type=int, default=0, help="number of random-motion episodes")
    p.add_argument("--seed", type=int, default=0, help="first seed; episode i uses seed+i")
    p.add_argument("--action-noise", type=float, default=0.1, help="std of Gaussian noise on expert actions")
    p.add_argument("--post-success-steps", type=int, default=10,
                   help="end a successful episode this many steps after the first success (default 10)")
    p.add_argument("--full-length", action="store_true", help="never end early: record the full fixed length")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--overwrite", action="store_true", help="replace an existing output file")
    g.add_argument("--append", action="store_true", help="add episodes to an existing output file")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_env_options(p)
    p.set_defaults(func=cmd_collect)

    p = sub.add_parser(
        "quickstart", help="the main job on an embedded default: pick_cube demos and their videos",
        formatter_class=_FMT,
        description="Collect a small pick_cube dataset with the scripted expert (plus near-miss and random "
                    "failures), export one mp4 per episode with a contact sheet, and summarise the dataset.")
    p.add_argument("--out", default="outputs/quickstart", help="output folder (default outputs/quickstart)")
    p.add_argument("--expert", type=int, default=8)
    p.add_argument("--near-miss", type=int, default=3)
    p.add_argument("--random", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--overwrite", action="store_true", help="replace outputs of an earlier run")
    p.set_defaults(func=cmd_quickstart)

    add_dataset_commands(sub)
    from gcr.reward.cli import add_reward_commands

    add_reward_commands(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except GcrError as e:
        print(f"gcr: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("gcr: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
