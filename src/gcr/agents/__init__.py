"""RL agents: SAC with a critic ensemble (state SAC, DrQ, RLPD) and the replay buffer they learn from.

    from gcr.agents import ObsSpec, SACConfig, SACAgent, ReplayBuffer
    spec = ObsSpec.from_env(env)                      # proprio + privileged object state
    agent = SACAgent(spec, SACConfig.preset("state"), seed=0)
    buffer = ReplayBuffer(spec, capacity=200_000)
    buffer.add(obs, action, reward, next_obs, terminated, truncated, success=info["success"])
    agent.update(buffer.sample(agent.sample_size))    # UTD 4: 4 critic steps + 1 actor step

Rewards are composed per batch from the stored sparse R and Φ labels (gcr.reward.shaping).
"""

from gcr.agents.config import PRESETS, ObsSpec, SACConfig, default_observation
from gcr.agents.networks import EnsembleCritic, TanhGaussianActor, random_shift
from gcr.agents.replay import NonFiniteTransitionWarning, ReplayBuffer
from gcr.agents.rlpd import MixedSampler, load_demonstrations
from gcr.agents.sac import NonFiniteBatchWarning, SACAgent

__all__ = [
    "PRESETS",
    "EnsembleCritic",
    "MixedSampler",
    "NonFiniteBatchWarning",
    "NonFiniteTransitionWarning",
    "ObsSpec",
    "ReplayBuffer",
    "SACAgent",
    "SACConfig",
    "TanhGaussianActor",
    "default_observation",
    "load_demonstrations",
    "random_shift",
]
