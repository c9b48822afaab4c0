"""correlator.schedule: filter budget, eligibility and the documented priority, on synthetic banks (specs only)."""

from __future__ import annotations

import math

import pytest

from correlator.bank import FilterSpec
from correlator.errors import CorrelatorError
from correlator.schedule import FilterScheduler, NavHint, filter_budget
from correlator.tracker import TrackState

FRAME = (512, 512)
C = (255.5, 255.5)


def spec(lid, band, sector=(0.0, 360.0)):
    return FilterSpec(lid, (0.0, 0.0, 0.0), band, sector, C)


def test_budget_is_filter_rate_over_frame_rate():
    # Seed: 1000 filters/s. 20 Hz -> 50, 30 Hz -> 33 (floor of 33.3), 25 Hz -> 40 exactly (no FP loss).
    assert filter_budget(1000, 20) == 50
    assert filter_budget(1000, 30) == 33
    assert filter_budget(1000, 25) == 40
    assert filter_budget(1000.0, 1000.0 / 7.0) == 7
    with pytest.raises(CorrelatorError, match="fewer than one per frame"):
        filter_budget(1000, 2000)
    with pytest.raises(CorrelatorError, match="frame_rate_hz"):
        filter_budget(1000, 0)


def test_eligibility_band_sector_and_frame():
    specs = [
        spec("a", (1000.0, 4000.0)),  # 0: in band
        spec("a", (4000.0, 16000.0)),  # 1: out of band at 2 km
        spec("b", (1000.0, 4000.0), (-30.0, 30.0)),  # 2: sector wraps through 0: contains 350 deg
        spec("b", (1000.0, 4000.0), (30.0, 90.0)),  # 3: 350 deg outside (beyond the 5 deg margin)
        spec("c", (1000.0, 4000.0)),  # 4: predicted outside the frame
        spec("d", (1000.0, 4000.0)),  # 5: not predicted while others are: not expected in view
    ]
    sch = FilterScheduler(specs, FRAME, frame_rate_hz=20)
    hint = NavHint(0, 2000.0, 350.0, {"a": (100, 100), "b": (300, 200), "c": (600, 10)})
    got = sch.select(hint)
    assert sorted(got.indices) == [0, 2]
    # Blind search (no pixel predictions at all): every in-band, in-sector filter is a candidate.
    blind = sch.select(NavHint(0, 2000.0, 350.0, None))
    assert sorted(blind.indices) == [0, 2, 4, 5]


def test_a_landmark_the_camera_is_not_above_is_not_scheduled():
    # A bank over the landing ellipse has landmarks on the valley's slopes, above the site: in the last
    # metres one can be higher than the camera (a campaign run: camera 19.7 m up, a landmark at 33.1 m).
    # A virtual-camera filter needs the height above its landmark (correlator.warp.hint_warp refuses the
    # frame otherwise), so the scheduler leaves it out; a landmark below the camera is scheduled as before.
    def virtual(lid, z):
        return FilterSpec(lid, (0.0, 0.0, z), (10.0, 40.0), (0.0, 360.0), C, ref_altitude_m=20.0)

    sch = FilterScheduler([virtual("high", 33.1), virtual("low", 3.0), virtual("level", 19.7)], FRAME,
                          frame_rate_hz=20)  # fmt: skip
    got = sch.select(NavHint(0, 19.7, 0.0, None))
    assert got.landmark_ids == ("low",)
    # the camera's height is the hint's altitude above the ground it is measured from
    assert set(sch.select(NavHint(0, 19.7, 0.0, None, ground_height_m=20.0)).landmark_ids) == {"low", "level",
                                                                                             "high"}


def test_search_sigmas_keep_a_landmark_predicted_just_outside_under_a_wide_prior():
    # A hint 40 px uncertain predicts "c" 60 px beyond the right edge (u = 571, frame 0..511): with
    # search_sigmas = 2 it is searched up to 80 px outside, not at 100 px; the tracker's own predictions
    # (px-level) and a tight hint keep the exact frame test.
    specs = [spec("c", (1000.0, 4000.0)), spec("e", (1000.0, 4000.0))]
    sch = FilterScheduler(specs, FRAME, frame_rate_hz=20, search_sigmas=2.0)
    wide = NavHint(0, 2000.0, 0.0, {"c": (571.0, 100.0), "e": (611.0, 100.0)}, sigma_px=40.0)
    assert sch.select(wide).indices == (0,)
    tight = NavHint(0, 2000.0, 0.0, {"c": (571.0, 100.0), "e": (611.0, 100.0)}, sigma_px=2.0)
    assert sch.select(tight).indices == ()
    assert FilterScheduler(specs, FRAME, frame_rate_hz=20).select(wide).indices == ()  # default 0: exact
    only_track = NavHint(0, 2000.0, 0.0, {}, sigma_px=40.0)
    assert sch.select(only_track, {"c": "lock"}, track_px={"c": (571.0, 100.0)}).indices == ()
    with pytest.raises(CorrelatorError, match="search_sigmas"):
        FilterScheduler(specs, FRAME, frame_rate_hz=20, search_sigmas=-1.0)


def test_band_margin_widens_band():
    sch = FilterScheduler([spec("a", (1000.0, 4000.0))], FRAME, frame_rate_hz=20, band_margin=0.05)
    assert sch.select(NavHint(0, 4150.0)).indices == (0,)  # 4150 < 4000 * 1.05 = 4200
    assert sch.select(NavHint(0, 4250.0)).indices == ()
    assert sch.select(NavHint(0, 955.0)).indices == (0,)  # 955 > 1000 * 0.95 = 950


def test_visibility_score_matches_documented_formula():
    s = spec("a", (1000.0, 4000.0), (0.0, 90.0))
    sch = FilterScheduler([s], FRAME, frame_rate_hz=20)
    # Independent evaluation of the documented factors at h = 1500 m, rotation 60 deg, pixel (100, 300):
    edge = min(100, 511 - 100, 300, 511 - 300) / 255.5
    band = 1 - 0.5 * min(1, abs(math.log(1500 / 2000.0)) / (0.5 * math.log(4.0)))
    sector = 1 - 0.5 * min(1, abs(60 - 45) / 45)
    assert sch.visibility(s, 1500.0, 60.0, (100, 300)) == pytest.approx(edge * band * sector, rel=1e-12)
    # The band factor is 1 at the band's geometric centre and 0.5 at its ends; sector 0.5 at its ends.
    assert sch.visibility(s, 2000.0, 45.0, None) == pytest.approx(1.0)
    assert sch.visibility(s, 4000.0, 0.0, None) == pytest.approx(0.25)


def test_priority_locked_first_then_visibility_and_budget():
    specs = [spec(k, (1000.0, 4000.0)) for k in "abcde"]
    # Budget 3 (1000 filters/s at 333 Hz): 5 eligible landmarks compete.
    sch = FilterScheduler(specs, FRAME, frame_rate_hz=1000 / 3)
    assert sch.budget == 3
    px = {"a": (20, 256), "b": (256, 256), "c": (200, 256), "d": (100, 256), "e": (60, 256)}
    hint = NavHint(0, 2000.0, 0.0, px)
    # No tracks: by edge distance (all else equal): b (255.5 px), c (200), d (100); e, a dropped.
    free = sch.select(hint)
    assert free.indices == (1, 2, 3) and free.dropped == (4, 0)
    assert free.classes == ("candidate",) * 3
    # 'a' is locked (near the edge, lowest visibility) and 'e' is coasting: both go first, in that order.
    got = sch.select(hint, {"a": TrackState.LOCK, "e": "coast", "d": "acquire"})
    assert got.indices == (0, 4, 3) and got.classes == ("lock", "coast", "acquire")
    assert got.dropped == (1, 2)
    # acquire=False: only landmarks with tracks are scheduled, even with spare budget.
    assert sch.select(hint, {"c": "lock"}, acquire=False).indices == (2,)


def test_coverage_before_redundancy():
    # Landmark a has 3 sector filters that all cover 10 deg (with overlap), b has 1. Budget 2: a's best
    # and b's only filter, not two filters of a.
    specs = [
        spec("a", (1000.0, 4000.0), (-40.0, 40.0)),  # 0: centre 0 deg: best for a at 10 deg
        spec("a", (1000.0, 4000.0), (-10.0, 70.0)),  # 1: centre 30
        spec("a", (1000.0, 4000.0), (0.0, 360.0)),  # 2: full circle (sector factor 1)
        spec("b", (1000.0, 4000.0), (0.0, 360.0)),  # 3
    ]
    sch = FilterScheduler(specs, FRAME, frame_rate_hz=500)
    hint = NavHint(0, 2000.0, 10.0, {"a": C, "b": (100, 100)})
    got = sch.select(hint)
    assert sch.budget == 2
    assert got.indices == (2, 3)  # a's full-circle filter scores 1 > 0.875 (filter 0); then b
    assert got.dropped == (0, 1)  # then a's extras by score: 0 (0.875) before 1 (0.667)
    assert got.scores[0] == pytest.approx(1.0)


def test_tracked_landmark_uses_tracker_prediction_when_nav_has_none():
    specs = [spec("a", (1000.0, 4000.0))]
    sch = FilterScheduler(specs, FRAME, frame_rate_hz=20, edge_margin_px=8)
    hint = NavHint(0, 2000.0, 0.0, {})
    assert sch.select(hint, {"a": "lock"}, track_px={"a": (200, 200)}).indices == (0,)
    assert sch.select(hint, {"a": "lock"}, track_px={"a": (3, 200)}).indices == ()  # within edge margin


def test_scheduler_input_errors():
    with pytest.raises(CorrelatorError, match="bank"):
        FilterScheduler([], FRAME, frame_rate_hz=20)
    with pytest.raises(CorrelatorError, match="edge_margin_px"):
        FilterScheduler([spec("a", (1.0, 2.0))], FRAME, frame_rate_hz=20, edge_margin_px=300)
    with pytest.raises(CorrelatorError, match="altitude_m"):
        NavHint(0, -5.0)
    with pytest.raises(CorrelatorError, match="t_ns"):
        NavHint(0.5, 100.0)
    with pytest.raises(CorrelatorError, match=r"predicted_px\['a'\]"):
        NavHint(0, 100.0, 0.0, {"a": (1.0, float("nan"))})
