"""The MuJoCo EDL world: every model compiles and steps warning-free, physics against analytic results."""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

from edl.config.scenario import available_scenarios, load_scenario
from edl.errors import RenderError, WorldError
from edl.terrain.scene import calibration_levels
from edl.truth.world import MODELS_DIR, N_ENGINES, PrescribedDescent, World, quat_to_mat

MODEL_FILES = sorted(p for p in MODELS_DIR.rglob("*.xml"))


def small_terrain():
    # 4 nested analytic levels, 40 km -> 1.5 km, 33 x 33 grid: enough relief to test rays, cheap to build.
    return calibration_levels(n_levels=4, n=33, texture_factor=2)


@pytest.mark.parametrize("path", MODEL_FILES, ids=lambda p: str(p.relative_to(MODELS_DIR)))
def test_every_model_compiles_and_steps_without_warnings(path: Path):
    # Menagerie test/model_test.py style: compile, reset to each keyframe, step, no MuJoCo warning.
    model = mujoco.MjModel.from_xml_path(str(path))
    data = mujoco.MjData(model)
    for key in range(max(model.nkey, 1)):
        if model.nkey:
            mujoco.mj_resetDataKeyframe(model, data, key)
        for _ in range(300):
            mujoco.mj_step(model, data)
        assert all(w.number == 0 for w in data.warning), [
            (mujoco.mjtWarning(i).name, w.number) for i, w in enumerate(data.warning) if w.number
        ]
        assert np.all(np.isfinite(data.qpos))


@pytest.mark.parametrize("name", available_scenarios())
@pytest.mark.parametrize("terrain", [None, "levels"])
def test_every_scenario_world_builds_and_steps(name, terrain):
    world = World(load_scenario(name), small_terrain() if terrain else None)
    world.step(200)  # World.step raises WorldError on any MuJoCo warning
    assert world.time_ns == 200 * world.scenario.sim.physics_step_ns
    assert math.isclose(world.data.time, world.time_s, rel_tol=1e-12)
    assert world.model.opt.gravity[2] == pytest.approx(-3.711)
    assert world.model.cam_fovy[world.camera_id] == pytest.approx(30.0)
    assert tuple(world.model.cam_resolution[world.camera_id]) == (512, 512)


def test_mujoco_warning_becomes_world_error():
    world = World(load_scenario("mars-edl").with_overrides(wind={"turbulence": False}))
    _, _, da = world.aero["vehicle"]
    world.data.qvel[da] = 1e300  # MuJoCo flags the unstable state (mjWARN_BADQVEL / BADQACC) and resets
    with pytest.raises(WorldError, match="MuJoCo warning mjWARN_BAD"):
        world.step()
    turbulent = World(load_scenario("mars-edl"))
    turbulent.data.qvel[da] = np.nan  # mj_step1 flags it before the loads (the gust model needs an airspeed)
    with pytest.raises(WorldError, match="MuJoCo warning mjWARN_BADQVEL"):
        turbulent.step()


def _space(sc_name="mars-edl", **traj):
    """The stack far above the atmosphere: density rho0 exp(-1e6 / 11100) ~ 1e-41, i.e. no drag."""
    sc = load_scenario(sc_name)
    return sc.with_overrides(
        trajectory={"altitude_m": 100_000.0, **traj},
        environment={"rho0_kgpm3": 1e-30},
        wind={"turbulence": False},
        sim={"integrator": "RK4"},
    )


def _system_angular_momentum(world: World) -> np.ndarray:
    """Sum over the free bodies of m (r - r_c) x (v - v_c) + R I R^T omega, in N (independent of MuJoCo)."""
    m, d = world.model, world.data
    ms, rs, vs, ls = [], [], [], []
    for bid, qa, da in world.aero.values():
        rot = quat_to_mat(d.qpos[qa + 3 : qa + 7])
        omega_n = rot @ d.qvel[da + 3 : da + 6]
        ms.append(m.body_mass[bid])
        rs.append(d.qpos[qa : qa + 3].copy())
        vs.append(d.qvel[da : da + 3].copy())
        ls.append(rot @ (m.body_inertia[bid] * (rot.T @ omega_n)))
    ms, rs, vs = np.array(ms), np.array(rs), np.array(vs)
    rc = (ms[:, None] * rs).sum(0) / ms.sum()
    vc = (ms[:, None] * vs).sum(0) / ms.sum()
    return sum(mi * np.cross(r - rc, v - vc) for mi, r, v in zip(ms, rs, vs, strict=True)) + sum(ls)


def test_free_spin_conserves_angular_momentum():
    world = World(_space(spin_rate_dps=60.0))
    # Add a transverse rate so the welded stack nutates (a pure principal-axis spin would be trivial).
    world.set_stack_state(world.r_BN_N, world.v_BN_N, world.q_BN, [0.15, -0.08, math.radians(60.0)])
    mujoco.mj_forward(world.model, world.data)
    l0 = _system_angular_momentum(world)
    mujoco.mj_subtreeVel(world.model, world.data)
    # MuJoCo's own subtree angular momentum of the world body (about the system centre of mass) agrees.
    np.testing.assert_allclose(world.data.subtree_angmom[0], l0, rtol=1e-9, atol=1e-9 * np.linalg.norm(l0))
    q0 = world.q_BN
    world.step(5000)  # 10 s at 2 ms, RK4
    l1 = _system_angular_momentum(world)
    turned = 2 * math.acos(min(1.0, abs(float(q0 @ world.q_BN))))
    assert turned > 1.0  # it really spun (10 s at 60 deg/s = 600 deg, folded to [0, pi])
    # RK4 at 2 ms over 10 s with the welds' internal (equal and opposite) forces: drift far below 1e-6.
    assert np.linalg.norm(l1 - l0) / np.linalg.norm(l0) < 1e-6


def _terminal_world(scale_height_m: float) -> World:
    sc = load_scenario("mars-edl").with_overrides(
        trajectory={"altitude_m": 16_000.0, "speed_mps": 60.0, "flight_path_angle_deg": -90.0},
        environment={"scale_height_m": scale_height_m},
        wind={"turbulence": False, "east_mps": [0, 0, 0, 0], "north_mps": [0, 0, 0, 0]},
    )
    world = World(sc)
    world.deploy_parachute()
    return world


def _analytic_terminal(world: World, rho: float) -> float:
    sc = world.scenario
    mass = world.attached_mass_kg()
    cda = sc.vehicle.cd_aeroshell * sc.vehicle.aeroshell_area_m2 + sc.parachute.cd * sc.parachute.area_m2
    return math.sqrt(2 * mass * sc.environment.gravity_mps2 / (rho * cda))


def test_terminal_velocity_under_parachute_constant_density():
    # Uniform atmosphere (H = 1e12 m: rho = rho0 within 2e-8 over the drop) -> v_t = sqrt(2 m g / (rho CdA)).
    world = _terminal_world(1e12)
    world.step(
        round(70.0 / world.scenario.sim.physics_step_s)
    )  # 70 s ~ 3.7 v_t / g; approach ~ exp(-2 g t / v_t)
    vz = []
    for _ in range(200):  # average 10 s: the elastic tether makes the stack bob by a few 0.1 m/s
        world.step(25)
        vz.append(-world.v_BN_N[2])
    v_t = _analytic_terminal(world, world.scenario.environment.rho0_kgpm3)
    assert 60.0 < v_t < 80.0  # 3300 kg, 242 m^2: ~71 m/s
    assert np.mean(vz) == pytest.approx(v_t, rel=0.02)
    assert np.mean(vz) == pytest.approx(v_t, rel=0.003)  # measured ~1e-4; 0.3 % = the bobbing average


def test_terminal_velocity_in_exponential_atmosphere():
    # In the exponential atmosphere the equilibrium speed falls as the stack descends; quasi-steadily the
    # stack must also decelerate by v^2 / (2 H), so m (g + v^2 / (2 H)) = 1/2 rho CdA v^2, i.e.
    # v = v_eq / sqrt(1 - v_eq^2 / (2 g H)) with v_eq = sqrt(2 m g / (rho CdA)) (a ~4 % effect here).
    world = _terminal_world(11_100.0)
    world.step(round(80.0 / world.scenario.sim.physics_step_s))
    h = world.r_BN_N[2]
    v_eq = _analytic_terminal(world, float(world.atmosphere.density(h)))
    v_qs = v_eq / math.sqrt(1 - v_eq**2 / (2 * 3.711 * 11_100.0))
    vz = []
    for _ in range(40):
        world.step(10)
        vz.append(-world.v_BN_N[2])
    assert np.mean(vz) == pytest.approx(v_qs, rel=0.02)
    assert abs(np.mean(vz) / v_eq - 1) > 0.02  # the naive formula alone would miss by more than the bar


def test_engines_accelerate_the_lander_as_f_over_m():
    world = World(_space())
    world.separate_heatshield()
    world.separate_backshell()
    world.set_thrust(1.0)
    v0 = world.v_BN_N
    world.step(500)  # 1 s
    a = (world.v_BN_N - v0) / 1.0
    sc = world.scenario
    # Thrust along +z_B; the stack starts with z_B = -v direction (flight path -20 deg): compare in B.
    expected_n = world.R_NB[:, 2] * N_ENGINES * sc.vehicle.engine_max_thrust_n / sc.vehicle.lander_mass_kg
    expected_n += np.array([0.0, 0.0, -3.711])
    np.testing.assert_allclose(a, expected_n, rtol=1e-3, atol=1e-3)  # symmetric engines: no net torque
    np.testing.assert_allclose(world.omega_BN_B, 0.0, atol=1e-6)
    np.testing.assert_allclose(world.thrust_n, sc.vehicle.engine_max_thrust_n)


def test_set_lander_mass_matches_a_world_compiled_with_that_mass():
    # Propellant depletion: a world whose lander mass is lowered at run time must accelerate exactly like
    # one compiled with that mass and the inertia scaled alike (MuJoCo's qacc to rounding), under thrust
    # and differential throttles (a torque), spinning. Regression: MuJoCo >= 3 takes the free joint's
    # translational mass from dof_M0, so changing body_mass alone left F/m at the compiled mass.
    sc = _space()
    inertia = np.array(sc.vehicle.lander_inertia_kgm2, dtype=float)
    light = sc.with_overrides(
        vehicle={"lander_mass_kg": 2000.0, "lander_inertia_kgm2": (inertia * 2000.0 / 2400.0).tolist()}
    )
    assert sc.vehicle.lander_mass_kg == 2400.0
    worlds = []
    for scen in (sc, light):
        w = World(scen)
        w.separate_heatshield()
        w.separate_backshell()
        worlds.append(w)
    heavy, ref = worlds
    heavy.set_lander_mass(2000.0)
    for w in (heavy, ref):
        w.data.qvel[w.aero["vehicle"][2] + 3 : w.aero["vehicle"][2] + 6] = [0.2, -0.1, 1.5]
        w.set_thrust(np.linspace(0.3, 0.9, 8))
        mujoco.mj_forward(w.model, w.data)
    np.testing.assert_allclose(heavy.data.qacc, ref.data.qacc, rtol=1e-12, atol=1e-12)
    assert heavy.mass_kg["vehicle"] == 2000.0
    np.testing.assert_allclose(heavy.lander_inertia_B, ref.lander_inertia_B)
    with pytest.raises(ValueError, match=r"expected a mass in \(0, 2400"):
        heavy.set_lander_mass(2500.0)
    with pytest.raises(ValueError, match="set_lander_mass"):
        heavy.set_lander_mass(float("nan"))


def test_set_thrust_validates():
    world = World(load_scenario("mars-edl"))
    with pytest.raises(ValueError, match=r"shape \(3,\).*\(8,\)"):
        world.set_thrust([0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match=r"outside \[0, 1\]"):
        world.set_thrust(1.5)
    world.set_thrust(np.linspace(0, 1, 8))
    np.testing.assert_allclose(world.data.ctrl, np.linspace(0, 1, 8))


def test_prescribed_kinematics_are_consistent():
    prof = PrescribedDescent(load_scenario("seed-fast-descent").trajectory)
    assert prof.duration_s == pytest.approx(55_000 / 7000 * math.log(55_000 / 20))  # tau ln(h0 / h_end)
    s0 = prof.state(0.0)
    assert -s0.v_BN_N[2] == pytest.approx(7000.0)  # the paper's downward speed
    # Finite differences (central, dt = 1e-4 s: error ~ dt^2 * third derivative ~ 1e-6 relative).
    dt = 1e-4
    for t in (0.0 + 2 * dt, 5.0, 30.0):
        a, b, c = prof.state(t - dt), prof.state(t), prof.state(t + dt)
        np.testing.assert_allclose((c.r_BN_N - a.r_BN_N) / (2 * dt), b.v_BN_N, rtol=1e-6)
        np.testing.assert_allclose((c.v_BN_N - a.v_BN_N) / (2 * dt), b.a_BN_N, rtol=1e-6)
        # omega from the attitude's rate: [omega_B x] = R^T dR/dt.
        rd = (quat_to_mat(c.q_BN) - quat_to_mat(a.q_BN)) / (2 * dt)
        w = quat_to_mat(b.q_BN).T @ rd
        np.testing.assert_allclose([w[2, 1], w[0, 2], w[1, 0]], b.omega_BN_B, atol=1e-6)
    assert b.omega_BN_B[2] == pytest.approx(math.radians(45.0), rel=0.01)  # spin dominates


def test_prescribed_world_sensors_follow_the_profile():
    world = World(load_scenario("seed-fast-descent"))
    world.step(1000)  # 2 s
    st = world.prescribed.state(world.time_s)
    np.testing.assert_allclose(world.r_BN_N, st.r_BN_N)
    # MuJoCo placed the mocap body where the profile says.
    np.testing.assert_allclose(world.data.xpos[world.vehicle_id], st.r_BN_N, rtol=1e-12)
    np.testing.assert_allclose(world.gyro(), st.omega_BN_B)
    np.testing.assert_allclose(
        world.accelerometer(), quat_to_mat(st.q_BN).T @ (st.a_BN_N + np.array([0.0, 0.0, 3.711]))
    )


def test_radar_altimeter_and_ground_height_over_terrain():
    sc = load_scenario("seed-fast-descent").with_overrides(
        trajectory={
            "start_altitude_m": 900.0,
            "end_altitude_m": 10.0,
            "coning_deg": 0.0,
            "start_east_m": 350.0,
        }
    )
    levels = small_terrain()
    world = World(sc, levels)
    mujoco.mj_forward(world.model, world.data)
    radar = world.data.site_xpos[world.model.site("radar").id]
    # The vertical ray hits the physical terrain (finest level) at the ground height under the radar site.
    # ground_height is bilinear on the finest grid, MuJoCo's hfield the same grid triangulated: they differ
    # by < curvature * spacing^2 / 8 ~ 0.02 m here (47 m cells, relief 1e-3 of the wavelength).
    expected = radar[2] - world.ground_height(radar[0], radar[1])
    assert world.radar_altitude() == pytest.approx(expected, abs=0.05)
    # MuJoCo's own rangefinder sees the highest of the overlapping LOD levels, not the finest (why
    # World.radar_altitude intersects the physical surface only); the difference is the z-fight, < 2 m.
    raw = float(world.data.sensordata[world.model.sensor("radar_altimeter").adr[0]])
    assert raw <= world.radar_altitude() + 1e-6 and world.radar_altitude() - raw < 2.0
    fine = levels[-1]
    assert world.ground_height(0.0, 0.0) == pytest.approx(float(fine.height_at(0.0, 0.0)))
    assert world.altitude == pytest.approx(world.r_BN_N[2] - world.ground_height(*world.r_BN_N[:2]))


def test_radar_sees_the_heat_shield_before_separation():
    world = World(load_scenario("mars-edl"))
    assert world.radar_altitude() < 2.0  # the heat shield is ~1 m below the radar site
    world.separate_heatshield()
    world.step(2500)  # 5 s: the shield's ballistic coefficient is higher, it falls away
    assert world.radar_altitude() > 100.0


def test_camera_mount_tilt_and_buffer():
    for tilt in (0.0, 25.0):
        sc = load_scenario("seed-fast-descent").with_overrides(
            camera={"mount_tilt_deg": tilt}, trajectory={"coning_deg": 0.0}
        )
        world = World(sc)
        _, r_nc = world.camera_pose()
        boresight = -r_nc[:, 2]
        off_nadir = math.degrees(math.acos(-boresight[2]))
        assert off_nadir == pytest.approx(tilt, abs=1e-6)
    with pytest.raises(RenderError, match=r"1024x1024 px does not fit the offscreen buffer 512x512"):
        world.check_render_size(1024, 1024)
    big = World(load_scenario("seed-fast-descent").with_overrides(camera={"offscreen_width": 1024}))
    assert big.model.vis.global_.offwidth == 1024


@pytest.mark.gl
def test_vehicle_camera_renders_the_terrain():
    from edl.truth.camera import CameraRenderer

    sc = load_scenario("seed-fast-descent").with_overrides(
        trajectory={"start_altitude_m": 5000.0, "coning_deg": 0.0}
    )
    world = World(sc, small_terrain())
    cam = CameraRenderer(world.model, world.terrain_scene, World.CAMERA)
    with cam:
        frame = cam.render(world.data)
    assert frame.rgb.shape == (512, 512, 3)
    # Depth at the image centre = camera height above the ground below (nadir view), within 0.5 %
    # (docs/stack.md measured this agreement for the LOD hfields).
    r_c, _ = world.camera_pose()
    h = r_c[2] - world.ground_height(r_c[0], r_c[1])
    assert float(np.median(frame.depth[250:262, 250:262])) == pytest.approx(h, rel=0.005)
    assert frame.rgb.std() > 5.0  # textured ground, not an empty frame


@pytest.mark.parametrize("xy", [(0.0, 0.0), (300.0, 5000.0)], ids=["finest-level", "coarse-level"])
def test_lander_rests_on_the_physical_terrain_surface(xy):
    # Only the finest level and the coarser levels' sunk variants collide (World._terrain_physics): the
    # lander dropped anywhere comes to rest with its footpads on the ground that ground_height reports.
    sc = load_scenario("mars-edl").with_overrides(wind={"turbulence": False})
    world = World(sc, small_terrain())
    world.deploy_parachute()
    world.separate_heatshield()
    world.separate_backshell()
    gh = world.ground_height(*xy)
    world.set_stack_state([*xy, gh + 3.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    # Move the released parts out of the way (they were placed with the stack).
    for part in ("heatshield", "backshell", "parachute"):
        _, qa, _ = world.aero[part]
        world.data.qpos[qa : qa + 3] += [200.0, 200.0, 50.0]
    world.step(2500)  # 5 s: fall 1.65 m, settle
    assert world.ground_contact()
    physical = set(world._terrain_ray_ids)
    for c in world.data.contact[: world.data.ncon]:
        terrain_geom = c.geom2 if c.geom1 in world.lander_geoms else c.geom1
        assert terrain_geom in physical
    # Footpad bottoms (1.35 m below the centre of mass) on the ground: within 0.1 m (slope of the analytic
    # relief under a 2.4 m leg span, ~1e-2, plus contact penetration of a few mm).
    assert world.altitude - 1.35 == pytest.approx(0.0, abs=0.1)
    np.testing.assert_allclose(world.v_BN_N, 0.0, atol=0.05)
