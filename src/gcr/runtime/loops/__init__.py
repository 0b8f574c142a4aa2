"""The roles as step loops: explicit state, ``step``-style methods, ``save``/``load``, no I/O of their own.

Each loop exchanges data through small interfaces (an env, a policy source, a transition sink,
a Φ labeller, a goal function) and is wired to them in one place per placement: the in-process
placement (:mod:`gcr.runtime.inprocess`) calls the loops on a schedule counted in env steps.
"""

from gcr.runtime.loops.actor import ActorLoop, Finished, sim_goal
from gcr.runtime.loops.learner import LearnerLoop, load_demo_side
from gcr.runtime.loops.reward import PhiPredictor, RewardLoop

__all__ = ["ActorLoop", "Finished", "LearnerLoop", "PhiPredictor", "RewardLoop", "load_demo_side", "sim_goal"]
