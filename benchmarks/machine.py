"""The machine a benchmark ran on, and the rule that keeps its numbers honest.

On two cores one busy neighbour halves a benchmark's speed (timings taken at load 6.5 came out
5-6x too slow), so every benchmark records where and under what load it ran, and the speed
benchmarks (agents, reward_speed, env_speed, runtime) refuse to write their results files when
the 1-minute load average exceeds the cores they leave free (cores minus their own threads),
at the start or at any point while they run, unless ``--force``; a forced file says so in its
first line. Quality benchmarks (reward quality, expert success, learning checks, sample
efficiency) do not depend on speed, so they only record the load next to their wall-clock columns.

    from machine import LoadGuard
    guard = LoadGuard("agents", threads=1, force=args.force)   # refuses to start on a busy machine
    ...                                                       # the measurement
    lines = guard.header() + lines                            # refuses to write if load rose
"""

from __future__ import annotations

import math
import os
import platform
import sys
import threading
import time


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def bf16_units() -> str:
    """ "AMX", "AVX-512-BF16" or "none": what makes bf16 matmuls fast on this CPU."""
    try:
        import torch

        if torch.cpu._is_amx_tile_supported():
            return "AMX"
        if torch.cpu._is_avx512_bf16_supported():
            return "AVX-512-BF16"
    except (ImportError, AttributeError):
        pass
    return "none"


def describe() -> dict:
    import torch

    load1, load5, _ = os.getloadavg()
    return {
        "cores": os.cpu_count(),
        "cpu": cpu_model(),
        "bf16_units": bf16_units(),
        "torch": torch.__version__,
        "load1": round(load1, 2),
        "load5": round(load5, 2),
        "python": platform.python_version(),
        "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
    }


class LoadGuard:
    """Samples the load average while a benchmark runs; :meth:`header` refuses results taken under load.

    ``threads``: the CPU threads the benchmark itself keeps busy (its own load is allowed for).
    ``enforce``: False for quality benchmarks, which only record the load.
    """

    def __init__(self, name: str, threads: int, force: bool = False, enforce: bool = True, every_s: float = 5.0):
        self.name, self.threads, self.force, self.enforce = name, threads, force, enforce
        self.start = describe()
        self.free = max(0, (self.start["cores"] or 1) - threads)
        self.max_other = self.start["load1"]  # before we start, all of the load is someone else's
        self._stop = threading.Event()
        self.t0 = time.time()
        if self.enforce and self.max_other > self.free + 0.25 and not force:
            sys.exit(
                f"{name}: the 1-minute load average is {self.max_other:.2f} but this benchmark leaves only "
                f"{self.free} of {self.start['cores']} cores free; its timings would be void. Stop the other "
                "jobs (see `uptime`, `top`) and run it again, or pass --force to record them marked as loaded."
            )
        self._thread = threading.Thread(target=self._sample, args=(every_s,), daemon=True)
        self._thread.start()

    def _sample(self, every_s: float) -> None:
        while not self._stop.wait(every_s):
            # The 1-min average is an exponential average (time constant 60 s) that includes our own
            # busy threads: allow for what they have added so far.
            own = self.threads * (1.0 - math.exp(-(time.time() - self.t0) / 60.0))
            self.max_other = max(self.max_other, os.getloadavg()[0] - own)

    @property
    def loaded(self) -> bool:
        return self.max_other > self.free + 0.25

    def header(self) -> list[str]:
        """Markdown lines describing the machine and load, first in every results file.

        Exits without writing when the run was loaded (enforced, not forced).
        """
        self._stop.set()
        end = describe()
        if self.enforce and self.loaded and not self.force:
            sys.exit(
                f"{self.name}: other jobs raised the load to {self.max_other:.2f} (beyond our own "
                f"{self.threads} thread(s)) while this ran, on {self.start['cores']} cores: results not written. "
                "Run it alone, or pass --force to write them marked as loaded."
            )
        s = self.start
        lines = []
        if self.loaded and self.enforce:
            lines.append(
                f"**Measured under load (forced with --force): other jobs reached a load of "
                f"{self.max_other:.2f} with {self.free} core(s) free; timings are pessimistic.**"
            )
            lines.append("")
        elif self.loaded:
            lines.append(
                f"Other jobs ran alongside (load up to {self.max_other:.2f} with {self.free} core(s) free): "
                "the results do not depend on speed, but wall-clock and rate columns are pessimistic."
            )
            lines.append("")
        gpu = f", GPU {s['cuda']}" if s["cuda"] else ""
        lines.append(
            f"Machine: {s['cores']} cores, {s['cpu']} (bf16 units: {s['bf16_units']}){gpu}; torch {s['torch']}, "
            f"Python {s['python']}. Load average (1 min): {s['load1']:.2f} at the start, {end['load1']:.2f} at "
            f"the end, at most {self.max_other:.2f} from other jobs while it ran ({self.threads} thread(s) "
            f"of its own); measured {time.strftime('%Y-%m-%d %H:%M', time.localtime(self.t0))}."
        )
        return lines + [""]


def add_force_arg(ap) -> None:
    ap.add_argument(
        "--force",
        action="store_true",
        help="write results even when other jobs loaded the machine (the file then says so)",
    )
