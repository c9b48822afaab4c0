"""The onboard map: what the bank planner trains on (``[map]``, :class:`edl.config.map.MapConfig`).

``kind = "world"``: the terrain levels themselves (the flight camera's own texture). ``kind = "orbital"``: an
orbital image product of the site made from the world, per terrain level (docs/onboard_map.md):

1. **Illumination** at the map's sun (``acquisition_utc`` through Mars24, or explicit angles): the pyramid
   rebuilt with that sun (:func:`edl.terrain.build_pyramid`, so the same heights and albedo re-shaded by
   :mod:`edl.terrain.shading` with cast shadows; cached by the terrain cache). Same sun: the levels' own.
2. **Optics**: a Gaussian PSF of sigma ``psf_sigma`` map pixels, applied on the texel grid
   (sigma_texels = psf_sigma g / t, g = ``gsd_m``, t the level's texel spacing).
3. **Sampling**: where the level's texels are finer than the map (t < g), the area average over each map
   pixel (pixel edges at integer multiples of g in the site frame; each texel's share is its overlap
   length, separably in east and north): P = A_N I A_E^T. Where t >= g the map is at least as fine as the
   texture: the texel grid is kept (the planner cannot use detail finer than the texel anyway).
4. **Noise**: Gaussian, sigma_n = ``noise_sigma`` or mean(P) / ``snr`` per map pixel, drawn from
   ``scenario.rng("map")``; on a texel grid coarser than the map, sigma_n g / t (the mean of (t/g)^2
   independent pixels). Each level draws its own (levels are independent products; the world's levels
   agree as block means, the map's noise does not).
5. **Orthorectification tie error** and resampling back onto the level's texel grid: the map shows the world
   point q at p = R q + d (R the rotation by ``tie_rotation_deg`` counter-clockwise about the site,
   d = (``tie_east_m``, ``tie_north_m``)), so texel p takes P at q = R^T (p - d), by cubic B-spline
   interpolation (``scipy.ndimage.map_coordinates``, order 3, prefiltered: it reproduces the samples at
   their own positions and shifts a band-limited texture to ~0.01 texel), clipped to [0, 1].

The heights stay the world's (the map is an image; the planner's renderer drapes it on the levels' hfields),
so a landmark the planner picks at map position p lies, in the world, at R^T (p - d): its fixes are off by
the tie error. The products are cached under ``<cache>/map/<key>/`` (``$MOC_SIM_CACHE``), key = SHA-256 of
the ``[map]`` table, the scenario seed, the source textures and this module's code; arrays are raw ``.npy``
with SHA-256 sums checked on load (a corrupt entry is rebuilt), so a cached load equals a fresh build.

Not modelled: missing craters (the world's craters are stamped into the levels' heights and albedo when
the pyramid is built; removing some from the map would need a second pyramid with a thinned catalogue, not
a texture operation), a DEM error (the planner's heights are the world's), noise consistent across levels.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import os
import shutil
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from scipy import ndimage, sparse

from edl.config.map import MapConfig
from edl.config.terrain import TerrainParams
from edl.errors import ScenarioError
from edl.terrain import TerrainLevel, build_pyramid, default_cache_dir

log = logging.getLogger(__name__)

MAP_FORMAT = 1


def texel_m(level: TerrainLevel) -> float:
    return level.spacing_m / level.texture_factor


def texel_edge_m(level: TerrainLevel) -> tuple[float, float]:
    """(east, north) of the level's south-west texture corner, m (edl.terrain.level's convention)."""
    return (level.x0_m - level.spacing_m / 2, level.y0_m - level.spacing_m / 2)


def area_matrix(edge_m: float, n: int, t: float, g: float) -> tuple[sparse.csr_matrix, int]:
    """Area-average operator from ``n`` texels of width ``t`` starting at ``edge_m`` onto map pixels of width
    ``g`` > ``t`` with edges at integer multiples of ``g``: (A of shape (n_pixels, n), index of the first
    pixel). Row p holds each texel's overlap with pixel p over the pixel's covered length (rows sum to 1;
    a pixel only partly inside the level averages the part it covers)."""
    a0 = edge_m + np.arange(n) * t
    a1 = a0 + t
    p_first = math.floor(edge_m / g)
    p0 = np.floor(a0 / g).astype(np.int64)
    p1 = np.floor(a1 / g).astype(np.int64)
    w0 = np.minimum(a1, (p0 + 1) * g) - a0
    w1 = np.where(p1 > p0, a1 - p1 * g, 0.0)
    rows = np.concatenate([p0, p1]) - p_first
    cols = np.concatenate([np.arange(n), np.arange(n)])
    vals = np.concatenate([w0, w1])
    keep = vals > 1e-12 * t
    n_pix = int(rows[keep].max()) + 1
    mat = sparse.csr_matrix((vals[keep], (rows[keep], cols[keep])), shape=(n_pix, n))
    sums = np.asarray(mat.sum(axis=1)).ravel()
    return sparse.diags(1.0 / sums) @ mat, p_first


def orbital_texture(
    level: TerrainLevel,
    shaded: np.ndarray,
    cfg: MapConfig,
    rng: np.random.Generator | None,
) -> np.ndarray:
    """The orbital product of one level (module docstring, steps 2-5), (m, m) float32 in [0, 1] on the
    level's texel grid. ``shaded``: the level's radiance factor at the map's sun (step 1). ``rng``: noise
    generator (None: no noise, whatever the config)."""
    tex = np.asarray(shaded, dtype=np.float64)
    m = tex.shape[0]
    t, g = texel_m(level), float(cfg.gsd_m)
    xe, ye = texel_edge_m(level)
    sigma_tex = cfg.psf_sigma * g / t
    if sigma_tex > 0:
        tex = ndimage.gaussian_filter(tex, sigma_tex, mode="nearest", truncate=4.0)
    coarse = g > t * (1 + 1e-9)
    if coarse:
        a_e, pe = area_matrix(xe, m, t, g)
        a_n, pn = area_matrix(ye, m, t, g)
        prod = a_n @ (a_e @ tex.T).T  # rows north, columns east
        pix, origin = g, (pe * g, pn * g)
    else:
        prod, pix, origin = tex, t, (xe, ye)
    if rng is not None:
        sigma_n = cfg.noise_sigma_for(float(prod.mean())) * (1.0 if coarse else g / t)
        if sigma_n > 0:
            prod = prod + sigma_n * rng.standard_normal(prod.shape)
    if not coarse and not cfg.has_tie_error:
        return np.clip(prod, 0.0, 1.0).astype(np.float32)
    # texel centres p (site frame), their world points q = R^T (p - d), and q's place on the product grid
    c = xe + (np.arange(m) + 0.5) * t
    r = ye + (np.arange(m) + 0.5) * t
    px, py = np.meshgrid(c - cfg.tie_east_m, r - cfg.tie_north_m)
    th = math.radians(cfg.tie_rotation_deg)
    qx = math.cos(th) * px + math.sin(th) * py
    qy = -math.sin(th) * px + math.cos(th) * py
    col = (qx - origin[0]) / pix - 0.5
    row = (qy - origin[1]) / pix - 0.5
    out = ndimage.map_coordinates(prod, [row, col], order=3, mode="nearest", prefilter=True)
    return np.clip(out, 0.0, 1.0).astype(np.float32)


def _same_geometry(a: Sequence[TerrainLevel], b: Sequence[TerrainLevel]) -> bool:
    return len(a) == len(b) and all(
        x.spacing_m == y.spacing_m
        and x.x0_m == y.x0_m
        and x.y0_m == y.y0_m
        and x.texture_factor == y.texture_factor
        and x.shaded.shape == y.shaded.shape
        for x, y in zip(a, b, strict=True)
    )


def map_sun_shaded(
    terrain: TerrainParams, levels: Sequence[TerrainLevel], cfg: MapConfig
) -> list[np.ndarray]:
    """Step 1: each level's radiance factor at the map's sun, of the surface the map saw (the levels' own
    ``shaded`` when it is the terrain's sun and the map misses no crater; else the pyramid of ``terrain``
    re-built with that sun and without the ``missing_crater_fraction`` of its craters up to
    ``missing_crater_max_diameter_m``, from the terrain cache).

    Raises:
        ScenarioError: ``levels`` are not the levels of ``terrain`` (another geometry).
    """
    az, el = cfg.sun(terrain)
    if (az, el) == (terrain.sun_azimuth_deg, terrain.sun_elevation_deg) and not cfg.missing_crater_fraction:
        return [np.asarray(lv.shaded) for lv in levels]
    seen = terrain.replace(
        landing_utc=None,
        sun_azimuth_deg=az,
        sun_elevation_deg=el,
        crater_omit_fraction=cfg.missing_crater_fraction,
        crater_omit_max_diameter_m=cfg.missing_crater_max_diameter_m,
    )
    lit = build_pyramid(seen).levels
    if not _same_geometry(lit, levels):
        raise ScenarioError(
            '[map] kind = "orbital": the terrain levels given are not those of the scenario\'s [terrain] '
            "(another geometry), so the map cannot be re-shaded for them; pass terrain_levels(scenario)"
        )
    return [np.asarray(lv.shaded) for lv in lit]


def orbital_map_levels(
    terrain: TerrainParams,
    levels: Sequence[TerrainLevel],
    cfg: MapConfig,
    rng: np.random.Generator | None,
    *,
    shaded: Sequence[np.ndarray] | None = None,
) -> list[TerrainLevel]:
    """The levels with their texture replaced by the orbital product (module docstring), coarsest first;
    heights, mask and geometry are the world's. ``shaded``: step 1's textures (default
    :func:`map_sun_shaded`). Noise is drawn level after level from ``rng`` (None: no noise)."""
    src = list(shaded) if shaded is not None else map_sun_shaded(terrain, levels, cfg)
    az, el = cfg.sun(terrain)
    out = []
    for lv, tex in zip(levels, src, strict=True):
        product = orbital_texture(lv, tex, cfg, rng)
        meta = {
            **lv.meta,
            "map": {**cfg.model_dump(mode="json"), "sun_azimuth_deg": az, "sun_elevation_deg": el},
        }
        out.append(dataclasses.replace(lv, shaded=product, meta=meta))
    return out


# ------------------------------------------------------------------------------------------------ cache
def _code_digest() -> str:
    return hashlib.sha256(Path(__file__).read_bytes()).hexdigest()[:16]


def map_key(cfg: MapConfig, seed: int, shaded: Sequence[np.ndarray], levels: Sequence[TerrainLevel]) -> str:
    """Cache key of an orbital map: the ``[map]`` table, the scenario seed (its noise), the source textures
    (their SHA-256), the levels' geometry and this module's code."""
    h = hashlib.sha256()
    for tex in shaded:
        h.update(np.ascontiguousarray(tex, dtype=np.float32).tobytes())
    geometry = [[lv.spacing_m, lv.x0_m, lv.y0_m, lv.texture_factor, list(lv.shaded.shape)] for lv in levels]
    blob = json.dumps(
        {
            "map": cfg.model_dump(mode="json"),
            "seed": int(seed),
            "textures": h.hexdigest(),
            "geometry": geometry,
            "code": _code_digest(),
            "format": MAP_FORMAT,
        },
        sort_keys=True,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:32]


def _sha(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


def _load(root: Path, key: str, n: int) -> list[np.ndarray] | None:
    try:
        manifest = json.loads((root / "manifest.json").read_text())
        if manifest.get("key") != key or len(manifest.get("sha256", [])) != n:
            return None
        out = []
        for k, digest in enumerate(manifest["sha256"]):
            arr = np.load(root / f"level{k}_shaded.npy", allow_pickle=False)
            if _sha(arr) != digest:
                log.warning("map cache %s: level %d fails its checksum; rebuilding", root, k)
                return None
            out.append(arr)
        return out
    except (OSError, ValueError, KeyError):
        return None


def _save(root: Path, key: str, textures: Sequence[np.ndarray], meta: dict) -> None:
    root.parent.mkdir(parents=True, exist_ok=True)
    tmp = root.parent / f".{root.name}.tmp-{os.getpid()}-{time.monotonic_ns()}"
    tmp.mkdir()
    for k, arr in enumerate(textures):
        np.save(tmp / f"level{k}_shaded.npy", arr, allow_pickle=False)
    manifest = {"key": key, "sha256": [_sha(a) for a in textures], **meta}
    (tmp / "manifest.json").write_text(json.dumps(manifest, indent=1))
    if root.exists():
        shutil.rmtree(root, ignore_errors=True)
    try:
        os.replace(tmp, root)
    except OSError:  # another process won the race; its entry is the same
        shutil.rmtree(tmp, ignore_errors=True)


def onboard_map_levels(
    scenario, levels: Sequence[TerrainLevel], *, cache_dir: str | Path | None = None, use_cache: bool = True
) -> list[TerrainLevel]:
    """The levels the bank planner sees for ``scenario`` (its ``[map]``): ``levels`` themselves for
    ``kind = "world"`` (the same objects: banks bit-identical to a planner without maps), else the orbital
    product (:func:`orbital_map_levels`, noise from ``scenario.rng("map")``), cached under
    ``<cache_dir>/map/<key>/`` (default ``$MOC_SIM_CACHE`` or ``~/.cache/moc-sim``)."""
    cfg: MapConfig = scenario.tables.map
    if cfg.kind == "world":
        return levels
    terrain: TerrainParams = scenario.tables.terrain
    shaded = map_sun_shaded(terrain, levels, cfg)
    key = map_key(cfg, scenario.seed, shaded, levels)
    root = (Path(cache_dir) if cache_dir is not None else default_cache_dir()) / "map" / key
    cached = _load(root, key, len(levels)) if use_cache else None
    if cached is not None:
        az, el = cfg.sun(terrain)
        meta = {**cfg.model_dump(mode="json"), "sun_azimuth_deg": az, "sun_elevation_deg": el}
        return [
            dataclasses.replace(lv, shaded=tex, meta={**lv.meta, "map": meta})
            for lv, tex in zip(levels, cached, strict=True)
        ]
    tick = time.perf_counter()
    out = orbital_map_levels(terrain, levels, cfg, scenario.rng("map"), shaded=shaded)
    log.info("onboard map %s: %d levels in %.1f s", key, len(out), time.perf_counter() - tick)
    if use_cache:
        try:
            _save(
                root,
                key,
                [lv.shaded for lv in out],
                {"map": cfg.model_dump(mode="json"), "seed": scenario.seed},
            )
        except OSError as exc:
            log.warning("map cache %s not written (%s)", root, exc)
    return out


__all__ = [
    "area_matrix",
    "map_key",
    "map_sun_shaded",
    "onboard_map_levels",
    "orbital_map_levels",
    "orbital_texture",
]
