"""Baked illumination of a level: photometry x cast shadows, for a nadir-looking camera.

Photometry: Lunar-Lambert (McEwen 1991, Icarus 92), radiance factor

    I/F = A [ L 2 μ0 / (μ0 + μ) + (1 - L) μ0 ] · lit + A · ambient · (1 + n_z) / 2,

with μ0 = cos(incidence) = n · s (s the unit vector to the sun), μ = cos(emission) = n_z for a nadir
view, A the normal albedo, ``lit`` the cast-shadow factor and a diffuse-skylight term weighted by the
sky-view factor of the facet. Flat ground under a zenith sun gives I/F = A (1 + ambient).

Cast shadows (horizon scan): a point is in shadow if any terrain up-sun rises above the ray to the sun,
i.e. if S(x) = max_{t>0} [h(x + t u) - t tan E] > h(x) (u the horizontal unit vector to the sun, E the
elevation). Rays along u are traced by shearing the grid along its dominant axis (linear
interpolation between two rows per column), S is a running maximum of h - a tan E along each ray
(a = along-sun coordinate), O(N), exact up to the linear resampling. Terrain outside a fine level
comes from its parent: the parent's own S at the point where each ray enters the level seeds the scan,
so valley walls far away still cast their shadows onto the finest level.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from edl.terrain.craters import TexelGrid

_LOW = -1.0e9  # "no terrain": lower than any height, finite so bilinear resampling stays finite


def sun_vector(azimuth_deg: float, elevation_deg: float) -> np.ndarray:
    """Unit vector to the sun in the site frame (east, north, up); azimuth clockwise from north."""
    az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
    return np.array([math.sin(az) * math.cos(el), math.cos(az) * math.cos(el), math.sin(el)])


@dataclass(frozen=True)
class ShadowContext:
    """A parent level for the shadow scan: its texel grid and horizon surface S (metres)."""

    grid: TexelGrid
    horizon: np.ndarray

    def sample(self, arr: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        g = self.grid
        col = (x - g.x_edge_m) / g.texel_m - 0.5
        row = (y - g.y_edge_m) / g.texel_m - 0.5
        inside = (col >= 0) & (col <= g.m - 1) & (row >= 0) & (row <= g.m - 1)
        out = ndimage.map_coordinates(arr, [row, col], order=1, mode="nearest")
        return np.where(inside, out, _LOW)


def _shear_scan(h: np.ndarray, t: float, ux: float, uy: float, tan_e: float, seed_fn):
    """Horizon scan for an x-dominant sun direction (|ux| >= |uy|) on an (m, m) grid (rows = y).

    Rays along u are the lines row = q + j σ (σ = uy/ux) for integer q; they are sampled by linear
    interpolation between two rows per column (a shear: one shifted slice per column), scanned with a
    running maximum from the sun side, and sheared back. ``seed_fn(col_idx, row_idx)`` gives the
    parent's horizon S at the entry texel of each ray (fractional texel indices), or None.
    """
    m = h.shape[0]
    sigma = uy / ux
    j = np.arange(m)
    shift = j * sigma
    b = np.floor(shift).astype(np.int64)
    f = (shift - b).astype(np.float32)
    q_min = -int(np.max(b)) - 1
    q_max = m - int(np.min(b))
    nq = q_max - q_min
    pad = nq + 2
    # column-major working layout: ht[j, i] = h[i, j]; sheared arrays are [j, q]
    ht = np.full((m, m + 2 * pad), _LOW, dtype=np.float32)
    ht[:, pad : pad + m] = h.T
    hs = np.empty((m, nq), dtype=np.float32)
    for jj in range(m):
        lo = q_min + b[jj] + pad
        col = ht[jj]
        hs[jj] = (1 - f[jj]) * col[lo : lo + nq] + f[jj] * col[lo + 1 : lo + 1 + nq]
    q = np.arange(q_min, q_max, dtype=np.float32)[None, :]
    rho = q + shift.astype(np.float32)[:, None]  # [j, q] fractional row index
    valid = (rho >= 0) & (rho <= m - 1)
    s_along = (j * t / ux).astype(np.float32)[:, None]  # increases toward the sun
    g = np.where(valid, hs - s_along * tan_e, _LOW).astype(np.float32)
    sun_high_j = ux > 0
    gg = g[::-1] if sun_high_j else g
    run = np.maximum.accumulate(gg, axis=0)
    excl = np.full_like(run, _LOW)
    excl[1:] = run[:-1]
    if seed_fn is not None:
        vv = valid[::-1] if sun_high_j else valid
        has = vv.any(axis=0)
        first = np.argmax(vv, axis=0)  # entry step (scan order) of every ray
        je = (m - 1 - first) if sun_high_j else first
        rays = np.nonzero(has)[0]
        seed = seed_fn(je[rays].astype(np.float64), rho[je[rays], rays].astype(np.float64))
        seed_g = np.full(nq, _LOW, dtype=np.float32)
        ok = seed > _LOW / 2
        seed_g[rays[ok]] = seed[ok] - s_along[je[rays[ok]], 0] * tan_e
        excl = np.maximum(excl, np.where(vv, seed_g[None, :], _LOW))
    if sun_high_j:
        excl = excl[::-1]
    horizon_s = np.where(excl > _LOW / 2, excl + s_along * tan_e, _LOW).astype(np.float32)
    lit_s = ((hs >= horizon_s - 1e-3 * t) | ~valid).astype(np.float32)
    # shear back: texel row i at column j lies between rays i - b_j - 1 (weight f) and i - b_j (1 - f)
    lit = np.empty((m, m), dtype=np.float32)
    horizon = np.empty((m, m), dtype=np.float32)
    for jj in range(m):
        st = -b[jj] - q_min
        la, lb = lit_s[jj, st : st + m], lit_s[jj, st - 1 : st - 1 + m]
        lit[:, jj] = (1 - f[jj]) * la + f[jj] * lb
        ha, hb = horizon_s[jj, st : st + m], horizon_s[jj, st - 1 : st - 1 + m]
        both = (ha > _LOW / 2) & (hb > _LOW / 2)
        # where one side is unoccluded keep the other (conservative)
        horizon[:, jj] = np.where(both, (1 - f[jj]) * ha + f[jj] * hb, np.maximum(ha, hb))
    return lit, horizon


def cast_shadows(
    grid: TexelGrid,
    height: np.ndarray,
    azimuth_deg: float,
    elevation_deg: float,
    parent: ShadowContext | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(lit fraction in [0, 1], horizon surface S in metres), both (m, m) float32 on ``grid``.

    ``lit`` is 1 where the sun is visible, 0 in cast shadow (linear-soft along shadow edges). S is the
    lowest height at which a point would be lit (``_LOW`` where nothing up-sun occludes). Rays are
    traced with a shear along the dominant axis of the sun direction (see :func:`_shear_scan`).
    """
    t = grid.texel_m
    az = math.radians(azimuth_deg)
    tan_e = math.tan(math.radians(elevation_deg))
    ux, uy = math.sin(az), math.cos(az)  # toward the sun (east, north)
    h = np.asarray(height, dtype=np.float32)
    x_dominant = abs(ux) >= abs(uy)

    seed_fn = None
    if parent is not None:

        def seed_fn(a_idx, b_idx):
            # (a, b) = (column, row) in the scan frame; back to texel indices of this grid
            col, row = (a_idx, b_idx) if x_dominant else (b_idx, a_idx)
            x = grid.x_edge_m + (col + 0.5) * t
            y = grid.y_edge_m + (row + 0.5) * t
            return parent.sample(parent.horizon, x, y)

    if x_dominant:
        lit, horizon = _shear_scan(h, t, ux, uy, tan_e, seed_fn)
    else:
        lit, horizon = _shear_scan(h.T, t, uy, ux, tan_e, seed_fn)
        lit, horizon = lit.T, horizon.T
    return np.clip(lit, 0.0, 1.0).astype(np.float32), np.ascontiguousarray(horizon, dtype=np.float32)


def shade(
    height: np.ndarray,
    texel_m: float,
    albedo: np.ndarray,
    lit: np.ndarray,
    azimuth_deg: float,
    elevation_deg: float,
    limb_l: float = 0.5,
    ambient: float = 0.1,
) -> np.ndarray:
    """Radiance factor I/F (float32, clipped to [0, 1]) of a texel height field (see module docstring)."""
    gy, gx = np.gradient(height, texel_m)
    norm = np.sqrt(gx * gx + gy * gy + 1.0)
    nx, ny, nz = -gx / norm, -gy / norm, 1.0 / norm
    s = sun_vector(azimuth_deg, elevation_deg)
    mu0 = np.maximum(nx * s[0] + ny * s[1] + nz * s[2], 0.0)
    mu = nz
    photometric = limb_l * 2.0 * mu0 / (mu0 + mu) + (1.0 - limb_l) * mu0
    out = albedo * (photometric * lit + ambient * 0.5 * (1.0 + nz))
    return np.clip(out, 0.0, 1.0).astype(np.float32)
