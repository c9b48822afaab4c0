"""fBm synthesis: spectral slope and amplitude, alone and measured from generated levels."""

import numpy as np
import pytest

from edl.terrain import TerrainParams, build_pyramid
from edl.terrain.fbm import (
    fbm_surface,
    psd,
    psd_constant,
    radial_psd,
    spectral_slope,
    structure_per_unit_c,
    structure_per_unit_c_analytic,
)
from tests.edl.terrain._terrain_cases import NO_ARTIFICIAL, SMALL


@pytest.mark.parametrize("hurst", [0.5, 0.8])
def test_structure_function_normalisation_matches_the_closed_form(hurst):
    # with the roll-off pushed far out, the numerical D(L)/C must equal 4π(2πL)^2H I(H); 1 % covers
    # the truncation of the quadrature below 1e-9/L
    num = structure_per_unit_c(hurst, 100.0, 1e9)
    assert num == pytest.approx(structure_per_unit_c_analytic(hurst, 100.0), rel=0.01)


@pytest.mark.parametrize("hurst", [0.3, 0.8])
def test_generated_surface_has_the_target_slope_and_amplitude(hurst):
    rng = np.random.default_rng(1)
    m, dx = 1024, 5.0
    c = psd_constant(hurst, 3.0, 100.0, 2000.0)
    h = fbm_surface(m, dx, c, hurst, 2000.0, rng)
    f, p = radial_psd(h, dx)
    # band well above the roll-off (1/2000 m) and below Nyquist/2 (window leakage): the pure power law
    slope = spectral_slope(f, p, 0.005, 0.05)
    assert slope == pytest.approx(-(2 * hurst + 2), abs=0.3)  # the bar
    # absolute level: periodogram within 25 % of the PSD in that band (one realisation, ~10^4 modes/bin)
    sel = (f > 0.005) & (f < 0.05)
    ratio = p[sel] / psd(f[sel], c, hurst, 2000.0)
    assert np.median(ratio) == pytest.approx(1.0, rel=0.25)
    # structure function at the 100 m baseline (20 px) measured in real space: within 15 % of 3 m
    lag = 20
    dh = np.concatenate([(h[:, lag:] - h[:, :-lag]).ravel(), (h[lag:] - h[:-lag]).ravel()])
    assert np.sqrt(np.mean(dh**2)) == pytest.approx(3.0, rel=0.15)


def test_finest_level_spectrum_continues_the_fbm_law():
    """fBm only (no craters): the artificial relief of the finest level has the target PSD slope."""
    table = {**SMALL, **NO_ARTIFICIAL, "fbm_rms_dh_m": 3.0, "texture_factor": 1, "grid_size": 256}
    pyr = build_pyramid(TerrainParams.from_dict(table), use_cache=False)
    flat = build_pyramid(TerrainParams.from_dict({**table, "fbm_rms_dh_m": 0.0}), use_cache=False)
    p = pyr.params
    fine, base = pyr.levels[-1], flat.levels[-1]
    assert fine.mask.min() == 1.0  # the finest level lies on the floor, so h - base = T exactly
    t = fine.height_m.astype(np.float64) - base.height_m
    s = fine.spacing_m
    f, ps = radial_psd(t, s, cell_mean=True)  # grid values are cell means
    c = psd_constant(p.fbm_hurst, p.fbm_rms_dh_m, p.fbm_baseline_m, p.fbm_outer_scale_m)
    f_parent = 0.5 / (s * p.refinement)  # parent Nyquist: above it the level's own detail
    slope = spectral_slope(f, ps, 1.2 * f_parent, 0.4 / s)
    assert slope == pytest.approx(-(2 * p.fbm_hurst + 2), abs=0.3)
    # continuity across the hand-over: below the parent's Nyquist the inherited relief carries the same
    # law (within a factor 2: cubic upsampling attenuates the last octave by up to ~0.5 in power)
    sel = (f > 0.15 * f_parent) & (f < 0.7 * f_parent)
    ratio = ps[sel] / psd(f[sel], c, p.fbm_hurst, p.fbm_outer_scale_m)
    assert 0.5 < np.median(ratio) < 2.0
