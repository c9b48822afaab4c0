"""Fractional Brownian (fBm) surfaces by spectral synthesis, and the estimators that check them.

Model: an isotropic random surface with 2-D power spectral density

    P(f) = C (f² + f0²)^-(H+1),        f = |f| in cycles/m,  f0 = 1 / outer_scale,

i.e. the fBm law P ∝ f^-(2H+2) (spectral slope β = 2H + 2, Hurst exponent H) above the roll-off
frequency f0, flat below it (a finite-variance surface). ``C`` is set from a measurable number: the RMS
height difference σ_L at a baseline L (the structure function D(L) = <(h(x+L) - h(x))²> = σ_L²),

    D(L) = 2 ∫ (1 - J0(2π f L)) P(f) 2π f df,

evaluated numerically; without roll-off it reduces to D(L) = 4π C (2πL)^(2H) I(H) with
I(H) = 2^(-2H-1) Γ(1-H) / (H Γ(1+H)) (tests check both). Synthesis (e.g. Saupe 1988, "Algorithms for
random fractals"): white Gaussian noise w on an m×m grid of spacing Δ, h = IFFT(FFT(w) · sqrt(P) / Δ),
which gives E|a_k|² = P(f_k) Δk² per Fourier mode (Δk = 1/(mΔ)). The surface is periodic on the grid.

A level's detail continues its parent's spectrum: ``highpass_f`` keeps only frequencies above the
parent's Nyquist, with a raised-cosine ramp (in log f) over the octave below it.
"""

from __future__ import annotations

import functools

import numpy as np
from scipy import fft as sfft
from scipy import special


@functools.lru_cache(maxsize=64)
def structure_per_unit_c(hurst: float, baseline_m: float, outer_scale_m: float) -> float:
    """D(L) / C for the rolled-off PSD (see module docstring), by quadrature on a log-frequency grid."""
    f0 = 1.0 / outer_scale_m
    s = np.linspace(np.log(1e-9 / baseline_m), np.log(1e4 / baseline_m), 400_001)
    f = np.exp(s)
    integrand = (
        f * f * (f * f + f0 * f0) ** (-(hurst + 1.0)) * (1.0 - special.j0(2.0 * np.pi * f * baseline_m))
    )
    return float(4.0 * np.pi * np.trapezoid(integrand, s))


def structure_per_unit_c_analytic(hurst: float, baseline_m: float) -> float:
    """D(L) / C of the pure power law (no roll-off): 4π (2πL)^(2H) 2^(-2H-1) Γ(1-H) / (H Γ(1+H))."""
    i_h = 2.0 ** (-2.0 * hurst - 1.0) * special.gamma(1.0 - hurst) / (hurst * special.gamma(1.0 + hurst))
    return float(4.0 * np.pi * (2.0 * np.pi * baseline_m) ** (2.0 * hurst) * i_h)


def psd_constant(hurst: float, rms_dh_m: float, baseline_m: float, outer_scale_m: float) -> float:
    """C such that the surface's RMS height difference at ``baseline_m`` is ``rms_dh_m``."""
    return rms_dh_m**2 / structure_per_unit_c(hurst, baseline_m, outer_scale_m)


def psd(f: np.ndarray, c: float, hurst: float, outer_scale_m: float) -> np.ndarray:
    """P(f) = C (f² + f0²)^-(H+1), m⁴ (height² per (cycle/m)²)."""
    f0 = 1.0 / outer_scale_m
    return c * (f * f + f0 * f0) ** (-(hurst + 1.0))


def highpass_weight(f: np.ndarray, f_cut: float) -> np.ndarray:
    """Power weight: 0 below f_cut/2, 1 above f_cut, raised cosine in log2(f) in between."""
    x = np.clip(np.log2(np.maximum(f, 1e-300) / f_cut) + 1.0, 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(np.pi * x)


def fbm_surface(
    m: int,
    spacing_m: float,
    c: float,
    hurst: float,
    outer_scale_m: float,
    rng: np.random.Generator,
    highpass_f: float | None = None,
    cell_mean: bool = False,
) -> np.ndarray:
    """An (m, m) float64 fBm surface (zero mean), metres if C is in m⁴.

    Args:
        m: grid points per side.
        spacing_m: grid spacing, metres.
        c, hurst, outer_scale_m: the PSD (see :func:`psd`).
        rng: the seeded generator the white noise is drawn from.
        highpass_f: keep only frequencies above this (cycles/m, see :func:`highpass_weight`); None keeps all.
        cell_mean: the samples are means over their Δ×Δ cell instead of point values (the PSD is
            multiplied by the box-filter transfer sinc²(fx Δ) sinc²(fy Δ)). The pyramid uses cell means so
            that a parent texel is the exact block mean of the same continuous surface as its children.
    """
    noise = rng.standard_normal((m, m))
    spec = sfft.rfft2(noise)
    fy = np.fft.fftfreq(m, spacing_m)[:, None]
    fx = np.fft.rfftfreq(m, spacing_m)[None, :]
    f = np.sqrt(fx * fx + fy * fy)
    power = psd(f, c, hurst, outer_scale_m)
    if highpass_f is not None:
        power = power * highpass_weight(f, highpass_f)
    if cell_mean:
        power = power * (np.sinc(fx * spacing_m) * np.sinc(fy * spacing_m)) ** 2
    power[0, 0] = 0.0
    spec *= np.sqrt(power) / spacing_m
    return sfft.irfft2(spec, s=(m, m))


def radial_psd(
    h: np.ndarray, spacing_m: float, nbins: int = 40, cell_mean: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Radially averaged 2-D PSD estimate of a square field, normalised like :func:`psd`.

    Periodogram P_k = |FFT(h - mean)|² Δ² / m² (Hann-windowed to limit leakage when ``h`` is not
    periodic, with the window's power loss restored). ``cell_mean`` divides out the box-filter transfer
    of cell-mean samples (see :func:`fbm_surface`). Returns (bin-centre frequencies in cycles/m, mean
    PSD per logarithmic bin); empty bins are dropped.
    """
    m = h.shape[0]
    win1 = np.hanning(m)
    win = win1[:, None] * win1[None, :]
    hw = (h - h.mean()) * win
    spec = np.abs(np.fft.fft2(hw)) ** 2 * spacing_m**2 / m**2 / np.mean(win**2)
    fy = np.fft.fftfreq(m, spacing_m)[:, None]
    fx = np.fft.fftfreq(m, spacing_m)[None, :]
    f = np.sqrt(fx * fx + fy * fy)
    if cell_mean:
        spec = spec / (np.sinc(fx * spacing_m) * np.sinc(fy * spacing_m)) ** 2
    fmin, fmax = 1.0 / (m * spacing_m), 0.5 / spacing_m
    edges = np.geomspace(fmin, fmax, nbins + 1)
    idx = np.digitize(f.ravel(), edges) - 1
    ok = (idx >= 0) & (idx < nbins)
    sums = np.bincount(idx[ok], weights=spec.ravel()[ok], minlength=nbins)
    counts = np.bincount(idx[ok], minlength=nbins)
    centres = np.sqrt(edges[:-1] * edges[1:])
    keep = counts > 0
    return centres[keep], sums[keep] / counts[keep]


def spectral_slope(f: np.ndarray, p: np.ndarray, f_lo: float, f_hi: float) -> float:
    """Least-squares slope of log P versus log f over [f_lo, f_hi]."""
    sel = (f >= f_lo) & (f <= f_hi) & (p > 0)
    if sel.sum() < 3:
        raise ValueError(f"spectral_slope: fewer than 3 bins in [{f_lo}, {f_hi}] cycles/m")
    return float(np.polyfit(np.log(f[sel]), np.log(p[sel]), 1)[0])
