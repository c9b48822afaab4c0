"""edl.harness.telemetry: deterministic HDF5 bytes, round trip, thumbnails, refusal of foreign files."""

from __future__ import annotations

import time

import numpy as np
import pytest

from edl.errors import MocSimError
from edl.harness.telemetry import file_sha256, read_telemetry, thumbnail
from tests.edl.harness.telemetry_fake import fake_writer


def test_same_rows_give_identical_bytes(tmp_path):
    wr, _ = fake_writer()
    a = wr.write(tmp_path / "a.h5")
    time.sleep(1.1)  # HDF5 object times have 1 s resolution: a time stamp would change the bytes
    wr2, _ = fake_writer()
    b = wr2.write(tmp_path / "b.h5")
    assert a == b == file_sha256(tmp_path / "b.h5")
    wr3, _ = fake_writer(seed=1)  # different data -> different hash (the hash sees the content)
    assert wr3.write(tmp_path / "c.h5") != a


def test_round_trip(tmp_path):
    wr, _ = fake_writer()
    wr.write(tmp_path / "t.h5")
    tel = read_telemetry(tmp_path / "t.h5")
    assert tel.attrs["scenario"] == "mars-edl" and tel.attrs["nav_sensors"] == "imu+alt+moc"
    assert tel.attrs["counters"] == {"landmark_accepted": 10}
    tr = tel["truth"]
    assert tr["t_ns"].dtype == np.int64 and len(tr["t_ns"]) == 50
    np.testing.assert_array_equal(tr["r_BN_N"][:, 2], 2000.0 - 0.8 * np.arange(50))
    mf = tel["moc_fixes"]
    # each fix was placed (3, 4) px off the true projection: 5 px, times the footprint h / f_px
    np.testing.assert_allclose(np.hypot(mf["u_px"] - mf["u_true_px"], mf["v_px"] - mf["v_true_px"]), 5.0)
    np.testing.assert_allclose(mf["error_m"], 5.0 * mf["height_m"] / (256 / np.tan(np.radians(15))))
    assert tel["frames"]["thumbnails"].shape == (10, 128, 128)
    assert tel["events"]["name"][0] == b"powered_descent"


def test_thumbnail_is_the_block_mean():
    img = np.zeros((512, 512), np.float32)
    img[:4, :4] = 1.0  # one 4x4 block -> thumbnail pixel (0, 0) = 255
    img[4:8, 0:2] = 1.0  # half a block -> 127.5 -> 128 (round half to even on .5 gives 128)
    th = thumbnail(img)
    assert th.shape == (128, 128) and th[0, 0] == 255 and th[1, 0] == 128 and th[2:, :].max() == 0


def test_foreign_files_are_refused(tmp_path):
    import h5py

    with h5py.File(tmp_path / "x.h5", "w") as f:
        f["a"] = 1
    with pytest.raises(MocSimError, match="not a moc-sim telemetry file"):
        read_telemetry(tmp_path / "x.h5")
    with pytest.raises(MocSimError, match="no such file"):
        read_telemetry(tmp_path / "missing.h5")
