"""The in-process placement: same seed → same CSVs, kill -9 + resume → the uninterrupted result, budgets hold."""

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

from gcr.errors import GcrError
from gcr.runtime.inprocess import WALL_COLUMNS, WALL_EPISODE_COLUMNS, InProcessRun, resolve_placement
from gcr.runtime.run import create_run

BUDGET = 120  # 6 episodes of 20 steps: checkpoints at 40 and 80 (each at an episode end)


def _cfg(tiny_config, demos, **changes):
    rt = {"checkpoint_every_env_steps": 40, "log_every_env_steps": 40, **changes.pop("runtime", {})}
    budget = changes.pop("budget", {"env_steps": BUDGET})
    return tiny_config(demos, budget=budget, runtime=rt, **changes)


def _rows(run, name):
    with open(run / name, newline="") as f:
        return list(csv.DictReader(f))


def _same(a, b):
    """episodes.csv and metrics.csv agree in every column but the wall-clock ones."""
    for name, wall in (("episodes.csv", WALL_EPISODE_COLUMNS), ("metrics.csv", WALL_COLUMNS)):
        ra, rb = _rows(a, name), _rows(b, name)
        assert len(ra) == len(rb), f"{name}: {len(ra)} rows against {len(rb)}"
        for i, (x, y) in enumerate(zip(ra, rb)):
            diff = {k: (x[k], y[k]) for k in x if k not in wall and x[k] != y[k]}
            assert not diff, f"{name} row {i} differs: {diff}"


@pytest.fixture(scope="module")
def reference(tmp_path_factory, synthetic_demos, tiny_config):
    run = create_run(tmp_path_factory.mktemp("ref") / "run", _cfg(tiny_config, synthetic_demos))
    why = InProcessRun(run, progress=False).run()
    assert "budget" in why
    return run


def test_a_run_reaches_its_budget_with_all_roles_at_work(reference):
    ep = _rows(reference, "episodes.csv")
    m = _rows(reference, "metrics.csv")
    assert len(ep) == BUDGET // 20 and int(ep[-1]["env_steps"]) == BUDGET
    last = m[-1]
    assert int(last["env_steps"]) == BUDGET and int(last["updates"]) > 0
    assert int(last["reward_step"]) > 4 and int(last["negatives"]) > 0  # pre-training + paced online steps
    assert float(last["phi_labelled_frac"]) > 0.5 and int(float(last["phi_lag_max"])) <= 3
    state = json.loads((reference / "run_state.json").read_text())
    assert state["status"] == "finished" and state["placement"] == "inprocess"
    assert (reference / "report" / "summary.md").exists()


def test_each_role_logs_its_own_prefixed_scalars_and_they_equal_metrics_csv(reference):
    from gcr.runtime.metrics import COLUMN_TAGS

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from test_loggers import read_events  # tests/test_loggers.py: a checksum-checking events reader

    events = {(step, tag): v for step, tag, v in read_events(reference / "events")}
    roles = {tag.split("/")[0] for _, tag in events}
    assert {"actor", "learner", "reward_learner", "reward_predictor", "run"} <= roles
    # every role's own keys, also those metrics.csv has no column for
    assert any(tag == "learner/phi_labelled_frac" for _, tag in events)
    assert any(tag.startswith("reward_learner/loss_") for _, tag in events)
    for row in _rows(reference, "metrics.csv"):
        step = int(row["env_steps"])
        for col, v in row.items():
            if v != "" and col != "time_s":
                assert events[(step, COLUMN_TAGS[col])] == pytest.approx(float(v), rel=1e-6, abs=1e-6), col


def test_the_same_settings_and_seed_give_the_same_csvs(reference, tmp_path, synthetic_demos, tiny_config):
    again = create_run(tmp_path / "again", _cfg(tiny_config, synthetic_demos))
    InProcessRun(again, progress=False).run()
    _same(reference, again)


def test_rows_written_while_the_reward_model_pretrains_read_nothing_of_it(tmp_path, synthetic_demos, tiny_config):
    """Pre-training runs in the reward thread at the machine's pace until the warm-up ends: a row written
    meanwhile would show whatever step it had reached (it did, with a compiled learner slowing it down)."""
    cfg = _cfg(tiny_config, synthetic_demos, budget={"env_steps": 40}, runtime={"log_every_env_steps": 10})
    run = create_run(tmp_path / "run", cfg)
    InProcessRun(run, progress=False).run()
    rows = _rows(run, "metrics.csv")
    warmup = max(cfg.sac_config().random_steps, cfg.learner.start_after)
    early = [r for r in rows if int(r["env_steps"]) <= warmup]
    late = [r for r in rows if int(r["env_steps"]) > warmup]
    assert early and late
    assert all(r["reward_step"] == "" and r["reward_loss"] == "" for r in early)
    assert all(int(r["reward_step"]) >= cfg.reward_model.pretrain_steps for r in late)


def _compile_like_dynamo(monkeypatch, hold_s: float = 0.3):
    """torch.compile stood in by the eager function whose first call holds torch.compile's process-wide
    ``is_compiling`` flag for ``hold_s``, as a real compile does (for a minute, cold)."""
    import torch

    def compile(fn, **kw):
        first = [True]

        def compiled(*args):
            if first[0]:
                first[0] = False
                with torch.compiler._compile_session_context():
                    time.sleep(hold_s)
            return fn(*args)

        return compiled

    monkeypatch.setenv("GCR_COMPILE", "1")
    monkeypatch.setattr(torch, "compile", compile)


def test_the_first_compiled_update_runs_alone_and_the_run_equals_the_eager_one(
    reference, tmp_path, synthetic_demos, tiny_config, monkeypatch
):
    """While torch.compile works, ``torch.compiler.is_compiling()`` is true in every thread, and torch.optim then
    computes otherwise (a compile beside the reward model's pre-training changed its weights). So the compile
    ahead runs in a child process (stood in here), and the first compiled update runs with the reward learner
    and the actor idle: neither ever sees the flag, and the CSVs equal the eager reference's."""
    import torch

    from gcr.runtime import inprocess
    from gcr.runtime.loops import ActorLoop, RewardLoop

    _compile_like_dynamo(monkeypatch)
    events, seen = [], []

    class Child:
        def __init__(self, cfg):
            events.append("child started")

        def join(self):
            events.append("child joined")

        def close(self):
            events.append("child closed")

    monkeypatch.setattr(inprocess, "CompileCache", Child, raising=False)
    for cls, name in ((RewardLoop, "train_step"), (ActorLoop, "step")):
        original = getattr(cls, name)

        def watched(self, *a, _original=original, **kw):
            seen.append(torch.compiler.is_compiling())
            return _original(self, *a, **kw)

        monkeypatch.setattr(cls, name, watched)
    run = create_run(tmp_path / "compiled", _cfg(tiny_config, synthetic_demos, runtime={"compile_inprocess": True}))
    InProcessRun(run, progress=False).run()
    assert events[:3] == ["child started", "child joined", "child closed"]
    assert len(seen) > BUDGET and not any(seen)  # every actor step and reward step ran outside the compile
    _same(reference, run)


def test_a_compile_after_the_first_update_is_said_to_break_repeatability(
    tmp_path, synthetic_demos, tiny_config, monkeypatch, caplog
):
    """Only the first compiled update runs alone; a later one that compiles again (it has not been seen: the
    passes compile once, benchmarks/results/compiled_determinism.md) would run beside the other roles, so
    the run says so."""
    import torch
    from torch._dynamo.utils import counters

    from gcr.runtime import inprocess

    _compile_like_dynamo(monkeypatch, hold_s=0.0)
    calls = [0]
    original = inprocess.LearnerLoop.update

    def update(self, *a, **kw):
        calls[0] += 1
        if calls[0] == 30:  # what a recompile leaves behind: one more graph
            counters["stats"]["unique_graphs"] += 1
        return original(self, *a, **kw)

    monkeypatch.setattr(inprocess.LearnerLoop, "update", update)
    monkeypatch.setattr(inprocess, "CompileCache", lambda cfg: None)
    run = create_run(tmp_path / "run", _cfg(tiny_config, synthetic_demos, runtime={"compile_inprocess": True}))
    with caplog.at_level("WARNING", logger="gcr.runtime.inprocess"):
        InProcessRun(run, progress=False).run()
    said = [r.getMessage() for r in caplog.records if "compiled the learner's passes again" in r.getMessage()]
    assert calls[0] > 30 and len(said) == 1 and torch.compiler.is_compiling() is False


def test_compiling_in_the_background_starts_a_child_only_where_the_learner_compiles(
    synthetic_demos, tiny_config, monkeypatch, tmp_path
):
    """``gcr quickstart`` hides the agent's compile behind its reward pre-training: a child process that updates
    a throwaway agent once (filling torch.compile's disk cache), only where the in-process learner compiles."""
    from gcr.runtime import inprocess
    from gcr.runtime.inprocess import compile_in_background

    cfg = _cfg(tiny_config, synthetic_demos)
    assert compile_in_background(cfg) is None  # GCR_COMPILE=0 (the suite's setting): eager, nothing to do
    monkeypatch.setenv("GCR_COMPILE", "1")
    assert compile_in_background(cfg.update(runtime={"compile_inprocess": False})) is None
    warm = compile_in_background(cfg.update(runtime={"compile_inprocess": True}))
    assert isinstance(warm, inprocess.CompileCache) and warm.proc.args[1:3] == ["-m", "gcr.runtime.inprocess"]
    folder = warm.dir
    assert (folder / "config.json").exists()
    warm.close()  # a child still compiling is stopped, and its folder goes
    assert warm.proc.returncode is not None and not folder.exists()


def test_the_compile_childs_entry_point_updates_a_throwaway_agent_once(
    synthetic_demos, tiny_config, monkeypatch, tmp_path
):
    from gcr.agents import SACAgent
    from gcr.runtime import inprocess

    cfg = _cfg(tiny_config, synthetic_demos)
    cfg.save(tmp_path / "config.json")
    updated = []
    monkeypatch.setattr(SACAgent, "update", lambda agent, batch: updated.append(len(batch["action"])))
    inprocess._compile_child(str(tmp_path))
    assert updated == [cfg.sac_config().batch_size * cfg.sac_config().utd]


def test_another_seed_gives_another_run(reference, tmp_path, synthetic_demos, tiny_config):
    other = create_run(tmp_path / "other", _cfg(tiny_config, synthetic_demos, seed=1, budget={"env_steps": 40}))
    InProcessRun(other, progress=False).run()
    a, b = _rows(reference, "metrics.csv")[0], _rows(other, "metrics.csv")[0]  # the rows at 40 env steps
    assert a["env_steps"] == b["env_steps"] and a["critic_loss"] != b["critic_loss"]


@pytest.mark.slow
def _kill_then_resume(run, past_checkpoint: bool = False) -> tuple[int, str]:
    """Start ``run``, kill -9 it once it has checkpointed at 40 env steps or more (and, with ``past_checkpoint``,
    written a metrics row after that checkpoint), then resume it to the end; returns the env steps of the
    checkpoint it resumed from and the resume's stderr."""
    cmd = [sys.executable, "-m", "gcr.cli", "train", "--resume", str(run), "--quiet"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    latest = run / "learner" / "LATEST"

    def ckpt_steps():
        try:
            return json.loads((run / "learner" / latest.read_text().strip() / "state.json").read_text())["env_steps"]
        except (OSError, ValueError, KeyError):
            return 0

    def ready():
        at = ckpt_steps()
        if at < 40:
            return False
        rows = _rows(run, "metrics.csv") if (run / "metrics.csv").exists() else []
        return not past_checkpoint or any(int(r["env_steps"]) > at for r in rows)

    deadline = time.monotonic() + 300
    while not ready() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert proc.poll() is None, "the run ended before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    resumed_at = ckpt_steps()
    assert json.loads((run / "run_state.json").read_text())["status"] == "running"  # it did not stop cleanly
    out = subprocess.run([*cmd[:-1]], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    state = json.loads((run / "run_state.json").read_text())
    assert state["status"] == "finished" and state["unclean_stops"] == 1
    return resumed_at, out.stderr


def _tensorboard_shows_metrics_csv_once(run, resumed_at: int) -> None:
    """TensorBoard's view of ``run/events`` (purges applied) has each (step, tag) once and agrees with metrics.csv.
    The row at the checkpoint's step is the killed start's, which the kill may have cut short in TensorBoard."""
    from gcr.runtime.metrics import COLUMN_TAGS

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from test_loggers import read_events

    shown = read_events(run / "events", purged=True)
    assert len(shown) == len({(step, tag) for step, tag, _ in shown}), "a step shows twice in TensorBoard"
    events = {(step, tag): v for step, tag, v in shown}
    rows = _rows(run, "metrics.csv")
    assert {step for step, _ in events} == {int(r["env_steps"]) for r in rows}
    for row in (r for r in rows if int(r["env_steps"]) != resumed_at):
        for col, v in row.items():
            if v != "" and col != "time_s":
                assert events[(int(row["env_steps"]), COLUMN_TAGS[col])] == pytest.approx(float(v), rel=1e-6, abs=1e-6)


def test_kill_9_then_resume_gives_the_uninterrupted_result(reference, tmp_path, synthetic_demos, tiny_config):
    run = create_run(tmp_path / "killed", _cfg(tiny_config, synthetic_demos))
    resumed_at, stderr = _kill_then_resume(run)
    assert "resuming from ckpt-" in stderr
    _same(reference, run)
    _tensorboard_shows_metrics_csv_once(run, resumed_at)


def test_rows_redone_after_a_resume_show_once_in_tensorboard(tmp_path, synthetic_demos, tiny_config):
    """Rows every 20 env steps, checkpoints every 40: the killed start logged a row its checkpoint does not
    cover; the resumed start logs that step again, and TensorBoard hides the first one (purge_step)."""
    cfg = _cfg(
        tiny_config, synthetic_demos, reward="sparse", budget={"env_steps": 100}, runtime={"log_every_env_steps": 20}
    )
    run = create_run(tmp_path / "run", cfg)
    resumed_at, _ = _kill_then_resume(run, past_checkpoint=True)
    _tensorboard_shows_metrics_csv_once(run, resumed_at)


def test_the_budget_holds_and_at_most_the_episode_in_flight_runs_past_it(tmp_path, synthetic_demos, tiny_config):
    cfg = _cfg(tiny_config, synthetic_demos, reward="sparse", budget={"env_steps": 50})
    run = create_run(tmp_path / "run", cfg)
    InProcessRun(run, progress=False).run()
    ep = _rows(run, "episodes.csv")
    assert int(ep[-1]["env_steps"]) == 60  # 50 is mid-episode 3: it is finished, no step more
    assert len(ep) == 3


def test_a_raised_budget_continues_the_run(tmp_path, synthetic_demos, tiny_config):
    from gcr.config import TrainConfig

    run = create_run(tmp_path / "run", _cfg(tiny_config, synthetic_demos, reward="sparse", budget={"env_steps": 40}))
    InProcessRun(run, progress=False).run()
    cfg = TrainConfig.load(run)
    cfg.update(budget={"env_steps": 80})
    cfg.save(run / "config.json")
    InProcessRun(run, progress=False).run()
    ep = _rows(run, "episodes.csv")
    assert [int(r["episode"]) for r in ep] == [0, 1, 2, 3]  # episode numbers run on across starts
    assert int(ep[-1]["env_steps"]) == 80


def test_sigterm_finishes_the_episode_then_checkpoints(tmp_path, synthetic_demos, tiny_config):
    cfg = _cfg(tiny_config, synthetic_demos, reward="sparse", budget={"env_steps": 100_000})
    run = create_run(tmp_path / "run", cfg)
    proc = subprocess.Popen(
        [sys.executable, "-m", "gcr.cli", "train", "--resume", str(run), "--quiet"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 300
    while not (run / "episodes.csv").exists() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.1)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err[-2000:]
    state = json.loads((run / "run_state.json").read_text())
    assert state["status"] == "stopped" and "SIGTERM" in state["stop_reason"]
    ep = _rows(run, "episodes.csv")
    saved = json.loads((run / "learner" / (run / "learner" / "LATEST").read_text().strip() / "state.json").read_text())
    assert saved["env_steps"] == int(ep[-1]["env_steps"]) and saved["env_steps"] % 20 == 0  # at an episode end


# --- placement --------------------------------------------------------------------------------------


def test_auto_placement_is_in_process_unless_something_needs_processes(synthetic_demos, tiny_config):
    cfg = tiny_config(synthetic_demos)
    assert resolve_placement(cfg) == "inprocess"
    robot = tiny_config(synthetic_demos, env={"robot": "tcp://127.0.0.1:5710"})
    assert resolve_placement(robot) == "processes"
    vlm = tiny_config(synthetic_demos, goal={"classifier": "vlm"})
    assert resolve_placement(vlm) == "processes"
    forced = tiny_config(synthetic_demos, goal={"classifier": "vlm"}, runtime={"placement": "inprocess"})
    with pytest.raises(GcrError, match="--placement processes"):
        resolve_placement(forced)
    with pytest.raises(GcrError, match="not one of"):
        resolve_placement(tiny_config(synthetic_demos, runtime={"placement": "gpu"}))


def test_a_forced_in_process_run_with_a_robot_is_refused_before_its_folder_exists(
    tmp_path, synthetic_demos, tiny_config
):
    cfg = tiny_config(synthetic_demos, env={"robot": "tcp://127.0.0.1:5710"}, runtime={"placement": "inprocess"})
    with pytest.raises(GcrError, match="cannot run in one process.*env.robot"):
        create_run(tmp_path / "run", cfg)
    assert not (tmp_path / "run" / "config.json").exists()


# --- the loops alone ----------------------------------------------------------------------------------


class _CountingEnv:
    """A 5-step env whose observation is the reset seed and the step: what the actor does is visible."""

    episode_length = 5

    def reset(self, seed=None):
        self.seed, self.t = seed, 0
        return self._obs(), {"success": False, "t": 0}

    def _obs(self):
        return {
            "proprio": np.array([self.seed, self.t], np.float32),
            "privileged": np.zeros(1, np.float32),
            "images": {"front": np.full((2, 2, 3), self.t, np.uint8)},
        }

    def step(self, action):
        self.t += 1
        return self._obs(), 0.0, False, self.t == 5, {"success": self.t >= 4, "t": self.t}


def test_the_actor_loop_restored_between_episodes_steps_what_it_would_have():
    from gcr.runtime.loops import ActorLoop

    def make():
        return ActorLoop(_CountingEnv(), action_dim=2, seed_base=100, random_steps=7, reward_camera="front", seed=3)

    def policy(obs, deterministic):
        return np.array([obs["proprio"][1], 1.0], np.float32)

    a = make()
    for _ in range(5):
        a.step(policy)
    b = make()
    b.load_state_dict(json.loads(json.dumps(a.state_dict())))
    rest_a = [a.step(policy) for _ in range(10)]
    rest_b = [b.step(policy) for _ in range(10)]
    for (ta, fa), (tb, fb) in zip(rest_a, rest_b):
        np.testing.assert_array_equal(ta["action"], tb["action"])
        assert ta["obs"]["proprio"][0] == tb["obs"]["proprio"][0]
        assert (fa is None) == (fb is None)
    first = rest_a[0][0]
    assert first["obs"]["proprio"][0] == 101 and first["episode"] == 1  # episode k resets with seed_base + k
    assert [t["random"] for t, _ in rest_a[:3]] == [True, True, False]  # the run's first 7 steps are random
    done = rest_a[4][1]
    assert done.success and done.ret == 2.0 and done.length == 5 and done.frames.shape == (6, 2, 2, 3)
    a.step(policy)
    with pytest.raises(RuntimeError, match="between episodes"):
        a.state_dict()


def test_the_actor_loop_as_the_process_actor_runs_it_labels_nothing_and_executes_an_operators_action():
    """The process actor's use of the loop: the goal classifier answers later (``goal=None``), an operator's
    action is executed as given and never counted random, and the warm-up follows the actor's own rule."""
    from gcr.runtime.loops import ActorLoop

    weights = {"arrived": False}
    loop = ActorLoop(
        _CountingEnv(),
        action_dim=2,
        seed_base=0,
        random_steps=100,
        reward_camera="front",
        goal=None,
        warming_up=lambda: not weights["arrived"],  # random until the first weights, whatever random_steps says
    )

    def policy(obs, deterministic):
        return np.array([0.5, -0.5], np.float32)

    t, _ = loop.step(policy)
    assert t["random"] and t["reward"] is None and t["success"] is None and loop.last_info["t"] == 1
    operator = np.array([0.25, 0.75], np.float32)
    t, _ = loop.step(policy, operator)
    np.testing.assert_array_equal(t["action"], operator)
    assert not t["random"]
    weights["arrived"] = True
    steps = [loop.step(policy) for _ in range(3)]
    assert not any(s["random"] for s, _ in steps)
    np.testing.assert_array_equal(steps[0][0]["action"], [0.5, -0.5])
    done = steps[-1][1]
    assert done is not None and done.success is None and done.ret is None  # the caller labels the episode
    assert done.length == 5 and done.random_steps == 1 and done.frames.shape == (6, 2, 2, 3)


def test_keep_failed_keeps_the_newest_failed_episodes_by_name(tmp_path):
    """Both placements keep the last few failed episodes' frames for the report's reward-hack check."""
    from gcr.runtime.loops.actor import keep_failed

    for ep in range(5):
        frames = np.full((3, 2, 2, 3), ep, np.uint8)
        keep_failed(tmp_path / "failed", f"{ep:09d}.npz", frames, ep, 10 * ep, keep=2)
    kept = sorted(p.name for p in (tmp_path / "failed").glob("*.npz"))
    assert kept == ["000000003.npz", "000000004.npz"]
    with np.load(tmp_path / "failed" / kept[-1]) as z:
        assert int(z["episode"]) == 4 and int(z["env_steps"]) == 40 and (z["frames"] == 4).all()


def test_the_reward_loop_is_paced_by_env_steps(synthetic_demos, tiny_config, tmp_path):
    from gcr.runtime.loops import RewardLoop

    cfg = tiny_config(synthetic_demos, reward_model={"steps_per_env_step": 0.25, "publish_every": 2})
    rw = RewardLoop.create(cfg, tmp_path / "staging")
    rw.pretrain(should_stop=lambda: rw.model.step >= 2)  # a process role asked to stop ends it early
    assert rw.model.step == 2 < cfg.reward_model.pretrain_steps
    rw.pretrain()
    assert rw.model.step == cfg.reward_model.pretrain_steps
    rw.go_online()
    assert rw.predictor.version == rw.model.step
    assert rw.steps_due(0) == 0 and rw.steps_due(20) == 5 and rw.steps_due(22) == 5
    for _ in range(rw.steps_due(20)):
        rw.train_step()
    assert rw.steps_due(20) == 0 and rw.predictor.version == rw.model.step - 1  # published every 2 steps
    frames = np.zeros((20, 32, 32, 3), np.uint8)
    rw.add_episode(frames, success=False, episode=0)
    assert rw.negatives_in == 1  # the last 5% of 20 frames
    rw.save(tmp_path / "ckpt")
    again = RewardLoop.load(cfg, tmp_path / "ckpt")
    assert again.model.step == rw.model.step and again.predictor.version == rw.predictor.version
    np.testing.assert_allclose(again.predictor.label(frames[:4]), rw.predictor.label(frames[:4]), rtol=1e-6)


def test_the_reward_pace_counts_from_rls_start_unless_told_to_count_from_env_step_0(
    synthetic_demos, tiny_config, tmp_path
):
    """With ``pace_from`` "online" the warm-up's env steps are not owed at once when RL starts (they held
    the first update back); "start" keeps what the committed cells ran. A resume keeps the origin."""
    from gcr.runtime.loops import RewardLoop

    due = {}
    for pace in ("online", "start"):
        cfg = tiny_config(synthetic_demos, reward_model={"steps_per_env_step": 0.25, "pace_from": pace})
        rw = RewardLoop.create(cfg, tmp_path / pace)
        rw.pretrain()
        rw.go_online()
        due[pace] = [rw.steps_due(40), rw.steps_due(48)]
        rw.save(tmp_path / f"{pace}-ckpt")
        assert RewardLoop.load(cfg, tmp_path / f"{pace}-ckpt").steps_due(48) == due[pace][1]
    assert due == {"online": [0, 2], "start": [10, 12]}


def test_the_reward_loops_model_and_buffers_load_from_the_two_paces_the_process_role_saves_them_at(
    synthetic_demos, tiny_config, tmp_path
):
    """The process reward learner saves the model at every publish and the buffers on their own period:
    a load takes each part from where it was saved, and a buffer snapshot taken later keeps its frames."""
    from gcr.runtime.loops import RewardLoop

    cfg = tiny_config(synthetic_demos, reward="vip-online", reward_model={"publish_every": 2})
    rw = RewardLoop.create(cfg, tmp_path / "staging")
    rw.pretrain()
    rw.go_online()
    rw.train_step(), rw.train_step()
    rw.save_model(tmp_path / "model")
    frames = np.random.default_rng(0).integers(0, 255, (20, 32, 32, 3), dtype=np.uint8)
    rw.add_negatives(frames[-2:])
    rw.add_video(frames, "online:7")
    rw.train_step()  # past the saved model: a load must not take this step
    rw.save_data(tmp_path / "data")
    again = RewardLoop.load(cfg, tmp_path / "model", data=tmp_path / "data")
    assert again.model.step == rw.model.step - 1 and again.online_from == rw.online_from
    assert again.negatives_in == rw.negatives_in == 2 and len(again.negatives) == len(rw.negatives)
    assert [v.name for v in again.online_videos] == ["online:7"]
    np.testing.assert_array_equal(again.online_videos[0].frames, frames)
    assert len(again.trainer.sampler.videos) == len(rw.trainer.sampler.videos)  # the new video is sampled too


def test_a_resume_that_would_change_the_placement_is_refused(tmp_path, synthetic_demos, tiny_config, capsys):
    from gcr.cli import main

    cfg = _cfg(tiny_config, synthetic_demos, reward="sparse", budget={"env_steps": 20})
    run = create_run(tmp_path / "run", cfg)
    InProcessRun(run, progress=False).run()
    assert main(["train", "--resume", str(run), "--set", "runtime.placement=processes"]) == 2
    assert "keeps its placement" in capsys.readouterr().err
    assert json.loads((run / "config.json").read_text())["runtime"]["placement"] == "auto"  # unchanged


def test_an_error_in_the_learner_thread_stops_the_run_and_says_failed(
    tmp_path, synthetic_demos, tiny_config, monkeypatch
):
    from gcr.runtime.loops import LearnerLoop

    def broken(self):
        raise GcrError("the learner broke (test)")

    monkeypatch.setattr(LearnerLoop, "update", broken)
    run = create_run(tmp_path / "run", _cfg(tiny_config, synthetic_demos, reward="sparse", budget={"env_steps": 60}))
    with pytest.raises(GcrError, match="the learner broke"):
        InProcessRun(run, progress=False).run()
    state = json.loads((run / "run_state.json").read_text())
    assert state["status"] == "failed" and "the learner broke" in state["stop_reason"] and state["pid"] is None
    assert len(_rows(run, "episodes.csv")) >= 1  # what ran before the error is kept


def test_the_compile_child_dies_with_a_run_killed_with_sigkill(synthetic_demos, tiny_config, tmp_path):
    from gcr.runtime.state import pid_alive

    _cfg(tiny_config, synthetic_demos).save(tmp_path / "config.json")
    parent = (
        "import sys, time\n"
        "from gcr.config import TrainConfig\n"
        "from gcr.runtime.inprocess import CompileCache\n"
        "CompileCache.CHILD = ('-c', 'import time; time.sleep(600)')\n"  # a compile that would outlive the test
        f"c = CompileCache(TrainConfig.load({str(tmp_path)!r}))\n"
        "print(c.proc.pid, c.dir, flush=True)\n"
        "time.sleep(600)\n"
    )
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = {**os.environ, "TMPDIR": str(tmp)}
    proc = subprocess.Popen([sys.executable, "-c", parent], stdout=subprocess.PIPE, text=True, env=env)
    pid, folder = proc.stdout.readline().split()
    child, folder = int(pid), Path(folder)
    assert pid_alive(child) and folder.parent == tmp and (folder / "config.json").exists()
    proc.kill()
    proc.wait()
    deadline = time.monotonic() + 60
    while pid_alive(child) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not pid_alive(child)
    # the dead run could not remove its folder; the next compile-ahead does, and leaves a living run's alone
    from gcr.runtime.inprocess import CompileCache

    living = tmp / f"gcr-compile-{os.getpid()}-abc"
    living.mkdir()
    CompileCache.sweep(tmp)
    assert not folder.exists() and living.exists()
