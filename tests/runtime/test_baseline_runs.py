"""The reward baselines in a real five-role run at toy size, surviving kill -9.

The runtime treats the four alike except where r2r (a ranking pre-trained, then frozen, beside its
discriminator) and airl (two outputs per frame, (g, h)) differ; gail and vice differ from them only
in their labels, which tests/reward/test_baselines.py checks per method, as it checks that each one
learns. So the kill -9 run here (about 25 s on two cores) is airl's; r2r and airl also run in-process."""

import json

import numpy as np
import pytest

from gcr.runtime.inprocess import InProcessRun
from gcr.runtime.run import TrainingRun, create_run


@pytest.mark.parametrize("reward", ["r2r", "airl"])
def test_a_baseline_trains_online_on_agent_frames_in_process(reward, tmp_path, synthetic_demos, tiny_config):
    cfg = tiny_config(
        synthetic_demos, reward=reward, budget={"env_steps": 60}, reward_model={"steps_per_env_step": 0.3}
    )
    run = create_run(tmp_path / "run", cfg)
    assert "budget" in InProcessRun(run, progress=False).run()
    latest = run / "learner" / (run / "learner" / "LATEST").read_text()
    loop = json.loads((latest / "reward_learner" / "reward_loop.json").read_text())
    data = json.loads((latest / "reward_learner" / "reward_data.json").read_text())
    assert data["agent_frames_in"] == 3 * 21  # every frame of the 3 episodes, once
    with np.load(latest / "labels_online.npz") as z:
        phi, labelled = z["phi"], z["version"] >= 0
    assert phi.shape[1:] == ((2,) if reward == "airl" else ())  # AIRL labels each frame with (g, h)
    assert labelled.any() and np.isfinite(phi[labelled]).all()
    assert loop["ema"] and json.loads((latest / "engine.json").read_text())["env_steps"] == 60
    assert (latest / "reward_learner" / "reward_latest.safetensors").exists()


@pytest.mark.slow
@pytest.mark.parametrize("reward", ["airl"])
def test_a_baseline_trains_online_on_agent_frames_and_loses_none_to_kill_9(
    reward, tmp_path, synthetic_demos, tiny_config, rt
):
    cfg = tiny_config(synthetic_demos, reward=reward, reward_model={"negatives_snapshot_s": 3.0})
    run = TrainingRun(create_run(tmp_path / "run", cfg), progress=False)
    run.start()
    driver = rt.Driver(run)
    try:
        # Agent frames reach the discriminator, which trains online; the learner's labels come from it.
        rt.wait(
            lambda: (
                rt.st(run, "reward_learner", "agent_frames_in") >= 40
                and rt.st(run, "reward_learner", "step") > 6
                and rt.st(run, "learner", "updates") > 0
                and rt.st(run, "learner", "phi_labelled_frac") > 0.5
            ),
            150,
            "agent frames, online discriminator steps and labelled learner updates",
            run,
        )
        assert rt.st(run, "reward_learner", "rejected") == 0
        # kill -9 of the reward learner: what it had acknowledged comes back from its snapshot + log.
        run.supervisor.kill("reward_learner")
        rt.wait(
            lambda: any(e.name == "reward_learner" and e.returncode == -9 for e in run.exits),
            10,
            "the reward learner's death",
            run,
        )
        sent = rt.st(run, "actor", "agent_frames_sent")
        run.rejoin("reward_learner")
        rt.wait(
            lambda: (
                rt.st(run, "reward_learner", "incarnation") == 1
                and rt.st(run, "reward_learner", "agent_frames_in") > sent
            ),
            90,
            "the reward learner to take frames again",
            run,
        )
    finally:
        driver.stop()
        run.stop("test done")
    actor = [json.loads(x) for x in (run.run_dir / "actor" / "stats.jsonl").read_text().splitlines()][-1]
    rl = json.loads((run.run_dir / "reward_learner" / "state.json").read_text())
    assert rl["agent_frames_in"] == actor["agent_frames_sent"] > 0  # every frame the actor sent, exactly once
    assert actor["neg_tx"]["dropped"] == 0
    latest = run.run_dir / "learner" / (run.run_dir / "learner" / "LATEST").read_text()
    with np.load(latest / "labels_online.npz") as z:
        phi, labelled = z["phi"], z["version"] >= 0
    assert phi.shape[1:] == ((2,) if reward == "airl" else ())  # AIRL labels each frame with (g, h)
    assert labelled.any() and np.isfinite(phi[labelled]).all()
    log = (run.run_dir / "logs" / "reward_learner.log").read_text()
    assert "resumed at reward step" in log
    assert (run.run_dir / "report" / "summary.md").exists()
