"""The goal-classifier role: serves the run's goal classifier (:mod:`gcr.goals.base`) over request/reply.

The actor asks it about steps in batches and never waits for it (:class:`gcr.runtime.roles.actor.GoalClient`).
The plug-in interface lives in :mod:`gcr.goals.base`; its names are importable from here too, as plug-ins
written against older gcr import them.
"""

from __future__ import annotations

import time

from gcr.errors import GcrError
from gcr.goals.base import GoalClassifier, SimSuccess, check_classifier, describe, load_classifier
from gcr.messaging.reqrep import ReplyServer
from gcr.runtime.roles.common import RoleBase

__all__ = [
    "GoalClassifier",
    "GoalClassifierRole",
    "SimSuccess",
    "check_classifier",
    "describe",
    "load_classifier",
    "run",
]


class GoalClassifierRole(RoleBase):
    def __init__(self, ctx, run_dir, addresses=None):
        super().__init__(ctx, "goal_classifier", run_dir, addresses)
        self.clf = load_classifier(self.cfg.goal.classifier, self.cfg.task, self.cfg.goal.options)
        self.queries = self.positives = 0
        self.busy_s = 0.0
        self.server = ReplyServer(
            self.address("goal_classifier", bind=True), self.handle, name="goal-classifier", transport=self.transport
        )

    def handle(self, msg):
        if msg.kind == "describe":
            return describe(self.clf)
        if msg.kind != "classify":
            raise GcrError(f"unknown request {msg.kind!r} (expected describe or classify)")
        steps = msg.body.get("steps") if isinstance(msg.body, dict) else None
        if not isinstance(steps, list):
            raise GcrError("a classify request carries {'steps': [query, ...]}")
        t0 = time.perf_counter()
        labels = [bool(x) for x in self.clf.classify(steps)]
        self.busy_s += time.perf_counter() - t0
        if len(labels) != len(steps):
            raise GcrError(f"the goal classifier returned {len(labels)} labels for {len(steps)} queries")
        self.queries += len(steps)
        self.positives += sum(labels)
        return {"success": labels}

    def run(self) -> int:
        self.set_status(phase="serving", classifier=describe(self.clf)["name"])
        try:
            while not self.ctx.wait(0.5):
                self.set_status(
                    queries=self.queries,
                    positives=self.positives,
                    ms_per_query=1000 * self.busy_s / max(1, self.queries),
                    rejected=self.server.counters["rejected"],
                    handler_errors=self.server.counters["handler_errors"],
                    **({"classifier_stats": self.clf.stats()} if hasattr(self.clf, "stats") else {}),
                )
        finally:
            self.close(self.server)
        return 0


def run(ctx, run_dir: str, addresses: dict | None = None) -> int:
    return GoalClassifierRole(ctx, run_dir, addresses).run()
