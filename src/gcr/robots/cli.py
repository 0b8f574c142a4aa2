"""``gcr robot serve|estop|resume|status``: run a robot server, halt it, let it go on, look at it."""

from __future__ import annotations

import argparse
import importlib
import json
import logging
import os
import signal
import sys
import threading
from pathlib import Path

from gcr.errors import GcrError
from gcr.robots.protocol import DEFAULT_ADDRESS

_FMT = argparse.RawDescriptionHelpFormatter


def _cameras(text: str) -> tuple[str, ...]:
    return tuple(c.strip() for c in text.split(",") if c.strip())


def _transport(keys: Path | None):
    from gcr.messaging.transport import Transport

    return Transport(keys) if keys else Transport.default()


def _load_backend(spec: str):
    module, sep, name = spec.partition(":")
    if not sep or not module or not name:
        raise GcrError(f"--backend {spec!r}: expected MODULE:CLASS, e.g. my_arm:MyArm (a gcr.robots.RobotBackend)")
    try:
        cls = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as e:
        raise GcrError(f"--backend {spec!r}: cannot load it ({e}); is the module on PYTHONPATH?") from None
    return cls()


def cmd_serve(args: argparse.Namespace) -> int:
    from gcr.robots.backend import SimBackend
    from gcr.robots.protocol import SafetyLimits
    from gcr.robots.server import RobotServer, ServerConfig

    if bool(args.sim) == bool(args.backend):
        raise GcrError("give exactly one of --sim TASK (a simulated arm) or --backend MODULE:CLASS (a real one)")
    low, high = SafetyLimits.parse_box(args.workspace)
    config = ServerConfig(
        bind=args.bind,
        watchdog_s=args.watchdog_s,
        safety=SafetyLimits(max_action=args.max_action, workspace_low=low, workspace_high=high),
    )
    logging.basicConfig(
        level=os.environ.get("GCR_LOG_LEVEL", "INFO"),
        format="%(asctime)s robot-server[%(process)d] %(levelname)s %(name)s: %(message)s",
    )
    if args.sim:
        backend = SimBackend(
            args.sim,
            image_size=args.image_size,
            cameras=args.cameras,
            seed=args.seed,
            episode_length=args.episode_length,
        )
    elif args.backend == "franka":
        from gcr.envs.franka_tasks import SPECS as FRANKA_SPECS
        from gcr.robots.franka import FrankaBackend

        backend = FrankaBackend(
            args.franka_host,
            task=args.franka_task,
            cell=args.franka_cell,
            realtime=not args.franka_no_realtime,
            episode_length=args.episode_length or FRANKA_SPECS[args.franka_task].episode_length,
            workspace=(low, high) if low is not None else None,
        )
    else:
        backend = _load_backend(args.backend)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    try:
        server = RobotServer(backend, config, transport=_transport(args.keys))
    except BaseException:
        backend.close()
        raise
    with server:
        s = server.spec
        print(
            f"gcr robot serve: {s.task} ({'simulated' if s.simulator else 'real'} arm), {s.image_size} px cameras "
            f"{','.join(s.cameras)}, {s.control_hz:g} Hz, watchdog {args.watchdog_s:g} s, on {server.address}; "
            f"train with --set env.robot={server.address}; Ctrl-C stops it",
            file=sys.stderr,
            flush=True,
        )
        stop.wait()
        print(f"gcr robot serve: stopping; {json.dumps(server.status())}", file=sys.stderr, flush=True)
    return 0


def _client(args: argparse.Namespace):
    from gcr.robots.client import RobotClient

    return RobotClient(args.address, timeout_s=args.timeout, transport=_transport(args.keys))


def cmd_estop(args: argparse.Namespace) -> int:
    from gcr.robots.protocol import RobotError

    c = _client(args)
    try:
        c.estop(args.reason)
    except RobotError as e:
        raise RobotError(f"the e-stop was NOT delivered, halt the arm with its hardware e-stop: {e}") from None
    finally:
        c.close()
    print(f"gcr robot estop: {args.address} is halted; the client waits. Resume with `gcr robot resume {args.address}`")
    return 0


def cmd_resume(args: argparse.Namespace) -> int:
    c = _client(args)
    try:
        r = c.resume()
    finally:
        c.close()
    print(f"gcr robot resume: {args.address} " + ("resumed" if r.get("was_estopped") else "was not e-stopped"))
    return 0


def cmd_status(args: argparse.Namespace) -> int:
    c = _client(args)
    try:
        print(json.dumps(c.status(), indent=2))
    finally:
        c.close()
    return 0


def add_robot_commands(subparsers) -> argparse.ArgumentParser:
    rb = subparsers.add_parser(
        "robot",
        help="serve an arm (real or simulated) to `gcr train` over the network; e-stop it",
        formatter_class=_FMT,
        description="The actor talks to an arm through a robot server: observe, act (end-effector delta + gripper), "
        "reset, stop. The server clips actions to its limits, halts the arm when commands stop arriving "
        "(watchdog) and on e-stop. `gcr train --set env.robot=ADDRESS` trains through it.",
        epilog="example:\n  gcr robot serve --sim pick_cube --image-size 48 --cameras front &\n"
        "  gcr train --task pick_cube --cpu --image-size 48 --set env.robot=" + DEFAULT_ADDRESS + " ...\n"
        "  gcr robot estop " + DEFAULT_ADDRESS + "    # halt; the actor waits\n"
        "  gcr robot resume " + DEFAULT_ADDRESS,
    )
    rb.set_defaults(func=lambda a: (rb.print_help(), 2)[1])
    sub = rb.add_subparsers(dest="robot_command", metavar="COMMAND")

    p = sub.add_parser(
        "serve",
        help="serve a simulated task (--sim) or a real arm backend (--backend)",
        formatter_class=_FMT,
        description="Serve one arm until Ctrl-C. --sim TASK wraps a gcr simulator task, so a run can be "
        "tested through the same protocol a real robot uses; --backend franka drives a Franka through franky "
        "(pip install 'gcr[franka]'); --backend MODULE:CLASS loads your RobotBackend (start from "
        "gcr/robots/real_arm_template.py).",
    )
    p.add_argument("--sim", metavar="TASK", help="a simulated task (see `gcr tasks`)")
    p.add_argument(
        "--backend",
        metavar="MODULE:CLASS",
        help="a real arm: 'franka' (gcr.robots.franka on franky; --franka-host) or your gcr.robots.RobotBackend "
        "subclass",
    )
    p.add_argument("--franka-host", default="172.16.0.2", help="the Franka's FCI address (--backend franka)")
    p.add_argument(
        "--franka-task",
        default="franka_reach",
        choices=("franka_reach", "franka_pick_cube"),  # gcr.robots.franka.TASKS; not imported: startup
        help="the task the Franka serves (default franka_reach)",
    )
    p.add_argument(
        "--franka-cell",
        metavar="ADDRESS",
        help="franka_pick_cube: the ZeroMQ address that reports the cube's pose (gcr/robots/franka_cell.py for "
        "franky-sim; your camera or detector on hardware)",
    )
    p.add_argument(
        "--franka-no-realtime",
        action="store_true",
        help="do not require a realtime kernel (a franky-sim simulator; never on hardware)",
    )
    p.add_argument(
        "--bind",
        default=DEFAULT_ADDRESS,
        help=f"ZeroMQ address to bind (default {DEFAULT_ADDRESS}; a network address needs --keys)",
    )
    p.add_argument("--image-size", type=int, default=84, help="square camera images in pixels (default 84)")
    p.add_argument("--cameras", type=_cameras, default=("front", "wrist"), help="comma list (default front,wrist)")
    p.add_argument("--seed", type=int, default=None, help="simulator seed for resets without one")
    p.add_argument("--episode-length", type=int, default=None, help="episode length clients default to")
    p.add_argument(
        "--watchdog-s",
        type=float,
        default=1.0,
        help="halt the arm when no act arrived for this long (default 1; 0 = off)",
    )
    p.add_argument(
        "--max-action",
        type=float,
        default=1.0,
        help="clip every non-gripper action dimension to ±this per step (default 1 = the contract's range)",
    )
    p.add_argument(
        "--workspace",
        metavar="X0,Y0,Z0,X1,Y1,Z1",
        help="end-effector box in metres; actions that would leave it are shortened (and counted); the "
        "Franka backend keeps its task's box when none is given (gcr.robots.franka.WORKSPACES)",
    )
    p.add_argument("--keys", type=Path, help="CURVE keys directory (from `gcr keys`) for a network address")
    p.set_defaults(func=cmd_serve)

    for name, fn, text in (
        ("estop", cmd_estop, "halt the arm now; clients pause until resume"),
        ("resume", cmd_resume, "let an e-stopped arm move again; paused clients go on"),
        ("status", cmd_status, "the server's counters: acts, late answers, clips, e-stops"),
    ):
        p = sub.add_parser(name, help=text, description=text[0].upper() + text[1:] + ".", formatter_class=_FMT)
        p.add_argument("address", help="the robot server's address, e.g. " + DEFAULT_ADDRESS)
        p.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for the server (default 3)")
        p.add_argument("--keys", type=Path, help="CURVE keys directory for a network address")
        if name == "estop":
            p.add_argument("--reason", default="gcr robot estop", help="logged by the server")
        p.set_defaults(func=fn)
    return rb
