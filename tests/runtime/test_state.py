"""run_state.json tells a dead trainer from a running one (kill -9 leaves "running" behind)."""

import json
import socket
import subprocess
import sys
import time

from gcr.runtime.state import run_status, stamp


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_a_running_state_whose_trainer_is_gone_is_dead_and_says_how_to_resume():
    state = {"status": "running", "pid": _dead_pid(), "host": socket.gethostname(), "alive_at": time.time()}
    status, reason = run_status(state, "runs/pc")
    assert status == "dead" and "gcr train --resume runs/pc" in reason and str(state["pid"]) in reason
    assert run_status(stamp({"status": "running"})) == ("running", None)  # this process: alive


def test_from_another_host_only_the_last_write_tells():
    state = {"status": "running", "pid": 1, "host": "gpu-server-7", "alive_at": time.time() - 5}
    assert run_status(state) == ("running", None)
    state["alive_at"] = time.time() - 3600
    status, reason = run_status(state)
    assert status == "dead" and "gpu-server-7" in reason and "60 min" in reason


def test_finished_and_old_states_keep_what_they_say():
    assert run_status({"status": "finished", "stop_reason": "budget"}) == ("finished", "budget")
    status, reason = run_status({"status": "running"})  # written by an older gcr: no pid to check
    assert status == "running" and "cannot be told" in reason


def test_the_report_of_a_killed_run_says_dead(tmp_path):
    from gcr.experiments.report import summarize

    (tmp_path / "config.json").write_text(json.dumps({"task": "pick_cube"}))
    state = {"status": "running", "pid": _dead_pid(), "host": socket.gethostname(), "alive_at": time.time()}
    (tmp_path / "run_state.json").write_text(json.dumps(state))
    s = summarize(tmp_path)
    assert s["status"] == "dead" and f"gcr train --resume {tmp_path}" in s["stop_reason"]
