"""Entry point of a supervised role: ``python -m gcr.runtime.launch NAME`` (spec in $GCR_ROLE_SPEC).

Sets the thread budget before the role imports torch, turns SIGTERM into ``ctx.stop_event``,
and stops the role if the supervisor disappears (a new session shields roles from the
terminal's Ctrl-C, so an orphan would otherwise run on forever). The error a role dies of is
written where the supervisor reads it (``$GCR_ROLE_ERROR_FILE``), so the terminal shows the
role's own words; a :class:`GcrError` (bad input, a robot server that is gone) exits with
:data:`EXIT_NO_RESTART`, because starting the role again would fail the same way.
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.util
import json
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Callable

from gcr.errors import GcrError
from gcr.messaging.errors import MessageError, PeerTimeout
from gcr.runtime.supervisor import ERROR_ENV, EXIT_NO_RESTART, SPEC_ENV, RoleContext, cap_threads, thread_env

ORPHAN_GRACE_S = 10.0


def names_a_file(module_name: str) -> bool:
    """Whether the module part of a ``module:name`` target is a file path rather than a dotted module."""
    return module_name.endswith(".py") or os.sep in module_name


def resolve(target: str) -> Callable:
    """The function named by ``"package.module:fn"`` or ``"path/to/file.py:fn"``."""
    module_name, _, fn_name = target.rpartition(":")
    if names_a_file(module_name):
        path = os.path.abspath(module_name)
        spec = importlib.util.spec_from_file_location(f"gcr_role_{abs(hash(path)):x}", path)
        if spec is None or spec.loader is None:
            raise GcrError(f"cannot load role file {path}")
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module
        spec.loader.exec_module(module)
    else:
        module = importlib.import_module(module_name)
    try:
        return getattr(module, fn_name)
    except AttributeError:
        raise GcrError(f"role target {target!r}: {module_name} has no function {fn_name!r}") from None


def _watch_parent(parent: int, ctx: RoleContext) -> None:
    while os.getppid() == parent:
        time.sleep(1.0)
    logging.getLogger(__name__).error("role %r: supervisor (pid %d) is gone; stopping", ctx.name, parent)
    ctx.stop_event.set()
    time.sleep(ORPHAN_GRACE_S)
    os._exit(1)


def _write_error(text: str, restart: bool) -> None:
    path = os.environ.get(ERROR_ENV)
    if path:
        with contextlib.suppress(OSError), open(path, "w") as f:  # on failure the log still has it
            json.dump({"error": text, "restart": restart}, f)


def run_role(fn: Callable, ctx: RoleContext, kwargs: dict) -> int:
    """Run the role; on an error, say it where the supervisor reads it and pick the exit code."""
    try:
        result = fn(ctx, **kwargs)
    except (PeerTimeout, MessageError) as e:  # a peer that may come back: a restart may help
        _write_error(str(e), True)
        raise
    except GcrError as e:
        logging.getLogger(__name__).error("role %r stops: %s", ctx.name, e)
        _write_error(str(e), False)
        return EXIT_NO_RESTART
    except BaseException as e:
        if not isinstance(e, (KeyboardInterrupt, SystemExit)):
            _write_error(f"{type(e).__name__}: {e}", True)
        raise
    return result if isinstance(result, int) else 0


def main(argv: list[str] | None = None) -> int:
    raw = os.environ.get(SPEC_ENV)
    if not raw:
        print(
            f"gcr.runtime.launch: ${SPEC_ENV} is not set; roles are started by gcr.runtime.Supervisor", file=sys.stderr
        )
        return 2
    spec = json.loads(raw)
    threads = int(spec["threads"])
    for var, value in thread_env(threads).items():
        os.environ.setdefault(var, value)
    ctx = RoleContext(spec["name"], int(spec["incarnation"]), threads)
    logging.basicConfig(
        level=os.environ.get("GCR_LOG_LEVEL", "INFO"),
        format=f"%(asctime)s {ctx.name}[%(process)d] %(levelname)s %(name)s: %(message)s",
    )
    signal.signal(signal.SIGTERM, lambda *_: ctx.stop_event.set())
    parent = int(spec.get("supervisor_pid") or 0)
    if parent and os.getppid() == parent:
        threading.Thread(target=_watch_parent, args=(parent, ctx), daemon=True, name="gcr-parent-watch").start()
    fn = resolve(spec["target"])
    if "torch" in sys.modules:  # only pay torch's import if the role uses it
        cap_threads(int(os.environ.get("GCR_TORCH_THREADS", threads)))
    return run_role(fn, ctx, spec.get("kwargs", {}))


if __name__ == "__main__":
    sys.exit(main())
