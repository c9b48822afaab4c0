"""GeoTIFF DEMs through the whole pipeline, the level exporter round trip, and bad-input errors."""

import math
import warnings

import numpy as np
import pytest
import rasterio
from rasterio.crs import CRS
from rasterio.errors import NotGeoreferencedWarning
from rasterio.transform import Affine

from edl.errors import TerrainError
from edl.terrain import TerrainParams, build_pyramid
from edl.terrain.export import level_to_geotiff, read_level_geotiff
from tests.edl.terrain._terrain_cases import NO_ARTIFICIAL

MARS_TMERC = CRS.from_proj4(
    "+proj=tmerc +lat_0=-11 +lon_0=-41 +k=1 +x_0=0 +y_0=0 +R=3389500 +units=m +no_defs"
)
X_SITE, Y_SITE = 125_000.0, -42_000.0  # site in the raster CRS (not the raster's origin)
PX = 100.0  # DEM pixel, metres (MOLA-like)


def analytic(x, y):
    """Valley walls (tanh), a tilt and a sinusoidal relief; x, y in the raster CRS, metres."""
    u = x - X_SITE
    v = y - Y_SITE
    return (
        1500.0 * 0.5 * (1 + np.tanh((np.abs(v) - 14_000.0) / 3000.0))
        + 0.002 * u
        + 30 * np.sin(2 * np.pi * u / 7000) * np.cos(2 * np.pi * v / 9000)
    )


def write_dem(path, n=500, transform=None, crs=MARS_TMERC, hole=False):
    west, north = X_SITE - n * PX / 2, Y_SITE + n * PX / 2
    transform = transform or Affine(PX, 0, west, 0, -PX, north)
    cols = np.arange(n)
    rows = np.arange(n)
    x = transform.c + (cols + 0.5) * transform.a
    y = transform.f + (rows + 0.5) * transform.e
    z = analytic(x[None, :], y[:, None]).astype(np.float32)
    if hole:
        z[n // 2 - 3 : n // 2 + 3, n // 2 + 10 : n // 2 + 16] = np.nan
    kw = {"crs": crs} if crs is not None else {}
    with rasterio.open(
        path,
        "w",
        driver="GTiff",
        width=n,
        height=n,
        count=1,
        dtype="float32",
        transform=transform,
        nodata=np.nan,
        **kw,
    ) as dst:
        dst.write(z, 1)
    return path


DEM_TABLE = {
    "grid_size": 128,
    "texture_factor": 2,
    "n_levels": 2,
    "coarsest_spacing_m": 256.0,  # level 0 covers 32.8 km inside the 50 km DEM
    "site_x_m": X_SITE,
    "site_y_m": Y_SITE,
    "backdrop_width_px": 128,
}


def test_analytic_dem_through_the_pipeline(tmp_path):
    dem = write_dem(tmp_path / "dem.tif")
    params = TerrainParams.from_dict({**DEM_TABLE, **NO_ARTIFICIAL, "dem_path": str(dem)})
    pyr = build_pyramid(params, use_cache=False)
    lv = pyr.levels[0]
    # expected: the cell mean of the analytic surface at the level's texel centres (tf² per cell),
    # relative to the site's elevation (z = 0 at the site)
    t = lv.spacing_m / lv.texture_factor
    xs = -lv.n * lv.spacing_m / 2 + (np.arange(lv.n * lv.texture_factor) + 0.5) * t
    texel = analytic(X_SITE + xs[None, :], Y_SITE + xs[:, None]) - analytic(X_SITE, Y_SITE)
    want = texel.reshape(lv.n, 2, lv.n, 2).mean(axis=(1, 3))
    # bicubic interpolation of a 100 m raster: 0.5 m over 1.5 km of relief (0.03 %), which the wall
    # curvature (1500 m over a 3 km tanh) bounds at ~0.2 m; float32 storage adds 0.1 mm
    assert np.abs(lv.height_m - want).max() < 0.5
    # the derived mask follows the floor: ~1 in the middle, 0 on the walls
    assert lv.mask[lv.n // 2, lv.n // 2] == 1.0
    assert lv.mask[-1, lv.n // 2] == 0.0 and lv.mask[0, lv.n // 2] == 0.0


def test_dem_with_artificial_terrain_and_export_round_trip(tmp_path):
    dem = write_dem(tmp_path / "dem.tif")
    pyr = build_pyramid(TerrainParams.from_dict({**DEM_TABLE, "dem_path": str(dem)}), use_cache=False)
    assert len(pyr.craters) > 0
    for lv in pyr.levels:
        grid_path, _tex_path = level_to_geotiff(lv, tmp_path / f"level{lv.index}.tif")
        back = read_level_geotiff(grid_path)
        for name in ("height_m", "mask", "albedo", "shaded"):
            np.testing.assert_array_equal(getattr(back, name), getattr(lv, name))
        assert (back.spacing_m, back.x0_m, back.y0_m, back.texture_factor) == (
            lv.spacing_m,
            lv.x0_m,
            lv.y0_m,
            lv.texture_factor,
        )
        assert back.meta == lv.meta
        with rasterio.open(grid_path) as src:
            # georeferenced: the pixel centre of the south-west grid point is (x0, y0) in the site CRS
            x, y = src.xy(src.height - 1, 0)  # centre of the south-west pixel
            assert (x, y) == pytest.approx((lv.x0_m, lv.y0_m))
            assert src.crs.is_projected


def test_geographic_dem(tmp_path):
    # a lon/lat raster (degrees) on the Mars sphere: resampled to the local tangent grid
    n, deg = 400, 0.002  # 0.002° = 118 m at R = 3389.5 km
    lon0, lat0 = -41.0, -11.0
    transform = Affine(deg, 0, lon0 - n * deg / 2, 0, -deg, lat0 + n * deg / 2)
    r = 3389.5e3
    lon = transform.c + (np.arange(n) + 0.5) * deg
    lat = transform.f - (np.arange(n) + 0.5) * deg
    y = np.radians(lat - lat0)[:, None] * r
    z = (0.01 * y + 0 * lon[None, :]).astype(np.float32)  # a 1 % north-up slope
    mars_geo = CRS.from_proj4("+proj=longlat +R=3389500 +no_defs")
    with rasterio.open(
        tmp_path / "geo.tif",
        "w",
        driver="GTiff",
        width=n,
        height=n,
        count=1,
        dtype="float32",
        transform=transform,
        crs=mars_geo,
    ) as dst:
        dst.write(z, 1)
    table = {**DEM_TABLE, **NO_ARTIFICIAL, "dem_path": str(tmp_path / "geo.tif"), "coarsest_spacing_m": 128.0}
    table.pop("site_x_m")
    table.pop("site_y_m")
    pyr = build_pyramid(
        TerrainParams.from_dict({**table, "site_lon_deg": lon0, "site_lat_deg": lat0}), use_cache=False
    )
    lv = pyr.levels[0]
    ys = lv.y0_m + np.arange(lv.n) * lv.spacing_m
    # the slope survives the resampling: 1 % of northing (within 0.5 m; planar ENU vs sphere ~1e-5)
    assert np.abs(lv.height_m[:, lv.n // 2] - 0.01 * ys).max() < 0.5


@pytest.mark.parametrize(
    ("kind", "match"),
    [
        ("non_square", "non-square pixels"),
        ("no_crs", "not georeferenced"),
        ("hole", "NaN/nodata"),
        ("site_outside", "outside"),
        ("too_small", "does not cover the coarsest level"),
        ("missing", "no such file"),
    ],
)
def test_bad_rasters_are_refused_with_the_fix(tmp_path, kind, match):
    path = tmp_path / "bad.tif"
    table = {**DEM_TABLE, "dem_path": str(path)}
    if kind == "non_square":
        write_dem(path, transform=Affine(PX, 0, X_SITE - 25_000, 0, -120.0, Y_SITE + 30_000))
    elif kind == "no_crs":
        with warnings.catch_warnings():  # rasterio warns that it writes no geotransform: that is the point
            warnings.simplefilter("ignore", NotGeoreferencedWarning)
            write_dem(path, crs=None, transform=Affine.identity())
    elif kind == "hole":
        write_dem(path, hole=True)
    elif kind == "site_outside":
        write_dem(path)
        table["site_x_m"] = X_SITE + 1.0e6
    elif kind == "too_small":
        write_dem(path, n=200)  # 20 km DEM, 32.8 km level 0
    with pytest.raises(TerrainError, match=match) as info:
        build_pyramid(TerrainParams.from_dict(table), use_cache=False)
    assert "dem_path" in str(info.value) or "site_x_m" in str(info.value)
    if kind != "missing":
        assert "fix" in str(info.value)


def test_projected_dem_needs_site_xy(tmp_path):
    dem = write_dem(tmp_path / "dem.tif")
    table = {k: v for k, v in DEM_TABLE.items() if not k.startswith("site_")}
    with pytest.raises(TerrainError, match="site_x_m / site_y_m"):
        build_pyramid(TerrainParams.from_dict({**table, "dem_path": str(dem)}), use_cache=False)
    assert math.isfinite(PX)
