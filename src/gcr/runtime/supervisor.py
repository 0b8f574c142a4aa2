"""Start runtime roles as subprocesses with a thread budget; notice deaths; restart on request.

Roles are plain functions ``fn(ctx: RoleContext, **kwargs)`` named by ``"package.module:fn"``
or ``"path/to/file.py:fn"``, started with ``python -m gcr.runtime.launch`` (a fresh interpreter:
no fork of a process holding ZeroMQ contexts, CUDA or threads; the arguments travel as JSON,
never pickle). Each role gets ``OMP_NUM_THREADS`` & co. and ``torch.set_num_threads`` set to
its ``threads`` budget, so five processes on a few cores do not each spawn a thread per core.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

from gcr.errors import GcrError

__all__ = ["EXIT_NO_RESTART", "RoleContext", "RoleExit", "RoleSpec", "Supervisor", "thread_env"]

log = logging.getLogger(__name__)

SPEC_ENV = "GCR_ROLE_SPEC"
#: Where a role writes the one-line error it died of (JSON), so that the terminal shows it, not just its code.
ERROR_ENV = "GCR_ROLE_ERROR_FILE"
#: A role's exit code for an error that starting it again cannot fix (a :class:`GcrError`: bad input, a robot
#: server that is gone): the run does not restart it.
EXIT_NO_RESTART = 78
THREAD_VARS = (
    "OMP_NUM_THREADS",
    "MKL_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "NUMEXPR_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
    "GCR_TORCH_THREADS",
)


def thread_env(threads: int) -> dict[str, str]:
    """The environment that caps BLAS/OpenMP/torch at ``threads`` threads in a new process."""
    return {var: str(threads) for var in THREAD_VARS}


def cap_blas(threads: int = 1) -> None:
    """Cap numpy's BLAS at ``threads``. gym-hil's controller inverts 7 x 7 matrices 50 times an env step, and
    OpenBLAS's second thread, with no core free beside the other roles or a second experiment cell, made
    pick_cube's env step two to three times as slow (``benchmarks/blas_threads.py``), for the same results bit
    for bit. Env variables cannot do this once numpy is loaded; threadpoolctl can."""
    import numpy  # noqa: F401 - threadpoolctl caps only the libraries already loaded
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=max(1, int(threads)), user_api="blas")


def cap_threads(threads: int) -> None:
    """Cap this process's torch at ``threads`` intra-op threads and one inter-op thread, and numpy's BLAS at
    ``threads`` (roles share few cores)."""
    import torch

    torch.set_num_threads(max(1, int(threads)))
    with contextlib.suppress(RuntimeError):  # already fixed by earlier parallel work
        torch.set_num_interop_threads(1)
    cap_blas(threads)


@dataclasses.dataclass
class RoleContext:
    """Handed to a role function: who it is, and whether it was asked to stop (SIGTERM)."""

    name: str
    incarnation: int  # 0 on the first start, +1 per restart
    threads: int
    stop_event: threading.Event = dataclasses.field(default_factory=threading.Event)

    def should_stop(self) -> bool:
        return self.stop_event.is_set()

    def wait(self, timeout: float) -> bool:
        """Sleep up to ``timeout`` s; True (early) if the role should stop."""
        return self.stop_event.wait(timeout)


@dataclasses.dataclass(frozen=True)
class RoleSpec:
    """How to start one role. ``kwargs`` must be JSON (it is the role's whole configuration)."""

    name: str
    target: str
    kwargs: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    threads: int = 1
    env: Mapping[str, str] = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        if not self.name or not self.name.replace("-", "").replace("_", "").isalnum():
            raise GcrError(f"bad role name {self.name!r}: use letters, digits, '-' and '_'")
        module, sep, fn = self.target.rpartition(":")
        if not sep or not module or not fn.isidentifier():
            raise GcrError(
                f"role {self.name!r}: target {self.target!r} must be 'package.module:function' "
                "or 'path/to/file.py:function'"
            )
        if self.threads < 1:
            raise GcrError(f"role {self.name!r}: threads must be >= 1, got {self.threads}")
        try:
            json.dumps(dict(self.kwargs))
        except (TypeError, ValueError) as e:
            raise GcrError(
                f"role {self.name!r}: kwargs must be JSON-serializable ({e}); pass paths and numbers, not objects"
            ) from None


@dataclasses.dataclass(frozen=True)
class RoleExit:
    """A role process that ended. ``returncode`` < 0 means killed by signal ``-returncode``."""

    name: str
    returncode: int
    pid: int
    incarnation: int
    runtime_s: float
    log_path: Path | None
    expected: bool  # True when it ended because stop() asked it to
    error: str | None = None  # the error it died of, as the role wrote it (launch.py), if it did

    @property
    def restartable(self) -> bool:
        """False when the role said that a restart cannot fix its cause (:data:`EXIT_NO_RESTART`)."""
        return self.returncode != EXIT_NO_RESTART

    def describe(self) -> str:
        how = (
            f"was killed by signal {-self.returncode} ({signal.Signals(-self.returncode).name})"
            if self.returncode < 0
            else f"exited with code {self.returncode}"
        )
        where = f"; log: {self.log_path}" if self.log_path else ""
        who = f"role {self.name!r} (pid {self.pid}, incarnation {self.incarnation})"
        why = f": {self.error}" if self.error else ""
        return f"{who} {how} after {self.runtime_s:.1f} s{why}{where}"


@dataclasses.dataclass
class _Proc:
    spec: RoleSpec
    popen: subprocess.Popen | None = None
    incarnation: int = -1
    started_at: float = 0.0
    stopping: bool = False
    reported: bool = True
    last_exit: RoleExit | None = None


class Supervisor:
    """Runs roles as child processes; :meth:`poll` reports the ones that died, :meth:`rejoin` restarts one.

    ``log_dir``: each role's stdout+stderr is appended to ``<log_dir>/<name>.log`` (else
    inherited). ``on_exit(RoleExit)`` is called from :meth:`poll` for unexpected exits.
    Thread-safe. Use as a context manager so that roles stop with the supervisor.
    """

    def __init__(
        self,
        roles: Iterable[RoleSpec] = (),
        *,
        log_dir: str | os.PathLike | None = None,
        grace_s: float = 5.0,
        on_exit: Callable[[RoleExit], None] | None = None,
        python: str = sys.executable,
    ):
        self.log_dir = Path(log_dir) if log_dir is not None else None
        self.grace_s, self.on_exit, self.python = grace_s, on_exit, python
        self._procs: dict[str, _Proc] = {}
        self._lock = threading.RLock()
        for spec in roles:
            self.add(spec)

    def add(self, spec: RoleSpec) -> None:
        with self._lock:
            if spec.name in self._procs:
                raise GcrError(f"role {spec.name!r} is already supervised")
            self._procs[spec.name] = _Proc(spec)

    def _get(self, name: str) -> _Proc:
        try:
            return self._procs[name]
        except KeyError:
            raise GcrError(f"unknown role {name!r}; supervised roles: {sorted(self._procs)}") from None

    def _names(self, names: tuple[str, ...]) -> list[str]:
        return list(names) if names else list(self._procs)

    # -- lifecycle ----------------------------------------------------------------------------------
    def start(self, *names: str) -> None:
        """Start the named roles (default: every role not running)."""
        with self._lock:
            for name in self._names(names):
                proc = self._get(name)
                if proc.popen is not None and proc.popen.poll() is None:
                    if names:
                        raise GcrError(
                            f"role {name!r} is already running (pid {proc.popen.pid}); use rejoin() to restart it"
                        )
                    continue
                self._spawn(proc)

    def _spawn(self, proc: _Proc) -> None:
        spec = proc.spec
        proc.incarnation += 1
        env = {
            **os.environ,
            **thread_env(spec.threads),
            **spec.env,
            SPEC_ENV: json.dumps(
                {
                    "name": spec.name,
                    "target": spec.target,
                    "kwargs": dict(spec.kwargs),
                    "threads": spec.threads,
                    "incarnation": proc.incarnation,
                    "supervisor_pid": os.getpid(),
                }
            ),
        }
        out = None
        log_path = None
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            log_path = self.log_dir / f"{spec.name}.log"
            error_path = self._error_path(spec.name)
            error_path.unlink(missing_ok=True)  # the last incarnation's error is not this one's
            env[ERROR_ENV] = str(error_path)
            out = open(log_path, "ab")  # noqa: SIM115 - the child inherits it; closed right after the fork
            out.write(
                f"\n=== {time.strftime('%Y-%m-%d %H:%M:%S')} start {spec.name} incarnation "
                f"{proc.incarnation}\n".encode()
            )
            out.flush()
        try:
            # A new session: Ctrl-C in the terminal reaches the supervisor, which stops roles in order.
            proc.popen = subprocess.Popen(
                [self.python, "-m", "gcr.runtime.launch", spec.name],
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=subprocess.STDOUT if out else None,
                start_new_session=True,
            )
        finally:
            if out is not None:
                out.close()
        proc.started_at, proc.stopping, proc.reported, proc.last_exit = time.monotonic(), False, False, None
        log.info(
            "started role %r (pid %d, incarnation %d, %d thread(s))",
            spec.name,
            proc.popen.pid,
            proc.incarnation,
            spec.threads,
        )

    def _error_path(self, name: str) -> Path:
        return self.log_dir / f"{name}.error.json"

    def _error_of(self, name: str) -> str | None:
        if self.log_dir is None:
            return None
        try:
            return str(json.loads(self._error_path(name).read_text())["error"])
        except (OSError, ValueError, KeyError, TypeError):
            return None  # it died without a word (a signal, a segfault): the log has the rest

    def _exit_of(self, proc: _Proc) -> RoleExit | None:
        if proc.popen is None or proc.reported:
            return None
        rc = proc.popen.poll()
        if rc is None:
            return None
        proc.reported = True
        log_path = self.log_dir / f"{proc.spec.name}.log" if self.log_dir is not None else None
        proc.last_exit = RoleExit(
            proc.spec.name,
            rc,
            proc.popen.pid,
            proc.incarnation,
            time.monotonic() - proc.started_at,
            log_path,
            proc.stopping,
            None if rc == 0 else self._error_of(proc.spec.name),
        )
        return proc.last_exit

    def poll(self) -> list[RoleExit]:
        """Roles that ended since the last call, each reported once (logged; ``on_exit`` for unexpected ones)."""
        exits = []
        with self._lock:
            for proc in self._procs.values():
                ex = self._exit_of(proc)
                if ex is not None:
                    exits.append(ex)
        for ex in exits:
            if ex.expected:
                log.info("%s", ex.describe())
            elif self.on_exit is not None:  # the handler tells the user (and decides on a restart)
                log.info("%s", ex.describe())
                self.on_exit(ex)
            else:
                log.error("%s; restart it with rejoin(%r)", ex.describe(), ex.name)
        return exits

    def rejoin(self, name: str) -> int:
        """Restart role ``name`` (stopping it first if it still runs); return the new pid."""
        with self._lock:
            proc = self._get(name)
            if proc.popen is not None and proc.popen.poll() is None:
                self._stop(proc, self.grace_s)
            self._exit_of(proc)
            self._spawn(proc)
            return proc.popen.pid

    def _stop(self, proc: _Proc, grace_s: float, signalled: bool = False) -> int | None:
        """SIGTERM (unless ``signalled`` already), wait ``grace_s``, then SIGKILL. One SIGTERM only: a second one
        that lands while the role's interpreter finalises (its handler gone) kills it with -15 after a clean stop."""
        if proc.popen is None:
            return None
        proc.stopping = True
        if proc.popen.poll() is None:
            if not signalled:
                proc.popen.terminate()  # the role's stop_event is set; it should wind down
            try:
                proc.popen.wait(grace_s)
            except subprocess.TimeoutExpired:
                log.warning("role %r did not stop within %.1f s of SIGTERM; killing it", proc.spec.name, grace_s)
                proc.popen.kill()
                proc.popen.wait()
        return proc.popen.returncode

    def stop(self, *names: str, grace_s: float | None = None) -> dict[str, int | None]:
        """Stop roles (default: all): SIGTERM, then SIGKILL after ``grace_s``; return their exit codes."""
        grace_s = self.grace_s if grace_s is None else grace_s
        with self._lock:
            targets = [self._get(n) for n in self._names(names)]
            for proc in targets:  # signal all first, so they wind down in parallel
                if proc.popen is not None and proc.popen.poll() is None:
                    proc.stopping = True
                    proc.popen.terminate()
            codes = {proc.spec.name: self._stop(proc, grace_s, signalled=True) for proc in targets}
            for proc in targets:
                self._exit_of(proc)
            return codes

    def kill(self, name: str) -> None:
        """SIGKILL role ``name`` at once (a hung role; tests that simulate a crash). Reported by poll()."""
        with self._lock:
            proc = self._get(name)
            if proc.popen is not None and proc.popen.poll() is None:
                proc.popen.kill()
                proc.popen.wait()

    def wait(self, name: str, timeout: float) -> RoleExit:
        """Block until role ``name`` ends (reported here, not by a later poll()); GcrError after ``timeout``."""
        with self._lock:
            proc = self._get(name)
            popen = proc.popen
        if popen is None:
            raise GcrError(f"role {name!r} was never started")
        try:
            popen.wait(timeout)
        except subprocess.TimeoutExpired:
            raise GcrError(f"role {name!r} (pid {popen.pid}) still runs after {timeout:g} s") from None
        with self._lock:
            return self._exit_of(proc) or proc.last_exit

    # -- inspection ---------------------------------------------------------------------------------
    def running(self, name: str) -> bool:
        with self._lock:
            proc = self._get(name)
            return proc.popen is not None and proc.popen.poll() is None

    def pid(self, name: str) -> int | None:
        with self._lock:
            proc = self._get(name)
            return proc.popen.pid if proc.popen is not None else None

    def status(self) -> dict[str, dict]:
        """Per role: running, pid, incarnation, returncode (None while running), uptime_s."""
        with self._lock:
            out = {}
            for name, proc in self._procs.items():
                rc = proc.popen.poll() if proc.popen is not None else None
                out[name] = {
                    "running": proc.popen is not None and rc is None,
                    "pid": proc.popen.pid if proc.popen else None,
                    "incarnation": proc.incarnation,
                    "returncode": rc,
                    "uptime_s": time.monotonic() - proc.started_at if proc.popen else 0.0,
                }
            return out

    def close(self) -> None:
        self.stop()

    def __enter__(self) -> Supervisor:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
