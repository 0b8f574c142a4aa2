"""The actor: steps the environment with the latest policy and never waits for the other roles.

It runs the in-process placement's :class:`~gcr.runtime.loops.ActorLoop` (episodes and their
seeds, the reward camera's frames, eval episodes, SAC's warm-up) with the messaging around it.
Per step the loop picks an action (uniform random for the first ``random_steps`` env steps of
the run, or while no weights have arrived; then a sample of the newest policy) and steps the
env; the step is queued for the goal classifier and the actor goes on. A step becomes a
transition once its reward is known and is written to the actor's own log
(``RUN/actor/transitions_log``, :class:`~gcr.messaging.stream_log.LogSender`), which the learner
pulls from: the actor never waits for it, and a learner restart, or the actor's own, loses
nothing. When an episode ends in failure its final frames (the last 1 − alpha) go to the reward
learner's negative buffer; with a baseline reward (r2r, gail, vice, airl) every episode's frames
go to its discriminator the same way (kind ``agent_frames``). Episodes have the task's fixed
length (the paper's setting).

The only opt-in wait is simulation lock-step (``actor.max_steps_per_update``), for benchmarks
whose learner speed depends on machine load; a robot never uses it.

A human in the loop (``interventions.device``, HIL-SERL style; :mod:`gcr.teleop.operator`):
the device is polled every step; while the operator intervenes the env executes their action
and the transition carries it with ``intervened: true`` (a key sent only when a device is
configured, so runs without one send what they always did); the device's ``stop`` pauses
stepping until it clears, while labels and transitions keep flowing.
"""

from __future__ import annotations

import collections
import json
import threading
import time

import numpy as np

from gcr.messaging.errors import PeerTimeout, RemoteError
from gcr.messaging.pubsub import Subscriber
from gcr.messaging.queues import Counters, RateLimitedLog
from gcr.messaging.reqrep import RequestClient
from gcr.messaging.stream_log import LogSender
from gcr.robots.protocol import EStopped
from gcr.runtime.loops.actor import ActorLoop, Finished, keep_failed
from gcr.runtime.roles.common import RateMeter, RoleBase


class GoalClient:
    """Asks the goal classifier about steps from a thread of its own; the actor only queues and collects.

    ``submit`` never blocks. Past ``max_pending`` unanswered steps, the oldest is labelled
    with the simulator's flag when there is one (counted as ``fallbacks``), else as failure
    (counted as ``unlabelled``): never silently. The batch size adapts to the classifier: a
    timed-out batch is halved (a slow model would otherwise miss the deadline on every re-send),
    an answer that took over 0.8 of the timeout halves the next, one under half doubles it (at
    most 64 steps): a call's fixed cost is shared by as many steps as the deadline allows.
    """

    MAX_BATCH = 64

    def __init__(self, address: str, transport, *, timeout: float, max_pending: int, log):
        self.client = RequestClient(address, peer="goal classifier", timeout=timeout, transport=transport)
        self.max_pending, self.log = max_pending, log
        self.counters = Counters(("queries", "labels", "timeouts", "errors", "fallbacks", "unlabelled"))
        self.batch = self.MAX_BATCH
        self.info: dict | None = None
        self._pending: collections.OrderedDict[int, dict] = collections.OrderedDict()
        self._done: collections.deque[tuple[int, bool]] = collections.deque()
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._warn = RateLimitedLog(log)
        self._thread = threading.Thread(target=self._loop, name="gcr-goal-client", daemon=True)
        self._thread.start()

    def submit(self, key: int, query: dict) -> None:
        evicted = []
        with self._cond:
            self._pending[key] = query
            while len(self._pending) > self.max_pending:
                evicted.append(self._pending.popitem(last=False))
            self._cond.notify_all()
        for k, q in evicted:
            flag = q.get("sim_success")
            if flag is not None:
                self.counters.inc("fallbacks")
                self._done.append((k, bool(flag)))
            else:
                self.counters.inc("unlabelled")
                self._done.append((k, False))
            self._warn(
                "goal classifier is %d steps behind: labelled step %d without it (%s); fallbacks %d, unlabelled %d",
                self.max_pending,
                k,
                "simulator flag" if flag is not None else "as failure",
                self.counters["fallbacks"],
                self.counters["unlabelled"],
            )

    def results(self) -> list[tuple[int, bool]]:
        out = []
        while self._done:
            out.append(self._done.popleft())
        return out

    @property
    def pending(self) -> int:
        with self._cond:
            return len(self._pending)

    def _loop(self) -> None:
        while not self._stop.is_set():
            with self._cond:
                self._cond.wait_for(lambda: self._pending or self._stop.is_set(), 0.5)
                if self._stop.is_set():
                    return
                batch = list(self._pending.items())[: self.batch]
            if not batch:
                continue
            try:
                if self.info is None:
                    self.info = self.client.request("describe").body
                    self.log.info("goal classifier: %s", self.info)
                cams = self.info.get("cameras", [])
                steps = [
                    {
                        "images": {c: q["obs"]["images"][c] for c in cams if c in q["obs"]["images"]},
                        "proprio": q["obs"]["proprio"],
                        "sim_success": q.get("sim_success"),
                        "episode": q["episode"],
                        "t": q["t"],
                    }
                    for _, q in batch
                ]
                self.counters.inc("queries")
                t0 = time.monotonic()
                labels = self.client.request("classify", {"steps": steps}).body["success"]
                took = time.monotonic() - t0
                if took < 0.5 * self.client.timeout:  # room: a call's fixed cost (a model, a network) is shared by more
                    self.batch = min(self.MAX_BATCH, 2 * self.batch)
                elif took > 0.8 * self.client.timeout:
                    self.batch = max(1, self.batch // 2)
            except PeerTimeout as e:
                self.counters.inc("timeouts")
                self.batch = max(1, len(batch) // 2)
                self._warn("goal classifier: %s (retrying; %d steps wait)", e, len(self._pending))
                self._stop.wait(0.2)
                continue
            except (RemoteError, KeyError, TypeError) as e:
                self.counters.inc("errors")
                self._warn("goal classifier failed: %s (retrying)", e)
                self._stop.wait(0.5)
                continue
            with self._cond:
                for (key, _), label in zip(batch, labels):
                    if self._pending.pop(key, None) is not None:
                        self._done.append((key, bool(label)))
            self.counters.inc("labels", len(batch))

    def close(self) -> None:
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        self._thread.join(2.0)
        self.client.close()


#: How long an actor waits for its run's ``gcr train`` to appear at all before it counts as orphaned.
FIRST_CONTACT_S = 120.0


def _obs_msg(obs: dict, cameras: tuple[str, ...]) -> dict:
    return {
        "proprio": obs["proprio"],
        "privileged": obs["privileged"],
        "images": {c: obs["images"][c] for c in cameras},
    }


class Actor(RoleBase):
    #: Set at the first episode end at or past ``budget.env_steps``: a run stores at most its budget
    #: plus the episode in flight, however slow the learner is to store (a cold compile cache).
    budget_reached = False
    #: Set once ``gcr train`` has been unreachable for ``actor.orphan_s`` (:meth:`orphaned`).
    _orphaned = False
    #: What the actor counts (status and stats.jsonl).
    COUNTERS = (
        "steps",
        "episodes",
        "successes",
        "transitions",
        "random_steps",
        "negatives_sent",
        "negative_frames_sent",
        "videos_sent",
        "agent_frames_sent",
        "env_steps_sent",
        "weights_loaded",
    )

    def __init__(self, ctx, run_dir, addresses=None):
        super().__init__(ctx, "actor", run_dir, addresses)
        import torch  # noqa: F401 - thread budget set by RoleBase

        from gcr.agents import SACAgent
        from gcr.robots import make_env

        cfg = self.cfg
        self.cameras = cfg.env_cameras()
        self.seed_base = cfg.seed * 1_000_003 + ctx.incarnation * 100_003
        # env.robot set: the arm is behind a robot server (gcr.robots), else the simulator runs here.
        self.env = make_env(
            cfg.task,
            robot=cfg.env.robot,
            image_size=cfg.env.image_size,
            cameras=self.cameras,
            seed=self.seed_base,
            episode_length=cfg.env.episode_length,
            render_size=cfg.env.render_size,
            crops=cfg.env.crop,
            geometry=cfg.env.geometry,
            transport=self.transport,
            should_stop=ctx.should_stop,
        )
        self.spec, self.sac = cfg.obs_spec(), cfg.sac_config()
        self.agent = SACAgent(self.spec, self.sac, device="cpu", seed=cfg.seed + 7919 * (ctx.incarnation + 1))
        self.loop = self._make_loop()
        fsync_s = cfg.actor.log_fsync_s
        self.tx = LogSender(
            self.address("transitions"),
            self.state_dir / "transitions_log",
            sender_id="actor",
            transport=self.transport,
            peer="RL learner",
            fsync_s=fsync_s,
        )
        self.neg_tx = None
        if cfg.sends_negatives or cfg.sends_videos or cfg.sends_agent_frames:
            self.neg_tx = LogSender(
                self.address("negatives"),
                self.state_dir / "negatives_log",
                sender_id="actor",
                transport=self.transport,
                peer="reward learner",
                fsync_s=fsync_s,
            )
        self.weights = Subscriber(
            self.address("actor_weights"), "actor_weights", transport=self.transport, peer="RL learner"
        )
        self.goal = GoalClient(
            self.address("goal_classifier"),
            self.transport,
            timeout=cfg.actor.goal_timeout_s,
            max_pending=cfg.actor.goal_pending_max,
            log=self.log,
        )
        self.counters = Counters(self.COUNTERS)
        self.policy_version = 0
        self.learner_steps = 0  # env steps the learner had stored when it sent the last weights
        self.learner_updates = 0
        self.steps_at_weights = 0
        self.weights_at = None
        self.wait_s = 0.0
        self.act_s = 0.0
        self.env_s = 0.0
        self.meter = RateMeter()
        self.operator = None
        if cfg.interventions.device is not None:
            from gcr.teleop.operator import Operator, open_operator_device

            device = open_operator_device(cfg.interventions.device, cfg.interventions.options)
            self.operator = Operator(device, self.spec.action_dim, cfg.interventions.device)
            self.log.info("human interventions from %s", cfg.interventions.device)
        self._init_interventions()

    def _make_loop(self) -> ActorLoop:
        """The in-process actor's loop around this actor's env; the goal classifier answers in the background."""
        rc = self.cfg.env.reward_camera
        return ActorLoop(
            self.env,
            action_dim=self.spec.action_dim,
            seed_base=self.seed_base,
            random_steps=self.sac.random_steps,
            eval_every=self.cfg.actor.eval_every,
            reward_camera=rc if rc in self.cameras else None,
            goal=None,
            seed=self.seed_base + 17,
            warming_up=lambda: self.policy_version == 0 or self.env_step_estimate < self.sac.random_steps,
        )

    def _init_interventions(self) -> None:
        self.hil = Counters(("intervention_steps", "intervened_episodes", "pauses"))
        self.paused_since: float | None = None
        self.paused_s = 0.0
        self.last_action: np.ndarray | None = None

    # --- weights ----------------------------------------------------------------------------
    def poll_weights(self) -> None:
        upd = self.weights.poll_latest()
        if upd is None:
            return
        import torch

        state = {k: torch.tensor(np.asarray(v)) for k, v in upd.body["state"].items()}
        self.agent.load_policy_state_dict(state)
        self.policy_version = upd.version
        self.learner_steps = int(upd.body.get("env_steps", 0))
        self.learner_updates = int(upd.body.get("updates", 0))
        self.steps_at_weights = self.counters["steps"]
        self.weights_at = time.monotonic()
        self.counters.inc("weights_loaded")

    @property
    def env_step_estimate(self) -> int:
        """Env steps of the whole run (all actor incarnations): the learner's count plus ours since."""
        return max(self.learner_steps + self.counters["steps"] - self.steps_at_weights, self.counters["steps"])

    def lockstep_wait(self) -> bool:
        ratio = self.cfg.actor.max_steps_per_update
        if ratio is None:
            return False
        warmup = max(self.sac.random_steps, self.cfg.learner.start_after)
        return self.env_step_estimate - warmup > ratio * self.learner_updates

    # --- the loop ---------------------------------------------------------------------------
    def run(self) -> int:
        cfg = self.cfg
        self._wait_for_first_weights()
        pending: collections.deque[dict] = collections.deque()  # steps waiting for their reward
        finished: collections.deque[dict] = collections.deque()  # episodes waiting for their last labels
        labels: dict[int, bool] = {}
        key = 0
        ep_intervened = 0  # operator steps in the current episode
        dt = 1.0 / self.env.control_hz
        next_tick = time.monotonic()
        self.set_status(phase="acting")
        t_start = time.monotonic()
        try:
            while not self.ctx.should_stop() and not self.orphaned():
                self.poll_weights()
                for k, v in self.goal.results():
                    labels[k] = v
                self._send_ready(pending, labels, finished)
                operator = self._may_act(t_start)
                if operator is False:
                    if self.operator is not None and self.paused_since is not None:
                        next_tick = time.monotonic()
                    continue
                step, done = self._step(operator, key)
                ep_intervened += int(step["intervened"])
                pending.append(step)
                info = self.loop.last_info
                sim_success = info.get("sim_success", bool(info["success"]))  # a real robot's: None
                query = {"obs": step["next_obs"], "sim_success": sim_success, "t": info["t"]}
                self.goal.submit(key, {**query, "episode": step["episode"]})
                key += 1
                if done is not None:
                    finished.append(self._episode_done(done, key, ep_intervened))
                    ep_intervened = 0
                    self._budget_taken()  # then no step more: the loop resets the env only for one
                if cfg.env.realtime:
                    next_tick = self._pace(next_tick + dt)
                self._update_status(t_start)
        except EStopped:  # the run is stopping while the robot server is e-stopped: a clean stop
            if not self.ctx.should_stop():
                raise
            self.log.info("stopping while the robot is e-stopped; the step in flight was not executed")
        finally:
            self._shutdown(pending, labels, finished, t_start)
        return 0

    def _step(self, operator, key: int) -> tuple[dict, Finished | None]:
        """One env step of the actor loop: the operator's action while they take over, else the loop's choice
        (the mean policy in an eval episode, uniform noise during SAC's warm-up or before the first weights,
        else a sample). Returns the step as it waits for its label, and the episode it ended."""
        intervened = operator is not None and operator.intervening
        action = None
        if intervened:
            action = self.operator.action(operator, self.last_action)
            self.hil.inc("intervention_steps")
        t0, act0 = time.perf_counter(), self.act_s
        tr, done = self.loop.step(self._policy, action)
        self.env_s += time.perf_counter() - t0 - (self.act_s - act0)
        self.counters.inc("steps")
        if tr["random"]:
            self.counters.inc("random_steps")
        self.last_action = tr["action"]
        t = self.loop.last_info["t"] - 1
        return {**tr, "key": key, "t": t, "policy_version": self.policy_version, "intervened": intervened}, done

    def _policy(self, obs: dict, deterministic: bool) -> np.ndarray:
        t0 = time.perf_counter()
        try:
            return self.agent.act(obs, deterministic=deterministic)
        finally:
            self.act_s += time.perf_counter() - t0

    def _wait_for_first_weights(self) -> None:
        wait = self.cfg.actor.first_weights_wait_s
        deadline = time.monotonic() + wait
        while wait > 0 and self.policy_version == 0 and time.monotonic() < deadline and not self.ctx.should_stop():
            self.poll_weights()
            self.ctx.wait(0.05)

    def _pace(self, next_tick: float) -> float:
        """Sleep until ``next_tick`` (the control rate); a late step starts the clock anew."""
        delay = next_tick - time.monotonic()
        if delay > 0:
            self.ctx.wait(delay)
            return next_tick
        return time.monotonic()

    def _episode_done(self, done: Finished, key: int, intervened: int) -> dict:
        """An episode that ended at step ``key - 1``: it waits in ``finished`` for its last labels."""
        if intervened:
            self.hil.inc("intervened_episodes")
        self.last_action = None
        return {
            "episode": done.episode,
            "last_key": key - 1,
            "frames": done.frames,  # the reward camera's, obs 0 .. T (None without one)
            "first_key": key - done.length,
            "env_steps": self.env_step_estimate,
        }

    def _budget_taken(self) -> bool:
        """At an episode's end: whether the run's env steps are taken (then no step more is made)."""
        budget = self.cfg.budget.env_steps
        if budget is not None and self.env_step_estimate >= budget:
            self.budget_reached = True
            self.log.info("the budget of %d env steps is taken; acting stops", budget)
        return self.budget_reached

    def _may_act(self, t_start: float):
        """The operator device's state (None without one) when the actor may take a step now, else False:
        the budget is taken (what was stepped still goes out), lock-step waits for the learner, or the operator
        holds the stop."""
        if self.budget_reached:
            self.set_status(phase="budget reached")
            self.ctx.wait(0.05)
            self._update_status(t_start)
            return False
        if self.lockstep_wait():
            t0 = time.monotonic()
            self.ctx.wait(0.005)
            self.wait_s += time.monotonic() - t0
            self._update_status(t_start)
            return False
        operator = self.operator.poll() if self.operator is not None else None
        if operator is not None and self._paused(operator.stop):
            self.ctx.wait(0.02)
            self._update_status(t_start)
            return False
        return operator

    def orphaned(self) -> bool:
        """True once ``gcr train`` has been unreachable for ``actor.orphan_s``: its run ended or died. An actor
        started by hand (``gcr serve actor --rejoin``, another host) has no supervisor to stop it, so it stops
        here: no act more for its robot, and a short goodbye to a learner that is likely gone too."""
        gone, bound = self.heartbeat.unreachable_s(), self.cfg.actor.orphan_s
        if not self.heartbeat.reached:  # started first (a robot PC before its GPU server): wait longer for it
            bound = max(bound, FIRST_CONTACT_S)
        if gone < bound:
            return False
        if not self._orphaned:
            self._orphaned = True
            self.log.error(
                "gcr train's run has not been reachable for %.0f s (it ended or died; actor.orphan_s): the actor "
                "stops commanding its robot and exits; `gcr serve actor --run %s --rejoin` joins a resumed run",
                gone,
                self.run_dir,
            )
        return True

    def _send_ready(self, pending, labels, finished) -> None:
        while pending and pending[0]["key"] in labels:
            s = pending.popleft()
            success = labels[s["key"]]
            s["success"] = success
            body = {
                "obs": _obs_msg(s["obs"], self.cameras),
                "next_obs": _obs_msg(s["next_obs"], self.cameras),
                "action": s["action"],
                "reward": 1.0 if success else 0.0,
                "success": success,
                "terminated": s["terminated"],
                "truncated": s["truncated"],
                "episode": s["episode"],
                "t": s["t"],
                "policy_version": s["policy_version"],
                "random": s["random"],
                "eval": s["eval"],
            }
            if self.operator is not None:
                body["intervened"] = bool(s["intervened"])
            self.tx.send(body, copy=False)
            self.counters.inc("transitions")
            while finished and finished[0]["last_key"] <= s["key"]:
                self._finish_episode(finished.popleft(), labels)
        # forget labels of sent steps
        margin = 2 * self.env.episode_length + 10
        if pending and len(labels) > 2 * margin:
            first = pending[0]["key"]
            for k in [k for k in labels if k < first - margin]:
                labels.pop(k, None)

    def _finish_episode(self, ep: dict, labels: dict) -> None:
        from gcr.reward.negatives import tail_indices

        success = any(labels.get(k, False) for k in range(ep["first_key"], ep["last_key"] + 1))
        self.counters.inc("episodes")
        if success:
            self.counters.inc("successes")
        frames = ep["frames"]
        if frames is not None and not success and self.cfg.actor.keep_failed_episodes > 0:
            self._keep_failed(frames, ep["episode"])
        if self.neg_tx is None:
            return
        if self.cfg.reward_model.steps_per_env_step is not None:  # the reward learner's pace
            self.neg_tx.send({"env_steps": ep["env_steps"], "episode": ep["episode"]}, kind="env_steps")
            self.counters.inc("env_steps_sent")
        if frames is None:
            return
        if self.cfg.sends_agent_frames:  # a discriminator baseline: the agent's state distribution, all of it
            self.neg_tx.send(
                {"frames": frames, "episode": ep["episode"], "success": success},
                kind="agent_frames",
                copy=False,
            )
            self.counters.inc("agent_frames_sent", len(frames))
        if not success and self.cfg.sends_negatives:
            tail = frames[tail_indices(len(frames), self.cfg.reward_model.alpha)]
            self.neg_tx.send({"frames": tail, "episode": ep["episode"]}, kind="negatives", copy=False)
            self.counters.inc("negatives_sent")
            self.counters.inc("negative_frames_sent", len(tail))
        elif success and self.cfg.sends_videos:
            self.neg_tx.send({"frames": frames, "episode": ep["episode"]}, kind="video", copy=False)
            self.counters.inc("videos_sent")

    def _keep_failed(self, frames: np.ndarray, episode: int) -> None:
        name = f"{time.time_ns()}-{self.tx.epoch}-episode{episode:06d}.npz"  # names sort by time
        steps = self.counters.snapshot()["steps"]
        keep_failed(self.state_dir / "failed", name, frames, episode, steps, self.cfg.actor.keep_failed_episodes)

    def _paused(self, stop: bool) -> bool:
        """Track the operator's stop: True while it holds (the caller steps nothing)."""
        now = time.monotonic()
        if stop and self.paused_since is None:
            self.paused_since = now
            self.hil.inc("pauses")
            self.log.info("operator stop: the actor pauses (nothing is lost) until it clears")
        elif not stop and self.paused_since is not None:
            self.paused_s += now - self.paused_since
            self.log.info("operator stop cleared after %.1f s: acting again", now - self.paused_since)
            self.paused_since = None
        return stop

    def _paused_total(self, now: float) -> float:
        return self.paused_s + (now - self.paused_since if self.paused_since is not None else 0.0)

    def _hil_status(self, now: float) -> dict:
        if self.operator is None:
            return {}
        h = self.hil.snapshot()
        return {
            **h,
            "paused": self.paused_since is not None,
            "paused_s": self._paused_total(now),
            "intervention_frac": h["intervention_steps"] / max(1, self.counters["steps"]),
        }

    def _update_status(self, t_start: float) -> None:
        c = self.counters.snapshot()
        now = time.monotonic()
        n = max(1, c["steps"])
        tx = self.tx.stats()
        self.set_status(
            phase="paused" if self.paused_since is not None else "acting",
            steps=c["steps"],
            episodes=c["episodes"],
            successes=c["successes"],
            transitions=c["transitions"],
            random_steps=c["random_steps"],
            steps_per_s=self.meter.rate(c["steps"], now),
            steps_per_s_total=c["steps"] / max(1e-9, now - t_start - self.wait_s - self._paused_total(now)),
            lockstep_wait_s=self.wait_s,
            ms_act=1000 * self.act_s / n,
            ms_env=1000 * self.env_s / n,
            policy_version=self.policy_version,
            weights_age_s=(now - self.weights_at) if self.weights_at else -1.0,
            epoch=self.tx.epoch,
            unacked=tx["unacked"],
            dropped=tx["dropped"],
            resent=tx["resent"],
            connected=tx["connected"],
            goal_pending=self.goal.pending,
            goal_timeouts=self.goal.counters["timeouts"],
            goal_fallbacks=self.goal.counters["fallbacks"],
            goal_unlabelled=self.goal.counters["unlabelled"],
            negatives_sent=c["negatives_sent"],
            negative_frames_sent=c["negative_frames_sent"],
            agent_frames_sent=c["agent_frames_sent"],
            negatives_unacked=self.neg_tx.unacked if self.neg_tx else 0,
            negatives_dropped=self.neg_tx.stats()["dropped"] if self.neg_tx else 0,
            **self._hil_status(now),
            **self._robot_status(),
        )

    def _robot_status(self) -> dict:
        """The robot client's counters when the arm is behind a robot server (nothing for a simulator)."""
        return {"robot": self.env.robot_status()} if hasattr(self.env, "robot_status") else {}

    def _shutdown(self, pending, labels, finished, t_start: float) -> None:
        # Label what is still pending (briefly), then let the learners pull what the logs hold.
        if self._orphaned:
            self.env.close()  # the robot first: nobody will store what it would do now
        flush_s = 1.0 if self._orphaned else 10.0
        deadline = time.monotonic() + (0.5 if self._orphaned else 3.0)
        while pending and time.monotonic() < deadline:
            for k, v in self.goal.results():
                labels[k] = v
            self._send_ready(pending, labels, finished)
            time.sleep(0.02)
        for sender in (self.tx, self.neg_tx):
            if sender is None:
                continue
            try:
                sender.flush(timeout=flush_s)
            except PeerTimeout as e:
                self.log.warning("at exit: %s", e)
        self._update_status(t_start)
        stats = {
            "epoch": self.tx.epoch,
            "negatives_epoch": self.neg_tx.epoch if self.neg_tx else None,
            "log": self.tx.log.id,
            "negatives_log": self.neg_tx.log.id if self.neg_tx else None,
            "incarnation": self.ctx.incarnation,
            **self.counters.snapshot(),
            "unsent_pending": len(pending),
            "tx": self.tx.stats(),
            "neg_tx": self.neg_tx.stats() if self.neg_tx else None,
            **self._hil_status(time.monotonic()),
            **self._robot_status(),
        }
        try:
            with open(self.state_dir / "stats.jsonl", "a") as f:
                f.write(json.dumps(stats, default=str) + "\n")
        except OSError as e:  # the counters are in the log as well; the shutdown goes on
            self.log.warning("could not append the actor's counters to %s: %s", self.state_dir / "stats.jsonl", e)
        self.goal.close()
        if self.operator is not None:
            try:
                self.operator.close()
            except Exception:  # noqa: BLE001 - a device that fails to close must not lose the shutdown
                self.log.warning("closing the intervention device failed", exc_info=True)
        if not self._orphaned:  # (an orphan closed it first)
            self.env.close()
        self.close(self.weights, self.tx, self.neg_tx)


def run(ctx, run_dir: str, addresses: dict | None = None) -> int:
    return Actor(ctx, run_dir, addresses).run()
