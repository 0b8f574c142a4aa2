"""Wire format: msgpack header + raw array buffers, never pickle.

A message is a list of ZeroMQ frames::

    frame 0      msgpack map {"v": SCHEMA_VERSION, "k": kind, "m": meta, "b": body}
    frames 1..n  raw bytes of the larger arrays in ``body``, C order

Arrays inside ``body`` are msgpack ext values: ``[dtype.str, shape, buffer index]`` for arrays
with a frame of their own, ``[dtype.str, shape, bytes]`` for small ones (fewer frames). Only
bool / int / uint / float / complex dtypes travel, so decoding never constructs Python objects
from the network, and a received array is ``np.frombuffer`` on the frame: no copy, read-only.

Sending copies each array once by default (``copy=True``): a weight tensor that the optimizer
updates in place, or a render buffer that the simulator reuses, would otherwise change under a
message still waiting in a queue.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any

import msgpack
import numpy as np

from gcr.messaging.errors import MessageError

__all__ = ["SCHEMA_VERSION", "Message", "decode", "encode"]

#: Bumped whenever frame 0's layout or the array encoding changes; peers must agree exactly.
SCHEMA_VERSION = 1

_EXT_FRAME = 1  # [dtype, shape, index of the frame holding the bytes]
_EXT_INLINE = 2  # [dtype, shape, bytes]
_DTYPE_KINDS = "biufc"
_INLINE_MAX = 1024
_MAX_DTYPE_LEN = 16


@dataclasses.dataclass(frozen=True)
class Message:
    """A decoded message: ``kind`` names the payload type, ``meta`` is channel bookkeeping."""

    kind: str
    body: Any = None
    meta: dict = dataclasses.field(default_factory=dict)


def _to_numpy(obj: Any) -> np.ndarray | None:
    if isinstance(obj, np.ndarray):
        return obj
    if type(obj).__module__.startswith("torch") and hasattr(obj, "detach"):
        try:
            return obj.detach().cpu().numpy()
        except TypeError as e:  # bfloat16 and friends have no numpy dtype
            raise MessageError(
                f"cannot send a torch tensor of dtype {obj.dtype}: {e}. Convert it first, e.g. tensor.float()."
            ) from None
    return None


def encode(
    kind: str, body: Any = None, meta: Mapping | None = None, *, copy: bool = True, inline_max: int = _INLINE_MAX
) -> list:
    """Frames for ``(kind, body, meta)``; arrays (numpy or torch CPU/GPU) anywhere in ``body``.

    ``copy=False`` sends the caller's array memory itself (zero-copy); only do that for arrays
    nobody writes to until the message has left. Tuples arrive as lists and numpy scalars as
    Python numbers (msgpack has no such types).
    """
    if not isinstance(kind, str):
        raise MessageError(f"message kind must be a str, got {type(kind).__name__}")
    buffers: list = []

    def default(obj: Any) -> Any:
        arr = _to_numpy(obj)
        if arr is None:
            if isinstance(obj, np.generic):
                return obj.item()
            raise TypeError(f"cannot encode an object of type {type(obj).__module__}.{type(obj).__qualname__}")
        if arr.dtype.kind not in _DTYPE_KINDS:
            raise TypeError(f"cannot encode an array of dtype {arr.dtype} (only bool, int, uint, float, complex)")
        if not arr.flags.c_contiguous:
            arr = arr.copy(order="C")  # np.ascontiguousarray would turn a 0-d array into 1-d
        head = [arr.dtype.str, list(arr.shape)]
        if arr.nbytes <= inline_max:
            return msgpack.ExtType(_EXT_INLINE, msgpack.packb(head + [arr.tobytes()], use_bin_type=True))
        buffers.append(arr.tobytes() if copy else memoryview(arr.reshape(-1).view(np.uint8)))
        return msgpack.ExtType(_EXT_FRAME, msgpack.packb(head + [len(buffers)], use_bin_type=True))

    header = {"v": SCHEMA_VERSION, "k": kind, "m": dict(meta or {}), "b": body}
    try:
        head = msgpack.packb(header, use_bin_type=True, default=default, datetime=False)
    except (TypeError, ValueError, OverflowError) as e:
        raise MessageError(
            f"cannot encode a {kind!r} message: {e}. Send numpy arrays, numbers, strings, "
            "bytes, lists and dicts with str/int keys."
        ) from None
    return [head, *buffers]


def _buffer(frame: Any) -> memoryview:
    return memoryview(getattr(frame, "buffer", frame))  # zmq.Frame exposes .buffer


def decode(frames: Sequence, source: str | None = None) -> Message:
    """The :class:`Message` in ``frames``; :class:`MessageError` (never another error) if it is bad.

    ``source`` (an address or peer name) goes into the error so the log says who sent it.
    """
    where = f" from {source}" if source else ""
    try:
        return _decode(frames)
    except MessageError as e:
        raise MessageError(f"rejected a message{where}: {e}") from None
    except (ValueError, TypeError, KeyError, IndexError, OverflowError, RecursionError, msgpack.UnpackException) as e:
        raise MessageError(f"rejected a malformed message{where}: {type(e).__name__}: {e}") from None


def _decode(frames: Sequence) -> Message:
    if not frames:
        raise MessageError("empty message")
    header = msgpack.unpackb(_buffer(frames[0]), raw=False, strict_map_key=False, use_list=True)
    if not isinstance(header, dict) or "v" not in header:
        raise MessageError("not a gcr message (frame 0 has no schema version)")
    version = header["v"]
    if version != SCHEMA_VERSION:
        raise MessageError(
            f"message schema version {version!r}, this gcr speaks version {SCHEMA_VERSION}. "
            "Run the same gcr version on every host and in every process."
        )
    kind, meta = header.get("k"), header.get("m")
    if not isinstance(kind, str) or not isinstance(meta, dict):
        raise MessageError("header lacks a kind (str) or meta (map)")
    used: set[int] = set()
    body = _restore(header.get("b"), frames, used)
    if len(used) != len(frames) - 1:
        raise MessageError(
            f"{len(frames) - 1 - len(used)} of {len(frames) - 1} array buffers are not referenced by the body"
        )
    return Message(kind, body, meta)


def _restore(obj: Any, frames: Sequence, used: set[int]) -> Any:
    if isinstance(obj, msgpack.ExtType):
        return _array(obj, frames, used)
    if isinstance(obj, list):
        return [_restore(x, frames, used) for x in obj]
    if isinstance(obj, dict):
        return {k: _restore(v, frames, used) for k, v in obj.items()}
    return obj


def _array(ext: msgpack.ExtType, frames: Sequence, used: set[int]) -> np.ndarray:
    if ext.code not in (_EXT_FRAME, _EXT_INLINE):
        raise MessageError(f"unknown ext type {ext.code}")
    spec = msgpack.unpackb(ext.data, raw=False, use_list=True)
    if not (isinstance(spec, list) and len(spec) == 3):
        raise MessageError("array spec is not [dtype, shape, data]")
    dtype_str, shape, data = spec
    if not isinstance(dtype_str, str) or len(dtype_str) > _MAX_DTYPE_LEN:
        raise MessageError(f"bad dtype {dtype_str!r}")
    dtype = np.dtype(dtype_str)
    if dtype.kind not in _DTYPE_KINDS or dtype.fields is not None or dtype.subdtype is not None:
        raise MessageError(f"dtype {dtype_str!r} is not allowed (only bool, int, uint, float, complex)")
    if not isinstance(shape, list) or not all(isinstance(d, int) and not isinstance(d, bool) and d >= 0 for d in shape):
        raise MessageError(f"bad array shape {shape!r}")
    if ext.code == _EXT_FRAME:
        if not isinstance(data, int) or isinstance(data, bool) or not 1 <= data < len(frames) or data in used:
            raise MessageError(f"bad or reused buffer index {data!r}")
        used.add(data)
        data = _buffer(frames[data])
    elif not isinstance(data, bytes):
        raise MessageError("inline array data is not bytes")
    expected = math.prod(shape) * dtype.itemsize
    if len(data) != expected:
        raise MessageError(f"array {dtype_str}{tuple(shape)} needs {expected} bytes, got {len(data)}")
    arr = np.frombuffer(data, dtype=dtype).reshape(shape)
    arr.flags.writeable = False  # the frame may be shared (inproc passes the sender's buffer): copy to write
    return arr
