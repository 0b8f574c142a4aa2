"""Roll out scripted policies and write the episodes to one HDF5 store.

Episodes are written one at a time, so Ctrl-C keeps everything finished so far. An episode
*succeeded* when the goal condition held at any step (its sparse return is > 0), the paper's
definition of a failed episode being one with zero return.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import numpy as np

from gcr.data.episode import Episode
from gcr.envs import EnvConfig, GcrEnv, make
from gcr.envs.experts import ScriptedPolicy


@dataclass
class CollectConfig:
    task: str = "pick_cube"
    expert: int = 10
    near_miss: int = 0
    random: int = 0
    seed: int = 0
    #: End a successful episode once success has held this many more steps (robomimic-style
    #: demos; a success lost on the way, such as a dropped object, restarts the count); None keeps
    #: the full fixed-length episode.
    post_success_steps: int | None = 10
    #: End a scripted failure once the arm has rested this long at its final pose.
    rest_steps: int = 10
    action_noise: float = 0.1
    env: EnvConfig = field(default_factory=EnvConfig)


def rollout(env: GcrEnv, policy: ScriptedPolicy, seed: int, cfg: CollectConfig) -> Episode:
    rng = np.random.default_rng([seed, ("expert", "near_miss", "random").index(policy.kind)])
    obs, info = env.reset(seed=seed)
    policy.reset(env, rng)
    frames = {c: [obs["images"][c]] for c in env.config.cameras}
    proprio, privileged = [obs["proprio"]], [obs["privileged"]]
    actions, rewards, step_success = [], [], []
    first_success, held = None, 0
    for t in range(env.episode_length):
        action = policy.act(env).astype(np.float32)
        obs, reward, terminated, truncated, info = env.step(action)
        for c in frames:
            frames[c].append(obs["images"][c])
        proprio.append(obs["proprio"])
        privileged.append(obs["privileged"])
        actions.append(action)
        rewards.append(reward)
        step_success.append(info["success"])
        if info["success"] and first_success is None:
            first_success = t
        held = held + 1 if info["success"] else 0
        if terminated or truncated:
            break
        if cfg.post_success_steps is not None and held > cfg.post_success_steps:
            break
        if first_success is None and policy.kind == "near_miss" and policy.resting >= cfg.rest_steps:
            break
    # Success at the last step too: an episode that succeeded and then lost it (a dropped cube)
    # still counts as a success, but its last frames are no goal images.
    meta = {
        "seed": seed,
        "policy": policy.kind,
        "first_success_step": -1 if first_success is None else first_success,
        "final_success": bool(step_success and step_success[-1]),
    }
    if policy.mode:
        meta["near_miss_mode"] = policy.mode
    return Episode(
        images={c: np.stack(v) for c, v in frames.items()},
        task=env.task.name,
        embodiment=env.config.embodiment,
        kind=policy.kind,
        success=first_success is not None,
        proprio=np.stack(proprio),
        privileged=np.stack(privileged),
        actions=np.stack(actions),
        rewards=np.asarray(rewards, dtype=np.float32),
        step_success=np.asarray(step_success, dtype=bool),
        control_hz=env.control_hz,
        meta=meta,
    )


def env_args(env: GcrEnv) -> dict:
    """robomimic-style ``env_args``: enough to rebuild the environment that made the data."""
    cfg = asdict(env.config)
    cfg["cameras"] = list(cfg["cameras"])
    return {"env_name": env.task.name, "type": "gcr", "env_kwargs": cfg, "action_names": list(env.task.action_names)}


def collect(cfg: CollectConfig, out: str, overwrite: bool = False, append: bool = False, progress: bool = True) -> dict:
    """Collect ``expert``/``near_miss``/``random`` episodes into ``out``; returns a summary."""
    from gcr.data.hdf5 import DatasetWriter, check_output

    check_output(out, overwrite, append)
    env = make(cfg.task, cfg.env)
    plan = [(k, n) for k, n in (("expert", cfg.expert), ("near_miss", cfg.near_miss), ("random", cfg.random)) if n]
    total = sum(n for _, n in plan)
    stats = {k: {"episodes": 0, "success": 0, "lost": 0, "steps": 0} for k, _ in plan}
    interrupted = False
    t0 = time.time()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, desc=f"collect {cfg.task}", unit="ep")
    try:
        with DatasetWriter(out, task=cfg.task, env_args=env_args(env), overwrite=overwrite, append=append) as writer:
            seed = cfg.seed
            try:
                for kind, n in plan:
                    policy = ScriptedPolicy(cfg.task, kind, action_noise=cfg.action_noise)
                    for _ in range(n):
                        ep = rollout(env, policy, seed, cfg)
                        seed += 1
                        # Counted first: a Ctrl-C during add() is held until the episode is saved.
                        st = stats[kind]
                        st["episodes"] += 1
                        st["success"] += int(ep.success)
                        st["lost"] += int(ep.success and not ep.meta["final_success"])
                        st["steps"] += ep.num_steps
                        writer.add(ep)
                        if bar is not None:
                            bar.update(1)
                            bar.set_postfix({k: f"{v['success']}/{v['episodes']}" for k, v in stats.items()})
            except KeyboardInterrupt:
                interrupted = True
    finally:
        if bar is not None:
            bar.close()
        env.close()
    seconds = time.time() - t0
    steps = sum(v["steps"] for v in stats.values())
    return {
        "out": str(out),
        "task": cfg.task,
        "per_kind": stats,
        "episodes": sum(v["episodes"] for v in stats.values()),
        "steps": steps,
        "seconds": seconds,
        "steps_per_s": steps / seconds if seconds else 0.0,
        "interrupted": interrupted,
    }
