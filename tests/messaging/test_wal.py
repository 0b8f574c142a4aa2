"""Write-ahead log: records survive, a torn tail is dropped, rotation and pruning follow snapshots."""

import numpy as np

from gcr.messaging.wal import WriteAheadLog


def test_append_rotate_replay_prune_and_torn_tail(tmp_path):
    wal = WriteAheadLog(tmp_path / "wal", fsync_every_s=0)
    wal.append("transitions", [{"x": np.arange(3, dtype=np.float32)}], {"items": [["actor", "e1", 1]]})
    start = wal.rotate()
    wal.append("transitions", [{"x": np.arange(4, dtype=np.float32)}], {"items": [["actor", "e1", 2]]})
    wal.append("transitions", [{"x": np.arange(5, dtype=np.float32)}], {"items": [["actor", "e1", 3]]})
    wal.close()
    assert [m.meta["items"][0][2] for m in WriteAheadLog(tmp_path / "wal").replay()] == [1, 2, 3]
    msgs = list(WriteAheadLog(tmp_path / "wal").replay(start))
    assert [m.meta["items"][0][2] for m in msgs] == [2, 3]
    np.testing.assert_array_equal(msgs[1].body[0]["x"], np.arange(5))
    # A writer killed mid-record leaves a torn tail: replay stops before it, the next writer cuts it off.
    seg = tmp_path / "wal" / f"{start:08d}.wal"
    data = seg.read_bytes()
    seg.write_bytes(data + data[: len(data) // 3])
    assert len(list(WriteAheadLog(tmp_path / "wal").replay(start))) == 2
    w2 = WriteAheadLog(tmp_path / "wal")
    w2.append("transitions", [], {"items": [["actor", "e1", 4]]})
    w2.close()
    assert [
        m.meta["items"][0][2] if m.meta["items"] else None for m in WriteAheadLog(tmp_path / "wal").replay(start)
    ] == [2, 3, 4]
    # A flipped byte fails the checksum: the record and everything after it are not trusted.
    raw = bytearray(seg.read_bytes())
    raw[20] ^= 0xFF
    seg.write_bytes(bytes(raw))
    assert list(WriteAheadLog(tmp_path / "wal").replay(start)) == []
    w3 = WriteAheadLog(tmp_path / "wal")
    w3.prune(start)
    assert w3.segments() == [start]


def test_replay_unseen_skips_what_the_snapshot_holds_and_reads_records_without_kinds(tmp_path):
    from gcr.messaging.reliable import Delivery

    wal = WriteAheadLog(tmp_path / "wal", fsync_every_s=0)
    # A record as the learner wrote them before per-item kinds were logged.
    wal.append("transitions", [{"i": 1}, {"i": 2}], {"items": [["actor", "e1", 1], ["actor", "e1", 2]]})
    wal.append_deliveries(
        "negatives",
        [
            Delivery("actor", "e1", 3, "video", {"i": 3}, {}),
            Delivery("actor", "e2", 1, "negatives", {"i": 4}, {}),
            Delivery("actor", "e2", 1, "negatives", {"i": 4}, {}),
        ],
    )  # a duplicate
    wal.close()
    progress = {"actor": ("e1", 1)}  # the snapshot stored item 1 of epoch e1
    got = list(WriteAheadLog(tmp_path / "wal").replay_unseen(0, progress))
    assert got == [
        ("actor", "e1", 2, {"i": 2}, "transitions"),
        ("actor", "e1", 3, {"i": 3}, "video"),
        ("actor", "e2", 1, {"i": 4}, "negatives"),
    ]
    assert progress == {"actor": ("e2", 1)}
