"""edl.terrain.scene: hfield heights and placement, texture registration, sunk variants, backdrop, errors."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from edl.errors import TerrainError
from edl.terrain.level import TerrainLevel
from edl.terrain.scene import (
    HIDDEN_GROUP,
    SHOWN_GROUP,
    Backdrop,
    calibration_levels,
    camera_rig_xml,
    grid_texture,
    sunk_heights,
    terrain_mjcf,
)


@pytest.fixture(scope="module")
def small():
    # 3 levels, 6 km -> 667 m, strong relief (slopes ~ 2 pi 0.02) so height errors would show
    levels = calibration_levels(n_levels=3, extent0_m=6000.0, ratio=3.0, n=33, texture_factor=8, relief=0.02)
    scene = terrain_mjcf(levels, backdrop=Backdrop())
    model = mujoco.MjModel.from_xml_string(camera_rig_xml(scene), assets=scene.assets)
    return levels, scene, model


def _triangle_height(h: np.ndarray, x0: float, s: float, x: float, y: float) -> float:
    """Height on the grid triangulated along the (i, j)-(i+1, j+1) diagonal (row i = north)."""
    fj, fi = (x - x0) / s, (y - x0) / s
    j, i = min(int(fj), h.shape[1] - 2), min(int(fi), h.shape[0] - 2)
    tx, ty = fj - j, fi - i
    h00, h01, h10, h11 = h[i, j], h[i, j + 1], h[i + 1, j], h[i + 1, j + 1]
    if tx >= ty:  # triangle (i,j), (i,j+1), (i+1,j+1)
        return h00 + tx * (h01 - h00) + ty * (h11 - h01)
    return h00 + ty * (h10 - h00) + tx * (h11 - h10)


def test_model_compiles_steps_without_warnings_and_places_each_hfield(small):
    levels, scene, model = small
    data = mujoco.MjData(model)
    for _ in range(10):
        mujoco.mj_step(model, data)
    assert all(w.number == 0 for w in data.warning), "MuJoCo warned while stepping the terrain scene"
    for v in scene.variants:
        gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, v.geom)
        hid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_HFIELD, v.hfield)
        size = model.hfield_size[hid]
        # docs/stack.md: heights are consistent only with size[2] = max - min and pos.z = min, per level
        assert size[2] == pytest.approx(float(v.height_m.max() - v.height_m.min()), rel=1e-6)
        assert model.geom_pos[gid][2] == pytest.approx(float(v.height_m.min()), abs=1e-6)
        assert size[0] == size[1] == pytest.approx(levels[v.level].extent_m / 2)
        assert model.geom_group[gid] == (HIDDEN_GROUP if v.sunk else SHOWN_GROUP)
        assert (model.geom_contype[gid] == 0) == v.sunk  # sunk variants never collide


def test_mujoco_surface_matches_the_level_grid(small):
    # mj_ray against each full level alone; expected: the level grid triangulated along the
    # (i, j)-(i+1, j+1) diagonal (the triangulation edl.ground.pyrender_view meshes). Tolerance 1e-5 of the
    # level's height range + 1 mm: float32 normalised hfield data.
    levels, scene, model = small
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    rng = np.random.default_rng(7)
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in scene.terrain_geoms]
    for lv in levels:
        model.geom_group[ids] = HIDDEN_GROUP
        model.geom_group[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"terrain_L{lv.index}")] = (
            SHOWN_GROUP
        )
        h = np.asarray(lv.height_m, np.float64)
        tol = 1e-5 * float(h.max() - h.min()) + 1e-3
        groups = np.zeros(6, np.uint8)
        groups[SHOWN_GROUP] = 1
        x0, x1, _, _ = lv.bounds_m
        for x, y in rng.uniform(x0 + 1, x1 - 1, size=(40, 2)):
            top = float(h.max()) + 100.0
            dist = mujoco.mj_ray(
                model,
                data,
                np.array([x, y, top]),
                np.array([0, 0, -1.0]),
                groups,
                1,
                -1,
                np.zeros(1, np.int32),
            )
            assert dist >= 0
            assert top - dist == pytest.approx(_triangle_height(h, lv.x0_m, lv.spacing_m, x, y), abs=tol)


def test_sunk_parent_lies_below_the_child_inside_and_is_unchanged_outside(small):
    levels, scene, _ = small
    parent, child = levels[0], levels[1]
    hs = scene.variant("terrain_L0_sunk").height_m
    x = parent.x0_m + np.arange(parent.n) * parent.spacing_m
    X, Y = np.meshgrid(x, x)
    cx0, cx1, cy0, cy1 = child.bounds_m
    deep = (cx0 + parent.spacing_m <= X) & (cx1 - parent.spacing_m >= X)
    deep &= (cy0 + parent.spacing_m <= Y) & (cy1 - parent.spacing_m >= Y)
    outside = (cx0 > X) | (cx1 < X) | (cy0 > Y) | (cy1 < Y)
    assert deep.sum() > 0 and outside.sum() > 0
    assert np.all(hs[deep] < child.height_m.min())  # strictly below every child vertex
    np.testing.assert_array_equal(hs[outside], parent.height_m[outside])
    # the dip never reaches beyond the child's edge: every lowered vertex has all its neighbours inside
    lowered = hs < parent.height_m - 1e-6
    grown = lowered.copy()
    grown[1:] |= lowered[:-1]
    grown[:-1] |= lowered[1:]
    grown[:, 1:] |= lowered[:, :-1]
    grown[:, :-1] |= lowered[:, 1:]
    inside = (cx0 <= X) & (cx1 >= X) & (cy0 <= Y) & (cy1 >= Y)
    assert np.all(inside[grown])
    np.testing.assert_array_equal(sunk_heights(parent, child), hs)


@pytest.mark.parametrize("tf", [4, 5])
def test_texture_is_registered_to_the_grid_extent(tf):
    # A texture equal to the east coordinate of each texel centre: after cropping/resampling to the grid
    # extent, texel l must hold x0 + (l + 0.5) * texel (exact crop for even tf; linear resampling of a linear
    # function is exact for odd tf up to float32).
    n, s = 9, 10.0

    def east(x, y, texel):
        return np.broadcast_to((x[None, :] + 50.0) / 100.0, (y.size, x.size))

    (lv,) = calibration_levels(n_levels=1, extent0_m=(n - 1) * s, n=n, texture_factor=tf, texture=east)
    tex = grid_texture(lv)
    assert tex.shape == ((n - 1) * tf, (n - 1) * tf)
    texel = s / tf
    expected = (lv.x0_m + (np.arange((n - 1) * tf) + 0.5) * texel + 50.0) / 100.0
    np.testing.assert_allclose(tex[0], expected, atol=2e-6)
    # MuJoCo's texture is the same raster flipped (row 0 = north edge)
    north = lambda x, y, texel: np.broadcast_to(((y[:, None] + 50.0) / 100.0), (y.size, x.size))  # noqa: E731
    (lv2,) = calibration_levels(n_levels=1, extent0_m=(n - 1) * s, n=n, texture_factor=tf, texture=north)
    up = terrain_mjcf([lv2]).textures["terrain_mat_L0"]
    assert up[0, 0] > up[-1, 0]  # first row is the northernmost


def test_backdrop_surrounds_the_map_below_it_with_planet_curvature(small):
    levels, scene, model = small
    verts, faces = scene.backdrop_mesh
    r = np.hypot(verts[:, 0], verts[:, 1])
    z_top = float(levels[0].height_m.min())
    assert verts[:, 2].max() < z_top  # never above the coarsest level's lowest point
    assert r.min() < levels[0].extent_m / 2  # starts under the map: no gap at its edge
    R = 3_389_500.0
    outer = r >= r.max() * 0.999
    drop = (z_top - 0.01 * levels[0].extent_m) - verts[outer, 2]
    np.testing.assert_allclose(drop, r[outer] ** 2 / (2 * R), rtol=0.01)  # r^2/2R to 1 % (r/R = 0.2)
    assert faces.max() < len(verts) and model.ngeom == len(scene.variants) + 1


def _level(index, n, spacing, tf=1, height=None, shaded=None):
    x0 = -(n - 1) / 2 * spacing
    h = np.zeros((n, n), np.float32) if height is None else height
    sh = np.full((n * tf, n * tf), 0.5, np.float32) if shaded is None else shaded
    return TerrainLevel(index, spacing, x0, x0, h, sh, sh, np.zeros((n, n), np.float32), tf)


def test_bad_levels_are_refused_with_the_field_named():
    good0, good1 = _level(0, 9, 10.0), _level(1, 9, 2.0)
    with pytest.raises(TerrainError, match=r"levels\[1\]\.index"):
        terrain_mjcf([good0, _level(2, 9, 2.0)])
    with pytest.raises(TerrainError, match="nested"):
        terrain_mjcf([_level(0, 9, 1.0), _level(1, 12, 0.95)])
    with pytest.raises(TerrainError, match=r"levels\[1\]\.spacing_m"):
        terrain_mjcf([good0, _level(1, 5, 10.0)])
    with pytest.raises(TerrainError, match=r"shaded"):
        terrain_mjcf([_level(0, 9, 10.0, tf=2, shaded=np.zeros((9, 9), np.float32))])
    bad_h = np.zeros((9, 9), np.float32)
    bad_h[3, 3] = np.nan
    with pytest.raises(TerrainError, match="NaN"):
        terrain_mjcf([_level(0, 9, 10.0, height=bad_h)])
    with pytest.raises(TerrainError, match="empty"):
        terrain_mjcf([])
    with pytest.raises(TerrainError, match="sink_m"):
        Backdrop(sink_m=-1.0)
    assert len(terrain_mjcf([good0, good1]).variants) == 3  # sanity: the good pair builds


def test_flat_level_renders_at_its_height():
    # a constant-height level: size[2] must stay > 0 and the surface sit at the constant height
    lv = _level(0, 9, 10.0, height=np.full((9, 9), 12.5, np.float32))
    scene = terrain_mjcf([lv])
    model = mujoco.MjModel.from_xml_string(camera_rig_xml(scene), assets=scene.assets)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    dist = mujoco.mj_ray(
        model, data, np.array([3.0, -7.0, 100.0]), np.array([0, 0, -1.0]), None, 1, -1, np.zeros(1, np.int32)
    )
    assert 100.0 - dist == pytest.approx(12.5, abs=1e-6)
    assert math.isfinite(model.hfield_size[0][2]) and model.hfield_size[0][2] > 0


def test_refined_levels_reach_the_20_m_footprint_and_low_pass_to_their_parent():
    # Stored data end at a 667 m level with 0.33 m texels; three synthetic refinements (ratio 3) reach a
    # 25 m level whose texels (1.2 cm) are finer than p(20 m) = 2.1 cm; each child, box-averaged back to the
    # parent's texels, matches the parent there (the detail lives only above the parent's Nyquist band;
    # tolerance 0.25 x the detail rms: the resampling and the band edge leak a little).
    from edl.terrain.scene import check_levels, refine_level
    from edl.truth.camera import CameraIntrinsics, sampling_margin

    stored = calibration_levels(n_levels=3, extent0_m=6000.0, ratio=3.0, n=33, texture_factor=64)
    levels = list(stored)
    for i in range(3):
        levels.append(refine_level(levels[-1], ratio=3.0, detail_rms=0.08, seed=i))
    check_levels(levels)
    assert all(lv.meta.get("synthetic") for lv in levels[3:])
    rows = sampling_margin(levels, CameraIntrinsics(), [20.0])
    assert rows[0][1] == len(levels) - 1 and rows[0][2] <= rows[0][3]
    parent, child = levels[3], levels[4]
    from scipy.ndimage import gaussian_filter, map_coordinates

    ct, pt = grid_texture(child).astype(np.float64), grid_texture(parent).astype(np.float64)
    r = 3  # child texels per parent texel
    # low-pass both at sigma = 3 parent texels, sample the parent at the child's texel centres
    c_lo = gaussian_filter(ct, 3 * r)
    p_lo = gaussian_filter(pt, 3)
    p_tex, c_tex = parent.spacing_m / parent.texture_factor, child.spacing_m / child.texture_factor
    idx = (child.x0_m + (np.arange(ct.shape[0]) + 0.5) * c_tex - parent.x0_m) / p_tex - 0.5
    I, J = np.meshgrid(idx, idx, indexing="ij")
    p_on_c = map_coordinates(p_lo, [I, J], order=1)
    inner = (slice(60, -60), slice(60, -60))  # away from the filters' borders
    residual = float(np.sqrt(np.mean((c_lo - p_on_c)[inner] ** 2)))
    assert residual < 0.1 * 0.08 * float(pt.mean()), residual

    # the detail: rms as requested (clipping at [0, 1] untouched here), and no power below the parent's
    # Nyquist frequency (0.5 / 3 cycles per child texel): it adds only what the parent cannot carry
    base = refine_level(parent, ratio=3.0, detail_rms=0.0, seed=3).shaded.astype(np.float64)
    d = child.shaded / base - 1.0
    assert float(d.std()) == pytest.approx(0.08, rel=0.02)
    P = np.abs(np.fft.fft2(d)) ** 2
    f = np.fft.fftfreq(d.shape[0])
    low = np.hypot(f[:, None], f[None, :]) < 0.5 / 3 * 0.999
    assert P[low].sum() < 1e-4 * P.sum()  # measured 2e-6: float32 rounding and the few clipped texels
    tiny = calibration_levels(n_levels=1, extent0_m=100.0, n=9, texture_factor=8)[0]
    a = refine_level(tiny, seed=5).shaded
    assert np.array_equal(a, refine_level(tiny, seed=5).shaded)  # seeded
    assert not np.array_equal(a, refine_level(tiny, seed=6).shaded)
