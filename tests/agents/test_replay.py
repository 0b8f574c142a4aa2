import threading

import numpy as np
import pytest

from gcr.agents import NonFiniteTransitionWarning, ObsSpec, ReplayBuffer
from gcr.errors import GcrError


def run_episode(buf, obs_factory, start: int, steps: int, stream=0, terminal=False):
    """Steps whose obs encodes a running counter: obs t has value start + t."""
    ids = []
    for t in range(steps):
        last = t == steps - 1
        ids.append(
            buf.add(
                obs_factory(buf.spec, start + t),
                np.full(buf.spec.action_dim, 0.5, np.float32),
                float(start + t),
                obs_factory(buf.spec, start + t + 1),
                terminated=last and terminal,
                truncated=last and not terminal,
                success=last,
                stream=stream,
            )
        )
    return ids


def assert_consistent(batch):
    """next_obs is obs + 1 in every key, and reward == obs value (as run_episode writes them)."""
    p, pn = batch["obs"]["proprio"][:, 0], batch["next_obs"]["proprio"][:, 0]
    np.testing.assert_array_equal(pn, p + 1)
    np.testing.assert_array_equal(batch["reward"], p)
    for cam, img in batch["obs"]["images"].items():
        np.testing.assert_array_equal(img[:, 0, 0, 0], p.astype(np.int64) % 256)
        np.testing.assert_array_equal(batch["next_obs"]["images"][cam][:, 0, 0, 0], (p + 1).astype(np.int64) % 256)


def test_frames_are_stored_once_and_next_obs_is_the_following_frame(pixel_spec, obs_factory):
    buf = ReplayBuffer(pixel_spec, capacity=100, seed=0)
    ids = run_episode(buf, obs_factory, 0, 10)
    assert buf.num_frames == 11 and len(buf) == 10  # T + 1 frames incl. the terminal one
    assert [i[0] for i in ids] == list(range(10)) and ids[-1][1] == 10
    b = buf.sample(64)
    assert b["obs"]["images"]["front"].dtype == np.uint8 and b["obs"]["images"]["front"].shape == (64, 20, 20, 3)
    assert b["action"].shape == (64, 3) and b["action"].dtype == np.float32
    assert b["reward"].dtype == np.float32 and b["terminated"].dtype == bool
    assert_consistent(b)
    # a second episode (after truncation) starts a fresh frame
    run_episode(buf, obs_factory, 100, 5)
    assert buf.num_frames == 17 and len(buf) == 15
    assert buf.bytes_per_transition(10) == pytest.approx(buf.frame_nbytes() * 1.1)


def test_terminal_and_truncation_masks(state_spec, obs_factory):
    buf = ReplayBuffer(state_spec, capacity=50, seed=0)
    run_episode(buf, obs_factory, 0, 4, terminal=True)
    run_episode(buf, obs_factory, 10, 4, terminal=False)
    b = buf.sample(500)
    last = np.isin(b["obs"]["proprio"][:, 0], [3, 13])
    np.testing.assert_array_equal(b["terminated"], b["obs"]["proprio"][:, 0] == 3)
    np.testing.assert_array_equal(b["truncated"], b["obs"]["proprio"][:, 0] == 13)
    np.testing.assert_array_equal(b["success"], last)


def test_ring_overwrites_oldest_and_stays_consistent(state_spec, obs_factory):
    buf = ReplayBuffer(state_spec, capacity=37, seed=1)
    for e in range(20):
        run_episode(buf, obs_factory, 1000 * e, 6)
    assert buf.num_frames == 37 and buf.total_added == 120
    b = buf.sample(2000)
    assert_consistent(b)
    assert b["obs"]["proprio"][:, 0].min() >= 1000 * 14  # only the newest episodes survive
    assert len(buf) <= 37 * 6 // 7 + 1


def test_streams_interleave_and_a_reset_without_done_starts_a_new_episode(state_spec, obs_factory):
    buf = ReplayBuffer(state_spec, capacity=200, seed=0)
    for t in range(5):  # two actors stepping in turn
        for s, base in ((0, 0), (1, 500)):
            buf.add(
                obs_factory(state_spec, base + t),
                np.zeros(4),
                base + t,
                obs_factory(state_spec, base + t + 1),
                False,
                t == 4,
                stream=s,
            )
    assert buf.num_frames == 12 and len(buf) == 10
    assert_consistent(buf.sample(300))
    buf.add(obs_factory(state_spec, 50), np.zeros(4), 50, obs_factory(state_spec, 51), False, False)
    buf.add(obs_factory(state_spec, 70), np.zeros(4), 70, obs_factory(state_spec, 71), False, False)  # no done, new obs
    assert buf.num_frames == 16
    assert_consistent(buf.sample(300))


def test_add_episode_and_phi_labels(state_spec, obs_factory):
    buf = ReplayBuffer(state_spec, capacity=30, seed=0)
    obs = obs_factory(state_spec, 0, batch=8)
    obs["proprio"][:, 0] = np.arange(8)
    ids = buf.add_episode(obs, np.zeros((7, 4)), np.arange(7), terminated=True)
    assert ids.tolist() == list(range(8))
    with pytest.raises(GcrError, match="no transition with"):
        buf.sample(4, require_phi=True)
    assert buf.set_phi(ids[:4], [0.1, 0.2, 0.3, 0.4]) == 4
    b = buf.sample(200, require_phi=True)
    assert set(b["obs"]["proprio"][:, 0]) == {0, 1, 2}  # transitions 0→1, 1→2, 2→3 are labelled at both ends
    np.testing.assert_allclose(b["phi_next"] - b["phi"], 0.1, atol=1e-6)
    assert buf.set_phi(4, [0.5, 0.6, 0.7, 0.8]) == 4  # a contiguous range by its start id
    assert len(buf.unlabelled_ids()) == 0
    b = buf.sample(200)
    assert np.isnan(b["phi"]).sum() == 0 and b["terminated"][b["obs"]["proprio"][:, 0] == 6].all()
    # labels for overwritten frames are dropped, not written into the new ones
    buf.add_episode(obs_factory(state_spec, 9, batch=30), np.zeros((29, 4)), np.zeros(29))
    assert buf.set_phi(ids, np.ones(8)) == 0 and not buf.alive(ids).any()
    assert len(buf.unlabelled_ids(limit=5)) == 5


def test_two_label_channels_per_frame(tmp_path, state_spec, obs_factory):
    """AIRL labels each frame with (g, h): both must be known before a transition is sampled."""
    buf = ReplayBuffer(state_spec, capacity=30, seed=0, phi_dim=2)
    ids = buf.add_episode(obs_factory(state_spec, 0, batch=5), np.zeros((4, 4)), np.zeros(4))
    assert buf.set_phi(ids[:3], np.arange(6).reshape(3, 2)) == 3
    buf.set_phi(ids[3:4], [[np.nan, 1.0]])  # half a label is no label
    b = buf.sample(100, require_phi=True)
    assert b["phi"].shape == (100, 2) and set(b["ids"].tolist()) == {0, 1}
    np.testing.assert_array_equal(b["phi_next"][b["ids"] == 0], [[2, 3]] * int((b["ids"] == 0).sum()))
    assert buf.unlabelled_ids().tolist() == [4, 3]
    with pytest.raises(GcrError, match="one value"):
        buf.set_phi(ids[:3], np.zeros(3))
    buf.save(tmp_path / "r.h5")
    again = ReplayBuffer.load(tmp_path / "r.h5")
    assert again.phi_dim == 2 and again.sample(10, require_phi=True)["phi"].shape == (10, 2)


def test_save_and_restore_round_trip(tmp_path, pixel_spec, obs_factory):
    buf = ReplayBuffer(pixel_spec, capacity=25, seed=3)
    for e in range(3):
        run_episode(buf, obs_factory, 100 * e, 9)
    run_episode(buf, obs_factory, 700, 3)[-1]
    buf.add(obs_factory(pixel_spec, 5), np.zeros(3), 5, obs_factory(pixel_spec, 6), False, False, stream="actor")
    buf.set_phi(buf.unlabelled_ids()[:6], np.linspace(0, 1, 6))
    path = buf.save(tmp_path / "replay.hdf5")
    back = ReplayBuffer.load(path)
    assert (back.capacity, back.num_frames, len(back), back.total_added) == (25, 25, len(buf), buf.total_added)
    a, b = buf.sample(50), back.sample(50)  # same RNG state → the same draw
    for k in ("action", "reward", "ids", "terminated"):
        np.testing.assert_array_equal(a[k], b[k])
    np.testing.assert_array_equal(a["obs"]["images"]["wrist"], b["obs"]["images"]["wrist"])
    np.testing.assert_array_equal(a["phi"], b["phi"])
    # the open episode of stream "actor" continues after the restore without a duplicate frame
    n = back.num_frames
    back.add(obs_factory(pixel_spec, 6), np.zeros(3), 6, obs_factory(pixel_spec, 7), False, True, stream="actor")
    assert back._written == buf._written + 1 and n == 25
    (tmp_path / "bad.hdf5").write_bytes(b"nope")
    with pytest.raises(GcrError, match="bad.hdf5"):
        ReplayBuffer.load(tmp_path / "bad.hdf5")
    with pytest.raises(GcrError, match="no such"):
        ReplayBuffer.load(tmp_path / "missing.hdf5")


def test_bad_input_is_named(state_spec, pixel_spec, obs_factory):
    buf = ReplayBuffer(state_spec, capacity=20)
    with pytest.raises(GcrError, match="proprio has shape"):
        buf.add(
            {"proprio": np.zeros(6), "privileged": np.zeros(3)},
            np.zeros(4),
            0,
            obs_factory(state_spec, 1),
            False,
            False,
        )
    with pytest.raises(GcrError, match="action has shape"):
        buf.add(obs_factory(state_spec, 0), np.zeros(5), 0, obs_factory(state_spec, 1), False, False)
    with pytest.raises(GcrError, match="no 'privileged'"):
        buf.add({"proprio": np.zeros(5)}, np.zeros(4), 0, obs_factory(state_spec, 1), False, False)
    with pytest.raises(GcrError, match="has no transition"):
        buf.sample(3)
    pbuf = ReplayBuffer(pixel_spec, capacity=20)
    o = obs_factory(pixel_spec, 0)
    o["images"]["front"] = o["images"]["front"].astype(np.float32)
    with pytest.raises(GcrError, match="uint8"):
        pbuf.add(o, np.zeros(3), 0, obs_factory(pixel_spec, 1), False, False)
    o = obs_factory(pixel_spec, 0)
    del o["images"]["wrist"]
    with pytest.raises(GcrError, match="wrist"):
        pbuf.add(o, np.zeros(3), 0, obs_factory(pixel_spec, 1), False, False)
    with pytest.raises(GcrError, match="do not fit"):
        buf.add_episode(obs_factory(state_spec, 0, batch=30), np.zeros((29, 4)), np.zeros(29))


def test_nonfinite_transitions_are_counted_and_never_sampled(state_spec, obs_factory):
    buf = ReplayBuffer(state_spec, capacity=20, seed=0)
    run_episode(buf, obs_factory, 0, 3)
    with pytest.warns(NonFiniteTransitionWarning, match="1 so far"):
        buf.add(obs_factory(state_spec, 10), np.array([np.nan, 0, 0, 0]), 0, obs_factory(state_spec, 11), False, False)
    with pytest.warns(NonFiniteTransitionWarning, match="2 so far"):
        buf.add(obs_factory(state_spec, 11), np.zeros(4), 11, obs_factory(state_spec, np.inf), False, True)
    assert buf.rejected_nonfinite == 2 and len(buf) == 3
    b = buf.sample(200)
    assert np.isfinite(b["action"]).all() and np.isfinite(b["next_obs"]["proprio"]).all()


@pytest.mark.parametrize("capacity", [500, 40])  # 40: the writer keeps overwriting the rows being sampled
def test_inserts_from_a_thread_while_another_samples(pixel_spec, obs_factory, capacity):
    buf = ReplayBuffer(pixel_spec, capacity=capacity, seed=0)
    run_episode(buf, obs_factory, 0, 5)
    errors, stop = [], threading.Event()

    def actor():
        try:
            for e in range(60):
                run_episode(buf, obs_factory, 1000 * (e + 1), 10, stream="a")
        except Exception as exc:  # noqa: BLE001 - reported below
            errors.append(exc)
        finally:
            stop.set()

    th = threading.Thread(target=actor)
    th.start()
    samples = 0
    while not stop.is_set() or samples < 5:
        assert_consistent(buf.sample(128))
        samples += 1
    th.join()
    assert not errors and buf.total_added == 605 and samples >= 5
    assert_consistent(buf.sample(64))


def test_bytes_per_transition_for_two_84px_cameras():
    spec = ObsSpec(action_dim=4, proprio_dim=18, cameras=("front", "wrist"), image_size=84)
    buf = ReplayBuffer(spec, capacity=10)
    per = buf.bytes_per_transition(100)
    frames = 2 * 84 * 84 * 3
    assert frames < per < 1.02 * frames  # each frame once: about half of storing obs and next_obs


def test_intervened_flag_is_sampled_filtered_lost_with_its_slot_and_kept_by_save_load(
    tmp_path, state_spec, obs_factory
):
    import h5py

    buf = ReplayBuffer(state_spec, capacity=30, seed=0)
    run_episode(buf, obs_factory, 0, 5)  # policy steps
    for t in range(5):  # an operator's episode: obs values 100..104
        buf.add(
            obs_factory(state_spec, 100 + t),
            np.zeros(4),
            0.0,
            obs_factory(state_spec, 101 + t),
            False,
            t == 4,
            intervened=True,
        )
    assert buf.num_intervened == 5 and buf.num_sampleable(intervened_only=True) == 5 and buf.num_sampleable() == 10
    b = buf.sample(400)
    np.testing.assert_array_equal(b["intervened"], b["obs"]["proprio"][:, 0] >= 100)
    assert 0 < b["intervened"].mean() < 1
    only = buf.sample(50, intervened_only=True)
    assert only["intervened"].all() and (only["obs"]["proprio"][:, 0] >= 100).all()
    with pytest.raises(GcrError, match="no transition intervened with Φ labelled"):
        buf.sample(4, require_phi=True, intervened_only=True)
    assert buf.num_sampleable(require_phi=True, intervened_only=True) == 0
    # label frames 6..8 (the operator's obs 100, 101, 102): transitions 100→101 and 101→102 are labelled
    buf.set_phi(np.array([6, 7, 8]), np.ones(3))
    buf.set_phi(np.array([0, 1]), np.ones(2))  # and one policy transition, 0→1
    assert buf.num_sampleable(require_phi=True, intervened_only=True) == 2
    assert buf.num_sampleable(require_phi=True) == 3
    lab = buf.sample(100, require_phi=True, intervened_only=True)
    assert set(lab["obs"]["proprio"][:, 0].tolist()) == {100, 101} and lab["intervened"].all()
    buf.set_phi(np.arange(12), np.full(12, np.nan))

    back = ReplayBuffer.load(buf.save(tmp_path / "replay.h5"))
    assert back.num_intervened == 5
    a, c = buf.sample(64), back.sample(64)
    np.testing.assert_array_equal(a["intervened"], c["intervened"])
    np.testing.assert_array_equal(a["ids"], c["ids"])
    # A file from before the flag (no "intervened" dataset) loads as "nothing intervened".
    with h5py.File(tmp_path / "replay.h5", "a") as f:
        del f["intervened"]
    old = ReplayBuffer.load(tmp_path / "replay.h5")
    assert old.num_intervened == 0 and len(old) == 10 and not old.sample(20)["intervened"].any()
    # The ring overwriting an intervened slot takes its flag with it.
    run_episode(back, obs_factory, 200, 28)  # 29 frames, ids 12..40: slots 12..29 and 0..10
    assert back.num_intervened == 0 and not back._intervened.any()
