"""edl.ground.plan: bands, geometry, landmark saliency, and the `moc-sim bank` CLI on a tiny scenario."""

from __future__ import annotations

import itertools
import math
import shutil

import numpy as np
import pytest

from edl.errors import ScenarioError
from edl.ground import plan as bp
from edl.terrain.level import TerrainLevel
from edl.truth.camera import CameraIntrinsics
from tests.edl.ground._bank_cases import H_HI, H_LO


def test_bands_cover_the_range_with_equal_ratios_no_wider_than_asked():
    bands = bp.altitude_bands(55_000.0, 20.0, 1.3)
    # contiguous, highest first, exactly [20, 55000]
    assert bands[0][1] == 55_000.0 and bands[-1][0] == 20.0
    assert all(math.isclose(a[0], b[1]) for a, b in itertools.pairwise(bands))
    ratios = [hi / lo for lo, hi in bands]
    assert max(ratios) <= 1.3 + 1e-9
    # the fewest bands that do it: ceil(ln 2750 / ln 1.3) = 31
    assert len(bands) == math.ceil(math.log(55_000 / 20) / math.log(1.3))


@pytest.mark.parametrize(
    "rot,tilt,az", [(0.0, 0.0, 0.0), (37.0, 0.0, 0.0), (-120.0, 9.0, 45.0), (200.0, 14.0, 300.0)]
)
def test_look_at_pose_puts_the_landmark_on_the_principal_point(rot, tilt, az):
    intr = CameraIntrinsics(512, 512, 30.0)
    L = np.array([120.0, -40.0, 12.0])
    r, R = bp.look_at_pose(L, 3000.0, rot, tilt, az)
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-12) and np.linalg.det(R) > 0
    uv = bp.project(L[None], intr, r, R)[0]
    assert np.allclose(uv, intr.principal_point, atol=1e-9)  # exact by construction (boresight through L)
    assert math.isclose(r[2] - L[2], 3000.0, rel_tol=1e-12)  # altitude above the landmark
    # the scheduler's rotation of this pose is the rotation it was asked for (mod 360), tilted or not
    assert math.isclose((bp.scene_rotation_deg(R) - rot + 180) % 360 - 180, 0.0, abs_tol=1e-9)


def test_scene_rotation_follows_the_roll_exactly_at_any_tilt():
    # A roll rho about the boresight rotates the image by rho, so the rotation the device undoes must change
    # by rho too, even 45 deg off nadir (the parachute phase); the x-axis azimuth (an earlier definition)
    # misses by up to 19 deg there. Nadir: equals -psi, the azimuth of x_C.
    L = np.zeros(3)
    for tilt, az in ((0.0, 0.0), (30.0, 70.0), (45.0, 200.0)):
        _, R0 = bp.look_at_pose(L, 5000.0, 0.0, tilt, az)
        for rho in (-150.0, -20.0, 35.0, 170.0):
            c, s_ = math.cos(math.radians(rho)), math.sin(math.radians(rho))
            Rz = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
            d = bp.scene_rotation_deg(R0 @ Rz) - bp.scene_rotation_deg(R0)
            assert math.isclose(abs((d + 180) % 360 - 180), abs(rho), abs_tol=1e-9)
    psi = math.radians(25.0)
    R = np.array([[math.cos(psi), -math.sin(psi), 0], [math.sin(psi), math.cos(psi), 0], [0, 0, 1.0]])
    assert math.isclose(bp.scene_rotation_deg(R), -25.0, abs_tol=1e-9)


def test_sight_geometry_reproduces_the_pose_position():
    # the training views are rendered from the nominal poses' lines of sight: look_at_pose with the geometry
    # sight_geometry gives must put the camera exactly where the pose is
    L = np.array([300.0, -120.0, 40.0])

    class Pose:
        r_CN_N = np.array([-2500.0, 900.0, 7800.0])

    h, nadir, az = bp.sight_geometry(L, Pose)
    r, _ = bp.look_at_pose(L, h, 0.0, nadir, az)
    np.testing.assert_allclose(r, Pose.r_CN_N, atol=1e-6)
    assert 20.0 < nadir < 30.0  # 2.9 km off at 7.8 km up


def test_the_pointed_virtual_camera_is_the_training_camera_at_the_flight_position():
    # The device's pointed warp (correlator.warp.PointedWarp) must turn a flight frame into exactly the
    # view the bank's training camera (look_at_pose from the same position, north-up, scaled by h / h_ref)
    # would take: a pure rotation about the optical centre, so exact for points at any depth (relief
    # +-30 m here). Independent constructions (the warp's K R K^-1 against a projection through
    # look_at_pose's camera): agree to 1e-6 px. The landmark 6-13 deg off-axis, the shift-only similarity it
    # replaces misses by up to 5.5 px over the points (measured; bound > 2 px).
    from correlator.warp import FrameWarp, pointed_warp

    intr = CameraIntrinsics(512, 512, 30.0)
    c = (255.5, 255.5)
    rng = np.random.default_rng(7)
    L = np.array([40.0, -25.0, 10.0])
    worst_sim = 0.0
    for r, yaw, aim in [
        ((300.0, 200.0, 1500.0), 30.0, (290.0, -175.0)),
        ((-150.0, 60.0, 900.0), -100.0, (-80.0, 65.0)),
        ((80.0, -300.0, 1200.0), 170.0, (240.0, 155.0)),
    ]:
        r = np.asarray(r)
        # a flight attitude: the camera at r looking at the ground point L + aim, spun by yaw; L off-axis
        A = np.array([L[0] + aim[0], L[1] + aim[1], 0.0])
        g = bp.sight_geometry(A, type("P", (), {"r_CN_N": r}))
        r_a, R_NC = bp.look_at_pose(A, g[0], yaw, g[1], g[2])
        np.testing.assert_allclose(r_a, r, atol=1e-6)
        uv_L = bp.project(L[None], intr, r, R_NC)[0]
        off = math.degrees(math.acos(-(R_NC.T @ (L - r))[2] / np.linalg.norm(L - r)))
        assert np.all((uv_L > 0) & (uv_L < 512)) and 5.0 < off < 20.0, (uv_L, off)
        h, nadir, az = bp.sight_geometry(L, type("P", (), {"r_CN_N": r}))
        r_t, R_t = bp.look_at_pose(L, h, 0.0, nadir, az)
        np.testing.assert_allclose(r_t, r, atol=1e-6)
        zoom = h / 1000.0
        w = pointed_warp(zoom, R_NC, intr.f_px, c, uv_L - 0.5)
        P = L + np.column_stack(
            [rng.uniform(-60, 60, 50), rng.uniform(-60, 60, 50), rng.uniform(-30, 30, 50)]
        )
        got = w.to_virtual(bp.project(P, intr, r, R_NC) - 0.5)
        want = np.asarray(c) + zoom * (bp.project(P, intr, r_t, R_t) - 0.5 - np.asarray(c))
        np.testing.assert_allclose(got, want, atol=1e-6)
        sim = FrameWarp(zoom, bp.scene_rotation_deg(R_NC), c, tuple(uv_L - 0.5))
        worst_sim = max(
            worst_sim, float(np.abs(sim.to_virtual(bp.project(P, intr, r, R_NC) - 0.5) - want).max())
        )
    assert worst_sim > 2.0, worst_sim


def test_bands_narrow_only_where_two_landmarks_do_not_stay_in_view(monkeypatch):
    # A stand-in for choose_landmarks: two landmarks stay in view over a band of ratio <= 1.5 above 4 km
    # (the parachute's swing), over any band up to the asked ratio below. The planner must take ratio 2
    # where it can, narrow (2 -> 1.41 -> 1.19 -> 1.1) above 4 km, and end exactly at h_min.
    def fake(levels, intr, span, band_m, cfg, *, band_index=0):
        lo, hi = band_m
        ok = hi / lo <= 1.5 + 1e-9 or hi <= 4000.0
        lms = (bp.Landmark("a", (0, 0, 0), 1.0), bp.Landmark("b", (9, 9, 0), 1.0)) if ok else ()
        return bp.BandPlan((lo, hi), (0,), lms, 0.0, len(lms))

    monkeypatch.setattr(bp, "choose_landmarks", fake)
    cfg = bp.BankPlanConfig(band_ratio=2.0)
    bands = [b.band_m for b in bp._adaptive_bands(None, None, [], 8000.0, 300.0, cfg)]
    assert bands[0] == pytest.approx((8000.0 / 2**0.5, 8000.0)) and bands[-1][0] == 300.0
    assert all(math.isclose(a[0], b[1]) for a, b in itertools.pairwise(bands))
    for lo, hi in bands:
        assert hi / lo <= (1.5 if hi > 4000.0 else 2.0) * (1 + 1e-9) or lo == 300.0
    assert max(hi / lo for lo, hi in bands if hi <= 4000.0) == pytest.approx(2.0)


def test_no_band_is_trained_below_the_minimum_reference_height(monkeypatch):
    # The last band must be trainable (h_ref = sqrt(h_lo h_hi) >= min_reference_altitude_m) and end at
    # h_min: a band whose lower edge would leave an untrainable rest stops at top = min_ref^2 / h_min
    # instead, and [h_min, top] (h_ref = min_ref) closes the descent. mars-edl's numbers (h_min 20 m,
    # min_ref 30 m, ratio 2.83): 97-275 m, then 34-97 m would leave 20-34 m (h_ref 26 m) to be served by
    # zooming the 57 m filters out to 0.35 at the 20 m hover (measured: a 10-frame gap there on seed 2);
    # with the rule 45-97 m and 20-45 m (h_ref 30 m, zoom 0.67 at 20 m).
    def fake(levels, intr, span, band_m, cfg, *, band_index=0):
        lms = (bp.Landmark("a", (0, 0, 0), 1.0), bp.Landmark("b", (9, 9, 0), 1.0))
        return bp.BandPlan(tuple(band_m), (0,), lms, 0.0, 2)

    monkeypatch.setattr(bp, "choose_landmarks", fake)
    cfg = bp.BankPlanConfig(band_ratio=2.8284, min_reference_altitude_m=30.0)
    plans = bp._adaptive_bands(None, None, [], 275.0, 20.0, cfg)
    got = [b.band_m for b in plans]
    assert len(got) == 3 and got[0] == pytest.approx((275.0 / 2.8284, 275.0))
    assert got[1] == pytest.approx((45.0, 275.0 / 2.8284)) and got[2] == pytest.approx((20.0, 45.0))
    assert bp.reference_height_m(got[2]) == pytest.approx(30.0)
    # every band but the last serves 30 % below itself (serve_below: the hand-off overlap)
    assert plans[0].serve_to_m == pytest.approx(0.7 * got[0][0]) and plans[-1].served_m == got[-1]
    # the band that reaches that top exactly closes the descent (defaults: min_ref 40 m, top 80 m)
    plans = bp._adaptive_bands(None, None, [], 178.5, 20.0, bp.BankPlanConfig())
    assert np.allclose([b.band_m for b in plans], [(80.0, 178.5), (20.0, 80.0)])
    # where the rest cannot be kept trainable, the band above serves it by zooming out (its band_m's lower
    # end), its reference height unchanged: a 60 m descent at min_ref 40 m
    plans = bp._adaptive_bands(None, None, [], 60.0, 20.0, bp.BankPlanConfig(band_ratio=2.0))
    assert [b.band_m for b in plans] == [(30.0, 60.0)] and plans[0].served_m == (20.0, 60.0)
    cfg0 = bp.BankPlanConfig(band_ratio=2.0, min_reference_altitude_m=0.0, serve_below=0.0)
    off = bp._adaptive_bands(None, None, [], 178.5, 20.0, cfg0)
    assert [b.band_m for b in off][-1] == (20.0, 44.625)  # 0: every band trained (the 20-45 m one too)
    assert all(b.served_m == b.band_m for b in off)
    with pytest.raises(ScenarioError, match="min_reference_altitude_m"):
        bp.BankPlanConfig(min_reference_altitude_m=-1.0)


def test_an_extra_site_does_not_count_as_a_trackable_landmark(monkeypatch):
    # site_every_band adds the site to a band whose nominal poses lose it (BandPlan.extra): the band's
    # width must still be set by the trackable landmarks alone (here two stay in view only over ratio 1.19).
    def fake(levels, intr, span, band_m, cfg, *, band_index=0):
        lo, hi = band_m
        n = 2 if hi / lo <= 1.2 else 1
        lms = [bp.Landmark(f"l{k}", (k, 0, 0), 1.0) for k in range(n)]
        lms.append(bp.Landmark("site", (0, 0, 0), 1.0))
        lms = tuple(lms)
        return bp.BandPlan((lo, hi), (0,), lms, 0.0, n, extra=1)

    monkeypatch.setattr(bp, "choose_landmarks", fake)
    plans = bp._adaptive_bands(None, None, [], 8000.0, 5000.0, bp.BankPlanConfig())
    assert all(b.band_m[1] / b.band_m[0] <= 1.2 or b.band_m[0] == 5000.0 for b in plans)
    assert all(len(b.landmarks) - b.extra == 2 for b in plans[:-1])


def test_a_band_takes_the_ratio_with_the_fewest_filters_per_log_altitude(monkeypatch):
    # A stand-in where ratio 2 needs 3 landmarks to keep two in view in every pose (a sweep: they follow
    # each other) and ratio 1.41 needs 2: 3 / ln 2 = 4.3 filters per unit of log-altitude beats
    # 2 / ln 1.41 = 5.8, so the planner must take the wide band with 3; a plan whose cover is short of 2
    # (ratio 2 with only 2 landmarks here) is never taken while a complete one exists.
    def fake(levels, intr, span, band_m, cfg, *, band_index=0):
        lo, hi = band_m
        wide = hi / lo > 1.5
        n = 3 if wide else 2
        lms = tuple(bp.Landmark(f"l{k}", (9.0 * k, 0, 0), 1.0) for k in range(n))
        return bp.BandPlan((lo, hi), (0,), lms, 0.0, 0 if wide else 2, min_cover=2)

    monkeypatch.setattr(bp, "choose_landmarks", fake)
    cfg = bp.BankPlanConfig(band_ratio=2.0, serve_below=0.0)
    plans = bp._adaptive_bands(None, None, [], 8000.0, 1000.0, cfg)
    assert [b.band_m for b in plans] == [(4000.0, 8000.0), (2000.0, 4000.0), (1000.0, 2000.0)]
    assert all(len(b.landmarks) == 3 for b in plans)

    def short(levels, intr, span, band_m, cfg, *, band_index=0):
        lo, hi = band_m
        lms = (bp.Landmark("a", (0, 0, 0), 1.0), bp.Landmark("b", (9, 9, 0), 1.0))
        return bp.BandPlan((lo, hi), (0,), lms, 0.0, 0, min_cover=1 if hi / lo > 1.5 else 2)

    monkeypatch.setattr(bp, "choose_landmarks", short)
    plans = bp._adaptive_bands(None, None, [], 8000.0, 4000.0, cfg)
    assert all(b.band_m[1] / b.band_m[0] < 1.5 and b.cover == 2 for b in plans)


def test_a_sweeping_camera_gets_landmarks_that_follow_each_other():
    """The powered-descent pitch-over: over the band the boresight sweeps 28 deg across the ground (the
    30 deg frame), so no ground point stays in view in every pose; the planner must chain landmarks so that
    every pose still sees two of them (checked here by projecting them into every pose)."""
    rng = np.random.default_rng(5)
    noise = (0.3 + 0.05 * rng.standard_normal((512, 512))).astype(np.float32)
    levels = [_level(noise)]  # 2 km of white-noise texture, 4 m texels, flat at z = 0
    intr = CameraIntrinsics(512, 512, 30.0)
    poses = []
    for k, th in enumerate(np.linspace(-14.0, 14.0, 29)):
        h = 1100.0 - 100.0 * k / 28
        _, R = bp.look_at_pose(np.zeros(3), h, 0.0)
        t = math.radians(th)  # tilt the boresight about the north axis, camera kept at (0, 0, h)
        Ry = np.array([[math.cos(t), 0.0, math.sin(t)], [0.0, 1.0, 0.0], [-math.sin(t), 0.0, math.cos(t)]])
        poses.append(bp.TrajectoryPoint(k, np.array([0.0, 0.0, h]), Ry @ R, h, "powered_descent", True))
    cfg = bp.BankPlanConfig(site_every_band=False)
    band = bp.choose_landmarks(levels, intr, poses, (1000.0, 1100.0), cfg)
    assert band.candidates == 0  # no candidate stays in view over the whole sweep
    pts = np.array([lm.r_LN_N for lm in band.landmarks])
    seen = bp.in_view(pts, intr, poses, cfg.edge_margin_px).sum(axis=0)
    assert seen.min() >= 2 and band.cover == seen.min()
    assert 3 <= len(band.landmarks) <= cfg.max_landmarks_per_band


def test_ellipse_offsets_lie_on_the_rings_of_the_probability_ellipse():
    """The outer ring is the 99 % ellipse of a 2-D normal: (a/σa)² + (c/σc)² = -2 ln 0.01 (3.035²); the
    inner ring half of it, half a step rotated; (0, 0) plans the nominal alone."""
    cfg = bp.BankPlanConfig(ellipse_sigma_m=(1270.0, 1090.0), ellipse_points=8, ellipse_rings=2)
    off = np.array(bp.ellipse_offsets(cfg))
    assert off.shape == (16, 2)
    r2 = (off[:, 0] / 1270.0) ** 2 + (off[:, 1] / 1090.0) ** 2
    k2 = -2.0 * math.log(0.01)
    np.testing.assert_allclose(r2[:8], k2 / 4, rtol=1e-12)
    np.testing.assert_allclose(r2[8:], k2, rtol=1e-12)
    ang = np.degrees(np.arctan2(off[:, 1] / 1090.0, off[:, 0] / 1270.0)) % 360.0
    np.testing.assert_allclose(ang[:8], np.arange(8) * 45.0, atol=1e-9)
    np.testing.assert_allclose(ang[8:], np.arange(8) * 45.0 + 22.5, atol=1e-9)
    assert bp.ellipse_offsets(bp.BankPlanConfig()) == []
    with pytest.raises(ScenarioError, match="ellipse_sigma_m"):
        bp.BankPlanConfig(ellipse_sigma_m=(-1.0, 0.0))


def test_an_ellipse_bank_keeps_two_landmarks_in_view_from_every_dispersed_flight():
    """Nadir poses descending 1100 -> 1000 m over the site, and the same descent moved to 8 points of the
    99 % ellipse of a (150, 100) m delivery error (455 x 303 m: most of a 590 m footprint). The nominal-only
    plan leaves dispersed poses with fewer than two landmarks in view; planned over every flight, every
    pose of every flight sees two, with more landmarks (the filter count grows with the ellipse)."""
    rng = np.random.default_rng(5)
    noise = (0.3 + 0.05 * rng.standard_normal((512, 512))).astype(np.float32)
    levels = [_level(noise)]  # 2 km of white-noise texture, 4 m texels, flat at z = 0
    intr = CameraIntrinsics(512, 512, 30.0)
    cfg = bp.BankPlanConfig(
        site_every_band=False, ellipse_sigma_m=(150.0, 100.0), ellipse_rings=1, max_landmarks_per_band=32
    )

    def descent(dx, dy, track):
        out = []
        for k in range(11):
            h = 1100.0 - 10.0 * k
            _, R = bp.look_at_pose(np.array([dx, dy, 0.0]), h, 0.0)
            out.append(bp.TrajectoryPoint(k, np.array([dx, dy, h]), R, h, "powered_descent", True, track))
        return out

    nominal = descent(0.0, 0.0, 0)
    flights = [descent(a, c, i) for i, (a, c) in enumerate(bp.ellipse_offsets(cfg), start=1)]
    every = nominal + [p for f in flights for p in f]
    alone = bp.choose_landmarks(levels, intr, nominal, (1000.0, 1100.0), cfg)
    pts = np.array([lm.r_LN_N for lm in alone.landmarks])
    assert bp.in_view(pts, intr, nominal, cfg.edge_margin_px).sum(axis=0).min() >= 2
    assert bp.in_view(pts, intr, every, cfg.edge_margin_px).sum(axis=0).min() < 2
    band = bp.choose_landmarks(levels, intr, every, (1000.0, 1100.0), cfg)
    pts = np.array([lm.r_LN_N for lm in band.landmarks])
    seen = bp.in_view(pts, intr, every, cfg.edge_margin_px).sum(axis=0)
    assert seen.min() >= 2 and band.cover == seen.min()
    assert len(band.landmarks) > len(alone.landmarks)


def test_scene_rotation_sign_matches_the_image():
    """A point north of the landmark appears rotated counter-clockwise (as displayed) by the rotation."""
    intr = CameraIntrinsics(512, 512, 30.0)
    L = np.zeros(3)
    r, R = bp.look_at_pose(L, 1000.0, 30.0)
    uv = bp.project(np.array([[0.0, 100.0, 0.0]]), intr, r, R)[0] - intr.principal_point
    # north-up reference: straight up (v negative). ccw by 30 deg as displayed -> towards the left (u < 0)
    ang = math.degrees(math.atan2(-uv[1], uv[0]))
    assert math.isclose(ang, 90.0 + 30.0, abs_tol=1e-6)


def _level(shaded: np.ndarray, spacing: float = 4.0) -> TerrainLevel:
    n = shaded.shape[0]
    x0 = -(n - 1) / 2 * spacing
    return TerrainLevel(
        0, spacing, x0, x0, np.zeros((n, n), np.float32), shaded, shaded, np.zeros((n, n), np.float32)
    )


def test_saliency_prefers_a_unique_texture_to_a_periodic_one():
    """A white-noise texture matches itself only in place (high PSR); a grating with a period shorter than
    the search region matches itself one period away as well as in place, so the self-test is ambiguous."""
    rng = np.random.default_rng(3)
    noise = (0.3 + 0.05 * rng.standard_normal((512, 512))).astype(np.float32)
    yy, xx = np.mgrid[0:512, 0:512]
    grating = (0.3 + 0.05 * np.sin(2 * np.pi * xx / 16.0) * np.sin(2 * np.pi * yy / 16.0)).astype(np.float32)
    p = 4.0  # one texel per pixel
    s_noise = bp.saliency_psr([_level(noise)], 0.0, 0.0, p, 24.0, sector_deg=20.0)
    s_grat = bp.saliency_psr([_level(grating)], 0.0, 0.0, p, 24.0, sector_deg=20.0)
    # noise: the normalised correlation elsewhere is ~N(0, 1/sqrt(patch pixels)); PSR is far above 10
    assert s_noise > 10.0
    assert s_grat < 0.5 * s_noise


def test_config_refuses_unknown_keys_and_bad_values():
    with pytest.raises(ScenarioError, match=r"unknown key.*band_ratoi"):
        bp.BankPlanConfig.from_dict({"band_ratoi": 2})
    with pytest.raises(ScenarioError, match="sector_deg"):
        bp.BankPlanConfig.from_dict({"sector_deg": 50.0})  # does not divide 360
    with pytest.raises(ScenarioError, match="band_ratio"):
        bp.BankPlanConfig.from_dict({"band_ratio": 1.0})
    with pytest.raises(ScenarioError, match=r"max_landmarks_per_band.*landmarks_per_band \(3\)"):
        bp.BankPlanConfig.from_dict({"landmarks_per_band": 3, "max_landmarks_per_band": 2})
    with pytest.raises(ScenarioError, match=r"nominal = 'guidance'.*\['guided', 'truth'\]"):
        bp.BankPlanConfig.from_dict({"nominal": "guidance"})


@pytest.mark.gl
@pytest.mark.slow
def test_cli_build_loads_and_a_tampered_copy_is_refused(tiny_cli_bank, tmp_path, capsys):
    """``moc-sim bank build`` of the tiny scenario (run once per session: tests/edl/ground/conftest.py,
    whose bank test_descent_eval flies), ``bank show``, and a tampered copy refused."""
    from correlator.bank import FilterBank
    from edl.cli import main

    out, stdout = tiny_cli_bank
    assert "2 filters planned" in stdout and f"wrote {out}: 2 filters" in stdout
    bank = FilterBank.load(out)
    # one band (300/231 = 1.3 = the band ratio), one sector (no spin), two landmarks: the site first
    assert bank.landmark_ids[0] == "site" and len(bank.landmark_ids) == 2
    ((lo, hi),) = {e.spec.band_m for e in bank.entries}
    # the band ends at the lowest nominal pose above min_altitude_m: 10 Hz frames of a profile whose
    # altitude falls by exp(-0.1 s / 7.86 s) = 1.3 % per frame
    assert hi == H_HI and H_LO <= lo <= H_LO * 1.013
    assert all(e.slm is not None and e.slm["type"] == "bipolar_real" for e in bank.entries)
    assert main(["bank", "show", str(out), "--out", str(tmp_path / "sheet.png")]) == 0
    assert (tmp_path / "sheet.png").stat().st_size > 1000
    bad = tmp_path / "tampered"
    shutil.copytree(out, bad)
    raw = bytearray((bad / "filters.safetensors").read_bytes())
    raw[-5] ^= 0x01  # one bit of one filter value
    (bad / "filters.safetensors").write_bytes(bytes(raw))
    capsys.readouterr()
    assert main(["bank", "show", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "refused" in err and "checksum mismatch" in err and "moc-sim bank build" in err


def test_a_plan_beyond_max_filters_is_refused_with_the_count(tiny):
    """The tiny segment needs 2 filters (2 landmarks, 1 band, 1 sector); with max_filters = 1 the plan is
    refused and the message gives the count and the limit."""
    from edl.config.scenario import load_scenario

    sc = load_scenario(tiny)
    sc = sc.with_overrides(bank={**sc.bank, "max_filters": 1})
    levels = bp.terrain_levels(sc)
    with pytest.raises(ScenarioError, match=r"2 filters needed .* max_filters = 1"):
        bp.plan_bank(sc, levels, altitude_range_m=(H_LO, H_HI))


@pytest.mark.slow
def test_the_guided_nominal_pitches_over_like_the_guidance_law_and_ends_on_the_target():
    """mars-edl-terminal planned on its own closed loop (``nominal = "guided"``: guidance and attitude
    control on the true state) against the truth-state controller: the minimum-fuel divert of the
    guidance law brakes on its tilt cone (tilt_max 40 deg), the truth controller on its 20 deg limit.
    At 1.7 km the guided tilt is 33 deg (the flown MOC-aided descent 34 deg), the truth controller's 19 deg.
    On the true state the last pose must be over the target (0.6 m at 20 m): a nominal flown on
    navigation drifts wider than the 21 m footprint at 40 m (26 m off here with ideal sensors)."""
    from edl.config.scenario import load_scenario

    sc = load_scenario("mars-edl-terminal")
    levels = bp.terrain_levels(sc)
    tilts = {}
    for mode in ("guided", "truth"):
        s = sc.with_overrides(bank={**sc.bank, "nominal": mode})
        traj = bp.nominal_trajectory(s, levels=levels)
        hs = np.array([p.altitude_m for p in traj])
        p = traj[int(np.argmin(abs(hs - 1700.0)))]
        tilts[mode] = math.degrees(math.acos(p.R_NC[2, 2]))  # boresight -z_C
        if mode == "guided":
            assert traj[-1].altitude_m < 20.0 and np.hypot(*traj[-1].r_CN_N[:2]) < 3.0
            assert traj[0].phase == "entry" and any(q.phase == "powered_descent" for q in traj)
    assert tilts["guided"] > 30.0 and tilts["truth"] < 21.0
