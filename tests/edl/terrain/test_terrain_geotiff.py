"""GeoTIFF DEMs through the whole pipeline, the level exporter round trip, and bad-input errors."""

import math
import warnings

import numpy as np
import pytest

rasterio = pytest.importorskip("rasterio")  # the [geo] extra

from rasterio.crs import CRS  # noqa: E402
from rasterio.errors import NotGeoreferencedWarning  # noqa: E402
from rasterio.transform import Affine  # noqa: E402

from edl.errors import TerrainError  # noqa: E402
from edl.terrain import TerrainParams, build_pyramid  # noqa: E402
from edl.terrain.export import level_to_geotiff, read_level_geotiff  # noqa: E402
from tests.edl.terrain._terrain_cases import NO_ARTIFICIAL  # noqa: E402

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


# ---- values: scale/offset, nodata, the body's relief --------------------------------------------------------
HALF = DEM_TABLE["grid_size"] * DEM_TABLE["coarsest_spacing_m"] / 2  # level 0's half extent, m


def write_raw(path, z, *, dtype="float32", nodata=None, scale=None, offset=None):
    """A north-up raster of the stored values ``z`` (rows north to south) around the site, 100 m pixels."""
    n = z.shape[0]
    transform = Affine(PX, 0, X_SITE - n * PX / 2, 0, -PX, Y_SITE + n * PX / 2)
    kw = {} if nodata is None else {"nodata": nodata}
    with rasterio.open(
        path,
        "w",
        driver="GTiff",
        width=n,
        height=n,
        count=1,
        dtype=dtype,
        transform=transform,
        crs=MARS_TMERC,
        **kw,
    ) as dst:
        dst.write(z.astype(dtype), 1)
        if scale is not None:
            dst.scales = (scale,)
            dst.offsets = (offset,)
    return path


def analytic_grid(n=500):
    x = X_SITE - n * PX / 2 + (np.arange(n) + 0.5) * PX
    y = Y_SITE + n * PX / 2 - (np.arange(n) + 0.5) * PX
    return analytic(x[None, :], y[:, None])


def _base(path, **table):
    from edl.terrain.base import geotiff_base

    return geotiff_base(TerrainParams.from_dict({**DEM_TABLE, "dem_path": str(path), **table}), HALF)


def test_band_scale_and_offset_are_applied(tmp_path):
    """int16 stored values with scale 0.5 and offset -1000 (height = 0.5 * stored - 1000) read in metres."""
    z = analytic_grid() - 400.0  # -400..1100 m
    stored = np.round((z + 1000.0) / 0.5)
    assert stored.max() < 2**15 and stored.min() > 0
    path = write_raw(tmp_path / "int16.tif", stored, dtype="int16", scale=0.5, offset=-1000.0)
    with rasterio.open(path) as src:
        assert src.scales == (0.5,) and src.offsets == (-1000.0,)
    dem = _base(path)
    assert (dem.meta["scale"], dem.meta["offset"]) == (0.5, -1000.0)
    # the site's height, then relative heights: as the float DEM (quantized at 0.25 m)
    assert dem.meta["site_height_m"] == pytest.approx(analytic(X_SITE, Y_SITE) - 400.0, abs=0.5)
    xs = np.linspace(-HALF, HALF, 41)
    X, Y = np.meshgrid(xs, xs)
    want = analytic(X_SITE + X, Y_SITE + Y) - analytic(X_SITE, Y_SITE)
    assert np.abs(dem.sample(X.ravel(), Y.ravel()).reshape(X.shape) - want).max() < 1.0


def test_an_undeclared_fill_given_as_dem_nodata_is_nodata(tmp_path):
    """A -9999 fill the file does not declare: refused as out of Mars' relief with the fix (dem_nodata); given
    as ``dem_nodata`` it is nodata: filled outside the coarsest level, refused under it (around the site)."""
    z = analytic_grid()
    z[:40, :40] = -9999.0  # a corner outside level 0 (the DEM is 50 km, level 0 32.8 km)
    path = write_raw(tmp_path / "fill.tif", z)
    with pytest.raises(
        TerrainError, match=r"outside -9\.\.22 km, the relief of Mars.*-9999\.0\.\..*dem_nodata"
    ):
        _base(path)
    dem = _base(path, dem_nodata=-9999)
    assert dem.height_m.min() > analytic_grid().min() - analytic(X_SITE, Y_SITE) - 1.0  # no -9999 m pit
    z[245:255, 245:255] = -9999.0  # at the site
    write_raw(path, z)
    with pytest.raises(
        TerrainError, match=r"100 NaN/nodata pixels \(nodata \[-9999\.0\]\) under the coarsest"
    ):
        _base(path, dem_nodata=-9999)
    # a declared fill needs no dem_nodata
    z[245:255, 245:255] = analytic_grid()[245:255, 245:255]
    write_raw(path, z, nodata=-9999.0)
    assert _base(path).height_m.min() == dem.height_m.min()


@pytest.mark.parametrize(
    ("edit", "found"),
    [
        (lambda z: z + 3_389_500.0, r"3389\d+\.\d\.\.3391\d+\.\d m"),  # a radius product, not heights
        (
            lambda z: np.where(np.arange(z.shape[0])[:, None] + np.arange(z.shape[1]) == 0, 30_000.0, z),
            r"30000\.0 m",
        ),
        (
            lambda z: np.where(np.arange(z.shape[0])[:, None] + np.arange(z.shape[1]) == 0, -12_000.0, z),
            r"-12000\.0\.\.",
        ),
    ],
    ids=["radius", "too-high", "too-low"],
)
def test_heights_outside_the_body_are_refused(tmp_path, edit, found):
    path = write_raw(tmp_path / "odd.tif", edit(analytic_grid()))
    with pytest.raises(TerrainError, match=rf"dem_path=.*outside -9\.\.22 km, the relief of Mars.*{found}"):
        _base(path)


def test_dem_nodata_must_be_finite():
    with pytest.raises(TerrainError, match=r"dem_nodata = nan"):
        TerrainParams.from_dict({"dem_nodata": float("nan")})
