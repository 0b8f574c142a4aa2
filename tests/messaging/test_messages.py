"""The wire format: nested messages with arrays survive a real socket; bad input is a clear MessageError."""

import msgpack
import numpy as np
import pytest
import torch
import zmq

from gcr.messaging import SCHEMA_VERSION, MessageError, decode, encode


def _nested():
    rng = np.random.default_rng(0)
    return {
        "obs": {
            "shoulder": rng.integers(0, 255, (3, 64, 64), dtype=np.uint8),
            "wrist": rng.integers(0, 255, (3, 8, 8), dtype=np.uint8),
            "state": rng.standard_normal(7).astype(np.float32),
        },
        "action": rng.standard_normal(4).astype(np.float64),
        "phi": np.float16([0.5, -1.25]),
        "ids": np.arange(3000, dtype=np.int64),
        "small_ints": np.array([-3, 7], np.int16),
        "done": np.array([True, False, True]),
        "z": np.array([1 + 2j], np.complex64),
        "scalar": np.array(2.5),
        "empty": np.zeros((0, 5), np.float32),
        "strided": np.arange(40000, dtype=np.int32).reshape(200, 200)[::3, 1::2],
        "big_endian": np.arange(6, dtype=">u4").reshape(2, 3),
        "reward": np.float32(0.25),
        "list": [1, "two", (3.0, None), [np.ones(2, np.uint16)]],
        "bytes": b"\x00\x01",
        7: "int key",
    }


def _check_equal(a, b):
    if isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and b.dtype == a.dtype and b.shape == a.shape
        np.testing.assert_array_equal(b, a)
    elif isinstance(a, dict):
        assert set(a) == set(b)
        for k in a:
            _check_equal(a[k], b[k])
    elif isinstance(a, (list, tuple)):
        assert isinstance(b, list) and len(a) == len(b)
        for x, y in zip(a, b):
            _check_equal(x, y)
    elif isinstance(a, np.generic):
        assert b == a.item() and type(b) is type(a.item())
    else:
        assert a == b


@pytest.mark.parametrize("copy", [True, False])
def test_round_trip_over_a_socket(copy):
    body = _nested()
    ctx = zmq.Context()
    a, b = ctx.socket(zmq.PAIR), ctx.socket(zmq.PAIR)
    try:
        a.bind("inproc://codec")
        b.connect("inproc://codec")
        a.send_multipart(encode("transition", body, {"seq": 5}, copy=copy), copy=False)
        msg = decode(b.recv_multipart(copy=False))
    finally:
        a.close(0), b.close(0), ctx.term()
    assert msg.kind == "transition" and msg.meta == {"seq": 5}
    _check_equal(body, msg.body)
    assert not msg.body["obs"]["shoulder"].flags.writeable  # a view of the received frame, not a copy


def test_large_arrays_get_their_own_frame_small_ones_inline():
    frames = encode("x", {"img": np.zeros((3, 64, 64), np.uint8), "r": np.zeros(4, np.float32)})
    assert len(frames) == 2 and len(frames[1]) == 3 * 64 * 64


def test_copy_true_freezes_the_sent_values():
    arr = np.zeros(5000, np.float32)
    frames = encode("weights", {"w": arr})
    arr += 1  # e.g. an optimizer step after publishing
    assert decode(frames).body["w"].sum() == 0


def test_torch_tensors_travel_as_arrays():
    t = torch.arange(6, dtype=torch.float32).reshape(2, 3)
    out = decode(encode("weights", {"w": t})).body["w"]
    np.testing.assert_array_equal(out, t.numpy())
    with pytest.raises(MessageError, match=r"bfloat16.*float\(\)"):
        encode("weights", {"w": t.bfloat16()})


def test_schema_version_mismatch_is_a_clear_error():
    frames = encode("transition", {"a": np.ones(3000)})
    header = msgpack.unpackb(frames[0], raw=False, strict_map_key=False)
    header["v"] = SCHEMA_VERSION + 98
    frames[0] = msgpack.packb(header, use_bin_type=True)
    with pytest.raises(MessageError) as e:
        decode(frames, source="actor at tcp://10.0.0.2:5555")
    text = str(e.value)
    assert f"schema version {SCHEMA_VERSION + 98}" in text and f"speaks version {SCHEMA_VERSION}" in text
    assert "actor at tcp://10.0.0.2:5555" in text and "same gcr version" in text


def _with_header(frames, **changes):
    header = msgpack.unpackb(frames[0], raw=False, strict_map_key=False)
    header.update(changes)
    return [msgpack.packb(header, use_bin_type=True), *frames[1:]]


def _spec(dtype, shape, data, code=1):
    return msgpack.ExtType(code, msgpack.packb([dtype, shape, data], use_bin_type=True))


@pytest.mark.parametrize(
    "frames, match",
    [
        ([], "empty"),
        ([b"\xc1garbage"], "malformed"),
        ([msgpack.packb([1, 2, 3])], "no schema version"),
        ([msgpack.packb({"k": "x"})], "no schema version"),
        ([msgpack.packb({"v": SCHEMA_VERSION, "k": 3, "m": {}, "b": None})], "kind"),
        (
            [msgpack.packb({"v": SCHEMA_VERSION, "k": "x", "m": {}, "b": _spec("|O", [1], b"\0" * 8, code=2)})],
            "not allowed",
        ),
        (
            [msgpack.packb({"v": SCHEMA_VERSION, "k": "x", "m": {}, "b": _spec("<f4", [3], b"\0" * 8, code=2)})],
            "needs 12 bytes",
        ),
        ([msgpack.packb({"v": SCHEMA_VERSION, "k": "x", "m": {}, "b": _spec("<f4", [-1], b"", code=2)})], "shape"),
        (
            [msgpack.packb({"v": SCHEMA_VERSION, "k": "x", "m": {}, "b": _spec("<f4", [2], 5)}), b"\0" * 8],
            "buffer index",
        ),
        ([msgpack.packb({"v": SCHEMA_VERSION, "k": "x", "m": {}, "b": None}), b"extra"], "not referenced"),
        ([msgpack.packb({"v": SCHEMA_VERSION, "k": "x", "m": {}, "b": msgpack.ExtType(9, b"")})], "unknown ext"),
        (
            [msgpack.packb({"v": SCHEMA_VERSION, "k": "x", "m": {}, "b": _spec("V8", [1], b"\0" * 8, code=2)})],
            "not allowed",
        ),
    ],
)
def test_malformed_messages_raise_message_error(frames, match):
    with pytest.raises(MessageError, match=match):
        decode(frames)


def test_wrong_buffer_size_is_rejected():
    frames = encode("x", {"a": np.ones(3000, np.float32)})
    with pytest.raises(MessageError, match="needs 12000 bytes"):
        decode([frames[0], frames[1][:-4]])


def test_unencodable_bodies_name_the_problem():
    with pytest.raises(MessageError, match="cannot encode.*object"):
        encode("x", {"a": object()})
    with pytest.raises(MessageError, match="dtype object"):
        encode("x", {"a": np.array([None, 1], dtype=object)})
