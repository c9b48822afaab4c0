"""edl.truth.camera: intrinsics, projection, level of detail, clipping, and a rendered descent measured from its frames.

The descent flies a mocap camera straight down over the analytic calibration pyramid
(``edl.terrain.scene.calibration_levels``: 8 levels, 40 km -> 18 m, nesting ratio 3, 2048 texels per level
side, multi-scale gratings of known wavelengths and orientations) from 55 km to 20 m.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from edl.errors import RenderError
from edl.terrain.scene import GratingPattern, calibration_levels, camera_rig_xml, terrain_mjcf
from edl.truth.camera import (
    CameraFrame,
    CameraIntrinsics,
    CameraRenderer,
    CameraTruth,
    clip_planes,
    required_texels,
    sampling_margin,
    select_level,
    terrain_height,
)

PATTERN = GratingPattern(min_texels=2.0)


# ---------------------------------------------------------------------------------------------- intrinsics


def test_intrinsics_match_the_seed_table():
    # Seed, Table 1: f = 30 deg, N = 512 -> p = 2 h tan(15 deg) / 512 = 1.0467e-3 h; its rows (h = 100 km,
    # 50 km, 10 km, 1 km) print p = 104, 50, 10, 1 m/px (rounded; 50 km -> 52.3 is printed as 50).
    intr = CameraIntrinsics(512, 512, 30.0)
    assert intr.f_px == pytest.approx(256.0 / math.tan(math.radians(15.0)), rel=1e-12)
    assert intr.principal_point == (256.0, 256.0)
    for h, p_paper, tol in ((100e3, 104.0, 0.01), (10e3, 10.0, 0.05), (1e3, 1.0, 0.05)):
        assert intr.footprint_m(h) == pytest.approx(p_paper, rel=tol)
    # the image half-width seen at 1 m depth is tan(15 deg) -> 256 px
    uv, depth = intr.project_camera([[math.tan(math.radians(15.0)), 0.0, -1.0]])
    assert uv[0, 0] == pytest.approx(512.0, abs=1e-9) and depth[0] == 1.0


def test_project_and_rays_are_inverse_and_follow_the_pixel_convention():
    intr = CameraIntrinsics(640, 480, 40.0)
    rng = np.random.default_rng(3)
    uv = rng.uniform([0, 0], [640, 480], size=(50, 2))
    rays = intr.ray_C(uv)
    back, depth = intr.project_camera(rays * 7.0)
    np.testing.assert_allclose(back, uv, atol=1e-9)  # exact inverse up to rounding
    assert np.all(depth > 0)
    # x_C right -> u grows, y_C up -> v shrinks (v counts rows down from the top edge)
    (u1, v1), (u2, v2) = intr.project_camera([[0.1, 0.0, -1.0], [0.0, 0.1, -1.0]])[0]
    assert u1 > 320 and v1 == pytest.approx(240) and u2 == pytest.approx(320) and v2 < 240
    assert np.isnan(intr.project_camera([[0.0, 0.0, 1.0]])[0]).all()  # behind the camera


def test_truth_projection_of_a_rotated_pose_matches_an_independent_formula():
    # Independent construction: camera looking along the unit vector b with image-up ~ north.
    b = np.array([0.3, -0.2, -1.0])
    b /= np.linalg.norm(b)
    x_c = np.cross(b, [0.0, 1.0, 0.0])
    x_c /= np.linalg.norm(x_c)
    y_c = np.cross(x_c, b)
    R_NC = np.stack([x_c, y_c, -b], axis=1)
    r = np.array([100.0, -50.0, 800.0])
    truth = CameraTruth(r, R_NC, CameraIntrinsics(), 0, 1.0, 1e4, 800.0)
    p = r + 500.0 * b + 20.0 * x_c - 10.0 * y_c  # 500 m ahead, 20 m right, 10 m down in the image
    f = CameraIntrinsics().f_px
    uv = truth.project([p])[0]
    np.testing.assert_allclose(uv, [256 + f * 20 / 500, 256 + f * 10 / 500], atol=1e-9)


def test_intrinsics_validation_names_the_field():
    with pytest.raises(RenderError, match="fovy_deg"):
        CameraIntrinsics(512, 512, 0.0)
    with pytest.raises(RenderError, match="width"):
        CameraIntrinsics(0, 512, 30.0)


# --------------------------------------------------------------------------------------- level of detail


@pytest.fixture(scope="module")
def levels():
    return calibration_levels(texture=PATTERN)


def test_level_choice_keeps_the_ground_at_least_as_fine_as_the_footprint(levels):
    intr = CameraIntrinsics()
    # nesting ratio 3, coverage 1.25, N = 512 -> a parent shown just before a switch needs >= 1920 texels;
    # the calibration pyramid has (65 - 1) * 32 = 2048.
    assert (levels[0].n - 1) * levels[0].texture_factor >= required_texels(3.0, 1.25, 512)
    alts = np.geomspace(55e3, 20.0, 60)
    for alt, k, texel, p in sampling_margin(levels, intr, alts):
        assert texel <= p, f"altitude {alt:.1f} m: level {k} texel {texel:.4g} m coarser than p {p:.4g} m"
    ks = [row[1] for row in sampling_margin(levels, intr, alts)]
    assert ks == sorted(ks) and ks[0] == 0 and ks[-1] == len(levels) - 1  # monotone, uses every level


def test_level_choice_keeps_the_footprint_inside_the_drawn_level(levels):
    intr = CameraIntrinsics()
    rng = np.random.default_rng(0)
    for _ in range(200):
        alt = float(np.exp(rng.uniform(np.log(30.0), np.log(50e3))))
        tilt = np.radians(rng.uniform(0, 20))
        az = rng.uniform(0, 2 * np.pi)
        c, s = np.cos(tilt), np.sin(tilt)
        Rx = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
        Rz = np.array([[np.cos(az), -np.sin(az), 0], [np.sin(az), np.cos(az), 0], [0, 0, 1]])
        R = Rz @ Rx
        r = np.array([rng.uniform(-0.05, 0.05) * alt, rng.uniform(-0.05, 0.05) * alt, alt])
        k = select_level(levels, intr, r, R)
        # every corner ray must hit the ground inside level k (independent check on the true terrain plane)
        corners = intr.ray_C([(0, 0), (512, 0), (512, 512), (0, 512)]) @ R.T
        z0 = terrain_height(levels, r[0], r[1])
        hits = r + corners * ((z0 - r[2]) / corners[:, 2])[:, None]
        if k > 0:
            assert all(levels[k].contains(x, y) for x, y, _ in hits)
        if k + 1 < len(levels):  # and the next finer level would not contain the scaled footprint
            nxt = levels[k + 1]
            lo, hi = hits[:, :2].min(0), hits[:, :2].max(0)
            ctr, half = (lo + hi) / 2, (hi - lo) / 2 * 1.25
            assert not (nxt.contains(*(ctr - half)) and nxt.contains(*(ctr + half)))


def test_clip_planes_bracket_the_visible_ground(levels):
    intr = CameraIntrinsics()
    for alt in (55e3, 10e3, 1e3, 50.0, 20.0):
        r = (0.0, 0.0, terrain_height(levels, 0, 0) + alt)
        k = select_level(levels, intr, r, np.eye(3))
        zn, zf, h = clip_planes(levels, intr, r, np.eye(3), k)
        assert h == pytest.approx(alt, rel=1e-9)
        # relief of the calibration pyramid is ~1e-3 of the wavelength: the ground lies at ~h everywhere
        assert zn < 0.5 * alt and zf > 1.2 * alt / math.cos(math.hypot(*intr.half_angles_rad))


# ------------------------------------------------------------------------------------------- rendering


@pytest.fixture(scope="module")
def rig(levels, gl):
    scene = terrain_mjcf(levels)
    model = mujoco.MjModel.from_xml_string(camera_rig_xml(scene), assets=scene.assets)
    data = mujoco.MjData(model)
    cam = CameraRenderer(model, scene, "nav_cam")
    yield model, data, cam, levels
    cam.close()


def _frame(rig, alt, *, level=None, xy=(0.0, 0.0), geoms=None):
    model, data, cam, levels = rig
    data.mocap_pos[0] = [xy[0], xy[1], terrain_height(levels, *xy) + alt]
    data.mocap_quat[0] = [1, 0, 0, 0]
    mujoco.mj_forward(model, data)
    return cam.render(data, level=level, geoms=geoms)


def _measured_sampling(gray: np.ndarray, p_expected: float) -> list[tuple[float, float]]:
    """Ground sampling measured from the frame: the image period of each grating of known wavelength.

    For each grating whose period should lie in [6, 48] px, the strongest Hann-windowed spectral peak in a
    +-30 % radial window around its known orientation is refined by parabolic interpolation; the measured
    sampling is wavelength x measured spatial frequency. Returns [(period_px, p_measured / p_expected)].
    """
    n = gray.shape[0]
    win = np.hanning(n)
    G = np.abs(np.fft.fft2((gray - gray.mean()) * win[:, None] * win[None, :]))
    out = []
    for j, lam in enumerate(PATTERN.wavelengths()):
        period = lam / p_expected
        if not 6.0 <= period <= 48.0:
            continue
        th = PATTERN.orientation_rad(j)
        ku, kv = n * math.cos(th) / period, -n * math.sin(th) / period  # image v points south
        best = None
        for dv in range(-10, 11):
            for du in range(-10, 11):
                iu, iv = round(ku) + du, round(kv) + dv
                if abs(math.hypot(iu, iv) / math.hypot(ku, kv) - 1.0) > 0.3:
                    continue
                if abs(math.remainder(math.atan2(-iv, iu) - th, math.pi)) > math.radians(8):
                    continue
                if best is None or G[iv % n, iu % n] > best[0]:
                    best = (G[iv % n, iu % n], iu, iv)
        _, iu, iv = best

        def parabola(a, b, c):
            return 0.5 * (a - c) / (a - 2 * b + c)

        du = parabola(G[iv % n, (iu - 1) % n], G[iv % n, iu % n], G[iv % n, (iu + 1) % n])
        dv = parabola(G[(iv - 1) % n, iu % n], G[iv % n, iu % n], G[(iv + 1) % n, iu % n])
        f = math.hypot(iu + du, iv + dv) / n
        out.append((period, lam * f / p_expected))
    return out


@pytest.mark.gl
def test_descent_frames_show_the_footprint_scale_within_10_percent(rig):
    # Bar: ground sampling measured FROM THE FRAMES matches p = 2 h tan(f/2) / N within 10 % at several
    # altitudes, 55 km -> 20 m (measured here: within 0.7 %).
    levels = rig[3]
    intr = rig[2].intrinsics
    used = set()
    for alt in (55e3, 20e3, 10e3, 3e3, 1e3, 300.0, 100.0, 50.0, 20.0):
        fr = _frame(rig, alt)
        used.add(fr.truth.level)
        p = intr.footprint_m(fr.truth.height_m)
        assert fr.truth.height_m == pytest.approx(alt, rel=1e-9)
        res = _measured_sampling(fr.gray, float(p))
        assert len(res) >= 2, f"altitude {alt}: too few gratings in [6, 48] px"
        for period, ratio in res:
            assert abs(ratio - 1.0) < 0.10, f"altitude {alt} m, period {period:.1f} px: p ratio {ratio:.4f}"
        # the depth buffer agrees with the camera height at the centre (hfield size[2]/pos.z per level):
        # 0.5 % as measured in docs/stack.md across 55 km -> 30 m
        assert float(np.median(fr.depth[250:262, 250:262])) == pytest.approx(alt, rel=5e-3)
        assert np.isfinite(fr.depth).all(), f"altitude {alt}: part of the frame clipped or empty"
    assert len(used) >= 6  # the descent really crossed the level switches
    assert max(used) == len(levels) - 1


def _switch_altitude(levels, intr, k):
    """Bisect the altitude where select_level goes from k-1 (above) to k (below), nadir over the site."""
    z0 = terrain_height(levels, 0, 0)
    lo, hi = 1.0, 60e3
    for _ in range(60):
        mid = math.sqrt(lo * hi)
        if select_level(levels, intr, (0, 0, z0 + mid), np.eye(3)) >= k:
            lo = mid
        else:
            hi = mid
    return lo


@pytest.mark.gl
def test_level_switches_leave_no_step_in_image_statistics(rig):
    # At each switch the same pose is rendered with the outgoing and the incoming level set, and compared
    # with the change one frame of descent causes (0.4 % in altitude: the paper's ~7 km/s at 55 km sampled
    # at 30 frames/s). Tolerances, with the measured values on this stack in brackets:
    #  - mean: |step| <= 0.005 (1.3 DN) [0.0031 at every switch: the textures' own means over the view agree
    #    to 3e-6; the texture filter minifying the incoming level's near-Nyquist gratings brightens slightly];
    #  - contrast: |std step| / std <= 3 %: the incoming level only adds gratings with periods < ~4 px,
    #    which texture filtering attenuates [<= 0.8 %];
    #  - pixels: rms(switch step) <= 0.7 x rms(one-frame descent change): a switch changes
    #    the picture less than the motion between two frames does, so no jump is visible [0.30 - 0.44].
    # The finer level's edge must also lie outside the frame (no seam in view).
    _, _, cam, levels = rig
    intr = cam.intrinsics
    for k in range(1, len(levels)):
        hs = _switch_altitude(levels, intr, k)
        out = _frame(rig, hs * 0.999, level=k - 1).gray  # outgoing level, same pose
        new = _frame(rig, hs * 0.999)
        assert new.truth.level == k
        inc = new.gray
        moved = _frame(rig, hs * 0.999 * 1.004, level=k).gray  # one frame earlier in the descent
        assert abs(float(inc.mean() - out.mean())) <= 0.005, f"switch {k}: mean step"
        assert abs(float(inc.std() / out.std()) - 1.0) <= 0.03, f"switch {k}: contrast step"
        step = float(np.sqrt(np.mean((inc - out) ** 2)))
        motion = float(np.sqrt(np.mean((inc - moved) ** 2)))
        assert step <= 0.7 * motion, f"switch {k}: rms step {step:.4f} vs one-frame motion {motion:.4f}"
        x0, x1, y0, y1 = levels[k].bounds_m
        edge = [
            (x, y, float(levels[k].height_at(x, y))) for x, y in ((x0, 0.0), (x1, 0.0), (0.0, y0), (0.0, y1))
        ]
        uv = new.truth.project(edge)
        # the four edge midpoints of the incoming level, on its surface, are off-frame
        assert all(u < 0 or u > 512 or v < 0 or v > 512 for u, v in uv), f"switch {k}: level edge in view"


@pytest.mark.gl
def test_offscreen_buffer_too_small_names_the_fix(levels):
    scene = terrain_mjcf(levels[:2])
    xml = camera_rig_xml(scene, width=512, height=512, offscreen=(256, 256))
    model = mujoco.MjModel.from_xml_string(xml, assets=scene.assets)
    with pytest.raises(RenderError, match=r'<visual><global offwidth="512" offheight="512"/></visual>'):
        CameraRenderer(model, scene, "nav_cam")
    with pytest.raises(RenderError, match="not in the model"):
        CameraRenderer(model, scene, "no_such_camera")


@pytest.mark.gl
def test_sunk_parent_variant_removes_z_fighting(rig):
    # Level 3 (1.48 km) seen from 5.5 km fills the middle of the frame, level 2 around it. Inside level 3
    # (one level-2 cell in from its edge) the frame drawn with {L3, L2 sunk} must equal the frame with L3
    # alone (<= 1 DN: rasteriser rounding), while {L3, L2 full} shows the coarse level poking through
    # (docs/stack.md's z-fighting) - which proves the comparison can fail.
    levels = rig[3]
    k = 3
    fr_sunk = _frame(rig, 5500.0, level=k, geoms=("terrain_L3", "terrain_L2_sunk"))
    fr_child = _frame(rig, 5500.0, level=k, geoms=("terrain_L3",))
    fr_full = _frame(rig, 5500.0, level=k, geoms=("terrain_L3", "terrain_L2"))
    x0, x1, y0, y1 = levels[k].bounds_m
    m = levels[k - 1].spacing_m
    (u0, v0), (u1, v1) = fr_sunk.truth.project([(x0 + m, y1 - m, 0.0), (x1 - m, y0 + m, 0.0)])
    box = (slice(math.ceil(v0) + 2, math.floor(v1) - 2), slice(math.ceil(u0) + 2, math.floor(u1) - 2))
    assert 100 < box[0].stop - box[0].start < 400  # the child really is a part of the frame
    a, b, c = (f.rgb[box].astype(int) for f in (fr_sunk, fr_child, fr_full))
    assert np.abs(a - b).max() <= 1
    assert np.mean(np.abs(c - b).max(axis=2) > 2) > 0.01


def test_finest_level_alone_when_it_fills_the_frame_gives_the_same_image(rig):
    # CameraRenderer draws the finest level without its sunk parent when covers_frame proves the level fills
    # every pixel (~60 % of the cost per frame). Over random descent poses (30 m - 50 km, tilt <= 20 deg,
    # any azimuth, offsets), the frame must equal the one drawn with the whole level set (<= 1 DN, the
    # rasteriser rounding of test_sunk_parent_variant_removes_z_fighting). Control: one level finer than
    # the choice does not fill the frame; covers_frame must say so, and that level alone must really leave
    # part of the frame to its parent (so the comparison can fail).
    model, data, cam, levels = rig
    rng = np.random.default_rng(3)
    solo = needed = 0
    for _ in range(40):
        alt = float(np.exp(rng.uniform(np.log(30.0), np.log(50e3))))
        tilt, az = np.radians(rng.uniform(0, 20)), rng.uniform(0, 2 * np.pi)
        xy = rng.uniform(-0.05, 0.05, 2) * alt
        data.mocap_pos[0] = [xy[0], xy[1], terrain_height(levels, *xy) + alt]
        data.mocap_quat[0] = [math.cos(az / 2) * math.cos(tilt / 2), math.cos(az / 2) * math.sin(tilt / 2),
                              math.sin(az / 2) * math.sin(tilt / 2), math.sin(az / 2) * math.cos(tilt / 2)]  # fmt: skip
        mujoco.mj_forward(model, data)
        before = cam.solo_frames
        auto = cam.render(data)
        k = auto.truth.level
        whole = cam.render(data, level=k, geoms=[g for g in cam.scene.level_set(k) if g in cam._geom_ids])
        if cam.solo_frames > before:
            solo += 1
            assert np.abs(auto.rgb.astype(int) - whole.rgb.astype(int)).max() <= 1, (alt, k)
        else:
            np.testing.assert_array_equal(auto.rgb, whole.rgb)
        f = k + 1
        if f < len(levels):
            r, R = cam.pose(data)
            assert not cam.covers_frame(f, r, R)
            fine = [g for g in cam.scene.level_set(f) if g in cam._geom_ids]
            a = cam.render(data, level=f, geoms=[fine[0]]).rgb.astype(int)
            b = cam.render(data, level=f, geoms=fine).rgb.astype(int)
            needed += np.mean(np.abs(a - b).max(axis=2) > 2) > 1e-3
    print(f"level alone in {solo} of 40 poses; a finer level needed its parent in {needed}")
    assert solo >= 20, solo
    assert needed >= 10, needed
    # looking at the horizon the level can never fill the frame
    side = data.mocap_quat[0].copy()
    data.mocap_quat[0] = [math.cos(math.radians(40)), math.sin(math.radians(40)), 0, 0]  # 80 deg tilt
    mujoco.mj_forward(model, data)
    r, R = cam.pose(data)
    assert not cam.covers_frame(select_level(levels, cam.intrinsics, r, R), r, R)
    data.mocap_quat[0] = side


@pytest.mark.gl
def test_flight_camera_does_not_see_the_radar_altimeter_ray(levels):
    # MuJoCo draws rangefinder rays by default; the altimeter's lies on the boresight and put a bright line
    # through the centre of every flight frame (its site sits beside the camera, 0.6 m here). Same frame with
    # the ray drawing flag on and off.
    scene = terrain_mjcf(levels)
    xml = camera_rig_xml(scene).replace(
        '<camera name="nav_cam"', '<site name="alt" pos="0.6 0 0" zaxis="0 0 -1"/><camera name="nav_cam"', 1
    )
    xml = xml.replace("</mujoco>", '<sensor><rangefinder site="alt"/></sensor></mujoco>')
    assert '<site name="alt"' in xml
    model = mujoco.MjModel.from_xml_string(xml, assets=scene.assets)
    data = mujoco.MjData(model)
    data.mocap_pos[0] = (0.0, 0.0, terrain_height(levels, 0, 0) + 300.0)
    mujoco.mj_forward(model, data)
    cam = CameraRenderer(model, scene, "nav_cam", depth=False)
    try:
        assert cam._opt.flags[mujoco.mjtVisFlag.mjVIS_RANGEFINDER] == 0
        off = np.asarray(cam.render(data).rgb, dtype=np.int32)
        cam._opt.flags[mujoco.mjtVisFlag.mjVIS_RANGEFINDER] = 1
        on = np.asarray(cam.render(data).rgb, dtype=np.int32)
    finally:
        cam.close()
    assert np.abs(on - off).max() > 50  # the ray is visible when drawn: the check can fail
    assert np.abs(on - off)[:, :200].max() == 0  # ... and only near the centre (nothing else changed)


def test_gray_is_the_channel_mean_bit_for_bit():
    # CameraFrame.gray computes ((r + g + b) / 3) / 255 in float32 (the sum of three uint8 is exact):
    # equal bit for bit to numpy's float32 mean of the channels / 255, on every code triple's extremes
    # and a random frame
    rng = np.random.default_rng(5)
    rgb = rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)
    rgb[0, :3] = [[0, 0, 0], [255, 255, 255], [255, 0, 1]]
    fr = CameraFrame(rgb, None, None)
    ref = rgb.astype(np.float32).mean(axis=2) / 255.0
    assert fr.gray.dtype == np.float32 and np.array_equal(fr.gray, ref)
    assert fr.gray[0, 0] == 0.0 and fr.gray[0, 1] == 1.0
