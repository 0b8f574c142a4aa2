"""The dependency-free TensorBoard writer produces valid TFRecord event files."""

import struct

import pytest

from gcr.runtime.tblog import EventWriter, crc32c, read_scalars


def test_crc32c_known_value():
    assert crc32c(b"123456789") == 0xE3069283  # the standard CRC-32C check value
    assert crc32c(b"") == 0


def test_scalars_round_trip_and_checksums(tmp_path):
    with EventWriter(tmp_path) as w:
        w.add_scalars(10, {"train/success": 0.5, "phi/mean": 0.25, "skip/nan": float("nan"), "skip/none": None})
        w.add_scalars(20, {"train/success": 1.0})
    assert read_scalars(w.path) == [(10, "train/success", 0.5), (10, "phi/mean", 0.25), (20, "train/success", 1.0)]
    data = bytearray(w.path.read_bytes())
    data[-6] ^= 1
    w.path.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="checksum"):
        read_scalars(w.path)


def test_tensorboard_reads_our_files_when_installed(tmp_path):
    ea = pytest.importorskip("tensorboard.backend.event_processing.event_accumulator")
    with EventWriter(tmp_path) as w:
        for step in range(3):
            w.add_scalars(step, {"train/return": float(step)})
    acc = ea.EventAccumulator(str(tmp_path))
    acc.Reload()
    assert [(e.step, e.value) for e in acc.Scalars("train/return")] == [(0, 0.0), (1, 1.0), (2, 2.0)]
    assert struct.calcsize("<Q") == 8
