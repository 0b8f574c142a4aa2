"""All five roles as processes on loopback: data flows, and killed roles rejoin with nothing lost."""

import csv
import json
import time

import pytest

from gcr.runtime.run import TrainingRun, create_run

PACE = 0.2  # reward steps per env step: 4 an episode, one publish


@pytest.fixture(scope="module")
def live_run(tmp_path_factory, synthetic_demos, tiny_config, rt):
    # The reward learner paced by env steps (PACE per env step), not by the wall clock.
    cfg = tiny_config(synthetic_demos, reward_model={"steps_per_env_step": PACE})
    run_dir = create_run(tmp_path_factory.mktemp("runs") / "run", cfg)
    run = TrainingRun(run_dir, progress=False)
    run.start()
    driver = rt.Driver(run)
    yield run
    driver.stop()
    if run.supervisor is not None and run.stop_reason is None:
        run.stop("test teardown")


@pytest.mark.slow
def test_all_five_roles_exchange_transitions_weights_negatives_and_checkpoints(live_run, rt):
    run = live_run
    rt.wait(
        lambda: (
            rt.st(run, "learner", "env_steps") >= 80
            and rt.st(run, "reward_learner", "negatives_in") > 0
            and rt.st(run, "reward_predictor", "checkpoints_loaded") >= 2
            and rt.st(run, "learner", "updates") > 0
        ),
        150,
        "80 stored transitions, negatives, two reward checkpoints and learner updates",
        run,
    )
    st = run.statuses()
    assert set(st) == {"actor", "learner", "reward_learner", "reward_predictor", "goal_classifier"}
    actor, learner, rl, rp = st["actor"], st["learner"], st["reward_learner"], st["reward_predictor"]
    assert actor["transitions"] >= 70 and actor["dropped"] == 0  # transitions flowed ...
    assert actor["policy_version"] > 1 and actor["weights_age_s"] >= 0  # ... and weights came back
    assert actor["negatives_sent"] >= 1 and rl["negatives_in"] > 0  # failed episodes' final frames
    assert rl["publishes"] >= 2 and rp["version"] > 0 and rp["version"] >= rl["version"] - 8  # checkpoints
    assert learner["phi_version"] > 0 and learner["phi_labelled_frac"] > 0.5  # Φ from the predictor
    assert learner["phi_lag_max"] <= run.cfg.learner.phi_max_lag  # bounded staleness
    assert st["goal_classifier"]["queries"] >= actor["transitions"] - 30  # rewards from the classifier (beats lag)
    assert learner["rx_lost_by_sender"] == 0 and learner["rx_rejected"] == 0
    rows = list(csv.DictReader(open(run.run_dir / "metrics.csv")))
    assert rows and any(r["phi_mean"] for r in rows) and any(r["reward_loss"] for r in rows)


@pytest.mark.slow
def test_killed_reward_learner_and_learner_rejoin_and_no_transition_is_lost(live_run, rt):
    run = live_run
    rt.wait(
        lambda: rt.st(run, "learner", "checkpoints") >= 1 and rt.st(run, "learner", "env_steps") >= 60,
        120,
        "a first learner checkpoint",
        run,
    )
    # 1. The reward learner dies (SIGKILL) mid-run; the others go on; restarted, it resumes.
    step_before = rt.st(run, "reward_learner", "step")
    negs_before = rt.st(run, "actor", "negatives_sent")
    run.supervisor.kill("reward_learner")
    rt.wait(
        lambda: any(e.name == "reward_learner" and e.returncode == -9 for e in run.exits),
        10,
        "the reward learner's death to be reported",
        run,
    )
    run.rejoin("reward_learner")
    rt.wait(
        lambda: (
            rt.st(run, "reward_learner", "incarnation") == 1
            and rt.st(run, "reward_learner", "step") > step_before
            and rt.st(run, "actor", "negatives_sent") > negs_before
        ),
        90,
        "the reward learner to train again",
        run,
    )

    # 2. The learner dies (SIGKILL) while the actor keeps logging; restarted, it pulls from its checkpoint on.
    stored_before = rt.st(run, "learner", "env_steps")
    run.supervisor.kill("learner")
    rt.wait(
        lambda: any(e.name == "learner" and e.returncode == -9 for e in run.exits),
        10,
        "the learner's death to be reported",
        run,
    )
    time.sleep(1.0)  # the actor logs transitions while nobody pulls them
    run.rejoin("learner")
    rt.wait(
        lambda: (
            rt.st(run, "learner", "incarnation") == 1
            and rt.st(run, "learner", "env_steps") > stored_before + 25
            and rt.st(run, "learner", "updates") > 0
        ),
        90,
        "the learner to store and learn again",
        run,
    )
    assert any("exited" in e or "killed" in e or "beating" in e for e in run.events) or run.exits
    run.stop("test done")

    # Every transition the actor made is stored exactly once.
    stats = [json.loads(line) for line in (run.run_dir / "actor" / "stats.jsonl").read_text().splitlines()]
    assert len(stats) == 1
    actor = stats[0]
    assert actor["tx"]["unacked"] == 0 and actor["tx"]["dropped"] == 0
    state = json.loads(
        (run.run_dir / "learner" / (run.run_dir / "learner" / "LATEST").read_text() / "state.json").read_text()
    )
    assert state["stream_counts"] == {f"actor/{actor['epoch']}": actor["transitions"]}
    assert state["progress"]["actor"] == [actor["log"], actor["transitions"]]
    assert state["env_steps"] == actor["transitions"]
    log = (run.run_dir / "logs" / "learner.log").read_text()
    assert "restored checkpoint" in log and "incarnation 1" in log
    # Every finished episode is recorded once, with all its steps.
    with open(run.run_dir / "episodes.csv") as f:
        eps = list(csv.DictReader(f))
    keys = [(e["actor_epoch"], e["episode"]) for e in eps]
    assert len(keys) == len(set(keys)) == actor["episodes"]
    assert all(int(e["length"]) == 20 for e in eps)
    # Every negative the actor sent reached the negative buffer once.
    rl_state = json.loads((run.run_dir / "reward_learner" / "state.json").read_text())
    sent = actor["negatives_sent"] + actor["env_steps_sent"]
    assert rl_state["progress"]["actor"] == [actor["negatives_log"], sent], (rl_state, actor)
    assert rl_state["negatives_in"] == actor["negative_frames_sent"]
    # The reward learner kept to its pace through its own death: never more reward steps than the
    # env steps allow, and at least half of them.
    assert actor["env_steps_sent"] == actor["episodes"] and rl_state["env_steps"] == 20 * actor["episodes"]
    allowed = rl_state["online_from"] + int(PACE * rl_state["env_steps"])
    assert rl_state["online_from"] == run.cfg.reward_model.pretrain_steps
    assert allowed - allowed // 2 <= rl_state["step"] <= allowed, rl_state
    assert (run.run_dir / "report" / "summary.md").exists()


def test_a_port_range_keeps_runs_side_by_side_apart(monkeypatch):
    from gcr.errors import GcrError
    from gcr.runtime.run import PORT_RANGE_ENV, pick_base_port

    monkeypatch.setenv(PORT_RANGE_ENV, "12000-12400")
    bases = {pick_base_port() for _ in range(5)}
    assert all(12000 <= b and b + 8 <= 12400 for b in bases)  # never the preferred 5555
    monkeypatch.delenv(PORT_RANGE_ENV)
    assert pick_base_port(preferred=5555) < 32768  # below the OS's ephemeral ports, preferred or drawn
    monkeypatch.setenv(PORT_RANGE_ENV, "12000")
    with pytest.raises(GcrError, match="is not LO-HI"):
        pick_base_port()


def test_a_message_printed_while_the_progress_bar_is_drawn_gets_a_line_of_its_own(
    tmp_path, tiny_config, synthetic_demos
):
    import io

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    term = Terminal()
    run = TrainingRun(create_run(tmp_path / "run", tiny_config(synthetic_demos)), progress=True, stream=term)
    term.write("\r\033[K[0:00:12] env 40 | ep 2")  # what tick() draws, without a newline
    run._say("gcr train: role 'actor' (pid 7) exited with code 1")
    bar, message = term.getvalue().rsplit("\r\033[K", 1)
    assert bar.endswith("ep 2") and message == "gcr train: role 'actor' (pid 7) exited with code 1\n"


class _Restarts:
    """A supervisor stand-in that counts restarts (the decisions are TrainingRun's)."""

    def __init__(self):
        self.rejoined = []

    def rejoin(self, name):
        self.rejoined.append(name)
        return 4242


def _exit(returncode, error=None):
    from gcr.runtime.supervisor import RoleExit

    return RoleExit("actor", returncode, 7, 0, 3.0, None, False, error)


def test_a_role_that_a_restart_cannot_fix_is_not_restarted_and_the_run_stops(tmp_path, tiny_config, synthetic_demos):
    """Issue 25, fault 1: a role that died of a GcrError (its robot is gone) is not restarted into the same
    error; the run stops, and the terminal has the role's own words."""
    import io

    from gcr.runtime.supervisor import EXIT_NO_RESTART

    out = io.StringIO()
    cfg = tiny_config(synthetic_demos, runtime={"auto_restart": 3})
    run = TrainingRun(create_run(tmp_path / "run", cfg), progress=False, stream=out)
    run.supervisor = _Restarts()
    run._on_exit(_exit(EXIT_NO_RESTART, "the robot server at tcp://h:1 stopped answering mid-episode"))
    assert run.supervisor.rejoined == [] and "restarting it cannot fix" in run._gave_up
    assert "stopped answering mid-episode" in out.getvalue()
    run._gave_up = None
    run._on_exit(_exit(1, "RuntimeError: a bug"))  # a crash: restarted, as before
    assert run.supervisor.rejoined == ["actor"] and run._gave_up is None


def test_a_role_that_died_past_its_restarts_stops_the_run_unless_it_rejoins_in_time(
    tmp_path, tiny_config, synthetic_demos
):
    """Issue 25, fault 1: no endless "roles 2/3": past its restarts, a dead role has runtime.rejoin_wait_s to be
    rejoined by hand, then the run stops; a rejoin in time cancels the stop."""
    import io
    from types import SimpleNamespace

    from gcr.messaging.heartbeat import PeerEvent

    cfg = tiny_config(synthetic_demos, runtime={"auto_restart": 0, "rejoin_wait_s": 0.3})
    out = io.StringIO()
    run = TrainingRun(create_run(tmp_path / "run", cfg), progress=False, stream=out)
    run.supervisor = _Restarts()
    run._on_exit(_exit(1))
    assert run.supervisor.rejoined == [] and run._rejoin_overdue() is None
    assert "within 0.3 s (runtime.rejoin_wait_s)" in out.getvalue() and "gcr serve actor" in out.getvalue()
    time.sleep(0.35)
    assert "actor did not rejoin within 0.3 s" in run._rejoin_overdue()
    run._on_exit(_exit(1))
    run._on_peer_event(PeerEvent("actor", "rejoined", time.monotonic(), SimpleNamespace(pid=8)))
    time.sleep(0.35)
    assert run._rejoin_overdue() is None


@pytest.mark.slow
def test_an_actor_rejoined_by_hand_stops_when_its_run_ends(tmp_path, tiny_config, synthetic_demos, rt):
    """Issue 25, fault 2: an actor started with `gcr serve actor --rejoin` has no supervisor to stop it. When
    the run ends it must stop acting and exit (here within actor.orphan_s of the run's end), not step on."""
    import subprocess
    import sys

    cfg = tiny_config(synthetic_demos, reward="sparse", agent="sac", actor={"orphan_s": 3.0})
    run = TrainingRun(create_run(tmp_path / "run", cfg), progress=False)
    run.start()
    driver = rt.Driver(run)
    log = open(tmp_path / "rejoined.log", "w")  # noqa: SIM115 - a file, not a pipe: it never fills up
    rejoined = None
    try:
        rt.wait(lambda: rt.st(run, "learner", "env_steps") >= 30, 120, "30 stored env steps", run)
        run.supervisor.kill("actor")
        rt.wait(lambda: any(e.name == "actor" for e in run.exits), 10, "the actor's death to be reported", run)
        before = rt.st(run, "learner", "env_steps")
        cmd = [sys.executable, "-m", "gcr.cli", "serve", "actor", "--run", str(run.run_dir), "--rejoin"]
        rejoined = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
        rt.wait(
            lambda: rt.st(run, "actor", "incarnation") > 0 and rt.st(run, "learner", "env_steps") >= before + 20,
            120,
            "the rejoined actor's steps",
            run,
        )
        driver.stop()
        run.stop("test: the run ends")
        ended = time.monotonic()
        try:
            rejoined.wait(timeout=40)
        except subprocess.TimeoutExpired:
            pytest.fail("the rejoined actor still runs 40 s after its run ended")
        assert time.monotonic() - ended < 40 and rejoined.returncode == 0
    finally:
        driver.stop()
        if run.stop_reason is None:
            run.stop("test teardown")
        if rejoined is not None and rejoined.poll() is None:
            rejoined.kill()
        log.close()
    assert "stops commanding its robot and exits" in (tmp_path / "rejoined.log").read_text()


def test_a_warning_logged_while_the_progress_bar_is_drawn_gets_a_line_of_its_own(
    tmp_path, tiny_config, synthetic_demos, monkeypatch
):
    """Issue 25, fault 5: the orchestrator's own warnings (through logging) clear the bar too."""
    import io
    import logging

    root = logging.getLogger()  # as in `gcr train`: nobody configured logging (another test may have)
    monkeypatch.setattr(root, "handlers", [h for h in root.handlers if type(h) is not logging.StreamHandler])

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    term = Terminal()
    run = TrainingRun(create_run(tmp_path / "run", tiny_config(synthetic_demos)), progress=True, stream=term)
    with run.warnings_clear_the_bar():
        term.write("\r\033[K[0:00:12] env 40 | ep 2")
        logging.getLogger("gcr.messaging.heartbeat").warning("heartbeat-monitor: role 'actor' dead (pid 7)")
    bar, message = term.getvalue().rsplit("\r\033[K", 1)
    assert bar.endswith("ep 2") and message == "heartbeat-monitor: role 'actor' dead (pid 7)\n"
    assert not any(isinstance(h, logging.StreamHandler) and h.stream is term for h in logging.getLogger().handlers)


def test_past_the_budget_the_run_lets_the_actors_episode_end_before_it_stops(
    tmp_path, tiny_config, synthetic_demos, monkeypatch
):
    """Issue 25, fault 4: the learner's count passes the budget mid-episode; the run waits (boundedly) for the
    actor, which stops at that episode's end, so every stored step belongs to an episodes.csv row."""
    from types import SimpleNamespace

    cfg = tiny_config(synthetic_demos, budget={"env_steps": 100})
    run = TrainingRun(create_run(tmp_path / "run", cfg), progress=False)
    status = {"learner": {"env_steps": 104}, "actor": {"phase": "acting"}}
    monkeypatch.setattr(run, "statuses", lambda: status)
    run.monitor = SimpleNamespace(is_alive=lambda name: True)
    assert run.budget_spent() is None  # the episode in flight ends first
    status["actor"]["phase"] = "budget reached"
    assert run.budget_spent() == "budget of 100 env steps reached"
    status["actor"]["phase"] = "acting"
    run._budget_at -= TrainingRun.EPISODE_GRACE_S  # an actor that never reaches its episode's end
    assert run.budget_spent() == "budget of 100 env steps reached"
    run._budget_at, run.monitor = None, SimpleNamespace(is_alive=lambda name: False)
    assert run.budget_spent() == "budget of 100 env steps reached"  # a dead actor ends no episode
