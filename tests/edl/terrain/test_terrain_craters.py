"""Craters: the size-frequency law recovered from the generated population; d/D from generated levels."""

import numpy as np
import pytest

from edl.terrain import TerrainParams, build_pyramid
from edl.terrain.craters import (
    CRATER_DTYPE,
    CraterLaw,
    CraterMorphology,
    RockLaw,
    TexelGrid,
    chronology_n1,
    depth_m,
    production_cumulative_km2,
    sample_diameters,
)
from tests.edl.terrain._terrain_cases import SMALL


def _fit_cumulative_slope(diameters, d_lo, d_hi, area=1.0, law=None):
    """Least-squares slope of log N(>=D) over 8 log-spaced D in [d_lo, d_hi/2] (counts, or the law)."""
    d = np.geomspace(d_lo, d_hi / 2, 8)
    if law is None:
        n = np.array([(diameters >= x).sum() for x in d], dtype=float) / area
    else:
        n = law(d) - law(d_hi)
    return np.polyfit(np.log10(d), np.log10(n), 1)[0]


def test_ivanov_polynomial_reference_values():
    # the PF is scaled to the chronology at 1 km, and its shape is Ivanov's polynomial:
    # N(10 km)/N(1 km) = 10^(a1 + ... + a11) (log10 D = 1), computed from the published coefficients
    n1, n10 = production_cumulative_km2(np.array([1.0, 10.0]), 3.0)
    assert n1 == pytest.approx(chronology_n1(3.0), rel=1e-12)
    a = [-3.197453, 1.256814, 0.7915374, -0.4860814, -0.3630098, 0.1015683, 0.06755923, -0.01180639]
    a += [-0.004753462, 0.0006232845, 0.00005805492]
    assert n10 / n1 == pytest.approx(10 ** sum(a), rel=1e-9)
    # Hartmann-Neukum chronology: N1(1 Gyr) = a(e^b - 1) + c = 4.13e-4 + 2.74e-11
    assert chronology_n1(1.0) == pytest.approx(2.68e-14 * (np.exp(6.93) - 1) + 4.13e-4, rel=1e-12)
    # the power-law extension below 15 m is continuous at 15 m
    lo, hi = production_cumulative_km2(np.array([0.0149999, 0.0150001]), 3.0)
    assert lo == pytest.approx(hi, rel=1e-4)


def test_sampler_recovers_the_law_over_a_large_area():
    # 10^5-crater population: the cumulative slope and the total count match the law (Poisson: the count
    # within 4 sigma; the slope within 0.05, ~4x the estimator's scatter at this N)
    law = CraterLaw(age_gyr=3.0, equilibrium_fraction=None)
    rng = np.random.default_rng(7)
    area = 2.0e11  # m²: ~9e4 craters
    d = sample_diameters(rng, law.cumulative_per_m2, area, 200.0, 2000.0)
    expected = area * (law.cumulative_per_m2(200.0) - law.cumulative_per_m2(2000.0))
    assert abs(len(d) - expected) < 4 * np.sqrt(expected)
    got = _fit_cumulative_slope(d, 200.0, 2000.0, area)
    want = _fit_cumulative_slope(None, 200.0, 2000.0, law=law.cumulative_per_m2)
    assert got == pytest.approx(want, abs=0.05)


def test_sfd_slope_recovered_from_the_generated_levels():
    """Craters stamped in each level (catalogue of the build): SFD slope within ±0.2 of the law's."""
    params = TerrainParams.from_dict({**SMALL, "crater_density_scale": 20.0})
    pyr = build_pyramid(params, use_cache=False)
    law = CraterLaw(params.crater_age_gyr, params.crater_density_scale, params.crater_equilibrium_fraction)
    for lv in pyr.levels[1:]:
        lo, hi = lv.meta["crater_band_m"]
        c = pyr.craters[pyr.craters["level"] == lv.index]
        x_min, x_max, y_min, y_max = lv.bounds_m
        inside = (c["x_m"] > x_min) & (c["x_m"] < x_max) & (c["y_m"] > y_min) & (c["y_m"] < y_max)
        c = c[inside]
        assert len(c) > 800  # enough craters for a ±0.2 bar (slope scatter ~0.1 at this N)
        got = _fit_cumulative_slope(c["diameter_m"], lo, hi, (x_max - x_min) * (y_max - y_min))
        want = _fit_cumulative_slope(None, lo, hi, law=law.cumulative_per_m2)
        assert got == pytest.approx(want, abs=0.2), (lv.index, got, want)


def test_depth_diameter_measured_on_the_generated_levels():
    """Fresh craters (no degradation) measured rim-to-floor on each level's grid: within 15 % of 0.14 D^0.90."""
    table = {
        **SMALL,
        "grid_size": 256,
        "coarsest_spacing_m": 64.0,  # grids of 64, 16 and 4 m
        "crater_degradation_max": 0.0,
        "fbm_rms_dh_m": 0.05,  # roughness well below the depths measured (>= 4 m)
        "rock_abundance_k": 0.0,
        "crater_density_scale": 0.5,  # fewer overlaps: more isolated craters to measure
        "floor_tilt_deg": 0.0,
    }
    pyr = build_pyramid(TerrainParams.from_dict(table), use_cache=False)
    cat = pyr.craters
    ratios = []
    for lv in pyr.levels:
        s = lv.spacing_m
        xs = lv.x0_m + np.arange(lv.n) * s
        X, Y = np.meshgrid(xs, xs)
        for c in cat[cat["diameter_m"] >= 10 * s]:  # >= 10 grid cells across: rim and floor resolved
            r = c["diameter_m"] / 2
            if not lv.contains(c["x_m"], c["y_m"], margin_m=1.3 * r):
                continue
            # isolated: no other crater of >= 1/4 its size overlapping its rim region
            dist = np.hypot(cat["x_m"] - c["x_m"], cat["y_m"] - c["y_m"])
            near = (dist < 1.3 * (r + cat["diameter_m"] / 2)) & (cat["diameter_m"] >= 0.25 * c["diameter_m"])
            if near.sum() > 1:
                continue
            rr = np.hypot(X - c["x_m"], Y - c["y_m"]) / r
            floor = lv.height_m[rr < 0.3].min()
            rim = lv.height_m[(rr > 0.85) & (rr < 1.15)].max()
            ratios.append((rim - floor) / depth_m(c["diameter_m"]))
    assert len(ratios) >= 6  # (7 isolated craters at this seed)
    assert np.median(ratios) == pytest.approx(1.0, rel=0.15)  # the bar


def test_complex_crater_depth_follows_the_complex_law():
    # one 20 km crater rendered on a 100 m grid: depth 0.25 D^0.49 km (complex branch, D > 8 km)
    grid = TexelGrid(600, 100.0, -30_000.0, -30_000.0)
    c = np.zeros(1, CRATER_DTYPE)
    c["diameter_m"] = 20_000.0
    z, _ = CraterMorphology().render(grid, c)
    measured = z.max() - z.min()
    assert measured == pytest.approx(1000 * 0.25 * 20**0.49, rel=0.15)
    assert depth_m(np.array([20_000.0]))[0] == pytest.approx(1000 * 0.25 * 20**0.49)
    assert depth_m(np.array([2_000.0]))[0] == pytest.approx(1000 * 0.14 * 2**0.90)


def test_fresh_crater_profile_conserves_volume():
    # cavity volume = rim + ejecta volume by construction: the rendered relief integrates to ~0
    grid = TexelGrid(400, 5.0, -1000.0, -1000.0)
    c = np.zeros(1, CRATER_DTYPE)
    c["diameter_m"] = 500.0
    z, _ = CraterMorphology().render(grid, c)
    cavity = -z[z < 0].sum()
    assert abs(z.sum()) < 0.02 * cavity  # 2 %: discretisation of the sharp rim on 5 m cells


def test_golombek_rapp_rock_law():
    law = RockLaw(k=0.05)
    assert law.q == pytest.approx(1.79 + 0.152 / 0.05)
    # the number law integrates back to the area law: Σ π D²/4 over rocks >= 0.5 m = F(0.5 m)
    rng = np.random.default_rng(3)
    d = sample_diameters(rng, law.cumulative_per_m2, 1.0e6, 0.5, 20.0)
    area_fraction = np.sum(np.pi * d**2 / 4) / 1.0e6
    assert area_fraction == pytest.approx(law.area_fraction(0.5) - law.area_fraction(20.0), rel=0.1)
