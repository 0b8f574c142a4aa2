"""``gcr train``, ``gcr serve``, ``gcr keys``, ``gcr report`` and ``gcr eval``."""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from pathlib import Path

from gcr.config_overrides import parse_options
from gcr.errors import GcrError

_FMT = argparse.RawDescriptionHelpFormatter


def build_config(args: argparse.Namespace):
    from gcr.config import TrainConfig

    cpu = args.cpu if args.cpu is not None else not _has_cuda()
    changes: dict = {"reward": args.reward, "agent": args.agent, "seed": args.seed}
    if args.demos:
        changes["demos"] = str(args.demos)
    if args.videos:
        changes["videos"] = tuple(str(v) for v in args.videos)
    cfg = TrainConfig.preset(args.task, cpu=cpu, **changes)
    env, budget, reward, learner, runtime, actor, goal, hil = {}, {}, {}, {}, {}, {}, {}, {}
    if args.image_size:
        env["image_size"] = args.image_size
    if args.realtime:
        env["realtime"] = True
    if args.env_steps is not None:
        budget["env_steps"] = args.env_steps
    if args.minutes is not None:
        budget["minutes"] = args.minutes
        if args.env_steps is None:
            budget["env_steps"] = None
    if args.reward_init:
        reward["init"] = str(args.reward_init)
    if args.pretrain_steps is not None:
        reward["pretrain_steps"] = args.pretrain_steps
    if args.num_demos is not None:
        learner["num_demos"] = args.num_demos
    if args.lockstep is not None:
        actor["max_steps_per_update"] = args.lockstep
    for name in ("host", "bind_host", "base_port"):
        if getattr(args, name) is not None:
            runtime[name] = getattr(args, name)
    if args.keys:
        runtime["keys_dir"] = str(args.keys)
    if args.remote_actor:
        runtime["remote_actor"] = True
    if args.placement:
        runtime["placement"] = args.placement
    if args.no_auto_restart:
        runtime["auto_restart"] = 0
    if args.wandb:
        runtime["wandb"] = True
    for name in ("wandb_project", "wandb_name", "wandb_mode"):
        if getattr(args, name) is not None:
            runtime[name] = getattr(args, name)
    if args.wandb_dir is not None:
        runtime["wandb_dir"] = str(args.wandb_dir.resolve())
    if args.goal_classifier:
        goal["classifier"] = args.goal_classifier
    if args.goal_option:
        goal["options"] = parse_options(args.goal_option, "--goal-option")
    if args.intervene:
        device = args.intervene
        if device.startswith("scripted:"):  # the roles may run elsewhere: name the file absolutely
            device = "scripted:" + os.path.abspath(device.removeprefix("scripted:"))
        hil["device"] = device
    if args.intervene_option:
        hil["options"] = parse_options(args.intervene_option, "--intervene-option")
    sections = {
        "env": env,
        "budget": budget,
        "reward_model": reward,
        "learner": learner,
        "runtime": runtime,
        "actor": actor,
        "goal": goal,
        "interventions": hil,
    }
    cfg.update(**{k: v for k, v in sections.items() if v})
    cfg.apply_overrides(args.set)
    return cfg


def _has_cuda() -> bool:
    try:
        import torch

        return torch.cuda.is_available()
    except ImportError:
        return False


def open_run(run_dir, *, progress: bool = True, stream=None):
    """The run folder's placement: an :class:`~gcr.runtime.inprocess.InProcessRun` or a
    :class:`~gcr.runtime.run.TrainingRun` (five processes)."""
    from gcr.config import TrainConfig
    from gcr.runtime.inprocess import InProcessRun, resolve_placement
    from gcr.runtime.run import TrainingRun

    cls = InProcessRun if resolve_placement(TrainConfig.load(run_dir)) == "inprocess" else TrainingRun
    return cls(run_dir, progress=progress, stream=stream)


def cmd_train(args: argparse.Namespace) -> int:
    from gcr.runtime.run import create_run

    if args.resume:
        run_dir = Path(args.resume)
        if not (run_dir / "config.json").exists():
            raise GcrError(f"{run_dir} is not a run folder (no config.json); start one with `gcr train --run DIR ...`")
        if args.set:
            from gcr.config import TrainConfig
            from gcr.runtime.inprocess import resolve_placement

            cfg = TrainConfig.load(run_dir)
            before = resolve_placement(cfg)
            cfg.apply_overrides(args.set)
            cfg.validate()
            if resolve_placement(cfg) != before:
                raise GcrError(
                    f"{run_dir} was trained {'in one process' if before == 'inprocess' else 'as five processes'}; "
                    f"a run keeps its placement (their checkpoints differ). Start a new run for the other one"
                )
            cfg.save(run_dir / "config.json")
        print(f"gcr train: resuming {run_dir}", file=sys.stderr, flush=True)
    else:
        cfg = build_config(args)
        if args.print_config:
            print(json.dumps(cfg.to_dict(), indent=2))
            return 0
        run_dir = (
            Path(args.run)
            if args.run
            else Path("runs") / (f"{cfg.task}-{cfg.reward}-{cfg.agent}-s{cfg.seed}-{time.strftime('%Y%m%d-%H%M%S')}")
        )
        create_run(run_dir, cfg, overwrite=args.overwrite)
        b = cfg.budget
        budget = " and ".join(
            x
            for x in (
                f"{b.env_steps:,} env steps" if b.env_steps else "",
                f"{b.minutes:g} minutes" if b.minutes else "",
            )
            if x
        )
        print(
            f"gcr train: {cfg.task}, reward {cfg.reward}, agent {cfg.agent}, seed {cfg.seed}, preset "
            f"{cfg.preset_name}; budget {budget}; run folder {run_dir}",
            file=sys.stderr,
            flush=True,
        )
    why = open_run(run_dir, progress=not args.quiet).run()
    return 0 if why and ("budget" in why or "interrupted" in why or "signal" in why) else 1


def cmd_serve(args: argparse.Namespace) -> int:
    from gcr.config import ROLES, TrainConfig
    from gcr.runtime.roles.common import KEY_ENV, ROLE_TARGETS, addresses_for
    from gcr.runtime.supervisor import RoleContext, thread_env

    run_dir = Path(args.run)
    cfg = TrainConfig.load(run_dir)
    if args.role not in ROLES:
        raise GcrError(f"unknown role {args.role!r}; roles: {', '.join(ROLES)}")
    if args.host:
        cfg.runtime.host = args.host
    if args.bind_host:
        cfg.runtime.bind_host = args.bind_host
    if args.base_port:
        cfg.runtime.base_port = args.base_port
    if args.keys:
        cfg.runtime.keys_dir = str(Path(args.keys).resolve())
    if args.key_name:
        os.environ[KEY_ENV] = args.key_name
    state = run_dir / args.role
    has_state = state.exists() and any(
        p.name in ("LATEST", "state.json", "transitions_log", "negatives_log") for p in state.iterdir()
    )
    if has_state and not args.rejoin:
        raise GcrError(
            f"{state} holds this role's state from a running or earlier run; pass --rejoin to continue "
            "from it (nothing it stored is lost)"
        )
    addresses = addresses_for(cfg)
    if args.print_addresses:
        print(json.dumps(addresses.to_dict(), indent=2))
        return 0
    threads = int(cfg.runtime.threads.get(args.role, 1))
    for var, value in thread_env(threads).items():
        os.environ.setdefault(var, value)
    incarnation = (int(time.time()) % 1_000_000) if args.rejoin else 0
    ctx = RoleContext(args.role, incarnation, threads)
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: ctx.stop_event.set())
    import logging

    logging.basicConfig(
        level=os.environ.get("GCR_LOG_LEVEL", "INFO"),
        format=f"%(asctime)s {args.role}[%(process)d] %(levelname)s %(name)s: %(message)s",
    )
    from gcr.runtime.launch import resolve

    print(
        f"gcr serve: {args.role} of {run_dir} ({'rejoining' if args.rejoin else 'fresh'}); channels on "
        f"{cfg.runtime.host}:{cfg.runtime.base_port}..; Ctrl-C stops it",
        file=sys.stderr,
        flush=True,
    )
    fn = resolve(ROLE_TARGETS[args.role])
    return int(fn(ctx, run_dir=str(run_dir), addresses=addresses.to_dict()) or 0)


def cmd_keys(args: argparse.Namespace) -> int:
    from gcr.messaging.keys import generate_keys

    clients = [c.strip() for c in args.clients.split(",") if c.strip()]
    ring = generate_keys(args.dir, clients=clients, overwrite=args.overwrite)
    print(
        f"CURVE keys in {ring.directory}: server.key(+_secret), client key pairs {', '.join(clients)}, "
        f"{ring.authorized_dir.name}/ (the clients the server admits).\nCopy the folder to every host and pass "
        f"--keys {ring.directory} to `gcr train` and `gcr serve` (and --key-name NAME for a client other than "
        f"'client')."
    )
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from gcr.experiments.report import write_report

    out = write_report(args.run)
    print((out / "summary.md").read_text())
    print(f"plots: {out / 'curves.png'}, {out / 'runtime.png'}")
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    from gcr.experiments.evaluate import evaluate

    s = evaluate(
        args.run,
        episodes=args.episodes,
        videos=args.videos,
        out=args.out,
        seed=args.seed,
        stochastic=args.stochastic,
        progress=not args.quiet,
    )
    out = Path(args.out) if args.out else Path(args.run) / "eval"
    from gcr.loggers import log_eval_to_wandb

    log_eval_to_wandb(args.run, s, out)  # a run trained with --wandb gets its eval videos as media
    print(
        f"success rate {100 * s['success_rate']:.0f}% over {s['episodes']} episodes (checkpoint at "
        f"{s['env_steps']} env steps); {out / 'eval.md'}, videos in {out}"
    )
    return 0


def _add_address_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("addresses (robot PC + GPU server)")
    g.add_argument(
        "--host", help="host the roles connect to (default 127.0.0.1; the GPU server's address for a remote actor)"
    )
    g.add_argument("--bind-host", help="interface to bind, e.g. 0.0.0.0 (non-loopback needs --keys)")
    g.add_argument("--base-port", type=int, help="first of 8 consecutive ports (default: 5555, or a free range)")
    g.add_argument("--keys", type=Path, help="CURVE keys folder from `gcr keys DIR` (required off loopback)")


def add_runtime_commands(sub) -> None:
    """``gcr train``, ``serve``, ``keys``, ``report`` and ``eval``."""
    _add_train(sub)
    _add_serve(sub)
    _add_keys(sub)
    _add_report_and_eval(sub)


def _add_train(sub) -> None:
    p = sub.add_parser(
        "train",
        help="online RL with a learned reward: five roles, in one process or five, one command",
        formatter_class=_FMT,
        description="Run the actor, the RL learner, the reward learner, the reward predictor and the goal "
        "classifier, and write a run folder: config.json, metrics.csv, episodes.csv, TensorBoard events, "
        "checkpoints and, at the end, report/curves.png and report/summary.md. A simulated task on this host "
        "runs them in one process on a schedule counted in env steps (--placement inprocess: the same seed "
        "gives the same run); a robot, another host, a goal-classifier service or --intervene runs them as "
        "supervised processes over ZeroMQ (--placement processes). Ctrl-C stops cleanly; "
        "`gcr train --resume RUN` continues, also after kill -9.",
        epilog="examples:\n"
        "  gcr train --task pick_cube --reward gcr --agent rlpd --demos demos.hdf5 --videos demos.hdf5\n"
        "  gcr train --task pick_cube --reward sparse --agent rlpd --demos demos.hdf5 --env-steps 5000\n"
        "  gcr train --resume runs/pick_cube-gcr-rlpd-s0-20250101-120000\n"
        "  gcr train ... --realtime --intervene spacemouse        (a human in the loop, HIL-SERL)\n"
        "  gcr train ... --bind-host 0.0.0.0 --host 10.0.0.5 --keys keys/ --remote-actor   (GPU server)\n"
        "  gcr serve actor --run RUN --host 10.0.0.5 --keys keys/                             (robot PC)\n"
        "rewards: sparse (the task's 0/1), vip-frozen, vip-online, gcr (SC), gcr-abs (absolute "
        "shaping), gcr-ic (InfoNCE);\n  oracle (the control: GCR's shaping with a hand-written Φ of the "
        "simulator's state, the ceiling a learned Φ\n  can reach; pick_cube, lift, can, stack; in-process; "
        "gcr.reward.oracle);\n  baselines from the same videos, trained online on the agent's "
        "frames: r2r (Rank2Reward), gail, vice, airl\n  (R' = 10·R + r(s'), set the scale with --set "
        "reward_model.irl_reward_scale=C)\nagents: sac (state), drq (pixels), rlpd (state + demos)",
    )
    _train_what_options(p)
    _train_how_options(p)
    _train_wandb_options(p)
    p.add_argument("--print-config", action="store_true", help="print the resolved config as JSON and exit")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    _add_address_options(p)
    p.set_defaults(func=cmd_train)


def _train_what_options(p) -> None:
    """What is trained: task, reward, agent, data, budget, preset."""
    from gcr.config import AGENTS, REWARDS

    p.add_argument("--task", default="pick_cube", help="task (see `gcr tasks`; default pick_cube)")
    p.add_argument(
        "--reward",
        choices=REWARDS,
        default="gcr",
        help="the reward the agent learns from (default gcr; see the list below: oracle is the state-based control)",
    )
    p.add_argument("--agent", choices=AGENTS, default="rlpd")
    p.add_argument("--demos", type=Path, help="HDF5 demos with actions (RLPD; also the reward's videos by default)")
    p.add_argument("--videos", type=Path, nargs="+", help="HDF5 passive videos for the reward model")
    p.add_argument("--run", help="run folder (default runs/TASK-REWARD-AGENT-sSEED-TIME)")
    p.add_argument("--resume", metavar="RUN", help="continue the run in this folder where it stopped")
    p.add_argument("--seed", type=int, default=0)
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--cpu",
        dest="cpu",
        action="store_true",
        default=None,
        help="the two-core CPU preset (default when there is no CUDA): 48x48 images, 10 critics at batch 128, ...",
    )
    g.add_argument("--paper", dest="cpu", action="store_false", help="the paper's settings (GPU)")
    p.add_argument("--env-steps", type=int, help="budget in env steps (default: the preset's)")
    p.add_argument("--minutes", type=float, help="budget in wall minutes (with --env-steps: whichever comes first)")
    p.add_argument("--num-demos", type=int, help="use at most N successful demos (RLPD)")
    p.add_argument("--image-size", type=int, help="camera size (CPU preset 48, paper 84)")
    p.add_argument(
        "--reward-init",
        type=Path,
        metavar="CKPT",
        help="start the reward model from a `gcr reward train` checkpoint instead of pre-training",
    )
    p.add_argument("--pretrain-steps", type=int, help="reward pre-training steps when no --reward-init")


def _train_how_options(p) -> None:
    """How it runs: pacing, goal classifier, a human in the loop, overrides, placement, restarts."""
    p.add_argument("--realtime", action="store_true", help="pace the actor at the task's control rate")
    p.add_argument(
        "--lockstep",
        type=float,
        metavar="STEPS_PER_UPDATE",
        help="simulation only: the actor waits while more than this many env steps per learner update "
        "ahead (benchmarks on a loaded CPU); default: never waits",
    )
    p.add_argument(
        "--goal-classifier",
        metavar="SPEC",
        help="sim (default); detector, vlm or classifier (gcr.goals, options via --goal-option; see "
        "`gcr goal --help`); or a plug-in module:Class / file.py:Class",
    )
    p.add_argument("--goal-option", action="append", metavar="KEY=VALUE", help="option for the goal classifier")
    p.add_argument(
        "--intervene",
        metavar="DEVICE",
        help="a human in the loop (HIL-SERL): while the operator takes over on DEVICE the robot executes "
        "their action, flagged 'intervened' (RLPD: also drawn on the demo side); the stop key "
        "pauses the actor. DEVICE: keyboard, spacemouse, gamepad (gcr.teleop drivers), "
        "scripted:FILE.json or module:function; see the interventions section of --print-config",
    )
    p.add_argument("--intervene-option", action="append", metavar="KEY=VALUE", help="option for the --intervene device")
    p.add_argument(
        "--set",
        action="append",
        metavar="SECTION.FIELD=VALUE",
        help="any config field, e.g. sac.num_critics=10, learner.phi_max_lag=2, env.realtime=yes, "
        "runtime.threads.learner=2 (typed from the config; lists comma-separated); see "
        "--print-config",
    )
    p.add_argument(
        "--placement",
        choices=("auto", "inprocess", "processes"),
        help="where the roles run: inprocess (one process, deterministic: the default for a simulator on this "
        "host), processes (five over ZeroMQ: the default with --set env.robot=..., --remote-actor, another "
        "host, a goal-classifier service or --intervene)",
    )
    p.add_argument(
        "--remote-actor", action="store_true", help="do not start the actor here: wait for `gcr serve actor`"
    )
    p.add_argument(
        "--no-auto-restart",
        action="store_true",
        help="report a dead role but do not restart it (restart it with `gcr serve ROLE --rejoin`)",
    )
    p.add_argument("--overwrite", action="store_true", help="reuse a --run folder that holds a config")


def _train_wandb_options(p) -> None:
    g = p.add_argument_group("Weights & Biases (pip install 'gcr[wandb]')")
    g.add_argument(
        "--wandb",
        action="store_true",
        help="also log the metrics.csv scalars, the config and the kept failed episodes' videos to W&B "
        "(runtime.wandb); --resume continues the same W&B run",
    )
    g.add_argument("--wandb-project", metavar="PROJECT", help="W&B project (default gcr)")
    g.add_argument("--wandb-name", metavar="NAME", help="W&B run name (default: the run folder's name)")
    g.add_argument(
        "--wandb-mode",
        choices=("online", "offline", "disabled"),
        help="default: online when WANDB_API_KEY is set, else offline (upload later with `wandb sync`)",
    )
    g.add_argument("--wandb-dir", type=Path, metavar="DIR", help="where W&B writes its files (default: the run folder)")


def _add_serve(sub) -> None:
    from gcr.config import ROLES

    p = sub.add_parser(
        "serve",
        help="run one role of a run by itself (e.g. the actor on a robot PC)",
        formatter_class=_FMT,
        description="Start one role in the foreground with the run's config. Use it to put the actor on a robot PC "
        "and the rest on a GPU server, or to restart a role that died (--rejoin: it continues from its "
        "state in the run folder, and nothing it had stored is lost).",
        epilog="examples:\n  gcr serve reward_learner --run runs/x --rejoin\n"
        "  gcr serve actor --run runs/x --host 10.0.0.5 --keys keys/   (config.json copied from the server)",
    )
    p.add_argument("role", choices=ROLES)
    p.add_argument("--run", required=True, help="run folder with config.json")
    p.add_argument("--rejoin", action="store_true", help="continue from the role's saved state in the run folder")
    p.add_argument("--key-name", help="client key pair to present (default 'client')")
    p.add_argument("--print-addresses", action="store_true", help="print the channel addresses and exit")
    _add_address_options(p)
    p.set_defaults(func=cmd_serve)


def _add_keys(sub) -> None:
    p = sub.add_parser(
        "keys",
        help="create CURVE keys for runs across machines",
        formatter_class=_FMT,
        description="Create a server key pair and client key pairs (ZeroMQ CURVE). Any socket bound "
        "off loopback requires them: a client without an authorized key cannot inject "
        "transitions or weights.",
        epilog="example:\n  gcr keys keys/ && scp -r keys/ robot-pc:gcr/keys/",
    )
    p.add_argument("dir", type=Path)
    p.add_argument("--clients", default="client", help="comma-separated client names (default: client)")
    p.add_argument(
        "--overwrite", action="store_true", help="replace existing key pairs (every host needs the new ones)"
    )
    p.set_defaults(func=cmd_keys)


def _add_report_and_eval(sub) -> None:
    p = sub.add_parser(
        "report",
        help="learning curves and a summary of a run",
        formatter_class=_FMT,
        description="Write RUN/report/curves.png, runtime.png and summary.md from the run's CSVs "
        "(also done when `gcr train` ends).",
    )
    p.add_argument("run", type=Path)
    p.set_defaults(func=cmd_report)

    p = sub.add_parser(
        "eval",
        help="roll out a run's latest policy: success rate and videos",
        formatter_class=_FMT,
        description="Load the learner's latest checkpoint, run deterministic episodes on fresh seeds, "
        "and write eval.json, eval.md and mp4 videos (RUN/eval by default).",
    )
    p.add_argument("run", type=Path)
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--videos", type=int, default=3, help="save the first N episodes as mp4")
    p.add_argument("--out", type=Path)
    p.add_argument("--seed", type=int, default=10_000, help="first episode seed")
    p.add_argument("--stochastic", action="store_true", help="sample actions instead of the mean")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_eval)
