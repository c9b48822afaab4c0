"""Writers of small planetary products whose georeferencing is known exactly (shared by the product tests).

PDS3: the label is PVL text written by hand (attached: label records padded to RECORD_BYTES, then the
image; detached: a ``.LBL`` naming the ``.IMG``) with an ``IMAGE_MAP_PROJECTION`` object. Pixel placement,
GDAL's reading of the keywords (edl.terrain.products): the centre of 0-based pixel (line i, sample j) is
at x = (j - SAMPLE_PROJECTION_OFFSET) MAP_SCALE, y = (LINE_PROJECTION_OFFSET - i) MAP_SCALE.
PDS4 and GeoTIFF: written with GDAL's own drivers through rasterio, with an IAU_2015 CRS.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

R_MARS = 3_396_190.0  # the IAU 2015 Mars sphere, metres (the labels' A_AXIS_RADIUS)
HIRISE_NULL = -3.4028226550889045e38  # HiRISE DTMs' MISSING_CONSTANT = 16#FF7FFFFB#

_SAMPLE_TYPES = {"int16": ("LSB_INTEGER", 16), "uint16": ("LSB_UNSIGNED_INTEGER", 16), "float32": ("PC_REAL", 32),
                 "uint8": ("UNSIGNED_INTEGER", 8)}  # fmt: skip


@dataclass(frozen=True)
class Grid:
    """A north-up product grid: pixel (i, j) centre at x = x_left + j s, y = y_top - i s (map metres)."""

    x_left: float
    y_top: float
    s: float
    n_rows: int
    n_cols: int

    def centres(self) -> tuple[np.ndarray, np.ndarray]:
        """(x of every column, y of every row), map metres."""
        return self.x_left + np.arange(self.n_cols) * self.s, self.y_top - np.arange(self.n_rows) * self.s

    @property
    def spo(self) -> float:  # SAMPLE_PROJECTION_OFFSET: x = (j - SPO) s
        return -self.x_left / self.s

    @property
    def lpo(self) -> float:  # LINE_PROJECTION_OFFSET: y = (LPO - i) s
        return self.y_top / self.s


def pds3_label(grid: Grid, dtype: str, *, data: str | None, center_lat=-20.0, center_lon=30.0,
               scaling=None, offset=None, missing=None, projection=True, lines=None) -> str:  # fmt: skip
    """PVL text of a PDS3 image label; ``data`` the detached file name (None: attached, pointer filled in
    by :func:`write_pds3`); ``lines`` overrides LINES (a label that does not match its data)."""
    sample_type, bits = _SAMPLE_TYPES[dtype]
    record_bytes = grid.n_cols * bits // 8
    pointer = f'"{data}"' if data is not None else "{pointer}"
    image = [
        "OBJECT = IMAGE",
        f"  LINES = {lines or grid.n_rows}",
        f"  LINE_SAMPLES = {grid.n_cols}",
        f"  SAMPLE_TYPE = {sample_type}",
        f"  SAMPLE_BITS = {bits}",
        "  BANDS = 1",
    ]
    if scaling is not None:
        image += [f"  SCALING_FACTOR = {scaling!r}", f"  OFFSET = {offset!r}"]
    if missing is not None:
        image.append(f"  MISSING_CONSTANT = {missing!r}")
    image.append("END_OBJECT = IMAGE")
    proj = []
    if projection:
        proj = [
            "OBJECT = IMAGE_MAP_PROJECTION",
            '  ^DATA_SET_MAP_PROJECTION = "DSMAP.CAT"',
            '  MAP_PROJECTION_TYPE = "EQUIRECTANGULAR"',
            '  PROJECTION_LATITUDE_TYPE = "PLANETOCENTRIC"',
            f"  A_AXIS_RADIUS = {R_MARS / 1000:.2f} <KM>",
            f"  B_AXIS_RADIUS = {R_MARS / 1000:.2f} <KM>",
            f"  C_AXIS_RADIUS = {R_MARS / 1000:.2f} <KM>",
            '  COORDINATE_SYSTEM_NAME = "PLANETOCENTRIC"',
            '  POSITIVE_LONGITUDE_DIRECTION = "EAST"',
            '  KEYWORD_LATITUDE_TYPE = "PLANETOCENTRIC"',
            f"  CENTER_LATITUDE = {center_lat!r} <DEG>",
            f"  CENTER_LONGITUDE = {center_lon!r} <DEG>",
            f"  LINE_PROJECTION_OFFSET = {grid.lpo!r} <PIXEL>",
            f"  SAMPLE_PROJECTION_OFFSET = {grid.spo!r} <PIXEL>",
            f"  MAP_SCALE = {grid.s!r} <METERS/PIXEL>",
            "END_OBJECT = IMAGE_MAP_PROJECTION",
        ]
    head = [
        "PDS_VERSION_ID = PDS3",
        "RECORD_TYPE = FIXED_LENGTH",
        f"RECORD_BYTES = {record_bytes}",
        f"FILE_RECORDS = {grid.n_rows}" if data is not None else "FILE_RECORDS = {file_records}",
    ]
    if data is None:
        head.append("LABEL_RECORDS = {label_records}")
    head.append(f"^IMAGE = {pointer}")
    return "\r\n".join([*head, *image, *proj, "END", ""])


def write_pds3(stem, grid: Grid, stored: np.ndarray, dtype: str, *, attached: bool, **label) -> str:
    """Write ``stored`` (rows north to south) as a PDS3 product; returns the path to open (the .IMG with an
    attached label, else the .LBL)."""
    data = np.ascontiguousarray(stored.astype(np.dtype(dtype).newbyteorder("<")))
    img = f"{stem}.IMG"
    if not attached:
        with open(f"{stem}.LBL", "w", newline="") as fh:
            fh.write(pds3_label(grid, dtype, data=img.rsplit("/", 1)[-1], **label))
        data.tofile(img)
        return f"{stem}.LBL"
    template = pds3_label(grid, dtype, data=None, **label)
    record_bytes = grid.n_cols * data.itemsize
    n_label = 1
    while True:  # the label's own length decides how many records it takes
        text = template.format(pointer=n_label + 1, label_records=n_label, file_records=n_label + grid.n_rows)
        need = math.ceil(len(text) / record_bytes)
        if need <= n_label:
            break
        n_label = need
    with open(img, "wb") as fh:
        fh.write(text.encode("ascii").ljust(n_label * record_bytes, b" "))
        fh.write(data.tobytes())
    return img


def write_gdal(path, driver: str, grid: Grid, stored: np.ndarray, dtype: str, crs, *, nodata=None,
               scale=None, offset=None) -> str:  # fmt: skip
    """Write ``stored`` with GDAL's ``driver`` (``"PDS4"``: the .xml label and its data file; ``"GTiff"``)."""
    import rasterio
    from rasterio.transform import Affine

    transform = Affine(grid.s, 0.0, grid.x_left - grid.s / 2, 0.0, -grid.s, grid.y_top + grid.s / 2)
    kw = {} if nodata is None else {"nodata": nodata}
    with rasterio.open(path, "w", driver=driver, width=grid.n_cols, height=grid.n_rows, count=1, dtype=dtype,
                       crs=crs, transform=transform, **kw) as dst:  # fmt: skip
        dst.write(stored.astype(dtype), 1)
        if scale is not None:
            dst.scales = (scale,)
            dst.offsets = (offset,)
    return str(path)
