"""Truth models of the navigation sensors: the IMU and the radar altimeter.

- **IMU**: the world gives the true specific force and body rate after every physics step; the sample of
  the interval ``[t_k, t_k+1)`` is their mean over it (an integrating, delta-velocity IMU) plus a turn-on
  bias drawn once (``[nav] accel_bias_sigma_mps2``, ``gyro_bias_sigma_radps``), a bias random walk and
  white noise of the densities ``accel_noise_density`` / ``gyro_noise_density`` (m/s^2/sqrt(Hz),
  rad/s/sqrt(Hz)), all from the scenario's ``rng("imu")``.
- **Radar altimeter**: the world's slant range from the ``radar`` site along -z_B, plus the site's
  :data:`RADAR_BEAM_OFFSET_M` along the beam (the navigation filter measures from the body origin), plus
  N(0, sigma) noise from ``rng("altimeter")``; a range outside ``[min_range, max_range]`` gives no
  measurement.
"""

from __future__ import annotations

import math

import numpy as np

RADAR_BEAM_OFFSET_M = 0.5
"""The radar site sits 0.5 m below the body origin along the beam (-z_B) (models/vehicle/vehicle.xml)."""


class ImuTruth:
    """The IMU's measurement of accumulated truth (module docstring). ``nav``: the ``[nav]`` table."""

    def __init__(self, nav, rng: np.random.Generator, physics_step_ns: int) -> None:
        self.cfg = nav
        self.rng = rng
        self.dt_ns = int(physics_step_ns)
        self.b_a = rng.standard_normal(3) * nav.accel_bias_sigma_mps2
        self.b_g = rng.standard_normal(3) * nav.gyro_bias_sigma_radps

    def sample(self, f_sum: np.ndarray, w_sum: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
        """(specific force m/s^2, body rate rad/s) measured over ``n`` physics steps whose true values sum to
        ``f_sum`` / ``w_sum``; advances the bias random walk."""
        nc, rng = self.cfg, self.rng
        dt = n * self.dt_ns * 1e-9
        f = f_sum / n + self.b_a + rng.standard_normal(3) * nc.accel_noise_density / math.sqrt(dt)
        om = w_sum / n + self.b_g + rng.standard_normal(3) * nc.gyro_noise_density / math.sqrt(dt)
        self.b_a = self.b_a + rng.standard_normal(3) * nc.accel_bias_rw * math.sqrt(dt)
        self.b_g = self.b_g + rng.standard_normal(3) * nc.gyro_bias_rw * math.sqrt(dt)
        return f, om


class RadarAltimeterTruth:
    """The radar's measured range, m (module docstring). ``nav``: the ``[nav]`` table."""

    def __init__(self, nav, rng: np.random.Generator) -> None:
        self.sigma_m = float(nav.altimeter_sigma_m)
        self.min_range_m = float(nav.altimeter_min_range_m)
        self.max_range_m = float(nav.altimeter_max_range_m)
        self.rng = rng

    def measure(self, world) -> float | None:
        """The range along the beam with noise, or None (no ground hit, or outside the radar's range)."""
        rho = world.radar_altitude()
        if not math.isfinite(rho):
            return None
        rho += RADAR_BEAM_OFFSET_M + self.rng.standard_normal() * self.sigma_m
        return rho if self.min_range_m <= rho <= self.max_range_m else None
