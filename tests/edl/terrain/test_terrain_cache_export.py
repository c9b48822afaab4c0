"""Cache (bit-identical loads, keys, corruption), MuJoCo hfield data, the pyrender mesh, the backdrop."""

import math

import numpy as np
import pytest

from edl.terrain import TerrainParams, build_pyramid
from edl.terrain.export import backdrop_mesh, hfield_data, level_mesh
from tests.edl.terrain._terrain_cases import SMALL

ARRAYS = ("height_m", "albedo", "shaded", "mask")


def _assert_identical(a, b):
    assert a.content_hash == b.content_hash
    for la, lb in zip(a.levels, b.levels, strict=True):
        for name in ARRAYS:
            x, y = getattr(la, name), getattr(lb, name)
            assert x.dtype == y.dtype and x.tobytes() == y.tobytes()
        assert la.meta == lb.meta and la.spacing_m == lb.spacing_m and la.x0_m == lb.x0_m
    assert a.craters.tobytes() == b.craters.tobytes() and a.rocks.tobytes() == b.rocks.tobytes()
    assert a.backdrop.texture.tobytes() == b.backdrop.texture.tobytes()
    assert a.backdrop.lat_range_deg == b.backdrop.lat_range_deg


def test_cached_load_is_bit_identical_to_a_fresh_build(tmp_path, small_params, small_pyramid):
    first = build_pyramid(small_params, cache_dir=tmp_path)
    assert not first.from_cache
    second = build_pyramid(small_params, cache_dir=tmp_path)
    assert second.from_cache
    _assert_identical(second, small_pyramid)  # cache == fresh build without any cache
    assert second.params == small_params


def test_cache_key_follows_the_parameters(tmp_path, small_params):
    a = build_pyramid(small_params, cache_dir=tmp_path)
    b = build_pyramid(small_params.replace(sun_azimuth_deg=200.0), cache_dir=tmp_path)
    assert a.content_hash != b.content_hash and not b.from_cache
    assert len(list((tmp_path / "terrain").iterdir())) == 2


def test_corrupt_cache_entry_is_rebuilt(tmp_path, small_params, small_pyramid):
    build_pyramid(small_params, cache_dir=tmp_path)
    entry = tmp_path / "terrain" / small_pyramid.content_hash
    f = entry / "level1_height_m.npy"
    raw = bytearray(f.read_bytes())
    raw[-4:] = b"\x00\x00\x80\x7f"  # last value -> +inf
    f.write_bytes(bytes(raw))
    again = build_pyramid(small_params, cache_dir=tmp_path)
    assert not again.from_cache  # checksum mismatch: rebuilt, and rewritten
    _assert_identical(again, small_pyramid)
    assert build_pyramid(small_params, cache_dir=tmp_path).from_cache


def test_default_cache_dir_from_env(tmp_path, monkeypatch, small_params):
    monkeypatch.setenv("MOC_SIM_CACHE", str(tmp_path / "env-cache"))
    pyr = build_pyramid(small_params)
    assert (tmp_path / "env-cache" / "terrain" / pyr.content_hash / "manifest.json").is_file()


def test_hfield_data_reproduces_heights_in_mujoco(small_pyramid):
    import mujoco

    lv = small_pyramid.levels[1]
    hf = hfield_data(lv)
    assert hf["data"].min() == 0.0 and hf["data"].max() == 1.0
    sx, sy, sz, sb = hf["size"]
    px, py, pz = hf["pos"]
    xml = f"""<mujoco><asset><hfield name="t" nrow="{hf["nrow"]}" ncol="{hf["ncol"]}" size="{sx} {sy} {sz} {sb}"/></asset>
    <worldbody><geom type="hfield" hfield="t" pos="{px} {py} {pz}"/></worldbody></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    model.hfield_data[:] = hf["data"]
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    geomid = np.zeros(1, np.int32)
    top = float(lv.height_m.max()) + 100.0
    rng = np.random.default_rng(0)
    for i, j in rng.integers(1, lv.n - 1, size=(12, 2)):
        x = lv.x0_m + j * lv.spacing_m
        y = lv.y0_m + i * lv.spacing_m
        dist = mujoco.mj_ray(model, data, np.array([x, y, top]), np.array([0, 0, -1.0]), None, 1, -1, geomid)
        # at a grid point MuJoCo's surface is the sample: equal to float32 resolution of the
        # normalised data (z_range * 2^-24) plus the ray's float round-off
        assert top - dist == pytest.approx(float(lv.height_m[i, j]), abs=1e-4 * sz + 1e-3)


def test_level_mesh_geometry_and_uv(small_pyramid):
    pytest.importorskip("trimesh")
    lv = small_pyramid.levels[2]
    mesh = level_mesh(lv, stride=1)
    assert len(mesh.vertices) == lv.n**2 and len(mesh.faces) == 2 * (lv.n - 1) ** 2
    assert np.all(mesh.face_normals[:, 2] > 0)  # faces wound upward
    np.testing.assert_allclose(mesh.vertices[:, 2], lv.height_m.ravel().astype(np.float64))
    uv = mesh.visual.uv
    tf, m = lv.texture_factor, lv.shaded.shape[0]
    # vertex (i, j) samples a texel of its own block [tf*j, tf*j + tf)
    col = np.floor(uv[:, 0] * m).astype(int)
    row = np.floor(uv[:, 1] * m).astype(int)
    j = np.tile(np.arange(lv.n), lv.n)
    i = np.repeat(np.arange(lv.n), lv.n)
    assert np.all(col // tf == j) and np.all(row // tf == i)
    img = mesh.visual.material.image
    assert img.size == (m, m)
    # image row 0 is north: its top-left pixel is the north-west texel
    assert img.getpixel((0, 0))[0] == round(float(lv.shaded[-1, 0]) * 255)
    with pytest.raises(ValueError, match="stride"):
        level_mesh(lv, stride=2)  # 127 is odd: stride must divide n - 1


def test_backdrop_geometry_and_coincidence(small_pyramid):
    bd = small_pyramid.backdrop
    assert bd.radius_m == 3_389_500.0
    assert bd.angular_extent_deg == pytest.approx((30.0, 45.0))
    p = small_pyramid.params
    np.testing.assert_allclose(bd.site_frame_points(p.site_lat_deg, p.site_lon_deg), 0.0, atol=1e-6)
    # 1° north: arc R·π/180 along y, dropping below the tangent plane by R (1 - cos 1°)
    q = bd.site_frame_points(p.site_lat_deg + 1.0, p.site_lon_deg)
    r = bd.radius_m
    assert q[1] == pytest.approx(r * math.sin(math.radians(1.0)), rel=1e-9)
    assert q[2] == pytest.approx(-r * (1 - math.cos(math.radians(1.0))), rel=1e-9)
    # the coarsest level is pasted into the middle: same mean I/F there (within 0.01)
    lat, lon = bd.texel_lat_lon()
    half_deg = math.degrees(small_pyramid.levels[0].extent_m / 2 / r) * 0.8
    sel_lat = np.abs(lat - p.site_lat_deg) < half_deg
    sel_lon = np.abs(lon - p.site_lon_deg) < half_deg / math.cos(math.radians(p.site_lat_deg))
    centre = bd.texture[np.ix_(sel_lat, sel_lon)]
    assert centre.size > 0
    assert float(centre.mean()) == pytest.approx(float(small_pyramid.levels[0].shaded.mean()), abs=0.01)
    mesh = backdrop_mesh(bd, 16, 24)
    assert len(mesh.vertices) == 16 * 24


def test_params_round_trip_through_the_cache_manifest(tmp_path):
    p = TerrainParams.from_dict({**SMALL, "seed": 5, "sun_elevation_deg": 12.5})
    build_pyramid(p, cache_dir=tmp_path)
    assert build_pyramid(p, cache_dir=tmp_path).params == p
