"""A slow goal classifier behind the real request/reply path and the actor's GoalClient.

The actor waits ``goal_timeout_s`` per request and re-sends the batch when no reply comes. A
plug-in slower than that must still label every step: it remembers answers, so a re-sent batch
is answered at once instead of being recomputed forever; and the actor halves a batch that timed
out, so a plug-in that remembers nothing gets there too.
"""

import logging
import time

import numpy as np

from gcr.goals.base import describe, load_classifier
from gcr.messaging import ReplyServer
from gcr.messaging.transport import Transport
from gcr.runtime.roles.actor import GoalClient


def labels_through_goal_client(handle, queries: list[dict], wait_s: float = 30.0, first_alone: bool = False):
    """Submit ``queries`` through the actor's GoalClient (0.3 s timeout) to a ReplyServer running
    ``handle`` (``first_alone``: the first one, answered, before the rest); returns the labels that
    came back within ``wait_s`` and the client (its counters)."""
    transport = Transport()
    try:
        with ReplyServer("tcp://127.0.0.1:0", handle, transport=transport) as srv:
            client = GoalClient(
                srv.address, transport, timeout=0.3, max_pending=100, log=logging.getLogger("test.goal")
            )
            try:
                labels, deadline = [], time.monotonic() + wait_s
                for t, q in enumerate(queries):
                    client.submit(t, q)
                    while first_alone and t == 0 and not labels and time.monotonic() < deadline:
                        labels += client.results()
                        time.sleep(0.01)
                while len(labels) < len(queries) and time.monotonic() < deadline:
                    labels += client.results()
                    time.sleep(0.05)
            finally:
                client.close()
    finally:
        transport.close(timeout=2.0)
    return labels, client


def test_slow_vlm_labels_every_step_despite_actor_timeouts(stub):
    stub.slow_s = 0.12  # per step: a batch of 6 takes ~0.7 s, the actor waits only 0.3 s
    clf = load_classifier("vlm", "kettle", {"url": stub.url("slow"), "timeout_s": 2, "max_calls_per_s": 0})

    def handle(msg):  # what GoalClassifierRole.handle does
        return describe(clf) if msg.kind == "describe" else {"success": clf.classify(msg.body["steps"])}

    rng = np.random.default_rng(0)
    queries = [
        {
            "obs": {
                "images": {"front": rng.integers(0, 255, (16, 16, 3), dtype=np.uint8)},
                "proprio": np.zeros(2, np.float32),
            },
            "sim_success": None,
            "episode": 0,
            "t": t,
        }
        for t in range(6)
    ]
    labels, client = labels_through_goal_client(handle, queries, wait_s=20)
    assert sorted(labels) == [(t, True) for t in range(6)]
    assert client.counters["timeouts"] >= 1  # the first batch did miss the deadline
    assert clf.stats()["cached"] >= 1 and clf.stats()["calls"] <= 6 + 2  # repeats came from memory


def test_a_slow_classifier_that_remembers_nothing_still_labels_every_step():
    calls = []

    def handle(msg):
        if msg.kind == "describe":
            return {"name": "slow", "cameras": [], "needs_sim_success": True}
        steps = msg.body["steps"]
        calls.append(len(steps))
        time.sleep(0.05 * len(steps))  # 50 ms a step: 16 steps take 0.8 s, the actor waits 0.3 s
        return {"success": [bool(s["sim_success"]) for s in steps]}

    queries = [
        {"obs": {"images": {}, "proprio": np.zeros(2, np.float32)}, "sim_success": t % 2 == 0, "episode": 0, "t": t}
        for t in range(16)
    ]
    labels, client = labels_through_goal_client(handle, queries)
    assert sorted(labels) == [(t, t % 2 == 0) for t in range(16)]
    assert client.counters["timeouts"] >= 1 and calls[0] == 16 and min(calls) < 16 and client.batch < 16


def test_a_classifier_with_a_fixed_cost_per_call_gets_larger_batches():
    """A model (or a hosted API) that takes the same time for one step as for many: after a quick
    answer the actor doubles the batch, so labels keep up with the robot."""
    calls = []

    def handle(msg):
        if msg.kind == "describe":
            return {"name": "fixed", "cameras": [], "needs_sim_success": True}
        calls.append(len(msg.body["steps"]))
        time.sleep(0.1)  # whatever the batch: a third of the 0.3 s timeout
        return {"success": [bool(s["sim_success"]) for s in msg.body["steps"]]}

    queries = [
        {"obs": {"images": {}, "proprio": np.zeros(2, np.float32)}, "sim_success": True, "episode": 0, "t": t}
        for t in range(100)
    ]
    t0 = time.monotonic()
    labels, client = labels_through_goal_client(handle, queries, first_alone=True)
    assert len(labels) == 100 and client.counters["timeouts"] == 0
    assert calls[0] == 1 and len(calls) <= 10 and max(calls) >= 32  # not 99 more calls of one step each
    assert time.monotonic() - t0 < 5
