"""``RobotEnv``: a gymnasium env that drives a robot server, indistinguishable from ``gcr.envs.make``.

Same observation and action spaces, same ``step``/``reset`` returns and ``info`` keys
(``success``, ``t``) as :class:`~gcr.envs.base.GcrEnv`, plus ``sim_success`` (the simulator's
flag, None on a real robot), ``late`` and ``safety`` (clip, late and e-stop counters). The
client counts the fixed episode length; the reward is the simulator's success (0 on a real robot,
where the goal classifier decides).

Failures are errors, never hangs: an unreachable server raises :class:`RobotUnreachable`
within ``connect_timeout_s``; a server that stops answering mid-episode raises
:class:`RobotError` within ``timeout_s``; an answer past its deadline is counted and logged.
An e-stopped server makes ``step`` wait until it is resumed (``on_estop="wait"``) or raise
:class:`EStopped` (``"raise"``); the action is re-sent after the resume, so no step is lost.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from gcr.errors import GcrError
from gcr.messaging.errors import PeerTimeout, RemoteError
from gcr.messaging.queues import Counters, RateLimitedLog
from gcr.messaging.reqrep import RequestClient
from gcr.messaging.transport import Transport
from gcr.robots.protocol import EStopped, RobotError, RobotSpec, RobotUnreachable, SafetyFilter, SafetyLimits

__all__ = ["RobotClient", "RobotClientConfig", "RobotEnv", "make_env", "robot_dims"]

log = logging.getLogger(__name__)


def _start_hint(address: str) -> str:
    return (
        f"Start one with `gcr robot serve --sim TASK --bind {address}` (or your real arm's server), "
        "and check the address and, off this machine, the CURVE keys (`gcr keys`)"
    )


class RobotClient:
    """The raw requests, with the protocol's errors; ``gcr robot estop/resume/status`` use it."""

    def __init__(self, address: str, *, timeout_s: float = 10.0, transport: Transport | None = None):
        self.address, self.timeout_s = address, timeout_s
        # A connection down for a whole answer timeout ends even a long request (a reset may take minutes).
        self._client = RequestClient(
            address, peer="robot server", timeout=timeout_s, transport=transport, lost_after=timeout_s
        )

    def request(self, kind: str, body: Any = None, *, timeout: float | None = None, what: str = "") -> dict:
        try:
            return self._client.request(kind, body, timeout=timeout).body
        except PeerTimeout as e:
            if self._client.counters["replies"] == 0:
                hint = _start_hint(self.address)
                raise RobotUnreachable(f"no robot server answered at {self.address}: {e} {hint}.") from None
            raise RobotError(
                f"the robot server at {self.address} stopped answering{what}: {e} Did it die? Restart "
                f"it; the data collected so far is kept. {_start_hint(self.address)}."
            ) from None
        except RemoteError as e:
            raise RobotError(f"the robot server at {self.address} failed{what}: {e}") from None

    def estop(self, reason: str = "", timeout: float | None = None) -> dict:
        return self.request("estop", {"reason": reason}, timeout=timeout)

    def resume(self, timeout: float | None = None) -> dict:
        return self.request("resume", timeout=timeout)

    def status(self, timeout: float | None = None) -> dict:
        return self.request("status", timeout=timeout)

    def close(self) -> None:
        self._client.close()


@dataclass
class RobotClientConfig:
    #: Longest wait for any answer once connected; past it the server counts as dead.
    timeout_s: float = 10.0
    #: Longest wait for the first answer (``describe``) before RobotUnreachable.
    connect_timeout_s: float = 5.0
    #: Longest wait for a reset (a scripted or operator reset of a real scene takes a while).
    reset_timeout_s: float = 120.0
    #: An ``act`` answered later than this many control periods is late (counted, logged).
    deadline_periods: float = 2.0
    #: "wait": step blocks until the server is resumed; "raise": step raises EStopped.
    on_estop: str = "wait"
    estop_poll_s: float = 0.2
    reset_mode: str = "home"
    reset_offset_m: float = 0.0
    safety: SafetyLimits = field(default_factory=SafetyLimits)


class RobotEnv(gym.Env):
    """A gcr env whose arm is behind a robot server at ``address``.

    ``task``, ``image_size`` and ``cameras`` are checked against the server's ``describe``
    (cameras may be a subset of the server's); ``episode_length`` overrides the server's.
    ``should_stop`` ends an e-stop wait (raising :class:`EStopped`) when the caller shuts down.
    """

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(
        self,
        address: str,
        *,
        task: str | None = None,
        image_size: int | None = None,
        cameras: tuple[str, ...] | None = None,
        seed: int | None = None,
        episode_length: int | None = None,
        config: RobotClientConfig | None = None,
        transport: Transport | None = None,
        should_stop: Callable[[], bool] | None = None,
    ):
        self.address = address
        self.cfg = config or RobotClientConfig()
        if self.cfg.on_estop not in ("wait", "raise"):
            raise GcrError(f"on_estop must be 'wait' or 'raise', got {self.cfg.on_estop!r}")
        self.should_stop = should_stop or (lambda: False)
        self.client = RobotClient(address, timeout_s=self.cfg.timeout_s, transport=transport)
        try:
            self.remote = RobotSpec.from_dict(self.client.request("describe", timeout=self.cfg.connect_timeout_s))
        except BaseException:
            self.client.close()
            raise
        r = self.remote
        problems = []
        if task is not None and task != r.task:
            problems.append(f"it serves task {r.task!r}, not {task!r}")
        self.cameras = tuple(r.cameras if cameras is None else cameras)
        if image_size is not None and self.cameras and image_size != r.image_size:  # a state-only run takes none
            problems.append(
                f"it renders {r.image_size} px images, not {image_size} (start it with --image-size {image_size})"
            )
        missing = [c for c in self.cameras if c not in r.cameras]
        if missing:
            problems.append(
                f"it renders cameras {list(r.cameras)}, not {missing} (start it with --cameras "
                f"{','.join(self.cameras)})"
            )
        if problems:
            self.client.close()
            raise GcrError(f"the robot server at {address} does not fit this run: {'; '.join(problems)}")
        from gcr.envs import TASKS, TaskSpec

        self.task = TASKS.get(r.task) or TaskSpec(
            name=r.task,
            description="a robot server's task",
            simulator="robot",
            episode_length=r.episode_length,
            control_hz=r.control_hz,
            action_names=r.action_names,
            rotation="fixed",
            has_expert=False,
        )
        self.episode_length = int(episode_length or r.episode_length)
        self.control_hz = float(r.control_hz)
        self.render_mode = "rgb_array"
        s = r.image_size
        img = spaces.Box(0, 255, (s, s, 3), dtype=np.uint8)
        self.observation_space = spaces.Dict(
            {
                "images": spaces.Dict({c: img for c in self.cameras}),
                "proprio": spaces.Box(-np.inf, np.inf, (r.proprio_dim,), dtype=np.float32),
                "privileged": spaces.Box(-np.inf, np.inf, (r.privileged_dim,), dtype=np.float32),
            }
        )
        self.action_space = spaces.Box(-1.0, 1.0, (len(r.action_names),), dtype=np.float32)
        self.safety = SafetyFilter(self.cfg.safety, r.action_names, r.action_scale_m)
        self.counters = Counters(("steps", "resets", "late", "estop_waits"))
        self._late_log = RateLimitedLog(log)
        self._seed = seed
        self._t = 0
        self._needs_reset = True
        self._ee_pos: np.ndarray | None = None
        self._last_obs: dict | None = None
        self._server_safety: dict = {}

    # --- gymnasium API --------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is None:
            seed, self._seed = self._seed, None  # the constructor's seed seeds the first episode only
        body = {
            "seed": seed,
            "mode": self.cfg.reset_mode,
            "offset_m": self.cfg.reset_offset_m,
            "ttl_s": self.cfg.reset_timeout_s,
            "ee": self.safety.limits.has_box,
            **(options or {}),
        }
        reply = self._call("reset", body, what=" during a reset", timeout=self.cfg.reset_timeout_s)
        self._t, self._needs_reset = 0, False
        self.counters.inc("resets")
        obs = self._take(reply)
        return obs, self._info(reply, late=False)

    def step(self, action):
        if self._needs_reset:
            raise GcrError("step() called before reset() or after the episode ended; call env.reset() first")
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (self.task.action_dim,):
            raise GcrError(
                f"task {self.task.name!r} takes actions of shape ({self.task.action_dim},) "
                f"[{', '.join(self.task.action_names)}], got {action.shape}"
            )
        if not np.all(np.isfinite(action)):
            raise GcrError(f"action contains NaN/inf: {action}")
        safe = self.safety(action, self._ee_pos)
        period = 1.0 / self.control_hz
        deadline = self.cfg.deadline_periods * period
        t0 = time.monotonic()
        body = {
            "action": safe,
            "period_s": period,
            "deadline_s": deadline,
            "ttl_s": self.cfg.timeout_s,
            "ee": self.safety.limits.has_box,
        }
        reply = self._call("act", body, what=f" mid-episode (step {self._t + 1} of {self.episode_length})")
        elapsed = time.monotonic() - t0
        late = elapsed > deadline or bool(reply.get("late"))
        if late:
            n = self.counters.inc("late")
            self._late_log(
                "robot server at %s answered an act after %.3f s, past its %.3f s deadline (%d late so far)",
                self.address,
                elapsed,
                deadline,
                n,
            )
        self._t += 1
        self.counters.inc("steps")
        obs = self._take(reply)
        info = self._info(reply, late=late)
        reward = 1.0 if info["success"] else 0.0
        truncated = self._t >= self.episode_length
        if truncated:
            self._needs_reset = True
        return obs, reward, False, truncated, info

    def render(self):
        if self._last_obs is None or "front" not in self._last_obs["images"]:
            return None
        return self._last_obs["images"]["front"]

    def close(self) -> None:
        try:
            self.client.request("stop", timeout=min(1.0, self.cfg.timeout_s))  # leave the arm halted
        except GcrError:
            pass
        self.client.close()

    # --- e-stop -------------------------------------------------------------------------------
    def estop(self, reason: str = "client") -> None:
        self.client.estop(reason)

    def resume(self) -> None:
        self.client.resume()

    def wait_resume(self) -> None:
        """Block until the server is no longer e-stopped (EStopped if ``should_stop`` says so first)."""
        self.counters.inc("estop_waits")
        log.warning("robot server at %s is E-STOPPED: waiting for `gcr robot resume %s`", self.address, self.address)
        while True:
            if self.should_stop():
                raise EStopped(f"the robot server at {self.address} is e-stopped and this process is stopping")
            if not self.client.status().get("estopped"):
                log.warning("robot server at %s resumed", self.address)
                return
            time.sleep(self.cfg.estop_poll_s)

    # --- internals ----------------------------------------------------------------------------
    def _call(self, kind: str, body: dict, *, what: str, timeout: float | None = None) -> dict:
        while True:
            reply = self.client.request(kind, body, what=what, timeout=timeout)
            if not reply.get("estopped"):
                return reply
            if self.cfg.on_estop == "raise":
                raise EStopped(
                    f"the robot server at {self.address} is e-stopped: nothing moved{what}. Resume with "
                    f"`gcr robot resume {self.address}` (or env.resume()), then call {kind} again; the "
                    "episode so far is intact"
                )
            self.wait_resume()

    def _take(self, reply: dict) -> dict:
        try:
            raw = reply["obs"]
            obs = {
                "images": {c: np.array(raw["images"][c]) for c in self.cameras},
                "proprio": np.array(raw["proprio"], dtype=np.float32),
                "privileged": np.array(raw["privileged"], dtype=np.float32),
            }
        except (KeyError, TypeError) as e:
            raise RobotError(f"the robot server at {self.address} sent an observation without {e}") from None
        ee = reply.get("ee_pos")
        self._ee_pos = None if ee is None else np.asarray(ee, dtype=np.float64)
        self._last_obs = obs
        return obs

    def _info(self, reply: dict, *, late: bool) -> dict:
        sim = reply.get("success")
        sim = None if sim is None else bool(sim)
        return {
            "success": bool(sim),
            "t": self._t,
            "sim_success": sim,
            "late": late,
            "safety": {
                **self.safety.counters.snapshot(),
                "late": self.counters["late"],
                "estop_waits": self.counters["estop_waits"],
            },
        }

    @property
    def t(self) -> int:
        return self._t

    def robot_status(self) -> dict:
        """Client-side counters for the actor's status: steps, resets, late answers, e-stop waits, clips."""
        return {**self.counters.snapshot(), **self.safety.counters.snapshot()}


def robot_dims(address: str, task: str, *, keys_dir: str | None = None, timeout_s: float = 3.0) -> dict[str, int]:
    """Action / proprio / privileged sizes from the robot server at ``address`` (a real arm's state
    sizes need not match the simulator's); a clear error now, when the run is created, if no server
    answers or it serves another task."""
    with Transport(keys_dir) as transport:
        client = RobotClient(address, timeout_s=timeout_s, transport=transport)
        try:
            spec = RobotSpec.from_dict(client.request("describe"))
        finally:
            client.close()
    if spec.task != task:
        raise GcrError(f"the robot server at {address} serves task {spec.task!r}, but this run trains {task!r}")
    return {"action": len(spec.action_names), "proprio": spec.proprio_dim, "privileged": spec.privileged_dim}


def make_env(
    task: str,
    *,
    robot: str | None = None,
    image_size: int = 84,
    cameras: tuple[str, ...] = ("front", "wrist"),
    seed: int | None = None,
    episode_length: int | None = None,
    transport: Transport | None = None,
    should_stop: Callable[[], bool] | None = None,
    config: RobotClientConfig | None = None,
    render_size: int | None = None,
    crops: dict | None = None,
    geometry: str = "visual",
):
    """The actor's env: the in-process simulator (``robot=None``) or a robot server at ``robot``.

    ``render_size`` / ``crops`` (:mod:`gcr.envs.crop`) and ``geometry`` apply to the simulator; a robot server crops
    its own cameras, so a run with ``env.robot`` refuses them (``TrainConfig.validate``)."""
    if robot is None:
        from gcr.envs import make

        return make(
            task,
            image_size=image_size,
            cameras=cameras,
            seed=seed,
            episode_length=episode_length,
            render_size=render_size,
            crops=crops or {},
            geometry=geometry,
        )
    return RobotEnv(
        robot,
        task=task,
        image_size=image_size,
        cameras=tuple(cameras),
        seed=seed,
        episode_length=episode_length,
        transport=transport,
        should_stop=should_stop,
        config=config,
    )
