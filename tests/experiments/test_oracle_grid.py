"""``oracle`` as a reward of an experiment grid: no video data, checked per task, and reported like any reward."""

import json
from pathlib import Path

from gcr.experiments.spec import ExperimentSpec, settings, train_config

GRID = {
    "name": "oracle",
    "cpu": True,
    "grid": [
        {
            "name": "g",
            "tasks": ["pick_cube", "square"],
            "rewards": ["oracle", "sparse", "gcr"],
            "agents": ["sac"],
            "seeds": [0],
            "env_steps": 100,
            "video_data": ["videos.hdf5"],
        }
    ],
}


def test_oracle_cells_need_no_videos_and_a_task_without_a_potential_is_marked(tmp_path):
    cells = {(c.task, c.reward): c for c in ExperimentSpec.from_dict(GRID, tmp_path / "s.toml").cells()}
    oracle = cells[("pick_cube", "oracle")]
    assert oracle.video_data == () and oracle.invalid is None  # like sparse: nothing to learn a reward from
    assert cells[("pick_cube", "gcr")].video_data == ("videos.hdf5",)
    bad = cells[("square", "oracle")]
    assert "task 'square' has no oracle potential" in bad.invalid
    assert "pick_cube, lift, lift_fixed, can, stack" in bad.invalid
    assert cells[("square", "sparse")].invalid is None
    spec = ExperimentSpec.from_dict(GRID, tmp_path / "s.toml")
    cfg = train_config(spec, oracle, tmp_path).validate(check_files=False)
    assert cfg.reward == "oracle" and cfg.videos == ()
    assert settings(spec, oracle, tmp_path)["runtime"]["placement"] == "inprocess"


def _fake_cell(results: Path, reward: str, seed: int, returns: list[float]) -> None:
    rdir = results / "g" / f"pick_cube-{reward}-sac-s{seed}"
    rdir.mkdir(parents=True)
    rows = ["episode,env_steps,return,success,eval"] + [
        f"{i},{100 * (i + 1)},{r},{int(r > 0)},0" for i, r in enumerate(returns)
    ]
    (rdir / "episodes.csv").write_text("\n".join(rows) + "\n")
    cell = {"grid": "g", "task": "pick_cube", "reward": reward, "agent": "sac", "demos": 0, "variant": ""}
    cell |= {"seed": seed, "env_steps": 100 * len(returns)}
    rec = {"name": f"g/{rdir.name}", "status": "finished", "cell": cell, "env_steps_target": cell["env_steps"]}
    (rdir / "cell.json").write_text(json.dumps(rec))


def test_the_report_tables_and_plots_the_oracle_beside_the_others(tmp_path):
    from gcr.experiments.comparison import write_report

    res = tmp_path / "results"
    for seed in (0, 1):
        _fake_cell(res, "oracle", seed, [0, 40 + seed, 60])
        _fake_cell(res, "gcr", seed, [0, 5, 10 + seed])
        _fake_cell(res, "sparse", seed, [0, 0, seed])
    md = write_report(res).read_text()
    assert "| task | gcr | oracle | sparse |" in md
    assert "| pick_cube, no demos | 5.2 ± 0.2 (n=2) | **33.5 ± 0.2 (n=2)** | 0.2 ± 0.2 (n=2) |" in md
    assert "clearly below oracle" in md  # GCR against the ceiling
    assert (res / "report" / "g_bars.png").stat().st_size > 0 and (res / "report" / "g_curves.png").exists()
