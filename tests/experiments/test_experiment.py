"""`gcr experiment`: specs expand into cells, cells run as `gcr train` runs and resume, the report."""

import argparse
import csv
import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gcr.errors import GcrError
from gcr.experiments.runner import machine_info
from gcr.experiments.spec import ExperimentSpec, settings, settings_hash

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "runtime"))
from conftest import write_synthetic_demos  # noqa: E402  (tests/runtime/conftest.py)

#: Every part of a real run, sized for a test (as tests/runtime's tiny_train_config).
TINY = [
    "env.episode_length=20",
    "sac.hidden_dims=[32,32]",
    "sac.batch_size=16",
    "sac.random_steps=20",
    "sac.buffer_capacity=4000",
    "sac.num_critics=2",
    "reward_model.pretrain_steps=4",
    "reward_model.publish_every=4",
    "reward_model.batch_size=4",
    "reward_model.embed_dim=16",
    "learner.start_after=16",
    "runtime.log_every_s=1",
    "runtime.heartbeat_s=0.5",
]


def toy_spec(path: Path, demos: Path, *, grids: str, env_steps: int = 60, extra: str = "") -> Path:
    sets = ", ".join(json.dumps(s) for s in TINY)
    path.write_text(f"""
name = "toy"
cpu = true
image_size = 32
lockstep = 4.0
set = [{sets}]
startup_s = 20
{extra}
[estimate]
pick_cube = 20.0
[data.demos]
path = "{demos}"
{grids.replace("ENV_STEPS", str(env_steps))}
""")
    return path


GRID = """
[[grid]]
name = "t1"
tasks = ["pick_cube"]
rewards = ["gcr", "sparse"]
agents = ["rlpd"]
demos = [2]
seeds = [0]
env_steps = ENV_STEPS
demo_data = "demos"
video_data = ["demos"]
"""
SPARSE = GRID.replace('"gcr", "sparse"', '"sparse"')
#: A sparse cell that checkpoints every 2 s, for the tests that stop a runner mid-cell.
SPARSE_CHECKPOINTED = SPARSE.replace("demo_data =", 'set = ["learner.checkpoint_every_s=2"]\ndemo_data =')
BROKEN = """
[[grid]]
name = "broken"
tasks = ["pick_cube", "no_such_task"]
rewards = ["sparse"]
agents = ["rlpd"]
seeds = [0]
env_steps = ENV_STEPS
demo_data = "demos"
set = ["goal.classifier=no_such_module:Classifier"]
[[grid]]
name = "nodata"
tasks = ["pick_cube"]
rewards = ["sparse"]
agents = ["rlpd"]
seeds = [0]
env_steps = ENV_STEPS
demo_data = "/nonexistent/demos.hdf5"
"""


def _gcr(*args):
    return [sys.executable, "-m", "gcr.cli", *map(str, args)]


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    return write_synthetic_demos(tmp_path_factory.mktemp("expdata") / "demos.hdf5")


# --- specs ---------------------------------------------------------------------------------------
def test_spec_expands_a_grid_into_named_cells_with_variants(tmp_path, demos):
    spec = ExperimentSpec.load(
        toy_spec(
            tmp_path / "s.toml",
            demos,
            grids=GRID.replace("seeds = [0]", "seeds = [0, 1]")
            + '[grid.variants]\nbase = {}\nw0 = { set = ["reward_model.omega1=0"] }\n',
        )
    )
    cells = spec.cells()
    names = [c.name for c in cells]
    assert len(cells) == 2 * 2 * 2 and len(set(names)) == 8
    # rewards interleave within a seed: a grid run in parts has every reward's first seeds first
    assert names[:2] == ["t1/pick_cube-gcr-rlpd-d2-base-s0", "t1/pick_cube-sparse-rlpd-d2-base-s0"]
    sparse = next(c for c in cells if c.reward == "sparse")
    assert sparse.video_data == () and sparse.demo_data == "demos"  # sparse learns no reward
    w0 = next(c for c in cells if c.variant == "w0" and c.reward == "gcr")
    assert "reward_model.omega1=0" in w0.sets and w0.sets[: len(TINY)] == tuple(TINY)


def test_only_runs_a_part_of_a_grid_and_refuses_a_value_no_cell_has(tmp_path, demos, capsys):
    """``--only reward=sparse --only seed=1`` plans just those cells, in the grid's order; a typo in a value or
    a field is refused with what the cells do have, instead of selecting nothing in silence."""
    from gcr.cli import main
    from gcr.experiments.spec import parse_only, select

    path = toy_spec(tmp_path / "s.toml", demos, grids=GRID.replace("seeds = [0]", "seeds = [0, 1, 2]"))
    spec = ExperimentSpec.load(path)
    picked = spec.cells(only=parse_only(["reward=sparse", "seed=1,2"]))
    assert [c.name for c in picked] == ["t1/pick_cube-sparse-rlpd-d2-s1", "t1/pick_cube-sparse-rlpd-d2-s2"]
    assert select(spec.cells(), {"reward": ("gcr", "sparse")}) == spec.cells()
    assert main(["experiment", "plan", str(path), "--dir", str(tmp_path / "x"), "--only", "seed=2"]) == 0
    out = capsys.readouterr().out
    assert "gcr-rlpd-d2-s2" in out and "sparse-rlpd-d2-s2" in out and "-s0" not in out and "-s1" not in out
    with pytest.raises(GcrError, match=r"no cell of these grids has reward 'gcrr'; they have gcr, sparse"):
        spec.cells(only=parse_only(["reward=gcrr"]))
    with pytest.raises(GcrError, match=r"FIELD one of task, reward, agent, demos, variant, seed"):
        parse_only(["rewards=gcr"])


def test_settings_hash_ignores_the_budget_but_not_a_setting(tmp_path, demos):
    spec = ExperimentSpec.load(toy_spec(tmp_path / "s.toml", demos, grids=GRID))
    cell = spec.cells()[0]
    h = settings_hash(settings(spec, cell, tmp_path))
    cell.env_steps *= 10
    assert settings_hash(settings(spec, cell, tmp_path)) == h
    cell.sets = cell.sets + ("reward_model.omega2=0.5",)
    assert settings_hash(settings(spec, cell, tmp_path)) != h


@pytest.mark.parametrize(
    "text, needle",
    [
        ("[[grid]]\nname='a'\ntasks=['pick_cube']\nrewards=['gcr']\nseeds=[0]\nenv_steps=10\nbogus=1\n", "bogus"),
        ("[[grid]]\nname='a'\ntasks=['pick_cube']\nrewards=['gcr']\nseeds=[0]\n", "env_steps"),
        ("name='x'\n", "no [[grid]]"),
        ("[[grid]\n", "not valid TOML"),
    ],
)
def test_bad_specs_name_the_problem(tmp_path, text, needle):
    (tmp_path / "bad.toml").write_text(text)
    with pytest.raises(GcrError, match=needle.replace("[", r"\[")):
        ExperimentSpec.load(tmp_path / "bad.toml")


def test_unknown_names_mark_the_cell_not_the_spec(tmp_path, demos):
    spec = ExperimentSpec.load(toy_spec(tmp_path / "s.toml", demos, grids=GRID.replace('"sparse"]', '"no_reward"]')))
    bad = [c for c in spec.cells() if c.invalid]
    assert len(bad) == 1 and "unknown reward 'no_reward'" in bad[0].invalid


def test_shipped_specs_load_and_name_every_cell():
    root = Path(__file__).resolve().parents[2] / "experiments"
    for name, at_least in (("paper_cpu.toml", 40), ("paper_gpu.toml", 200)):
        spec = ExperimentSpec.load(root / name)
        cells = spec.cells()
        assert len(cells) >= at_least and not [c.invalid for c in cells if c.invalid]
        for c in cells:  # every data name a cell uses is a [data] table of the spec
            assert all(d in spec.data for d in [c.demo_data, *c.video_data] if d), c.name


# --- running ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def ran(tmp_path_factory, demos):
    """One toy experiment: GCR + sparse cells that finish, plus cells that cannot run."""
    root = tmp_path_factory.mktemp("exp")
    spec = toy_spec(root / "toy.toml", demos, grids=GRID + BROKEN)
    res = subprocess.run(
        _gcr("experiment", "run", spec, "--dir", root / "exp", "--progress-every", "2"),
        capture_output=True,
        text=True,
        timeout=400,
    )
    return root, spec, res


@pytest.mark.slow
def test_run_finishes_cells_and_marks_the_broken_ones_failed(ran):
    root, spec, res = ran
    assert res.returncode == 1, res.stderr[-3000:]  # some cells failed; the others ran
    results = root / "exp" / "results"
    for reward in ("gcr", "sparse"):
        rec = json.loads((results / f"t1/pick_cube-{reward}-rlpd-d2-s0/cell.json").read_text())
        assert rec["status"] == "finished" and rec["env_steps_done"] >= 60, rec
        assert rec["machines"] == [machine_info()]  # where it ran, bf16 or fp32 included
        for f in ("episodes.csv", "metrics.csv", "summary.json", "config.json"):
            assert (results / f"t1/pick_cube-{reward}-rlpd-d2-s0" / f).stat().st_size > 0
    insp = json.loads((results / "t1/pick_cube-gcr-rlpd-d2-s0/inspection.json").read_text())
    assert 1 <= insp["failed_episodes"] <= 4 and insp["videos"] == 4 and len(insp["curves_failed"][0]) > 5
    crashed = json.loads((results / "broken/pick_cube-sparse-rlpd-s0/cell.json").read_text())
    assert crashed["status"] == "failed" and crashed["crashes"] == 3 and "no_such_module" in crashed["error"]
    unknown = json.loads((results / "broken/no_such_task-sparse-rlpd-s0/cell.json").read_text())
    assert unknown["status"] == "failed" and "unknown task 'no_such_task'" in unknown["error"]
    missing = json.loads((results / "nodata/pick_cube-sparse-rlpd-s0/cell.json").read_text())
    assert missing["status"] == "failed" and "/nonexistent/demos.hdf5" in missing["error"]
    err = res.stderr
    assert "expected wall time" in err and "FAILED broken/pick_cube-sparse-rlpd-s0 after 3 crashes" in err
    assert "ETA" in err and "finished t1/pick_cube-gcr-rlpd-d2-s0" in err


@pytest.mark.slow
def test_a_second_run_skips_finished_cells_and_a_raised_budget_extends_them(ran, tmp_path):
    root, spec, _ = ran
    res = subprocess.run(
        _gcr("experiment", "run", spec, "--dir", root / "exp", "--grid", "t1"),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0 and "2 finished" in res.stderr and "start " not in res.stderr, res.stderr[-2000:]
    toy_spec(  # the sparse cell only: extending the GCR cell exercises the same resume, at twice the cost
        spec,
        Path(json.loads((root / "exp/results/t1/pick_cube-sparse-rlpd-d2-s0/config.json").read_text())["demos"]),
        grids=SPARSE,
        env_steps=120,
    )
    res = subprocess.run(
        _gcr("experiment", "run", spec, "--dir", root / "exp", "--grid", "t1"),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0 and "extend" in res.stderr, res.stderr[-3000:]
    rec = json.loads((root / "exp/results/t1/pick_cube-sparse-rlpd-d2-s0/cell.json").read_text())
    assert rec["status"] == "finished" and rec["env_steps_done"] >= 120 and rec["env_steps_target"] == 120
    state = json.loads((root / "exp/cells/t1/pick_cube-sparse-rlpd-d2-s0/run_state.json").read_text())
    assert state["segments"] == 2  # resumed from the run folder, not started over


@pytest.mark.slow
def test_a_changed_setting_is_refused(ran):
    root, spec, _ = ran
    text = spec.read_text()
    spec.write_text(text.replace('"reward_model.embed_dim=16"', '"reward_model.embed_dim=8"'))
    try:
        res = subprocess.run(
            _gcr("experiment", "run", spec, "--dir", root / "exp", "--grid", "t1"),
            capture_output=True,
            text=True,
            timeout=120,
        )
    finally:
        spec.write_text(text)
    assert res.returncode == 2 and "refusing to run" in res.stderr and "reward_model.embed_dim: 16 -> 8" in res.stderr


@pytest.mark.slow
def test_report_makes_bars_curves_table_csv_and_inspection(ran):
    root, _, _ = ran
    from gcr.experiments.comparison import write_report

    path = write_report(root / "exp")
    md = path.read_text()
    assert "| pick_cube, 2 demos |" in md and "Did the agent hack the learned reward?" in md
    assert "Cells not finished" in md and "broken/pick_cube-sparse-rlpd-s0" in md
    for f in ("t1_bars.png", "t1_curves.png", "t1_inspection.png", "cells.csv", "curves.csv"):
        assert (path.parent / f).stat().st_size > 0
    with open(path.parent / "cells.csv") as f:
        rows = list(csv.DictReader(f))
    assert {r["reward"] for r in rows} == {"gcr", "sparse"}
    with open(root / "exp/results/t1/pick_cube-gcr-rlpd-d2-s0/episodes.csv") as f:
        eps = [r for r in csv.DictReader(f) if r.get("eval") != "1"]
    gcr = next(r for r in rows if r["reward"] == "gcr")
    target = json.loads((root / "exp/results/t1/pick_cube-gcr-rlpd-d2-s0/cell.json").read_text())["env_steps_target"]
    total = sum(float(e["return"]) for e in eps if float(e["env_steps"]) <= target)
    assert float(gcr["cumulative_return"]) == pytest.approx(total, abs=1e-3)


def _start_runner(tmp_path: Path, demos: Path, env_steps: int):
    """`gcr experiment run` on one sparse cell in its own session (so a test can signal it as a terminal would)."""
    spec = toy_spec(tmp_path / "toy.toml", demos, grids=SPARSE_CHECKPOINTED, env_steps=env_steps)
    exp = tmp_path / "exp"
    proc = subprocess.Popen(
        _gcr("experiment", "run", spec, "--dir", exp),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    return spec, exp, proc, exp / "cells/t1/pick_cube-sparse-rlpd-d2-s0"


@pytest.mark.slow
def test_kill_9_of_the_runner_stops_its_cell_cleanly_and_a_rerun_finishes_it(tmp_path, demos):
    spec, exp, proc, run = _start_runner(tmp_path, demos, 300)  # all but a few steps run after the kill
    try:
        deadline = time.monotonic() + 120
        while not (
            (run / "learner/LATEST").exists()
            and (run / "episodes.csv").exists()
            and (run / "episodes.csv").read_text().count("\n") >= 3
        ):
            assert time.monotonic() < deadline and proc.poll() is None, "the cell did not start"
            time.sleep(0.3)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    deadline = time.monotonic() + 120  # the orchestrator got SIGTERM from the kernel: it stops and checkpoints
    while json.loads((run / "run_state.json").read_text())["status"] == "running":
        assert time.monotonic() < deadline, "the orphaned run did not stop"
        time.sleep(0.3)
    assert json.loads((run / "run_state.json").read_text())["status"] == "stopped"
    res = subprocess.run(_gcr("experiment", "run", spec, "--dir", exp), capture_output=True, text=True, timeout=300)
    assert res.returncode == 0 and "resume" in res.stderr, res.stderr[-3000:]
    rec = json.loads((exp / "results/t1/pick_cube-sparse-rlpd-d2-s0/cell.json").read_text())
    assert rec["status"] == "finished" and rec["crashes"] == 0 and rec["env_steps_done"] >= 300


@pytest.mark.slow
def test_ray_runs_cells_as_tasks_and_writes_results_back(tmp_path, demos):
    ray = pytest.importorskip("ray")
    from gcr.experiments.runner import Experiment

    # One episode: Ray's own start-up is most of this test's time.
    spec = ExperimentSpec.load(toy_spec(tmp_path / "toy.toml", demos, grids=SPARSE, env_steps=20, extra="cpus = 1"))
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    try:
        counts = Experiment(spec, tmp_path / "exp").run(ray_address="local", progress_every_s=5)
    finally:
        ray.shutdown()
    assert counts["finished"] == 1 and not counts["failed"]
    rdir = tmp_path / "exp/results/t1/pick_cube-sparse-rlpd-d2-s0"
    assert json.loads((rdir / "cell.json").read_text())["status"] == "finished"
    assert (rdir / "episodes.csv").read_text().count("\n") >= 2


def test_a_twin_cell_copies_results_instead_of_running(tmp_path, demos):
    from gcr.experiments.runner import CellPlan, Experiment, Progress

    two = SPARSE + SPARSE.replace('"t1"', '"t2"')
    spec = ExperimentSpec.load(toy_spec(tmp_path / "toy.toml", demos, grids=two))
    exp = Experiment(spec, tmp_path / "exp")
    p1, p2 = exp.plan()
    assert p1.hash == p2.hash
    rdir = exp.result_dir(p1.cell)
    rdir.mkdir(parents=True)
    (rdir / "episodes.csv").write_text("episode,env_steps,return,success\n0,20,0,0\n")
    (rdir / "cell.json").write_text(
        json.dumps(
            {
                "name": p1.cell.name,
                "hash": p1.hash,
                "status": "finished",
                "env_steps_target": p1.cell.env_steps,
                "cell": p1.cell.describe(),
            }
        )
    )
    calls = []
    exp._attempts(p2, Progress(exp, [p2], 1, lambda t: None), lambda *a: calls.append(a))
    rec = json.loads((exp.result_dir(p2.cell) / "cell.json").read_text())
    assert not calls and rec["copied_from"] == p1.cell.name and rec["cell"]["grid"] == "t2"
    assert (exp.result_dir(p2.cell) / "episodes.csv").read_text() == (rdir / "episodes.csv").read_text()
    assert isinstance(p1, CellPlan)


def test_report_numbers_equal_a_hand_computation(tmp_path, fake_cell):
    from gcr.experiments.comparison import write_report

    res = tmp_path / "results"
    fake_cell(res, "gcr", 0, [0, 10, 30, 40])  # mean 20, cumulative 80
    fake_cell(res, "gcr", 1, [0, 20, 30, 30])  # mean 20, cumulative 80
    fake_cell(res, "sparse", 0, [0, 0, 0, 8])  # mean 2, cumulative 8
    fake_cell(res, "sparse", 1, [0, 0, 0, 0])  # mean 0
    md = write_report(res).read_text()
    # gcr 20 ± 0 is the best; sparse 1 ± 1 is not within the best's std (0): not bold
    assert "| pick_cube, 1 demo | **20.0 ± 0.0 (n=2)** | 1.0 ± 1.0 (n=2) |" in md
    assert "GCR above sparse, clearly" in md
    assert "| pick_cube, 1 demo | 1.0 ± 1.0 | 20.0 ± 0.0 | 0.0 ± 0.0 | 28.3 ± 7.3 |" in md  # next to the paper
    with open(res / "report" / "cells.csv") as f:
        rows = {(r["reward"], r["seed"]): r for r in csv.DictReader(f)}
    assert float(rows[("sparse", "0")]["normalised_cumulative_return"]) == pytest.approx(8 / 80)
    assert float(rows[("gcr", "1")]["final_return"]) == pytest.approx(30.0)  # the last 20% (one episode)
    assert rows[("gcr", "0")]["first_success_env_step"] == "200"


def test_a_grid_without_the_oracle_is_drawn_against_another_grids_ceiling(tmp_path, fake_cell):
    """fig5_pick_cube_crop_w2 varies only GCR's ω2; its plots must still show the ceiling (issue 24)."""
    from gcr.experiments.comparison import write_report

    res = tmp_path / "results"
    fake_cell(res, "oracle", 0, [0, 10, 30, 40], grid="main")
    fake_cell(res, "sparse", 0, [0, 0, 0, 0], grid="main")
    fake_cell(res, "gcr", 0, [0, 0, 5, 5], grid="w2")
    fake_cell(res, "oracle", 0, [0, 10], grid="short")  # another budget: not this grid's ceiling
    md = write_report(res).read_text()
    w2 = md.split("## w2")[1].split("## ")[0]
    assert "The plots draw the oracle ceiling of `main` (pick_cube, 1 demo, n=1)." in w2
    assert "oracle" not in w2.split("![bars]")[0]  # the table keeps to the grid's own cells
    with open(res / "report" / "curves.csv") as f:
        labels = {(r["grid"], r["label"]) for r in csv.DictReader(f)}
    assert ("w2", "oracle (from main)") in labels and ("w2", "gcr") in labels
    assert not any(g == "main" and lab.startswith("oracle (from") for g, lab in labels)


def test_report_ranks_gcr_against_the_other_rewards_only_with_two_seeds(tmp_path, fake_cell):
    from gcr.experiments.comparison import write_report

    res = tmp_path / "results"
    for seed, (g, v, a) in enumerate([(10, 0, 4), (12, 1, 12)]):
        fake_cell(res, "gcr", seed, [0, g])
        fake_cell(res, "vice", seed, [0, v])  # 0.25 ± 0.25 against GCR's 5.5 ± 0.5: clearly below
        fake_cell(res, "airl", seed, [0, a])  # 4 ± 2: overlaps
    fake_cell(res, "gail", 0, [0, 50])  # one seed: no claim, however high
    md = write_report(res).read_text()
    assert (
        "GCR against the other rewards with two seeds or more: clearly above vice; clearly below none; "
        "ranges overlap: airl (one seed so far, no claim: gail)." in md
    )


def test_report_names_the_machines_when_cells_ran_on_unlike_ones(tmp_path, fake_cell):
    from gcr.experiments.comparison import write_report

    amx = {"cpu": "Intel Xeon", "cores": 2, "gpu": None, "torch": "2.13.0+cpu", "bf16": True}
    epyc = {"cpu": "AMD EPYC", "cores": 2, "gpu": None, "torch": "2.13.0+cpu", "bf16": False}
    res = tmp_path / "results"
    fake_cell(res, "gcr", 0, [0, 10], machines=[amx])
    fake_cell(res, "sparse", 0, [0, 0], machines=[amx])
    fake_cell(res, "gcr", 1, [0, 10], grid="h", machines=[amx])
    fake_cell(res, "sparse", 1, [0, 0], grid="h", machines=[epyc, amx])  # resumed on another machine
    fake_cell(res, "vice", 1, [0, 0], grid="h")  # recorded before machines were
    md = write_report(res).read_text()
    g, h = md.split("## g")[1].split("## h")
    assert "more than one kind of machine" not in g  # one kind: nothing to say
    assert "- Intel Xeon (bf16): h/pick_cube-gcr-rlpd-d1-s1" in h
    assert "- AMD EPYC (fp32) + Intel Xeon (bf16): h/pick_cube-sparse-rlpd-d1-s1" in h
    assert "- not recorded: h/pick_cube-vice-rlpd-d1-s1" in h


def test_report_makes_no_claim_from_one_seed(tmp_path, fake_cell):
    from gcr.experiments.comparison import write_report

    res = tmp_path / "results"
    fake_cell(res, "gcr", 0, [0, 10])
    fake_cell(res, "sparse", 0, [0, 0])
    md = write_report(res).read_text()
    assert "no claim either way yet" in md and "clearly" not in md.split("## g")[1].split("Next to")[0]


def test_a_cell_failed_by_crashes_waits_for_retry_failed(tmp_path, demos):
    from gcr.experiments.runner import Experiment

    spec = ExperimentSpec.load(toy_spec(tmp_path / "toy.toml", demos, grids=SPARSE))
    exp = Experiment(spec, tmp_path / "exp")
    (p,) = exp.plan()
    exp._save_record(
        p.cell,
        {
            "name": p.cell.name,
            "hash": p.hash,
            "settings": p.settings,
            "status": "failed",
            "crashes": 3,
            "error": "gcr train exited 1: learner: ValueError: boom",
        },
    )
    (again,) = exp.plan()
    assert again.action == "failed" and "boom" in again.why and "--retry-failed" in again.why
    (retry,) = exp.plan(retry_failed=True)
    assert retry.action == "run" and retry.record["crashes"] == 0
    # the retried cell's record, while it runs, does not show the old error as its own
    rec = exp._start_record(retry)
    assert rec["status"] == "running" and "error" not in rec and exp.record(p.cell)["status"] == "running"


def test_a_cell_that_cannot_start_counts_as_a_crash_and_the_runner_goes_on(tmp_path, demos):
    from gcr.experiments.runner import MAX_CRASHES, Experiment, Progress

    spec = ExperimentSpec.load(toy_spec(tmp_path / "toy.toml", demos, grids=SPARSE))
    exp = Experiment(spec, tmp_path / "exp")
    (p,) = exp.plan()
    calls = []

    def broken(*args):
        calls.append(args)
        raise GcrError(f"{demos}: not an HDF5 file")

    lines = []
    exp._attempts(p, Progress(exp, [p], 1, lines.append), broken)
    rec = exp.record(p.cell)
    assert len(calls) == MAX_CRASHES and rec["status"] == "failed" and "not an HDF5 file" in rec["error"]
    assert any(line.startswith("FAILED t1/pick_cube-sparse-rlpd-d2-s0 after 3 crashes") for line in lines)


def test_a_cell_still_held_by_another_trainer_waits_and_then_stays_for_the_next_run(tmp_path, demos, monkeypatch):
    """A restarted runner met a cell whose last trainer was still checkpointing after SIGTERM: it counted three
    'crashes' in two seconds and marked the cell failed. Now it waits (bounded), then leaves the cell stopped."""
    import socket

    from gcr.experiments import runner as R

    monkeypatch.setattr(R, "HOLD_WAIT_S", 0.5)
    spec = ExperimentSpec.load(toy_spec(tmp_path / "toy.toml", demos, grids=SPARSE))
    exp = R.Experiment(spec, tmp_path / "exp")
    (p,) = exp.plan()
    run = Path(exp._args(p)[1])
    run.mkdir(parents=True)
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        state = {"status": "running", "pid": holder.pid, "host": socket.gethostname(), "alive_at": time.time()}
        (run / "run_state.json").write_text(json.dumps(state))
        (run / "metrics.csv").write_text("time_s,env_steps\n1.0,40\n")
        lines = []
        exp._attempts(p, R.Progress(exp, [p], 1, lines.append), R.execute_cell)
    finally:
        holder.kill()
        holder.wait()
    rec = exp.record(p.cell)
    assert rec["status"] == "stopped" and rec.get("crashes", 0) == 0, rec
    assert rec["env_steps_done"] == 40  # the holder's progress stays in the record
    assert any(f"being trained by process {holder.pid}" in line and "resumes on the next" in line for line in lines)
    assert not (run / "config.json").exists()  # nothing of the holder's was touched


def test_a_crash_report_shows_the_last_attempt_and_the_end_of_the_error(tmp_path):
    from gcr.experiments.runner import _ends, _tail

    log = tmp_path / "cell.log"
    log.write_text(
        "=== 01:00 gcr train\nold: RuntimeError: an earlier attempt\n=== 02:00 gcr train\nresuming\n"
        "gcr: error: RUN is being trained by process 7; stop it first\n"
    )
    assert _tail(log) == "=== 02:00 gcr train\nresuming\ngcr: error: RUN is being trained by process 7; stop it first"
    text = "gcr train exited 2 (run status running): \n" + "x" * 2000 + "\ngcr: error: the real cause"
    short = _ends(text, 400)
    assert short.startswith("gcr train exited 2") and short.endswith("gcr: error: the real cause") and len(short) < 420


@pytest.mark.slow
@pytest.mark.parametrize("how", ["ctrl-c", "sigterm"])
def test_ctrl_c_stops_the_running_cell_at_a_checkpoint_and_marks_it_stopped(tmp_path, demos, how):
    """Also SIGTERM to the runner alone (`kill PID`): it used to die at once, leaving the record at "running"."""
    spec, exp, proc, run = _start_runner(tmp_path, demos, 100_000)
    try:
        deadline = time.monotonic() + 120
        while not (run / "learner/LATEST").exists():
            assert time.monotonic() < deadline and proc.poll() is None, "the cell did not start"
            time.sleep(0.3)
        if how == "ctrl-c":
            os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal does: the whole foreground group
        else:
            proc.send_signal(signal.SIGTERM)  # the runner only; its child hears of it from the runner
        _, err = proc.communicate(timeout=150)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err[-2000:]
    assert json.loads((run / "run_state.json").read_text())["status"] == "stopped"
    rec = json.loads((exp / "results/t1/pick_cube-sparse-rlpd-d2-s0/cell.json").read_text())
    assert rec["status"] == "stopped" and rec["crashes"] == 0
    assert "stopped t1/pick_cube-sparse-rlpd-d2-s0" in err


@pytest.mark.parametrize(
    "key, value",
    [
        ("interventions.device", "keyboard"),
        ("env.robot", "tcp://127.0.0.1:5710"),
        ("reward_model.steps_per_env_step", 0.2),
    ],
)
def test_settings_added_later_enter_a_cells_hash_only_when_on(tmp_path, demos, key, value):
    spec = ExperimentSpec.load(toy_spec(tmp_path / "s.toml", demos, grids=GRID))
    cell = spec.cells()[0]
    s = settings(spec, cell, tmp_path)
    section, name = key.split(".")
    assert name not in s.get(section, {})  # off: cells recorded before the setting keep their hash
    cell.sets = cell.sets + (f"{key}={value}",)
    on = settings(spec, cell, tmp_path)
    assert on[section][name] == value and settings_hash(on) != settings_hash(s)


def test_settings_whose_default_changed_leave_the_hash_at_what_recorded_cells_ran(tmp_path, demos):
    """``reward_model.pace_from`` / ``bf16`` came later with new defaults: pinned at the old behaviour
    (as paper_cpu.toml pins them for its recorded grids) a cell hashes as before; the new default enters."""
    spec = ExperimentSpec.load(toy_spec(tmp_path / "s.toml", demos, grids=GRID))
    cell = spec.cells()[0]
    new = settings(spec, cell, tmp_path)
    assert new["reward_model"]["pace_from"] == "online" and new["reward_model"]["bf16"] is None
    cell.sets = cell.sets + ("reward_model.pace_from=start", "reward_model.bf16=false")
    old = settings(spec, cell, tmp_path)
    assert "pace_from" not in old["reward_model"] and "bf16" not in old["reward_model"]
    assert settings_hash(old) != settings_hash(new)


def test_a_cell_recorded_before_a_default_changed_is_a_conflict_that_names_the_pins(tmp_path, demos):
    """A spec of yours with cells recorded before ``pace_from`` / ``bf16`` / ``compile_inprocess`` changed
    their defaults: the plan refuses to mix results and says which ``set`` keeps what the cells ran."""
    from gcr.experiments.runner import Experiment

    spec = ExperimentSpec.load(toy_spec(tmp_path / "toy.toml", demos, grids=SPARSE))
    exp = Experiment(spec, tmp_path / "exp")
    (plan,) = exp.plan()
    cell = plan.cell
    old_sets = cell.sets + ("reward_model.pace_from=start", "reward_model.bf16=false")
    old = settings(spec, dataclasses.replace(cell, sets=old_sets), exp.data_dir)
    rdir = exp.result_dir(cell)
    rdir.mkdir(parents=True)
    record = {"name": cell.name, "hash": settings_hash(old), "settings": old, "status": "finished"}
    (rdir / "cell.json").write_text(json.dumps(record))
    (plan,) = exp.plan()
    assert plan.action == "conflict" and "reward_model.pace_from" in plan.why
    assert "reward_model.pace_from=start" in plan.why and "reward_model.bf16=false" in plan.why


def test_the_shipped_results_keep_their_settings_hash(tmp_path, monkeypatch, capsys):
    """The committed paper_cpu results are finished cells to the runner: a change to how a config is
    built or overridden that moved a hash would turn them into conflicts (and the plan prints names whole)."""
    from gcr.experiments.cli import cmd_plan
    from gcr.experiments.runner import Experiment

    root = Path(__file__).resolve().parents[2]
    results = root / "benchmarks" / "results" / "paper_cpu"
    recorded = {
        json.loads(p.read_text())["name"]: json.loads(p.read_text())["hash"] for p in results.glob("*/*/cell.json")
    }
    if not recorded:
        pytest.skip("no committed paper_cpu results")
    spec = ExperimentSpec.load(root / "experiments" / "paper_cpu.toml")
    plans = {p.cell.name: p for p in Experiment(spec, tmp_path, results).plan()}
    assert {name: plans[name].hash for name in recorded} == recorded
    assert not [p.cell.name for p in plans.values() if p.action == "conflict"]
    monkeypatch.setenv("COLUMNS", "60")
    cmd_plan(
        argparse.Namespace(
            spec=str(root / "experiments" / "paper_cpu.toml"),
            dir=str(tmp_path),
            results=str(results),
            grid=None,
            only=None,
            jobs=1,
        )
    )
    out = capsys.readouterr().out
    assert all(name in out for name, p in plans.items() if p.action != "skip") and "…" not in out


def test_the_eta_times_a_running_cell_by_its_own_rate_and_scales_the_estimates_by_it(tmp_path):
    from types import SimpleNamespace

    from gcr.experiments.runner import MEASURE_AFTER_S, Progress

    def plan(name):
        return SimpleNamespace(cell=SimpleNamespace(name=name, env_steps=1000), action="run")

    exp = SimpleNamespace(
        spec=SimpleNamespace(estimate_s=lambda cell: 100.0), run_dir=lambda cell: tmp_path / cell.name
    )
    running, waiting = plan("a"), plan("b")
    prog = Progress(exp, [running, waiting], 1, lambda t: None)
    prog.started(running)
    assert prog.eta_s() == 200.0  # nothing measured yet: the estimates (100 s each, the running one from its start)
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "metrics.csv").write_text("env_steps\n100\n")
    p, t, est = prog.running["a"]
    prog.running["a"] = (p, t - 2 * MEASURE_AFTER_S, est)  # 600 s for 100 env steps
    # its 900 env steps left at 1/6 step/s take 5,400 s against the 90 s estimated: the waiting cell's 100 s
    # estimate is scaled by the same 60
    assert prog.eta_s() == pytest.approx(5400 + 6000, rel=1e-3)


def test_two_runners_of_one_spec_collect_a_shared_dataset_once(tmp_path, demos, monkeypatch):
    """Two runners (one per seed) started together both collected pick_cube_20_crop into one partial file: the
    second failed on HDF5's lock and marked its cell failed. Now the second waits for the first, then reads its file."""
    import threading

    import gcr.data.collect as C
    from gcr.experiments import runner as R

    grid = GRID.replace('"gcr", "sparse"', '"gcr"').replace('video_data = ["demos"]', 'video_data = ["vids"]')
    extra = '[data.vids]\ntask = "pick_cube"\nexpert = 1\n'
    spec = ExperimentSpec.load(toy_spec(tmp_path / "toy.toml", demos, grids=grid, extra=extra))
    inside, release, calls = threading.Event(), threading.Event(), []

    def slow_collect(cfg, path, overwrite=False, progress=True):
        calls.append(path)
        inside.set()
        assert release.wait(60)
        Path(path).write_bytes(Path(demos).read_bytes())  # a readable dataset
        return {"interrupted": False}

    monkeypatch.setattr(C, "collect", slow_collect)
    said = {"a": [], "b": []}
    runners = {k: R.Experiment(spec, tmp_path / "exp") for k in said}
    plans = {k: runners[k].plan() for k in said}
    threads = {k: threading.Thread(target=runners[k].ensure_data, args=(plans[k], said[k].append)) for k in said}
    threads["a"].start()
    assert inside.wait(60)
    threads["b"].start()
    deadline = time.monotonic() + 60
    while not any("waiting for another runner" in line for line in said["b"]) and time.monotonic() < deadline:
        time.sleep(0.05)
    release.set()
    for t in threads.values():
        t.join(60)
    assert any("waiting for another runner that is collecting vids" in line for line in said["b"]), said
    assert len(calls) == 1 and not any("collecting vids:" in line for line in said["b"])
    assert all(p.action == "run" for k in said for p in plans[k]), {k: [p.why for p in plans[k]] for k in said}
    assert (tmp_path / "exp" / "data" / "vids.hdf5").read_bytes() == Path(demos).read_bytes()


def test_an_unreadable_dataset_is_collected_again_if_the_spec_makes_it_and_fails_its_cells_if_it_is_yours(
    tmp_path, demos, monkeypatch
):
    """Two runners' collections once truncated pick_cube_20_crop.hdf5 (HDF5 truncates a file it then cannot
    lock); the runner saw the file there and started cells that failed three times on it. Now the file is
    opened first: one the spec collects is moved aside and collected again, a file of yours fails its cells."""
    import gcr.data.collect as C
    from gcr.experiments import runner as R

    calls = []

    def fake_collect(cfg, path, overwrite=False, progress=True):
        calls.append(path)
        Path(path).write_bytes(Path(demos).read_bytes())  # a readable dataset
        return {"interrupted": False}

    monkeypatch.setattr(C, "collect", fake_collect)
    grid = GRID.replace('"gcr", "sparse"', '"gcr"').replace('video_data = ["demos"]', 'video_data = ["vids"]')
    spec = ExperimentSpec.load(
        toy_spec(tmp_path / "toy.toml", demos, grids=grid, extra='[data.vids]\ntask = "pick_cube"\nexpert = 1\n')
    )
    exp = R.Experiment(spec, tmp_path / "exp")
    broken = tmp_path / "exp" / "data" / "vids.hdf5"
    broken.parent.mkdir(parents=True)
    broken.write_bytes(b"\x89HDF\r\n\x1a\n" + bytes(64))  # an HDF5 signature and nothing behind it
    plans, said = exp.plan(), []
    exp.ensure_data(plans, said.append)
    assert len(calls) == 1 and all(p.action == "run" for p in plans), [p.why for p in plans]
    assert any("vids.hdf5 cannot be read" in line and "collecting it again" in line for line in said), said
    assert (broken.parent / "vids.unreadable.hdf5").exists() and R._unreadable(broken) is None
    exp.ensure_data(exp.plan(), said.append)
    assert len(calls) == 1  # a good file is used as it is

    yours = tmp_path / "yours.hdf5"
    yours.write_bytes(b"not a dataset")
    spec = ExperimentSpec.load(toy_spec(tmp_path / "toy2.toml", yours, grids=SPARSE))
    exp = R.Experiment(spec, tmp_path / "exp2")
    plans = exp.plan()
    exp.ensure_data(plans, said.append)
    assert [p.action for p in plans] == ["failed"] and f"data file {yours} (demos) cannot be read" in plans[0].why
    assert yours.read_bytes() == b"not a dataset" and len(calls) == 1  # yours is never touched
