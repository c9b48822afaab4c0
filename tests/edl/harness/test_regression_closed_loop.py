"""Closed-loop guidance regression on the mars-edl scenario: fixed seeds, asserted bounds (issue 7 bars).

Segment flown by every case: the embedded scenario mars-edl-terminal (mars-edl from 2.6 km under the parachute,
heat-shield separation at 1 s, backshell separation at 2 km, powered descent from ~1.9 km to touchdown,
~62 s simulated), with the scenario's 3 km initial navigation error ([nav] initial_position_error_m =
(2400, -1800, 0) m, truth minus estimate), winds, IMU errors and the planned bank (down to 20 m).

Bars (never loosened): MOC-aided landing error <= 10 m (the Mars 2020 LVS brought 3.2 km to ~5 m, seed
goal: pinpoint landing); IMU-only >= 100 m (the 3 km error is unobservable without map-relative fixes, so
the lander goes where the estimate says: ~3 km off); a 200 ms bus-off in powered descent still <= 20 m;
the same scenario + seed twice gives identical telemetry bytes.
"""

from __future__ import annotations

import pytest

from edl.config.scenario import load_scenario
from edl.ground.cache import scenario_bank
from edl.mission import run_scenario
from tests.edl.harness.sim_cases import terminal_scenario

SEED = 20260412


@pytest.fixture(scope="module")
def terminal():
    return terminal_scenario()


@pytest.fixture(scope="module")
def bank(terminal):
    return scenario_bank(terminal)  # cached on disk by content hash (first build ~3.5 min, 17 filters)


def test_imu_only_lands_far_from_the_target(terminal):
    s = run_scenario(terminal, seed=SEED, nav_sensors="imu")
    assert s.landed
    # the navigation error is 3 km at the start and nothing observes it: >= 100 m (measured 1670 m: the
    # divert the wrong estimate asks for is beyond the propellant, so the recovery plan stops short of it)
    assert s.landing_error_m >= 100.0
    assert s.fixes_received == 0


def test_moc_aided_lands_within_10_m_and_meets_the_tracking_bars(terminal, bank, tmp_path):
    """The landing bar, and issue 6's tracking bars on this rendered closed-loop descent (nominal sensor
    noise, the vehicle spinning under the parachute, the guided pitch-over), from the telemetry against
    the true pose (edl.harness.report.tracking_summary): lock held in >= 99 % of the frames from first visibility
    down to the bank's lowest height, no gap after the first lock (every hand-off without a gap), LOCK fix
    error median <= 0.5 px and p95 <= 2 px, over the descent and in every height band of the report
    (edl.harness.report.TRACKING_BANDS_M) with at least 10 LOCK fixes. Current figures, in-sample (the nominal flight the 17-filter bank was
    planned on; ``moc-sim run mars-edl-terminal`` writes them to tracking.md): landing 1.26 m at 0.70 m/s,
    982 fixes used; 381 covered frames, lock 99.5 % (the only gap: the 2-frame M-of-N start at 2.5 km),
    LOCK fixes median 0.12 px, p95 0.63 px; per band medians 0.07-0.24 px, p95 0.11-1.06 px."""
    from edl.harness.report import tracking_summary
    from edl.harness.telemetry import read_telemetry

    s = run_scenario(terminal, seed=SEED, nav_sensors="imu+alt+moc", bank=bank, telemetry=tmp_path / "t.h5")
    assert s.landed and s.landing_error_m <= 10.0
    assert s.fixes_used > 0
    # soft: the terminal descent meets the ground at 0.75 m/s; 1.5 m/s is a legged lander's design limit
    # class (before the propellant-depletion and onboard-map fixes this run touched down at 11.8 m/s)
    assert s.touchdown_speed_mps <= 1.5
    tr = tracking_summary(read_telemetry(tmp_path / "t.h5"), min_height_m=terminal.bank["min_altitude_m"])
    assert tr["covered_frames"] > 300
    assert tr["locked"] >= 0.99
    assert tr["handoff_gap_frames"] == 0
    assert tr["median_px"] <= 0.5 and tr["p95_px"] <= 2.0
    banded = [b for b in tr["bands"] if b["fixes"] >= 10]
    assert len(banded) >= 6  # 2.5 km down to 20 m: 2000-4000 ... 20-50 m
    for b in banded:
        assert b["median_px"] <= 0.5 and b["p95_px"] <= 2.0, b


@pytest.mark.slow
def test_bus_off_200_ms_in_powered_descent_still_lands_within_20_m(terminal, bank):
    faults = {"link": {"faults": {"bus_off_windows": [[20_000_000_000, 200_000_000]]}}}
    s = run_scenario(terminal, seed=SEED, overrides=faults, nav_sensors="imu+alt+moc", bank=bank)
    # the bus-off at 20-20.2 s costs ~2 frames of fixes (measured: see docs/sim.md)
    assert s.landed and s.landing_error_m <= 20.0
    assert s.touchdown_speed_mps <= 1.5


def test_same_scenario_and_seed_give_identical_telemetry(terminal, bank, tmp_path):
    """Full chain (render, sensor noise, MOC, CAN, nav, guidance not yet on): the first 4 s of the segment."""
    a = run_scenario(terminal, seed=SEED, bank=bank, telemetry=tmp_path / "a.h5", max_sim_s=4.0)
    b = run_scenario(terminal, seed=SEED, bank=bank, telemetry=tmp_path / "b.h5", max_sim_s=4.0)
    c = run_scenario(terminal, seed=SEED + 1, bank=bank, telemetry=tmp_path / "c.h5", max_sim_s=4.0)
    assert a.telemetry_sha256 == b.telemetry_sha256
    assert a.telemetry_sha256 != c.telemetry_sha256  # the seed reaches the telemetry (winds, IMU, noise)


def test_moc_predicts_landmark_pixels_from_the_hint(terminal, bank):
    """The MOC's pixel prediction (edl.avionics.moc_processor.MocProcessor, edl.ground.plan.project) against the navigation
    filter's own camera model (guidance.nav.PinholeCamera, independent code): equal to 1e-6 px; the gate
    sigma is hypot(sigma_pos f / h, sigma_att f, 1 px); an unknown position sigma means a blind search."""
    import math

    import numpy as np

    from edl.avionics.codec import StateHintFrame
    from edl.harness.loop import Simulation
    from edl.truth.world import quat_to_mat
    from guidance.rotation import quat_exp

    sim = Simulation(terminal, nav_sensors="imu+alt+moc", bank=bank, record_frames=False)
    try:
        proc = sim.processor
        seen = []

        class Spy:  # the device interface MocProcessor reads: bank, process(), last_schedule, last_inputs
            bank = proc.device.bank
            last_schedule = None
            last_inputs = 0

            def process(self, image, hint):
                seen.append(hint)
                return type("R", (), {"fixes": []})()

        proc.device = Spy()
        q = quat_exp(np.array([0.02, -0.03, 2.0]))  # near-nadir camera, spun about the vertical
        alt, east, north = 900.0, -40.0, 65.0
        for sigma in (3.0, math.inf):
            proc.on_state_hint(
                StateHintFrame(0, alt, tuple(q), 0, east_m=east, north_m=north, pos_sigma_m=sigma)
            )
            proc(np.zeros((512, 512), np.float32), 1_000)
        known, blind = seen
        assert blind.predicted_px is None
        cam = sim.nav_config.camera
        r_BN = np.array([east, north, sim.target_N[2] + alt])
        f = sim.intrinsics.f_px
        for lid, uv in known.predicted_px.items():
            ref = cam.project(r_BN, quat_to_mat(q), np.asarray(proc.r_LN_N[lid], dtype=float))
            assert ref is not None
            np.testing.assert_allclose(uv, ref[0], atol=1e-6)
        assert len(known.predicted_px) == len(proc.landmarks)
        # the MOC's altitude is the camera's above the terrain at the site (what the bands are planned in
        # and the virtual camera's zoom needs), not the vehicle's above the target: the camera as the
        # navigation filter's model mounts it, the terrain from the maps
        from edl.truth.camera import terrain_height

        r_CN = r_BN + quat_to_mat(q) @ np.asarray(cam.r_CB_B)
        ground = terrain_height(sim.levels, sim.gd_cfg.target_east_m, sim.gd_cfg.target_north_m)
        expected = math.hypot(3.0 * f / (r_CN[2] - ground), sim.nav_cfg.initial_attitude_sigma_rad * f, 1.0)
        assert known.sigma_px == pytest.approx(expected, rel=1e-12)
        for h in (known, blind):
            assert h.altitude_m == pytest.approx(r_CN[2] - ground, abs=1e-9)
            assert h.ground_height_m == pytest.approx(ground, abs=1e-9)
            assert abs(h.altitude_m - alt) > 0.5  # the footpad depth and the lever arm: 0.85 m here
        # the tracker's attitude-aided prediction gets the camera attitude of the hint (body x mount)
        for h in (known, blind):
            np.testing.assert_allclose(np.asarray(h.camera_R_NC), quat_to_mat(q) @ proc.R_BC, atol=1e-12)
            assert h.focal_px == f
    finally:
        sim.close()


def test_full_mars_edl_descent_imu_only_lands_far_from_the_target():
    # the whole descent (11.5 km -> ground, ~137 s simulated, ~30 s wall: no camera, no MOC). Measured
    # 1722 m off at 17.1 m/s (no altitude sensing: a hard touchdown); IMU + altimeter 1781 m at 0.80 m/s.
    s = run_scenario(load_scenario("mars-edl"), seed=SEED, nav_sensors="imu")
    assert s.landed and s.landing_error_m >= 100.0
    assert s.fixes_received == 0


@pytest.mark.full_descent
def test_full_mars_edl_descent_moc_aided_lands_within_10_m():
    """The issue's bar on the whole scenario: mars-edl from 11.5 km (parachute deploy at 10.3 km, heat shield
    off at 8.1 km, backshell at 2 km), 3 km initial navigation error, the 21-filter virtual-camera bank
    planned on the guided nominal (8 km -> 20 m) over the five-level terrain. Opt in (``-m full_descent``):
    ~6 min to plan the bank, ~2.5 min to fly on 2 cores.

    Current figures, in-sample (the nominal flight the bank was planned on; ``moc-sim run mars-edl``):
    seed 20260412 0.56 m, touchdown 0.71 m/s, lock 99.8 %, LOCK fixes median 0.14 px, p95 0.49 px; seeds 1
    and 2: 0.54 m and 1.21 m. Under dispersions (``moc-sim campaign mars-edl``) the landings scatter far
    wider (docs/campaign.md); this test bounds the nominal only."""
    sc = load_scenario("mars-edl")
    s = run_scenario(sc, seed=SEED, nav_sensors="imu+alt+moc", bank=scenario_bank(sc))
    print(s.format())
    assert s.landed and s.landing_error_m <= 10.0
    assert s.touchdown_speed_mps <= 1.5
    assert s.fixes_used > 0


@pytest.mark.full_descent
def test_full_mars_edl_descent_bus_off_200_ms_in_powered_descent_lands_within_20_m():
    # bus-off at 110-110.2 s (powered descent, ~1.2 km): the navigation coasts on IMU + altimeter for
    # 200 ms and must take the fixes again after the link resynchronises (bound 20 m: twice the landing bar).
    sc = load_scenario("mars-edl")
    faults = {"link": {"faults": {"bus_off_windows": [[110_000_000_000, 200_000_000]]}}}
    s = run_scenario(sc, seed=SEED, overrides=faults, nav_sensors="imu+alt+moc", bank=scenario_bank(sc))
    print(s.format())
    assert s.landed and s.landing_error_m <= 20.0
    assert s.touchdown_speed_mps <= 1.5
