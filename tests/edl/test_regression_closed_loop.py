"""Closed-loop guidance regression on the mars-edl scenario: fixed seeds, asserted bounds (issue 7 bars).

Segment flown by every case: the embedded scenario mars-edl-terminal (mars-edl from 2.6 km under the parachute,
heat-shield separation at 1 s, backshell separation at 2 km, powered descent from ~1.9 km to touchdown,
~55 s simulated), with the scenario's 3 km initial navigation error ([nav] initial_position_error_m =
(2400, -1800, 0) m, truth minus estimate), winds, IMU errors and the planned bank (down to 80 m).

Bars (never loosened): MOC-aided landing error <= 10 m (the Mars 2020 LVS brought 3.2 km to ~5 m, seed
goal: pinpoint landing); IMU-only >= 100 m (the 3 km error is unobservable without map-relative fixes, so
the lander goes where the estimate says: ~3 km off); a 200 ms bus-off in powered descent still <= 20 m;
the same scenario + seed twice gives identical telemetry bytes.
"""

from __future__ import annotations

import pytest

from edl.sim import run_scenario, scenario_bank
from tests.edl.sim_cases import terminal_scenario

SEED = 20260412


@pytest.fixture(scope="module")
def terminal():
    return terminal_scenario()


@pytest.fixture(scope="module")
def bank(terminal):
    return scenario_bank(terminal)  # cached on disk by content hash (first build ~2.5 min)


def test_imu_only_lands_far_from_the_target(terminal):
    s = run_scenario(terminal, seed=SEED, nav_sensors="imu")
    assert s.landed
    # the navigation error is 3 km at the start and nothing observes it: >= 100 m (measured 2927 m)
    assert s.landing_error_m >= 100.0
    assert s.fixes_received == 0


def test_moc_aided_lands_within_10_m(terminal, bank):
    s = run_scenario(terminal, seed=SEED, nav_sensors="imu+alt+moc", bank=bank)
    # measured: 2.57 m, 135 fixes used, MOC lock 53.9 % of frames (touchdown 11.8 m/s: see docs/sim.md)
    assert s.landed and s.landing_error_m <= 10.0
    assert s.fixes_used > 0


@pytest.mark.slow
def test_bus_off_200_ms_in_powered_descent_still_lands_within_20_m(terminal, bank):
    faults = {"link": {"faults": {"bus_off_windows": [[20_000_000_000, 200_000_000]]}}}
    s = run_scenario(terminal, seed=SEED, overrides=faults, nav_sensors="imu+alt+moc", bank=bank)
    # measured: 2.53 m (the bus-off at 20-20.2 s costs ~2 frames of fixes; touchdown 11.8 m/s, docs/sim.md)
    assert s.landed and s.landing_error_m <= 20.0


def test_same_scenario_and_seed_give_identical_telemetry(terminal, bank, tmp_path):
    """Full chain (render, sensor noise, MOC, CAN, nav, guidance not yet on): the first 4 s of the segment."""
    a = run_scenario(terminal, seed=SEED, bank=bank, telemetry=tmp_path / "a.h5", max_sim_s=4.0)
    b = run_scenario(terminal, seed=SEED, bank=bank, telemetry=tmp_path / "b.h5", max_sim_s=4.0)
    c = run_scenario(terminal, seed=SEED + 1, bank=bank, telemetry=tmp_path / "c.h5", max_sim_s=4.0)
    assert a.telemetry_sha256 == b.telemetry_sha256
    assert a.telemetry_sha256 != c.telemetry_sha256  # the seed reaches the telemetry (winds, IMU, noise)
