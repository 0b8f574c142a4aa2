"""``gcr experiment run|plan|report``: the paper's comparisons as grids of ``gcr train`` runs."""

from __future__ import annotations

import argparse
from pathlib import Path

_FMT = argparse.RawDescriptionHelpFormatter


def _experiment(args):
    from gcr.experiments.runner import Experiment
    from gcr.experiments.spec import ExperimentSpec

    spec = ExperimentSpec.load(args.spec)
    root = Path(args.dir) if args.dir else Path("runs") / "experiments" / spec.name
    return Experiment(spec, root, args.results)


def _stop_on_sigterm(signum, frame):
    raise KeyboardInterrupt  # as Ctrl-C: the running cells checkpoint and their records say "stopped"


def cmd_run(args: argparse.Namespace) -> int:
    import signal

    from gcr.experiments.spec import parse_only

    exp = _experiment(args)
    old = signal.signal(signal.SIGTERM, _stop_on_sigterm)  # `kill PID`, a shutdown: not left at "running"
    try:
        counts = exp.run(
            grids=args.grid,
            jobs=args.jobs,
            ray_address=args.ray,
            progress_every_s=args.progress_every,
            retry_failed=args.retry_failed,
            only=parse_only(args.only),
        )
    finally:
        signal.signal(signal.SIGTERM, old)
    if counts["stopped"]:
        return 130
    return 1 if counts["failed"] else 0


def cmd_plan(args: argparse.Namespace) -> int:
    from gcr.experiments.runner import default_jobs
    from gcr.experiments.spec import parse_only

    exp = _experiment(args)
    plans = exp.plan(args.grid, only=parse_only(args.only))
    exp.print_plan(plans, args.jobs or default_jobs(), lambda t: print(t))
    for p in plans:
        if p.action == "conflict":
            print(f"  conflict {p.cell.name}: {p.why}")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from gcr.experiments.comparison import write_report

    path = write_report(args.results, args.out)
    print(path.read_text())
    print(f"report: {path}; plots and CSVs beside it")
    return 0


def add_experiment_commands(subparsers) -> None:
    ex = subparsers.add_parser(
        "experiment",
        help="run the paper's comparisons from a spec file (resumable; local or Ray)",
        formatter_class=_FMT,
        description="An experiment spec (TOML) names grids of runs: tasks x rewards x agents x demo counts x "
        "variants x seeds, with budgets and the datasets to collect. Each cell is an ordinary `gcr "
        "train` run folder. Finished cells are skipped, interrupted ones resumed, raised budgets "
        "extend finished runs; Ctrl-C or kill -9 loses no finished cell.",
        epilog="examples:\n  gcr experiment plan experiments/paper_cpu.toml\n"
        "  gcr experiment run experiments/paper_cpu.toml --grid table1_pick_cube\n"
        "  gcr experiment run experiments/paper_cpu.toml --grid fig5_pick_cube_crop --only reward=gcr,sparse\n"
        "  gcr experiment run experiments/paper_gpu.toml --ray auto\n"
        "  gcr experiment report runs/experiments/paper_cpu",
    )
    sub = ex.add_subparsers(dest="experiment_command", metavar="ACTION")
    ex.set_defaults(func=lambda a: ex.print_help() or 2)

    def common(p):
        p.add_argument("spec", help="the experiment spec (.toml), e.g. experiments/paper_cpu.toml")
        p.add_argument("--dir", help="experiment folder: data, run folders, logs (default runs/experiments/NAME)")
        p.add_argument(
            "--results",
            help="where the compact, committable results go (default: the spec's `results`, else DIR/results)",
        )
        p.add_argument("--grid", nargs="+", metavar="NAME", help="only these grids of the spec")
        p.add_argument(
            "--only",
            action="append",
            metavar="FIELD=VALUE[,VALUE]",
            help="only the cells with one of these values of FIELD (task, reward, agent, demos, variant, seed); "
            "repeat for several fields, e.g. --only reward=oracle,sparse,gcr --only seed=1,2,3: a part of a grid "
            "first, the rest in a later run",
        )
        p.add_argument("--jobs", type=int, help="cells at a time (default: one per two cores)")

    p = sub.add_parser(
        "run",
        help="run the cells of a spec (skips finished ones, resumes interrupted ones)",
        formatter_class=_FMT,
        description="Print the plan with the expected wall time of each cell, collect the spec's "
        "datasets, then run the cells: `gcr train` child processes, several at a time "
        "with --jobs, or one Ray task per cell with --ray. A progress line every "
        "--progress-every seconds shows cells finished / running / left / failed and "
        "an ETA. A cell that crashes 3 times is marked failed and the others go on; a "
        "spec change that would mix two settings in one cell folder is refused.",
    )
    common(p)
    p.add_argument(
        "--ray",
        metavar="ADDRESS",
        help="run the cells as Ray tasks: a cluster address, 'auto', or 'local' (start one here); "
        "workers must see the experiment folder (shared file system or one machine); results "
        "come back to this folder",
    )
    p.add_argument("--progress-every", type=float, default=60.0, help="seconds between progress lines (default 60)")
    p.add_argument(
        "--retry-failed", action="store_true", help="run cells again that crashed 3 times (after you fixed the cause)"
    )
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("plan", help="what `run` would do, with expected wall times; runs nothing", formatter_class=_FMT)
    common(p)
    p.set_defaults(func=cmd_plan)

    p = sub.add_parser(
        "report",
        help="bars, curves, Table I, CSVs and the reward-hacking check of the results",
        formatter_class=_FMT,
        description="From the compact results of an experiment: Fig. 5-style bars (cumulative "
        "return normalised by the best run of the task), learning curves (mean ± std "
        "bands), a Table I-style Markdown table (bold within one std of the best), "
        "CSVs of every number, and for each learned reward Φ of the runs' last failed "
        "episodes vs the successful videos.",
    )
    p.add_argument("results", help="a results folder, or an experiment folder holding results/")
    p.add_argument("--out", help="output folder (default RESULTS/report)")
    p.set_defaults(func=cmd_report)
