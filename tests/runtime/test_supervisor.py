"""Supervisor: roles start with a thread budget, a crash is detected by exit code, rejoin restarts it."""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gcr.errors import GcrError
from gcr.runtime import RoleSpec, Supervisor, thread_env
from gcr.runtime.supervisor import EXIT_NO_RESTART

ROLES = Path(__file__).with_name("roles.py")


def _records(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


def test_crashed_role_is_reported_and_restarted(tmp_path):
    out = tmp_path / "env.jsonl"
    exits = []
    spec = RoleSpec("reward_learner", f"{ROLES}:record_env", {"out": str(out), "use_torch": True}, threads=2)
    with Supervisor([spec], log_dir=tmp_path / "logs", on_exit=exits.append, grace_s=5) as sup:
        sup.start()
        # Deadlines sized for a loaded machine (a fresh process importing torch beside busy cores); the
        # conditions end the waits as soon as they hold.
        ex = sup.wait("reward_learner", timeout=90)  # the first incarnation exits with code 3
        assert ex.returncode == 3 and not ex.expected and "exited with code 3" in ex.describe()
        assert not sup.running("reward_learner") and sup.status()["reward_learner"]["returncode"] == 3

        sup.rejoin("reward_learner")
        deadline = time.monotonic() + 120
        while len(_records(out)) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert len(_records(out)) == 2, "the restarted role did not start within 120 s"
        assert sup.running("reward_learner") and sup.status()["reward_learner"]["incarnation"] == 1
        assert sup.poll() == []  # nothing new died
        codes = sup.stop("reward_learner")  # SIGTERM → the role's stop_event → clean exit
        assert codes == {"reward_learner": 0}
        assert [e.expected for e in sup.poll()] == []  # stop() reports through its return value
    first, second = _records(out)
    assert first["incarnation"] == 0 and second["incarnation"] == 1
    for rec in (first, second):
        assert rec["OMP_NUM_THREADS"] == "2" and rec["MKL_NUM_THREADS"] == "2" and rec["GCR_TORCH_THREADS"] == "2"
    assert second["torch_threads"] == 2
    assert exits == []  # on_exit is called by poll(), and wait() reported the crash itself


def test_stop_sends_one_sigterm(tmp_path):
    """stop() signalled every role, then _stop() signalled each again. A second SIGTERM that lands while a cleanly
    stopping role's interpreter finalises (Python has put SIGTERM back to its default) kills it with -15: a
    clean stop read as a crash (seen once in a fresh clone's run of the test above)."""
    out = tmp_path / "env.jsonl"
    spec = RoleSpec("reward_learner", f"{ROLES}:record_env", {"out": str(out), "crash_first": False})
    with Supervisor([spec], log_dir=tmp_path / "logs", grace_s=30) as sup:
        sup.start()
        deadline = time.monotonic() + 90
        while not _records(out) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert _records(out), "the role did not start within 90 s"
        popen = sup._get("reward_learner").popen
        sent = []
        terminate = popen.terminate
        popen.terminate = lambda: (sent.append(1), terminate())
        assert sup.stop("reward_learner") == {"reward_learner": 0}
    assert len(sent) == 1


def test_poll_reports_an_unexpected_death_once(tmp_path):
    exits = []
    spec = RoleSpec("actor", f"{ROLES}:record_env", {"out": str(tmp_path / "env.jsonl"), "crash_first": False})
    with Supervisor([spec], on_exit=exits.append, grace_s=2) as sup:
        sup.start()
        sup.kill("actor")
        assert [e.returncode for e in sup.poll()] == [-9] and sup.poll() == []
        assert len(exits) == 1 and "SIGKILL" in exits[0].describe()
        pid = sup.rejoin("actor")
        assert sup.running("actor") and sup.pid("actor") == pid


def test_a_role_that_fails_on_a_gcr_error_says_why_and_asks_not_to_be_restarted(tmp_path):
    """The role's own words reach the RoleExit (and so the terminal); a GcrError, which a restart would only
    repeat, exits with EXIT_NO_RESTART, a crash with an ordinary code."""
    specs = [RoleSpec(n, f"{ROLES}:fail", {"how": n}) for n in ("gcr_error", "crash")]
    with Supervisor(specs, log_dir=tmp_path / "logs", grace_s=2) as sup:
        sup.start()
        gcr_error, crash = sup.wait("gcr_error", timeout=30), sup.wait("crash", timeout=30)
    assert gcr_error.returncode == EXIT_NO_RESTART and not gcr_error.restartable
    assert gcr_error.error == "the robot server at tcp://127.0.0.1:1 stopped answering mid-episode"
    assert "stopped answering mid-episode" in gcr_error.describe()
    assert crash.returncode == 1 and crash.restartable and crash.error == "RuntimeError: a bug"
    assert "Traceback" in (tmp_path / "logs" / "crash.log").read_text()  # the log keeps the whole story


def test_specs_are_validated():
    with pytest.raises(GcrError, match="must be 'package.module:function'"):
        RoleSpec("x", "no_colon")
    with pytest.raises(GcrError, match="JSON"):
        RoleSpec("x", "m:f", {"model": object()})
    with pytest.raises(GcrError, match="unknown role"):
        Supervisor().rejoin("ghost")
    assert thread_env(1)["OMP_NUM_THREADS"] == "1"


@pytest.mark.parametrize(
    "call, torch_threads",
    [
        ("from gcr.runtime.supervisor import cap_threads; cap_threads(1)", 1),
        ("from gcr.cli import main; main(['tasks'])", None),
    ],
    ids=["cap_threads", "every gcr command"],
)
def test_numpy_blas_runs_on_one_thread(call, torch_threads):
    """numpy is loaded (with OpenBLAS's own thread count) before the cap, as in every gcr process: the cap must
    still reach it, or gym-hil's controller runs its tiny inverses on two threads beside a busy core."""
    code = (
        "import contextlib, io, json, numpy, torch\n"
        "from threadpoolctl import threadpool_info\n"
        f"with contextlib.redirect_stdout(io.StringIO()):\n    {call}\n"
        "blas = [i['num_threads'] for i in threadpool_info() if i['user_api'] == 'blas']\n"
        "print(json.dumps({'blas': blas, 'torch': torch.get_num_threads()}))\n"
    )
    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["blas"] == [1], got
    assert torch_threads is None or got["torch"] == torch_threads
