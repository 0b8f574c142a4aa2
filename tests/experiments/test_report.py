"""Reports from a run folder's CSVs: curves, summary numbers."""

import csv
import json

from gcr.experiments.report import moving, summarize, write_report
from gcr.experiments.train import TrainConfig
from gcr.runtime.roles.learner import EPISODE_FIELDS
from gcr.runtime.run import METRIC_COLUMNS


def test_report_from_csvs(tmp_path):
    TrainConfig.preset("pick_cube", cpu=True).save(tmp_path / "config.json")
    (tmp_path / "run_state.json").write_text(json.dumps({"status": "finished", "elapsed_s": 120.0}))
    with open(tmp_path / "episodes.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=EPISODE_FIELDS)
        w.writeheader()
        for i in range(20):
            w.writerow({"env_steps": 100 * (i + 1), "episode": i, "actor_epoch": "e", "return": 5.0 * (i >= 10),
                        "success": int(i >= 10), "length": 100, "policy_version": i, "random_frac": 0, "time_s": i})
    with open(tmp_path / "metrics.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=METRIC_COLUMNS)
        w.writeheader()
        for i in range(5):
            w.writerow({"time_s": 10 * i, "env_steps": 400 * i, "phi_mean": 0.5, "phi_lag_mean": 0.2,
                        "phi_lag_max": 2, "reward_loss": 1.0 / (i + 1), "actor_steps_per_s": 9.0})
    out = write_report(tmp_path)
    s = summarize(tmp_path)
    assert s["success_rate_all"] == 0.5 and s["success_rate_last10"] == 1.0 and s["first_success_env_step"] == 1100
    assert s["phi_lag_max_overall"] == 2 and s["actor_steps_per_s_median"] == 9.0
    text = (out / "summary.md").read_text()
    assert "success rate, last 10 episodes | 1" in text and (out / "curves.png").stat().st_size > 10_000
    assert list(moving([0, 1, 1, 1], 2)) == [0.0, 0.5, 1.0, 1.0]
