"""Latest-value broadcast: late and slow subscribers get the newest version, with its age and counter."""

import time

import numpy as np
import pytest
import zmq

from gcr.messaging import PeerTimeout, Publisher, Subscriber, encode


def _eventually(pred, timeout=5.0):
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


def test_late_subscriber_gets_the_current_weights(transport):
    with Publisher("tcp://127.0.0.1:0", "actor_weights", transport=transport) as pub:
        pub.publish({"w": np.arange(10_000, dtype=np.float32)}, version=100)
        with Subscriber(pub.address, "actor_weights", transport=transport) as sub:  # connects after publishing
            update = sub.wait(timeout=5)
            assert update.version == 100 and update.epoch == pub.epoch and update.topic == "actor_weights"
            np.testing.assert_array_equal(update.body["w"], np.arange(10_000, dtype=np.float32))
            assert 0 <= update.age_s < 5 and abs(update.sent_at - time.time()) < 5
            assert sub.poll_latest() is None  # each update is handed out once


def test_slow_subscriber_skips_to_the_newest_version(transport):
    with (
        Publisher("tcp://127.0.0.1:0", "reward_ckpt", transport=transport) as pub,
        Subscriber(pub.address, "reward_ckpt", transport=transport) as sub,
    ):
        pub.publish({"step": 0})
        sub.wait(timeout=5)
        for step in range(1, 51):  # the subscriber does not look while these arrive
            pub.publish({"step": step, "w": np.full(256, step, np.float32)})
        assert _eventually(lambda: sub.latest() is not None and sub.latest().version == 51)
        update = sub.poll_latest()
        assert update.version == 51 and update.body["step"] == 50
        assert sub.counters["skipped"] == 49  # versions 2..50 were never handed out, and the count says so
        with pytest.raises(ValueError, match="version must grow"):
            pub.publish({}, version=10)


def test_each_version_is_sent_once_more_so_a_dropped_newest_value_still_arrives(transport):
    with Publisher("tcp://127.0.0.1:0", "reward_ckpt", transport=transport, resend_s=0.3) as pub:
        raw = transport.socket(zmq.SUB)  # a bare subscriber: it sees every copy the publisher sends
        raw.setsockopt(zmq.SUBSCRIBE, b"reward_ckpt")
        transport.connect(raw, pub.address)
        try:
            assert _eventually(lambda: pub.counters["subscriptions"] == 1)
            pub.publish({"step": 7}, version=7)
            got = []
            assert _eventually(lambda: (raw.poll(10) and got.append(raw.recv_multipart())) or len(got) == 2)
            # the copy, then nothing more; the I/O thread counts a send after it returns, so the receiver can be
            # first (a fresh clone read the count as 1 with both copies in hand)
            assert got[0] == got[1] and _eventually(lambda: pub.counters["sent"] == 2)
            time.sleep(0.6)
            assert not raw.poll(0) and pub.counters["sent"] == 2
        finally:
            raw.close()
    with (
        Publisher("tcp://127.0.0.1:0", "w", transport=transport, resend_s=0.3) as pub,
        Subscriber(pub.address, "w", transport=transport) as sub,
    ):
        pub.publish(1)
        assert sub.wait(5).version == 1
        assert _eventually(lambda: sub.counters["ignored_old"] >= 1)  # the copy is not handed out again
        assert sub.poll_latest() is None


def test_other_topics_and_restarted_publishers(transport):
    with Publisher("tcp://127.0.0.1:0", "weights", transport=transport) as pub:
        address = pub.address
        with Subscriber(address, "weights", transport=transport) as sub:
            pub.publish("v1", version=5)
            assert sub.wait(5).body == "v1"
            pub.close()
            with Publisher(address, "weights", transport=transport) as pub2:  # restarted: its counter begins anew
                pub2.publish("fresh", version=1)
                update = sub.wait(5)
                assert update.body == "fresh" and update.version == 1 and update.epoch == pub2.epoch


def test_wait_times_out_with_the_address(transport):
    with Subscriber("tcp://127.0.0.1:9", "weights", transport=transport, peer="RL learner") as sub:
        with pytest.raises(PeerTimeout, match=r"RL learner at tcp://127.0.0.1:9.*0.2 s"):
            sub.wait(timeout=0.2)


def test_malformed_broadcasts_are_counted_not_fatal(transport):
    raw = transport.socket(zmq.PUB)
    address = transport.bind(raw, "tcp://127.0.0.1:0")
    try:
        with Subscriber(address, "weights", transport=transport) as sub:
            # PUB has no replay for late subscribers: repeat until the subscription is in place.
            assert _eventually(lambda: raw.send_multipart([b"weights", b"\xc1junk"]) or sub.counters["rejected"] > 0)
            good = encode("update", {"w": np.ones(3)}, {"topic": "weights", "version": 3, "epoch": "e", "time": 0.0})
            raw.send_multipart([b"weights", *good])
            assert sub.wait(5).version == 3 and sub.running
    finally:
        raw.close()
