"""Craters and rocks: size-frequency laws, morphology and vectorised stamping into a texel grid.

Crater size-frequency (cumulative number per unit area with diameter >= D):

* Production function: Neukum's polynomial recomputed for Mars by Ivanov (2001, Space Sci. Rev. 96,
  87-104), log10 N(D) = Σ_{i=0..11} a_i (log10 D)^i, D in km, N per km² for a 1 Gyr surface, valid
  0.015 km <= D <= 362 km. Coefficients in :data:`IVANOV_2001_MARS`. Below 15 m it is extended as a power
  law with its local slope at 15 m (≈ -3.1); above 362 km it is not used (no such crater fits a level).
* Chronology (Hartmann & Neukum 2001): N(1 km) = a (exp(b T) - 1) + c T per km², a = 2.68e-14,
  b = 6.93, c = 4.13e-4, T in Gyr; the PF shape is scaled to N(1 km): N(D, T) = N1(T) 10^(P(D) - a0).
* Equilibrium: small craters on old surfaces saturate. The density is capped at a fraction
  ``f_eq`` of geometric saturation, N_sat = 1.54 D^-2 (per km², D in km; Gault 1970, Melosh 1989
  §10.2), so N(D) = min(N_PF(D, T), f_eq · 1.54 D^-2). Empirical equilibrium on Mars and the Moon is at
  ~1-10 % of geometric saturation; 5 % is the default.

Morphology (D = 2R, r = distance / R):

* rim-to-floor depth d: simple d = 0.14 D^0.90, complex d = 0.25 D^0.49 (D, d in km; Garvin et al.
  2003, MOLA) with the transition at ~8 km.
* interior (r < 1): z = h - d' (1 - r^p); exterior (1 <= r < r_e): z = h (r^-3 - r_e^-3)/(1 - r_e^-3)
  (ejecta thickness ∝ r^-3, McGetchin et al. 1973), zero beyond the ejecta extent r_e.
* the rim height h follows from volume conservation (cavity volume = rim + ejecta volume), which
  gives h ≈ 0.24 d for r_e = 3 (fresh, p = 2) — within the 0.2-0.3 d of fresh Martian simple craters.
* degradation state δ in [0, 1): depth d' = d (1 - 0.75 δ), floor flattening p = 2 + 4 δ (infill),
  rim from the same volume balance; albedo: dark fresh ejecta (∝ 1 - δ), bright dust fill (∝ δ).

Rocks (Golombek & Rapp 1997, JGR 102, 4117): cumulative fractional area covered by rocks of diameter
>= D is F(D) = k exp(-q(k) D), q(k) = 1.79 + 0.152 / k (D in m). The number density follows from
dN = -dF / (π D² / 4). A rock is a half-buried spheroid of height ``height_ratio`` · D.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Ivanov (2001) Mars production function coefficients a0..a11 (D in km, N per km², 1 Gyr).
IVANOV_2001_MARS: tuple[float, ...] = (
    -3.383677,
    -3.197453,
    1.256814,
    0.7915374,
    -0.4860814,
    -0.3630098,
    0.1015683,
    0.06755923,
    -0.01180639,
    -0.004753462,
    0.0006232845,
    0.00005805492,
)
PF_D_MIN_KM = 0.015
PF_D_MAX_KM = 362.0
#: Hartmann & Neukum (2001) Mars chronology constants.
CHRONO_A, CHRONO_B, CHRONO_C = 2.68e-14, 6.93, 4.13e-4
#: geometric saturation, cumulative per km² with D in km (Gault 1970).
GEOMETRIC_SATURATION = 1.54

CRATER_DTYPE = np.dtype(
    [("x_m", "f8"), ("y_m", "f8"), ("diameter_m", "f8"), ("degradation", "f8"), ("level", "i4")]
)
ROCK_DTYPE = np.dtype([("x_m", "f8"), ("y_m", "f8"), ("diameter_m", "f8"), ("level", "i4")])


def _pf_poly(x: np.ndarray) -> np.ndarray:
    return np.polynomial.polynomial.polyval(x, IVANOV_2001_MARS)


def _pf_slope_at(x: float) -> float:
    der = np.polynomial.polynomial.polyder(np.asarray(IVANOV_2001_MARS))
    return float(np.polynomial.polynomial.polyval(x, der))


def chronology_n1(age_gyr: float) -> float:
    """N(D >= 1 km) per km² on a Mars surface of the given age (Hartmann & Neukum 2001)."""
    return CHRONO_A * (math.exp(CHRONO_B * age_gyr) - 1.0) + CHRONO_C * age_gyr


def production_cumulative_km2(d_km: np.ndarray, age_gyr: float) -> np.ndarray:
    """Ivanov (2001) Mars PF: cumulative craters >= D per km² (D in km), power-law extended below 15 m."""
    d_km = np.asarray(d_km, dtype=np.float64)
    x = np.log10(np.clip(d_km, PF_D_MIN_KM, PF_D_MAX_KM))
    log_n = _pf_poly(x)
    x_min = math.log10(PF_D_MIN_KM)
    small = d_km < PF_D_MIN_KM
    if np.any(small):
        log_n = np.where(small, _pf_poly(x_min) + _pf_slope_at(x_min) * (np.log10(d_km) - x_min), log_n)
    n1 = chronology_n1(age_gyr)
    if n1 <= 0.0:
        return np.zeros_like(d_km)
    return 10.0 ** (log_n - IVANOV_2001_MARS[0]) * n1


@dataclass(frozen=True)
class CraterLaw:
    """Cumulative crater density N(>= D) per m² (see module docstring)."""

    age_gyr: float
    density_scale: float = 1.0
    equilibrium_fraction: float | None = 0.05

    def cumulative_per_m2(self, d_m: np.ndarray) -> np.ndarray:
        d_km = np.asarray(d_m, dtype=np.float64) / 1000.0
        n = production_cumulative_km2(d_km, self.age_gyr)
        if self.equilibrium_fraction is not None:
            n = np.minimum(n, self.equilibrium_fraction * GEOMETRIC_SATURATION * d_km**-2.0)
        return n * self.density_scale * 1e-6


@dataclass(frozen=True)
class RockLaw:
    """Golombek & Rapp (1997) rocks: cumulative number >= D per m² from F(D) = k exp(-q D)."""

    k: float

    @property
    def q(self) -> float:
        return 1.79 + 0.152 / self.k

    def area_fraction(self, d_m: np.ndarray) -> np.ndarray:
        return self.k * np.exp(-self.q * np.asarray(d_m, dtype=np.float64))

    def cumulative_per_m2(self, d_m: np.ndarray) -> np.ndarray:
        """N(>= D) = ∫_D^∞ k q e^(-q x) 4 / (π x²) dx, by quadrature on a log grid (per m²)."""
        d_m = np.atleast_1d(np.asarray(d_m, dtype=np.float64))
        if self.k <= 0.0:
            return np.zeros_like(d_m)
        out = np.empty_like(d_m)
        for i, d in enumerate(d_m.ravel()):
            s = np.linspace(math.log(d), math.log(d + 60.0 / self.q), 4001)
            x = np.exp(s)
            dens = self.k * self.q * np.exp(-self.q * x) * 4.0 / (math.pi * x * x)
            out.flat[i] = np.trapezoid(dens * x, s)
        return out


def sample_diameters(
    rng: np.random.Generator, cumulative, area_m2: float, d_min_m: float, d_max_m: float
) -> np.ndarray:
    """Diameters in [d_min, d_max) of a Poisson population with cumulative density ``cumulative``.

    The count is Poisson with mean area · (N(d_min) - N(d_max)); each diameter is drawn by inverting the
    cumulative law (tabulated on 2048 log-spaced diameters, interpolated in log N - log D).
    """
    if not d_max_m > d_min_m or area_m2 <= 0.0:
        return np.zeros(0)
    table_d = np.geomspace(d_min_m, d_max_m, 2048)
    table_n = np.minimum.accumulate(np.asarray(cumulative(table_d), dtype=np.float64))
    n_lo, n_hi = table_n[0], table_n[-1]
    expected = area_m2 * (n_lo - n_hi)
    if expected <= 0.0:
        return np.zeros(0)
    count = rng.poisson(expected)
    u = rng.random(count)
    target = n_lo - u * (n_lo - n_hi)
    # invert on the decreasing table: interpolate log D against log N (increasing order for np.interp)
    log_n = np.log(np.maximum(table_n, 1e-300))[::-1]
    log_d = np.log(table_d)[::-1]
    return np.exp(np.interp(np.log(np.maximum(target, 1e-300)), log_n, log_d))


def depth_m(d_m: np.ndarray, transition_m: float = 8000.0) -> np.ndarray:
    """Rim-to-floor depth of a fresh crater (Garvin et al. 2003): simple 0.14 D^0.90, complex 0.25 D^0.49."""
    d_km = np.asarray(d_m, dtype=np.float64) / 1000.0
    simple = 0.14 * d_km**0.90
    complex_ = 0.25 * d_km**0.49
    return 1000.0 * np.where(d_km * 1000.0 < transition_m, simple, complex_)


def _ejecta_volume_factor(r_e: float) -> float:
    """∫_1^{r_e} (r^-3 - r_e^-3)/(1 - r_e^-3) 2 r dr (exterior volume per π R² h)."""
    inner = (1.0 - 1.0 / r_e) - (r_e * r_e - 1.0) / (2.0 * r_e**3)
    return 2.0 * inner / (1.0 - r_e**-3)


def profile_params(degradation: np.ndarray, r_e: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(depth scale d'/d, floor exponent p, rim height h/d') for degradation states δ (volume-conserving)."""
    delta = np.asarray(degradation, dtype=np.float64)
    depth_scale = 1.0 - 0.75 * delta
    p = 2.0 + 4.0 * delta
    # interior volume per π R²: h - d' p/(p+2); exterior: h G. Balance: h (1 + G) = d' p / (p + 2).
    rim_ratio = (p / (p + 2.0)) / (1.0 + _ejecta_volume_factor(r_e))
    return depth_scale, p, rim_ratio


def crater_height(
    r: np.ndarray, d_eff: np.ndarray, p: np.ndarray, h_rim: np.ndarray, r_e: float
) -> np.ndarray:
    """Crater relief at normalised radius r (broadcasting), metres."""
    inner = h_rim - d_eff * (1.0 - np.power(np.minimum(r, 1.0), p))
    outer = h_rim * (np.maximum(r, 1.0) ** -3.0 - r_e**-3.0) / (1.0 - r_e**-3.0)
    return np.where(r < 1.0, inner, np.where(r < r_e, outer, 0.0))


@dataclass(frozen=True)
class TexelGrid:
    """An m×m texel grid: texel (k, l) centre at (x_edge + (l + ½) t, y_edge + (k + ½) t), metres."""

    m: int
    texel_m: float
    x_edge_m: float
    y_edge_m: float

    def centres(self) -> np.ndarray:
        return self.x_edge_m + (np.arange(self.m) + 0.5) * self.texel_m

    @property
    def size_m(self) -> float:
        return self.m * self.texel_m

    def overlaps(self, x: np.ndarray, y: np.ndarray, radius: np.ndarray) -> np.ndarray:
        x1, y1 = self.x_edge_m + self.size_m, self.y_edge_m + self.size_m
        return (
            (x + radius > self.x_edge_m)
            & (x - radius < x1)
            & (y + radius > self.y_edge_m)
            & (y - radius < y1)
        )


def _stamp(
    grid: TexelGrid,
    x: np.ndarray,
    y: np.ndarray,
    extent_m: np.ndarray,
    shape_fn,
    supersample: int = 1,
    max_points: int = 3_000_000,
) -> tuple[np.ndarray, np.ndarray]:
    """Sum the (height, albedo) footprints of many features into the grid, vectorised in local windows.

    ``shape_fn(idx, dx, dy) -> (dz, da)`` evaluates features ``idx`` at offsets (dx, dy) (metres, arrays of
    shape (len(idx), w, w)). Features are grouped by window size; each group is evaluated as one array
    and scattered with ``np.bincount``. ``supersample`` > 1 averages s×s sub-texel samples (rocks).
    """
    m, t = grid.m, grid.texel_m
    dz_tot = np.zeros(m * m)
    da_tot = np.zeros(m * m)
    if len(x) == 0:
        return dz_tot.reshape(m, m), da_tot.reshape(m, m)
    half = np.ceil(extent_m / t).astype(np.int64) + 1
    half = np.minimum(half, m)  # a window never needs to exceed the grid
    # geometric bins of window size: pad each feature to its bin's size (≤ 19 % extra work per axis)
    bins = np.unique(np.ceil(1.19 ** np.ceil(np.log(half) / np.log(1.19))).astype(np.int64))
    bin_of = np.searchsorted(bins, half)
    ci = np.floor((y - grid.y_edge_m) / t).astype(np.int64)
    cj = np.floor((x - grid.x_edge_m) / t).astype(np.int64)
    sub = (np.arange(supersample) + 0.5) / supersample - 0.5
    for b, w in enumerate(bins):
        members = np.nonzero(bin_of == b)[0]
        if len(members) == 0:
            continue
        w = int(min(w, m))
        off = np.arange(-w, w + 1)
        per = (2 * w + 1) ** 2 * supersample * supersample
        if per > max_points:  # big features: one at a time, window clipped to the grid
            for i in members:
                rows = np.arange(max(ci[i] - w, 0), min(ci[i] + w + 1, m))
                cols = np.arange(max(cj[i] - w, 0), min(cj[i] + w + 1, m))
                if len(rows) == 0 or len(cols) == 0:
                    continue
                yc = (grid.y_edge_m + (rows + 0.5) * t - y[i])[None, :, None]
                xc = (grid.x_edge_m + (cols + 0.5) * t - x[i])[None, None, :]
                z_, a_ = shape_fn(np.array([i]), xc, yc)
                sl = (rows[:, None] * m + cols[None, :]).ravel()
                dz_tot[sl] += np.broadcast_to(z_[0], (len(rows), len(cols))).ravel()
                da_tot[sl] += np.broadcast_to(a_[0], (len(rows), len(cols))).ravel()
            continue
        chunk = max(1, max_points // per)
        for s0 in range(0, len(members), chunk):
            idx = members[s0 : s0 + chunk]
            rows = ci[idx, None] + off[None, :]
            cols = cj[idx, None] + off[None, :]
            yc = grid.y_edge_m + (rows + 0.5) * t - y[idx, None]
            xc = grid.x_edge_m + (cols + 0.5) * t - x[idx, None]
            dz = 0.0
            da = 0.0
            for sy in sub:
                for sx in sub:
                    dyy = (yc + sy * t)[:, :, None]
                    dxx = (xc + sx * t)[:, None, :]
                    z_, a_ = shape_fn(idx, dxx, dyy)
                    dz = dz + z_
                    da = da + a_
            ns = supersample * supersample
            valid = ((rows >= 0) & (rows < m))[:, :, None] & ((cols >= 0) & (cols < m))[:, None, :]
            flat = (rows[:, :, None] * m + cols[:, None, :])[valid]
            dz_tot += np.bincount(
                flat, weights=(np.broadcast_to(dz, valid.shape)[valid] / ns), minlength=m * m
            )
            da_tot += np.bincount(
                flat, weights=(np.broadcast_to(da, valid.shape)[valid] / ns), minlength=m * m
            )
    return dz_tot.reshape(m, m), da_tot.reshape(m, m)


@dataclass(frozen=True)
class CraterMorphology:
    transition_m: float = 8000.0
    ejecta_extent: float = 3.0
    ejecta_albedo: float = -0.04
    fill_albedo: float = 0.04

    def render(self, grid: TexelGrid, craters: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(height, albedo offset) of the craters (structured CRATER_DTYPE) on the grid, (m, m) float64."""
        r_e = self.ejecta_extent
        radius = craters["diameter_m"] / 2.0
        d = depth_m(craters["diameter_m"], self.transition_m)
        depth_scale, p, rim_ratio = profile_params(craters["degradation"], r_e)
        d_eff = d * depth_scale
        h_rim = rim_ratio * d_eff
        delta = craters["degradation"]
        x, y = craters["x_m"], craters["y_m"]

        def shape(idx, dx, dy):
            rr = radius[idx, None, None]
            r = np.sqrt(dx * dx + dy * dy) / rr
            dz = crater_height(r, d_eff[idx, None, None], p[idx, None, None], h_rim[idx, None, None], r_e)
            ej = np.where(
                (r >= 1.0) & (r < r_e), (np.maximum(r, 1.0) ** -3.0 - r_e**-3.0) / (1.0 - r_e**-3.0), 0.0
            )
            fill = np.where(r < 1.0, 1.0 - np.minimum(r, 1.0) ** 2, 0.0)
            da = (
                self.ejecta_albedo * (1.0 - delta[idx, None, None]) * ej
                + self.fill_albedo * delta[idx, None, None] * fill
            )
            return dz, da

        return _stamp(grid, x, y, r_e * radius, shape)


@dataclass(frozen=True)
class RockMorphology:
    height_ratio: float = 0.5
    albedo: float = -0.03

    def render(self, grid: TexelGrid, rocks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(height, albedo offset) of rocks (ROCK_DTYPE): half-buried spheroids, 3×3 supersampled."""
        radius = rocks["diameter_m"] / 2.0
        height = self.height_ratio * rocks["diameter_m"]

        def shape(idx, dx, dy):
            r2 = (dx * dx + dy * dy) / radius[idx, None, None] ** 2
            inside = r2 < 1.0
            dz = np.where(inside, height[idx, None, None] * np.sqrt(np.maximum(1.0 - r2, 0.0)), 0.0)
            return dz, np.where(inside, self.albedo, 0.0)

        return _stamp(grid, rocks["x_m"], rocks["y_m"], radius, shape, supersample=3)
