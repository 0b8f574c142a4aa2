"""Both placements show and keep a run the same way (gcr.runtime.front)."""

import io

from gcr.runtime.inprocess import InProcessRun
from gcr.runtime.run import TrainingRun, create_run

ROW = {
    "time_s": 3725.0,
    "env_steps": 1234,
    "actor_steps_per_s": 9.5,
    "episodes": 12,
    "success_rate": 0.25,
    "return_mean": 3.5,
    "updates": 900,
    "updates_per_s": 3.0,
    "phi_version": 4,
    "phi_labelled_frac": 1.0,
    "phi_lag_mean": 0.5,
    "reward_step": 80,
    "reward_loss": 0.125,
    "negatives": 30,
    "roles_alive": 5,
}


def test_both_placements_draw_the_same_progress_line(tmp_path, tiny_config, synthetic_demos):
    run_dir = create_run(tmp_path / "run", tiny_config(synthetic_demos, budget={"env_steps": 5000}))
    inproc, procs = InProcessRun(run_dir).progress_line(ROW), TrainingRun(run_dir).progress_line(ROW)
    assert inproc == (
        "[1:02:05] | env 1,234/5,000 (9.5/s) | ep 12 succ 25% ret 3.5 | upd 900 (3.0/s) | Φ v4 lbl 1.00 lag 0.5"
        " | rwd step 80 loss 0.12 neg 30"
    )
    assert procs == inproc + " | roles 5/5"  # what only the processes show: how many roles beat


def test_a_stopped_run_says_how_to_resume_and_a_finished_one_does_not(tmp_path, tiny_config, synthetic_demos):
    run_dir = create_run(tmp_path / "run", tiny_config(synthetic_demos))
    for cls in (InProcessRun, TrainingRun):
        out = io.StringIO()
        run = cls(run_dir, progress=True, stream=out)
        run.state["status"] = "stopped"
        run._closing("interrupted (Ctrl-C)", 640)
        assert f"interrupted (Ctrl-C); 640 env steps stored; resume with `gcr train --resume {run_dir}`" in (
            out.getvalue()
        )
        out = io.StringIO()
        run = cls(run_dir, progress=True, stream=out)
        run.state["status"] = "finished"
        run._closing("budget of 600 env steps reached", 640, " (actor waited 3% of the time)")
        first = out.getvalue().strip().splitlines()[0]
        assert first == "gcr train: budget of 600 env steps reached; 640 env steps stored (actor waited 3% of the time)"


def test_the_budget_counts_env_steps_first_then_minutes_over_every_start(tmp_path, tiny_config, synthetic_demos):
    cfg = tiny_config(synthetic_demos, budget={"env_steps": 100, "minutes": 2.0})
    run = InProcessRun(create_run(tmp_path / "run", cfg))
    assert run.budget_reason(99) is None
    assert run.budget_reason(100) == "budget of 100 env steps reached"
    run.state["elapsed_s"] = 119.0  # earlier starts
    assert run.budget_reason(10) is None
    run.state["elapsed_s"] = 120.0
    assert run.budget_reason(10) == "budget of 2 minutes reached"
    assert run.budget_reason(100) == "budget of 100 env steps reached"


def test_a_start_after_kill_9_counts_an_unclean_stop_and_keeps_the_live_time(tmp_path, tiny_config, synthetic_demos):
    import json

    run_dir = create_run(tmp_path / "run", tiny_config(synthetic_demos))
    state = {"status": "running", "elapsed_s": 10.0, "elapsed_s_live": 42.5, "segments": 1}
    (run_dir / "run_state.json").write_text(json.dumps(state))
    run = TrainingRun(run_dir)  # the processes count it on opening; in-process on run(), after its live-pid check
    assert run.state["unclean_stops"] == 1 and run.state["elapsed_s"] == 42.5
    assert run.elapsed_s() == 42.5  # not started: no time of this start yet
