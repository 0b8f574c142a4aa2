"""Record operator demonstrations into the same HDF5 store as scripted collection (``gcr collect --teleop``).

Each control tick polls the device once, steps the task with the operator's action and keeps
the observation, at the task's control rate. The operator decides success:

* the success key at tick ``k`` marks the episode a success and ``step_success[t]`` (and the
  stored reward) for every ``t >= k``: from the press onwards; the episode then runs
  ``post_success_steps`` more ticks so it ends on goal frames;
* the simulator's own flag is kept beside it for comparison (``meta["sim_success"]``,
  ``meta["sim_step_success"]``) when the environment reports one;
* the e-stop key (or Ctrl-C) ends recording and discards the episode in progress; every
  episode written before it stays in the file;
* an episode that reaches the task's fixed length without the success key is stored as a
  failure (a useful negative for the reward).

Episodes have ``kind="teleop"``; a poll with no action holds the arm still (zero motion, the
gripper as it was).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from gcr.data.episode import Episode
from gcr.errors import GcrError
from gcr.teleop.base import TeleopDevice, TeleopState


@dataclass
class RecordConfig:
    episodes: int = 10
    #: Episode i resets the task with seed + i.
    seed: int = 0
    #: Ticks recorded after the operator's success key (None: run to the task's fixed length).
    post_success_steps: int | None = 10
    #: Wait for each tick of the control rate; off replays a scripted device as fast as possible.
    realtime: bool = True
    #: Control rate in Hz; None: the task's own (``env.control_hz``).
    hz: float | None = None


def _hold(action_dim: int, last: np.ndarray | None) -> np.ndarray:
    a = np.zeros(action_dim, np.float32)
    if last is not None:
        a[-1] = last[-1]  # keep the gripper where it was
    return a


def record_episode(
    env,
    device: TeleopDevice,
    seed: int,
    cfg: RecordConfig,
    on_step: Callable[[dict, TeleopState, int], None] | None = None,
) -> tuple[Episode | None, dict]:
    """One operator episode; ``(None, info)`` when the operator stopped it (info says why)."""
    obs, info = env.reset(seed=seed)
    dim = env.task.action_dim
    cams = list(obs["images"])
    frames = {c: [obs["images"][c]] for c in cams}
    proprio, privileged = [obs["proprio"]], [obs["privileged"]]
    actions: list[np.ndarray] = []
    sim_flags: list[bool | None] = []
    intervening = 0
    marked: int | None = None
    late = 0
    period = 1.0 / (cfg.hz or env.control_hz)
    next_tick = time.monotonic()
    last = None
    if on_step is not None:
        on_step(obs, TeleopState(), -1)
    for t in range(env.episode_length):
        state = device.poll()
        if state.stop:
            return None, {"stopped": True, "step": t}
        if state.success and marked is None:
            marked = t
        if state.action is None:
            action = _hold(dim, last)
        else:
            action = np.asarray(state.action, np.float32)
            if action.shape != (dim,):
                raise GcrError(
                    f"the teleop device gave an action of shape {action.shape}, task {env.task.name!r} "
                    f"takes ({dim},) [{', '.join(env.task.action_names)}]: open the device with "
                    "action_names=task.action_names"
                )
            action = np.clip(action, -1.0, 1.0)
        last = action
        intervening += int(state.intervening)
        obs, _, terminated, truncated, info = env.step(action)
        for c in cams:
            frames[c].append(obs["images"][c])
        proprio.append(obs["proprio"])
        privileged.append(obs["privileged"])
        actions.append(action)
        sim_flags.append(None if info.get("success") is None else bool(info["success"]))
        if on_step is not None:
            on_step(obs, state, t)
        if terminated or truncated:
            break
        if marked is not None and cfg.post_success_steps is not None and t - marked >= cfg.post_success_steps:
            break
        if cfg.realtime:
            next_tick += period
            wait = next_tick - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            else:
                late += 1
                next_tick = time.monotonic()  # do not rush to catch up: the operator sees real time
    n = len(actions)
    step_success = np.zeros(n, bool)
    if marked is not None:
        step_success[marked:] = True
    meta = {
        "seed": seed,
        "device": type(device).__name__,
        "operator_success_step": -1 if marked is None else marked,
        "intervening_steps": intervening,
        "late_steps": late,
    }
    if all(f is not None for f in sim_flags):
        sim = np.asarray(sim_flags, bool)
        meta["sim_success"] = bool(sim.any())
        meta["sim_first_success_step"] = int(np.argmax(sim)) if sim.any() else -1
        meta["sim_step_success"] = sim.astype(np.uint8).tolist()
    ep = Episode(
        images={c: np.stack(v) for c, v in frames.items()},
        task=env.task.name,
        embodiment=getattr(env.config, "embodiment", "panda"),
        kind="teleop",
        success=marked is not None,
        proprio=np.stack(proprio),
        privileged=np.stack(privileged),
        actions=np.stack(actions),
        rewards=step_success.astype(np.float32),
        step_success=step_success,
        control_hz=1.0 / period,
        meta=meta,
    )
    return ep, {"stopped": False, "late_steps": late}


def record_demos(
    env,
    device: TeleopDevice,
    writer,
    cfg: RecordConfig | None = None,
    on_step: Callable[[dict, TeleopState, int], None] | None = None,
    log: Callable[[str], None] = print,
) -> dict:
    """Record ``cfg.episodes`` operator episodes into ``writer`` (a DatasetWriter); returns a summary."""
    cfg = cfg or RecordConfig()
    st = {"episodes": 0, "success": 0, "sim_success": 0, "steps": 0, "late_steps": 0}
    stopped = interrupted = False
    t0 = time.time()
    try:
        for i in range(cfg.episodes):
            ep, info = record_episode(env, device, cfg.seed + i, cfg, on_step)
            if ep is None:
                stopped = True
                log(
                    f"e-stop at step {info['step']} of episode {i + 1}: discarded it, kept the {st['episodes']} "
                    f"episode(s) already written to {writer.path}"
                )
                break
            name = writer.add(ep)
            st["episodes"] += 1
            st["success"] += int(ep.success)
            st["sim_success"] += int(bool(ep.meta.get("sim_success")))
            st["steps"] += ep.num_steps
            st["late_steps"] += info["late_steps"]
            sim = (
                f", simulator: {'success' if ep.meta['sim_success'] else 'failure'}" if "sim_success" in ep.meta else ""
            )
            late = (
                f"; {info['late_steps']} ticks late (the task steps slower than its control rate)"
                if info["late_steps"]
                else ""
            )
            log(
                f"episode {i + 1}/{cfg.episodes} -> {name}: {ep.num_steps} steps, operator: "
                f"{'success' if ep.success else 'failure'}{sim}{late}"
            )
    except KeyboardInterrupt:
        interrupted = True
        log(f"interrupted: discarded the episode in progress, kept the {st['episodes']} episode(s) written")
    seconds = time.time() - t0
    return {
        "out": str(writer.path),
        "task": env.task.name,
        "per_kind": {"teleop": st},
        "episodes": st["episodes"],
        "steps": st["steps"],
        "seconds": seconds,
        "steps_per_s": st["steps"] / seconds if seconds else 0.0,
        "stopped": stopped,
        "interrupted": interrupted,
    }


class Viewer:
    """Shows the cameras in one OpenCV window while recording; turns itself off where there is no GUI."""

    def __init__(self, scale: int = 4, title: str = "gcr teleop"):
        self.scale, self.title, self.ok = scale, title, True

    def __call__(self, obs: dict, state: TeleopState, t: int) -> None:
        if not self.ok or not obs.get("images"):
            return
        try:
            import cv2

            img = np.concatenate(list(obs["images"].values()), axis=1)
            img = cv2.resize(img, None, fx=self.scale, fy=self.scale, interpolation=cv2.INTER_NEAREST)
            cv2.imshow(self.title, cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
            cv2.waitKey(1)
        except Exception as e:  # noqa: BLE001 - a missing GUI must not end the recording
            self.ok = False
            print(f"gcr: no camera window ({str(e).splitlines()[0][:120]}); recording goes on without one")

    def close(self) -> None:
        if self.ok:
            try:
                import cv2

                cv2.destroyWindow(self.title)
            except Exception:  # noqa: BLE001
                pass


def collect_teleop(
    device: str | TeleopDevice,
    out: str,
    task: str,
    env_config=None,
    cfg: RecordConfig | None = None,
    overwrite: bool = False,
    append: bool = False,
    view: bool = True,
    device_options: dict | None = None,
) -> dict:
    """``gcr collect --teleop``: open the task and the device, record, close both; returns the summary."""
    from gcr.data.collect import env_args
    from gcr.data.hdf5 import DatasetWriter, check_output
    from gcr.envs import make
    from gcr.teleop import open_device

    check_output(out, overwrite, append)
    env = make(task, env_config)
    viewer = Viewer() if view else None
    dev = None
    try:
        dev = (
            open_device(device, action_names=env.task.action_names, **(device_options or {}))
            if isinstance(device, str)
            else device
        )
        with DatasetWriter(out, task=task, env_args=env_args(env), overwrite=overwrite, append=append) as writer:
            return record_demos(env, dev, writer, cfg, on_step=viewer)
    finally:
        if viewer is not None:
            viewer.close()
        if dev is not None:
            dev.close()
        env.close()
