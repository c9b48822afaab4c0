"""Mars environment: atmosphere against its defining equations, drag, mean wind, Dryden statistics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from edl.truth.environment import (
    Atmosphere,
    DrydenTurbulence,
    MeanWindProfile,
    WindField,
    drag_force,
    terminal_speed,
)


def test_exponential_density_and_scale_height():
    atm = Atmosphere()
    assert atm.density(0.0) == pytest.approx(0.020, rel=1e-12)
    # One scale height up the density drops by e (definition of H).
    assert atm.density(11_100.0) == pytest.approx(0.020 / math.e, rel=1e-12)
    assert atm.density_scalar(5000.0) == pytest.approx(float(atm.density(5000.0)), rel=1e-14)
    # The site elevation shifts the profile: a site 2 km above the areoid sees rho(h + 2 km).
    assert Atmosphere(site_elevation_m=2000.0).density(0.0) == pytest.approx(
        float(atm.density(2000.0)), rel=1e-14
    )


def test_isothermal_atmosphere_is_hydrostatic_and_sound_speed():
    atm = Atmosphere()
    # Hydrostatic balance dp/dh = -rho g with p = rho R T (T = g H / R): check by central differences.
    h = np.array([0.0, 5000.0, 20_000.0])
    dh = 1.0
    p = lambda z: atm.density(z) * atm.gas_constant * atm.temperature  # noqa: E731
    dpdh = (p(h + dh) - p(h - dh)) / (2 * dh)
    np.testing.assert_allclose(dpdh, -atm.density(h) * 3.711, rtol=1e-6)  # finite-difference error ~1e-9
    # a = sqrt(gamma g H) for the isothermal atmosphere: sqrt(1.29 * 3.711 * 11100) = 230.6 m/s.
    assert atm.speed_of_sound == pytest.approx(math.sqrt(1.29 * 3.711 * 11_100.0), rel=1e-12)
    assert 225.0 < atm.speed_of_sound < 235.0
    assert Atmosphere(temperature_k=210.0).speed_of_sound == pytest.approx(math.sqrt(1.29 * 188.92 * 210.0))
    with pytest.raises(ValueError, match="scale_height_m"):
        Atmosphere(scale_height_m=0.0)


def test_drag_force_and_terminal_speed():
    v = np.array([3.0, 0.0, -4.0])  # |v| = 5
    f = drag_force(0.01, v, 2.0)
    np.testing.assert_allclose(f, -0.5 * 0.01 * 2.0 * 5.0 * v, rtol=1e-15)
    vt = terminal_speed(100.0, 3.711, 0.01, 2.0)
    # At the terminal speed drag balances weight exactly.
    assert np.linalg.norm(drag_force(0.01, np.array([0, 0, -vt]), 2.0)) == pytest.approx(
        100.0 * 3.711, rel=1e-12
    )


def test_mean_wind_profile_interpolates_and_holds():
    prof = MeanWindProfile((0.0, 2000.0, 10_000.0), (5.0, 8.0, 15.0), (2.0, 3.0, -5.0))
    h = np.random.default_rng(3).uniform(-1000.0, 12_000.0, 200)
    got = np.array([prof(x) for x in h])
    np.testing.assert_allclose(got[:, 0], np.interp(h, [0, 2000, 10_000], [5, 8, 15]), rtol=1e-12)
    np.testing.assert_allclose(got[:, 1], np.interp(h, [0, 2000, 10_000], [2, 3, -5]), rtol=1e-12)
    assert np.all(got[:, 2] == 0.0)
    with pytest.raises(ValueError, match="strictly increasing"):
        MeanWindProfile((0.0, 0.0), (1.0, 1.0), (1.0, 1.0))


def _series(seed: int, n: int, dt: float, v: float) -> np.ndarray:
    turb = DrydenTurbulence(2.0, 1.0, 500.0, 250.0, np.random.default_rng(seed))
    return np.array([turb.step(dt, v) for _ in range(n)])


def test_dryden_statistics():
    # V = 100 m/s, dt = 0.25 s: V dt / L = 0.05 (horizontal, L_v = 500 m), 0.1 (vertical, L_u = 250 m).
    # 40000 samples span 10000 s = 2000 horizontal correlation times L/V, so the sample std has a relative
    # standard error ~ sqrt(L/V / T) ~ 2.2 %; the tolerance 8 % is ~3.5 sigma.
    v, dt, n = 100.0, 0.25, 40_000
    x = _series(7, n, dt, v)
    std = x.std(axis=0)
    np.testing.assert_allclose(std, [2.0, 2.0, 1.0], rtol=0.08)
    assert abs(np.corrcoef(x[:, 0], x[:, 1])[0, 1]) < 0.08  # independent components

    def acf(s: np.ndarray, lag: int) -> float:
        s = s - s.mean()
        return float((s[:-lag] * s[lag:]).mean() / s.var())

    # Horizontal (transverse) Dryden correlation (1 - xi / (2 L)) exp(-xi / L): 0.184 at xi = L and a zero
    # crossing at xi = 2 L (the two-pole filter's signature; a one-pole filter would give e^-2 = 0.135).
    lag_v = round(500.0 / v / dt)
    for k in (0, 1):
        assert acf(x[:, k], lag_v) == pytest.approx(0.5 * math.exp(-1.0), abs=0.06)
        assert acf(x[:, k], 2 * lag_v) == pytest.approx(0.0, abs=0.06)
    # Vertical (along the near-vertical path) Dryden longitudinal correlation exp(-xi / L): e^-1 at xi = L.
    lag_u = round(250.0 / v / dt)
    assert acf(x[:, 2], lag_u) == pytest.approx(math.exp(-1.0), abs=0.06)
    assert acf(x[:, 2], 2 * lag_u) == pytest.approx(math.exp(-2.0), abs=0.06)


def test_dryden_is_seeded_and_scales_with_airspeed():
    a = _series(11, 200, 0.01, 400.0)
    b = _series(11, 200, 0.01, 400.0)
    c = _series(12, 200, 0.01, 400.0)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    # Taylor's hypothesis: the same spatial step (V dt fixed) gives the same sequence at any airspeed.
    np.testing.assert_allclose(
        _series(5, 300, 0.02, 100.0), _series(5, 300, 0.01, 200.0), rtol=1e-12, atol=1e-12
    )


def test_wind_field_adds_gust_to_mean():
    prof = MeanWindProfile((0.0, 1000.0), (4.0, 6.0), (0.0, 2.0))
    turb = DrydenTurbulence(1.0, 1.0, 300.0, 300.0, np.random.default_rng(0))
    wf = WindField(prof, turb)
    wf.step(0.01, 50.0)
    np.testing.assert_allclose(wf(500.0), prof(500.0) + turb.value, rtol=1e-15)
    assert np.allclose(WindField(prof)(500.0), [5.0, 1.0, 0.0])
