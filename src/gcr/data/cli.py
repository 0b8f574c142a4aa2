"""``gcr dataset ...``: inspect, export and import datasets from the command line.

Each leaf parser sets ``func``; the top-level CLI calls ``args.func(args)`` and prints any GcrError.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

_FMT = argparse.RawDescriptionHelpFormatter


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
    summary = export_videos(args.file, out, camera=args.camera, episodes=args.episodes, fps=args.fps,
                            contact_sheet=not args.no_contact_sheet, overwrite=args.overwrite)
    print(summary)
    return 0


def cmd_import_videos(args: argparse.Namespace) -> int:
    from gcr.data.video import import_videos

    summary = import_videos(args.dir, args.out, task=args.task, size=args.size, camera=args.camera,
                            success=args.success, embodiment=args.embodiment, sidecar=args.labels,
                            overwrite=args.overwrite, fps=args.fps, skip_bad=args.skip_bad)
    print(summary)
    return 0


def add_dataset_commands(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``dataset`` with ``info``, ``export-video`` and ``import-videos``; returns its parser."""
    ds = subparsers.add_parser(
        "dataset", help="inspect, export and import episode datasets (.hdf5)", formatter_class=_FMT,
        description="Work with gcr episode datasets. They use robomimic's HDF5 layout, so robomimic and "
                    "MimicGen files work here too.",
        epilog="examples:\n  gcr dataset info demos.hdf5\n  gcr dataset export-video demos.hdf5 --episodes 0,1\n"
               "  gcr dataset import-videos clips/ --task lift --out clips.hdf5 --success")

    def _help(_: argparse.Namespace) -> int:
        ds.print_help()
        return 2

    ds.set_defaults(func=_help)
    sub = ds.add_subparsers(dest="dataset_command", metavar="COMMAND")

    p = sub.add_parser(
        "info", help="summarise a dataset: episodes, lengths, success rate, cameras", formatter_class=_FMT,
        description="Print what a dataset holds (episode count and lengths, success rate, kinds, cameras, "
                    "embodiments, tasks, control rate, file size) without loading any frames, so it is "
                    "fast on large files. Check a collection before training on it.",
        epilog="example:\n  gcr dataset info runs/lift/demos.hdf5 --json > info.json")
    p.add_argument("file", type=Path, help="dataset .hdf5 (gcr, robomimic or MimicGen)")
    fmt = p.add_mutually_exclusive_group()
    fmt.add_argument("--json", action="store_true", help="print machine-readable JSON instead of a table")
    fmt.add_argument("--markdown", action="store_true", help="print a Markdown table (for notes and issues)")
    p.set_defaults(func=cmd_info)

    p = sub.add_parser(
        "export-video", help="write each episode's camera as an mp4, plus a contact sheet",
        formatter_class=_FMT,
        description="Write one mp4 per episode, named by episode and outcome (demo_3_success.mp4, "
                    "demo_4_failed.mp4), at the episode's control rate, and a contact_sheet.png with 8 "
                    "frames per episode. Use it to see what the robot (or the video) actually did.",
        epilog="example:\n  gcr dataset export-video demos.hdf5 --out /tmp/demos --episodes 0,3,5 --camera wrist")
    p.add_argument("file", type=Path, help="dataset .hdf5")
    p.add_argument("--out", type=Path, help="output folder (default: <file stem>_videos next to the file)")
    p.add_argument("--camera", default="front", help="camera to export (default: front; see `info`)")
    p.add_argument("--episodes", type=_episodes,
                   help="episode indices to export, e.g. 0,3,5 or 2-4 (default: all)")
    p.add_argument("--fps", type=float, help="video frame rate (default: the episode's control rate, else 10)")
    p.add_argument("--no-contact-sheet", action="store_true", help="skip contact_sheet.png")
    p.add_argument("--overwrite", action="store_true", help="replace existing output files")
    p.set_defaults(func=cmd_export_video)

    p = sub.add_parser(
        "import-videos", help="turn a folder of videos into a dataset of passive episodes",
        formatter_class=_FMT,
        description="Read every video (mp4, webm, avi, mov, mkv) in DIR, center-crop and resize it, and "
                    "store each as one passive episode (no actions) for reward learning. Success and "
                    "embodiment per file come from a labels.csv/labels.json in DIR (columns "
                    "file,success,embodiment; success is 1/0, true/false or yes/no) or --labels; "
                    "--success/--failed and --embodiment are the defaults for files it does not list. "
                    "Every video needs a success label from one of these.",
        epilog="examples:\n  gcr dataset import-videos clips/ --task lift --out clips.hdf5 --success "
               "--embodiment human\n  gcr dataset import-videos clips/ --task lift --out clips.hdf5 "
               "--labels clips/labels.csv --fps 10 --skip-bad")
    p.add_argument("dir", type=Path, help="folder of video files (not searched recursively)")
    p.add_argument("--task", required=True, help="task name stored with every episode, e.g. lift")
    p.add_argument("--out", type=Path, required=True, help="output dataset .hdf5")
    p.add_argument("--size", type=_size, default=84, help="frame size: 84 (square) or HxW like 96x128 "
                   "(default: 84); frames are center-cropped to that aspect ratio, never stretched")
    p.add_argument("--camera", default="front", help="camera name to store the frames under (default: front)")
    ok = p.add_mutually_exclusive_group()
    ok.add_argument("--success", dest="success", action="store_const", const=True, default=None,
                    help="videos not in the labels file show the task being done")
    ok.add_argument("--failed", dest="success", action="store_const", const=False,
                    help="videos not in the labels file show failures")
    p.add_argument("--embodiment", help="embodiment for videos not in the labels file, e.g. human "
                   "(default: unknown)")
    p.add_argument("--labels", type=Path, help="labels CSV/JSON (default: DIR/labels.csv or DIR/labels.json)")
    p.add_argument("--fps", type=float, help="subsample to this frame rate (default: keep every frame)")
    p.add_argument("--skip-bad", action="store_true", help="skip videos that fail to decode instead of stopping")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output file")
    p.set_defaults(func=cmd_import_videos)
    return ds

