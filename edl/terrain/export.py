"""Exporters of terrain levels: georeferenced GeoTIFF (and its reader), MuJoCo hfield data, pyrender mesh.

GeoTIFF layout (rasterio, pixel-is-area, north-up): ``<path>`` holds the grid (band 1 height_m,
band 2 mask) with pixel centres on the grid points, ``<stem>_texture.tif`` the texture (band 1 albedo,
band 2 shaded) at ``texture_factor`` texels per cell over the same extent. The CRS is a transverse
Mercator tangent at the site on a sphere of Mars radius (the site frame to first order: conformal,
unit scale at the site), and the tags carry the site-frame origin, spacing, level index,
texture_factor and the level's meta (JSON).

MuJoCo hfield (MuJoCo normalises elevation data to [0, 1] and scales it by size[2]; so each level gets
its own size[2] = max - min and pos.z = min, see docs/stack.md): ``data[i * ncol + j]`` is the grid
point at row i (north) and column j (east), which is MuJoCo's order (the first sample is at (-x, -y),
verified with ``mj_ray`` in the tests).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from edl.config.terrain import MARS_RADIUS_M
from edl.errors import TerrainError
from edl.terrain.level import TerrainLevel


def _site_crs(lat_deg: float, lon_deg: float, radius_m: float):
    from rasterio.crs import CRS

    return CRS.from_proj4(
        f"+proj=tmerc +lat_0={lat_deg} +lon_0={lon_deg} +k=1 +x_0=0 +y_0=0 +R={radius_m} +units=m +no_defs"
    )


def _texture_path(path: Path) -> Path:
    return path.with_name(path.stem + "_texture" + path.suffix)


def level_to_geotiff(
    level: TerrainLevel,
    path: str | Path,
    site_lat_deg: float = -11.0,
    site_lon_deg: float = -41.0,
    radius_m: float = MARS_RADIUS_M,
) -> tuple[Path, Path]:
    """Write ``level`` as two GeoTIFFs (grid and texture, see module docstring); returns their paths."""
    import rasterio
    from rasterio.transform import Affine

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    crs = _site_crs(site_lat_deg, site_lon_deg, radius_m)
    s = level.spacing_m
    west = level.x0_m - s / 2
    north = level.y0_m + (level.n - 1) * s + s / 2
    tags = {
        "MOC_FRAME": "site ENU (x east, y north, z up), origin at the landing site, metres",
        "MOC_LEVEL_INDEX": str(level.index),
        "MOC_SPACING_M": repr(level.spacing_m),
        "MOC_X0_M": repr(level.x0_m),
        "MOC_Y0_M": repr(level.y0_m),
        "MOC_TEXTURE_FACTOR": str(level.texture_factor),
        "MOC_META": json.dumps(level.meta),
    }
    grid = np.stack([level.height_m[::-1], level.mask[::-1]]).astype(np.float32)
    with rasterio.open(
        path,
        "w",
        driver="GTiff",
        width=level.n,
        height=level.n,
        count=2,
        dtype="float32",
        crs=crs,
        transform=Affine(s, 0.0, west, 0.0, -s, north),
        compress="deflate",
    ) as dst:
        dst.write(grid)
        dst.update_tags(**tags)
        dst.set_band_description(1, "height_m")
        dst.set_band_description(2, "mask")
    tex_path = _texture_path(path)
    m = level.albedo.shape[0]
    ts = s / level.texture_factor
    tex = np.stack([level.albedo[::-1], level.shaded[::-1]]).astype(np.float32)
    with rasterio.open(
        tex_path,
        "w",
        driver="GTiff",
        width=m,
        height=m,
        count=2,
        dtype="float32",
        crs=crs,
        transform=Affine(ts, 0.0, west, 0.0, -ts, north),
        compress="deflate",
    ) as dst:
        dst.write(tex)
        dst.update_tags(**tags)
        dst.set_band_description(1, "albedo")
        dst.set_band_description(2, "shaded")
    return path, tex_path


def read_level_geotiff(path: str | Path) -> TerrainLevel:
    """Read a level written by :func:`level_to_geotiff` (texture file optional)."""
    import rasterio

    path = Path(path)
    if not path.is_file():
        raise TerrainError(f"read_level_geotiff: no such file {str(path)!r}")
    with rasterio.open(path) as src:
        tags = src.tags()
        if "MOC_SPACING_M" not in tags:
            raise TerrainError(
                f"{str(path)!r} is not a moc-sim terrain level (no MOC_* tags); use dem_path for DEMs"
            )
        grid = src.read().astype(np.float32)
    tex_path = _texture_path(path)
    if tex_path.is_file():
        with rasterio.open(tex_path) as src:
            tex = src.read().astype(np.float32)
        albedo, shaded = tex[0][::-1], tex[1][::-1]
    else:
        albedo = shaded = np.zeros((0, 0), np.float32)
    return TerrainLevel(
        index=int(tags["MOC_LEVEL_INDEX"]),
        spacing_m=float(tags["MOC_SPACING_M"]),
        x0_m=float(tags["MOC_X0_M"]),
        y0_m=float(tags["MOC_Y0_M"]),
        height_m=np.ascontiguousarray(grid[0][::-1]),
        albedo=np.ascontiguousarray(albedo),
        shaded=np.ascontiguousarray(shaded),
        mask=np.ascontiguousarray(grid[1][::-1]),
        texture_factor=int(tags["MOC_TEXTURE_FACTOR"]),
        meta=json.loads(tags.get("MOC_META", "{}")),
    )


def hfield_data(level: TerrainLevel, base_depth_m: float | None = None, min_range_m: float = 1e-3) -> dict:
    """MuJoCo hfield description of a level (see module docstring).

    Returns a dict with ``nrow``, ``ncol``, ``data`` (float32, nrow*ncol, in [0, 1], row-major: row i is
    north y = y0 + i s), ``size`` = (half_x, half_y, z_range, base_depth), ``pos`` = (centre_x, centre_y,
    min height) in the site frame, and ``z_min``/``z_max``. ``base_depth_m`` defaults to 5 % of the
    relief (>= 1 m); ``min_range_m`` keeps size[2] > 0 on flat levels, as MuJoCo requires.
    """
    h = np.asarray(level.height_m, dtype=np.float64)
    z_min, z_max = float(h.min()), float(h.max())
    z_range = max(z_max - z_min, min_range_m)
    data = ((h - z_min) / z_range).astype(np.float32)
    half = level.extent_m / 2
    depth = max(0.05 * z_range, 1.0) if base_depth_m is None else base_depth_m
    if not depth > 0:
        raise TerrainError(f"hfield_data: base_depth_m={base_depth_m!r} must be > 0 (MuJoCo size[3])")
    x_min, x_max, y_min, y_max = level.bounds_m
    return {
        "nrow": level.n,
        "ncol": level.n,
        "data": np.clip(data, 0.0, 1.0).ravel(),
        "size": (half, half, z_range, depth),
        "pos": ((x_min + x_max) / 2, (y_min + y_max) / 2, z_min),
        "z_min": z_min,
        "z_max": z_max,
    }


def texture_image(level: TerrainLevel, which: str = "shaded", tint=(1.0, 1.0, 1.0)):
    """The level's texture as an RGB PIL image (row 0 = north, as images are stored)."""
    from PIL import Image

    arr = getattr(level, which)
    rgb = np.clip(arr[::-1, :, None] * np.asarray(tint, dtype=np.float32)[None, None, :], 0.0, 1.0)
    return Image.fromarray((rgb * 255.0 + 0.5).astype(np.uint8))


def level_mesh(level: TerrainLevel, stride: int = 1, which: str = "shaded"):
    """Textured ``trimesh.Trimesh`` of a level for pyrender: vertices at every ``stride``-th grid point.

    Vertex (x, y, z) in the site frame; UV (u, v) = ((x - x_w) / L, (y - y_s) / L) with x_w, y_s the
    west/south edges of the texture (half a cell beyond the grid points) and L = n · spacing its size,
    so each vertex samples the texel block centred on it. The material is the shaded texture.
    """
    import trimesh

    if stride < 1 or (level.n - 1) % stride:
        raise TerrainError(f"level_mesh: stride={stride} must be >= 1 and divide n - 1 = {level.n - 1}")
    idx = np.arange(0, level.n, stride)
    k = len(idx)
    s = level.spacing_m
    xs = level.x0_m + idx * s
    ys = level.y0_m + idx * s
    X, Y = np.meshgrid(xs, ys)
    Z = level.height_m[np.ix_(idx, idx)].astype(np.float64)
    vertices = np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])
    size = level.n * s
    uv = np.column_stack(
        [(X.ravel() - (level.x0_m - s / 2)) / size, (Y.ravel() - (level.y0_m - s / 2)) / size]
    )
    i, j = np.meshgrid(np.arange(k - 1), np.arange(k - 1), indexing="ij")
    v00 = (i * k + j).ravel()
    v01 = v00 + 1
    v10 = v00 + k
    v11 = v10 + 1
    faces = np.concatenate([np.column_stack([v00, v01, v11]), np.column_stack([v00, v11, v10])])
    visual = trimesh.visual.TextureVisuals(uv=uv, image=texture_image(level, which))
    return trimesh.Trimesh(vertices=vertices, faces=faces, visual=visual, process=False)


def backdrop_mesh(backdrop, n_lat: int = 64, n_lon: int = 96):
    """Textured sphere-patch ``trimesh.Trimesh`` of the backdrop in the site frame (UV on lat/lon)."""
    import trimesh
    from PIL import Image

    lat = np.linspace(*backdrop.lat_range_deg, n_lat)
    lon = np.linspace(*backdrop.lon_range_deg, n_lon)
    LAT, LON = np.meshgrid(lat, lon, indexing="ij")
    vertices = backdrop.site_frame_points(LAT, LON).reshape(-1, 3)
    uv = np.column_stack(
        [
            (
                (LON - backdrop.lon_range_deg[0]) / (backdrop.lon_range_deg[1] - backdrop.lon_range_deg[0])
            ).ravel(),
            (
                (LAT - backdrop.lat_range_deg[0]) / (backdrop.lat_range_deg[1] - backdrop.lat_range_deg[0])
            ).ravel(),
        ]
    )
    i, j = np.meshgrid(np.arange(n_lat - 1), np.arange(n_lon - 1), indexing="ij")
    v00 = (i * n_lon + j).ravel()
    faces = np.concatenate(
        [
            np.column_stack([v00, v00 + 1, v00 + n_lon + 1]),
            np.column_stack([v00, v00 + n_lon + 1, v00 + n_lon]),
        ]
    )
    img = Image.fromarray((np.clip(backdrop.texture[::-1], 0, 1) * 255 + 0.5).astype(np.uint8)).convert("RGB")
    visual = trimesh.visual.TextureVisuals(uv=uv, image=img)
    return trimesh.Trimesh(vertices=vertices, faces=faces, visual=visual, process=False)
