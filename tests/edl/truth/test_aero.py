"""Aerodynamic tables (edl.truth.aero) and the "tables" world against a hand-written planar pitch integration.

The independent model: planar 3-DOF flight of a rigid capsule (x, z, vx, vz, theta, theta_dot) in the
vertical plane, integrated by scipy's solve_ivp, with the same tables (CA, CN, Cm about the apex, Cmq) read
through :meth:`AeroConfiguration.coefficients` / :meth:`pitch_damping`, the stack's mass, centre of mass and
transverse inertia summed here from the scenario's masses and inertias and the model's body offsets
(parallel axes), gravity and the exponential atmosphere written out. MuJoCo flies the four welded bodies with
the loads of edl.truth.world; both start from the same state.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from edl.config.scenario import load_scenario
from edl.errors import ScenarioError
from edl.truth.aero import DEFAULT_AERO_FILE, load_aero
from edl.truth.world import World, mat_to_quat

AERO = load_aero()


def _capsule_world(mach: float, altitude_m: float, **env) -> World:
    sc = load_scenario("mars-edl").with_overrides(
        vehicle={"aero_model": "tables"},
        wind={"turbulence": False, "east_mps": [0.0] * 4, "north_mps": [0.0] * 4},
        trajectory={
            "altitude_m": altitude_m,
            "flight_path_angle_deg": 0.0,
            "heading_deg": 90.0,
            "speed_mps": 1.0,
        },
        environment=env,
    )
    return World(sc)


def _stack_mass_properties(world: World) -> tuple[float, float, float]:
    """(mass, z_cg in B, transverse inertia about the cg) of the four bodies from the scenario numbers and
    the model's body offsets (independent of MuJoCo's composite quantities)."""
    sc = world.scenario
    veh, ch = sc.vehicle, sc.parachute
    m = world.model
    z0 = m.body("vehicle").pos[2]
    parts = [
        (veh.lander_mass_kg, veh.lander_inertia_kgm2[0], 0.0),
        (veh.heatshield_mass_kg, veh.heatshield_inertia_kgm2[0], m.body("heatshield").pos[2] - z0),
        (veh.backshell_mass_kg, veh.backshell_inertia_kgm2[0], m.body("backshell").pos[2] - z0),
        # the packed canopy (a "tables" world: inflated only from line stretch), a solid sphere 2/5 m r^2
        (ch.mass_kg, 0.4 * ch.mass_kg * (ch.packed_diameter_m / 2) ** 2, m.body("parachute").pos[2] - z0),
    ]
    mass = sum(p[0] for p in parts)
    zc = sum(p[0] * p[2] for p in parts) / mass
    inertia = sum(p[1] + p[0] * (p[2] - zc) ** 2 for p in parts)
    return mass, zc, inertia


def _start(world: World, mach: float, alpha_deg: float, rate_dps: float) -> None:
    """Velocity east at Mach ``mach``; the nose (-z_B) ``alpha_deg`` above it in the east-up plane, pitching
    up at ``rate_dps``."""
    v = mach * world._speed_of_sound
    a = math.radians(alpha_deg)
    nose = np.array([math.cos(a), 0.0, math.sin(a)])
    z_b = -nose
    y_b = np.array([0.0, 1.0, 0.0])
    x_b = np.cross(y_b, z_b)
    rot = np.column_stack([x_b, y_b, z_b])
    # theta (the nose's elevation) turns east towards up, a rotation about -y_N
    omega_b = rot.T @ np.array([0.0, -math.radians(rate_dps), 0.0])
    world.set_stack_state(world.r_BN_N, [v, 0.0, 0.0], mat_to_quat(rot), omega_b)
    mujoco.mj_forward(world.model, world.data)


def _planar(world: World, mach: float, alpha_deg: float, rate_dps: float, t_end: float, cmq_scale=1.0):
    """solve_ivp of the planar capsule; returns (t, alpha_deg) with alpha = theta - flight-path angle."""
    sc = world.scenario
    env = sc.environment
    conf = AERO.configurations["entry"]
    mass, zc, inertia = _stack_mass_properties(world)
    d_ref = sc.vehicle.aeroshell_diameter_m
    s_ref = math.pi * d_ref**2 / 4
    l_apex = zc - (-2.0)  # apex 2.0 m below the lander's origin (models/vehicle/vehicle.xml aero_apex)
    temp = (
        env.temperature_k
        if env.temperature_k is not None
        else env.gravity_mps2 * env.scale_height_m / env.gas_constant
    )
    a_snd = math.sqrt(env.gamma * env.gas_constant * temp)
    h0 = sc.trajectory.altitude_m

    def rhs(_t, y):
        _, z, vx, vz, th, thd = y
        rho = env.rho0_kgpm3 * math.exp(-(z + env.site_elevation_m) / env.scale_height_m)
        speed = math.hypot(vx, vz)
        gam = math.atan2(vz, vx)
        alpha = th - gam  # signed: nose above the velocity > 0
        ca, cn, cm = conf.coefficients(speed / a_snd, abs(alpha))
        q = 0.5 * rho * speed**2
        # Axial force against the nose, normal force towards the side opposite the velocity's lean.
        sgn = 1.0 if alpha >= 0 else -1.0
        n = np.array([math.cos(th), math.sin(th)])
        perp_toward_v = -sgn * np.array([-math.sin(th), math.cos(th)])
        f = q * s_ref * (-ca * n - cn * perp_toward_v)
        # Moment about the cg, counter-clockwise positive (increasing theta): Cm > 0 increases |alpha|.
        m_apex = q * s_ref * d_ref * cm * sgn
        r = l_apex * n  # apex relative to the cg
        m_arm = r[0] * f[1] - r[1] * f[0]
        m_damp = (
            q * s_ref * d_ref * (d_ref / (2 * speed)) * cmq_scale * conf.pitch_damping(speed / a_snd) * thd
        )
        return [vx, vz, f[0] / mass, f[1] / mass - env.gravity_mps2, thd, (m_apex + m_arm + m_damp) / inertia]

    v0 = mach * a_snd
    y0 = [0.0, h0, v0, 0.0, math.radians(alpha_deg), math.radians(rate_dps)]
    t = np.arange(0.0, t_end, 0.02)
    sol = solve_ivp(rhs, (0.0, t_end), y0, t_eval=t, rtol=1e-9, atol=1e-9, method="DOP853")
    gam = np.arctan2(sol.y[3], sol.y[2])
    return sol.t, np.degrees(sol.y[4] - gam)


def _fly(world: World, t_end: float):
    steps = round(0.02 / world.scenario.sim.physics_step_s)
    t, a = [0.0], [world.angle_of_attack_deg]
    while world.time_s < t_end - 1e-9:
        world.step(steps)
        t.append(world.time_s)
        # signed: nose above the velocity (z component of -z_B above the velocity direction's)
        v = world.v_BN_N
        nose = -world.R_NB[:, 2]
        sgn = 1.0 if (math.atan2(nose[2], nose[0]) - math.atan2(v[2], v[0])) >= 0 else -1.0
        a.append(sgn * world.angle_of_attack_deg)
    return np.array(t), np.array(a)


def _amplitudes(alpha: np.ndarray) -> np.ndarray:
    """|alpha| at each local extremum of alpha (the oscillation's half-cycle peaks)."""
    i = np.flatnonzero(np.diff(np.sign(np.diff(alpha))) != 0) + 1
    return np.abs(alpha[i])


def test_default_tables_load_with_every_configuration():
    assert set(AERO.configurations) == {"entry", "heatshield", "backshell_lander", "lander"}
    entry = AERO.configurations["entry"]
    # Newtonian shape scaled to CA(alpha=0) = 1.55 at Mach 2 (the file's level): L/D at 16 deg ~ 0.25, MSL
    # flew ~0.24 (Schoenenberger et al. 2014); 0.02 for the interpolation between the 15 and 20 deg columns.
    ca, cn, _ = entry.coefficients(2.0, math.radians(16.0))
    a = math.radians(16.0)
    lift = -(cn * math.cos(a) - ca * math.sin(a))
    drag = ca * math.cos(a) + cn * math.sin(a)
    assert lift / drag == pytest.approx(0.25, abs=0.02)
    assert entry.pitch_damping(1.2) == pytest.approx(0.30)  # the table's low-supersonic peak
    assert AERO.parachute.drag_coefficient(1.7) == pytest.approx(0.5467, abs=1e-3)  # between 0.58 and 0.53


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (
            lambda t: t.replace("alpha_deg = [0.0000, 2.0000", "alpha_deg = [0.0000, 0.0000", 1),
            "strictly increasing",
        ),
        (
            lambda t: t.replace("[configurations.heatshield]", "[configurations.heatshieldx]"),
            "unknown configuration",
        ),
        (lambda t: t.replace("fill_constant = 10.0", "fill_constant = nan"), "finite"),
        (
            lambda t: t.replace('moment_reference = "aero_apex"', 'moment_reference = "nose"', 1),
            "moment_reference",
        ),
    ],
)
def test_bad_aero_file_names_table_and_key(tmp_path, edit, match):
    bad = tmp_path / "bad.toml"
    bad.write_text(edit(DEFAULT_AERO_FILE.read_text(encoding="utf-8")), encoding="utf-8")
    with pytest.raises(ScenarioError, match=match):
        load_aero(bad)


def test_released_at_20_deg_at_mach_2_swings_through_trim_as_the_planar_model():
    # Mach 2 at 10 km in level flight, released at 20 deg with no rate. Static stability: the restoring
    # moment swings the stack through trim (0: no cg offset) with the period the planar model gives (~6 s).
    # The table's cmq(Mach 2) = +0.05 (weak dynamic instability) makes the amplitude grow ~3 % a half cycle in
    # this level flight, as in the planar model; a descending entry's rising density damps it (mars-edl).
    # Tolerance 0.2 deg: MuJoCo's soft welds and its 2 ms implicit step against DOP853 over 8 s (measured
    # 0.033 deg; 0.72 deg while the loads' arms were one step stale).
    world = _capsule_world(2.0, 10_000.0)
    _start(world, 2.0, 20.0, 0.0)
    t_w, a_w = _fly(world, 8.0)
    t_p, a_p = _planar(world, 2.0, 20.0, 0.0, 8.0 + 1e-9)
    n = min(len(t_w), len(t_p))
    assert np.max(np.abs(a_w[:n] - a_p[:n])) < 0.2
    crossings = t_w[1:][np.diff(np.sign(a_w)) != 0]
    crossings_p = t_p[1:][np.diff(np.sign(a_p)) != 0]
    # towards trim: through 0 deg a quarter period after release (1.52 s; the period ~6 s), as the planar
    # model within two of its 0.02 s samples
    assert 1.0 < crossings[0] < 2.5 and abs(crossings[0] - crossings_p[0]) <= 0.04
    assert a_w.min() < -15.0  # and out the other side (a restoring moment, not a damper)


def test_mach_1_2_oscillation_grows_as_the_pitch_damping_table_implies():
    # Mach 1.2, alpha 0, an initial pitch rate of 10 deg/s. Air 10x Mars' (rho0 = 0.2, uniform: H = 1e9 m)
    # so that the Cmq = +0.3 growth shows within seconds on this 3.3 t stack (in Mars air it is ~0.5 %/s).
    env = {"rho0_kgpm3": 0.2, "scale_height_m": 1.0e9, "temperature_k": 218.4}  # a = 230.6 m/s as Mars
    world = _capsule_world(1.2, 8_000.0, **env)
    _start(world, 1.2, 0.0, 10.0)
    _, a_w = _fly(world, 10.0)
    _, a_p = _planar(world, 1.2, 0.0, 10.0, 10.0 + 1e-9)
    _, a_0 = _planar(world, 1.2, 0.0, 10.0, 10.0 + 1e-9, cmq_scale=0.0)
    amp_w, amp_p, amp_0 = (_amplitudes(x) for x in (a_w, a_p, a_0))
    growth_p = amp_p[-1] / amp_p[0]
    growth_w = amp_w[-1] / amp_w[0]
    assert growth_p > 1.2  # the table's positive Cmq: the oscillation grows
    assert amp_0[-1] / amp_0[0] < growth_p  # and it is Cmq that grows it
    # MuJoCo follows the planar model: measured growth 2.814 vs 2.805 over 10 s (+0.3 %, the soft welds and
    # the 2 ms step), so 2 %. (With the loads' arms one step stale, World.step before mj_step1 / mj_step2, it
    # was 13 % low: an O(dt) numerical damping this test now catches.)
    assert growth_w == pytest.approx(growth_p, rel=0.02)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["mars-edl", "mars-edl-spin"])
def test_mars_edl_attitude_bars_with_tables(name):
    """Issue 21's bars, from the truth loop (edl.truth.validation.attitude_timeline: World + sequencer +
    truth-side controller, no MOC; to touchdown, ~10-25 s wall here), for mars-edl and its spinning variant.

    Before deploy (t < 7.5 s) MSL flew a few degrees and a few deg/s (Schoenenberger et al. 2014): total angle
    of attack <= 5 deg, transverse rates <= 10 deg/s (measured 1.35 deg, 1.18 deg/s; spinning 1.44, 1.30).
    Under the parachute (deploy to backshell separation: heat shield on, then off) the capsule swings in the
    pendulum / wrist mode: 5-20 deg and <= 40 deg/s (measured 8.5 deg and 32.0 deg/s, the rate peak in the
    opening snatch with the heat shield on, 17.8 deg/s after; spinning 8.2 deg, 27.1 deg/s). The spinning
    variant keeps its 10 deg/s about z_B through every phase (no roll moment; a swivel: the canopy ~0)."""
    from edl.truth.validation import attitude_timeline

    tl = attitude_timeline(load_scenario(name))
    entry = tl.phases["entry"]
    chute = [tl.phases["parachute"], tl.phases["heatshield_off"]]
    assert set(tl.events) >= {
        "parachute_deploy",
        "heatshield_separation",
        "backshell_separation",
        "touchdown",
    }
    assert entry.duration_s > 5.0 and sum(p.duration_s for p in chute) > 60.0
    assert entry.aoa_max_deg <= 5.0 and entry.rate_max_dps <= 10.0
    assert 5.0 <= max(p.aoa_max_deg for p in chute) <= 20.0
    assert max(p.rate_max_dps for p in chute) <= 40.0
    spin = load_scenario(name).trajectory.spin_rate_dps
    for phase in tl.phases.values():
        assert phase.spin_mean_dps == pytest.approx(spin, abs=0.05)
    assert abs(tl.phases["heatshield_off"].canopy_spin_mean_dps) < 0.1
