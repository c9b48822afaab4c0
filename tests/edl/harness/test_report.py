"""edl.harness.report: the paper's Table 1, binning of measured fix errors, report files, annotated video."""

from __future__ import annotations

import numpy as np
import pytest

from edl.harness.report import (
    PAPER_TABLE1,
    annotated_frames,
    pixel_resolution_m,
    table1_rows,
    write_comparison,
    write_report,
)
from edl.harness.summary import RunSummary
from edl.harness.telemetry import read_telemetry
from tests.edl.harness.telemetry_fake import fake_writer


@pytest.mark.parametrize("h, p_paper", sorted(PAPER_TABLE1.items()))
def test_formula_reproduces_the_seed_table_1(h, p_paper):
    # the seed rounds: 104.7 -> 104, 52.3 -> 50, 10.47 -> 10, 1.047 -> 1 (within 5 %)
    assert pixel_resolution_m(h) == pytest.approx(p_paper, rel=0.05)
    assert pixel_resolution_m(h) == pytest.approx(2 * h * np.tan(np.radians(15)) / 512, rel=1e-12)


@pytest.fixture()
def tel(tmp_path):
    wr, _ = fake_writer()
    wr.write(tmp_path / "t.h5")
    return read_telemetry(tmp_path / "t.h5")


def test_table1_bins_the_measured_errors(tel):
    rows = table1_rows(tel, 30.0, 512)
    by_h = {r["height_m"]: r for r in rows}
    # the fake descent spans 2000 -> 1961 m: every fix falls in the 2 km row, 5 px off each
    assert by_h[2000.0]["fixes"] == 10 and sum(r["fixes"] for r in rows) == 10
    assert by_h[2000.0]["median_error_px"] == pytest.approx(5.0)
    h = np.median(tel["moc_fixes"]["height_m"])
    assert by_h[2000.0]["median_error_m"] == pytest.approx(5.0 * h / (256 / np.tan(np.radians(15))), rel=1e-6)
    assert by_h[1000.0]["fixes"] == 0 and by_h[1000.0]["median_error_m"] is None


def test_report_files(tmp_path, tel):
    s = RunSummary("mars-edl", 1, "imu+alt+moc", True, 3.0, 0.5, 200.0, 0.9, 10, 9, 1, 1.0, 50.0, 10.0, None)
    files = write_report(tel.path, tmp_path / "rep", summary=s)
    for key in ("summary", "trajectory", "altitude", "nav_error", "psr_altitude", "table1", "video"):
        assert files[key].is_file() and files[key].stat().st_size > 0, key
    assert "| 2 km |" in (tmp_path / "rep" / "table1.md").read_text()


def test_video_marks_fix_and_truth_where_they_are(tel):
    frames = annotated_frames(tel, scale=2)
    assert len(frames) == 10
    _, img = frames[0]
    mf = tel["moc_fixes"]
    k = 256 / 512
    u, v = round(mf["u_px"][0] * k), round(mf["v_px"][0] * k)
    assert tuple(img[v, u]) == (255, 0, 0)  # LOCK fix: red cross centre
    ut, vt = round(mf["u_true_px"][0] * k), round(mf["v_true_px"][0] * k)
    assert tuple(img[vt - 5, ut]) == (0, 255, 0)  # true pixel: green square edge, 5 px from its centre


def test_video_skips_a_true_pixel_that_does_not_exist(tmp_path):
    # a fix whose landmark has no true pixel (behind the camera: NaN) is drawn, its truth mark skipped
    # (regression: the full mars-edl MOC run crashed writing camera.mp4 on round(NaN))
    wr, _ = fake_writer()
    mf = wr.rows["moc_fixes"]
    mf["u_true_px"][0] = mf["v_true_px"][0] = float("nan")
    wr.write(tmp_path / "t.h5")
    frames = annotated_frames(read_telemetry(tmp_path / "t.h5"), scale=2)
    assert len(frames) == 10
    u, v = round(mf["u_px"][0] * 0.5), round(mf["v_px"][0] * 0.5)
    assert tuple(frames[0][1][v, u]) == (255, 0, 0)


def test_comparison(tmp_path):
    mk = lambda s, e: RunSummary("m", 1, s, True, e, 0.5, 200.0, 0.0, 0, 0, 0, e, 50.0, 10.0, None)  # noqa: E731
    files = write_comparison([mk("imu", 2900.0), mk("imu+alt", 2950.0), mk("imu+alt+moc", 2.0)], tmp_path)
    text = files["table"].read_text()
    assert "| imu+alt+moc | True | 2.00 |" in text and files["plot"].is_file()


def test_tracking_summary_counts_locks_gaps_and_lock_fix_errors(tmp_path):
    """Ten MOC frames of a synthetic descent (1000 -> 955 m) with known fix states and pixel offsets:
    acquire, acquire (the M-of-N start), lock 0.5 px x 2, nothing (a 1-frame gap), lock 5 px, lock 0.3 px
    x 4. By hand: locked 7/10, correct (<= 3 px) 6/10, one start gap of 2 frames and one other gap of 1;
    LOCK fixes 0.3 x 4, 0.5 x 2, 5: median 0.3 px, p95 = the 95th percentile of those 7 (numpy's linear
    interpolation: 0.5 + 0.7 x 4.5 = 3.65 px)."""
    from types import SimpleNamespace as NS

    from edl.config.scenario import load_scenario
    from edl.harness.report import format_tracking, tracking_summary
    from edl.harness.telemetry import TelemetryWriter
    from edl.truth.camera import CameraIntrinsics, CameraTruth

    wr = TelemetryWriter(load_scenario("mars-edl"), "imu+alt+moc", (0.0, 0.0, 1.35))
    intr = CameraIntrinsics(512, 512, 30.0)
    r_L = np.array([20.0, -10.0, 0.0])
    plan = [("acquire", 0.5), ("acquire", 0.5), ("lock", 0.5), ("lock", 0.5), (None, 0.0), ("lock", 5.0)]
    plan += [("lock", 0.3)] * 4
    truths = {}
    for i, (state, off) in enumerate(plan):
        t = i * 100_000_000
        z = 1000.0 - 5.0 * i
        truth = CameraTruth(np.array([0.0, 0.0, z]), np.eye(3), intr, 3, 1.0, 1e4, z)
        truths[t] = truth
        fixes = ()
        if state is not None:
            uv = truth.project(r_L[None])[0]
            fixes = (
                NS(
                    landmark_id="site",
                    u=uv[0] + off,
                    v=uv[1],
                    psr=50.0,
                    state=NS(value=state),
                    r_LN_N=tuple(r_L),
                ),
            )
        wr.moc_frame(t, NS(fixes=fixes, locked=("site",) if state == "lock" else ()), 2, truths)
    wr.finish(counters={})
    wr.write(tmp_path / "t.h5")
    s = tracking_summary(read_telemetry(tmp_path / "t.h5"))
    assert s["covered_frames"] == 10
    assert s["locked"] == pytest.approx(0.7) and s["correct"] == pytest.approx(0.6)
    assert [(g["frames"], g["start_gap"]) for g in s["gaps"]] == [(2, True), (1, False)]
    assert s["handoff_gap_frames"] == 1
    assert s["fixes"] == 7 and s["median_px"] == pytest.approx(0.3)
    assert s["p95_px"] == pytest.approx(3.65)
    # 1000 m itself opens the band above (bands are [lo, hi))
    assert [(b["band_m"], b["frames"]) for b in s["bands"]] == [((1000.0, 2000.0), 1), ((500.0, 1000.0), 9)]
    assert "M-of-N start" in format_tracking(s) and "| 500–1000 m | 9 |" in format_tracking(s)
