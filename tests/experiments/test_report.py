"""Reports from a run folder's CSVs: curves, summary numbers."""

import csv
import json

from gcr.config import TrainConfig
from gcr.experiments.report import moving, summarize, write_report
from gcr.runtime.metrics import METRIC_COLUMNS
from gcr.runtime.roles.learner import EPISODE_FIELDS


def test_report_from_csvs(tmp_path):
    TrainConfig.preset("pick_cube", cpu=True).save(tmp_path / "config.json")
    (tmp_path / "run_state.json").write_text(json.dumps({"status": "finished", "elapsed_s": 120.0}))
    with open(tmp_path / "episodes.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=EPISODE_FIELDS)
        w.writeheader()
        for i in range(20):
            w.writerow(
                {
                    "env_steps": 100 * (i + 1),
                    "episode": i,
                    "actor_epoch": "e",
                    "return": 5.0 * (i >= 10),
                    "success": int(i >= 10),
                    "length": 100,
                    "policy_version": i,
                    "random_frac": 0,
                    "time_s": i,
                }
            )
    with open(tmp_path / "metrics.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=METRIC_COLUMNS)
        w.writeheader()
        for i in range(5):
            w.writerow(
                {
                    "time_s": 10 * i,
                    "env_steps": 400 * i,
                    "phi_mean": 0.5,
                    "phi_lag_mean": 0.2,
                    "phi_lag_max": 2,
                    "reward_loss": 1.0 / (i + 1),
                    "actor_steps_per_s": 9.0,
                }
            )
    out = write_report(tmp_path)
    s = summarize(tmp_path)
    assert s["success_rate_all"] == 0.5 and s["success_rate_last10"] == 1.0 and s["first_success_env_step"] == 1100
    assert s["phi_lag_max_overall"] == 2 and s["actor_steps_per_s_median"] == 9.0
    text = (out / "summary.md").read_text()
    assert "success rate, last 10 episodes | 1" in text and (out / "curves.png").stat().st_size > 10_000
    assert list(moving([0, 1, 1, 1], 2)) == [0.0, 0.5, 1.0, 1.0]


def _run_folder(path, fields, rows, **cfg_changes):
    path.mkdir()
    TrainConfig.preset("pick_cube", cpu=True, **cfg_changes).save(path / "config.json")
    with open(path / "episodes.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        for r in rows:
            w.writerow({k: v for k, v in r.items() if k in fields})
    return path


def test_intervention_rate_in_the_report_with_and_without_the_column(tmp_path):
    import numpy as np
    from matplotlib.image import imread

    rows = [
        {
            "env_steps": 20 * (i + 1),
            "episode": i,
            "actor_epoch": "e",
            "return": 0.0,
            "success": int(i >= 6),
            "length": 20,
            "policy_version": i,
            "random_frac": 0,
            "eval": 0,
            "time_s": i,
            "intervened_steps": max(0, 10 - 2 * i),
            "intervened_frac": max(0, 10 - 2 * i) / 20,
        }
        for i in range(10)
    ]
    hil = _run_folder(tmp_path / "hil", EPISODE_FIELDS, rows, interventions={"device": "keyboard"})
    s = summarize(hil)
    assert s["intervention_steps"] == 30 and s["intervened_episodes"] == 5
    assert abs(s["intervention_rate_all"] - 30 / 200) < 1e-9 and abs(s["intervention_rate_last10"] - 0.15) < 1e-9
    out = write_report(hil)
    assert "intervention rate, last 10 episodes | 0.15" in (out / "summary.md").read_text()
    # an old run: no interventions section, episodes.csv without the columns
    old_fields = EPISODE_FIELDS[: EPISODE_FIELDS.index("intervened_steps")]
    old = _run_folder(tmp_path / "old", old_fields, rows)
    s_old = summarize(old)
    assert "intervention_rate_all" not in s_old and s_old["success_rate_all"] == s["success_rate_all"]
    out_old = write_report(old)
    assert "| intervention" not in (out_old / "summary.md").read_text()
    # the plot differs only by the intervention curve (red) on the success panel
    a, b = imread(out / "curves.png"), imread(out_old / "curves.png")
    red = (a[..., 0] > 0.9) & (a[..., 1] < 0.2) & (a[..., 2] < 0.2)
    assert red.sum() > 50 and ((b[..., 0] > 0.9) & (b[..., 1] < 0.2) & (b[..., 2] < 0.2)).sum() == 0
    changed = np.abs(a - b).sum(-1) > 0
    assert changed[:, :545].any() and not changed[:, 560:].any()  # the other panels are untouched
    # a new run without a device: the columns are there (zeros) and the report is as for the old run
    plain = _run_folder(tmp_path / "plain", EPISODE_FIELDS, [{**r, "intervened_steps": 0} for r in rows])
    write_report(plain)
    assert "intervention_rate_all" not in summarize(plain)
    assert np.array_equal(imread(plain / "report" / "curves.png"), b)
