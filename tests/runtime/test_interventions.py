"""Human interventions (HIL-SERL): devices by name, the actor's loop with a scripted operator, the
learner's storage of the flag and episodes.csv; no processes or sockets."""

import csv
import json
import logging
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import gcr.teleop
from gcr.agents import ObsSpec, ReplayBuffer
from gcr.config import TrainConfig
from gcr.errors import GcrError
from gcr.messaging.queues import Counters
from gcr.runtime.roles.actor import Actor
from gcr.runtime.roles.learner import EPISODE_FIELDS, Learner
from gcr.teleop import ScriptedDevice, TeleopState
from gcr.teleop.operator import Operator, load_scripted_states, open_operator_device

OP = [0.5, -0.5, 2.0, 1.0]  # the operator's action; 2.0 is clipped to 1.0 like a policy's


# --- devices by name ----------------------------------------------------------------------------------


def test_scripted_states_file_and_module_function_devices(tmp_path, monkeypatch):
    path = tmp_path / "states.json"
    path.write_text(json.dumps([{"repeat": 2}, {"intervening": True, "action": OP}, {"stop": True}]))
    dev = open_operator_device(f"scripted:{path}")
    states = [dev.poll() for _ in range(5)]
    assert [s.intervening for s in states] == [False, False, True, False, False]
    assert [s.stop for s in states] == [False, False, False, True, True]  # the last state repeats
    np.testing.assert_array_equal(states[2].action, np.float32(OP))

    plugin = tmp_path / "mydevice.py"
    plugin.write_text(
        "from gcr.teleop import ScriptedDevice, TeleopState\n"
        "def make(n=1):\n    return ScriptedDevice([TeleopState(intervening=True)] * n)\n"
    )
    dev = open_operator_device(f"{plugin}:make", {"n": 3})
    assert isinstance(dev, ScriptedDevice) and len(dev.states) == 3
    with pytest.raises(GcrError, match="has no poll"):
        open_operator_device("builtins:dict")
    with pytest.raises(GcrError, match="cannot import"):
        open_operator_device("no_such_module_gcr:make")

    # A driver name goes to gcr.teleop.open_device (the drivers' factory) with the options ...
    calls = []
    monkeypatch.setattr(
        gcr.teleop, "open_device", lambda name, **kw: calls.append((name, kw)) or ScriptedDevice([]), raising=False
    )
    assert isinstance(open_operator_device("spacemouse", {"deadzone": 0.1}), ScriptedDevice)
    assert calls == [("spacemouse", {"deadzone": 0.1})]
    # ... and, where that factory does not exist yet, the error says what to use instead.
    monkeypatch.delattr(gcr.teleop, "open_device")
    with pytest.raises(GcrError, match="open_device is missing.*scripted:FILE.json"):
        open_operator_device("keyboard")


def test_bad_scripted_files_and_bad_operator_actions_are_named(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps([{"intervene": True}]))
    with pytest.raises(GcrError, match="unknown key.*intervene"):
        load_scripted_states(bad)
    bad.write_text(json.dumps([{"repeat": "3"}]))
    with pytest.raises(GcrError, match="state 0 has repeat '3'"):
        load_scripted_states(bad)
    bad.write_text(json.dumps([{"action": ["left"]}]))
    with pytest.raises(GcrError, match="list of numbers"):
        load_scripted_states(bad)
    bad.write_text("{nope")
    with pytest.raises(GcrError, match="not JSON"):
        load_scripted_states(bad)
    with pytest.raises(GcrError, match="cannot read"):
        open_operator_device(f"scripted:{tmp_path / 'missing.json'}")
    op = Operator(ScriptedDevice([]), 4, "pad")
    np.testing.assert_array_equal(op.action(TeleopState(action=np.array(OP)), None), [0.5, -0.5, 1.0, 1.0])
    # takeover without motion holds: zero deltas, the gripper as last commanded
    np.testing.assert_array_equal(op.action(TeleopState(intervening=True), np.array([0.3, 0, 0, -1.0])), [0, 0, 0, -1])
    with pytest.raises(GcrError, match="3-d action; this task's actions are 4-d"):
        op.action(TeleopState(action=np.zeros(3)), None)
    with pytest.raises(GcrError, match="non-finite"):
        op.action(TeleopState(action=np.array([np.nan, 0, 0, 0])), None)


def test_config_section_round_trips_and_is_validated(tmp_path):
    cfg = TrainConfig.preset(
        "pick_cube",
        cpu=True,
        reward="sparse",
        agent="sac",
        interventions={"device": "keyboard", "options": {"speed": 0.5}, "to_demos": False},
    )
    back = TrainConfig.load(cfg.save(tmp_path / "config.json"))
    assert back.interventions == cfg.interventions and back.to_dict() == cfg.to_dict()
    old = cfg.to_dict()
    del old["interventions"]  # a config.json from before the section: no human in the loop
    assert TrainConfig.from_dict(old).interventions.device is None
    cfg.validate()
    cfg.interventions.device = f"scripted:{tmp_path / 'none.json'}"
    with pytest.raises(GcrError, match="scripted states file does not exist"):
        cfg.validate()
    cfg.interventions.device = ""
    with pytest.raises(GcrError, match="not a device name"):
        cfg.validate()
    cfg.interventions.device, cfg.interventions.options = "keyboard", "fast"
    with pytest.raises(GcrError, match="options must be a JSON object"):
        cfg.validate()


def test_cli_flags_set_the_section():
    from gcr.cli import build_parser
    from gcr.runtime.cli import build_config

    args = build_parser().parse_args(
        [
            "train",
            "--reward",
            "sparse",
            "--agent",
            "sac",
            "--cpu",
            "--intervene",
            "gamepad",
            "--intervene-option",
            "deadzone=0.2",
        ]
    )
    cfg = build_config(args)
    assert cfg.interventions.device == "gamepad" and cfg.interventions.options == {"deadzone": 0.2}
    assert cfg.interventions.to_demos is True
    rel = build_config(
        build_parser().parse_args(
            ["train", "--reward", "sparse", "--agent", "sac", "--cpu", "--intervene", "scripted:states.json"]
        )
    )
    assert rel.interventions.device == f"scripted:{Path.cwd() / 'states.json'}"
    plain = build_config(build_parser().parse_args(["train", "--reward", "sparse", "--agent", "sac", "--cpu"]))
    assert plain.interventions.device is None


# --- the actor's loop with fakes around it --------------------------------------------------------------


class FakeEnv:
    control_hz, episode_length = 10.0, 4

    def __init__(self):
        self.actions, self.t = [], 0

    def _obs(self):
        n = len(self.actions)
        return {"proprio": np.full(3, n, np.float32), "privileged": np.zeros(2, np.float32), "images": {}}

    def reset(self, seed=None):
        self.t = 0
        return self._obs(), {"t": 0, "success": False}

    def step(self, action):
        self.actions.append(np.array(action, np.float32))
        self.t += 1
        return self._obs(), 0.0, False, self.t >= self.episode_length, {"t": self.t, "success": False}

    def close(self):
        pass


class FakeAgent:
    np_rng = np.random.default_rng(0)

    def act(self, obs, deterministic=False):
        return np.full(4, 0.1, np.float32)


class FakeGoal:
    def __init__(self):
        self.counters, self.keys, self.pending = Counters(("timeouts", "fallbacks", "unlabelled")), [], 0

    def submit(self, key, query):
        self.keys.append(key)

    def results(self):
        out, self.keys = [(k, False) for k in self.keys], []
        return out

    def close(self):
        pass


class FakeSender:
    epoch, unacked, log = "e0", 0, SimpleNamespace(id="log0")

    def __init__(self):
        self.sent = []

    def send(self, body, **kw):
        self.sent.append(body)

    def stats(self):
        return {"unacked": 0, "dropped": 0, "resent": 0, "connected": True}

    def flush(self, timeout=None):
        pass

    def close(self):
        pass


class FakeCtx:
    incarnation = 0

    def __init__(self, env, steps):
        self.env, self.steps, self.waits = env, steps, 0

    def should_stop(self):
        return len(self.env.actions) >= self.steps

    def wait(self, s):
        self.waits += 1
        assert self.waits < 1000, "the actor waited forever"


class Nothing:
    reached = True  # as a heartbeat: gcr train answers

    def poll_latest(self):
        return None

    def unreachable_s(self):
        return 0.0

    def close(self, *a, **k):
        pass


def fake_actor(tmp_path, states, steps: int):
    """The real Actor.run loop around a fake env, policy, goal classifier and sender."""
    a = Actor.__new__(Actor)
    a.cfg = TrainConfig.preset("pick_cube", cpu=True, reward="sparse", agent="sac", sac={"random_steps": 0})
    a.env, a.agent, a.goal, a.tx, a.neg_tx = FakeEnv(), FakeAgent(), FakeGoal(), FakeSender(), None
    a.ctx = FakeCtx(a.env, steps)
    a.spec, a.sac = ObsSpec(action_dim=4, proprio_dim=3, privileged_dim=2), a.cfg.sac_config()
    a.cameras, a.seed_base, a.state_dir, a.log = (), 0, tmp_path, logging.getLogger("test.actor")
    a.weights, a.heartbeat, a.transport = Nothing(), Nothing(), Nothing()
    a.counters = Counters(Actor.COUNTERS)
    a.policy_version, a.learner_steps, a.learner_updates, a.steps_at_weights = 1, 0, 0, 0
    a.weights_at, a.wait_s, a.act_s, a.env_s = None, 0.0, 0.0, 0.0
    a.started, a._status, a._status_lock = 0.0, {}, threading.Lock()
    from gcr.runtime.roles.common import RateMeter

    a.meter = RateMeter()
    a.operator = None if states is None else Operator(ScriptedDevice(states), 4, "scripted")
    a._init_interventions()
    a.loop = a._make_loop()
    return a


def test_the_env_executes_the_operators_action_while_intervening_and_stop_pauses(tmp_path):
    op, idle = TeleopState(action=np.array(OP), intervening=True), TeleopState()
    states = [idle, idle, op, op, op, *[TeleopState(stop=True)] * 3, TeleopState(intervening=True), idle]
    actor = fake_actor(tmp_path, states, steps=8)
    assert actor.run() == 0
    executed = np.stack(actor.env.actions)
    p, o = [0.1] * 4, [0.5, -0.5, 1.0, 1.0]
    # polls 5-7 are the stop: no env step; the takeover without motion after it holds the gripper
    np.testing.assert_allclose(executed, [p, p, o, o, o, [0, 0, 0, 1.0], p, p], atol=1e-6)
    sent = actor.tx.sent
    assert len(sent) == 8  # every step reached the learner, the paused ones lost nothing
    assert [b["intervened"] for b in sent] == [False, False, True, True, True, True, False, False]
    np.testing.assert_allclose(np.stack([b["action"] for b in sent]), executed)  # the executed action is stored
    assert not any(b["random"] for b in sent if b["intervened"])
    st = actor.status()
    assert st["intervention_steps"] == 4 and st["intervened_episodes"] == 2 and st["pauses"] == 1
    assert st["paused"] is False and st["intervention_frac"] == 0.5 and st["phase"] == "acting"
    stats = json.loads((tmp_path / "stats.jsonl").read_text())
    assert stats["intervention_steps"] == 4 and stats["steps"] == 8


def test_a_stop_that_holds_steps_nothing_and_says_paused(tmp_path):
    actor = fake_actor(tmp_path, [TeleopState(), TeleopState(stop=True)], steps=2)
    actor.ctx.should_stop = lambda: actor.ctx.waits >= 20  # stop the run while the operator still holds stop
    actor.run()
    assert len(actor.env.actions) == 1 and len(actor.tx.sent) == 1
    st = actor.status()
    assert st["phase"] == "paused" and st["paused"] is True and st["paused_s"] >= 0


def test_without_a_device_the_actor_sends_what_it_always_sent(tmp_path):
    actor = fake_actor(tmp_path, None, steps=5)
    actor.run()
    assert len(actor.tx.sent) == 5 and all("intervened" not in b for b in actor.tx.sent)
    assert "intervention_steps" not in actor.status()
    assert "intervention_steps" not in json.loads((tmp_path / "stats.jsonl").read_text())
    np.testing.assert_allclose(np.stack(actor.env.actions), 0.1)


# --- the learner: the flag reaches the replay buffer, episodes.csv counts it -------------------------------


def fake_learner(tmp_path):
    """The process learner's stream bookkeeping around a real :class:`LearnerLoop` (a stand-in agent)."""
    from types import SimpleNamespace

    from gcr.reward.labelling import LabelTable
    from gcr.runtime.loops import LearnerLoop

    lr = Learner.__new__(Learner)
    lr.cfg = TrainConfig.preset("pick_cube", cpu=True, reward="sparse", agent="sac")
    lr.spec = ObsSpec(action_dim=4, proprio_dim=3, privileged_dim=2)
    agent = SimpleNamespace(spec=lr.spec, config=lr.cfg.sac_config())
    lr.loop = LearnerLoop(lr.cfg, agent, ReplayBuffer(lr.spec, capacity=50, seed=0), LabelTable(50, None))
    lr.run_dir, lr.log = tmp_path, logging.getLogger("test.learner")
    lr.progress, lr.stream_counts, lr.trackers, lr.recent_episodes = {}, {}, {}, []
    lr.episode_csv = tmp_path / "episodes.csv"
    lr.episode_keys = lr._episode_keys()
    lr.train_time_s, lr.started = 0.0, 0.0
    return lr


def transition(t: int, intervened: bool | None, last: bool = False) -> dict:
    obs = {"proprio": np.full(3, t, np.float32), "privileged": np.zeros(2, np.float32), "images": {}}
    body = {
        "obs": obs,
        "next_obs": {**obs, "proprio": np.full(3, t + 1, np.float32)},
        "action": np.full(4, 0.5 if intervened else 0.1, np.float32),
        "reward": 0.0,
        "success": False,
        "terminated": False,
        "truncated": last,
        "episode": 0,
        "t": t,
        "policy_version": 1,
        "random": False,
        "eval": False,
    }
    if intervened is not None:
        body["intervened"] = intervened
    return body


def test_the_learner_stores_the_flag_and_counts_it_per_episode(tmp_path):
    lr = fake_learner(tmp_path)
    flags = [None, True, True, False]  # None: a transition from an actor that sent no flag
    for t, f in enumerate(flags):
        lr._store("actor", "e0", t + 1, transition(t, f, last=t == 3), "log")
    assert lr.buffer.num_intervened == 2 and len(lr.buffer) == 4
    b = lr.buffer.sample(200)
    np.testing.assert_array_equal(b["intervened"], np.isin(b["obs"]["proprio"][:, 0], [1, 2]))
    np.testing.assert_allclose(b["action"][b["intervened"]], 0.5)
    rows = list(csv.DictReader(open(tmp_path / "episodes.csv")))
    assert tuple(rows[0]) == EPISODE_FIELDS
    assert rows[0]["intervened_steps"] == "2" and rows[0]["intervened_frac"] == "0.5"
    # a tracker restored from an older checkpoint (no "intervened" count) goes on
    lr.trackers["actor/e1"] = {"return": 0.0, "success": False, "length": 3, "random": 0}
    lr._store("actor", "e1", 5, transition(3, True, last=True), "log")
    assert list(csv.DictReader(open(tmp_path / "episodes.csv")))[1]["intervened_steps"] == "1"


def test_an_older_episodes_csv_gains_the_columns_on_resume(tmp_path):
    old = EPISODE_FIELDS[: EPISODE_FIELDS.index("intervened_steps")]
    with open(tmp_path / "episodes.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=old)
        w.writeheader()
        w.writerow({k: 1 for k in old} | {"actor_epoch": "e0", "episode": 0})
    lr = fake_learner(tmp_path)
    assert lr.episode_keys == {"e0:0"}
    for t in range(4):
        lr._store("actor", "e1", t + 1, transition(t, t == 0, last=t == 3), "log")
    rows = list(csv.DictReader(open(tmp_path / "episodes.csv")))
    assert [r["intervened_steps"] for r in rows] == ["0", "1"] and rows[0]["length"] == "1"
    assert all(None not in r for r in rows)  # every row has exactly the header's columns


def test_episode_numbers_run_on_across_actor_incarnations_and_a_cut_short_episode_gets_a_row(tmp_path):
    """Issue 25, fault 3: each actor incarnation numbers its episodes from 0. episodes.csv's ``episode`` runs
    on; the episode that a killed actor left half done is recorded as interrupted, so every stored step
    belongs to a row, and the last row's env_steps is the stored count."""

    def ep(n, t, last):
        return {**transition(t, None, last=last), "episode": n}

    lr = fake_learner(tmp_path)
    for t in range(4):  # incarnation e0: episode 0 whole, then 2 steps of episode 1 before it is killed
        lr._store("actor", "e0", t + 1, ep(0, t, t == 3), "log")
    for t in range(2):
        lr._store("actor", "e0", t + 5, ep(1, t, False), "log")
    for t in range(4):  # incarnation e1 starts again at its episode 0
        lr._store("actor", "e1", t + 7, ep(0, t, t == 3), "log")
    rows = list(csv.DictReader(open(tmp_path / "episodes.csv")))
    assert [r["episode"] for r in rows] == ["0", "1", "2"]
    assert [r["actor_episode"] for r in rows] == ["0", "1", "0"]
    assert [r["interrupted"] for r in rows] == ["0", "1", "0"] and rows[1]["length"] == "2"
    assert [r["env_steps"] for r in rows] == ["4", "6", "10"] and lr.buffer.total_added == 10
    again = fake_learner(tmp_path)  # a restarted learner pulling again what its checkpoint lacks writes no row twice
    for t in range(4):
        again._store("actor", "e1", t + 7, ep(0, t, t == 3), "log")
    assert len(list(csv.DictReader(open(tmp_path / "episodes.csv")))) == 3


def test_the_stored_count_goes_on_while_a_long_agent_update_runs(tmp_path):
    """Issue 25, fault 4: the learner's first (compiled) update takes 10-30 s. What the actor sends meanwhile
    is stored meanwhile, and the status reports it, instead of stalling until the update returns."""
    from types import SimpleNamespace

    lr = fake_learner(tmp_path)
    for t in range(4):
        lr._store("actor", "e0", t + 1, transition(t, None), "log")
    arriving = [
        SimpleNamespace(sender="actor", epoch="e0", seq=t + 1, body=transition(t, None), log="log") for t in range(4, 9)
    ]
    lr.rx = SimpleNamespace(recv_many=lambda n, timeout: [arriving.pop(0)] if arriving else [])
    seen, statuses = {}, []
    lr._update_status = lambda now: statuses.append(lr.buffer.total_added)

    def slow_update(batch):  # returns once the transitions sent during the update are stored, or after 3 s
        assert threading.current_thread() is not threading.main_thread()
        deadline = time.monotonic() + 3.0
        while lr.buffer.total_added < 9 and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.6)  # long enough for a status report
        seen["stored"] = lr.buffer.total_added
        return {"critic_loss": 0.0}

    lr.loop.agent = SimpleNamespace(
        spec=lr.spec, sample_size=4, config=SimpleNamespace(batch_size=4, utd=1), update=slow_update
    )
    try:
        assert lr.update() and lr.updates == 1
    finally:
        lr._updater.shutdown()
    assert seen["stored"] == 9 and statuses and statuses[-1] == 9


# --- end to end: `gcr train` with a scripted operator, then --resume ----------------------------------------


# `gcr train --intervene scripted:...` through kill -9 and --resume: tests/runtime/test_train_cli.py.


def test_the_run_stopping_while_the_robot_is_estopped_ends_the_actor_cleanly(tmp_path):
    from gcr.robots.protocol import EStopped

    actor = fake_actor(tmp_path, None, steps=10)
    real_step = actor.env.step
    stopping = {"now": False}

    def step(action):  # a RobotEnv waiting on an e-stop raises EStopped once the run stops
        if len(actor.env.actions) == 3:
            stopping["now"] = True
            raise EStopped("e-stopped and this process is stopping")
        return real_step(action)

    actor.env.step = step
    actor.ctx.should_stop = lambda: stopping["now"]
    assert actor.run() == 0
    assert len(actor.tx.sent) == 3  # the steps made before the e-stop all reached the learner

    actor = fake_actor(tmp_path, None, steps=10)
    actor.env.step = lambda action: (_ for _ in ()).throw(EStopped("e-stopped"))
    with pytest.raises(EStopped):  # not stopping: the e-stop is the run's to handle (supervisor restart)
        actor.run()
