"""`gcr train` end to end from the command line, with a scripted operator intervening: kill -9 of the
whole run, then `--resume` finishes it and every intervention is kept."""

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest


def _gcr(*args):
    return [sys.executable, "-m", "gcr.cli", *map(str, args)]


#: The first segment's budget. How far it gets before its orphaned roles notice the kill depends on
#: the machine (it reached all 120 on a fast one), so the resume raises the budget to what that
#: segment stored plus ``MORE``: the resumed actor always has work left (its operator steps included).
STEPS = 120
MORE = 60


@pytest.mark.slow
def test_train_is_killed_with_sigkill_and_resume_finishes_the_run_keeping_interventions(tmp_path, synthetic_demos, rt):
    from gcr.agents import ReplayBuffer
    from gcr.experiments.report import summarize

    run = tmp_path / "run"
    # each actor start: 5 idle polls, 10 operator steps (gripper 3.0 is clipped to 1), a stop of 30 polls,
    # then the policy
    states = tmp_path / "states.json"
    script = [{"repeat": 5}, {"intervening": True, "action": [0.2, 0.0, -0.3, 3.0], "repeat": 10}]
    states.write_text(json.dumps([*script, {"stop": True, "repeat": 30}, {}]))
    sets = [
        *rt.TINY_SAC_SETS,
        "reward_model.pretrain_steps=4",
        "reward_model.publish_every=4",
        "reward_model.batch_size=4",
        "reward_model.embed_dim=16",
        "reward_model.max_steps_per_s=4",
        "learner.checkpoint_every_s=4",
        "actor.max_steps_per_update=2",
    ]
    cmd = _gcr(
        "train",
        "--task",
        "pick_cube",
        "--reward",
        "gcr",
        "--agent",
        "rlpd",
        "--demos",
        synthetic_demos,
        "--videos",
        synthetic_demos,
        "--run",
        run,
        "--placement",
        "processes",  # kill -9 of the orchestrator whose roles go on: what processes alone can show
        "--intervene",
        f"scripted:{states}",
        "--cpu",
        "--image-size",
        32,
        "--env-steps",
        STEPS,
        *[a for s in sets for a in ("--set", s)],
    )
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            rows = (run / "episodes.csv").read_text().count("\n") - 1 if (run / "episodes.csv").exists() else 0
            if (run / "learner" / "LATEST").exists() and rows >= 2:
                break
            assert proc.poll() is None, proc.stdout.read().decode()[-3000:]
            time.sleep(0.3)
        else:
            raise AssertionError("no checkpoint and two episodes within 120 s")
        os.kill(proc.pid, signal.SIGKILL)  # the orchestrator only: its roles notice and stop on their own
        proc.wait(10)
        assert "| operator " in proc.stdout.read().decode()  # the progress line shows the operator's steps
    finally:
        if proc.poll() is None:
            proc.kill()
    state = json.loads((run / "run_state.json").read_text())
    assert state["status"] == "running" and state["segments"] == 1
    from gcr.runtime.state import pid_alive

    rt.wait(lambda: not any(pid_alive(int(p)) for p in state["pids"].values() if p), 60, "the orphaned roles stop")
    first = json.loads((run / "learner" / (run / "learner" / "LATEST").read_text() / "state.json").read_text())
    with open(run / "episodes.csv") as f:  # rows past the last checkpoint, should it have been cut short
        logged = max(int(r["env_steps"]) for r in csv.DictReader(f))
    budget = max(first["env_steps"], logged) + MORE

    res = subprocess.run(
        _gcr("train", "--resume", run, "--quiet", "--set", f"budget.env_steps={budget}"),
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    state = json.loads((run / "run_state.json").read_text())
    assert state["status"] == "finished" and state["segments"] == 2 and state["unclean_stops"] == 1
    learner = json.loads((run / "learner" / (run / "learner" / "LATEST").read_text() / "state.json").read_text())
    assert learner["env_steps"] >= budget and sum(learner["stream_counts"].values()) == learner["env_steps"]
    assert len(learner["stream_counts"]) == 2, learner["stream_counts"]  # one actor epoch per start
    with open(run / "episodes.csv") as f:
        keys = [(r["actor_epoch"], r["episode"]) for r in csv.DictReader(f)]
    assert len(keys) == len(set(keys)) >= 3

    # the operator's steps of both starts, flagged, with the executed (clipped) action
    buf = ReplayBuffer.load(run / "learner" / (run / "learner" / "LATEST").read_text() / "replay.h5")
    assert buf.num_intervened == 20
    b = buf.sample(64, intervened_only=True)
    np.testing.assert_allclose(b["action"], np.broadcast_to(np.float32([0.2, 0.0, -0.3, 1.0]), (64, 4)))
    actor = json.loads((run / "actor" / "stats.jsonl").read_text().splitlines()[-1])  # the resumed actor's
    assert actor["intervention_steps"] == 10 and actor["pauses"] == 1 and actor["tx"]["dropped"] == 0
    with open(run / "episodes.csv") as f:
        assert [r["intervened_steps"] for r in csv.DictReader(f)][:2] == ["10", "0"]
    assert "drawn on the demo side" in (run / "logs" / "learner.log").read_text()
    s = summarize(run)
    assert s["intervention_steps"] == 20 and s["intervened_episodes"] == 2 and 0 < s["intervention_rate_all"] < 0.5
    assert "intervention rate" in (run / "report" / "summary.md").read_text()
    assert len(list((run / "events").glob("events.out.tfevents.*"))) == 2
    # each role's scalars under its own name, as in-process (tests/runtime/test_inprocess.py)
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from test_loggers import read_events

    tags = {tag for _, tag, _ in read_events(run / "events")}
    assert {t.split("/")[0] for t in tags} >= {"actor", "learner", "reward_learner", "reward_predictor", "run"}
    assert {"learner/env_steps", "learner/phi_labelled_frac", "actor/steps_per_s", "run/restarts"} <= tags
    assert "success rate" in (run / "report" / "summary.md").read_text()

    from gcr.cli import main

    assert main(["eval", str(run), "--episodes", "1", "--videos", "1", "--quiet"]) == 0
    ev = json.loads((run / "eval" / "eval.json").read_text())
    assert ev["episodes"] == 1 and (run / "eval" / "episode_00.mp4").stat().st_size > 0
