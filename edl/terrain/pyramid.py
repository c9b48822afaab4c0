"""The multi-resolution terrain pyramid: nested levels built coarse to fine, cached by content hash.

Construction (the paper §3.1, made consistent). Every level is computed at texel resolution (grid spacing
/ ``texture_factor``) as

    h = B + M · (T + C),        albedo = A0 + M · (A + Ca),

with B the base DEM, M the valley-floor mask (artificial terrain only where M > 0, exactly nothing where
M = 0), T, A the fBm relief and albedo, C, Ca the craters and rocks. With an orthoimage
(``[terrain] albedo_path``, :class:`~edl.terrain.products.Orthoimage`) the albedo of every texel it covers
is a(v) + M · Ca instead: its brightness v mapped linearly to normal albedo (the fBm albedo A gives way to
the real one; the synthetic features keep their albedo offsets where they add relief); texels it does not
cover (outside its extent or on its nodata) keep A0 + M · (A + Ca). Level 0 samples B (bicubic; box means first
where its texels span more than 1.5 DEM pixels) and M (bilinear) from the base DEM and draws T, A in full. A finer level k upsamples its parent's B, M, T, A
over its footprint (separable Catmull-Rom, bilinear for M) and adds

* fBm detail whose spectrum continues the parent's: the same PSD of cell means, high-passed above the
  parent's texel Nyquist frequency (:mod:`edl.terrain.fbm`);
* (B only, when the DEM is finer than the parent's texels: a real DTM) B sampled from the DEM itself as
  texel cell means (:meth:`~edl.terrain.base.BaseDEM.sample_cells`), not refined from the parent;
* an exact mean correction for B, T, A: f += U(X) with X = P⁻¹ E P⁻ᵀ (E the mismatch between the parent
  texels and the r×r block means of the child, P the 1-D block mean of U), so D(child) = parent;
* the craters and rocks of the band that becomes resolvable here ([min_px · t_k, min_px · t_(k-1)),
  t the texel spacing) plus every inherited one, all rendered sharp at this level's resolution.

After all levels are built, a bottom-up pull-up sets each parent's h, albedo and M inside the child's
footprint to the child's block means, so the features born at the child (1-4 parent texels) count in
the parent as well and a finer level block-averaged onto its parent reproduces it exactly (up to the
float32 storage). Shading and cast shadows are then computed top-down. The grid heights ``height_m`` are
the cell means of the texel heights (texture_factor² texels per cell).

The cache key is a SHA-256 of the validated parameters, the code of this package and the content of any
DEM/mask/orthoimage product (every file GDAL reads for it: a detached label and its data file). Arrays are
stored as raw ``.npy`` with SHA-256 sums checked on load (a corrupt entry is rebuilt), so a cached load is bit-identical to a fresh build.
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import os
import shutil
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from scipy import sparse

from edl.config.terrain import TerrainParams
from edl.errors import TerrainError
from edl.terrain import backdrop as _backdrop
from edl.terrain.base import BaseDEM, load_base
from edl.terrain.craters import (
    CRATER_DTYPE,
    ROCK_DTYPE,
    CraterLaw,
    CraterMorphology,
    RockLaw,
    RockMorphology,
    TexelGrid,
    sample_diameters,
)
from edl.terrain.fbm import fbm_surface, psd_constant
from edl.terrain.level import TerrainLevel
from edl.terrain.products import Orthoimage, files_sha256
from edl.terrain.shading import ShadowContext, cast_shadows, shade

if TYPE_CHECKING:
    from edl.config.scenario import Scenario

log = logging.getLogger(__name__)

_CODE_FILES = (
    "level.py",
    "../config/terrain.py",
    "fbm.py",
    "craters.py",
    "base.py",
    "products.py",
    "shading.py",
    "backdrop.py",
    "pyramid.py",
)
_COMPONENTS = {"base": 0, "fbm": 1, "albedo": 2, "craters": 3, "rocks": 4, "backdrop": 5, "crater_omit": 6}
_MARGIN = 3  # parent texels of margin for the cubic upsampling


def code_version() -> str:
    """SHA-256 of the source files that determine the terrain (part of the cache key)."""
    h = hashlib.sha256()
    here = Path(__file__).parent
    for name in _CODE_FILES:
        h.update(name.encode())
        h.update((here / name).read_bytes())
    return h.hexdigest()[:16]


def _rng(seed: int, level: int, component: str) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(level, _COMPONENTS[component])))


def default_cache_dir() -> Path:
    """``$MOC_SIM_CACHE`` or ``~/.cache/moc-sim``."""
    env = os.environ.get("MOC_SIM_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "moc-sim"


def block_mean(a: np.ndarray, r: int) -> np.ndarray:
    """Mean over r×r blocks of a square array whose side is a multiple of r."""
    n = a.shape[0] // r
    return a.reshape(n, r, n, r).mean(axis=(1, 3))


@dataclass(frozen=True)
class LevelGeometry:
    index: int
    spacing_m: float
    n: int
    texture_factor: int

    @property
    def texel_m(self) -> float:
        return self.spacing_m / self.texture_factor

    @property
    def m(self) -> int:
        return self.n * self.texture_factor

    @property
    def x0_m(self) -> float:
        return -(self.n - 1) / 2 * self.spacing_m

    @property
    def grid(self) -> TexelGrid:
        edge = -self.n * self.spacing_m / 2
        return TexelGrid(self.m, self.texel_m, edge, edge)


def level_geometries(params: TerrainParams) -> list[LevelGeometry]:
    return [
        LevelGeometry(k, s, params.grid_size, params.texture_factor) for k, s in enumerate(params.spacings_m)
    ]


@functools.lru_cache(maxsize=32)
def _interp_matrix(mc: int, r: int, margin: int, kind: str) -> sparse.csr_matrix:
    """1-D upsampling by r as a sparse (mc r) x (mc + 2 margin) matrix, pixel-area aligned.

    Child texel l sits at parent coordinate u = (l + ½)/r - ½ (parent texel centres at integers, the
    footprint starting at parent texel 0). ``kind`` "cubic" is Catmull-Rom cubic convolution (Keys 1981,
    a = -½; interpolating, C¹, 4 taps), "linear" is bilinear. Taps beyond the available parent texels
    are clamped to the edge.
    """
    m = mc * r
    rows = np.arange(m)
    u = (rows + 0.5) / r - 0.5 + margin
    i0 = np.floor(u).astype(np.int64)
    t = u - i0
    if kind == "cubic":
        weights = [
            (-(t**3) + 2 * t**2 - t) / 2,
            (3 * t**3 - 5 * t**2 + 2) / 2,
            (-3 * t**3 + 4 * t**2 + t) / 2,
            (t**3 - t**2) / 2,
        ]
        offsets = [-1, 0, 1, 2]
    else:
        weights, offsets = [1 - t, t], [0, 1]
    n_in = mc + 2 * margin
    data = np.concatenate(weights)
    cols = np.concatenate([np.clip(i0 + o, 0, n_in - 1) for o in offsets])
    mat = sparse.coo_matrix((data, (np.tile(rows, len(offsets)), cols)), shape=(m, n_in))
    return mat.tocsr()


@functools.lru_cache(maxsize=8)
def _correction_inverse(mc: int, r: int) -> np.ndarray:
    """Inverse of P = D₁ U₁ (block mean after cubic upsampling on the footprint), mc x mc, dense."""
    u = _interp_matrix(mc, r, 0, "cubic").toarray()
    p = u.reshape(mc, r, mc).mean(axis=1)
    return np.linalg.inv(p)


def _apply_sep(mat: sparse.csr_matrix, a: np.ndarray) -> np.ndarray:
    """mat @ a @ mat.T for a sparse 1-D operator applied along both axes."""
    tmp = mat @ a  # (m, n_in)
    return np.ascontiguousarray((mat @ tmp.T).T)


def _up(coarse: np.ndarray, k0: int, mc: int, r: int, order: int = 3) -> np.ndarray:
    """Upsample parent texels [k0, k0 + mc)² by r, reading ``_MARGIN`` parent texels around them."""
    g = _MARGIN
    lo, hi = k0 - g, k0 + mc + g
    if lo < 0 or hi > coarse.shape[0]:
        sub = np.pad(coarse, g, mode="edge")[lo + g : hi + g, lo + g : hi + g]
    else:
        sub = coarse[lo:hi, lo:hi]
    mat = _interp_matrix(mc, r, g, "cubic" if order == 3 else "linear")
    return _apply_sep(mat, np.asarray(sub, dtype=np.float64))


def _refine(
    coarse: np.ndarray, k0: int, mc: int, r: int, detail: np.ndarray | float = 0.0
) -> tuple[np.ndarray, float]:
    """Child field = U(parent) + detail + a smooth correction with D(child) == parent exactly.

    The correction is U_fp(X) with X = P⁻¹ E P⁻ᵀ, E the block-mean mismatch on the footprint and
    P = D₁ U_fp (separable, cond ≈ 1.6 for Catmull-Rom and r = 4), so D(U_fp(X)) = P X Pᵀ = E. Returns the
    field and the max residual |parent - D(child)| (float64 round-off).
    """
    target = coarse[k0 : k0 + mc, k0 : k0 + mc].astype(np.float64)
    fine = _up(coarse, k0, mc, r) + detail
    e = target - block_mean(fine, r)
    pinv = _correction_inverse(mc, r)
    x = pinv @ e @ pinv.T
    fine += _apply_sep(_interp_matrix(mc, r, 0, "cubic"), x)
    err = float(np.max(np.abs(target - block_mean(fine, r))))
    return fine, err


@dataclass(eq=False)
class _State:
    geom: LevelGeometry
    B: np.ndarray
    M: np.ndarray
    T: np.ndarray
    A: np.ndarray
    craters: np.ndarray
    rocks: np.ndarray


@dataclass(frozen=True, eq=False)
class TerrainPyramid:
    """Nested terrain levels (coarsest first), the planetary backdrop and the feature catalogues.

    Attributes:
        levels: the :class:`TerrainLevel` s, coarsest (index 0) first.
        params: the validated parameters it was built from.
        content_hash: cache key (parameters + code + input files).
        backdrop: the coarse Mars texture on a sphere of Mars radius (:class:`~edl.terrain.backdrop.Backdrop`).
        craters: every crater drawn (CRATER_DTYPE: x_m, y_m, diameter_m, degradation, level born).
        rocks: every rock drawn (ROCK_DTYPE). Features are stamped into T and multiplied by the mask.
        from_cache: True when loaded from disk (not part of the content).
    """

    levels: list[TerrainLevel]
    params: TerrainParams
    content_hash: str
    backdrop: _backdrop.Backdrop
    craters: np.ndarray
    rocks: np.ndarray
    from_cache: bool = False
    stats: dict = field(default_factory=dict)

    def level_covering(self, x: float, y: float) -> TerrainLevel:
        """The finest level whose grid contains (x, y); the coarsest when none does."""
        for level in reversed(self.levels):
            if level.contains(x, y):
                return level
        return self.levels[0]

    def height_at(self, x, y) -> np.ndarray:
        """Elevation at site-frame points (metres), each from the finest level covering it (bilinear).

        Points outside every level get the coarsest level's edge-clamped value (the backdrop carries the
        terrain beyond it).
        """
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        xb, yb = np.broadcast_arrays(x, y)
        out = self.levels[0].height_at(xb, yb)
        for level in self.levels[1:]:
            x_min, x_max, y_min, y_max = level.bounds_m
            inside = (xb >= x_min) & (xb <= x_max) & (yb >= y_min) & (yb <= y_max)
            if np.any(inside):
                out = np.where(inside, level.height_at(xb, yb), out)
        return out

    def level_for_footprint(self, p_m: float) -> TerrainLevel:
        """The coarsest level whose texel spacing is <= ``p_m`` (the finest level if none is)."""
        if not p_m > 0:
            raise TerrainError(
                f"level_for_footprint: p_m={p_m!r} must be a positive pixel footprint in metres"
            )
        for level in self.levels:
            if level.spacing_m / level.texture_factor <= p_m:
                return level
        return self.levels[-1]


# ------------------------------------------------------------------------------------------------ build
def content_hash(params: TerrainParams) -> str:
    files = {}
    for key in ("dem_path", "mask_path", "albedo_path"):
        path = getattr(params, key)
        if path is not None:
            files[key] = files_sha256(path) if Path(path).is_file() else "missing"
    blob = json.dumps(
        {"params": params.model_dump(mode="json"), "code": code_version(), "files": files}, sort_keys=True
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:32]


def _new_craters(params: TerrainParams, geom: LevelGeometry, d_lo: float, d_hi: float) -> np.ndarray:
    law = CraterLaw(params.crater_age_gyr, params.crater_density_scale, params.crater_equilibrium_fraction)
    rng = _rng(params.seed, geom.index, "craters")
    if params.crater_density_scale <= 0 or params.crater_age_gyr <= 0:
        return np.zeros(0, CRATER_DTYPE)
    margin = params.crater_ejecta_extent * d_hi / 2
    side = geom.grid.size_m + 2 * margin
    d = sample_diameters(rng, law.cumulative_per_m2, side * side, d_lo, d_hi)
    out = np.zeros(len(d), CRATER_DTYPE)
    out["diameter_m"] = d
    out["x_m"] = geom.grid.x_edge_m - margin + rng.random(len(d)) * side
    out["y_m"] = geom.grid.y_edge_m - margin + rng.random(len(d)) * side
    out["degradation"] = rng.random(len(d)) * params.crater_degradation_max
    out["level"] = geom.index
    if params.crater_omit_fraction > 0:  # a surface imaged before these craters formed (its own stream)
        u = _rng(params.seed, geom.index, "crater_omit").random(len(d))
        out = out[~((u < params.crater_omit_fraction) & (d <= params.crater_omit_max_diameter_m))]
    return out


def _new_rocks(params: TerrainParams, geom: LevelGeometry, d_lo: float, d_hi: float) -> np.ndarray:
    if params.rock_abundance_k <= 0 or not d_hi > d_lo:
        return np.zeros(0, ROCK_DTYPE)
    rng = _rng(params.seed, geom.index, "rocks")
    law = RockLaw(params.rock_abundance_k)
    margin = d_hi
    side = geom.grid.size_m + 2 * margin
    d = sample_diameters(rng, law.cumulative_per_m2, side * side, d_lo, d_hi)
    out = np.zeros(len(d), ROCK_DTYPE)
    out["diameter_m"] = d
    out["x_m"] = geom.grid.x_edge_m - margin + rng.random(len(d)) * side
    out["y_m"] = geom.grid.y_edge_m - margin + rng.random(len(d)) * side
    out["level"] = geom.index
    return out


def _build_level(
    params: TerrainParams,
    geom: LevelGeometry,
    base: BaseDEM,
    prev: _State | None,
    stats: dict,
    ortho: Orthoimage | None = None,
):
    """Texel fields of one level: (state for the child, h, albedo, M, meta, new craters, new rocks)."""
    grid = geom.grid
    m, t, r = geom.m, geom.texel_m, params.refinement
    k = geom.index
    tick = time.perf_counter()
    # --- features: the band resolvable here, plus everything inherited from the parent -----------------
    crater_top = min(
        params.crater_min_px * prev.geom.texel_m if prev else np.inf, params.crater_max_diameter_m
    )
    crater_lo = params.crater_min_px * t
    new_craters = (
        _new_craters(params, geom, crater_lo, crater_top)
        if crater_lo < crater_top
        else np.zeros(0, CRATER_DTYPE)
    )
    rock_hi = min(params.rock_min_px * prev.geom.texel_m if prev else np.inf, params.rock_max_diameter_m)
    new_rocks = _new_rocks(params, geom, params.rock_min_px * t, rock_hi)
    if prev is not None:
        reach = params.crater_ejecta_extent * prev.craters["diameter_m"] / 2
        inh = prev.craters[grid.overlaps(prev.craters["x_m"], prev.craters["y_m"], reach)]
        craters = np.concatenate([inh, new_craters])
        inh_r = prev.rocks[grid.overlaps(prev.rocks["x_m"], prev.rocks["y_m"], prev.rocks["diameter_m"] / 2)]
        rocks = np.concatenate([inh_r, new_rocks])
    else:
        craters, rocks = new_craters, new_rocks
    morph = CraterMorphology(
        params.crater_transition_m,
        params.crater_ejecta_extent,
        params.crater_ejecta_albedo,
        params.crater_fill_albedo,
    )
    ch, ca = morph.render(grid, craters)
    if len(rocks):
        rh, ra = RockMorphology(params.rock_height_ratio, params.rock_albedo).render(grid, rocks)
        ch += rh
        ca += ra
    stats[f"level{k}_features_s"] = time.perf_counter() - tick
    tick = time.perf_counter()
    # --- fBm detail (cell means, spectrum continuing the parent's) --------------------------------------
    c_h = psd_constant(params.fbm_hurst, params.fbm_rms_dh_m, params.fbm_baseline_m, params.fbm_outer_scale_m)
    c_a = psd_constant(
        params.albedo_hurst, params.albedo_rms_da, params.fbm_baseline_m, params.fbm_outer_scale_m
    )
    hp = None if prev is None else 0.5 / prev.geom.texel_m
    fbm_h = fbm_surface(
        m, t, c_h, params.fbm_hurst, params.fbm_outer_scale_m, _rng(params.seed, k, "fbm"), hp, cell_mean=True
    )
    fbm_a = fbm_surface(
        m,
        t,
        c_a,
        params.albedo_hurst,
        params.fbm_outer_scale_m,
        _rng(params.seed, k, "albedo"),
        hp,
        cell_mean=True,
    )
    stats[f"level{k}_fbm_s"] = time.perf_counter() - tick
    tick = time.perf_counter()
    # --- consistent fields: base B, mask M, fBm relief T and albedo A ----------------------------------
    # a DEM finer than the parent's texels holds detail the parent lacks: sample it here, do not refine
    dem_detail = prev is not None and base.spacing_m < prev.geom.texel_m
    if prev is None or dem_detail:
        xs = grid.centres()
        X, Y = np.meshgrid(xs, xs)
        B = base.sample_cells(X, Y, t)
        if prev is None:
            M = np.clip(base.sample(X, Y, order=1, which="mask"), 0.0, 1.0)
        del X, Y
    if prev is None:
        T, A = fbm_h, fbm_a
        errs = (0.0, 0.0)
    else:
        mc = m // r
        k0 = m * (r - 1) // (2 * r)
        B, e_b = (B, 0.0) if dem_detail else _refine(prev.B, k0, mc, r)
        M = np.clip(_up(prev.M, k0, mc, r, order=1), 0.0, 1.0)
        T, e_t = _refine(prev.T, k0, mc, r, fbm_h)
        A, _ = _refine(prev.A, k0, mc, r, fbm_a)
        errs = (e_b, e_t)
    del fbm_h, fbm_a
    stats[f"level{k}_refine_s"] = time.perf_counter() - tick
    stats[f"level{k}_refine_residual_m"] = max(errs)
    h = B + M * (T + ch)
    albedo = np.clip(params.albedo_mean + M * (A + ca), 0.01, 0.95)
    extra = {"base_from_dem": bool(dem_detail)}
    if ortho is not None:
        tick = time.perf_counter()
        v = ortho.sample(
            base.meta["crs_wkt"], params.site_x_m, params.site_y_m, grid.x_edge_m, grid.y_edge_m, t, m
        )
        real = ortho.albedo(v, k)
        covered = np.isfinite(real)
        albedo = np.where(covered, np.clip(np.where(covered, real, 0.0) + M * ca, 0.01, 0.95), albedo)
        extra.update(albedo_coverage=float(covered.mean()), albedo_dn_ref=ortho.dn_ref)
        stats[f"level{k}_orthoimage_s"] = time.perf_counter() - tick
    albedo = albedo.astype(np.float32)
    meta = {
        "frame": "site ENU (x east, y north, z up), origin at the landing site, metres",
        "height_is": "cell mean of the texel heights",
        "texel_m": t,
        "n_craters_rendered": len(craters),
        "n_craters_new": len(new_craters),
        "n_rocks_rendered": len(rocks),
        "crater_band_m": [crater_lo, float(crater_top)],
        **extra,
    }
    f32 = np.float32
    state = _State(geom, B, M.astype(f32), T, A.astype(f32), craters, rocks)
    return state, h, albedo, M.astype(f32), meta, new_craters, new_rocks


def _open_orthoimage(params: TerrainParams, base: BaseDEM) -> Orthoimage | None:
    """The ``albedo_path`` orthoimage, placed in the DEM's projected CRS (None without one)."""
    if params.albedo_path is None:
        return None
    if base.meta.get("crs_geographic"):
        raise TerrainError(
            f"albedo_path={params.albedo_path!r} is placed in the DEM's projected CRS, but dem_path="
            f"{params.dem_path!r} is geographic (lon/lat degrees: {base.meta.get('crs')}); fix: reproject the "
            "DEM to a projected CRS centred near the site (`gdalwarp -t_srs '+proj=eqc +lat_ts=<lat> "
            "+lon_0=<lon> +R=3396190'`) and give site_x_m / site_y_m"
        )
    return Orthoimage(
        params.albedo_path,
        params.albedo_nodata,
        params.albedo_dn_ref,
        params.albedo_contrast,
        params.albedo_mean,
    )


def _build(params: TerrainParams, chash: str) -> TerrainPyramid:
    t_start = time.perf_counter()
    geoms = level_geometries(params)
    stats: dict = {}
    base = load_base(params, geoms[0].grid.size_m / 2, _rng(params.seed, 0, "base"))
    stats["base_s"] = time.perf_counter() - t_start
    dem_meta = None  # what the DEM product gave, for the user: level 0's meta["dem"]
    if params.dem_path is not None:
        dem_meta = {k: v for k, v in base.meta.items() if k != "crs_wkt"}
        log.info("terrain DEM %s", dem_meta)
    ortho = _open_orthoimage(params, base)
    fields, all_craters, all_rocks = [], [], []
    prev = None
    try:
        for geom in geoms:
            prev, h, albedo, mask, meta, nc, nr = _build_level(params, geom, base, prev, stats, ortho)
            fields.append([h, albedo, mask, meta])
            all_craters.append(nc)
            all_rocks.append(nr)
    finally:
        if ortho is not None:
            ortho.close()
    del prev
    # pull-up: inside a child's footprint the parent becomes the child's block mean, so the features born
    # at the child (1-4 parent texels) count in the parent too and D(child) == parent holds exactly
    r = params.refinement
    for k in range(len(geoms) - 2, -1, -1):
        mc = geoms[k].m // r
        k0 = geoms[k].m * (r - 1) // (2 * r)
        fp = (slice(k0, k0 + mc), slice(k0, k0 + mc))
        for i in range(3):
            fields[k][i][fp] = block_mean(fields[k + 1][i], r)
    # shading, top-down (each level's shadow scan is seeded by its parent's horizon)
    tick = time.perf_counter()
    levels = []
    parent = None
    for geom, (h, albedo, mask, meta) in zip(geoms, fields, strict=True):
        lit, horizon = cast_shadows(geom.grid, h, params.sun_azimuth_deg, params.sun_elevation_deg, parent)
        shaded = shade(
            h,
            geom.texel_m,
            albedo,
            lit,
            params.sun_azimuth_deg,
            params.sun_elevation_deg,
            params.lunar_lambert_L,
            params.ambient,
        )
        tf = geom.texture_factor
        levels.append(
            TerrainLevel(
                index=geom.index,
                spacing_m=geom.spacing_m,
                x0_m=geom.x0_m,
                y0_m=geom.x0_m,
                height_m=block_mean(h, tf).astype(np.float32),
                albedo=albedo,
                shaded=shaded,
                mask=block_mean(mask, tf).astype(np.float32),
                texture_factor=tf,
                meta={**meta, "lit_fraction": float(lit.mean())}
                | ({"dem": dem_meta} if geom.index == 0 and dem_meta is not None else {}),
            )
        )
        parent = ShadowContext(geom.grid, horizon)
    stats["shading_s"] = time.perf_counter() - tick
    del fields
    tick = time.perf_counter()
    bd = _backdrop.build_backdrop(params, base, levels[0], _rng(params.seed, 0, "backdrop"))
    stats["backdrop_s"] = time.perf_counter() - tick
    stats["build_s"] = time.perf_counter() - t_start
    return TerrainPyramid(
        levels=levels,
        params=params,
        content_hash=chash,
        backdrop=bd,
        craters=np.concatenate(all_craters),
        rocks=np.concatenate(all_rocks),
        stats=stats,
    )


# ------------------------------------------------------------------------------------------------ cache
_LEVEL_ARRAYS = ("height_m", "albedo", "shaded", "mask")


def _sha(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


def _save(pyr: TerrainPyramid, root: Path) -> None:
    root.parent.mkdir(parents=True, exist_ok=True)
    tmp = root.parent / f".{root.name}.tmp-{os.getpid()}-{time.monotonic_ns()}"
    tmp.mkdir()
    arrays: dict[str, np.ndarray] = {"craters": pyr.craters, "rocks": pyr.rocks}
    levels = []
    for lv in pyr.levels:
        for name in _LEVEL_ARRAYS:
            arrays[f"level{lv.index}_{name}"] = getattr(lv, name)
        levels.append(
            {
                "index": lv.index,
                "spacing_m": lv.spacing_m,
                "x0_m": lv.x0_m,
                "y0_m": lv.y0_m,
                "texture_factor": lv.texture_factor,
                "meta": lv.meta,
            }
        )
    bd_meta, bd_arrays = pyr.backdrop.to_dict()
    for name, arr in bd_arrays.items():
        arrays[f"backdrop_{name}"] = arr
    sums = {}
    for name, arr in arrays.items():
        np.save(tmp / f"{name}.npy", arr, allow_pickle=False)
        sums[name] = _sha(arr)
    manifest = {
        "content_hash": pyr.content_hash,
        "code_version": code_version(),
        "params": pyr.params.model_dump(mode="json"),
        "levels": levels,
        "backdrop": bd_meta,
        "sha256": sums,
        "stats": pyr.stats,
    }
    (tmp / "manifest.json").write_text(json.dumps(manifest, indent=1))
    if root.exists():
        shutil.rmtree(root, ignore_errors=True)
    try:
        os.replace(tmp, root)
    except OSError:  # another process won the race; its entry is identical
        shutil.rmtree(tmp, ignore_errors=True)


def _load(root: Path, chash: str) -> TerrainPyramid | None:
    manifest_path = root / "manifest.json"
    if not manifest_path.is_file():
        return None
    try:
        manifest = json.loads(manifest_path.read_text())
        if manifest.get("content_hash") != chash:
            return None
        arrays = {}
        for name, digest in manifest["sha256"].items():
            arr = np.load(root / f"{name}.npy", allow_pickle=False)
            if _sha(arr) != digest:
                log.warning("terrain cache %s: %s fails its checksum; rebuilding", root, name)
                return None
            arrays[name] = arr
    except (OSError, ValueError, KeyError) as exc:
        log.warning("terrain cache %s unreadable (%s); rebuilding", root, exc)
        return None
    levels = [
        TerrainLevel(
            index=d["index"],
            spacing_m=d["spacing_m"],
            x0_m=d["x0_m"],
            y0_m=d["y0_m"],
            height_m=arrays[f"level{d['index']}_height_m"],
            albedo=arrays[f"level{d['index']}_albedo"],
            shaded=arrays[f"level{d['index']}_shaded"],
            mask=arrays[f"level{d['index']}_mask"],
            texture_factor=d["texture_factor"],
            meta=d["meta"],
        )
        for d in manifest["levels"]
    ]
    bd = _backdrop.Backdrop.from_dict(
        manifest["backdrop"],
        {k[len("backdrop_") :]: v for k, v in arrays.items() if k.startswith("backdrop_")},
    )
    return TerrainPyramid(
        levels=levels,
        params=TerrainParams.model_validate(manifest["params"]),
        content_hash=chash,
        backdrop=bd,
        craters=arrays["craters"],
        rocks=arrays["rocks"],
        from_cache=True,
        stats=manifest.get("stats", {}),
    )


def build_pyramid(
    params: TerrainParams | dict, cache_dir: str | Path | None = None, use_cache: bool = True
) -> TerrainPyramid:
    """Build (or load from the cache) the terrain pyramid for ``params``.

    Args:
        params: validated :class:`TerrainParams` (or a ``[terrain]`` dict, validated here).
        cache_dir: cache root; default ``$MOC_SIM_CACHE`` or ``~/.cache/moc-sim``. Entries live in
            ``<cache_dir>/terrain/<content_hash>/``.
        use_cache: False builds fresh and writes nothing.

    Raises:
        TerrainError: bad parameters or input rasters (names the field and the fix).
    """
    if not isinstance(params, TerrainParams):
        params = TerrainParams.from_dict(params)
    chash = content_hash(params)
    if not use_cache:
        return _build(params, chash)
    root = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    root = root / "terrain" / chash
    cached = _load(root, chash)
    if cached is not None:
        return cached
    pyr = _build(params, chash)
    try:
        _save(pyr, root)
    except OSError as exc:
        log.warning("terrain cache %s not written (%s)", root, exc)
    return pyr


def terrain_levels(scenario: Scenario, *, params_override: Mapping | None = None):
    """The scenario's terrain pyramid levels (built or loaded from the cache), coarsest first."""
    base = scenario.source and Path(scenario.source).parent
    params = TerrainParams.from_dict({**scenario.terrain, **dict(params_override or {})}, base_dir=base)
    return list(build_pyramid(params).levels)
