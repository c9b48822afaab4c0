"""The onboard map (edl.ground.onboard_map, [map]) against the world it is made from.

Shift measurements: Hann-windowed, zero-mean images, cross-power spectrum upsampled 200x
(``skimage.registration.phase_cross_correlation`` with ``normalization=None``: the spectrum is not whitened,
since whitening weights the near-Nyquist band, where a sub-texel shift of a sampled texture with hard shadow
edges is ill-defined, as much as the rest). Measured on the small pyramid's finest level: within 0.025
texel of the tie error (a band-limited texture: within 0.005).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from skimage.filters import window
from skimage.registration import phase_cross_correlation

from edl.config.map import MapConfig
from edl.config.mars_time import sun_at_site
from edl.config.scenario import load_scenario
from edl.errors import ScenarioError
from edl.ground import cache as bank_cache
from edl.ground.onboard_map import (
    area_matrix,
    onboard_map_levels,
    orbital_map_levels,
    orbital_texture,
    texel_edge_m,
)
from edl.terrain import TerrainParams, build_pyramid, terrain_levels
from tests.edl.ground._bank_cases import TOML
from tests.edl.terrain._terrain_cases import NO_ARTIFICIAL, SMALL

ACQ = "2026-11-21T06:30:00Z"  # local true solar time ~12:50 at the default site (11 S, 41 W)


@pytest.fixture(scope="module")
def small():
    params = TerrainParams.from_dict(SMALL)
    return params, build_pyramid(params).levels  # texels 256, 64, 16 m


def _orbital(**keys) -> MapConfig:
    return MapConfig.from_dict({"kind": "orbital", **keys})


def _clean(**keys) -> MapConfig:
    """An orbital map without blur or noise (at the terrain's sun unless keys say otherwise)."""
    return _orbital(psf_sigma_px=0.0, noise_sigma=0.0, **keys)


def _shift(moved: np.ndarray, ref: np.ndarray, crop: int = 24) -> np.ndarray:
    """(rows, columns) shift, texels, of ``moved`` against ``ref`` (module docstring)."""
    s = slice(crop, -crop)
    a, b = moved[s, s].astype(np.float64), ref[s, s].astype(np.float64)
    w = window("hann", a.shape)
    a, b = (a - a.mean()) * w, (b - b.mean()) * w
    return phase_cross_correlation(a, b, upsample_factor=200, normalization=None)[0]


def test_area_matrix_averages_each_pixel_over_the_texels_it_covers():
    a, first = area_matrix(-64.0, 32, 4.0, 8.0)  # 2 texels a pixel, aligned
    assert first == -8 and a.shape == (16, 32)
    x = np.arange(32.0)
    assert np.allclose(a @ x, 0.5 * (x[0::2] + x[1::2]))
    b, first = area_matrix(-50.0, 40, 2.5, 7.0)  # 2.8 texels a pixel, misaligned: partial edge pixels
    assert np.allclose(b.sum(axis=1), 1.0)
    covered = np.diff(np.clip((first + np.arange(b.shape[0] + 1)) * 7.0, -50.0, 50.0))
    v = np.random.default_rng(0).random(40)
    assert float(covered @ (b @ v)) == pytest.approx(2.5 * v.sum())  # the area integral is kept


def test_world_kind_is_the_world_itself():
    sc = load_scenario("mars-edl")
    levels = [object()]
    assert onboard_map_levels(sc, levels) is levels


def test_at_the_world_sun_and_resolution_without_blur_noise_or_tie_the_map_is_the_world(small):
    params, levels = small
    cfg = _clean(
        gsd_m=16.0, sun_azimuth_deg=params.sun_azimuth_deg, sun_elevation_deg=params.sun_elevation_deg
    )
    out = orbital_map_levels(params, levels, cfg, np.random.default_rng(0))
    for world, m in zip(levels, out, strict=True):
        assert m.shaded.dtype == np.float32
        assert np.array_equal(m.shaded, world.shaded)
        assert m.height_m is world.height_m  # the map is an image: the heights stay the world's
    # a tie error of zero through the resampling path (cubic B-spline at the samples' own positions)
    tied = orbital_map_levels(params, levels, _clean(gsd_m=16.0, tie_rotation_deg=1e-12), None)
    assert max(float(np.abs(m.shaded - w.shaded).max()) for m, w in zip(tied, levels, strict=True)) < 2e-6


@pytest.mark.parametrize(("east_texels", "north_texels"), [(0.37, -1.62), (2.5, 0.25), (-0.13, 0.81)])
def test_a_tie_offset_shifts_the_map_texture_by_that_offset(small, east_texels, north_texels):
    _, levels = small
    lv = levels[-1]
    t = lv.spacing_m / lv.texture_factor
    cfg = _clean(gsd_m=t, tie_east_m=east_texels * t, tie_north_m=north_texels * t)
    out = orbital_texture(lv, lv.shaded, cfg, None)
    rows, cols = _shift(out, lv.shaded)  # rows grow north, columns east (edl.terrain.level)
    assert rows == pytest.approx(north_texels, abs=0.05)
    assert cols == pytest.approx(east_texels, abs=0.05)


def test_a_tie_offset_shifts_a_coarser_map_by_that_offset(small):
    """gsd 2.5 texels (area average, PSF, cubic back-sampling): the tie moves the product by itself."""
    _, levels = small
    lv = levels[-1]
    t = lv.spacing_m / lv.texture_factor
    base = {"gsd_m": 2.5 * t, "psf_sigma_px": 0.5, "noise_sigma": 0.0}
    plain = orbital_texture(lv, lv.shaded, _orbital(**base), None)
    tied = orbital_texture(lv, lv.shaded, _orbital(**base, tie_east_m=13.0, tie_north_m=-7.0), None)
    rows, cols = _shift(tied, plain)
    assert rows == pytest.approx(-7.0 / t, abs=0.05)
    assert cols == pytest.approx(13.0 / t, abs=0.05)
    # and the product is the world's texture at the map's resolution: smoother, the same mean
    assert np.std(np.diff(plain, axis=1)) < 0.8 * np.std(np.diff(lv.shaded, axis=1))
    assert float(plain.mean()) == pytest.approx(float(lv.shaded.mean()), rel=0.01)


def test_a_tie_rotation_turns_the_map_counter_clockwise_about_the_site(small):
    """90 deg: the map shows the world point q at R q, so texel (y, x) takes the world at (y, -x): the texel
    centres of a site-centred level map onto each other, the interpolation is exact."""
    _, levels = small
    lv = levels[-1]
    t = lv.spacing_m / lv.texture_factor
    out = orbital_texture(lv, lv.shaded, _clean(gsd_m=t, tie_rotation_deg=90.0), None)
    assert np.allclose(out, np.rot90(lv.shaded, k=-1), atol=2e-6)  # rows north: k=-1 is ccw from above


def test_the_map_sun_reshades_as_the_lunar_lambert_model_predicts():
    """Flat ground (no relief, craters, rocks or tilt) in the middle of the valley: I/F = A [L 2 mu0 / (mu0 + 1)
    + (1 - L) mu0 + ambient] with mu0 = sin(elevation) (edl.terrain.shading), at the world's sun in the world
    and at the acquisition time's sun (Mars24 at the site) in the map."""
    params = TerrainParams.from_dict({**SMALL, **NO_ARTIFICIAL, "base_relief_m": 0.0, "floor_tilt_deg": 0.0})
    levels = build_pyramid(params).levels
    cfg = _clean(gsd_m=16.0, acquisition_utc=ACQ)
    az, el = cfg.sun(params)
    sun = sun_at_site(ACQ, params.site_lat_deg, params.site_lon_deg)
    assert (az, el) == (sun.azimuth_deg, sun.elevation_deg) and el > 60.0
    out = orbital_map_levels(params, levels, cfg, None)
    L, amb = params.lunar_lambert_L, params.ambient

    def predicted(e_deg: float) -> float:
        mu0 = math.sin(math.radians(e_deg))
        return L * 2 * mu0 / (mu0 + 1) + (1 - L) * mu0 + amb

    c = slice(96, 160)  # the middle 1 km of the finest level
    world, mapped, albedo = levels[-1].shaded[c, c], out[-1].shaded[c, c], levels[-1].albedo[c, c]
    assert np.allclose(world / albedo, predicted(params.sun_elevation_deg), rtol=1e-5)
    assert np.allclose(mapped / albedo, predicted(el), rtol=1e-5)
    assert float(mapped.mean() / world.mean()) > 1.3  # a higher sun: brighter (the model's ratio 1.40)


def test_noise_has_the_configured_sigma_per_map_pixel_and_follows_the_seed(small):
    params, levels = small
    cfg = _orbital(gsd_m=16.0, psf_sigma_px=0.0, noise_sigma=0.01)
    a = orbital_map_levels(params, levels, cfg, np.random.default_rng(1))
    b = orbital_map_levels(params, levels, cfg, np.random.default_rng(1))
    c = orbital_map_levels(params, levels, cfg, np.random.default_rng(2))
    for k, lv in enumerate(levels):
        texel = lv.spacing_m / lv.texture_factor
        expected = 0.01 * 16.0 / texel  # a texel coarser than the map is the mean of (t/g)^2 pixels
        assert float(np.std(a[k].shaded - lv.shaded)) == pytest.approx(expected, rel=0.03)
        assert np.array_equal(a[k].shaded, b[k].shaded) and not np.array_equal(a[k].shaded, c[k].shaded)
    snr = orbital_map_levels(
        params, levels, _orbital(gsd_m=16.0, psf_sigma_px=0.0, snr=50.0), np.random.default_rng(3)
    )
    finest = levels[-1].shaded
    assert float(np.std(snr[-1].shaded - finest)) == pytest.approx(float(finest.mean()) / 50.0, rel=0.03)


def test_a_map_missing_craters_lacks_exactly_those_and_is_the_world_elsewhere(small):
    """``missing_crater_fraction`` = 0.5 of the craters up to 300 m (the small pyramid's finest craters are
    64 m: 4 texels of 16 m): the map's surface has a subset of the world's craters (same positions, sizes),
    the left-out ones all <= 300 m and half of those within a binomial 4-sigma; its texture (same sun,
    resolution, no blur / noise / tie) differs from the world's over every left-out crater on the finest
    level and is bit-identical outside their ejecta blankets plus a shadow margin (nothing else changed)."""
    params, levels = small
    d_max = 300.0
    cfg = _clean(gsd_m=16.0, missing_crater_fraction=0.5, missing_crater_max_diameter_m=d_max)
    world = build_pyramid(params).craters
    seen = build_pyramid(params.replace(crater_omit_fraction=0.5, crater_omit_max_diameter_m=d_max)).craters
    key = lambda c: set(zip(c["x_m"].tolist(), c["y_m"].tolist(), c["diameter_m"].tolist(), strict=True))  # noqa: E731
    assert key(seen) < key(world)
    missing = np.array(sorted(key(world) - key(seen)))
    small_n = int((world["diameter_m"] <= d_max).sum())
    assert np.all(missing[:, 2] <= d_max)
    assert abs(len(missing) - 0.5 * small_n) <= 4 * math.sqrt(0.25 * small_n)
    out = orbital_map_levels(params, levels, cfg, None)
    lv, m = levels[-1], out[-1]
    t = lv.spacing_m / lv.texture_factor
    x0, y0 = texel_edge_m(lv)
    n = lv.shaded.shape[0]
    xs, ys = x0 + (np.arange(n) + 0.5) * t, y0 + (np.arange(n) + 0.5) * t
    X, Y = np.meshgrid(xs, ys)  # rows north, columns east
    near = np.zeros(X.shape, bool)
    shown = 0
    for x, y, d in missing:
        r = np.hypot(X - x, Y - y)
        near |= r <= params.crater_ejecta_extent * d / 2 + 4 * t  # ejecta blanket + 4 texels of shadow
        inside = r <= d / 2
        if inside.sum() >= 4:  # on this level's grid
            shown += 1
            assert float(np.abs(m.shaded - lv.shaded)[inside].max()) > 1e-3
    print(f"{len(missing)} of {small_n} craters <= {d_max} m left out, {shown} on the finest level")
    assert shown >= 3
    assert np.array_equal(m.shaded[~near], lv.shaded[~near])
    with pytest.raises(ScenarioError, match="orbital"):
        MapConfig.from_dict({"missing_crater_fraction": 0.2})  # a world map misses nothing
    with pytest.raises(ScenarioError, match="missing_crater_fraction"):
        _orbital(missing_crater_fraction=1.5)


def test_mtf_at_nyquist_sets_the_gaussian_psf():
    cfg = _orbital(mtf_nyquist=0.3)
    assert math.exp(-2 * math.pi**2 * cfg.psf_sigma**2 * 0.25) == pytest.approx(0.3)
    assert _orbital().psf_sigma == 0.5 and _orbital().noise_sigma_for(0.2) == pytest.approx(0.002)


@pytest.fixture(scope="module")
def tiny_orbital(tmp_path_factory):
    path = tmp_path_factory.mktemp("onboard_map") / "tiny.toml"
    path.write_text(TOML)
    sc = load_scenario(str(path))
    orbital = sc.with_overrides(
        map={"kind": "orbital", "acquisition_utc": ACQ, "gsd_m": 0.25, "tie_east_m": 1.3, "tie_north_m": -0.7}
    )
    return sc, orbital, terrain_levels(sc)


def test_orbital_map_of_a_scenario_is_cached_and_keys_the_bank(tiny_orbital, tmp_path):
    sc, orbital, levels = tiny_orbital
    first = onboard_map_levels(orbital, levels, cache_dir=tmp_path)
    assert len(list((tmp_path / "map").iterdir())) == 1
    again = onboard_map_levels(orbital, levels, cache_dir=tmp_path)
    for a, b, w in zip(first, again, levels, strict=True):
        assert np.array_equal(a.shaded, b.shaded) and not np.array_equal(a.shaded, w.shaded)
        assert a.meta["map"]["tie_east_m"] == 1.3
    # the bank cache's scenario key follows [map]; an empty [map] keys as a scenario without one
    assert bank_cache.scenario_key(orbital) != bank_cache.scenario_key(sc)
    assert bank_cache.scenario_key(sc.with_overrides(map={})) == bank_cache.scenario_key(sc)
    assert "map" not in sc.model_dump() and orbital.model_dump()["map"]["kind"] == "orbital"
    assert bank_cache.bank_scenario(sc, {"map": {"kind": "orbital"}}).tables.map.kind == "orbital"


@pytest.mark.gl
def test_a_tie_offset_appears_in_a_fix_made_from_the_map(tiny_orbital):
    """A view rendered from the map (the planner's) against the same pose rendered from the world (the
    flight's): the landmark under the principal point of the map view is, in the world view, where the
    world has it, tie / p px away (p = the view's ground sampling); an OT-MACH filter of the map view
    correlated with the world view (correlator.match) peaks there."""
    import correlator as c
    from edl.ground.plan import pyrender_view
    from edl.truth.camera import CameraIntrinsics, look_at_pose

    sc, _, levels = tiny_orbital
    d_e, d_n = 1.3, -0.7  # the tie error; image rows grow south, columns east (north-up nadir view)
    clean = {"kind": "orbital", "psf_sigma_px": 0.0, "noise_sigma": 0.0, "gsd_m": 0.5}  # the world's sun
    clean = sc.with_overrides(map={**clean, "tie_east_m": d_e, "tie_north_m": d_n})
    intr = CameraIntrinsics(512, 512, sc.camera.fovy_deg)
    h = 250.0
    p = (h - float(levels[-1].height_at(0.0, 0.0))) / intr.f_px  # m/px on the ground at the principal point
    r, R = look_at_pose(np.zeros(3), h, 0.0)
    frames = {}
    for name, lv in (("world", levels), ("map", onboard_map_levels(clean, levels))):
        with pyrender_view(lv, intr) as view:
            frames[name] = view.render(r, R).rgb[..., 0].astype(np.float32) / 255.0
    # 0.25 px (1/8 texel): the renders sample the uint8 texture bilinearly at 2 px a texel (measured: rows
    # 2.63, columns 5.11 against 2.69, 5.00 expected; correlator.match dx -5.11, dy -2.59)
    rows, cols = _shift(frames["map"], frames["world"], crop=64)
    assert rows == pytest.approx(-d_n / p, abs=0.25)
    assert cols == pytest.approx(d_e / p, abs=0.25)
    H = c.otmach(frames["map"][None], alpha=1.0, beta=0.1, gamma=0.0)
    peaks = c.match(frames["world"][None], H[None])
    assert float(peaks.dx[0, 0]) == pytest.approx(-d_e / p, abs=0.25)
    assert float(peaks.dy[0, 0]) == pytest.approx(d_n / p, abs=0.25)
