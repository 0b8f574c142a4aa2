"""The asynchronous runtime: gcr's five roles as supervised processes over :mod:`gcr.messaging`.

* :mod:`~gcr.runtime.roles` – actor, learner, reward learner, reward predictor, goal classifier.
* :mod:`~gcr.runtime.supervisor` – roles as subprocesses with a thread budget, restart on request.
* :mod:`~gcr.runtime.run` – one ``gcr train`` run: its folder, metrics, progress and stop.
* :mod:`~gcr.runtime.cli` – `gcr train`, `serve`, `keys`, `report` and `eval`.

Metrics sinks (TensorBoard, Weights & Biases) are :mod:`gcr.loggers`; a human operator's
corrections during training (HIL-SERL style) come from :mod:`gcr.teleop.operator`.
"""

from gcr.runtime.supervisor import RoleContext, RoleExit, RoleSpec, Supervisor, thread_env

__all__ = ["RoleContext", "RoleExit", "RoleSpec", "Supervisor", "thread_env"]
