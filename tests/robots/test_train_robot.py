"""`gcr train` with ``env.robot`` set: the actor drives a `gcr robot serve --sim pick_cube` process."""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

from gcr.robots import RobotClient

STEPS = 40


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
    sets = ["env.episode_length=20", "sac.hidden_dims=[32,32]", "sac.batch_size=16", "sac.random_steps=20",
            "sac.buffer_capacity=4000", "reward_model.pretrain_steps=4", "reward_model.publish_every=4",
            "reward_model.batch_size=4", "reward_model.embed_dim=16", "reward_model.max_steps_per_s=4",
            "learner.start_after=16", "runtime.log_every_s=1", "runtime.heartbeat_s=0.5", f"env.robot={address}"]
    cmd = [sys.executable, "-m", "gcr.cli", "train", "--task", "pick_cube", "--reward", "gcr", "--agent", "rlpd",
           "--demos", demos, "--videos", demos, "--run", run, "--cpu", "--image-size", "32", "--env-steps", STEPS,
           "--quiet", *[a for s in sets for a in ("--set", s)]]
    res = subprocess.run(list(map(str, cmd)), capture_output=True, text=True, timeout=170)
    assert res.returncode == 0, res.stderr[-3000:]
    config = json.loads((run / "config.json").read_text())
    assert config["env"]["robot"] == address
    state = json.loads((run / "run_state.json").read_text())
    assert state["status"] == "finished", state
    for role in ("actor", "learner", "reward_learner", "reward_predictor", "goal_classifier"):
        assert (run / "logs" / f"{role}.log").stat().st_size > 0, role
    actor = [json.loads(x) for x in (run / "actor" / "stats.jsonl").read_text().splitlines()][-1]
    assert actor["steps"] >= STEPS and actor["episodes"] >= 1
    client = RobotClient(address, timeout_s=5.0, transport=transport)
    try:
        status = client.status()
    finally:
        client.close()
    # Every env step of the run went through the server; the actor's exit halted the arm.
    assert status["acts"] == actor["steps"] and status["resets"] >= actor["episodes"] + 1
    assert status["stops"] >= 1 and proc.poll() is None
