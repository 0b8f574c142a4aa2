"""What a ``gcr train`` shows and keeps, whichever placement runs the roles: one front for both.

The progress line, messages that never share the bar's line, warnings routed the same way, the
budget's wording, ``run_state.json`` (stamped while running, so a dead trainer shows as dead:
:mod:`gcr.runtime.state`) and the closing lines with the report. :class:`~gcr.runtime.run.TrainingRun`
(processes) and :class:`~gcr.runtime.inprocess.InProcessRun` add how they run the roles.
"""

from __future__ import annotations

import contextlib
import logging
import math
import sys
import time
from pathlib import Path

from gcr.checkpoint_io import read_json, write_json
from gcr.config import TrainConfig
from gcr.runtime.state import stamp

log = logging.getLogger(__name__)


def fmt_num(v, digits: int = 2) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return f"{v:,}" if isinstance(v, int) else str(v)


class RunFront:
    """The run folder's config and state, the terminal, and the budget; see the module docstring."""

    placement = "processes"

    def __init__(self, run_dir, *, progress: bool = True, stream=None):
        self.run_dir = Path(run_dir).resolve()
        self.cfg = TrainConfig.load(self.run_dir)
        self.progress, self.stream = progress, stream or sys.stderr
        self.state_path = self.run_dir / "run_state.json"
        self.state = read_json(self.state_path, {"elapsed_s": 0.0, "restarts": {}, "segments": 0, "status": "new"})
        self.started_at = 0.0  # monotonic time of this start; 0 while not running
        self.stop_reason: str | None = None

    def _count_unclean_stop(self) -> None:
        """The last start ended without a clean stop (kill -9, power loss): its live elapsed time counts."""
        if self.state.get("status") == "running":
            self.state["elapsed_s"] = max(
                float(self.state.get("elapsed_s", 0.0)), float(self.state.get("elapsed_s_live", 0.0))
            )
            self.state["unclean_stops"] = int(self.state.get("unclean_stops", 0)) + 1

    def elapsed_s(self) -> float:
        """Wall time over every start of this run (the minutes budget counts it)."""
        return float(self.state.get("elapsed_s", 0.0)) + (
            time.monotonic() - self.started_at if self.started_at else 0.0
        )

    def budget_reason(self, env_steps: int) -> str | None:
        """Why the budget is spent at ``env_steps`` stored, or None."""
        b = self.cfg.budget
        if b.env_steps is not None and env_steps >= b.env_steps:
            return f"budget of {b.env_steps:,} env steps reached"
        if b.minutes is not None and self.elapsed_s() >= 60 * b.minutes:
            return f"budget of {b.minutes:g} minutes reached"
        return None

    def _save_state(self, **changes) -> None:
        self.state.update(changes)
        if self.state.get("status") == "running":
            stamp(self.state)  # gcr.runtime.state.run_status tells a dead trainer from a live one
        write_json(self.state_path, self.state)

    # --- the terminal ---------------------------------------------------------------------------
    def progress_line(self, row: dict) -> str:
        b, t, f = self.cfg.budget, int(row.get("time_s") or 0), fmt_num
        parts = [
            f"[{t // 3600:d}:{t // 60 % 60:02d}:{t % 60:02d}]",
            f"env {f(row.get('env_steps') or 0)}{f'/{b.env_steps:,}' if b.env_steps else ''} "
            f"({f(row.get('actor_steps_per_s'), 1)}/s)",
            f"ep {f(row.get('episodes') or 0)} succ "
            + (f"{100 * row['success_rate']:.0f}%" if row.get("success_rate") is not None else "-")
            + f" ret {f(row.get('return_mean'), 1)}",
            f"upd {f(row.get('updates') or 0)} ({f(row.get('updates_per_s'), 1)}/s)",
        ]
        if self.cfg.uses_reward_model:
            parts.append(
                f"Φ v{f(row.get('phi_version'))} lbl {f(row.get('phi_labelled_frac'))} "
                f"lag {f(row.get('phi_lag_mean'), 1)}"
            )
            parts.append(
                f"rwd step {f(row.get('reward_step'))} loss {f(row.get('reward_loss'))} neg {f(row.get('negatives'))}"
            )
        return " | ".join(parts + self._progress_extra(row))

    def _progress_extra(self, row: dict) -> list[str]:
        """What only this placement shows at the line's end."""
        return []

    @property
    def _tty(self) -> bool:
        """Progress goes to a terminal: the bar is redrawn in place, and other lines clear it first."""
        return self.progress and hasattr(self.stream, "isatty") and self.stream.isatty()

    def _say(self, text: str) -> None:
        """A line of its own: on a terminal the progress bar is cleared first, so a message printed while it
        is drawn (a role that died, a restart) never shares its line."""
        if self._tty:
            text = "\r\033[K" + text
        print(text, file=self.stream, flush=True)

    @contextlib.contextmanager
    def warnings_clear_the_bar(self):
        """Route this process's warnings (a role that stopped beating, a slow peer) to the progress stream, each
        on a line of its own, as :meth:`_say` does. Logging that the caller configured
        (``logging.basicConfig``'s stream handler) is left as it is."""
        root = logging.getLogger()
        if any(type(h) is logging.StreamHandler for h in root.handlers):
            yield
            return
        handler = logging.StreamHandler(self.stream)
        handler.setLevel(logging.WARNING)
        handler.setFormatter(logging.Formatter(("\r\033[K" if self._tty else "") + "%(message)s"))
        root.addHandler(handler)
        try:
            yield
        finally:
            root.removeHandler(handler)

    def _closing(self, why: str, env_steps: int, detail: str = "") -> None:
        """The last lines: why it stopped, what is stored, how to resume, where the report is."""
        finished = self.state.get("status") == "finished"
        resume = "" if finished else f"; resume with `gcr train --resume {self.run_dir}`"
        if self.progress:
            self._say(f"\ngcr train: {why}; {env_steps:,} env steps stored{detail}{resume}")
        try:
            from gcr.experiments.report import write_report

            out = write_report(self.run_dir)
            if self.progress:
                self._say(f"gcr train: report in {out}")
        except Exception as e:  # noqa: BLE001 - a broken plot must not hide a finished run
            log.warning("report failed: %s", e)
