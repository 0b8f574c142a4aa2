"""``gcr dataset ...``: inspect, export and import datasets from the command line.

Each leaf parser sets ``func``; the top-level CLI calls ``args.func(args)`` and prints any GcrError.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

_FMT = argparse.RawDescriptionHelpFormatter
#: Copies of gcr.data.lerobot's READ_VERSIONS and SUCCESS_RULES (a test keeps them equal), so that
#: building the parser does not import av, h5py and pyarrow.
LEROBOT_READ_VERSIONS = ("v3.0", "v2.1", "v2.0")
LEROBOT_SUCCESS_RULES = ("auto", "all", "none", "last-reward", "any-reward")


def _episodes(text: str) -> list[int | str]:
    """``0,3,5``, ``2-4`` or ``demo_7`` entries, comma-separated."""
    out: list[int | str] = []
    for part in filter(None, (p.strip() for p in text.split(","))):
        try:
            if part.startswith("demo_"):
                out.append(part)
            elif "-" in part.lstrip("-"):
                lo, hi = part.split("-", 1)
                out.extend(range(int(lo), int(hi) + 1))
            else:
                out.append(int(part))
        except ValueError:
            raise argparse.ArgumentTypeError(f"bad episode {part!r}; use indices like 0,3,5 or 2-4") from None
    if not out:
        raise argparse.ArgumentTypeError("no episodes given; use e.g. --episodes 0,3,5")
    return out


def _size(text: str) -> int | tuple[int, int]:
    """``84`` (square) or ``96x128`` (HxW)."""
    try:
        if "x" in text.lower():
            h, w = text.lower().split("x")
            return int(h), int(w)
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"bad size {text!r}; use 84 or HxW like 96x128") from None


def cmd_info(args: argparse.Namespace) -> int:
    from gcr.data.hdf5 import dataset_info, info_markdown, info_table

    info = dataset_info(args.file)
    if args.json:
        print(json.dumps(info, indent=2))
    elif args.markdown:
        print(info_markdown(info))
    else:
        from gcr.tables import print_table

        print_table(info_table(info))
    return 0


def cmd_export_video(args: argparse.Namespace) -> int:
    from gcr.data.video import export_videos

    out = args.out or Path(args.file).with_name(Path(args.file).stem + "_videos")
    summary = export_videos(
        args.file,
        out,
        camera=args.camera,
        episodes=args.episodes,
        fps=args.fps,
        contact_sheet=not args.no_contact_sheet,
        overwrite=args.overwrite,
    )
    print(summary)
    return 0


def cmd_import_videos(args: argparse.Namespace) -> int:
    from gcr.data.video import import_videos

    summary = import_videos(
        args.dir,
        args.out,
        task=args.task,
        size=args.size,
        camera=args.camera,
        success=args.success,
        embodiment=args.embodiment,
        sidecar=args.labels,
        overwrite=args.overwrite,
        fps=args.fps,
        skip_bad=args.skip_bad,
    )
    print(summary)
    return 0


def cmd_import_lerobot(args: argparse.Namespace) -> int:
    from gcr.data.lerobot import import_lerobot

    summary = import_lerobot(
        args.dir,
        args.out,
        camera=args.camera,
        success=args.success,
        success_column=args.success_column,
        size=args.size,
        task=args.task,
        embodiment=args.embodiment,
        kind=args.kind,
        actions=not args.no_actions,
        overwrite=args.overwrite,
    )
    print(summary)
    return 0


def cmd_export_lerobot(args: argparse.Namespace) -> int:
    from gcr.data.lerobot import export_lerobot

    summary = export_lerobot(
        args.file,
        args.out,
        fps=args.fps,
        camera=args.camera,
        episodes=args.episodes,
        actions=not args.no_actions,
        episodes_per_file=args.episodes_per_file,
        overwrite=args.overwrite,
    )
    print(summary)
    return 0


def add_dataset_commands(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``dataset`` with ``info``, ``export-video``, ``import-videos``, ``import-lerobot`` and
    ``export-lerobot``; returns its parser."""
    ds = subparsers.add_parser(
        "dataset",
        help="inspect, export and import episode datasets (.hdf5)",
        formatter_class=_FMT,
        description="Work with gcr episode datasets. They use robomimic's HDF5 layout, so robomimic and "
        "MimicGen files work here too.",
        epilog="examples:\n  gcr dataset info demos.hdf5\n  gcr dataset export-video demos.hdf5 --episodes 0,1\n"
        "  gcr dataset import-videos clips/ --task lift --out clips.hdf5 --success\n"
        "  gcr dataset import-lerobot ~/so100_pick --out so100.hdf5 --camera front\n"
        "  gcr dataset export-lerobot demos.hdf5 --out demos_lerobot",
    )

    def _help(_: argparse.Namespace) -> int:
        ds.print_help()
        return 2

    ds.set_defaults(func=_help)
    sub = ds.add_subparsers(dest="dataset_command", metavar="COMMAND")

    p = sub.add_parser(
        "info",
        help="summarise a dataset: episodes, lengths, success rate, cameras",
        formatter_class=_FMT,
        description="Print what a dataset holds (episode count and lengths, success rate, kinds, cameras, "
        "embodiments, tasks, control rate, file size) without loading any frames, so it is "
        "fast on large files. Check a collection before training on it.",
        epilog="example:\n  gcr dataset info runs/lift/demos.hdf5 --json > info.json",
    )
    p.add_argument("file", type=Path, help="dataset .hdf5 (gcr, robomimic or MimicGen)")
    fmt = p.add_mutually_exclusive_group()
    fmt.add_argument("--json", action="store_true", help="print machine-readable JSON instead of a table")
    fmt.add_argument("--markdown", action="store_true", help="print a Markdown table (for notes and issues)")
    p.set_defaults(func=cmd_info)

    p = sub.add_parser(
        "export-video",
        help="write each episode's camera as an mp4, plus a contact sheet",
        formatter_class=_FMT,
        description="Write one mp4 per episode, named by episode and outcome (demo_3_success.mp4, "
        "demo_4_failed.mp4), at the episode's control rate, and a contact_sheet.png with 8 "
        "frames per episode. Use it to see what the robot (or the video) actually did.",
        epilog="example:\n  gcr dataset export-video demos.hdf5 --out /tmp/demos --episodes 0,3,5 --camera wrist",
    )
    p.add_argument("file", type=Path, help="dataset .hdf5")
    p.add_argument("--out", type=Path, help="output folder (default: <file stem>_videos next to the file)")
    p.add_argument("--camera", default="front", help="camera to export (default: front; see `info`)")
    p.add_argument("--episodes", type=_episodes, help="episode indices to export, e.g. 0,3,5 or 2-4 (default: all)")
    p.add_argument("--fps", type=float, help="video frame rate (default: the episode's control rate, else 10)")
    p.add_argument("--no-contact-sheet", action="store_true", help="skip contact_sheet.png")
    p.add_argument("--overwrite", action="store_true", help="replace existing output files")
    p.set_defaults(func=cmd_export_video)

    p = sub.add_parser(
        "import-videos",
        help="turn a folder of videos into a dataset of passive episodes",
        formatter_class=_FMT,
        description="Read every video (mp4, webm, avi, mov, mkv) in DIR, center-crop and resize it, and "
        "store each as one passive episode (no actions) for reward learning. Success and "
        "embodiment per file come from a labels.csv/labels.json in DIR (columns "
        "file,success,embodiment; success is 1/0, true/false or yes/no) or --labels; "
        "--success/--failed and --embodiment are the defaults for files it does not list. "
        "Every video needs a success label from one of these.",
        epilog="examples:\n  gcr dataset import-videos clips/ --task lift --out clips.hdf5 --success "
        "--embodiment human\n  gcr dataset import-videos clips/ --task lift --out clips.hdf5 "
        "--labels clips/labels.csv --fps 10 --skip-bad",
    )
    p.add_argument("dir", type=Path, help="folder of video files (not searched recursively)")
    p.add_argument("--task", required=True, help="task name stored with every episode, e.g. lift")
    p.add_argument("--out", type=Path, required=True, help="output dataset .hdf5")
    p.add_argument(
        "--size",
        type=_size,
        default=84,
        help="frame size: 84 (square) or HxW like 96x128 "
        "(default: 84); frames are center-cropped to that aspect ratio, never stretched",
    )
    p.add_argument("--camera", default="front", help="camera name to store the frames under (default: front)")
    ok = p.add_mutually_exclusive_group()
    ok.add_argument(
        "--success",
        dest="success",
        action="store_const",
        const=True,
        default=None,
        help="videos not in the labels file show the task being done",
    )
    ok.add_argument(
        "--failed",
        dest="success",
        action="store_const",
        const=False,
        help="videos not in the labels file show failures",
    )
    p.add_argument("--embodiment", help="embodiment for videos not in the labels file, e.g. human (default: unknown)")
    p.add_argument("--labels", type=Path, help="labels CSV/JSON (default: DIR/labels.csv or DIR/labels.json)")
    p.add_argument("--fps", type=float, help="subsample to this frame rate (default: keep every frame)")
    p.add_argument("--skip-bad", action="store_true", help="skip videos that fail to decode instead of stopping")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output file")
    p.set_defaults(func=cmd_import_videos)

    p = sub.add_parser(
        "import-lerobot",
        help="read a local LeRobotDataset folder (v3.0, v2.1, v2.0) into a dataset",
        formatter_class=_FMT,
        description="Read a LeRobotDataset folder (meta/info.json, data/ parquet, videos/ mp4; layout versions "
        f"{', '.join(LEROBOT_READ_VERSIONS)}) into one gcr episode per LeRobot episode. Frames come from the "
        "chosen cameras; observation.state becomes proprio, observation.environment_state privileged. "
        "When the dataset has an `action` feature the episodes keep their actions (and next.reward, "
        "next.success), so they can serve as RLPD demos; LeRobot records no observation after the "
        "last action, so the last frame is repeated as the final observation (a folder written by "
        "export-lerobot round-trips exactly). Without actions they are passive videos for the reward.",
        epilog="success (--success):\n"
        "  auto         gcr's own flag (export-lerobot), else any next.success, else last next.reward > 0\n"
        "  all / none   every episode succeeded / failed\n"
        "  last-reward  the last frame's next.reward > 0 (HIL-SERL's convention)\n"
        "  any-reward   any next.reward > 0\n"
        "  --success-column NAME: any true value of that per-frame column\n\n"
        "examples:\n  gcr dataset import-lerobot ~/hil_serl_cube --out cube.hdf5 --camera front --size 128\n"
        "  gcr dataset import-lerobot ~/so100_pick --out so100.hdf5 --success all --no-actions",
    )
    p.add_argument("dir", type=Path, help="LeRobot dataset folder (the one holding meta/info.json)")
    p.add_argument("--out", type=Path, required=True, help="output dataset .hdf5")
    p.add_argument(
        "--camera",
        help="cameras to import, comma-separated: front or observation.images.front "
        "(default: all; they must share one image size unless --size is given)",
    )
    p.add_argument(
        "--size",
        type=_size,
        help="resize frames to 84 (square) or HxW like 96x128, center-cropping "
        "to that aspect ratio (default: keep the dataset's size)",
    )
    p.add_argument(
        "--success",
        choices=LEROBOT_SUCCESS_RULES,
        default="auto",
        help="how to tell successful episodes (default: auto; see below)",
    )
    p.add_argument(
        "--success-column",
        help="per-frame column whose any true value marks success, e.g. next.success or complementary_info.success",
    )
    p.add_argument("--task", help="task name for every episode (default: the dataset's task text)")
    p.add_argument("--embodiment", help="embodiment for every episode (default: info.json's robot_type)")
    p.add_argument("--kind", help="episode kind (default: teleop with actions, video without)")
    p.add_argument("--no-actions", action="store_true", help="import frames only, as passive videos")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output file")
    p.set_defaults(func=cmd_import_lerobot)

    p = sub.add_parser(
        "export-lerobot",
        help="write a dataset as a LeRobotDataset v3.0 folder",
        formatter_class=_FMT,
        description="Write episodes as a LeRobotDataset v3.0 folder: data/ parquet (action, observation.state, "
        "observation.environment_state, next.reward, next.success, next.done, timestamp, indices), "
        "one H.264 mp4 per camera per file under videos/, and meta/ (info.json, stats.json, "
        "tasks.parquet, episodes/). An episode with T actions gets T+1 rows: the last holds the "
        "observation after the final action and repeats that action. The folder is built beside --out "
        "and moved into place when complete.",
        epilog="example:\n  gcr dataset export-lerobot demos.hdf5 --out demos_lerobot --camera front --episodes 0-9",
    )
    p.add_argument("file", type=Path, help="dataset .hdf5")
    p.add_argument("--out", type=Path, required=True, help="output folder (must not exist unless --overwrite)")
    p.add_argument(
        "--fps", type=float, help="frame rate, a whole number (default: the episodes' control rate, else 10)"
    )
    p.add_argument("--camera", help="cameras to write, comma-separated (default: all of the first episode's)")
    p.add_argument("--episodes", type=_episodes, help="episode indices, e.g. 0,3,5 or 2-4 (default: all)")
    p.add_argument("--no-actions", action="store_true", help="write frames (and states) only, no action feature")
    p.add_argument(
        "--episodes-per-file", type=int, default=500, help="episodes packed into one parquet/mp4 file (default: 500)"
    )
    p.add_argument("--overwrite", action="store_true", help="replace an existing output folder")
    p.set_defaults(func=cmd_export_lerobot)
    return ds
