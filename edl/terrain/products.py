"""Orbital raster products read through GDAL (rasterio): DTMs and orthoimages as GeoTIFF, PDS3, PDS4 or ISIS3.

GDAL opens every format through one API, so the DEM reader of :mod:`edl.terrain.base` serves them all; this
module holds what is specific to the planetary products:

* :func:`open_raster`: opens a product and checks what GDAL does not: a PDS3 data file given without its
  detached label, more than one band, a complex sample type, and a data file shorter than its label says
  (GDAL reads the missing bytes as zeros without a word). Formats: a GeoTIFF, a PDS3 image (``.IMG`` with
  an attached label, or the detached ``.LBL``), a PDS4 product (its ``.xml`` label), an ISIS3 cube.
  GDAL turns a PDS3 ``IMAGE_MAP_PROJECTION`` (``EQUIRECTANGULAR``, ``POLAR STEREOGRAPHIC``, ...), a PDS4
  ``Cartography`` class or an ISIS3 ``Mapping`` group into a CRS and a geotransform, and the label's
  ``SCALING_FACTOR``/``OFFSET`` (PDS4 ``scaling_factor``/``value_offset``) and ``MISSING_CONSTANT``
  (PDS4 ``Special_Constants``) into the band's scale, offset and nodata. PDS3 pixel placement is GDAL's:
  the centre of 0-based pixel (line i, sample j) is at x = (j - SAMPLE_PROJECTION_OFFSET) MAP_SCALE,
  y = (LINE_PROJECTION_OFFSET - i) MAP_SCALE (GDAL's ``PDS_SampleProjOffset_Shift``/``..._Mult`` options
  change it for products written with another convention).
* :func:`files_sha256`: the content hash of every file GDAL reads for a product (the label and its data
  file), the terrain cache key's input.
* :func:`map_scale`: the map projection's scale factors and grid convergence at a point, to refuse a site
  frame whose map metres are not ground metres; :func:`site_xy`: a site's lon/lat as the product's map
  coordinates (``[terrain] site_x_m`` / ``site_y_m``).
* :class:`Orthoimage`: an orthoimage resampled onto a level's texel grid and mapped to normal albedo.
"""

from __future__ import annotations

import functools
import hashlib
import math
import os
import re
import warnings
from pathlib import Path

import numpy as np

from edl.errors import TerrainError

FORMATS = (
    "a GeoTIFF, a PDS3 image (.IMG with an attached label, or its detached .LBL), a PDS4 product "
    "(its .xml label) or an ISIS3 cube"
)
_RAW_DRIVERS = ("PDS", "PDS4", "ISIS3")

#: Largest relative deviation from 1 of the map projection's scale at the site that the site frame accepts.
#: The site frame takes map metres as ground metres: a 1 % scale error is 1 % in every distance the camera
#: sees (an equirectangular product whose standard parallel is 8 deg from the site, or a polar stereographic
#: product true at the pole used 23 deg from it).
MAX_SCALE_ERROR = 0.01


def _rasterio():
    try:
        import rasterio
    except ModuleNotFoundError as exc:  # pragma: no cover - rasterio is part of the [geo] extra
        raise TerrainError("reading rasters needs rasterio (pip install 'moc-sim[geo]')") from exc
    return rasterio


def _detached_label(path: Path) -> Path | None:
    for suffix in (".LBL", ".lbl", ".xml", ".XML"):
        cand = path.with_suffix(suffix)
        if cand != path and cand.is_file():
            return cand
    return None


def open_raster(path: str, field_name: str):
    """Open ``path`` as a single-band raster with rasterio (the caller closes it; see module docstring).

    Raises:
        TerrainError: no such file, not a raster GDAL reads, more than one band, a complex sample type, or
            a PDS/ISIS3 data file shorter than its label describes.
    """
    rasterio = _rasterio()
    from rasterio.errors import NotGeoreferencedWarning, RasterioIOError

    p = Path(path)
    if not p.is_file():
        raise TerrainError(f"{field_name}={path!r}: no such file (give the path of {FORMATS})")
    try:
        with warnings.catch_warnings():  # an ungeoreferenced raster is refused later with its own message
            warnings.simplefilter("ignore", NotGeoreferencedWarning)
            src = rasterio.open(path)
    except RasterioIOError as exc:
        label = _detached_label(p)
        hint = (
            f"; it looks like the data file of the detached label {label.name!r}: give that label's path"
            if label is not None
            else f"; give {FORMATS}"
        )
        raise TerrainError(f"{field_name}={path!r}: cannot be read as a raster ({exc}){hint}") from exc
    try:
        if src.count != 1:
            raise TerrainError(
                f"{field_name}={path!r} ({src.driver}) has {src.count} bands; a DTM or an orthoimage is read "
                "from one band; fix: extract the band, e.g. `gdal_translate -b 1 in out.tif` (HiRISE: the RED "
                "product)"
            )
        if np.issubdtype(np.dtype(src.dtypes[0]), np.complexfloating):
            raise TerrainError(
                f"{field_name}={path!r} ({src.driver}) holds complex samples ({src.dtypes[0]}), "
                "unsupported for heights or brightness; fix: give a real-valued product"
            )
        if src.driver in _RAW_DRIVERS:
            _check_raw_size(path, field_name, src)
    except BaseException:
        src.close()
        raise
    return src


def _label_text(path: str) -> str:
    with open(path, "rb") as fh:
        return fh.read(1 << 16).decode("latin-1")


def _data_offset(label_path: str, driver: str) -> int:
    """Byte offset of the image data named by the label (0 when the label does not say), best effort."""
    text = _label_text(label_path)
    if driver == "PDS":
        rec = re.search(r"^\s*RECORD_BYTES\s*=\s*(\d+)", text, re.M)
        ptr = re.search(r"^\s*\^IMAGE\s*=\s*(.+)$", text, re.M)
        if ptr is None:
            return 0
        value = ptr.group(1).strip()
        num = re.search(r"(\d+)\s*(<BYTES>)?\s*\)?\s*$", value)
        if num is None or (value.startswith('"') and "," not in value):
            return 0  # a detached file name alone: the data start at byte 0
        if num.group(2):
            return int(num.group(1)) - 1
        return (int(num.group(1)) - 1) * (int(rec.group(1)) if rec else 0)
    if driver == "PDS4":
        m = re.search(r"<Array_2D\w*>.*?<offset[^>]*>\s*(\d+)\s*</offset>", text, re.S)
        return int(m.group(1)) if m else 0
    m = re.search(r"^\s*StartByte\s*=\s*(\d+)", text, re.M)  # ISIS3 Core (1-based)
    return int(m.group(1)) - 1 if m else 0


def _check_raw_size(path: str, field_name: str, src) -> None:
    """Refuse a raw data file shorter than lines x samples x bytes (+ its offset) that the label gives."""
    label = os.path.abspath(path)
    data = [f for f in src.files if os.path.isfile(f) and os.path.abspath(f) != label] or [path]
    offset = _data_offset(path, src.driver)
    itemsize = np.dtype(src.dtypes[0]).itemsize
    needed = offset + src.height * src.width * itemsize
    have = os.path.getsize(data[0])
    if have < needed:
        raise TerrainError(
            f"{field_name}={path!r} ({src.driver}): the label describes {src.height} lines x {src.width} samples "
            f"of {itemsize * 8}-bit {src.dtypes[0]} ({needed} bytes from byte {offset}) but "
            f"{os.path.basename(data[0])!r} holds {have} bytes; fix: check LINES / LINE_SAMPLES / SAMPLE_BITS "
            "(PDS3), the Axis_Array elements (PDS4) or the Core dimensions (ISIS3) against the data file, or "
            "download it again (truncated)"
        )


def describe_ungeoreferenced(src) -> str:
    """The fix for a product without a CRS or geotransform, in the product's own terms."""
    driver = getattr(src, "driver", None)
    if driver == "PDS":
        return (
            "the PDS3 label has no usable IMAGE_MAP_PROJECTION object (MAP_PROJECTION_TYPE, CENTER_LATITUDE, "
            "CENTER_LONGITUDE, LINE/SAMPLE_PROJECTION_OFFSET, MAP_SCALE, A_AXIS_RADIUS); fix: use the "
            "map-projected product (a DTM or an orthoimage, not an EDR/RDR), or add the object to the label"
        )
    if driver == "PDS4":
        return (
            "the PDS4 label has no Cartography class (Spatial_Domain, Spatial_Reference_Information); fix: use "
            "the map-projected product, or write one with `gdal_translate -of PDS4 -a_srs ... -a_ullr ...`"
        )
    if driver == "ISIS3":
        return "the ISIS3 cube has no Mapping group; fix: map-project it (ISIS cam2map) first"
    return "fix: assign a CRS and geotransform, e.g. `gdal_edit.py -a_srs <CRS> -a_ullr <ulx uly lrx lry>`"


def files_sha256(path: str) -> str:
    """SHA-256 over every file GDAL reads for the product at ``path`` (names and contents, sorted), so a
    detached label's data file counts; the file alone when GDAL cannot open it. Memoised per process on
    each file's (path, size, mtime)."""
    files = [path]
    try:
        src = open_raster(path, "path")
    except TerrainError:
        pass
    else:
        with src:
            files = sorted(
                {os.path.abspath(f) for f in src.files if os.path.isfile(f)} | {os.path.abspath(path)}
            )
    h = hashlib.sha256()
    for f in files:
        st = os.stat(f)
        h.update(os.path.basename(f).encode())
        h.update(_one_file_sha256(f, st.st_size, st.st_mtime_ns).encode())
    return h.hexdigest()


@functools.lru_cache(maxsize=64)
def _one_file_sha256(path: str, size: int, mtime_ns: int) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _geogcs(crs):
    """The geographic CRS a projected CRS is built on (the WKT1 ``GEOGCS[...]`` node), and its ellipsoid."""
    from rasterio.crs import CRS

    wkt = crs.to_wkt(version="WKT1_GDAL")
    start = wkt.find("GEOGCS[")
    if start < 0:
        return None, None
    depth, end = 0, start
    for end in range(start, len(wkt)):
        if wkt[end] == "[":
            depth += 1
        elif wkt[end] == "]":
            depth -= 1
            if depth == 0:
                break
    node = wkt[start : end + 1]
    sph = re.search(r'SPHEROID\["[^"]*",\s*([0-9.eE+-]+),\s*([0-9.eE+-]+)', node)
    if sph is None:
        return None, None
    a, invf = float(sph.group(1)), float(sph.group(2))
    return CRS.from_wkt(node), (a, 0.0 if invf == 0 else 1.0 / invf)


def map_scale(crs, x: float, y: float) -> tuple[float, float, float] | None:
    """(k_east, k_north, convergence_deg) of the projected ``crs`` at map point (x, y), metres.

    k: map metres per ground metre along the map's x and y axes, from the map point and its neighbours
    100 m east and north taken to lon/lat on the CRS's own ellipsoid (a, f): a ground step is
    hypot(N cos(lat) dlon, M dlat) with M = a (1 - e²) / (1 - e² sin² lat)^1.5 and N = a / sqrt(1 - e² sin²
    lat). Convergence: the angle from true north to the map's +y axis, clockwise, degrees. None when the
    CRS has no ellipsoid GDAL can report.
    """
    from rasterio.warp import transform

    geog, ell = _geogcs(crs)
    if geog is None:
        return None
    d = 100.0
    lon, lat = transform(crs, geog, [x, x + d, x], [y, y, y + d])
    a, f = ell
    e2 = f * (2.0 - f)
    phi = math.radians(lat[0])
    w = 1.0 - e2 * math.sin(phi) ** 2
    m_r = a * (1.0 - e2) / w**1.5
    n_r = a / math.sqrt(w)

    def ground(i: int) -> tuple[float, float]:
        dlon = (lon[i] - lon[0] + 180.0) % 360.0 - 180.0
        return n_r * math.cos(phi) * math.radians(dlon), m_r * math.radians(lat[i] - lat[0])

    ex, nx = ground(1)
    ey, ny = ground(2)
    return d / math.hypot(ex, nx), d / math.hypot(ey, ny), math.degrees(math.atan2(ey, ny))


def site_xy(path: str, lon_deg: float, lat_deg: float) -> tuple[float, float]:
    """``(site_x_m, site_y_m)``: the map coordinates, in the projected CRS of the product at ``path``, of the
    point at longitude ``lon_deg`` (east positive) and latitude ``lat_deg`` on that CRS's own datum (the
    latitude type its label declares: planetocentric for the IAU_2015 spheres HiRISE and CTX DTMs use).

    Raises:
        TerrainError: the product cannot be read, is not georeferenced, or is not in a projected CRS.
    """
    from rasterio.warp import transform

    with open_raster(path, "dem_path") as src:
        crs = src.crs
        if crs is None or src.transform.is_identity:
            raise TerrainError(f"dem_path={path!r} is not georeferenced; {describe_ungeoreferenced(src)}")
    if not crs.is_projected:
        raise TerrainError(
            f"dem_path={path!r} is in a geographic CRS ({crs}): give the site as site_lon_deg / site_lat_deg "
            "instead of site_x_m / site_y_m"
        )
    geog, _ = _geogcs(crs)
    if geog is None:
        raise TerrainError(f"dem_path={path!r}: its CRS names no ellipsoid GDAL can report ({crs})")
    xs, ys = transform(geog, crs, [lon_deg], [lat_deg])
    return float(xs[0]), float(ys[0])


class Orthoimage:
    """``[terrain] albedo_path``: an orthoimage resampled onto each level's texel grid, as normal albedo.

    Placement: the texel grid of a level (site frame, :mod:`edl.terrain.level`) is the DEM's projected
    CRS shifted by the site (x_crs = site_x_m + x): ``rasterio.warp.reproject`` samples the orthoimage
    there from its own georeferencing (any CRS and resolution GDAL can transform into the DEM's), with
    bilinear weights (GDAL widens the kernel when the orthoimage is finer than the texels, so it also
    averages). Texels whose bilinear support holds no valid orthoimage pixel (outside its extent, its
    nodata) are NaN: "not covered", and the level keeps its synthetic albedo there.

    Brightness: v = DN x scale + offset (the band's, from the label) is mapped linearly to normal albedo,

        a = albedo_mean (1 + albedo_contrast (v / v_ref - 1)),   clipped to [0.01, 0.95] like the synthetic,

    so v_ref (``albedo_dn_ref``; default the mean of v over the coarsest level's covered texels) becomes
    the scenario's mean albedo and relative brightness differences are kept (times ``albedo_contrast``).
    """

    def __init__(self, path: str, nodata: float | None, dn_ref: float | None, contrast: float, mean: float):
        self.path = path
        self.src = open_raster(path, "albedo_path")
        if self.src.crs is None or self.src.transform.is_identity:
            self.src.close()
            raise TerrainError(
                f"albedo_path={path!r} is not georeferenced; {describe_ungeoreferenced(self.src)}"
            )
        self.nodata = nodata if nodata is not None else self.src.nodata
        scales, offsets = self.src.scales, self.src.offsets
        self.scale = float(scales[0]) if scales and scales[0] is not None else 1.0
        self.offset = float(offsets[0]) if offsets and offsets[0] is not None else 0.0
        if not (math.isfinite(self.scale) and self.scale != 0.0 and math.isfinite(self.offset)):
            self.src.close()
            raise TerrainError(
                f"albedo_path={path!r}: band 1 has scale {self.scale!r} and offset {self.offset!r}; fix: set a "
                "finite, non-zero scale (e.g. `gdal_edit.py -scale 1 -offset 0`)"
            )
        self.dn_ref = dn_ref
        self.contrast = contrast
        self.mean = mean

    def close(self) -> None:
        self.src.close()

    def __enter__(self) -> Orthoimage:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def sample(self, dem_crs, site_x_m: float, site_y_m: float, x_edge_m: float, y_edge_m: float,
               texel_m: float, m: int) -> np.ndarray:  # fmt: skip
        """v (after scale/offset) on an (m, m) texel grid whose south-west corner is (x_edge_m, y_edge_m) in
        the site frame, row 0 south; NaN where not covered."""
        rasterio = _rasterio()
        from rasterio.transform import Affine
        from rasterio.warp import Resampling, reproject

        west = site_x_m + x_edge_m
        north = site_y_m + y_edge_m + m * texel_m
        dst = np.full((m, m), np.nan, np.float32)
        reproject(
            source=rasterio.band(self.src, 1),
            destination=dst,
            src_nodata=self.nodata,
            dst_transform=Affine(texel_m, 0.0, west, 0.0, -texel_m, north),
            dst_crs=dem_crs,
            dst_nodata=np.nan,
            resampling=Resampling.bilinear,
        )
        v = dst[::-1].astype(np.float64) * self.scale + self.offset  # north-up -> row 0 south
        return v

    def albedo(self, v: np.ndarray, level_index: int) -> np.ndarray:
        """Normal albedo of the values ``v`` (NaN stays NaN); the first call fixes v_ref when not given."""
        if self.dn_ref is None:
            valid = v[np.isfinite(v)]
            if valid.size == 0:
                raise TerrainError(
                    f"albedo_path={self.path!r} covers none of level {level_index} (the coarsest) around the "
                    f"site (orthoimage bounds {tuple(round(b, 1) for b in self.src.bounds)} in {self.src.crs}); "
                    "fix: check that it is the orthoimage of the DEM's site and that both labels' map "
                    "projections are right"
                )
            self.dn_ref = float(valid.mean())
            if not self.dn_ref > 0:
                raise TerrainError(
                    f"albedo_path={self.path!r}: its mean value over level {level_index} is {self.dn_ref:g} "
                    "(after scale/offset); the albedo mapping a = albedo_mean v / v_ref needs a positive "
                    "reference; fix: give [terrain] albedo_dn_ref, or albedo_nodata for a fill value"
                )
        return self.mean * (1.0 + self.contrast * (v / self.dn_ref - 1.0))
