"""EDL sequencing on simulated state and the mars-edl altitude-time profile against MSL anchors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from edl.config.scenario import load_scenario
from edl.truth.phases import EdlSequencer, Phase, TruthDescentController, advance, fly
from edl.truth.world import World


@pytest.fixture(scope="module")
def mars_edl_flight():
    """The full physics descent of mars-edl with the truth-side descent controller (~10 s wall here)."""
    sc = load_scenario("mars-edl")
    world = World(sc)
    seq = EdlSequencer(world, sc.phases)
    log = fly(world, seq, TruthDescentController(world, sc.phases))
    return world, seq, log


def test_event_sequence_and_msl_anchors(mars_edl_flight):
    world, seq, log = mars_edl_flight
    assert [e.name for e in seq.events] == [
        "parachute_deploy",
        "heatshield_separation",
        "backshell_separation",
        "powered_descent",
        "touchdown",
    ]
    deploy = seq.event("parachute_deploy")
    # MSL / Mars 2020: deploy at ~10 km, Mach ~1.7. The trigger is Mach; the altitude is the outcome.
    assert deploy.mach == pytest.approx(1.7, abs=0.005)  # Mach changes ~4e-5 per 2 ms step
    assert 9_000.0 <= deploy.altitude_m <= 11_000.0
    # Airspeed = 1.7 a = 392 m/s: the ground velocity minus the mean wind there (the gusts, sigma 2 m/s,
    # make the rest: 1 %). The ~15 m/s tail wind makes the ground speed ~405 m/s.
    v_air = np.array(deploy.velocity_N) - world.wind.mean(deploy.altitude_m)
    assert np.linalg.norm(v_air) == pytest.approx(1.7 * world.atmosphere.speed_of_sound, rel=0.01)
    heat = seq.event("heatshield_separation")
    # ~20 s after deploy (MSL ~24 s), subsonic.
    assert 20.0 <= heat.time_s - deploy.time_s <= 30.0 and heat.mach <= 0.8
    back = seq.event("backshell_separation")
    assert 1_990.0 <= back.altitude_m <= 2_000.0  # trigger at 2 km; ~80 m/s * 2 ms resolution
    td = seq.event("touchdown")
    v_td = seq.touchdown_velocity_N
    # Touchdown after commanded powered descent: vertical <= 1 m/s (issue bar), horizontal nulled too.
    assert -1.0 <= v_td[2] < 0.0
    assert math.hypot(v_td[0], v_td[1]) < 1.0
    # Deploy to touchdown: MSL took ~170 s from a lower-drag entry; this stack needs 100-250 s.
    assert 100.0 <= td.time_s - deploy.time_s <= 250.0
    assert np.all(np.diff(log.altitude_m) <= 0.5)  # the lander never climbs (0.5 m: touchdown bounce)
    # Scenario design, not physics: the start offset (-10.00 km E, -0.42 km N) was chosen so that this
    # the paper's descent (winds included) ends over the terrain's finest levels, near the site (~1 m here).
    assert np.hypot(*world.r_BN_N[:2]) < 100.0
    # and the controller's position loop (k_p = k_h^2 / 4) steers onto the target in powered descent
    # (measured 0.34 m with the aero tables, 0.21 m drag_only; without the loop this seed ended ~70 m off on
    # the terminal segment)
    assert np.hypot(*world.r_BN_N[:2]) < 2.0


def test_parachute_descent_is_near_terminal_at_backshell_separation(mars_edl_flight):
    world, seq, _ = mars_edl_flight
    back = seq.event("backshell_separation")
    sc = world.scenario
    mass = sc.vehicle.lander_mass_kg + sc.vehicle.backshell_mass_kg + sc.parachute.mass_kg
    cda = sc.parachute.cd * sc.parachute.area_m2 + sc.vehicle.cd_backshell * sc.vehicle.aeroshell_area_m2
    rho = float(world.atmosphere.density(back.altitude_m))
    v_eq = math.sqrt(2 * mass * 3.711 / (rho * cda))
    v_qs = v_eq / math.sqrt(1 - v_eq**2 / (2 * 3.711 * 11_100.0))  # quasi-steady, see test_world
    # Within 5 %: the vertical gusts (sigma 1 m/s) and the swing under the canopy move it by a few %.
    assert -back.velocity_N[2] == pytest.approx(v_qs, rel=0.05)


def _powered_from(altitude_m: float, controlled: bool):
    sc = load_scenario("mars-edl").with_overrides(
        trajectory={"altitude_m": altitude_m, "speed_mps": 60.0, "flight_path_angle_deg": -90.0}
    )
    world = World(sc)
    world.deploy_parachute()
    world.separate_heatshield()
    world.separate_backshell()
    seq = EdlSequencer(world, sc.phases)
    seq.phase = Phase.POWERED_DESCENT  # start the sequencer at powered descent (lander alone)
    ctl = TruthDescentController(world, sc.phases) if controlled else None
    fly(world, seq, ctl, max_time_s=120.0)
    return seq


def test_touchdown_speed_is_the_controllers_doing():
    on = _powered_from(600.0, controlled=True)
    off = _powered_from(600.0, controlled=False)
    assert on.phase is Phase.TOUCHDOWN and off.phase is Phase.TOUCHDOWN
    assert -1.0 <= on.touchdown_velocity_N[2] < 0.0
    # Engines off: ballistic from 60 m/s at 600 m with little drag: sqrt(60^2 + 2 g 600) ~ 89 m/s.
    assert -off.touchdown_velocity_N[2] > 60.0


def test_deploy_triggers_on_the_configured_mach():
    sc = load_scenario("mars-edl")
    sc = sc.with_overrides(phases={**sc.phases.model_dump(), "deploy_mach": 1.5})
    world = World(sc)
    seq = EdlSequencer(world, sc.phases)
    while seq.phase is Phase.ENTRY and world.time_s < 60.0:
        advance(world, seq, None, 50)
    ev = seq.event("parachute_deploy")
    assert ev is not None and ev.mach == pytest.approx(1.5, abs=0.005)
    assert ev.altitude_m < 10_000.0  # slower deploy happens later, lower


def test_prescribed_profile_ends_at_its_duration():
    sc = load_scenario("seed-fast-descent").with_overrides(sim={"physics_step_ns": 10_000_000})
    world = World(sc)
    seq = EdlSequencer(world, sc.phases)
    assert seq.phase is Phase.PRESCRIBED
    fly(world, seq, None, log_every_s=5.0)
    end = seq.event("end_of_profile")
    assert end.time_s == pytest.approx(world.prescribed.duration_s, abs=0.01)
    assert world.r_BN_N[2] == pytest.approx(20.0, rel=0.01)  # end_altitude_m
    with pytest.raises(Exception, match="prescribed"):
        world.deploy_parachute()
