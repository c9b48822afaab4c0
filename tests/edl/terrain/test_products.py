"""Orbital products as the site map (issue 23 item 3): PDS3 / PDS4 / IAU-CRS GeoTIFF DTMs and orthoimages.

Every product is written here with an analytic content and a georeferencing known exactly
(tests/edl/terrain/_products.py): a DTM holding a plane plus a Gaussian bump at a known map coordinate,
an orthoimage holding a linear brightness ramp plus a bright 5 x 5 pixel block. Bounds and why:

- heights within 1 cm: the products store heights at 5 mm steps (int16, SCALING_FACTOR 0.005) or as float32;
  the bicubic resampling of the 20 m DTM onto the texels errs < 1 mm on a bump of sigma = 4 DTM pixels, and
  the site's own height (z = 0 there) is one such sample;
- positions within 0.1 texel: the bump's peak (a 3-point log-parabola on the level's cells, exact for a
  Gaussian up to the cell averaging, < 0.01 cell here) and the block's centroid in the level's albedo, each
  against where the label puts them;
- the ramp's albedo to 1e-5: bilinear resampling is exact on a linear field (GDAL widens the kernel when
  downsampling, symmetrically, which keeps it exact); 1e-5 of albedo is 0.4 m of the ramp, 0.05 texel.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

rasterio = pytest.importorskip("rasterio")  # the [geo] extra

from rasterio.crs import CRS  # noqa: E402

from edl.errors import TerrainError  # noqa: E402
from edl.terrain import TerrainParams, build_pyramid  # noqa: E402
from edl.terrain.base import geotiff_base  # noqa: E402
from edl.terrain.pyramid import content_hash  # noqa: E402
from tests.edl.terrain._products import HIRISE_NULL, R_MARS, Grid, write_gdal, write_pds3  # noqa: E402
from tests.edl.terrain._terrain_cases import NO_ARTIFICIAL  # noqa: E402

S_DTM = 20.0  # DTM pixel, metres (a CTX-like DTM; HiRISE's are 1-2 m)
N_DTM = 320  # 6.4 km square
LAT_TS = -20.0  # the PDS3 label's CENTER_LATITUDE (the equirectangular's standard parallel)
LON_0 = 30.0
# the same projection as an IAU_2015 CRS (49910 is clon 0, standard parallel 0: both set to the label's)
IAU_EQC = CRS.from_wkt(
    CRS.from_string("IAU_2015:49910")
    .to_wkt()
    .replace('PARAMETER["standard_parallel_1",0]', f'PARAMETER["standard_parallel_1",{LAT_TS}]')
    .replace('PARAMETER["central_meridian",0]', f'PARAMETER["central_meridian",{LON_0}]')
)
# the DTM grid: integer LINE/SAMPLE_PROJECTION_OFFSET near latitude -20 deg
_LPO = round(R_MARS * math.radians(LAT_TS) / S_DTM) + N_DTM // 2
DTM = Grid(x_left=30_000.0, y_top=_LPO * S_DTM, s=S_DTM, n_rows=N_DTM, n_cols=N_DTM)
# the site: off the pixel centres, near the middle of the DTM (map metres)
X_SITE = DTM.x_left + (N_DTM / 2 - 0.5) * S_DTM + 3.1
Y_SITE = DTM.y_top - (N_DTM / 2 - 0.5) * S_DTM - 7.3
BUMP = (150.0, -100.0, 80.0, 40.0)  # site-frame east, north, sigma, amplitude (m)
Z0, GX, GY = -2500.0, 0.01, -0.005  # plane: height at the site, slopes east / north


def analytic(x, y):
    """DTM heights (m above the datum) at map coordinates (x, y)."""
    u, v = x - X_SITE, y - Y_SITE
    bx, by, sig, amp = BUMP
    return Z0 + GX * u + GY * v + amp * np.exp(-((u - bx) ** 2 + (v - by) ** 2) / (2 * sig**2))


TABLE = {
    **NO_ARTIFICIAL,
    "grid_size": 64,
    "texture_factor": 2,
    "n_levels": 2,
    "coarsest_spacing_m": 64.0,  # level 0: 4.1 km (32 m texels), level 1: 1 km (8 m texels)
    "site_x_m": X_SITE,
    "site_y_m": Y_SITE,
    "backdrop_width_px": 128,
    "mask_floor_slope_deg": 30.0,  # the bump is steeper than the default 6 deg floor
}
HALF = TABLE["grid_size"] * TABLE["coarsest_spacing_m"] / 2  # level 0's half extent, m
SCALE, OFFSET = 0.005, -2500.0  # int16 products: height = 0.005 stored - 2500


def dtm_heights() -> np.ndarray:
    xs, ys = DTM.centres()
    return analytic(xs[None, :], ys[:, None])


def write_dtm(
    tmp_path, kind: str, *, holes: bool = True, grid: Grid = DTM, **label
) -> tuple[str, np.ndarray]:
    """(path, the heights the product holds: NaN on its nodata) of a DTM product of ``kind``."""
    z = analytic(grid.centres()[0][None, :], grid.centres()[1][:, None])
    stem = str(tmp_path / kind)
    if kind.endswith("float32"):
        stored = z.astype(np.float32)
        fill = HIRISE_NULL
        held = stored.astype(np.float64)
    else:
        stored = np.round((z - OFFSET) / SCALE)
        fill = -32768
        held = stored * SCALE + OFFSET
    if holes:  # a nodata corner outside level 0 (and its cubic stencil)
        stored = stored.copy()
        stored[:20, :20] = fill
        held = held.copy()
        held[:20, :20] = np.nan
    if kind == "pds3-attached-int16":
        path = write_pds3(stem, grid, stored, "int16", attached=True, scaling=SCALE, offset=OFFSET, missing=fill,
                          **label)  # fmt: skip
    elif kind == "pds3-detached-float32":
        path = write_pds3(stem, grid, stored, "float32", attached=False, missing=fill, **label)
    elif kind == "pds4-int16":
        path = write_gdal(f"{stem}.xml", "PDS4", grid, stored, "int16", IAU_EQC, nodata=fill, scale=SCALE,
                          offset=OFFSET)  # fmt: skip
    elif kind == "geotiff-iau-float32":
        path = write_gdal(f"{stem}.tif", "GTiff", grid, stored, "float32", IAU_EQC, nodata=fill)
    else:
        raise ValueError(kind)
    return path, held


DTM_KINDS = ["pds3-attached-int16", "pds3-detached-float32", "pds4-int16", "geotiff-iau-float32"]


def expected_cells(pyr) -> list[np.ndarray]:
    """Each level's cell heights from the analytic DTM, as the pyramid defines them: texels are point samples
    at their centres, except inside the child's footprint where the parent's texels are the child's r x r
    block means (the pull-up, edl.terrain.pyramid); a cell is the mean of its texels; z = 0 at the site."""
    texels = []
    for lv in pyr.levels:
        t = lv.spacing_m / lv.texture_factor
        xs = -lv.n * lv.spacing_m / 2 + (np.arange(lv.n * lv.texture_factor) + 0.5) * t
        texels.append(analytic(X_SITE + xs[None, :], Y_SITE + xs[:, None]) - analytic(X_SITE, Y_SITE))
    r = pyr.params.refinement
    for k in range(len(texels) - 2, -1, -1):
        m = texels[k].shape[0]
        mc, k0 = m // r, m * (r - 1) // (2 * r)
        texels[k][k0 : k0 + mc, k0 : k0 + mc] = texels[k + 1].reshape(mc, r, mc, r).mean(axis=(1, 3))
    out = []
    for lv, tex in zip(pyr.levels, texels, strict=True):
        tf = lv.texture_factor
        out.append(tex.reshape(lv.n, tf, lv.n, tf).mean(axis=(1, 3)))
    return out


def _log_parabola_peak(f: np.ndarray) -> tuple[float, float]:
    """Sub-cell (row, col) of the maximum of a positive Gaussian-like array (3-point fit of log f)."""
    i, j = np.unravel_index(np.argmax(f), f.shape)
    out = []
    for a, b, c in ((f[i - 1, j], f[i, j], f[i + 1, j]), (f[i, j - 1], f[i, j], f[i, j + 1])):
        la, lb, lc = np.log([a, b, c])
        out.append(0.5 * (la - lc) / (la - 2 * lb + lc))
    return i + out[0], j + out[1]


@pytest.mark.parametrize("kind", DTM_KINDS)
def test_dtm_products_land_where_their_labels_say(tmp_path, kind):
    path, held = write_dtm(tmp_path, kind)
    params = TerrainParams.from_dict({**TABLE, "dem_path": path})
    base = geotiff_base(params, HALF)
    assert base.meta["driver"] == {"pds3": "PDS", "pds4": "PDS4", "geot": "GTiff"}[kind[:4]]
    # the base grid is the product's: south-west pixel centre and spacing from the label, metres
    assert base.spacing_m == S_DTM
    assert base.x0_m == pytest.approx(DTM.x_left - X_SITE, abs=1e-6)
    assert base.y0_m == pytest.approx(DTM.y_top - (N_DTM - 1) * S_DTM - Y_SITE, abs=1e-6)
    # heights: the stored values x scale + offset, relative to the site's (1 cm; nodata filled, not kept)
    site_h = base.meta["site_height_m"]
    assert site_h == pytest.approx(analytic(X_SITE, Y_SITE), abs=0.01)
    valid = np.isfinite(held)
    assert np.abs((base.height_m[::-1] + site_h)[valid] - held[valid]).max() < 0.01
    assert np.isfinite(base.height_m).all() and base.height_m.min() > np.nanmin(held) - site_h - 0.01
    assert abs(base.meta["map_scale_east"] - 1.0) < 1e-3 and abs(base.meta["map_scale_north"] - 1.0) < 1e-3

    pyr = build_pyramid(params, use_cache=False)
    assert pyr.levels[0].meta["dem"]["site_height_m"] == site_h
    assert pyr.levels[0].meta["dem"]["driver"] == base.meta["driver"]
    bx, by, _sig, _amp = BUMP
    for lv, want in zip(pyr.levels, expected_cells(pyr), strict=True):
        t = lv.spacing_m / lv.texture_factor
        assert np.abs(lv.height_m - want).max() < 0.01, f"level {lv.index}"
        # the bump's peak on the level's cells, against its map coordinate: within 0.1 texel
        xc = lv.x0_m + np.arange(lv.n) * lv.spacing_m
        plane = GX * xc[None, :] + GY * xc[:, None]  # centred level: y0 == x0
        row, col = _log_parabola_peak(lv.height_m - plane + 1e-9)
        assert abs(lv.x0_m + col * lv.spacing_m - bx) < 0.1 * t, f"level {lv.index}"
        assert abs(lv.y0_m + row * lv.spacing_m - by) < 0.1 * t, f"level {lv.index}"
    # the finer level samples the DTM itself (its 20 m pixels are finer than level 0's 32 m texels)
    assert pyr.levels[1].meta["base_from_dem"] is True and pyr.levels[0].meta["base_from_dem"] is False


# ---- the orthoimage as the albedo ---------------------------------------------------------------------------
S_ORTHO = 12.0  # finer than level 0's 32 m texels, coarser than level 1's 8 m
# 250 x 250 px (3 km) from 1.8 km west / 1.2 km north of the site: covers level 1, part of level 0
ORTHO = Grid(
    x_left=X_SITE - 1800.0, y_top=Y_SITE + 1200.0, s=S_ORTHO, n_rows=250, n_cols=250
)  # fmt: skip
BLOCK = (100, 160)  # first row / column of the bright 5 x 5 block
NODATA_PATCH = (slice(200, 230), slice(20, 50))  # a fill patch inside level 0, outside level 1
DN_REF = 2000.0


def ortho_dn() -> np.ndarray:
    """Stored DN (rows north to south): 2000 + 3 per column - 6 per row, + 1000 on the block, 0 on the patch."""
    i, j = np.mgrid[0 : ORTHO.n_rows, 0 : ORTHO.n_cols]
    dn = 2000 + 3 * (j - 125) - 6 * (i - 125)
    dn[BLOCK[0] : BLOCK[0] + 5, BLOCK[1] : BLOCK[1] + 5] += 1000
    dn[NODATA_PATCH] = 0
    return dn


def ramp_dn(x, y):
    """The ramp (without the block) at site-frame points: 3 DN per 12 m east, 6 DN per 12 m north."""
    j = (X_SITE + x - ORTHO.x_left) / S_ORTHO
    i = (ORTHO.y_top - (Y_SITE + y)) / S_ORTHO
    return 2000 + 3 * (j - 125) - 6 * (i - 125)


def write_ortho(tmp_path, kind: str) -> str:
    dn = ortho_dn()
    stem = str(tmp_path / f"ortho-{kind}")
    if kind == "pds3":
        return write_pds3(stem, ORTHO, dn, "uint16", attached=False, missing=0)
    if kind == "pds4":
        return write_gdal(f"{stem}.xml", "PDS4", ORTHO, dn, "uint16", IAU_EQC, nodata=0)
    return write_gdal(f"{stem}.tif", "GTiff", ORTHO, dn, "uint16", IAU_EQC, nodata=0)


@pytest.fixture(scope="module")
def dtm_path(tmp_path_factory):
    return write_dtm(tmp_path_factory.mktemp("dtm"), "pds3-attached-int16")[0]


def _texel_centres(lv):
    t = lv.spacing_m / lv.texture_factor
    xs = -lv.n * lv.spacing_m / 2 + (np.arange(lv.n * lv.texture_factor) + 0.5) * t
    return np.meshgrid(xs, xs)


def _box(x, y, west, east, south, north):
    """Texel centres (x, y) strictly inside a site-frame box."""
    return (x > west) & (x < east) & (y > south) & (y < north)


@pytest.mark.parametrize("kind", ["pds3", "pds4", "geotiff"])
def test_the_orthoimage_becomes_the_albedo(tmp_path, dtm_path, kind):
    mean = 0.22
    params = TerrainParams.from_dict(
        {**TABLE, "dem_path": dtm_path, "albedo_path": write_ortho(tmp_path, kind), "albedo_dn_ref": DN_REF,
         "albedo_mean": mean}
    )  # fmt: skip
    pyr = build_pyramid(params, use_cache=False)
    fine, coarse = pyr.levels[1], pyr.levels[0]
    x, y = _texel_centres(fine)
    t = fine.spacing_m / fine.texture_factor
    # the ramp: a = albedo_mean * v / v_ref, exact (bilinear on a linear field) away from the block
    want = mean * ramp_dn(x, y) / DN_REF
    bw = ORTHO.x_left + (BLOCK[1] - 0.5) * S_ORTHO - X_SITE  # the block's west edge, site frame
    bn = ORTHO.y_top - (BLOCK[0] - 0.5) * S_ORTHO - Y_SITE  # its north edge
    be, bs = bw + 5 * S_ORTHO, bn - 5 * S_ORTHO
    pad = 2 * S_ORTHO  # the bilinear support of the block's edge pixels
    away = ~_box(x, y, bw - pad, be + pad, bs - pad, bn + pad)
    assert np.abs(fine.albedo - want)[away].max() < 1e-5
    # the block: +1000 DN lands centred where the label puts it (centroid within 0.1 texel)
    extra = np.where(away, 0.0, fine.albedo - want)
    assert extra.max() == pytest.approx(mean * 1000 / DN_REF, rel=1e-4)  # 5 px > 1 texel: its flat top
    cx, cy = (extra * x).sum() / extra.sum(), (extra * y).sum() / extra.sum()
    assert abs(cx - (bw + be) / 2) < 0.1 * t and abs(cy - (bs + bn) / 2) < 0.1 * t
    assert fine.meta["albedo_coverage"] == 1.0
    # level 0: outside the orthoimage and on its nodata patch the synthetic albedo (albedo_mean here)
    x0, y0 = _texel_centres(coarse)
    t0 = coarse.spacing_m / coarse.texture_factor
    west, north = ORTHO.x_left - S_ORTHO / 2 - X_SITE, ORTHO.y_top + S_ORTHO / 2 - Y_SITE
    east, south = west + ORTHO.n_cols * S_ORTHO, north - ORTHO.n_rows * S_ORTHO
    margin = t0 / 2 + S_ORTHO  # a texel's bilinear support reaches half a texel and one pixel
    outside = ~_box(x0, y0, west - margin, east + margin, south - margin, north + margin)
    assert (coarse.albedo[outside] == np.float32(mean)).all()
    pw = ORTHO.x_left + (NODATA_PATCH[1].start + 1) * S_ORTHO - X_SITE
    pe = ORTHO.x_left + (NODATA_PATCH[1].stop - 2) * S_ORTHO - X_SITE
    pn = ORTHO.y_top - (NODATA_PATCH[0].start + 1) * S_ORTHO - Y_SITE
    ps = ORTHO.y_top - (NODATA_PATCH[0].stop - 2) * S_ORTHO - Y_SITE
    in_patch = _box(x0, y0, pw + margin, pe - margin, ps + margin, pn - margin)
    assert in_patch.sum() >= 4 and (coarse.albedo[in_patch] == np.float32(mean)).all()
    inside = _box(x0, y0, west + margin, east - margin, south + margin, north - margin)
    inside &= ~_box(x0, y0, pw - 2 * margin, pe + 2 * margin, ps - 2 * margin, pn + 2 * margin)
    inside &= ~_box(x0, y0, bw - 2 * t0, be + 2 * t0, bs - 2 * t0, bn + 2 * t0)
    assert np.abs(coarse.albedo - mean * ramp_dn(x0, y0) / DN_REF)[inside].max() < 1e-5
    assert 0.3 < coarse.meta["albedo_coverage"] < 0.7
    # the shading comes from the DTM and the scenario's sun on that albedo
    assert not np.array_equal(fine.shaded, fine.albedo)


def test_default_reference_is_the_mean_over_level_0(tmp_path, dtm_path):
    contrast = 2.0
    params = TerrainParams.from_dict(
        {**TABLE, "dem_path": dtm_path, "albedo_path": write_ortho(tmp_path, "pds3"), "albedo_contrast": contrast}
    )  # fmt: skip
    pyr = build_pyramid(params, use_cache=False)
    ref = pyr.levels[0].meta["albedo_dn_ref"]
    # v_ref: the mean of the ramp over the covered level-0 texels (the ramp's mean there, +/- the block)
    x0, y0 = _texel_centres(pyr.levels[0])
    west, north = ORTHO.x_left - X_SITE, ORTHO.y_top - Y_SITE
    inside = _box(x0, y0, west, west + 3000, north - 3000, north)
    assert ref == pytest.approx(ramp_dn(x0, y0)[inside].mean(), rel=0.02)
    assert pyr.levels[1].meta["albedo_dn_ref"] == ref
    # a = albedo_mean (1 + c (v / v_ref - 1)) on the finest level, ramp part
    fine = pyr.levels[1]
    x, y = _texel_centres(fine)
    want = params.albedo_mean * (1 + contrast * (ramp_dn(x, y) / ref - 1))
    assert np.median(np.abs(fine.albedo - want)) < 1e-5


def test_the_cache_key_follows_the_products_files(tmp_path):
    dem, _ = write_dtm(tmp_path, "pds3-detached-float32")
    ortho = write_ortho(tmp_path, "pds3")
    params = TerrainParams.from_dict({**TABLE, "dem_path": dem, "albedo_path": ortho})
    key = content_hash(params)
    assert content_hash(params.replace(albedo_contrast=1.5)) != key
    # the detached labels' data files count: same size, one byte changed
    for data in (tmp_path / "ortho-pds3.IMG", tmp_path / "pds3-detached-float32.IMG"):
        raw = bytearray(data.read_bytes())
        raw[len(raw) // 2] ^= 0xFF
        data.write_bytes(bytes(raw))
        new = content_hash(params)
        assert new != key
        key = new
    # and a cached pyramid is rebuilt for it, a cached one loads as built
    cache = tmp_path / "cache"
    built = build_pyramid(params, cache_dir=cache)
    again = build_pyramid(params, cache_dir=cache)
    assert again.from_cache and not built.from_cache
    np.testing.assert_array_equal(again.levels[1].albedo, built.levels[1].albedo)


# ---- bad input: each refused naming the file and the fix ----------------------------------------------------
def _bad(tmp_path, case):
    table = dict(TABLE)
    if case == "no-projection":
        table["dem_path"] = write_dtm(tmp_path, "pds3-attached-int16", projection=False)[0]
        return table, r"dem_path=.*not georeferenced.*IMAGE_MAP_PROJECTION.*fix"
    if case == "truncated":
        table["dem_path"] = write_dtm(tmp_path, "pds3-detached-float32", lines=N_DTM + 10)[0]
        return table, r"dem_path=.*330 lines x 320 samples.*holds 409600 bytes; fix"
    if case == "detached-data-file":
        write_dtm(tmp_path, "pds3-detached-float32")
        table["dem_path"] = str(tmp_path / "pds3-detached-float32.IMG")
        return table, r"dem_path=.*data file of the detached label 'pds3-detached-float32.LBL'"
    if case == "scale-at-site":  # an equirectangular true at the equator, used at latitude -20 deg
        table["dem_path"] = write_dtm(tmp_path, "pds3-attached-int16", center_lat=0.0)[0]
        return table, r"dem_path=.*scale at the site is 1\.06\d+ east.*fix: reproject"
    if case == "bands":
        path = tmp_path / "rgb.tif"
        with rasterio.open(path, "w", driver="GTiff", width=8, height=8, count=3, dtype="uint8", crs=IAU_EQC,
                           transform=rasterio.transform.Affine(20, 0, 0, 0, -20, 0)) as dst:  # fmt: skip
            dst.write(np.zeros((3, 8, 8), np.uint8))
        table["dem_path"] = str(path)
        return table, r"dem_path=.*has 3 bands.*fix: extract the band"
    if case == "geographic-with-site-xy":
        path = tmp_path / "geo.tif"
        deg = S_DTM / R_MARS * 180 / math.pi
        with rasterio.open(path, "w", driver="GTiff", width=N_DTM, height=N_DTM, count=1, dtype="float32",
                           crs=CRS.from_string("IAU_2015:49900"),
                           transform=rasterio.transform.Affine(deg, 0, 29.9, 0, -deg, -19.9)) as dst:  # fmt: skip
            dst.write(np.full((1, N_DTM, N_DTM), -2500.0, np.float32))
        table["dem_path"] = str(path)
        return table, r"site_x_m=.*geographic CRS.*fix: give the site as site_lon_deg"
    dem = write_dtm(tmp_path, "pds3-attached-int16")[0]
    table["dem_path"] = dem
    if case == "ortho-elsewhere":
        far = Grid(x_left=X_SITE + 50_000, y_top=Y_SITE, s=S_ORTHO, n_rows=250, n_cols=250)
        table["albedo_path"] = write_pds3(str(tmp_path / "far"), far, ortho_dn(), "uint16", attached=False)
        return table, r"albedo_path=.*covers none of level 0.*fix"
    if case == "ortho-no-projection":
        table["albedo_path"] = write_pds3(
            str(tmp_path / "np"), ORTHO, ortho_dn(), "uint16", attached=False, projection=False
        )
        return table, r"albedo_path=.*not georeferenced.*IMAGE_MAP_PROJECTION"
    if case == "ortho-missing":
        table["albedo_path"] = str(tmp_path / "nope.LBL")
        return table, r"albedo_path=.*no such file.*PDS3"
    raise ValueError(case)


BAD = ["no-projection", "truncated", "detached-data-file", "scale-at-site", "bands", "geographic-with-site-xy",
       "ortho-elsewhere", "ortho-no-projection", "ortho-missing"]  # fmt: skip


@pytest.mark.parametrize("case", BAD)
def test_bad_products_are_refused_with_the_fix(tmp_path, case):
    table, match = _bad(tmp_path, case)
    with pytest.raises(TerrainError, match=match):
        build_pyramid(TerrainParams.from_dict(table), use_cache=False)


def test_a_geographic_dem_cannot_place_an_orthoimage(tmp_path):
    path = tmp_path / "geo.tif"
    deg = S_DTM / R_MARS * 180 / math.pi
    n = 400
    with rasterio.open(path, "w", driver="GTiff", width=n, height=n, count=1, dtype="float32",
                       crs=CRS.from_string("IAU_2015:49900"),
                       transform=rasterio.transform.Affine(deg, 0, 30 - n / 2 * deg, 0, -deg, -20 + n / 2 * deg)
                       ) as dst:  # fmt: skip
        dst.write(np.full((1, n, n), -2500.0, np.float32))
    table = {k: v for k, v in TABLE.items() if not k.startswith("site_")}
    table.update(
        dem_path=str(path), albedo_path=write_ortho(tmp_path, "pds3"), site_lon_deg=30.0, site_lat_deg=-20.0
    )
    with pytest.raises(TerrainError, match=r"albedo_path=.*dem_path=.*is geographic.*fix: reproject the DEM"):
        build_pyramid(TerrainParams.from_dict(table), use_cache=False)


@pytest.mark.parametrize(
    ("table", "match"),
    [
        ({"albedo_path": "o.tif"}, "albedo_path .* needs dem_path"),
        ({"dem_path": "d.tif", "albedo_dn_ref": 10.0}, "albedo_dn_ref=10.0 .* needs albedo_path"),
        ({"dem_path": "d.tif", "albedo_contrast": 2.0}, "albedo_contrast=2.0 .* needs albedo_path"),
        (
            {"dem_path": "d.tif", "albedo_path": "o.tif", "albedo_contrast": 0.0},
            r"albedo_contrast = 0.0.*\(0, 10\]",
        ),
        ({"dem_path": "d.tif", "albedo_path": "o.tif", "albedo_dn_ref": -1.0}, r"albedo_dn_ref = -1.0"),
        ({"dem_path": "d.tif", "albedo_path": "o.tif", "albedo_nodata": math.nan}, r"albedo_nodata = nan"),
    ],
)
def test_albedo_keys_are_validated(table, match):
    with pytest.raises(TerrainError, match=match):
        TerrainParams.from_dict(table)


def test_relative_albedo_path_resolves_against_the_scenario_folder(tmp_path):
    p = TerrainParams.from_dict({"dem_path": "d.LBL", "albedo_path": "o.LBL"}, base_dir=tmp_path)
    assert p.albedo_path == str(tmp_path / "o.LBL") and p.dem_path == str(tmp_path / "d.LBL")


# ---- the whole chain: a PDS3 DTM + orthoimage -> terrain -> bank -> a short rendered descent --------------------
def write_site(folder) -> str:
    """A PDS3 site: a 20 km DTM (50 m, attached label, int16 + SCALING_FACTOR) and a 600 m orthoimage (0.5 m,
    detached label, uint8 with MISSING_CONSTANT 0) of smoothed noise around the site; the tiny scenario of
    tests/edl/ground (its 300 -> 231 m window) over them. Returns the scenario file's path."""
    from scipy import ndimage

    from tests.edl.ground._bank_cases import TOML

    s = 50.0
    grid = Grid(x_left=round((X_SITE - 10_000) / s) * s, y_top=round((Y_SITE + 10_000) / s) * s, s=s, n_rows=400,
                n_cols=400)  # fmt: skip
    xs, ys = grid.centres()
    u, v = xs[None, :] - X_SITE, ys[:, None] - Y_SITE
    z = Z0 + GX * u + GY * v + 60.0 * np.exp(-((u - 3000) ** 2 + (v - 2000) ** 2) / (2 * 1500.0**2))
    write_pds3(str(folder / "dtm"), grid, np.round((z - OFFSET) / SCALE), "int16", attached=True, scaling=SCALE,
               offset=OFFSET, missing=-32768)  # fmt: skip
    so = 0.5
    ortho = Grid(x_left=X_SITE - 300 + so / 2, y_top=Y_SITE + 300 - so / 2, s=so, n_rows=1200, n_cols=1200)
    noise = ndimage.gaussian_filter(np.random.default_rng(23).standard_normal((1200, 1200)), 2.0)
    dn = np.clip(np.round(128 + 45 * noise / noise.std()), 1, 255)
    write_pds3(str(folder / "ortho"), ortho, dn, "uint8", attached=False, missing=0)
    terrain = (
        f'dem_path = "dtm.IMG"\nalbedo_path = "ortho.LBL"\nsite_x_m = {X_SITE!r}\nsite_y_m = {Y_SITE!r}\n'
        "albedo_contrast = 1.0\n"
    )
    path = folder / "real-site.toml"
    path.write_text(TOML.replace("[terrain]\n", "[terrain]\n" + terrain, 1).replace("tiny-bank", "real-site"))
    return str(path)


@pytest.mark.gl
@pytest.mark.slow
def test_a_pds3_site_flies_terrain_bank_and_descent(tmp_path_factory):
    import contextlib
    import io
    import time

    from correlator.bank import FilterBank
    from edl.cli import main
    from edl.config.scenario import load_scenario
    from edl.ground import descent_eval as de
    from edl.ground import plan as bp
    from tests.edl.ground._bank_cases import H_HI

    folder = tmp_path_factory.mktemp("real_site")
    toml = write_site(folder)
    tick = time.perf_counter()
    sc = load_scenario(toml)
    levels = bp.terrain_levels(sc)
    t_terrain = time.perf_counter() - tick
    fine = levels[-1]
    assert fine.meta["albedo_coverage"] == 1.0 and levels[0].meta["albedo_coverage"] < 0.01
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["bank", "build", toml, "--out", str(folder / "bank"), "--max-altitude", str(H_HI)])
    assert rc == 0, buf.getvalue()[-2000:]
    t_bank = time.perf_counter() - tick - t_terrain
    bank = FilterBank.load(folder / "bank")
    res = de.run_descent(sc, levels, bank, config=de.EvalConfig(start_altitude_m=H_HI))
    s = de.summarize(res)
    t_all = time.perf_counter() - tick
    print(f"real site: terrain {t_terrain:.1f} s, bank {t_bank:.1f} s ({len(bank)} filters), total {t_all:.1f} s; "
          f"lock {s['lock_fraction']:.3f} of {s['frames']} frames, median {s['err_med_px']:.3f} px, "
          f"p95 {s['err_p95_px']:.3f} px")  # fmt: skip
    n = s["frames"]
    assert n >= 15  # the window 300 -> 231 m at 10 Hz (tests/edl/ground/test_descent_eval.py)
    assert s["lock_fraction"] >= (n - 2) / n  # the tracker's M = 3 of N = 5 start
    assert s["err_med_px"] <= 0.5 and s["err_p95_px"] <= 2.0  # the bars


def test_site_xy_gives_the_labels_map_coordinates(tmp_path):
    from edl.terrain.products import site_xy

    path, _ = write_dtm(tmp_path, "pds3-attached-int16")
    lon, lat = 30.5, -20.1
    # equirectangular on the label's sphere: x = R cos(lat_ts) (lon - lon0), y = R lat (radians)
    want = (R_MARS * math.cos(math.radians(LAT_TS)) * math.radians(lon - LON_0), R_MARS * math.radians(lat))
    assert site_xy(path, lon, lat) == pytest.approx(want, abs=1e-3)
    geo = tmp_path / "geo.tif"
    write_gdal(
        geo,
        "GTiff",
        Grid(30.0, -20.0, 0.001, 8, 8),
        np.zeros((8, 8)),
        "float32",
        CRS.from_string("IAU_2015:49900"),
    )
    with pytest.raises(TerrainError, match=r"geographic CRS.*site_lon_deg"):
        site_xy(str(geo), lon, lat)


def test_the_real_site_example_validates_and_names_its_missing_files():
    """examples/real-site-example.toml points at user-provided products: it loads (every key validated)
    and building its terrain without them says which file is missing."""
    from pathlib import Path

    from edl.config.scenario import load_scenario
    from edl.terrain.pyramid import terrain_levels

    path = Path(__file__).resolve().parents[3] / "examples" / "real-site-example.toml"
    sc = load_scenario(str(path))
    params = TerrainParams.from_dict(sc.terrain, base_dir=path.parent)
    assert params.dem_path.endswith(".IMG") and params.albedo_path.endswith(".IMG")
    assert Path(params.dem_path).parent == path.parent / "site"
    with pytest.raises(TerrainError, match=r"dem_path=.*DTEEC_.*no such file"):
        terrain_levels(sc)
