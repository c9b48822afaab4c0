"""Synthetic Mars-like scenes for demonstrations and self-tests of the correlator (independent of ``edl.terrain``).

A fractional-Brownian surface (power spectrum ∝ f^-beta, beta = 3.2, typical of planetary terrain
(Turcotte 1997)) with bowl-shaped craters, Lambert-shaded under a low sun — a textured, red-spectrum scene
like the MOC's camera sees, made in numpy from a seeded Generator.
"""

from __future__ import annotations

import numpy as np


def fbm_surface(n: int, beta: float, rng: np.random.Generator) -> np.ndarray:
    fy = np.fft.fftfreq(n)[:, None]
    fx = np.fft.rfftfreq(n)[None, :]
    f = np.hypot(fx, fy)
    f[0, 0] = np.inf
    amp = f ** (-beta / 2)
    spec = amp * (rng.standard_normal(f.shape) + 1j * rng.standard_normal(f.shape))
    z = np.fft.irfft2(spec, s=(n, n))
    return (z - z.mean()) / z.std()


def mars_scene(n: int = 256, seed: int = 0, n_craters: int = 40, sun_elev_deg: float = 30.0) -> np.ndarray:
    """(n, n) float32 shaded scene in [0, 1]."""
    rng = np.random.default_rng(seed)
    z = 0.02 * n * fbm_surface(n, 3.2, rng)
    yy, xx = np.mgrid[0:n, 0:n].astype(np.float64)
    for _ in range(n_craters):
        r = n * 0.01 * rng.pareto(1.5) + n * 0.01
        r = min(r, n * 0.15)
        cx, cy = rng.uniform(0, n, 2)
        d = np.hypot(xx - cx, yy - cy) / r
        bowl = np.where(d < 1, (d**2 - 1) * 0.2 * r, 0.0)
        rim = np.where((d >= 1) & (d < 1.6), 0.04 * r * np.exp(-(((d - 1) / 0.25) ** 2)), 0.0)
        z += bowl + rim
    gy, gx = np.gradient(z)
    el = np.radians(sun_elev_deg)
    az = np.radians(135.0)
    nx, ny, nz = -gx, -gy, np.ones_like(z)
    norm = np.sqrt(nx**2 + ny**2 + nz**2)
    s = (nx * np.cos(el) * np.cos(az) + ny * np.cos(el) * np.sin(az) + nz * np.sin(el)) / norm
    img = np.clip(s, 0, None)
    img = img / img.max()
    return img.astype(np.float32)
