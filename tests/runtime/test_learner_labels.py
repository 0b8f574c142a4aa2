"""The learner's Φ bookkeeping: what it asks the predictor for, in which order, and the staleness bound."""

import numpy as np

from gcr.experiments.train import LearnerSection
from gcr.runtime.roles.learner import LabelTable, Learner


class FakeBuffer:
    def __init__(self):
        self.phi = {}

    def set_phi(self, ids, values):
        for i, v in zip(np.asarray(ids).tolist(), np.asarray(values).tolist()):
            self.phi[i] = v
        return len(ids)


class FakeSender:
    def __init__(self):
        self.sent = []

    def send(self, body, **kw):
        self.sent.append(body)


class FakeValues:
    def __init__(self, items):
        self.items = items

    def recv_many(self, n, timeout=0):
        out, self.items = self.items[:n], self.items[n:]
        return out


class Delivery:
    def __init__(self, body):
        self.body = body


def _learner(capacity=8, **section):
    lr = Learner.__new__(Learner)  # just the bookkeeping, no processes or sockets
    lr.lcfg = LearnerSection(**{"phi_batch": 3, "phi_inflight": 100, "phi_max_lag": 2, **section})
    lr.labels = LabelTable(capacity, (4, 4, 3))
    lr.demo_labels, lr.buffer, lr.frames_tx = None, FakeBuffer(), FakeSender()
    lr.versions, lr.phi_discarded, lr.phi_requests, lr.phi_answers, lr.phi_latency_ms = [], 0, 0, 0, []
    lr.phi_rejected = 0
    lr.used_lag, lr.phi_waits = [], 0
    for fid in range(capacity + 2):  # ids 0, 1 were overwritten by 8, 9
        lr.labels.new_frame(fid, np.full((4, 4, 3), fid, np.uint8))
    return lr


def _answer(lr, ids, version, phi=0.5):
    lr.values_rx = FakeValues([Delivery({"buf": "online", "ids": np.array(ids), "phi": np.full(len(ids), phi, np.float32),
                                         "version": version})])
    lr.apply_values()


def test_new_frames_first_newest_first_then_oldest_labels():
    lr = _learner()
    lr.request_phi()
    lr.request_phi()
    # Before the predictor's first answer (it waits for a reward checkpoint) one request at a time,
    # not hundreds piling up in the outbox.
    assert [b["ids"].tolist() for b in lr.frames_tx.sent] == [[7, 8, 9]]
    _answer(lr, [7, 8, 9], version=10)
    lr.request_phi()
    asked = [b["ids"].tolist() for b in lr.frames_tx.sent]
    assert asked == [[7, 8, 9], [4, 5, 6], [2, 3]]  # live frames only, newest first, in id order per request
    assert all((b["frames"][:, 0, 0, 0] == b["ids"]).all() for b in lr.frames_tx.sent)  # the right pixels
    lr.request_phi()
    assert len(lr.frames_tx.sent) == 3  # nothing asked twice while in flight
    _answer(lr, [2, 3, 4, 5, 6, 7, 8, 9], version=10)
    _answer(lr, [8, 9], version=11)
    assert lr.buffer.phi[2] == 0.5 and lr.phi_stats()["phi_labelled_frac"] == 1.0
    lr.frames_tx.sent.clear()
    lr.request_phi()  # everything labelled: refresh what version 10 labelled, oldest label first
    assert [b["ids"].tolist() for b in lr.frames_tx.sent] == [[2, 3, 4], [5, 6, 7]]
    assert lr.phi_stats()["phi_lag_max"] == 1


def test_labels_too_many_checkpoints_old_are_discarded_and_an_old_answer_never_overwrites_a_newer_one():
    lr = _learner(phi_max_lag=2)
    _answer(lr, [2, 3], version=1)
    _answer(lr, [4], version=2)
    _answer(lr, [5], version=3)
    assert lr.phi_discarded == 0
    _answer(lr, [6], version=4)  # now version 1 is 3 checkpoints behind: its labels go
    assert lr.phi_discarded == 2 and np.isnan(lr.buffer.phi[2]) and np.isnan(lr.buffer.phi[3])
    assert lr.labels.version[4] == 2 and lr.phi_stats()["phi_lag_max"] == 2
    _answer(lr, [6], version=3, phi=0.9)  # a late answer computed with an older checkpoint
    assert lr.labels.version[6] == 4 and lr.labels.phi[6] == 0.5
    _answer(lr, [0, 1], version=5)  # ids whose slots were overwritten are ignored
    assert 0 not in lr.buffer.phi and 1 not in lr.buffer.phi
