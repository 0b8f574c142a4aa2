"""A write-ahead log: what a role received is on disk before it is acknowledged.

A role that stores streamed items (the learner's transitions, the reward learner's negatives)
appends each batch here, then acknowledges it; its periodic snapshot (replay buffer, negative
buffer) records the log segment that starts after it. After a crash, kill -9 included, the role
loads the snapshot and replays the later segments: nothing acknowledged is lost, and with the
receiver's ``resume`` progress nothing is stored twice.

Format: numbered segment files ``NNNNNNNN.wal``; each record is ``[u32 length][u32 crc32]``
followed by ``length`` bytes: a msgpack list of the message frames written by
:func:`gcr.messaging.messages.encode` (arrays as raw buffers, no pickle). A torn last record
(the process died mid-write) fails its length or CRC check and is dropped and truncated away.
"""

from __future__ import annotations

import logging
import os
import struct
import time
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgpack

from gcr.errors import GcrError
from gcr.messaging.errors import MessageError
from gcr.messaging.messages import Message, decode, encode

__all__ = ["WriteAheadLog"]

log = logging.getLogger(__name__)

_HEAD = struct.Struct("<II")
_SUFFIX = ".wal"


class WriteAheadLog:
    """Append-only records in numbered segments under ``directory``; one writer process."""

    def __init__(self, directory: str | os.PathLike, *, fsync_every_s: float = 2.0):
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.fsync_every_s = fsync_every_s
        segments = self.segments()
        self.segment = segments[-1] if segments else 0
        self._fd: int | None = None
        self._last_sync = time.monotonic()
        self.records_written = 0

    def segments(self) -> list[int]:
        out = []
        for p in self.directory.glob(f"*{_SUFFIX}"):
            try:
                out.append(int(p.stem))
            except ValueError:
                continue
        return sorted(out)

    def _path(self, segment: int) -> Path:
        return self.directory / f"{segment:08d}{_SUFFIX}"

    def _open(self) -> int:
        if self._fd is None:
            path = self._path(self.segment)
            self._truncate_torn(path)
            self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o600)
        return self._fd

    def append(self, kind: str, body: Any, meta: dict | None = None) -> None:
        """Write one record (durable against a crash of this process once this returns)."""
        frames = encode(kind, body, meta)
        payload = msgpack.packb([bytes(f) for f in frames], use_bin_type=True)
        data = _HEAD.pack(len(payload), zlib.crc32(payload)) + payload
        fd = self._open()
        view = memoryview(data)
        while view:
            n = os.write(fd, view)
            view = view[n:]
        self.records_written += 1
        now = time.monotonic()
        if now - self._last_sync >= self.fsync_every_s:
            os.fsync(fd)
            self._last_sync = now

    def append_deliveries(self, kind: str, items: list) -> None:
        """One record of stream items (:class:`~gcr.messaging.reliable.Delivery`), each with its
        ``(sender, epoch, seq)`` and kind, so that :meth:`replay_unseen` can skip what a snapshot holds."""
        self.append(
            kind,
            [d.body for d in items],
            {"items": [[d.sender, d.epoch, d.seq] for d in items], "kinds": [d.kind for d in items]},
        )

    def replay_unseen(
        self, start: int, progress: dict[str, tuple[str, int]]
    ) -> Iterator[tuple[str, str, int, Any, str]]:
        """``(sender, epoch, seq, body, kind)`` of every logged item that ``progress`` does not cover yet, oldest
        first; ``progress`` (sender → (epoch, last seq stored)) advances past each one.

        Records without per-item kinds (the learner's, before they were logged) give the record's kind.
        """
        for msg in self.replay(start):
            kinds = msg.meta.get("kinds") or [msg.kind] * len(msg.body)
            for (sender, epoch, seq), body, kind in zip(msg.meta["items"], msg.body, kinds):
                done = progress.get(sender)
                if done is not None and done[0] == epoch and seq <= done[1]:
                    continue
                yield sender, epoch, int(seq), body, kind
                progress[sender] = (epoch, int(seq))

    def rotate(self) -> int:
        """Close the current segment and start a new one; return the new segment's number.

        A snapshot taken right after ``rotate()`` holds everything in the earlier segments.
        """
        self.close()
        self.segment += 1
        self._open()
        return self.segment

    def prune(self, before: int) -> None:
        """Delete segments numbered below ``before`` (their content is in a snapshot)."""
        for seg in self.segments():
            if seg < before:
                self._path(seg).unlink(missing_ok=True)

    def replay(self, start: int = 0) -> Iterator[Message]:
        """Every intact record in segments >= ``start``, oldest first."""
        for seg in self.segments():
            if seg < start:
                continue
            for payload in self._records(self._path(seg)):
                try:
                    frames = msgpack.unpackb(payload, raw=False)
                    yield decode(frames, source=str(self._path(seg)))
                except (MessageError, ValueError, TypeError, msgpack.UnpackException) as e:
                    raise GcrError(
                        f"{self._path(seg)}: a record passed its checksum but does not decode ({e}); "
                        "the log was written by another gcr version"
                    ) from None

    @staticmethod
    def _records(path: Path) -> Iterator[bytes]:
        data = path.read_bytes()
        pos = 0
        while pos + _HEAD.size <= len(data):
            length, crc = _HEAD.unpack_from(data, pos)
            start, end = pos + _HEAD.size, pos + _HEAD.size + length
            if end > len(data) or zlib.crc32(data[start:end]) != crc:
                log.warning("%s: dropping a torn record at byte %d (the writer died mid-write)", path, pos)
                return
            yield data[start:end]
            pos = end

    @staticmethod
    def _intact_length(path: Path) -> int:
        if not path.exists():
            return 0
        data = path.read_bytes()
        pos = 0
        while pos + _HEAD.size <= len(data):
            length, crc = _HEAD.unpack_from(data, pos)
            end = pos + _HEAD.size + length
            if end > len(data) or zlib.crc32(data[pos + _HEAD.size : end]) != crc:
                break
            pos = end
        return pos

    def _truncate_torn(self, path: Path) -> None:
        if path.exists():
            good = self._intact_length(path)
            if good != path.stat().st_size:
                log.warning("%s: truncating a torn tail (%d bytes)", path, path.stat().st_size - good)
                os.truncate(path, good)

    def sync(self) -> None:
        if self._fd is not None:
            os.fsync(self._fd)
            self._last_sync = time.monotonic()

    def close(self) -> None:
        if self._fd is not None:
            try:
                os.fsync(self._fd)
            finally:
                os.close(self._fd)
                self._fd = None
