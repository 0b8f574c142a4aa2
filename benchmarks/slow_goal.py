"""A goal classifier that takes ``delay_s`` (default 1 s) per call, then answers with the simulator's flag.

The stand-in for a foundation-model classifier in the runtime benchmark: does a slow classifier
slow the actor? (It must not: the actor queues queries and goes on.)

    python benchmarks/runtime.py --minutes 2 --out-name runtime_slow_goal \\
        --set 'goal.classifier="'$PWD'/benchmarks/slow_goal.py:SlowSimSuccess"'
"""

from __future__ import annotations

import time

from gcr.goals.base import SimSuccess


class SlowSimSuccess(SimSuccess):
    def setup(self, task: str, delay_s: float = 1.0, **_) -> None:
        self.delay_s = float(delay_s)

    def classify(self, steps):
        time.sleep(self.delay_s)
        return super().classify(steps)
