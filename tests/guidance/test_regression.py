"""Guidance regression suite: closed-loop landings with the navigation filter on simulated sensors.

Each case flies a point-mass lander (truth in ``guidance_truth.fly_closed_loop``): 60 s under the
parachute from 6 km (navigation only; IMU 50 Hz, radar altimeter 10 Hz, MOC landmark fixes 2 Hz with
150 ms latency and per-fix pixel sigma 0.5-1 px), then powered descent with the MPC guidance law from the
navigation estimate to the site origin. The navigation filter starts with a 3 km horizontal error.

Bounds and why:
- MOC-aided landing <= 10 m (the issue's bar): the fixes pin the horizontal state to ~1-3 m by ignition
  (0.5-1 px at 2-6 km with a 30 deg camera is ~1-6 m per fix, 6 per frame, 120 frames), and guidance lands
  on the estimate within centimetres (test_law), so the residual is navigation drift after the last fix.
- IMU-only and IMU + altimeter >= 100 m horizontally: nothing observes the 3 km initial horizontal error.
- The altimeter fixes the vertical channel: <= 3 m vertical miss with it (1 m range noise at 10 Hz),
  while IMU-only drifts by ~0.5 b_a t^2 (b_a ~ 5e-3 m/s^2 = 0.5 mg over ~100 s: ~25 m; no bound asserted).
- A 5 s fix outage across ignition (an avionics-bus or correlator dropout) must still land <= 20 m
  (the issue's bus-off bar, with a longer gap than its 200 ms).

To add a case, append a ``Case`` to ``CASES`` (see docs/guidance.md): a fixed seed, a ``LandingCase``, the
sensor set and the bounds with a comment saying why they hold.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from guidance_truth import LandingCase, fly_closed_loop

from guidance.law import GuidanceConfig, PoweredDescentGuidance

T_MAX_ENGINES = 6 * 3100.0 * np.cos(np.radians(27.0))
VEHICLE = GuidanceConfig(
    m_wet_kg=1905.0, m_dry_kg=1505.0, thrust_min_N=0.3 * T_MAX_ENGINES, thrust_max_N=0.8 * T_MAX_ENGINES,
    isp_s=225.0,
    # the law's defaults before they became the flown ones (edl.config.settings.GuidanceSettings), passed explicitly
    tilt_max_deg=45.0, terminal_height_m=0.0, plan_thrust_fraction=1.0,
)  # fmt: skip


@dataclass(frozen=True)
class Case:
    case: LandingCase
    sensors: str  # "imu", "imu+alt" or "imu+alt+moc"
    max_horizontal_m: float = np.inf
    min_horizontal_m: float = 0.0
    max_vertical_m: float = np.inf
    max_touchdown_speed_mps: float = np.inf


NOMINAL = LandingCase("nominal-3km", seed=1)
CASES = [
    Case(NOMINAL, "imu+alt+moc", max_horizontal_m=10.0, max_vertical_m=3.0, max_touchdown_speed_mps=0.5),
    Case(NOMINAL, "imu+alt", min_horizontal_m=100.0, max_vertical_m=3.0),
    Case(NOMINAL, "imu", min_horizontal_m=100.0),
    Case(
        LandingCase("fix-outage-5s", seed=2, fix_outage_s=(57.0, 62.0), nav_error_m=(-1500.0, 2600.0, 50.0)),
        "imu+alt+moc",
        max_horizontal_m=20.0,
        max_vertical_m=3.0,
        max_touchdown_speed_mps=0.5,
    ),
]


@pytest.mark.parametrize("c", CASES, ids=lambda c: f"{c.case.name}[{c.sensors}]")
def test_landing_within_bounds(c):
    law = PoweredDescentGuidance(VEHICLE)
    res = fly_closed_loop(c.case, c.sensors, law)
    print(
        f"{c.case.name} [{c.sensors}]: horizontal {res.horizontal_error_m:.2f} m, vertical "
        f"{res.vertical_error_m:.2f} m, touchdown {res.touchdown_speed_mps:.2f} m/s, fuel {res.fuel_kg:.1f} kg, "
        f"nav error at ignition {res.nav_error_at_ignition_m:.1f} m, fixes {res.fixes_used} used / "
        f"{res.fixes_rejected} rejected, guidance fallbacks {res.fallbacks}"
    )
    assert c.min_horizontal_m <= res.horizontal_error_m <= c.max_horizontal_m
    assert abs(res.vertical_error_m) <= c.max_vertical_m
    assert res.touchdown_speed_mps <= c.max_touchdown_speed_mps
    if "moc" in c.sensors:
        assert res.fixes_used > 300  # the MOC channel really carried the solution
