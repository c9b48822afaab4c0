"""edl.ground.pyrender_view: the second renderer agrees with MuJoCo and with the projection on where map points land.

Scene: two analytic levels (3 km and 1 km, relief slopes ~2 %) whose texture carries bright Gaussian
landmarks (sigma 1.5 m) on a uniform background at known map points. Each landmark is located in both
renders by a background-subtracted intensity centroid; the truth is ``CameraTruth.project`` of the point
on the terrain surface (bilinear height of the finest level containing it).
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from edl.errors import RenderError
from edl.ground.pyrender_view import check_gl_platform, grid_mesh, import_pyrender
from edl.terrain.scene import calibration_levels, camera_rig_xml, terrain_mjcf
from edl.truth.camera import CameraRenderer, terrain_height

BG, AMP, SIGMA = 0.2, 0.7, 1.5
# jittered 80 m grid: landmarks never overlap (>= 40 m apart = 55 px at the highest pose)
_g = np.arange(-440.0, 441.0, 80.0)
POINTS = np.stack(np.meshgrid(_g, _g), -1).reshape(-1, 2) + np.random.default_rng(11).uniform(
    -20, 20, (_g.size**2, 2)
)


def _dots(x, y, texel):
    out = np.full((y.size, x.size), BG)
    for px, py in POINTS:
        out += AMP * np.outer(np.exp(-0.5 * ((y - py) / SIGMA) ** 2), np.exp(-0.5 * ((x - px) / SIGMA) ** 2))
    return np.clip(out, 0.0, 1.0)


@pytest.fixture(scope="module")
def both(gl):
    pytest.importorskip("pyrender", reason="pyrender is not installed (scripts/setup.sh)")
    from edl.ground.pyrender_view import PyrenderView

    levels = calibration_levels(
        n_levels=2, extent0_m=3000.0, ratio=3.0, n=65, texture_factor=32, relief=3e-3, texture=_dots
    )
    scene = terrain_mjcf(levels)
    model = mujoco.MjModel.from_xml_string(camera_rig_xml(scene), assets=scene.assets)
    data = mujoco.MjData(model)
    cam = CameraRenderer(model, scene, "nav_cam")
    view = PyrenderView(scene, cam.intrinsics)
    yield model, data, cam, view, levels
    cam.close()  # MuJoCo first: on EGL pyrender's delete() terminates the shared display
    view.close()


def _centroid(gray, u, v, r=6):
    iu, iv = int(np.floor(u)), int(np.floor(v))
    w = gray[iv - r : iv + r + 1, iu - r : iu + r + 1].astype(np.float64)
    w = np.clip(w - (BG * 255.0 + 3.0), 0.0, None)  # background + 3 DN (quantisation, sampling)
    jj, ii = np.meshgrid(np.arange(iu - r, iu + r + 1) + 0.5, np.arange(iv - r, iv + r + 1) + 0.5)
    return (w * jj).sum() / w.sum(), (w * ii).sum() / w.sum()


POSES = [
    # (position, (yaw, pitch, roll) deg of the mocap body): nadir, and tilted + spun
    ((0.0, 0.0, 700.0), (0.0, 0.0, 0.0)),
    ((40.0, -30.0, 650.0), (35.0, 8.0, -6.0)),
    ((-20.0, 25.0, 420.0), (-120.0, -5.0, 10.0)),
]


@pytest.mark.gl
@pytest.mark.parametrize("pos, ypr", POSES)
def test_renderers_and_projection_agree_on_landmarks_within_half_a_pixel(both, pos, ypr):
    # Bar: the two renderers agree on where map points project within 0.5 px [measured <= 0.001 px], and
    # each agrees with the projection function [<= 0.12 px: centroid of a ~3 px blob on a sloped surface,
    # the same in both renderers].
    from scipy.spatial.transform import Rotation

    model, data, cam, view, levels = both
    data.mocap_pos[0] = pos
    data.mocap_quat[0] = Rotation.from_euler("zyx", ypr, degrees=True).as_quat(scalar_first=True)
    mujoco.mj_forward(model, data)
    fm = cam.render(data)
    fp = view.render(fm.truth.r_CN_N, fm.truth.R_NC)
    assert fp.truth.level == fm.truth.level
    pts = np.c_[POINTS, [terrain_height(levels, x, y) for x, y in POINTS]]
    uv = fm.truth.project(pts)
    inside = np.all((uv > 10) & (uv < 502), axis=1)
    assert inside.sum() >= 6, "too few landmarks in view"  # 8 at the lowest pose, 17 at the others
    gm, gp = fm.rgb[..., 0], fp.rgb[..., 0]
    for u, v in uv[inside]:
        cm, cp = np.array(_centroid(gm, u, v)), np.array(_centroid(gp, u, v))
        assert np.abs(cm - cp).max() < 0.5
        assert np.abs(cm - (u, v)).max() < 0.5
        assert np.abs(cp - (u, v)).max() < 0.5


@pytest.mark.gl
def test_renderers_agree_on_radiance_and_depth(both):
    # Same mesh, texture, pose and intrinsics: images equal to within rasteriser rounding (mean |diff|
    # <= 0.5 DN; measured ~0), depths within 1e-4 relative (float32 depth buffers).
    model, data, cam, view, _ = both
    data.mocap_pos[0] = (10.0, 5.0, 800.0)
    data.mocap_quat[0] = (1.0, 0.0, 0.0, 0.0)
    mujoco.mj_forward(model, data)
    fm = cam.render(data)
    fp = view.render(fm.truth.r_CN_N, fm.truth.R_NC)
    assert np.abs(fm.rgb.astype(int) - fp.rgb.astype(int)).mean() <= 0.5
    assert np.nanmax(np.abs(fm.depth / fp.depth - 1.0)) < 1e-4
    assert fm.truth.znear_m == fp.truth.znear_m and fm.truth.zfar_m == fp.truth.zfar_m


def test_grid_mesh_matches_the_mujoco_hfield_geometry():
    levels = calibration_levels(n_levels=1, extent0_m=100.0, n=5, texture_factor=2, relief=0.05)
    v = terrain_mjcf(levels).variants[0]
    pos, uv, faces = grid_mesh(v)
    np.testing.assert_allclose(pos[:, 2].reshape(5, 5), levels[0].height_m, atol=1e-4)
    assert pos[0, 0] == pytest.approx(-50.0) and pos[-1, 1] == pytest.approx(50.0)  # SW first, NE last
    assert uv[0].tolist() == [0.0, 0.0] and uv[-1].tolist() == [1.0, 1.0]
    assert faces.shape == (2 * 16, 3) and faces.max() == 24
    # counter-clockwise seen from above (normals up), as MuJoCo draws the hfield top
    a, b, c = pos[faces[:, 0]], pos[faces[:, 1]], pos[faces[:, 2]]
    assert np.all(np.cross(b - a, c - a)[:, 2] > 0)


def test_gl_platform_clash_is_refused_and_the_default_follows_mujoco():
    env = {"MUJOCO_GL": "egl"}
    assert check_gl_platform(env) == "egl" and env["PYOPENGL_PLATFORM"] == "egl"
    with pytest.raises(RenderError, match="PYOPENGL_PLATFORM=osmesa"):
        check_gl_platform({"MUJOCO_GL": "osmesa", "PYOPENGL_PLATFORM": "egl"})


def test_import_restores_the_numpy_infty_alias():
    pr = import_pyrender()
    assert np.inf == np.inf
    # pyrender's Mesh.bounds uses np.infty; it must work on this numpy
    m = pr.Mesh([pr.Primitive(positions=np.eye(3, dtype=np.float32), indices=np.array([[0, 1, 2]]))])
    np.testing.assert_allclose(m.bounds, [[0, 0, 0], [1, 1, 1]])


@pytest.mark.gl
def test_closing_a_pyrender_view_leaves_other_renderers_working():
    # pyrender's own delete() calls eglTerminate on the process-wide display; import_pyrender patches it.
    # Before the patch the second view below failed with EGL_NOT_INITIALIZED.
    import os

    if os.environ.get("PYOPENGL_PLATFORM") != "egl":
        pytest.skip("the trap is EGL's; this session renders on another platform")
    pytest.importorskip("pyrender", reason="pyrender is not installed (scripts/setup.sh)")
    from edl.ground.pyrender_view import PyrenderView
    from edl.terrain.scene import calibration_levels, terrain_mjcf
    from edl.truth.camera import CameraIntrinsics

    scene = terrain_mjcf(calibration_levels())
    intr = CameraIntrinsics()
    a = PyrenderView(scene, intr)
    b = PyrenderView(scene, intr)
    a.close()
    c = PyrenderView(scene, intr)  # a new context after a close
    pose = (np.array([0.0, 0.0, 500.0]), np.eye(3))
    for v in (b, c):
        frame = v.render(*pose)
        assert frame.rgb.std() > 0  # a real picture, not an empty buffer
    b.close()
    c.close()


@pytest.mark.gl
def test_meshes_are_drawn_in_scene_order_so_a_pose_renders_the_same_bits_in_every_renderer():
    """pyrender draws opaque meshes in the iteration order of a set of nodes (their memory addresses) and
    resolves equal depths (a level's seam with its sunk parent) by draw order: the same pose rendered
    differently from one renderer to the next (a bank's validation frames, hence its tuning metric,
    changed between processes). PyrenderView draws in the scene's own order (its variants, then the
    backdrop) in every renderer, and a pose crossing a level boundary gives the same bits in each."""
    pytest.importorskip("pyrender", reason="pyrender is not installed (scripts/setup.sh)")
    from edl.ground.pyrender_view import PyrenderView
    from edl.truth.camera import CameraIntrinsics

    scene = terrain_mjcf(calibration_levels(n_levels=3, extent0_m=3000.0, ratio=3.0, n=65))
    intr = CameraIntrinsics()
    expected = [v.geom for v in scene.variants] + (
        [scene.backdrop_geom] if scene.backdrop_mesh is not None else []
    )
    # a tilted view from the finest level's edge: the fine level, its sunk parent and the coarse one in view
    half = scene.variants[-1].half_extent_m
    t = np.radians(35.0)
    R = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(t), -np.sin(t)], [0.0, np.sin(t), np.cos(t)]])
    pose = (np.array([0.0, -0.9 * half, 600.0]), R)
    frames, ballast = [], []
    for _ in range(6):
        ballast.append([object() for _ in range(97)])  # move the next renderer's nodes to other addresses
        view = PyrenderView(scene, intr)
        drawn = [n.mesh.name for n in view._renderer._renderer._sorted_mesh_nodes(view._scene)]
        assert drawn == expected
        frames.append(view.render(*pose).rgb)
        view.close()
    for f in frames[1:]:
        assert np.array_equal(f, frames[0])


@pytest.mark.gl
def test_a_level_that_fills_the_frame_is_drawn_alone_with_the_same_bits(both, monkeypatch):
    """PyrenderView draws the finest level alone (no sunk parent, no backdrop) when
    edl.truth.camera.level_covers_frame proves it fills every pixel, as the flight camera does: the RGB and
    depth are the same bits as the level set's (measured on mars-edl's map: 1.4-1.7x faster a view), and a
    pose that sees past the level's edge still draws the set."""
    import edl.ground.pyrender_view as pv

    view = both[3]
    inside = (np.array([30.0, -20.0, 250.0]), np.eye(3))  # nadir, 1 km level, footprint ~134 m
    edge = (np.array([0.0, -450.0, 700.0]), np.eye(3))  # footprint crosses the 1 km level's edge
    n0 = view.solo_frames
    solo = view.render(*inside, level=1)
    assert view.solo_frames == n0 + 1
    view.render(*edge, level=1)
    assert view.solo_frames == n0 + 1  # the set there
    monkeypatch.setattr(pv, "level_covers_frame", lambda *a, **k: False)
    full = view.render(*inside, level=1)
    assert solo.rgb.std() > 0
    assert np.array_equal(solo.rgb, full.rgb) and np.array_equal(solo.depth, full.depth)
