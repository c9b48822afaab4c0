"""The base DEM of the site (synthetic valley or a georeferenced DTM product) and its valley-floor mask.

Both sources end as a :class:`BaseDEM`: a regular grid in the site frame N (east-north-up, origin at the
landing site, z = 0 at the site's elevation), row index growing to the north. The base is coarse
(~100-500 m/px, MOLA-like); the pyramid adds everything finer.

DEM files (rasterio/GDAL): a GeoTIFF, a PDS3 image (attached or detached label), a PDS4 product or an
ISIS3 cube, all read through one path (:func:`edl.terrain.products.open_raster` adds the checks specific
to the planetary formats: a data file given for its detached label, band count, truncated data):

* projected CRS in metres (a HiRISE/CTX DTM's equirectangular or polar stereographic, an IAU_2015 code):
  the site is given as ``site_x_m``/``site_y_m`` in the raster CRS and the site frame is the CRS plane
  shifted to the site. Map-projection scale error is refused above 1 % at the site
  (:data:`~edl.terrain.products.MAX_SCALE_ERROR`, e.g. an equirectangular product whose standard parallel
  is far from the site); the scale factors and the grid convergence (map north vs true north, which the
  site frame takes as north) are recorded in the meta;
* geographic CRS (lon/lat degrees): the site is ``site_lon_deg``/``site_lat_deg`` and the DEM is
  resampled (bicubic) onto a local tangent grid on a sphere of ``body_radius_m`` (the sinusoidal projection
  centred on the site: x = R (lon - lon0) cos(lat), y = R (lat - lat0)); ``site_x_m`` is refused there.

Values: band 1's stored values times its ``scale`` plus its ``offset`` (GDAL metadata: a PDS3 label's
SCALING_FACTOR / OFFSET, PDS4 scaling_factor / value_offset; planetary DEMs ship int16 with a scale), metres.
A PDS label's MISSING_CONSTANT is the file's declared nodata. Nodata: the value the file declares, ``[terrain] dem_nodata`` (a raw stored
value, for a fill the file does not declare, e.g. -9999) and NaN. A nodata pixel under the coarsest level
(which holds the site) is refused, not filled; elsewhere it is filled with the mean height.

Checks, each a :class:`~edl.errors.TerrainError` naming the field and the fix: the file opens, it is
georeferenced (CRS and a non-identity transform), unrotated, with square pixels, metric or degree units,
a finite non-zero scale, every valid height inside the body's relief (Mars: -9..+22 km, the Moon
-10..+11.5 km, another radius +-1 % of it: an undeclared fill value or a radius product is caught here),
the site and the whole coarsest level lie inside it, and no nodata holes under the coarsest level.

A DEM finer than a level's parent texels holds detail the parent cannot carry: such a level samples the
DEM itself (:meth:`BaseDEM.sample_cells`) instead of refining its parent's base heights.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from edl.config.terrain import MARS_RADIUS_M, TerrainParams
from edl.errors import TerrainError
from edl.terrain.fbm import fbm_surface, psd_constant
from edl.terrain.products import (
    MAX_SCALE_ERROR,
    describe_ungeoreferenced,
    files_sha256,
    map_scale,
    open_raster,
)


@dataclass(frozen=True, eq=False)
class BaseDEM:
    """A regular site-frame grid: ``height_m[i, j]`` at (x0 + j s, y0 + i s), metres, row grows north."""

    height_m: np.ndarray
    x0_m: float
    y0_m: float
    spacing_m: float
    mask: np.ndarray | None = None
    meta: dict = field(default_factory=dict)
    _boxed: dict = field(default_factory=dict, repr=False)

    def _coords(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.stack([(y - self.y0_m) / self.spacing_m, (x - self.x0_m) / self.spacing_m])

    def sample(self, x: np.ndarray, y: np.ndarray, order: int = 3, which: str = "height") -> np.ndarray:
        """Spline-interpolated height (order 3) or mask (order 1) at site-frame points (x, y)."""
        arr = self.height_m if which == "height" else self.mask
        return ndimage.map_coordinates(
            arr, self._coords(x, y), order=order, mode="nearest", prefilter=order > 1
        )

    def sample_cells(self, x: np.ndarray, y: np.ndarray, cell_m: float) -> np.ndarray:
        """Height of cells of side ``cell_m`` centred at site-frame points (x, y), metres.

        Cells wider than 1.5 DEM pixels are box-averaged first (a running mean over the odd number of DEM
        pixels nearest to ``cell_m``, so the mean stays centred) and the box means are spline-sampled
        (order 3): a point sample of a finer DEM would alias. Narrower cells are the spline sample itself.
        """
        k = 2 * round((cell_m / self.spacing_m - 1.0) / 2.0) + 1 if cell_m > 1.5 * self.spacing_m else 1
        if k == 1:
            return self.sample(x, y, order=3)
        if k not in self._boxed:
            self._boxed[k] = ndimage.uniform_filter(self.height_m, size=k, mode="nearest")
        return ndimage.map_coordinates(self._boxed[k], self._coords(x, y), order=3, mode="nearest")

    def covers(self, half_extent_m: float, margin_px: float = 2.0) -> bool:
        h, w = self.height_m.shape
        x1 = self.x0_m + (w - 1) * self.spacing_m
        y1 = self.y0_m + (h - 1) * self.spacing_m
        pad = margin_px * self.spacing_m
        return (
            self.x0_m + pad <= -half_extent_m
            and x1 - pad >= half_extent_m
            and self.y0_m + pad <= -half_extent_m
            and y1 - pad >= half_extent_m
        )


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def valley_height(params: TerrainParams, x: np.ndarray, y: np.ndarray, wiggle: np.ndarray | float = 0.0):
    """Analytic synthetic valley (without its random relief), metres above the floor at the site.

    Across-axis coordinate c (metres from the valley centreline): the floor is flat out to the wall foot
    at |c| = W/2 + wiggle, the wall rises by ``wall_height_m`` as H (1 + tanh(2 tanS (|c| - c_mid)/H))/2
    (steepest slope = ``wall_slope_deg``, mid-height at c_mid = W/2 + wiggle + 2 H / (2 tanS)) and the
    floor tilts along the axis by ``floor_tilt_deg``.
    """
    az = math.radians(params.valley_azimuth_deg)
    along = x * math.sin(az) + y * math.cos(az)
    across = x * math.cos(az) - y * math.sin(az) - params.valley_offset_m
    tan_s = math.tan(math.radians(params.wall_slope_deg))
    hw = params.wall_height_m
    if hw > 0:
        scale = hw / (2.0 * tan_s)  # tanh width such that the max slope is tan_s
        c_mid = params.valley_width_m / 2.0 + wiggle + 2.0 * scale
        wall = hw * 0.5 * (1.0 + np.tanh((np.abs(across) - c_mid) / scale))
    else:
        wall = np.zeros_like(across)
    return wall + along * math.tan(math.radians(params.floor_tilt_deg))


def synthetic_base(params: TerrainParams, half_extent_m: float, rng: np.random.Generator) -> BaseDEM:
    """The paper's site: a ~40 km wide valley, the landing site on its floor, on a coarse grid."""
    s = params.base_spacing_m
    half = half_extent_m + 4 * s
    n = 2 * math.ceil(half / s) + 1
    coords = (np.arange(n) - (n - 1) / 2) * s
    x, y = np.meshgrid(coords, coords)
    # along-axis meander of the wall line: a smooth 1-D random function (sum of sinusoids, 5-50 km waves)
    az = math.radians(params.valley_azimuth_deg)
    along = x * math.sin(az) + y * math.cos(az)
    k = 2 * np.pi / rng.uniform(5_000.0, 50_000.0, size=8)
    phase = rng.uniform(0, 2 * np.pi, size=8)
    amp = rng.standard_normal(8)
    amp *= params.wall_wiggle_m / max(float(np.sqrt(np.sum(amp**2) / 2.0)), 1e-12)
    wiggle = np.sum(
        amp[:, None, None] * np.sin(k[:, None, None] * along[None] + phase[:, None, None]), axis=0
    )
    z = valley_height(params, x, y, wiggle)
    if params.base_relief_m > 0:
        c = psd_constant(0.8, 1.0, 1000.0, 20_000.0)
        relief = fbm_surface(n, s, c, 0.8, 20_000.0, rng)
        relief *= params.base_relief_m / max(float(relief.std()), 1e-12)
        z = z + relief
    centre = (n - 1) // 2
    z = z - z[centre, centre]
    return BaseDEM(z, float(coords[0]), float(coords[0]), s, meta={"source": "synthetic valley"})


def _read_raster(path: str, field_name: str, nodata: float | None = None):
    """(values, crs, transform, info) of band 1 of a raster product (:func:`~edl.terrain.products.open_raster`):
    the stored values times the band's scale plus its offset
    (GDAL ``scale``/``offset`` metadata: planetary DEMs ship int16 with a scale), NaN where the pixel is
    nodata: the file's declared nodata value, ``nodata`` (``[terrain] dem_nodata``: a raw stored value,
    compared before scale/offset) or NaN. ``info``: the scale, offset, the nodata values used, the GDAL
    driver and the fix to print when the product is not georeferenced."""
    from rasterio.errors import RasterioIOError

    src = open_raster(path, field_name)
    try:
        with src:
            band = src.read(1, masked=True)  # masked: the declared nodata value or the file's mask band
            declared = src.nodata
            scale = float(src.scales[0]) if src.scales and src.scales[0] is not None else 1.0
            offset = float(src.offsets[0]) if src.offsets and src.offsets[0] is not None else 0.0
            crs, transform = src.crs, src.transform
            driver, ungeo_fix = src.driver, describe_ungeoreferenced(src)
    except RasterioIOError as exc:
        raise TerrainError(f"{field_name}={path!r}: cannot be read as a raster ({exc})") from exc
    if not (math.isfinite(scale) and scale != 0.0 and math.isfinite(offset)):
        raise TerrainError(
            f"{field_name}={path!r}: band 1 has scale {scale!r} and offset {offset!r}; fix: set a finite, "
            "non-zero scale (e.g. `gdal_edit.py -scale 1 -offset 0`)"
        )
    raw = np.asarray(band.data, dtype=np.float64)
    holes = np.ma.getmaskarray(band) | ~np.isfinite(raw)
    if nodata is not None:  # compared as given and as the file's own float type holds it
        holes |= raw == nodata
        if np.issubdtype(band.data.dtype, np.floating):
            holes |= band.data == band.data.dtype.type(nodata)
    arr = np.where(holes, np.nan, raw * scale + offset)
    info = {
        "scale": scale,
        "offset": offset,
        "nodata": [v for v in (declared, nodata) if v is not None],
        "driver": driver,
        "ungeo_fix": ungeo_fix,
    }
    return arr, crs, transform, info


# Heights (m from the datum) a DEM of the body may hold, with margin: Mars' MOLA relief runs from -8.2 km
# (Hellas) to +21.2 km (Olympus Mons); the Moon's (LOLA) from -9.1 to +10.8 km. Another radius: +-1 %.
_BODY_HEIGHTS_M = {
    MARS_RADIUS_M: ("Mars", -9_000.0, 22_000.0),
    1_737_400.0: ("the Moon", -10_000.0, 11_500.0),
}


def _check_heights(params: TerrainParams, path: str, arr: np.ndarray, info: dict) -> None:
    """Refuse heights outside the body's relief (an undeclared fill value, a radius product, wrong units)."""
    body, lo, hi = _BODY_HEIGHTS_M.get(
        params.body_radius_m,
        (
            f"a body of radius {params.body_radius_m / 1000:g} km",
            -0.01 * params.body_radius_m,
            0.01 * params.body_radius_m,
        ),
    )
    valid = arr[np.isfinite(arr)]
    if valid.size == 0:
        raise TerrainError(
            f"dem_path={path!r}: every pixel is nodata (nodata {info['nodata']}); fix: give a DEM"
        )
    out = (valid < lo) | (valid > hi)
    if out.any():
        h_min, h_max = float(valid.min()), float(valid.max())
        raise TerrainError(
            f"dem_path={path!r}: {int(out.sum())} pixel(s) hold heights outside {lo / 1000:g}..{hi / 1000:g} km, "
            f"the relief of {body} with margin (the DEM spans {h_min:.1f}..{h_max:.1f} m after scale "
            f"{info['scale']:g} and offset {info['offset']:g}; nodata {info['nodata'] or 'none declared'}); "
            "fix: if it is a fill value, give it as [terrain] dem_nodata (the raw stored value); if the DEM "
            "holds planetary radius or other units, convert it to metres above the datum"
        )


def _check_geo(path: str, field_name: str, crs, transform, shape, fix: str | None = None) -> None:
    if crs is None or transform.is_identity:
        raise TerrainError(
            f"{field_name}={path!r} is not georeferenced (CRS={crs}, transform={'identity' if transform.is_identity else 'set'}); "
            + (fix or describe_ungeoreferenced(None))
        )
    if abs(transform.b) > 1e-12 * abs(transform.a) or abs(transform.d) > 1e-12 * abs(transform.e):
        raise TerrainError(
            f"{field_name}={path!r} has a rotated geotransform ({tuple(transform)[:6]}); "
            "fix: resample it north-up with `gdalwarp`"
        )
    if not math.isclose(abs(transform.a), abs(transform.e), rel_tol=1e-6):
        raise TerrainError(
            f"{field_name}={path!r} has non-square pixels ({abs(transform.a)} x {abs(transform.e)}); "
            f"fix: resample to square pixels, e.g. `gdalwarp -tr {abs(transform.a)} {abs(transform.a)}`"
        )


def _to_site_grid(
    params: TerrainParams, path: str, field_name: str, arr, crs, transform, fix=None, meta=None
):
    """Raster -> (south-up array in the site frame, x0, y0, spacing); ``meta`` (a dict) receives the map
    projection's scale factors and convergence at the site."""
    _check_geo(path, field_name, crs, transform, arr.shape, fix)
    h, w = arr.shape
    if transform.e < 0:  # north-up raster: row 0 is north; the site frame grows north
        arr = arr[::-1]
        top_to_bottom = True
    else:
        top_to_bottom = False
    a = abs(transform.a)
    # centre of the (now south-most) first row / west-most column, raster CRS units
    x_first = transform.c + 0.5 * transform.a
    y_first = transform.f + (h - 0.5) * transform.e if top_to_bottom else transform.f + 0.5 * transform.e
    if crs.is_geographic:
        if params.site_x_m is not None:
            raise TerrainError(
                f"site_x_m={params.site_x_m}, site_y_m={params.site_y_m} are projected coordinates but "
                f"{field_name}={path!r} is in a geographic CRS (lon/lat degrees: {crs}); fix: give the site as "
                "site_lon_deg / site_lat_deg, or reproject the DEM to a projected CRS centred near the site "
                "(`gdalwarp -t_srs '+proj=eqc +lat_ts=<lat> +lon_0=<lon> +R=3396190'`)"
            )
        lon0, lat0 = params.site_lon_deg, params.site_lat_deg
        col = (lon0 - x_first) / a
        row = (lat0 - y_first) / a
        if not (0 <= col <= w - 1 and 0 <= row <= h - 1):
            raise TerrainError(
                f"site_lon_deg={lon0}, site_lat_deg={lat0} lies outside {field_name}={path!r} "
                f"(lon {x_first:.4f}..{x_first + (w - 1) * a:.4f}, lat {y_first:.4f}..{y_first + (h - 1) * a:.4f}); "
                "fix: give a site inside the DEM"
            )
        r = params.body_radius_m
        spacing = math.radians(a) * r  # metres per pixel along the meridian
        # local tangent grid: same number of points, spacing = the meridian spacing
        ny = h
        nx = max(2, math.floor((w - 1) * math.cos(math.radians(lat0))) + 1)
        xs = (np.arange(nx) - (lon0 - x_first) / a * math.cos(math.radians(lat0))) * spacing
        ys = (np.arange(ny) - row) * spacing
        X, Y = np.meshgrid(xs, ys)
        lat = lat0 + np.degrees(Y / r)
        lon = lon0 + np.degrees(X / (r * np.cos(np.radians(lat))))
        coords = np.stack([(lat - y_first) / a, (lon - x_first) / a])
        # NaN-aware bicubic: holes are checked separately on the output window
        nan_mask = np.isnan(arr)
        filled = np.where(nan_mask, 0.0, arr)
        out = ndimage.map_coordinates(filled, coords, order=3, mode="nearest")
        holes = ndimage.map_coordinates(nan_mask.astype(float), coords, order=1, mode="nearest") > 0
        out[holes] = np.nan
        return out, float(xs[0]), float(ys[0]), spacing
    units = (crs.linear_units or "").lower()
    if units not in ("metre", "meter", "m", "metres", "meters"):
        raise TerrainError(
            f"{field_name}={path!r}: projected CRS with linear units {crs.linear_units!r}; the site frame is "
            "in metres (fix: reproject to a metric CRS with `gdalwarp -t_srs`)"
        )
    if params.site_x_m is None:
        raise TerrainError(
            f"{field_name}={path!r} is in a projected CRS: give the site as site_x_m / site_y_m in that CRS "
            "(lon/lat is only read for geographic-CRS DEMs)"
        )
    x0 = x_first - params.site_x_m
    y0 = y_first - params.site_y_m
    if not (x0 <= 0 <= x0 + (w - 1) * a and y0 <= 0 <= y0 + (h - 1) * a):
        raise TerrainError(
            f"site_x_m={params.site_x_m}, site_y_m={params.site_y_m} lies outside {field_name}={path!r} "
            f"(x {x_first:.1f}..{x_first + (w - 1) * a:.1f}, y {y_first:.1f}..{y_first + (h - 1) * a:.1f}); "
            "fix: give a site inside the DEM"
        )
    scale = map_scale(crs, params.site_x_m, params.site_y_m)
    if scale is not None:
        kx, ky, conv = scale
        if max(abs(kx - 1.0), abs(ky - 1.0)) > MAX_SCALE_ERROR:
            raise TerrainError(
                f"{field_name}={path!r}: its map projection's scale at the site is {kx:.4f} east and {ky:.4f} "
                f"north (map metres per ground metre; more than {MAX_SCALE_ERROR:.0%} from 1); the site frame "
                "takes map metres as ground metres; fix: reproject it centred on the site, e.g. `gdalwarp "
                "-t_srs '+proj=eqc +lat_ts=<site lat> +lon_0=<site lon> +R=3396190'` (equirectangular) or a "
                "polar stereographic true at the site's latitude"
            )
        if meta is not None:
            meta.update(map_scale_east=kx, map_scale_north=ky, grid_convergence_deg=conv)
    return np.ascontiguousarray(arr), float(x0), float(y0), float(a)


def geotiff_base(params: TerrainParams, half_extent_m: float) -> BaseDEM:
    """Read ``params.dem_path`` (and ``mask_path``) into a site-frame :class:`BaseDEM` (see module doc)."""
    path = params.dem_path
    arr, crs, transform, info = _read_raster(path, "dem_path", params.dem_nodata)
    _check_geo(path, "dem_path", crs, transform, arr.shape, info["ungeo_fix"])
    _check_heights(params, path, arr, info)
    meta = {
        "source": str(path),
        "sha256": files_sha256(path),
        "crs": str(crs),
        "crs_wkt": crs.to_wkt(),
        "crs_geographic": bool(crs.is_geographic),
        "driver": info["driver"],
    }
    height, x0, y0, s = _to_site_grid(params, path, "dem_path", arr, crs, transform, info["ungeo_fix"], meta)
    if info["scale"] != 1.0 or info["offset"] != 0.0:
        meta.update(scale=info["scale"], offset=info["offset"])
    dem = BaseDEM(height, x0, y0, s, meta=meta)
    if not dem.covers(half_extent_m):
        extent = 2 * half_extent_m
        raise TerrainError(
            f"dem_path={path!r} does not cover the coarsest level ({extent / 1000:.1f} km square around the "
            f"site, plus 2 DEM pixels); fix: use a larger DEM, or lower coarsest_spacing_m / grid_size"
        )
    # holes under the coarsest level (plus the cubic stencil) are fatal
    i0 = max(0, math.floor((-half_extent_m - y0) / s) - 2)
    i1 = math.ceil((half_extent_m - y0) / s) + 3
    j0 = max(0, math.floor((-half_extent_m - x0) / s) - 2)
    j1 = math.ceil((half_extent_m - x0) / s) + 3
    window = height[i0:i1, j0:j1]
    n_nan = int(np.isnan(window).sum())
    if n_nan:
        raise TerrainError(
            f"dem_path={path!r} has {n_nan} NaN/nodata pixels (nodata {info['nodata'] or 'NaN only'}) under "
            "the coarsest level around the site: they are refused there, not filled (holes outside it are "
            "filled with the mean height); fix: fill the holes (e.g. `gdal_fillnodata.py`) or move the "
            "site / shrink the levels"
        )
    height = np.where(np.isnan(height), np.nanmean(window), height)
    site_h = float(ndimage.map_coordinates(height, [[(-y0) / s], [(-x0) / s]], order=3, mode="nearest")[0])
    height = height - site_h
    mask = None
    if params.mask_path is not None:
        marr, mcrs, mtransform, minfo = _read_raster(params.mask_path, "mask_path")
        if marr.shape != arr.shape or tuple(mtransform)[:6] != tuple(transform)[:6]:
            raise TerrainError(
                f"mask_path={params.mask_path!r} is not on the DEM's grid (shape {marr.shape} vs {arr.shape}, "
                "or a different geotransform); fix: resample it onto the DEM with `gdalwarp -te ... -ts ...`"
            )
        mh, *_ = _to_site_grid(
            params, params.mask_path, "mask_path", marr, mcrs, mtransform, minfo["ungeo_fix"]
        )
        if np.any(np.isnan(mh)) or np.nanmin(mh) < 0 or np.nanmax(mh) > 1:
            raise TerrainError(f"mask_path={params.mask_path!r}: values must lie in [0, 1] without holes")
        mask = mh
        dem.meta["mask_sha256"] = files_sha256(params.mask_path)
    meta = dict(dem.meta, site_height_m=site_h)
    return BaseDEM(height, x0, y0, s, mask=mask, meta=meta)


def derive_mask(dem: BaseDEM, params: TerrainParams) -> np.ndarray:
    """Valley-floor mask from the base DEM: 1 on the floor, 0 off it, a smooth edge inside the boundary.

    Floor = pixels with slope < ``mask_floor_slope_deg`` and |h - h_site| < ``mask_floor_height_m``,
    the connected region containing the site, holes filled. The mask ramps from 0 at the floor boundary
    to 1 at ``mask_edge_m`` inside it (smoothstep of the distance), so it is exactly 0 off the floor.
    """
    h = dem.height_m
    gy, gx = np.gradient(h, dem.spacing_m)
    slope = np.degrees(np.arctan(np.hypot(gx, gy)))
    floor = (slope < params.mask_floor_slope_deg) & (np.abs(h) < params.mask_floor_height_m)
    labels, _ = ndimage.label(floor)
    si = round(-dem.y0_m / dem.spacing_m)
    sj = round(-dem.x0_m / dem.spacing_m)
    lab = labels[si, sj]
    if lab == 0:
        raise TerrainError(
            f"the derived valley-floor mask is empty at the site (slope {slope[si, sj]:.1f} deg, "
            f"mask_floor_slope_deg={params.mask_floor_slope_deg}); fix: raise mask_floor_slope_deg / "
            "mask_floor_height_m or supply mask_path"
        )
    region = ndimage.binary_fill_holes(labels == lab)
    if params.mask_edge_m <= 0:
        return region.astype(np.float64)
    dist = ndimage.distance_transform_edt(region) * dem.spacing_m
    return _smoothstep((dist - 0.5 * dem.spacing_m) / params.mask_edge_m) * region


def load_base(params: TerrainParams, half_extent_m: float, rng: np.random.Generator) -> BaseDEM:
    """The base DEM (synthetic or GeoTIFF) with its mask (supplied or derived)."""
    dem = (
        synthetic_base(params, half_extent_m, rng)
        if params.dem_path is None
        else geotiff_base(params, half_extent_m)
    )
    if dem.mask is None:
        dem = BaseDEM(dem.height_m, dem.x0_m, dem.y0_m, dem.spacing_m, derive_mask(dem, params), dem.meta)
    return dem
