"""The "tables" parachute (edl.truth.world + edl.truth.aero): inflation over the fill distance after line
stretch, and the descent rate under the open canopy against an independent 1-D integration."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from edl.config.scenario import load_scenario
from edl.errors import ScenarioError
from edl.truth.aero import load_aero
from edl.truth.world import World

AERO = load_aero()


def _vertical_world(altitude_m: float, speed_mps: float) -> World:
    sc = load_scenario("mars-edl").with_overrides(
        vehicle={"aero_model": "tables"},
        wind={"turbulence": False, "east_mps": [0.0] * 4, "north_mps": [0.0] * 4},
        trajectory={"altitude_m": altitude_m, "flight_path_angle_deg": -90.0, "speed_mps": speed_mps},
    )
    return World(sc)


def test_inflation_starts_at_line_stretch_and_fills_over_n_d0():
    # Vertical descent at 150 m/s: the mortar throws the bag at 40 m/s; the riser pulls only when the
    # canopy has flown out to the trailing distance; the drag area then reaches Cd A0 after n D0 of air
    # distance (n = fill_constant), i.e. after ~n D0 / V seconds.
    world = _vertical_world(7000.0, 150.0)
    world.deploy_parachute()
    while world.line_stretch_time_ns is None:
        world.step()
        assert world.time_s < 5.0, "no line stretch within 5 s"
        if world.line_stretch_time_ns is None:
            assert world.cda["parachute"] == 0.0  # in the bag: no drag
    t_ls = world.time_s
    assert 0.5 < t_ls < 2.0  # ~40 m trailing distance at the 40 m/s mortar speed, less the relative braking
    chute = world.scenario.parachute
    fill = AERO.parachute.fill_constant * chute.diameter_m
    while world.canopy_fill_distance_m < fill:
        world.step()
    t_fill = world.time_s - t_ls
    # n D0 / V with V the canopy's airspeed (~150 m/s falling to ~100 during the fill): 1.4-2.2 s.
    assert fill / 160.0 < t_fill < fill / 90.0
    world.step()
    cd = AERO.parachute.drag_coefficient(world.mach)
    assert math.isclose(world.cda["parachute"], cd * chute.area_m2, rel_tol=0.02)


def test_descent_rate_under_the_parachute_matches_a_1d_integration_within_2_percent():
    # Independent model: m dv/dt = m g - 1/2 rho(h) v^2 CdA(M) (v down), with the mass of everything on
    # the riser (lander + heat shield + backshell + canopy) and the drag of the canopy (Cd(Mach) on pi D0^2/4,
    # density 40 m higher: it trails by the tether length) plus the entry stack's CA(Mach, 0) on the
    # aeroshell. Started from MuJoCo's state 6 s after line stretch (the inflation transient over), 12 s
    # compared (130 -> 103 m/s). 2 %: the bar (measured 0.64 %: the residual swing of stack and canopy).
    world = _vertical_world(7000.0, 150.0)
    world.deploy_parachute()
    while world.line_stretch_time_ns is None or world.time_s < world.line_stretch_time_ns * 1e-9 + 6.0:
        world.step()
    sc = world.scenario
    veh, ch, env = sc.vehicle, sc.parachute, sc.environment
    mass = veh.lander_mass_kg + veh.heatshield_mass_kg + veh.backshell_mass_kg + ch.mass_kg
    a_snd = math.sqrt(env.gamma * env.gas_constant * env.gravity_mps2 * env.scale_height_m)
    entry = AERO.configurations["entry"]

    def rho(h):
        return env.rho0_kgpm3 * math.exp(-(h + env.site_elevation_m) / env.scale_height_m)

    def rhs(_t, y):
        h, v = y  # v > 0 down
        mach = v / a_snd
        drag = (
            0.5
            * v
            * v
            * (
                rho(h + ch.tether_length_m) * AERO.parachute.drag_coefficient(mach) * ch.area_m2
                + rho(h) * entry.coefficients(mach, 0.0)[0] * veh.aeroshell_area_m2
            )
        )
        return [-v, env.gravity_mps2 - drag / mass]

    t0 = world.time_s
    h0, v0 = float(world.r_BN_N[2]), -float(world.v_BN_N[2])
    ts, vs = [], []
    while world.time_s < t0 + 12.0:
        world.step(50)
        ts.append(world.time_s - t0)
        vs.append(-float(world.v_BN_N[2]))
    sol = solve_ivp(rhs, (0.0, ts[-1]), [h0, v0], t_eval=ts, rtol=1e-9, atol=1e-9)
    rel = np.abs(np.array(vs) - sol.y[1]) / sol.y[1]
    assert rel.max() < 0.02, rel.max()


def _spin_flight(t_end_s: float, **parachute):
    """mars-edl-spin (10 deg/s about z_B from t = 0) flown on truth to ``t_end_s``; rows (t, phase, lander
    axial rate, canopy axial rate) in deg/s every 0.02 s."""
    from edl.truth.phases import EdlSequencer

    sc = load_scenario("mars-edl-spin").with_overrides(
        wind={"turbulence": False}, parachute=parachute
    )  # fmt: skip
    world = World(sc)
    seq = EdlSequencer(world, sc.phases)
    da = world.aero["parachute"][2]
    rows = []
    while world.time_s < t_end_s:
        world.step(10)
        seq.update()
        rows.append((world.time_s, seq.phase.value, math.degrees(world.omega_BN_B[2]),
                     math.degrees(float(world.data.qvel[da + 5]))))  # fmt: skip
    return world, rows


def test_a_swivel_keeps_the_canopy_from_the_capsule_spin():
    # With a swivel the riser carries no torsion and no aerodynamic roll moment acts (axisymmetric tables,
    # none on the canopy): the capsule keeps its 10 deg/s; the canopy's packed spin is lost at opening by the
    # inertia ratio (solid sphere of 0.8 m against the 21.5 m shell: 1/1083).
    world, rows = _spin_flight(25.0)
    chute = [r for r in rows if r[1] == "parachute" and r[0] > world.line_stretch_time_ns * 1e-9 + 0.1]
    assert len(chute) > 500
    assert max(abs(r[2] - 10.0) for r in rows) < 0.1
    assert max(abs(r[3]) for r in chute) < 0.1  # 10 deg/s / 1083 = 0.009 deg/s + the pendulum's coupling


def test_without_a_swivel_capsule_and_canopy_share_the_spin_by_angular_momentum():
    # No swivel: the bridle's torsion stiffness couples the canopy (opened with ~no spin) to the spinning
    # capsule; no roll moment acts on either, so their axial angular momentum is shared:
    # omega = I_capsule omega_0 / (I_capsule + I_canopy), the inertias summed here from the scenario
    # (lander + heat shield + backshell about z_B; the canopy a thin shell 2/3 m r^2). 5 %: the pendulum
    # motion and the torsion mode's residual oscillation (damping ratio 0.05) over the averaging window.
    sc = load_scenario("mars-edl-spin")
    veh, ch = sc.vehicle, sc.parachute
    i_capsule = veh.lander_inertia_kgm2[2] + veh.heatshield_inertia_kgm2[2] + veh.backshell_inertia_kgm2[2]
    i_canopy = 2.0 / 3.0 * ch.mass_kg * (ch.diameter_m / 2) ** 2
    expected = sc.trajectory.spin_rate_dps * i_capsule / (i_capsule + i_canopy)  # 6.10 deg/s
    world, rows = _spin_flight(26.0, swivel=False)
    late = np.array([(r[2], r[3]) for r in rows if 18.0 <= r[0] <= 26.0 and r[1] == "parachute"])
    assert len(late) > 300
    lander, canopy = late.mean(axis=0)
    assert lander == pytest.approx(expected, rel=0.05)
    assert canopy == pytest.approx(expected, rel=0.05)
    assert abs(world.riser_twist_rad) < math.radians(30.0)  # a stiff bridle: a small twist carries it


def test_area_oscillation_is_supersonic_at_the_strouhal_frequency_and_off_subsonic():
    # The drag area over Cd(Mach) A0 after full inflation (Mach from the state after the step, the load's
    # from the state before it): 1 + a(M) sin(phase); a = area_oscillation from
    # Mach 1, zero below Mach 0.8; the oscillation's frequency St V / D0, checked by counting the ratio's
    # mean crossings over the supersonic window against the integral of St V / D0 dt.
    sc = load_scenario("mars-edl").with_overrides(
        vehicle={"aero_model": "tables"}, parachute={"area_oscillation": 0.15}, wind={"turbulence": False}
    )
    from edl.truth.phases import EdlSequencer

    world = World(sc)
    seq = EdlSequencer(world, sc.phases)
    ch, pa = sc.parachute, world.aero_tables.parachute
    rows = []
    while world.time_s < 24.0:
        world.step(5)
        seq.update()
        if (
            world.line_stretch_time_ns is None
            or world.canopy_fill_distance_m < pa.fill_constant * ch.diameter_m
        ):
            continue
        _, _, da = world.aero["parachute"]
        v = world.data.qvel[da : da + 3] - np.array(
            world._wind_at(float(world.data.qpos[world.aero["parachute"][1] + 2]))
        )
        speed = float(np.linalg.norm(v))
        mach = speed / world._speed_of_sound
        rows.append(
            (world.time_s, mach, speed, world.cda["parachute"] / (pa.drag_coefficient(mach) * ch.area_m2))
        )
    a = np.array(rows)
    sup = a[a[:, 1] >= 1.0]
    sub = a[a[:, 1] <= 0.8]
    assert len(sup) > 200 and len(sub) > 200
    assert sup[:, 3].max() == pytest.approx(1.15, abs=0.005) and sup[:, 3].min() == pytest.approx(
        0.85, abs=0.005
    )
    # steady subsonic: the ratio is 1 up to Cd(Mach) moving within the sampling step (measured 1.3e-5)
    np.testing.assert_allclose(sub[:, 3], 1.0, atol=1e-4)
    cycles_expected = float(
        np.sum(ch.area_oscillation_strouhal * sup[:-1, 2] / ch.diameter_m * np.diff(sup[:, 0]))
    )
    crossings = int(np.sum(np.diff(np.sign(sup[:, 3] - 1.0)) != 0))
    assert crossings / 2.0 == pytest.approx(cycles_expected, abs=0.5)


def test_a_segment_can_start_under_the_open_canopy():
    # [trajectory] canopy_open: the canopy trails the stack with the riser just taut and its full drag area
    # from the first step (Cd(Mach) A0), the sequencer in its parachute phase from t = 0, and the riser pulls
    # the stack: after 0.2 s its aerodynamic deceleration along the path (a . u + g u_z) within 3 % of
    # (canopy drag + stack drag) / mass computed here from the tables (the canopy moving with the stack: a
    # quasi-steady pull; measured 1 %, the rest the canopy's own inertia and the stack's swing).
    from edl.truth.phases import EdlSequencer, Phase

    sc = load_scenario("mars-edl-terminal").with_overrides(
        vehicle={"aero_model": "tables"}, trajectory={"canopy_open": True}, wind={"turbulence": False}
    )
    world = World(sc)
    seq = EdlSequencer(world, sc.phases)
    ch = sc.parachute
    assert (
        seq.phase is Phase.PARACHUTE
        and seq.events[0].name == "parachute_deploy"
        and seq.events[0].time_ns == 0
    )
    riser = float(world.data.ten_length[world._tether_id])
    assert riser == pytest.approx(ch.tether_length_m - ch.line_length_m, abs=1e-6)
    world.step(1)
    mach = world.mach
    assert world.cda["parachute"] == pytest.approx(
        AERO.parachute.drag_coefficient(mach) * ch.area_m2, rel=1e-3
    )
    world.step(99)  # 0.2 s: the soft riser constraint loaded (quasi-steady), then 20 ms of deceleration
    seq.update()
    v0 = world.v_BN_N.copy()
    mach = world.mach
    world.step(10)
    dt = 10 * sc.sim.physics_step_s
    accel = (world.v_BN_N - v0) / dt
    v_rel = v0 - world.wind_N
    u = v_rel / np.linalg.norm(v_rel)
    rho = world.atmosphere.density_scalar(world.r_BN_N[2])
    q = 0.5 * rho * float(v_rel @ v_rel)
    entry = AERO.configurations["entry"]
    ca, _, _ = entry.coefficients(mach, 0.0)
    mass = world.attached_mass_kg() + ch.mass_kg
    drag = q * (world.cda["parachute"] + ca * sc.vehicle.aeroshell_area_m2)
    # the aerodynamic part (gravity removed: near terminal speed the two nearly cancel)
    assert float(accel @ u) + sc.environment.gravity_mps2 * u[2] == pytest.approx(-drag / mass, rel=0.03)


@pytest.mark.parametrize("key", [{"swivel": False}, {"area_oscillation": 0.1}, {"canopy_open": True}])
def test_canopy_dynamics_keys_are_refused_on_drag_only(key):
    section = "trajectory" if "canopy_open" in key else "parachute"
    sc = load_scenario("mars-edl").with_overrides(vehicle={"aero_model": "drag_only"}, **{section: key})
    with pytest.raises(
        ScenarioError, match=r'needs the canopy dynamics of \[vehicle\] aero_model = "tables"'
    ):
        World(sc)
