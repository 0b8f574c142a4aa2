"""`gcr train` with ``env.robot`` set: the actor drives a `gcr robot serve --sim pick_cube` process,
through an e-stop and a resume in the middle of the run."""

import importlib.util
import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gcr.robots import RobotClient

STEPS = 60


def _runtime_helpers():
    path = Path(__file__).parents[1] / "runtime" / "conftest.py"
    spec = importlib.util.spec_from_file_location("runtime_test_helpers", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
def test_gcr_train_runs_all_five_roles_through_a_robot_server(tmp_path, sim_server, transport):
    demos = _runtime_helpers().write_synthetic_demos(tmp_path / "demos.hdf5")
    proc, address = sim_server("--sim", "pick_cube", "--image-size", 32, "--cameras", "front", "--watchdog-s", 2)
    run = tmp_path / "run"
    sets = [
        *_runtime_helpers().TINY_SAC_SETS,
        "reward_model.pretrain_steps=4",
        "reward_model.publish_every=4",
        "reward_model.batch_size=4",
        "reward_model.embed_dim=16",
        "reward_model.max_steps_per_s=4",
        f"env.robot={address}",
    ]
    cmd = [
        sys.executable,
        "-m",
        "gcr.cli",
        "train",
        "--task",
        "pick_cube",
        "--reward",
        "gcr",
        "--agent",
        "rlpd",
        "--demos",
        demos,
        "--videos",
        demos,
        "--run",
        run,
        "--cpu",
        "--image-size",
        "32",
        "--env-steps",
        STEPS,
        "--quiet",
        *[a for s in sets for a in ("--set", s)],
    ]
    err_file = open(tmp_path / "train.err", "w")  # noqa: SIM115 - a file, not a pipe: it never fills up
    proc_train = subprocess.Popen(list(map(str, cmd)), stdout=subprocess.DEVNULL, stderr=err_file)
    err = lambda: (tmp_path / "train.err").read_text()[-3000:]  # noqa: E731
    client = RobotClient(address, timeout_s=30.0, transport=transport)  # a monitor: a loaded CI may starve the server
    try:
        # Mid-run e-stop: the actor stops stepping (it waits, it does not crash), then goes on after resume.
        deadline = time.monotonic() + 120
        while client.status()["acts"] < 10:
            assert proc_train.poll() is None and time.monotonic() < deadline, err()
            time.sleep(0.2)
        client.estop("test")
        time.sleep(0.5)
        frozen = client.status()["acts"]
        time.sleep(1.5)
        assert client.status()["acts"] == frozen < STEPS and proc_train.poll() is None
        client.resume()
        assert proc_train.wait(timeout=150) == 0, err()
        status = client.status()
    finally:
        client.close()
        if proc_train.poll() is None:
            proc_train.kill()
        err_file.close()
    config = json.loads((run / "config.json").read_text())
    assert config["env"]["robot"] == address
    state = json.loads((run / "run_state.json").read_text())
    assert state["status"] == "finished", state
    for role in ("actor", "learner", "reward_learner", "reward_predictor", "goal_classifier"):
        assert (run / "logs" / f"{role}.log").stat().st_size > 0, role
    actor = [json.loads(x) for x in (run / "actor" / "stats.jsonl").read_text().splitlines()][-1]
    assert actor["steps"] >= STEPS and actor["episodes"] >= 1
    assert actor["robot"]["steps"] == actor["steps"] and actor["robot"]["estop_waits"] >= 1  # in the actor's status
    learner = json.loads((run / "learner" / (run / "learner" / "LATEST").read_text() / "state.json").read_text())
    assert learner["env_steps"] == actor["transitions"]  # the e-stop lost no transition
    # Every env step of the run went through the server; the actor's exit halted the arm.
    # (each episode began with a reset; none followed the last: the budget was taken)
    assert status["acts"] == actor["steps"] and status["resets"] >= actor["episodes"]
    assert status["stops"] >= 1 and proc.poll() is None


@pytest.mark.slow
def test_a_robot_server_that_dies_stops_the_run_cleanly_with_the_actors_own_error(tmp_path, sim_server, transport):
    """Issue 25, fault 1: kill -9 the robot server mid-run. The actor's error (not only its exit code) reaches
    the terminal, the actor is not restarted in vain (no robot answers a new one either), and `gcr train`
    stops cleanly with its checkpoint and the resume command, instead of waiting forever."""
    proc, address = sim_server("--sim", "pick_cube", "--image-size", 32, "--cameras", "front", "--watchdog-s", 2)
    run = tmp_path / "run"
    sets = [*_runtime_helpers().TINY_SAC_SETS, f"env.robot={address}"]
    cmd = [sys.executable, "-m", "gcr.cli", "train", "--task", "pick_cube", "--reward", "sparse", "--agent", "sac"]
    cmd += ["--run", run, "--cpu", "--image-size", "32", "--env-steps", 100_000]
    cmd += [a for s in sets for a in ("--set", s)]
    err_file = open(tmp_path / "train.err", "w")  # noqa: SIM115 - a file, not a pipe: it never fills up
    train = subprocess.Popen(list(map(str, cmd)), stdout=subprocess.DEVNULL, stderr=err_file)
    err = lambda: (tmp_path / "train.err").read_text()  # noqa: E731
    client = RobotClient(address, timeout_s=30.0, transport=transport)  # a monitor: a loaded CI may starve the server
    try:
        deadline = time.monotonic() + 120
        while client.status()["acts"] < 10:
            assert train.poll() is None and time.monotonic() < deadline, err()[-3000:]
            time.sleep(0.2)
        proc.kill()
        proc.wait(60)  # SIGKILL; on a loaded machine the exit can take a few seconds to be reaped
        try:
            rc = train.wait(timeout=120)  # the actor's 10 s answer timeout, then the learner's checkpoint
        except subprocess.TimeoutExpired:
            pytest.fail("gcr train still runs 120 s after its robot server died:\n" + err()[-3000:])
    finally:
        client.close()
        if train.poll() is None:
            train.kill()
        err_file.close()
    text = err()
    assert rc == 1, text[-3000:]
    assert "stopped answering" in text  # the actor's own words, on the terminal
    assert text.count("exited with code") == 1, text[-3000:]  # not restarted into the same error
    assert "restarting it cannot fix" in text and f"gcr train --resume {run}" in text
    state = json.loads((run / "run_state.json").read_text())
    assert state["status"] == "stopped" and "actor" in state["stop_reason"], state
    assert (run / "learner" / "LATEST").exists()  # what was collected is checkpointed
