"""Online Φ labelling: request order, the staleness bound and relabelling, with a fake predictor."""

import numpy as np

from gcr.reward.labelling import LabelTable, PhiLabeller


class FakeStore:
    """A buffer's side of the labels: what set_phi received, and frames by id for tables without their own."""

    def __init__(self):
        self.phi = {}

    def set_phi(self, ids, values):
        for i, v in zip(np.asarray(ids).tolist(), np.asarray(values).tolist()):
            self.phi[i] = v
        return len(ids)

    def frames(self, ids, camera):
        return np.stack([np.full((2, 2, 3), i, np.uint8) for i in ids])


def _labeller(capacity=8, frames=True, **kw):
    table = LabelTable(capacity, (4, 4, 3) if frames else None)
    for fid in range(capacity + 2):  # ids 0, 1 were overwritten by 8, 9
        table.new_frame(fid, np.full((4, 4, 3), fid, np.uint8))
    store = FakeStore()
    lab = PhiLabeller({"online": (table, store)}, **{"batch": 3, "inflight": 100, "max_lag": 2, **kw})
    return lab, table, store


def _asked(lab, now=1.0):
    return [r["ids"].tolist() for r in lab.next_requests(now)]


def _answer(lab, ids, version, phi=0.5, buf="online"):
    lab.apply([{"buf": buf, "ids": np.array(ids), "phi": np.full(len(ids), phi, np.float32), "version": version}])


def test_new_frames_first_newest_first_then_oldest_labels():
    lab, table, store = _labeller()
    # Before the predictor's first answer (it waits for a reward checkpoint) one request at a time.
    assert _asked(lab) == [[7, 8, 9]] and _asked(lab) == []
    _answer(lab, [7, 8, 9], version=10)
    reqs = list(lab.next_requests(1.0))
    assert [r["ids"].tolist() for r in reqs] == [[4, 5, 6], [2, 3]]  # live frames only, newest first
    assert all((r["frames"][:, 0, 0, 0] == r["ids"]).all() for r in reqs) and all(r["buf"] == "online" for r in reqs)
    assert _asked(lab) == []  # nothing asked twice while in flight
    _answer(lab, [2, 3, 4, 5, 6], version=10)
    _answer(lab, [8, 9], version=11)
    assert store.phi[2] == 0.5 and lab.stats()["phi_labelled_frac"] == 1.0 and lab.requests == 3
    # Everything labelled: refresh what version 10 labelled, oldest label first, then lowest id.
    assert _asked(lab) == [[2, 3, 4], [5, 6, 7]]
    assert lab.stats()["phi_lag_max"] == 1


def test_inflight_budget_and_request_timeout():
    lab, table, _ = _labeller(capacity=8, inflight=4, batch=2, request_timeout_s=5.0)
    lab.versions = [1]  # the predictor has answered before
    assert _asked(lab, now=100.0) == [[8, 9], [6, 7]]  # 4 frames out: the budget is spent
    assert _asked(lab, now=104.0) == []
    assert _asked(lab, now=106.0) == [[8, 9], [6, 7]]  # unanswered for 5 s: asked again


def test_a_request_that_never_left_is_asked_again_at_once_not_after_the_timeout():
    lab, table, _ = _labeller(capacity=8, inflight=4, batch=2, request_timeout_s=5.0)
    lab.versions = [1]
    first, second = lab.next_requests(100.0)
    lab.unsent(second)  # the channel to the predictor was full
    assert _asked(lab, now=100.5) == [[6, 7]] and lab.requests == 2
    assert first["ids"].tolist() == [8, 9] and _asked(lab, now=100.6) == []


def test_labels_more_than_k_versions_old_are_discarded_and_an_old_answer_never_overwrites_a_newer_one():
    lab, table, store = _labeller(max_lag=2)
    _answer(lab, [2, 3], version=1)
    _answer(lab, [4], version=2)
    _answer(lab, [5], version=3)
    assert lab.discarded == 0
    _answer(lab, [6], version=4)  # now version 1 is 3 checkpoints behind: its labels go
    assert lab.discarded == 2 and np.isnan(store.phi[2]) and np.isnan(store.phi[3])
    assert table.version[2] == -1 and table.version[4] == 2 and lab.stats()["phi_lag_max"] == 2
    # No stored label is older than K versions behind the newest.
    assert lab.lag(table.version[table.version >= 0]).max() <= 2
    _answer(lab, [6], version=3, phi=0.9)  # a late answer computed with an older checkpoint
    assert table.version[6] == 4 and table.phi[6] == 0.5
    _answer(lab, [0, 1], version=5)  # ids whose slots were overwritten are ignored
    assert 0 not in store.phi and 1 not in store.phi


def test_after_a_new_checkpoint_discarded_labels_are_asked_first_and_relabelled():
    lab, table, store = _labeller(max_lag=1, batch=4)
    lab.versions = [1]
    for ids in _asked(lab):
        _answer(lab, ids, version=1)
    assert (table.version[table.slot_id >= 0] == 1).all()
    _answer(lab, [9], version=2)  # a new checkpoint: version-1 labels are 1 behind, still allowed
    assert lab.discarded == 0 and _asked(lab) == [[2, 3, 4, 5], [6, 7, 8]]
    _answer(lab, [9], version=3)  # version 1 is now 2 behind: dropped, so those frames count as new
    assert lab.discarded == 7 and np.isnan(store.phi[2])
    table.inflight[:] = 0.0
    assert _asked(lab) == [[5, 6, 7, 8], [2, 3, 4]]  # unlabelled first, newest first
    _answer(lab, [2, 3, 4, 5, 6, 7, 8], version=3, phi=0.75)
    assert store.phi[2] == 0.75 and lab.stats()["phi_labelled_frac"] == 1.0 and lab.stats()["phi_lag_max"] == 0


def test_labels_of_the_wrong_shape_are_rejected_and_a_table_without_frames_reads_the_store():
    lab, table, store = _labeller(frames=False)
    [req] = list(lab.next_requests(1.0))
    assert req["frames"].shape == (3, 2, 2, 3) and (req["frames"][:, 0, 0, 0] == [7, 8, 9]).all()
    lab.apply([{"buf": "online", "ids": np.array([7, 8, 9]), "phi": np.zeros((3, 2), np.float32), "version": 1}])
    assert lab.rejected == 1 and not store.phi and lab.answers == 0
    _answer(lab, [7], version=1, buf="demo")  # a table this learner does not have: ignored
    assert not store.phi


def test_used_lag_counts_demo_rows_from_the_demo_table():
    lab, table, store = _labeller()
    demo_table, demo_store = LabelTable(4, (4, 4, 3)), FakeStore()
    for i in range(4):
        demo_table.new_frame(i, None)
    lab.tables["demo"] = (demo_table, demo_store)
    _answer(lab, [2, 3], version=1)
    _answer(lab, [0, 1], version=1, buf="demo")
    _answer(lab, [4], version=2)
    _answer(lab, [2, 3], version=2)
    # online ids 2, 3 are at version 2 (lag 0); demo ids 0, 1 at version 1 (lag 1)
    lab.note_used(np.array([2, 3, 0, 1]), demo=np.array([False, False, True, True]))
    assert lab.stats()["phi_used_lag_mean"] == 0.5 and demo_store.phi[0] == 0.5


def test_label_table_round_trips_through_npz(tmp_path):
    _, table, store = _labeller()
    table.phi[3], table.version[3] = 0.25, 7
    np.savez(tmp_path / "labels.npz", **table.arrays())
    back = LabelTable.load(tmp_path / "labels.npz", table.capacity)
    for k, v in table.arrays().items():
        np.testing.assert_array_equal(back.arrays()[k], v)
    fresh = LabelTable(table.capacity, (4, 4, 3))
    fresh.slot_id[:] = table.slot_id
    fresh.restore_labels(tmp_path / "labels.npz", store)
    assert fresh.version[3] == 7 and store.phi[3] == 0.25
