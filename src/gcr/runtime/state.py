"""``run_state.json``: who trains a run folder, and whether it still does.

A trainer that dies without stopping (kill -9, a crash, power loss) cannot write "stopped", so
the file alone would keep saying "running". Both placements therefore stamp every save with
their pid, host and wall-clock time (:func:`stamp`), and :func:`run_status` tells a live trainer
from a dead one: on the same host by its pid, from another host (a shared file system) by how
long ago it last wrote.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import socket
import time
from collections.abc import Mapping

#: From another host, a trainer that has not written for this long counts as gone.
#: (Both placements write at least every metrics row; a slow in-process row can take minutes.)
SILENT_S = 900.0


def die_with_parent() -> None:
    """``preexec_fn`` of a child that must not outlive its parent, even one killed with -9: the kernel sends it
    SIGTERM then (Linux's PR_SET_PDEATHSIG; without glibc the child outlives a killed parent)."""
    with contextlib.suppress(OSError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` runs on this host (a zombie counts as gone)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:  # a zombie (exited, not yet reaped by its dead parent) counts as gone
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return True


def stamp(state: dict) -> dict:
    """``state`` with this process's pid, host and the time (call on every save of a running run)."""
    state.update(pid=os.getpid(), host=socket.gethostname(), alive_at=round(time.time(), 1))
    return state


def run_status(state: Mapping, run_dir: str | os.PathLike = "RUN") -> tuple[str | None, str | None]:
    """``(status, reason)``: the recorded status, except that a "running" run whose trainer is gone
    is ``"dead"``, with a reason that says how to continue it."""
    status, reason = state.get("status"), state.get("stop_reason")
    if status != "running":
        return status, reason
    pid, host = int(state.get("pid") or 0), state.get("host")
    resume = f"continue it with `gcr train --resume {run_dir}`"
    if host is None and not pid:
        return status, "whether its trainer still runs cannot be told (no pid in run_state.json)"
    if host in (None, socket.gethostname()):
        if pid_alive(pid):
            return "running", None
        return "dead", f"its trainer (pid {pid}) ended without stopping (kill -9, a crash or power loss); {resume}"
    age = time.time() - float(state.get("alive_at") or 0.0)
    if age <= SILENT_S:
        return "running", None
    return "dead", f"its trainer (pid {pid} on {host}) has not written for {age / 60:.0f} min; {resume}"
