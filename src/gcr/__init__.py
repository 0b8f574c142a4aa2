"""gcr: Goal-Contrastive Rewards for on-robot reinforcement learning.

Dense, self-correcting rewards learned from a few passive videos plus the agent's own failures.
"""

__version__ = "0.1.0"

from gcr.errors import GcrError  # noqa: E402

__all__ = ["GcrError", "__version__"]
