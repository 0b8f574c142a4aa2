"""``gcr experiment run``: the cells of a spec as ``gcr train`` runs, resumable, locally or on Ray.

Experiment folder::

    data/<name>.hdf5          datasets the spec collects (once; a partial file is redone)
    cells/<grid>/<cell>/      each cell's ordinary ``gcr train`` run folder (big: checkpoints)
    logs/<grid>/<cell>.log    the ``gcr train`` output of every attempt
    results/<grid>/<cell>/    compact, committable: cell.json (settings, hash, status, crashes),
                              episodes.csv, metrics.csv, summary.json, inspection.json

A finished cell is skipped, also when only its results are left (a fresh machine that has the
committed results but no run folders); an interrupted one resumes from its run folder; raising a
grid's ``env_steps`` extends finished runs. Each attempt is a child ``gcr train`` process that
gets SIGTERM when the runner dies, so Ctrl-C, SIGTERM or kill -9 of the runner stops it cleanly at its
next checkpoint and loses no finished cell. A cell that crashes three times is marked failed and
the others go on.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from gcr.checkpoint_io import write_json
from gcr.errors import GcrError
from gcr.experiments.spec import Cell, ExperimentSpec, diff, settings, settings_hash, train_config
from gcr.runtime.state import die_with_parent

MAX_CRASHES = 3
#: Files of a run folder copied into the results (all small).
RESULT_FILES = ("episodes.csv", "metrics.csv", "report/summary.json", "report/summary.md", "config.json")


def _read_json(path: Path) -> dict | None:
    """Unlike gcr.checkpoint_io.read_json, a corrupt file reads as absent: the cell is then planned anew."""
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _fmt_s(s: float) -> str:
    s = max(0.0, s)
    return f"{s / 3600:.1f} h" if s >= 5400 else f"{s / 60:.0f} min"


def machine_info() -> dict:
    """Where a cell ran. ``sac.bf16 = None`` resolves by the hardware, so the same settings compute
    in bf16 on a CPU with AMX / AVX-512-BF16 and in fp32 elsewhere; the record tells such cells apart."""
    import platform

    import torch

    from gcr.agents.speed import bf16_support

    cpu = platform.processor() or platform.machine()
    with contextlib.suppress(OSError), open("/proc/cpuinfo") as f:
        cpu = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), cpu)
    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else None
    device = torch.device("cuda" if gpu else "cpu")
    bf16 = bf16_support(device)[0]
    return {"cpu": cpu, "cores": os.cpu_count(), "gpu": gpu, "torch": torch.__version__, "bf16": bf16}


# --- one cell ------------------------------------------------------------------------------------
def execute_cell(config: dict, run_dir: str, log_path: str, env_steps: int, minutes: float | None) -> dict:
    """Run (or resume / extend) one cell's ``gcr train`` to its budget in a child process.

    Returns the outcome and, when it finished, the compact result files as bytes (so that a Ray
    worker can hand them back to the driver). Runs in a thread or a Ray task.
    """
    from gcr.config import TrainConfig
    from gcr.runtime.run import create_run

    run = Path(run_dir)
    holder = _wait_for_holder(run)
    if holder:  # another trainer still has it (a stopped runner's child checkpointing): not this cell's crash
        state = _read_json(run / "run_state.json") or {}
        return {
            "rc": None,
            "status": "busy",
            "env_steps": env_steps_of(run),  # the record keeps the cell's progress
            "elapsed_s": float(state.get("elapsed_s", 0.0)),
            "files": {},
            "log_tail": f"{run} is being trained by process {holder}",
        }
    if not (run / "config.json").exists():  # nothing resumable: start clean (leftovers of a failed start)
        shutil.rmtree(run, ignore_errors=True)
        create_run(run, TrainConfig.from_dict(config), overwrite=True)
    else:
        cfg = TrainConfig.load(run)
        cfg.update(budget={"env_steps": env_steps, "minutes": minutes})
        cfg.save(run / "config.json")
    Path(log_path).parent.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "gcr.cli", "train", "--resume", str(run), "--quiet"]
    t0 = time.time()
    with open(log_path, "ab") as log:
        log.write(f"\n=== {time.strftime('%Y-%m-%d %H:%M:%S')} {' '.join(cmd)}\n".encode())
        log.flush()
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, preexec_fn=die_with_parent)
        try:
            rc = proc.wait()
        except BaseException:  # Ctrl-C / the runner stopping: let the run checkpoint, then pass it on
            proc.send_signal(signal.SIGTERM)  # SIGINT may be ignored (a background start)
            try:
                proc.wait(120)
            except subprocess.TimeoutExpired:
                proc.kill()
            raise
    state = _read_json(run / "run_state.json") or {}
    out = {
        "machine": machine_info(),
        "rc": rc,
        "status": state.get("status", "unknown"),
        "wall_s": time.time() - t0,
        "elapsed_s": float(state.get("elapsed_s", 0.0)),
        "env_steps": env_steps_of(run),
        "files": {},
    }
    if out["status"] != "finished":
        out["log_tail"] = _role_errors(run) + _tail(Path(log_path))
        return out
    for name in RESULT_FILES:
        if (run / name).exists():
            out["files"][name.split("/")[-1]] = (run / name).read_bytes()
    try:
        from gcr.experiments.inspection import inspect_failures

        insp = inspect_failures(run)
    except Exception as e:  # the run's results stand without it; say why
        insp = {"error": f"{type(e).__name__}: {e}"}
    if insp is not None:
        out["files"]["inspection.json"] = json.dumps(insp, indent=1).encode()
    return out


#: How long a cell waits for a trainer that still holds its run folder (a stopped runner's child checkpointing
#: after SIGTERM: the runner gives it 120 s) before it is left for the next ``gcr experiment run``.
HOLD_WAIT_S = 180.0


def _wait_for_holder(run: Path) -> int | None:
    """The pid of a live trainer that still holds ``run`` after up to ``HOLD_WAIT_S`` s, else None."""
    from gcr.runtime.state import run_status

    deadline = time.monotonic() + HOLD_WAIT_S
    while True:
        state = _read_json(run / "run_state.json") or {}
        if run_status(state, run)[0] != "running":
            return None
        if time.monotonic() >= deadline:
            return int(state.get("pid") or 0) or None
        time.sleep(1.0)


def env_steps_of(run: Path) -> int:
    """Env steps stored by the learner (its last metrics row; 0 before the first)."""
    path = run / "metrics.csv"
    if not path.exists():
        return 0
    last = None
    with open(path) as f:
        for row in csv.DictReader(f):
            last = row
    try:
        return int(float(last["env_steps"])) if last and last.get("env_steps") not in (None, "") else 0
    except ValueError:
        return 0


def _role_errors(run: Path) -> str:
    """The last error line of each role log (what a crash report should lead with)."""
    out = []
    for log in sorted((run / "logs").glob("*.log")):
        lines = [
            ln
            for ln in log.read_text(errors="replace").splitlines()
            if "Error" in ln or "Exception" in ln or "error:" in ln
        ]
        if lines:
            out.append(f"{log.stem}: {lines[-1].strip()[:400]}")
    return "\n".join(out) + ("\n" if out else "")


def _tail(path: Path, lines: int = 15) -> str:
    """The last ``lines`` lines of the log's last attempt (each starts with a ``=== `` line)."""
    try:
        text = path.read_text(errors="replace").splitlines()
    except OSError:
        return ""
    starts = [i for i, ln in enumerate(text) if ln.startswith("=== ")]
    return "\n".join(text[starts[-1] if starts else 0 :][-lines:])


def _ends(text: str, n: int) -> str:
    """``text`` cut to about ``n`` characters, keeping its first line and its end (where the error is)."""
    if len(text) <= n:
        return text
    head = text.splitlines()[0][: n // 3]
    return f"{head} … {text[-(n - len(head)) :]}"


def _pin_hint(recorded: dict, now: dict) -> str:
    """Settings whose default changed after the cell was recorded (absent from its settings, present now):
    the spec's ``set`` that keeps what it ran."""
    from gcr.config import SAVED_BEFORE

    pins = [
        f"{sec}.{key}={str(before).lower()}"
        for sec, key, before in SAVED_BEFORE
        if key not in recorded.get(sec, {}) and key in now.get(sec, {})
    ]
    return f"; or keep what it ran with the spec's set = {pins}" if pins else ""


# --- the plan ------------------------------------------------------------------------------------
@dataclass
class CellPlan:
    cell: Cell
    settings: dict = field(default_factory=dict)
    hash: str = ""
    #: skip (finished) | run | resume | extend | failed | conflict
    action: str = "run"
    why: str = ""
    record: dict = field(default_factory=dict)
    #: The cell's TrainConfig as a dict (built once, when planning).
    config: dict = field(default_factory=dict)


class Experiment:
    """An experiment folder for a spec (see the module docstring)."""

    def __init__(self, spec: ExperimentSpec, root: str | os.PathLike, results: str | os.PathLike | None = None):
        self.spec = spec
        self.root = Path(root).resolve()
        self.results = Path(results).resolve() if results else spec.results or self.root / "results"
        self.data_dir = self.root / "data"
        self._lock = threading.Lock()

    def run_dir(self, cell: Cell) -> Path:
        return self.root / "cells" / cell.name

    def log_path(self, cell: Cell) -> Path:
        return self.root / "logs" / f"{cell.name}.log"

    def result_dir(self, cell: Cell) -> Path:
        return self.results / cell.name

    def record(self, cell: Cell) -> dict | None:
        return _read_json(self.result_dir(cell) / "cell.json")

    def _save_record(self, cell: Cell, rec: dict) -> None:
        rec["updated"] = time.strftime("%Y-%m-%d %H:%M:%S")
        path = self.result_dir(cell) / "cell.json"
        with self._lock:
            path.parent.mkdir(parents=True, exist_ok=True)
            write_json(path, rec)

    def plan(
        self, grids: list[str] | None = None, retry_failed: bool = False, only: dict | None = None
    ) -> list[CellPlan]:
        plans = []
        for cell in self.spec.cells(grids, only):
            p = CellPlan(cell)
            rec = self.record(cell) or {}
            p.record = rec
            if cell.invalid:
                p.action, p.why = "failed", cell.invalid
                plans.append(p)
                continue
            try:
                cfg = train_config(self.spec, cell, self.data_dir)
                cfg.validate(check_files=False)
                p.settings, p.config = settings(self.spec, cell, self.data_dir, cfg), cfg.to_dict()
            except GcrError as e:
                p.action, p.why = "failed", str(e)
                plans.append(p)
                continue
            p.hash = settings_hash(p.settings)
            if rec and rec.get("hash") != p.hash:
                changed = diff(rec.get("settings", {}), p.settings)
                p.action = "conflict"
                p.why = (
                    f"its settings changed since it ran ({'; '.join(changed[:4]) or 'hash differs'}); results "
                    f"of two settings would mix in {self.result_dir(cell)}. Give the change a variant name, or "
                    f"delete that folder and {self.run_dir(cell)} to redo the cell"
                    + _pin_hint(rec.get("settings", {}), p.settings)
                )
            elif rec.get("status") == "failed" and rec.get("crashes", 0) >= MAX_CRASHES and not retry_failed:
                p.action, p.why = "failed", rec.get("error", "crashed") + " (--retry-failed tries it again)"
            elif rec.get("status") == "finished":
                more = cell.env_steps > int(rec.get("env_steps_target", 0)) or (
                    (cell.minutes or 0) > (rec.get("minutes_target") or 0) and rec.get("stopped_by") == "minutes"
                )
                p.action = "extend" if more else "skip"
                if more and not (self.run_dir(cell) / "config.json").exists():
                    p.why = "its run folder is gone: the extension starts it over"
            elif (self.run_dir(cell) / "config.json").exists():
                p.action = "resume"
            if retry_failed and rec.get("status") == "failed":
                p.record = {**rec, "crashes": 0}
            plans.append(p)
        return plans

    # --- data ------------------------------------------------------------------------------
    def ensure_data(self, plans: list[CellPlan], say) -> None:
        """Collect the spec's datasets the runnable cells need; a missing file of yours fails its cells."""
        needed: dict[str, list[CellPlan]] = {}
        for p in plans:
            if p.action in ("run", "resume", "extend"):
                for d in ([p.cell.demo_data] if p.cell.demo_data else []) + list(p.cell.video_data):
                    needed.setdefault(d, []).append(p)
        for name, users in needed.items():
            ds = self.spec.data_spec(name)
            path = ds.file(self.data_dir)
            if not ds.collected:
                why = "is missing; put it there or fix its path in the spec" if not path.exists() else None
                if why is None and (broken := _unreadable(path)):
                    why = f"cannot be read ({broken}); replace it with a good copy"
                for p in users if why else ():
                    p.action, p.why = "failed", f"data file {path} ({name}) {why}"
                continue
            self.data_dir.mkdir(parents=True, exist_ok=True)
            with self._collecting(name, path, say):
                if path.exists():  # made earlier or by another runner while this one waited; or it is broken
                    if not (broken := _unreadable(path)):
                        continue
                    aside = path.with_name(path.stem + ".unreadable.hdf5")
                    os.replace(path, aside)
                    say(f"{name}: {path} cannot be read ({broken}); moved to {aside.name}, collecting it again")
                self._collect_one(ds, name, path, users, say)

    @staticmethod
    @contextlib.contextmanager
    def _collecting(name: str, path: Path, say):
        """Hold the dataset's lock file, so two runners on one spec never write the same file at once."""
        from filelock import FileLock, Timeout

        lock = FileLock(str(path.with_name(path.name + ".lock")))
        try:
            lock.acquire(timeout=0)
        except Timeout:
            say(f"waiting for another runner that is collecting {name} ({path})")
            lock.acquire()
        try:
            yield
        finally:
            lock.release()

    @staticmethod
    def _collect_one(ds, name: str, path: Path, users: list[CellPlan], say) -> None:
        """Collect one dataset into a partial file and move it into place only when it is whole."""
        from gcr.data.collect import CollectConfig, collect
        from gcr.envs import EnvConfig

        partial = path.with_name(path.stem + ".partial.hdf5")
        say(
            f"collecting {name}: {ds.expert} expert, {ds.near_miss} near-miss, {ds.random} random episodes of "
            f"{ds.task} ({ds.embodiment}, {ds.image_size}px {','.join(ds.cameras)}) -> {path}"
        )
        cfg = CollectConfig(
            task=ds.task,
            expert=ds.expert,
            near_miss=ds.near_miss,
            random=ds.random,
            seed=ds.seed,
            action_noise=ds.action_noise,
            post_success_steps=ds.post_success_steps,
            env=EnvConfig(
                image_size=ds.image_size,
                cameras=tuple(ds.cameras),
                embodiment=ds.embodiment,
                seed=ds.seed,
                render_size=ds.render_size,
                crops=ds.crop or {},
                geometry=ds.geometry,
            ),
        )
        try:
            summary = collect(cfg, str(partial), overwrite=True, progress=False)
        except GcrError as e:
            for p in users:
                p.action, p.why = "failed", f"collecting data {name} failed: {e}"
            return
        if summary["interrupted"]:
            raise KeyboardInterrupt
        os.replace(partial, path)

    # --- running ---------------------------------------------------------------------------
    def run(
        self,
        grids: list[str] | None = None,
        jobs: int | None = None,
        ray_address: str | None = None,
        progress_every_s: float = 60.0,
        stream=None,
        retry_failed: bool = False,
        only: dict | None = None,
    ) -> dict:
        """``only``: run just the cells with these field values (:func:`gcr.experiments.spec.select`)."""
        stream = stream or sys.stderr

        def say(text: str) -> None:
            print(f"[{self.spec.name}] {text}", file=stream, flush=True)

        plans = self.plan(grids, retry_failed=retry_failed, only=only)
        conflicts = [p for p in plans if p.action == "conflict"]
        if conflicts:
            raise GcrError(
                "refusing to run: "
                + " | ".join(f"cell {p.cell.name}: {p.why}" for p in conflicts[:5])
                + (f" (and {len(conflicts) - 5} more)" if len(conflicts) > 5 else "")
            )
        jobs = jobs or default_jobs()
        self.print_plan(plans, jobs, say)
        self.ensure_data(plans, say)
        for p in plans:
            if p.action == "failed":
                self._mark_failed(p)
        todo = [p for p in plans if p.action in ("run", "resume", "extend")]
        tracker = Progress(self, plans, jobs, say)
        if not todo:
            say(tracker.line())
            return tracker.counts()
        stop = threading.Event()
        ticker = threading.Thread(target=tracker.tick_forever, args=(stop, progress_every_s), daemon=True)
        ticker.start()
        try:
            if ray_address:
                self._run_ray(todo, ray_address, tracker)
            else:
                self._run_local(todo, jobs, tracker)
        finally:
            stop.set()
        say(tracker.line(final=True))
        return tracker.counts()

    def _start_record(self, p: CellPlan) -> dict:
        rec = dict(p.record)
        if rec.get("status") == "failed":  # a new series of attempts: the old error would read as this one's
            rec.pop("error", None)
        rec.update(
            name=p.cell.name,
            cell=p.cell.describe(),
            hash=p.hash,
            settings=p.settings,
            status="running",
            crashes=int(rec.get("crashes", 0)) if rec.get("status") != "finished" else 0,
            env_steps_target=p.cell.env_steps,
            minutes_target=p.cell.minutes,
        )
        self._save_record(p.cell, rec)
        return rec

    def _args(self, p: CellPlan) -> tuple:
        return (p.config, str(self.run_dir(p.cell)), str(self.log_path(p.cell)), p.cell.env_steps, p.cell.minutes)

    def _finish(self, p: CellPlan, rec: dict, out: dict, tracker: Progress) -> None:
        rec["env_steps_done"] = out.get("env_steps", 0)
        rec["last_exit"] = {"rc": out.get("rc"), "run_status": out.get("status")}
        rec["wall_s"] = round(float(rec.get("wall_s", 0.0)) + out.get("wall_s", 0.0), 1)
        rec["elapsed_s"] = out.get("elapsed_s")
        machines = rec.setdefault("machines", [])  # one entry per kind of machine the cell's attempts ran on
        if out.get("machine") and out["machine"] not in machines:
            machines.append(out["machine"])
        if out["status"] == "finished":
            rdir = self.result_dir(p.cell)
            for name, data in out["files"].items():
                (rdir / name).write_bytes(data)
            rec["status"] = "finished"
            rec["stopped_by"] = "env_steps" if rec["env_steps_done"] >= p.cell.env_steps else "minutes"
            rec.pop("error", None)
            tracker.done(p, out)
        elif out["status"] == "busy":
            rec["status"] = "stopped"
            tracker.stopped(p, why=out["log_tail"])
        elif out["status"] in ("stopped", "running") and out["rc"] in (0, 130, -2, -15):
            rec["status"] = "stopped"  # interrupted: resumes next time, not a crash
            tracker.stopped(p)
        else:
            rec["crashes"] = int(rec.get("crashes", 0)) + 1
            tail = out.get("log_tail", "")
            rec["error"] = f"gcr train exited {out['rc']} (run status {out['status']}): " + (
                tail if len(tail) < 2500 else tail[:1200] + " … " + tail[-1200:]
            )
            rec["status"] = "failed" if rec["crashes"] >= MAX_CRASHES else "crashed"
            tracker.crashed(p, rec)
        self._save_record(p.cell, rec)

    def _mark_failed(self, p: CellPlan) -> None:
        rec = dict(p.record)
        rec.update(
            name=p.cell.name, cell=p.cell.describe(), status="failed", error=p.why, crashes=int(rec.get("crashes", 0))
        )
        if p.hash:
            rec.update(hash=p.hash, settings=p.settings)
        self._save_record(p.cell, rec)

    def twin(self, p: CellPlan) -> Path | None:
        """A finished cell of another grid with the same settings and at least this budget: its results
        are this cell's too (e.g. the cross-embodiment grid's panda-only row is Table I's GCR row)."""
        for f in self.results.glob("**/cell.json"):
            rec = _read_json(f) or {}
            if (
                rec.get("hash") == p.hash
                and rec.get("name") != p.cell.name
                and rec.get("status") == "finished"
                and int(rec.get("env_steps_target", 0)) == p.cell.env_steps
                and not rec.get("copied_from")
            ):
                return f.parent
        return None

    def _copy_twin(self, p: CellPlan, src: Path, tracker: Progress) -> None:
        dst = self.result_dir(p.cell)
        dst.mkdir(parents=True, exist_ok=True)
        for f in src.iterdir():
            if f.is_file() and f.name != "cell.json":
                shutil.copy2(f, dst / f.name)
        rec = dict(_read_json(src / "cell.json") or {})
        rec.update(name=p.cell.name, cell=p.cell.describe(), copied_from=str(src.relative_to(self.results)))
        self._save_record(p.cell, rec)
        tracker.started(p)
        tracker.done(p, {"env_steps": rec.get("env_steps_done", 0), "wall_s": 0.0}, copied=str(src.name))

    def _copied_from_twin(self, p: CellPlan, tracker: Progress) -> bool:
        """A cell about to run for the first time takes a finished twin's results instead, if one exists."""
        src = self.twin(p) if p.action == "run" else None
        if src is not None:
            self._copy_twin(p, src, tracker)
        return src is not None

    def _attempts(self, p: CellPlan, tracker: Progress, call) -> None:
        """Run a cell until it finishes, is interrupted, or has crashed MAX_CRASHES times."""
        if self._copied_from_twin(p, tracker):
            return
        rec = self._start_record(p)
        while True:
            tracker.started(p)
            try:
                out = call(*self._args(p))
            except (KeyboardInterrupt, SystemExit):  # the child has checkpointed and stopped: it resumes next time
                rec["status"] = "stopped"
                self._save_record(p.cell, rec)
                tracker.stopped(p)
                raise
            except Exception as e:  # the cell could not even start (a corrupt data file, ...): a crash
                out = {"rc": -1, "status": "not started", "files": {}, "log_tail": f"{type(e).__name__}: {e}"}
            self._finish(p, rec, out, tracker)
            if rec["status"] != "crashed":
                return

    def _run_local(self, todo: list[CellPlan], jobs: int, tracker: Progress) -> None:
        if jobs <= 1:
            for p in todo:
                self._attempts(p, tracker, execute_cell)
            return
        with cf.ThreadPoolExecutor(jobs) as pool:
            futures = [pool.submit(self._attempts, p, tracker, execute_cell) for p in todo]
            try:
                for f in cf.as_completed(futures):
                    f.result()
            except BaseException:
                for f in futures:
                    f.cancel()
                raise

    def _run_ray(self, todo: list[CellPlan], address: str, tracker: Progress) -> None:
        try:
            import ray
        except ImportError:
            raise GcrError("--ray needs Ray: pip install 'gcr[ray]' (or pip install ray)") from None
        started_here = not ray.is_initialized()
        if started_here:
            ray.init(
                address=None if address in ("local", "") else address,
                include_dashboard=False,
                log_to_driver=False,
                ignore_reinit_error=True,
            )
        try:
            remote = ray.remote(max_retries=0)(execute_cell)
            pending: dict = {}
            queue = list(todo)
            recs: dict[str, dict] = {}

            def submit(p: CellPlan) -> None:
                if p.cell.name not in recs:
                    recs[p.cell.name] = self._start_record(p)
                tracker.started(p)
                ref = remote.options(num_cpus=p.cell.cpus, num_gpus=p.cell.gpus).remote(*self._args(p))
                pending[ref] = p

            for p in queue:
                if not self._copied_from_twin(p, tracker):
                    submit(p)
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                p = pending.pop(ready[0])
                try:
                    out = ray.get(ready[0])
                except Exception as e:  # the task itself failed (worker died, ...): a crash
                    out = {"rc": -1, "status": "crashed", "files": {}, "log_tail": f"{type(e).__name__}: {e}"}
                rec = recs[p.cell.name]
                self._finish(p, rec, out, tracker)
                if rec["status"] == "crashed":
                    submit(p)
        finally:
            if started_here:
                ray.shutdown()

    def print_plan(self, plans: list[CellPlan], jobs: int, say) -> None:
        est = {p.cell.name: self.spec.estimate_s(p.cell) for p in plans}
        todo = [p for p in plans if p.action in ("run", "resume", "extend")]
        left = sum(est[p.cell.name] * _left_frac(p, self) for p in todo)
        say(
            f"{len(plans)} cells: {sum(p.action == 'skip' for p in plans)} finished, "
            f"{sum(p.action == 'resume' for p in plans)} to resume, {sum(p.action == 'extend' for p in plans)} to "
            f"extend, {sum(p.action == 'run' for p in plans)} to start, {sum(p.action == 'failed' for p in plans)} "
            f"failed; expected wall time {_fmt_s(left / max(1, jobs))} with {jobs} job(s)"
        )
        for p in plans:
            if p.action == "skip":
                continue
            extra = f" ({p.why})" if p.why else ""
            say(
                f"  {p.action:<7} {p.cell.name}: {p.cell.env_steps:,} env steps, about "
                f"{_fmt_s(est[p.cell.name] * _left_frac(p, self))}{extra}"
            )
        say(f"run folders under {self.root / 'cells'}; compact results under {self.results}")


def _unreadable(path: Path) -> str | None:
    """Why a dataset file cannot be opened (a truncated or overwritten HDF5 file), or None when it can."""
    from gcr.data.hdf5 import dataset_info

    try:
        dataset_info(path)
    except (GcrError, OSError) as e:
        return str(e)
    return None


def _left_frac(p: CellPlan, exp: Experiment) -> float:
    done = env_steps_of(exp.run_dir(p.cell)) if p.action in ("resume", "extend") else 0
    return max(0.05, 1 - done / max(1, p.cell.env_steps))


def default_jobs() -> int:
    """One cell per two cores (each run's five roles keep about two cores busy)."""
    return max(1, (os.cpu_count() or 2) // 2)


#: A running cell's own rate enters the ETA once it has run this long (start-up and pre-training are not its pace).
MEASURE_AFTER_S = 300.0


class Progress:
    """Cells done / running / left / failed, and an ETA. A running cell past ``MEASURE_AFTER_S`` is timed by its
    own rate since it started; the spec's estimates (which the load and the machine kind change) are scaled by
    what the finished and the timed cells of this invocation actually took."""

    def __init__(self, exp: Experiment, plans: list[CellPlan], jobs: int, say):
        self.exp, self.say, self.jobs = exp, say, jobs
        self.total = len(plans)
        self.finished = {p.cell.name for p in plans if p.action == "skip"}
        self.failed = {p.cell.name: p.why for p in plans if p.action == "failed"}
        self.left = {p.cell.name: p for p in plans if p.action in ("run", "resume", "extend")}
        #: name -> (plan, start time, its estimate then: the part of the budget left when it started)
        self.running: dict[str, tuple[CellPlan, float, float]] = {}
        self.stopped_cells: set[str] = set()
        self.ratio: list[float] = []
        #: name -> env steps its run folder held when it started (what its measured rate counts from)
        self.start_steps: dict[str, int] = {}
        self._lock = threading.Lock()

    def counts(self) -> dict:
        return {
            "cells": self.total,
            "finished": len(self.finished),
            "failed": dict(self.failed),
            "stopped": sorted(self.stopped_cells),
            "left": len(self.left) + len(self.running),
        }

    def started(self, p: CellPlan) -> None:
        steps = env_steps_of(self.exp.run_dir(p.cell))
        with self._lock:
            self.start_steps[p.cell.name] = steps
            self.left.pop(p.cell.name, None)
            self.running[p.cell.name] = (
                p,
                time.monotonic(),
                self.exp.spec.estimate_s(p.cell) * _left_frac(p, self.exp),
            )
        self.say(f"start {p.cell.name} ({p.action}; {p.cell.env_steps:,} env steps)")

    def _end(self, p: CellPlan) -> tuple[CellPlan, float, float] | None:
        with self._lock:
            return self.running.pop(p.cell.name, None)

    def done(self, p: CellPlan, out: dict, copied: str | None = None) -> None:
        got = self._end(p)
        self.finished.add(p.cell.name)
        if copied:
            self.say(
                f"finished {p.cell.name}: the same settings as the finished {copied}; results copied. " + self.line()
            )
            return
        if got and out.get("wall_s"):  # measured against the estimate made at its start, not after it ran
            self.ratio.append(out["wall_s"] / max(1.0, got[2]))
        self.say(
            f"finished {p.cell.name}: {out.get('env_steps', 0):,} env steps in {_fmt_s(out.get('wall_s', 0))}. "
            + self.line()
        )

    def stopped(self, p: CellPlan, why: str = "") -> None:
        self._end(p)
        self.stopped_cells.add(p.cell.name)
        self.say(f"stopped {p.cell.name}{': ' + why if why else ''} (it resumes on the next `gcr experiment run`)")

    def crashed(self, p: CellPlan, rec: dict) -> None:
        self._end(p)
        if rec["status"] == "failed":
            self.failed[p.cell.name] = rec["error"]
            self.say(
                f"FAILED {p.cell.name} after {rec['crashes']} crashes; the others go on. Last error: "
                f"{_ends(rec['error'], 600)}"
            )
        else:
            self.say(
                f"crash {rec['crashes']}/{MAX_CRASHES} of {p.cell.name}; retrying from its checkpoint. "
                f"{_ends(rec['error'], 400)}"
            )

    def eta_s(self) -> float:
        now, ratios = time.monotonic(), list(self.ratio)
        measured, estimated = 0.0, 0.0
        for p, t, _ in list(self.running.values()):
            steps = env_steps_of(self.exp.run_dir(p.cell))
            left_steps = max(0, p.cell.env_steps - steps)
            est = self.exp.spec.estimate_s(p.cell) * left_steps / max(1, p.cell.env_steps)
            rate = (steps - self.start_steps.get(p.cell.name, 0)) / max(1e-9, now - t)
            if now - t >= MEASURE_AFTER_S and rate > 0:
                measured += left_steps / rate
                if est > 0:
                    ratios.append(left_steps / rate / est)
            else:
                estimated += est
        estimated += sum(self.exp.spec.estimate_s(p.cell) * _left_frac(p, self.exp) for p in self.left.values())
        scale = sum(ratios) / len(ratios) if ratios else 1.0
        return (measured + scale * estimated) / max(1, self.jobs)

    def line(self, final: bool = False) -> str:
        with self._lock:
            running = list(self.running.values())
        parts = [f"{len(self.finished)}/{self.total} finished", f"{len(running)} running", f"{len(self.left)} left"]
        if self.failed:
            parts.append(f"{len(self.failed)} failed ({', '.join(sorted(self.failed)[:3])})")
        if self.stopped_cells:
            parts.append(f"{len(self.stopped_cells)} stopped")
        text = ", ".join(parts)
        for p, t, _ in running:
            text += (
                f"; {p.cell.name} at {env_steps_of(self.exp.run_dir(p.cell)):,}/{p.cell.env_steps:,} env steps "
                f"({_fmt_s(time.monotonic() - t)})"
            )
        if not final and (running or self.left):
            text += f"; ETA {_fmt_s(self.eta_s())}"
        return text

    def tick_forever(self, stop: threading.Event, every: float) -> None:
        while not stop.wait(every):
            self.say(self.line())
