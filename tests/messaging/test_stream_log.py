"""The pulled log: items arrive in order and once, whoever restarts (kill -9 included); the sender's log survives
a crash."""

import logging
import time
from pathlib import Path

import numpy as np
import pytest
import zmq

from gcr.errors import GcrError
from gcr.messaging import PeerTimeout, encode
from gcr.messaging.stream_log import ItemLog, LogReceiver, LogSender
from gcr.runtime import RoleSpec, Supervisor

ROLES = Path(__file__).parents[1] / "runtime" / "roles.py"


def _wait_for(pred, timeout=20.0, what="condition"):
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.01)


def _take(rx, n, timeout=20.0):
    got = []
    _wait_for(lambda: got.extend(rx.recv_many(64, timeout=0.05)) or len(got) >= n, timeout, f"{n} items")
    return got


def test_an_item_log_reopens_where_it_was_cuts_a_torn_tail_and_refuses_a_damaged_middle(tmp_path):
    lg = ItemLog(tmp_path / "log", fsync_s=0, segment_bytes=300)
    seqs = [lg.append(encode("t", {"i": i, "x": np.arange(i, dtype=np.float32)}), "e1") for i in range(10)]
    assert seqs == list(range(1, 11)) and lg.first == 1 and lg.head == 10
    segments = sorted((tmp_path / "log").glob("*.log"))
    assert len(segments) > 2  # rotated by size
    epoch, frames = lg.read(7)
    assert epoch == "e1" and lg.read(11) is None and lg.read(0) is None
    lg.close()
    # The writer was killed mid-record: the next incarnation cuts the torn record off and goes on after item 10.
    last = segments[-1]
    last.write_bytes(last.read_bytes() + b"\x40\x00\x00\x00garbage")
    lg2 = ItemLog(tmp_path / "log", fsync_s=0, segment_bytes=300)
    assert lg2.torn == 1 and lg2.head == 10 and lg2.id == lg.id
    assert lg2.append(encode("t", {"i": 10}), "e2") == 11
    assert lg2.read(11)[0] == "e2" and lg2.read(3)[0] == "e1"
    # What a checkpoint holds may go: whole segments before item 8, never the one being written.
    assert lg2.keep_from(8) >= 1 and lg2.read(2) is None and lg2.read(8) is not None and lg2.first <= 8
    assert lg2.keep_from(10**6) >= 1 and lg2.read(11) is not None
    lg2.close()
    # A damaged record in the middle is not silently skipped: the error names the folder to move aside.
    lg3_dir = tmp_path / "log3"
    lg3 = ItemLog(lg3_dir, fsync_s=0, segment_bytes=100)
    for i in range(5):
        lg3.append(encode("t", {"i": i}), "e")
    lg3.close()
    first_segment = sorted(lg3_dir.glob("*.log"))[0]
    raw = bytearray(first_segment.read_bytes())
    raw[-3] ^= 0xFF
    first_segment.write_bytes(bytes(raw))
    with pytest.raises(GcrError, match="move the folder"):
        ItemLog(lg3_dir)


def test_items_arrive_in_order_once_and_a_restarted_receiver_resumes_from_its_checkpoint(tmp_path, transport):
    rx = LogReceiver("tcp://127.0.0.1:0", transport=transport, maxsize=100, credit=32, reask_s=0.3)
    address = rx.address
    tx = LogSender(address, tmp_path / "actor", sender_id="actor", transport=transport, segment_bytes=2000)
    seqs = [tx.send({"i": i, "obs": np.full(16, i % 251, np.uint8)}, meta={"episode": i // 10}) for i in range(300)]
    assert seqs == list(range(1, 301))
    got = _take(rx, 120)  # the queue holds 100: the rest waits in the sender's log
    assert [d.seq for d in got] == list(range(1, len(got) + 1)) and got[0].epoch == tx.epoch
    assert got[5].body["i"] == 5 and got[5].meta == {"episode": 0} and got[5].log == tx.log.id
    np.testing.assert_array_equal(got[7].body["obs"], np.full(16, 7, np.uint8))
    segments_before = len(list((tmp_path / "actor").glob("*.log")))
    rx.keep({"actor": (tx.log.id, 100)})  # a checkpoint holds 1..100: the sender may delete their segments
    _wait_for(lambda: len(list((tmp_path / "actor").glob("*.log"))) < segments_before, what="old segments gone")
    rx.close()  # it dies having delivered more than its checkpoint holds
    rx2 = LogReceiver(address, transport=transport, credit=32, resume={"actor": (tx.log.id, 100)}, reask_s=0.3)
    got2 = _take(rx2, 200)
    assert [d.seq for d in got2] == list(range(101, 301))  # from the checkpoint on: nothing lost, none twice
    tx.flush(timeout=20)
    assert tx.unacked == 0 and tx.stats()["resent"] >= 1
    assert rx2.recv(timeout=0.3) is None and rx2.counters["delivered"] == 200
    rx2.close(), tx.close()


def test_a_restarted_sender_serves_what_its_predecessor_logged_with_its_epoch(tmp_path, transport):
    probe = LogReceiver("tcp://127.0.0.1:0", transport=transport)
    address = probe.address
    probe.close()
    t0 = time.monotonic()
    tx = LogSender(address, tmp_path / "actor", sender_id="actor", transport=transport)
    for i in range(50):
        tx.send(i)  # no receiver: the actor must not wait
    assert time.monotonic() - t0 < 5.0
    first_epoch = tx.epoch
    tx.close()
    tx2 = LogSender(address, tmp_path / "actor", sender_id="actor", transport=transport)
    for i in range(50, 60):
        tx2.send(i)
    with LogReceiver(address, transport=transport, credit=16) as rx:
        got = _take(rx, 60)
        assert [d.body for d in got] == list(range(60))
        assert {d.epoch for d in got[:50]} == {first_epoch} and {d.epoch for d in got[50:]} == {tx2.epoch}
        tx2.flush(timeout=20)
    tx2.close()


def test_a_replaced_log_is_read_from_its_start_and_the_loss_is_said(tmp_path, transport, caplog):
    with LogReceiver("tcp://127.0.0.1:0", transport=transport, resume={"actor": ("oldlogid0000", 40)}) as rx:
        with LogSender(rx.address, tmp_path / "new", sender_id="actor", transport=transport) as tx:
            for i in range(5):
                tx.send(i)
            with caplog.at_level(logging.WARNING):
                got = _take(rx, 5)
            assert [d.seq for d in got] == [1, 2, 3, 4, 5]
            assert any("out of reach" in r.getMessage() for r in caplog.records)


def test_flush_times_out_with_a_message_that_says_where_the_items_wait(tmp_path, transport):
    with LogSender(
        "tcp://127.0.0.1:9", tmp_path / "a", sender_id="actor", transport=transport, peer="RL learner"
    ) as tx:
        tx.send(1), tx.send(2)
        with pytest.raises(PeerTimeout, match=r"RL learner at tcp://127.0.0.1:9 has not taken 2 items.*stay in"):
            tx.flush(0.1)
    with pytest.raises(GcrError, match="closed"):
        tx.send(3)


def test_malformed_messages_are_rejected_without_stalling_the_stream(tmp_path, transport):
    with LogReceiver("tcp://127.0.0.1:0", transport=transport) as rx:
        raw = transport.socket(zmq.DEALER)
        raw.connect(rx.address)
        raw.send(b"not msgpack at all \xc1")
        raw.send_multipart(encode("log.head", None, {"s": "raw"}))  # no log id
        with LogSender(rx.address, tmp_path / "a", sender_id="actor", transport=transport) as tx:
            tx.send("ok")
            d = rx.recv(timeout=10)
            assert d is not None and d.body == "ok" and d.seq == 1
        _wait_for(lambda: rx.counters["rejected"] >= 2, what="the two bad messages to be counted")
        raw.close(linger=0)


def test_a_second_writer_of_one_log_is_refused_until_the_first_is_gone(tmp_path):
    first = ItemLog(tmp_path / "log")
    with pytest.raises(GcrError, match="another process is writing the log"):
        ItemLog(tmp_path / "log")
    first.close()
    ItemLog(tmp_path / "log").close()


def test_a_slow_receiver_holds_the_rest_back_in_the_senders_log_and_loses_none(tmp_path, transport):
    with LogReceiver("tcp://127.0.0.1:0", transport=transport, maxsize=5, credit=64, reask_s=0.2) as rx:
        with LogSender(rx.address, tmp_path / "a", sender_id="actor", transport=transport) as tx:
            for i in range(100):
                tx.send(i)
            _wait_for(lambda: len(rx._queue) == 5, what="the receiver's queue to fill")
            time.sleep(0.5)  # several re-ask periods with a full queue
            assert len(rx._queue) == 5 and tx.unacked >= 95
            got = []
            _wait_for(lambda: got.extend(d.body for d in rx.recv_many(3, timeout=0.05)) or len(got) >= 100)
            assert got == list(range(100)) and rx.counters["delivered"] == 100
            tx.flush(timeout=10)


def _lines(path: Path) -> list[str]:
    return path.read_text().splitlines() if path.exists() else []


def test_receiver_killed_mid_stream_loses_nothing_and_duplicates_nothing(tmp_path, transport):
    out, addr_file, hold = tmp_path / "stored.txt", tmp_path / "address", tmp_path / "hold"
    args = {"address": "tcp://127.0.0.1:0", "address_file": str(addr_file), "out": str(out), "hold": str(hold)}
    spec = RoleSpec("learner", f"{ROLES}:receive", {**args, "delay": 0.02})
    n = 3000

    def send(items):
        for i in items:
            tx.send({"obs": np.full((3, 16, 16), i % 251, np.uint8), "action": np.float32([i, -i]), "i": i})
            if i % 100 == 99:
                time.sleep(0.005)  # an actor produces at a finite rate

    with Supervisor([spec], log_dir=tmp_path / "logs", grace_s=2) as sup:
        sup.start()
        _wait_for(addr_file.exists, what="the receiver to bind")
        tx = LogSender(addr_file.read_text(), tmp_path / "actor_log", sender_id="actor-0", transport=transport)
        try:
            send(range(2000))
            _wait_for(lambda: len(_lines(out)) >= 600, timeout=60, what="the receiver to store 600 items")
            # The receiver stops storing; what it was sent meanwhile is in its queue when it dies.
            hold.touch()
            _wait_for(Path(f"{hold}.held").exists, timeout=30, what="the receiver to hold")
            send(range(2000, 2500))
            _wait_for(lambda: tx.stats()["sent"] > len(_lines(out)), timeout=30, what="items sent but not stored")
            assert tx.unacked >= 500 and len(_lines(out)) < 2500
            sup.kill("learner")  # SIGKILL: no chance to flush or say goodbye
            [ex] = sup.poll()
            assert ex.returncode == -9 and not ex.expected
            hold.unlink()
            sup.rejoin("learner")
            send(range(2500, n))
            tx.flush(timeout=60)
            stats = tx.stats()
        finally:
            tx.close()
        sup.stop()
    seqs = [int(line.split()[2]) for line in _lines(out)]
    assert len(seqs) == n and sorted(seqs) == list(range(1, n + 1))  # each exactly once, none lost
    assert stats["resent"] >= 1 and stats["dropped"] == 0  # the new incarnation asked again for what died unstored
    assert "incarnation 1" in (tmp_path / "logs" / "learner.log").read_text()
