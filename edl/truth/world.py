"""The MuJoCo EDL world: vehicle stack, parachute, terrain, camera and sensors, with Mars drag and winds.

:class:`World` assembles the MJCF from the scene template ``models/edl/scene.xml`` (vehicle + parachute +
tether) through ``mujoco.MjSpec``, applies the scenario (masses, inertias, engines, tether, camera
fovy/resolution/mount tilt, offscreen buffer, integrator, physics step), replaces the template's ground by the
terrain (a flat plane, the terrain levels as hfields, or an MJCF fragment from ``edl.terrain.scene``) and
compiles it. Like dm_control's ``Physics`` it exposes domain accessors instead of raw arrays.

Frames and conventions
    N: site frame, the landing site's local east-north-up plane; MuJoCo's world frame *is* N (z up, datum at
    z = 0). B: the lander body "vehicle" (origin at its centre of mass, +z_B aft along the symmetry axis, the
    heat shield at -z_B). ``q_BN`` is scalar-first (w, x, y, z); its rotation matrix R(q_BN) = [NB] maps
    B components to N components (MuJoCo's ``xquat``; the same numbers as Basilisk's beta_BN, whose DCM
    [BN] = R^T). Time is an integer number of nanoseconds (``time_ns``); MuJoCo's float ``data.time`` is only
    a mirror.

Loads, applied on every physics step through ``data.xfrc_applied`` on the current kinematics (:meth:`World.step`:
mj_step1, the loads, mj_step2; RK4, which has no split: mj_kinematics, the loads, mj_step); two models
([vehicle] aero_model)
    ``"tables"`` (default): the axisymmetric force, pitching moment and pitch damping of the flying
    configuration (edl.truth.aero: entry stack, free heat shield, backshell + lander, lander) about its moment
    reference site, moved to the composite centre of mass of the welded bodies and split over them by mass
    (force) and inertia share (moment, :meth:`World._load_assembly`); the canopy + lines as one body hinged at
    the confluence (``line_length_m`` ahead of its centre of pressure), packed (a small solid sphere) until
    line stretch, then the inflated shell (angular momentum kept), no drag until line stretch, then Cd(Mach)
    on an area growing over the fill distance ``fill_constant * D0`` (optionally breathing supersonic,
    ``area_oscillation``), plus its own static moment and damping; the riser (tendon) is slack while the
    lines pay out; with ``swivel`` (default) it carries no torsion, without it the bridle's geometric
    torsion stiffness couples canopy and capsule spin (:meth:`World._riser_torsion`). After backshell
    separation the backshell on the parachute gets drag only (cd_backshell). ``[trajectory] canopy_open``
    starts a segment under the inflated canopy (:meth:`World._start_under_canopy`).
    ``"drag_only"``, at each aero body's centre of mass:
    Drag ``-1/2 rho |v - w| (v - w) CdA`` per body with the wind-relative velocity (edl.truth.environment): while
    stacked, the aeroshell's drag sits on the heat-shield body; after heat-shield separation the backshell
    carries the backshell+lander drag and the free heat shield its own; after backshell separation the lander
    its own. The parachute's drag area grows as (t / t_inflation)^2 after deployment (diameter linear in
    time) up to Cd * pi D^2 / 4. No aerodynamic moments: drag acts at the centre of mass, the stack is
    attitude-neutral in the air; its attitude under the parachute comes from the tether pulling at the
    backshell bridle.
    Gravity is MuJoCo's (uniform Mars g). Propellant depletion: the runner (edl.harness.loop) lowers the
    lander's mass as the engines burn (:meth:`World.set_lander_mass`, inertia scaled with the mass: the
    propellant is taken as distributed like the vehicle, centre of mass fixed); MSL burned ~390 kg over
    powered descent.

Prescribed motion (``trajectory.mode = "prescribed"``, the paper's run)
    The vehicle body becomes a MuJoCo mocap body driven by :class:`PrescribedDescent`; the separable parts,
    the parachute and the tether are removed. MuJoCo's IMU sensors do not see mocap motion, so in this mode
    :meth:`World.accelerometer` and :meth:`World.gyro` return the profile's analytic specific force and
    angular rate.

MuJoCo warnings (mjData.warning counters) raised during a step become :class:`edl.errors.WorldError`, as do
compile errors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

import models
from edl.config.scenario import PrescribedTrajectory, Scenario
from edl.errors import MocSimError, RenderError, ScenarioError, WorldError
from edl.truth.aero import AeroDatabase, axisymmetric_load, load_aero
from edl.truth.environment import (
    Atmosphere,
    DrydenTurbulence,
    MeanWindProfile,
    WindField,
)

MODELS_DIR = Path(models.__file__).resolve().parent
SCENE_TEMPLATE = MODELS_DIR / "edl" / "scene.xml"
CAMERA_NAME = "nav_camera"
N_ENGINES = 8
FOOTPAD_DEPTH_M = 1.35
"""Distance from the lander's centre of mass to the bottom of its footpads along -z_B (1.2 + 0.15), m."""
AERO_BODIES = ("vehicle", "heatshield", "backshell", "parachute")
CONFIG_BODIES = {
    "entry": ("vehicle", "heatshield", "backshell", "parachute"),
    "heatshield": ("heatshield",),
    "backshell_lander": ("vehicle", "backshell"),
    "lander": ("vehicle",),
}
"""The bodies of each aero configuration (edl.truth.aero.CONFIGURATIONS); the parachute only while packed."""


# --------------------------------------------------------------------------------------------- rotations
def quat_axis_angle(axis, angle_rad: float) -> np.ndarray:
    """Scalar-first quaternion of a rotation by ``angle_rad`` about unit ``axis``."""
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    return np.concatenate([[math.cos(angle_rad / 2)], math.sin(angle_rad / 2) * axis])


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of scalar-first quaternion ``q`` (maps the rotated frame's components to the base's)."""
    out = np.zeros(9)
    mujoco.mju_quat2Mat(out, np.asarray(q, dtype=np.float64) / np.linalg.norm(q))
    return out.reshape(3, 3)


def mat_to_quat(r: np.ndarray) -> np.ndarray:
    out = np.zeros(4)
    mujoco.mju_mat2Quat(out, np.ascontiguousarray(r, dtype=np.float64).reshape(9))
    return out


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


# ---------------------------------------------------------------------------------------- prescribed motion
@dataclass(frozen=True)
class PrescribedState:
    """Kinematic state of the prescribed vehicle at one time (N frame, SI)."""

    r_BN_N: np.ndarray
    v_BN_N: np.ndarray
    a_BN_N: np.ndarray
    q_BN: np.ndarray
    omega_BN_B: np.ndarray


class PrescribedDescent:
    """The paper's fast spinning descent as an analytic motion (mocap), see PrescribedTrajectory.

    Position: ``r(t) = r0 * exp(-t / tau)`` for all three components (altitude and horizontal offset),
    ``tau = h0 / v0``, so the initial downward speed is ``v0`` and the relative descent rate hdot / h = -1/tau
    is constant: the ground's image scale grows by the same factor every frame. It ends when h reaches
    ``end_altitude_m`` (``duration_s = tau ln(h0 / h_end)``: 62 s for 55 km -> 20 m at 7 km/s).

    Attitude: ``R(t) = Rz(psi) Rx(theta) Rz(phi - psi)`` with coning angle theta, coning phase
    psi = Omega_c t and spin phase phi = omega_s t: the body axis z_B (boresight along -z_B) cones at
    theta around the vertical while the body spins at omega_s about it. Angular velocity (exact):
    ``omega_N = psi_dot e_z + Rz(psi) Rx(theta) e_z (phi_dot - psi_dot)``, ``omega_B = R^T omega_N``.
    Orientation: z_B points up (heat shield down), so the camera looks at the ground.
    """

    def __init__(self, traj: PrescribedTrajectory) -> None:
        self.traj = traj
        self.r0 = np.array([traj.start_east_m, traj.start_north_m, traj.start_altitude_m])
        self.tau = traj.start_altitude_m / traj.initial_descent_speed_mps
        self.duration_s = self.tau * math.log(traj.start_altitude_m / traj.end_altitude_m)
        self.theta = math.radians(traj.coning_deg)
        self.spin = math.radians(traj.spin_rate_dps)
        self.cone_rate = math.radians(traj.coning_rate_dps)

    def state(self, t_s: float) -> PrescribedState:
        e = math.exp(-t_s / self.tau)
        r = self.r0 * e
        v = -r / self.tau
        a = r / self.tau**2
        psi = self.cone_rate * t_s
        phi = self.spin * t_s
        rz_psi_rx = _rot_z(psi) @ _rot_x(self.theta)
        rot = rz_psi_rx @ _rot_z(phi - psi)
        omega_n = np.array([0.0, 0.0, self.cone_rate]) + rz_psi_rx[:, 2] * (self.spin - self.cone_rate)
        return PrescribedState(r, v, a, mat_to_quat(rot), rot.T @ omega_n)


# ----------------------------------------------------------------------------------------------- terrain
def _splice_terrain(xml: str, scene) -> str:
    """Insert a TerrainScene's ``<asset>`` and ``<worldbody>`` fragments into a full MJCF document."""
    i = xml.index("<worldbody>") + len("<worldbody>")
    xml = xml[:i] + "\n" + scene.worldbody_xml + "\n" + xml[i:]
    if "<asset>" in xml:
        j = xml.index("<asset>") + len("<asset>")
        return xml[:j] + "\n" + scene.asset_xml + "\n" + xml[j:]
    return xml.replace("<worldbody>", "<asset>\n" + scene.asset_xml + "\n</asset>\n<worldbody>", 1)


# ------------------------------------------------------------------------------------------------- world
class World:
    """The EDL world of one scenario (see module docstring).

    Args:
        scenario: validated scenario (edl.config.scenario.load_scenario).
        terrain: None for a flat ground plane at the datum (z = 0); a nested TerrainLevel list (coarsest
            first), turned into hfields by ``edl.terrain.scene.terrain_mjcf`` (with a backdrop); or a ready
            ``edl.terrain.scene.TerrainScene``. The scene is kept as ``world.terrain_scene`` for
            ``edl.truth.camera.CameraRenderer(world.model, world.terrain_scene, world.CAMERA)``.
    """

    CAMERA = CAMERA_NAME

    def __init__(self, scenario: Scenario, terrain=None) -> None:
        self.scenario = scenario
        self.terrain_scene = None
        if terrain is not None:
            from edl.terrain.scene import Backdrop, TerrainScene, terrain_mjcf

            self.terrain_scene = (
                terrain
                if isinstance(terrain, TerrainScene)
                else terrain_mjcf(list(terrain), backdrop=Backdrop())
            )
        # finest first, for ground_height
        self.levels = (
            sorted(self.terrain_scene.levels, key=lambda lv: lv.spacing_m) if self.terrain_scene else []
        )
        self.prescribed = (
            PrescribedDescent(scenario.trajectory) if scenario.trajectory.mode == "prescribed" else None
        )
        self.aero_tables: AeroDatabase | None = None
        if scenario.vehicle.aero_model == "tables" and self.prescribed is None:
            self.aero_tables = _load_scenario_aero(scenario)
        elif self.prescribed is None:
            _check_drag_only_parachute(scenario)
        env = scenario.environment
        self.gravity = env.gravity_mps2
        self.atmosphere = Atmosphere(
            rho0_kgpm3=env.rho0_kgpm3,
            scale_height_m=env.scale_height_m,
            site_elevation_m=env.site_elevation_m,
            gravity_mps2=env.gravity_mps2,
            gas_constant=env.gas_constant,
            gamma=env.gamma,
            temperature_k=env.temperature_k,
        )
        self._speed_of_sound = self.atmosphere.speed_of_sound
        w = scenario.wind
        turb = (
            DrydenTurbulence(
                w.sigma_horizontal_mps,
                w.sigma_vertical_mps,
                w.length_horizontal_m,
                w.length_vertical_m,
                scenario.rng("wind"),
            )
            if w.turbulence
            else None
        )
        self.wind = WindField(MeanWindProfile(w.altitudes_m, w.east_mps, w.north_mps), turb)
        try:
            spec = self._build_spec()
            if self.terrain_scene is not None:
                spec = mujoco.MjSpec.from_string(
                    _splice_terrain(spec.to_xml(), self.terrain_scene), assets=self.terrain_scene.assets
                )
                self._terrain_physics(spec)
            self.spec = spec
            self.model = spec.compile()
        except Exception as exc:  # MuJoCo raises ValueError with the compiler's message
            raise WorldError(f"MJCF of scenario {scenario.name!r} does not compile: {exc}") from exc
        self.data = mujoco.MjData(self.model)
        self._index()
        self._terrain_physics(None)
        self.reset()

    # ----------------------------------------------------------------------------------------- building
    def _build_spec(self) -> mujoco.MjSpec:
        sc = self.scenario
        spec = mujoco.MjSpec.from_file(str(SCENE_TEMPLATE))
        spec.modelname = f"edl_world_{sc.name}"
        opt = spec.option
        opt.timestep = sc.sim.physics_step_s
        opt.gravity = [0.0, 0.0, -sc.environment.gravity_mps2]
        opt.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{sc.sim.integrator.upper()}")
        veh = sc.vehicle
        for body, mass, inertia in (
            ("vehicle", veh.lander_mass_kg, veh.lander_inertia_kgm2),
            ("heatshield", veh.heatshield_mass_kg, veh.heatshield_inertia_kgm2),
            ("backshell", veh.backshell_mass_kg, veh.backshell_inertia_kgm2),
        ):
            spec.body(body).mass = mass
            spec.body(body).inertia = list(inertia)
        chute = sc.parachute
        pb = spec.body("parachute")
        pb.mass = chute.mass_kg
        # Canopy inertia: "tables" starts packed (a solid sphere, inflated at line stretch); "drag_only" keeps
        # the thin shell of radius D/2 (no torque acts on its canopy, see models/parachute/parachute.xml).
        i_canopy = canopy_inertia_kgm2(chute, packed=self.aero_tables is not None)
        pb.inertia = [i_canopy, i_canopy, i_canopy]
        spec.tendon("tether").range = [0.0, chute.tether_length_m]
        if self.aero_tables is not None:
            # The canopy + suspension lines as one rigid body hinged at the confluence, line_length_m ahead
            # of the canopy's centre of pressure (its body origin); the tether is the riser.
            spec.site("confluence").pos = [0.0, 0.0, -chute.line_length_m]
            spec.tendon("tether").range = [0.0, chute.tether_length_m - chute.line_length_m]
        if any(veh.backshell_cg_offset_m):
            bs = spec.body("backshell")
            bs.ipos = [veh.backshell_cg_offset_m[0], veh.backshell_cg_offset_m[1], 0.0]
        for k in range(N_ENGINES):
            spec.actuator(f"engine_{k}").gear = [0.0, 0.0, veh.engine_max_thrust_n, 0.0, 0.0, 0.0]
        cam = sc.camera
        c = spec.camera(CAMERA_NAME)
        c.fovy = cam.fovy_deg
        c.resolution = [cam.width, cam.height]
        # Mount tilt: rotate the boresight (-z_C) about the camera's x axis.
        c.quat = quat_axis_angle([1.0, 0.0, 0.0], math.radians(cam.mount_tilt_deg)).tolist()
        bw, bh = cam.buffer_size
        spec.visual.global_.offwidth = bw
        spec.visual.global_.offheight = bh
        # No MSAA on the offscreen buffer (as edl.terrain.scene.camera_rig_xml): the terrain is anti-aliased
        # by its mipmapped textures, and 4x MSAA costs ~2x on a software rasteriser.
        spec.visual.quality.offsamples = 0
        for key in list(spec.keys):
            spec.delete(key)  # the template's keyframe does not fit the edited model; reset() sets the state
        if self.prescribed is not None:
            for name in ("parachute_stowed", "heatshield_weld", "backshell_weld"):
                spec.delete(spec.equality(name))
            spec.delete(spec.tendon("tether"))
            for name in ("parachute", "heatshield", "backshell"):
                spec.delete(spec.body(name))
            vb = spec.body("vehicle")
            spec.delete(spec.joint("vehicle_root"))
            vb.mocap = True
        if self.terrain_scene is not None:
            spec.delete(spec.geom("ground"))
        else:
            spec.geom("ground").pos = [0.0, 0.0, 0.0]
        # Scale the visual statistics to the flight (viewer camera distance, light, clipping fractions).
        spec.stat.extent = 50.0
        spec.stat.center = [0.0, 0.0, 0.0]
        return spec

    def _index(self) -> None:
        m = self.model
        self.vehicle_id = m.body("vehicle").id
        self.camera_id = m.camera(CAMERA_NAME).id
        self.engine_ids = np.array([m.actuator(f"engine_{k}").id for k in range(N_ENGINES)])
        self.engine_pos_B = np.array([m.site(f"engine_{k}").pos for k in range(N_ENGINES)])
        self._sensor_adr = {
            name: (m.sensor(name).adr[0], m.sensor(name).dim[0])
            for name in ("imu_accel", "imu_gyro", "radar_altimeter")
        }
        self.aero: dict[str, tuple[int, int, int]] = {}  # name -> (body id, qpos adr, dof adr)
        for name in AERO_BODIES:
            try:
                body = m.body(name)
            except KeyError:
                continue
            if body.jntnum[0] == 0:
                continue  # mocap vehicle
            jnt = m.jnt_bodyid.tolist().index(body.id)
            self.aero[name] = (body.id, int(m.jnt_qposadr[jnt]), int(m.jnt_dofadr[jnt]))
        self._eq = {m.equality(i).name: i for i in range(m.neq)}
        self._sites = {
            name: m.site(name).id
            for name in ("aero_apex", "heatshield_apex", "bridle", "confluence")
            if _has(m.site, name)
        }
        self._tether_id = m.tendon("tether").id if _has(m.tendon, "tether") else None
        self.lander_geoms = {
            i for i in range(m.ngeom) if m.geom_bodyid[i] == self.vehicle_id and m.geom_contype[i] != 0
        }
        self.canopy_geoms = [i for i in range(m.ngeom) if m.body(m.geom_bodyid[i]).name == "parachute"]
        self.mass_kg = {name: float(m.body_mass[m.body(name).id]) for name in self.aero}
        self.lander_inertia_B = np.array(m.body_inertia[self.vehicle_id])
        self.lander_mass0_kg = float(m.body_mass[self.vehicle_id])
        self._lander_inertia0_B = self.lander_inertia_B.copy()
        a, n = int(m.body_dofadr[self.vehicle_id]), int(m.body_dofnum[self.vehicle_id])
        self._lander_dof_invweight0 = np.array(m.dof_invweight0[a : a + n])
        self._lander_body_invweight0 = np.array(m.body_invweight0[self.vehicle_id])

    def _terrain_physics(self, spec: mujoco.MjSpec | None) -> None:
        """Make the LOD terrain one non-overlapping surface for contacts and the radar altimeter.

        Every terrain level samples the same ground, but nested full levels overlap and a coarse level's
        triangles lie above the fine level in places (the same z-fight the camera avoids). The physical
        surface is the finest level (full) plus every coarser level's *sunk* variant (lowered under the next
        finer level's footprint, equal to the full level outside it): only those collide, and
        :meth:`radar_altitude` intersects only those. The camera keeps choosing its own level sets.

        Called twice: with the spec before compiling (contype/conaffinity must be set at compile time:
        rewriting ``model.geom_contype`` afterwards does not enable hfield contacts in MuJoCo 4), and with
        ``None`` after compiling to record the geom ids.
        """
        self._terrain_ray_ids: list[int] = []
        ts = self.terrain_scene
        if ts is None:
            return
        finest = max(v.level for v in ts.variants)
        physical = [v.geom for v in ts.variants if v.sunk or v.level == finest]
        if spec is not None:
            for v in ts.variants:
                g = spec.geom(v.geom)
                g.contype = g.conaffinity = 1 if v.geom in physical else 0
            return
        self._terrain_ray_ids = [self.model.geom(name).id for name in physical]
        from edl.terrain.scene import HIDDEN_GROUP, SHOWN_GROUP

        mask = np.ones(6, dtype=np.uint8)
        mask[[SHOWN_GROUP, HIDDEN_GROUP]] = 0  # every non-terrain geom (vehicle parts, heat shield, ...)
        self._nonterrain_groups = mask

    def reset(self) -> None:
        """Put the world in the scenario's initial state (t = 0, stack attached, parachute packed)."""
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        self.time_ns = 0
        self._step_count = 0
        self._wind_every = max(1, round(0.01 / self.scenario.sim.physics_step_s))
        self.cda = {name: 0.0 for name in self.aero}
        self.deploy_time_ns: int | None = None
        self.line_stretch_time_ns: int | None = None
        self.canopy_fill_distance_m = 0.0
        self.riser_twist_rad = 0.0
        """No-swivel riser ([parachute] swivel = false): the canopy's rotation about the riser against the
        backshell's since line stretch, rad."""
        self._area_phase = float(self.scenario.rng("parachute_area").uniform(0.0, 2.0 * math.pi))
        self._assembly_cache: dict = {}
        if self.aero_tables is not None and "parachute" in self.aero:
            self._set_canopy_inertia(canopy_inertia_kgm2(self.scenario.parachute, packed=True))
        if self.aero_tables is not None and self._tether_id is not None:
            # The packed canopy's confluence lies line_length_m ahead of it, far from the bridle: the riser
            # is slack (unlimited) until the lines, paying out after the mortar fires, bring it within reach.
            m.tendon_limited[self._tether_id] = 0
        self.separated: set[str] = set()
        if self.canopy_geoms:
            m.geom_rgba[self.canopy_geoms, 3] = 0.0
        if self.prescribed is not None:
            self._set_prescribed(0.0)
            mujoco.mj_forward(m, d)
            return
        tr = self.scenario.trajectory
        veh = self.scenario.vehicle
        self.cda["heatshield"] = veh.cd_aeroshell * veh.aeroshell_area_m2  # the aeroshell flies as a whole
        gamma = math.radians(tr.flight_path_angle_deg)
        heading = math.radians(tr.heading_deg)
        v = tr.speed_mps * np.array(
            [math.cos(gamma) * math.sin(heading), math.cos(gamma) * math.cos(heading), math.sin(gamma)]
        )
        r = np.array([tr.east_m, tr.north_m, tr.altitude_m])
        # Heat shield into the wind: z_B = -v_rel / |v_rel|; x_B horizontal (perpendicular to z_B and up).
        w0 = self.wind.mean(tr.altitude_m)
        v_rel = float(np.linalg.norm(v - w0))
        if not v_rel > 1e-6:
            raise WorldError(
                f"scenario {self.scenario.name!r}: the initial velocity equals the mean wind at "
                f"{tr.altitude_m:g} m (air-relative speed {v_rel:g} m/s), so the heat shield has no direction "
                "to face; change [trajectory] speed_mps / heading_deg or the [wind] profile"
            )
        z_b = -(v - w0) / v_rel
        q = mat_to_quat(_frame_with_z(z_b, (0.0, 0.0, 1.0)))  # x_B horizontal
        omega_b = np.array([0.0, 0.0, math.radians(tr.spin_rate_dps)])
        self.set_stack_state(r, v, q, omega_b)
        if tr.canopy_open:
            self._start_under_canopy(-z_b)
        mujoco.mj_forward(m, d)

    def _start_under_canopy(self, v_rel_hat: np.ndarray) -> None:
        """``[trajectory] canopy_open``: the canopy released from its stowage, inflated and trailing the
        placed stack along the air-relative velocity, the confluence at the riser's length from the bridle
        (the riser just taut), moving with the stack, no rotation; deployed, line stretch and fill done."""
        m, d = self.model, self.data
        chute = self.scenario.parachute
        self._release("parachute_stowed")
        mujoco.mj_kinematics(m, d)
        bridle = d.site_xpos[self._sites["bridle"]].copy()
        riser = chute.tether_length_m - chute.line_length_m
        # canopy origin (its centre of pressure) upstream of the confluence by line_length_m; its nose -z
        # along the air-relative velocity (towards the confluence)
        pos = bridle - v_rel_hat * (riser + chute.line_length_m)
        rot = _frame_with_z(-v_rel_hat, (0.0, 1.0, 0.0))
        _, qa, da = self.aero["parachute"]
        _, _, dv = self.aero["vehicle"]
        d.qpos[qa : qa + 3] = pos
        d.qpos[qa + 3 : qa + 7] = mat_to_quat(rot)
        d.qvel[da : da + 3] = d.qvel[dv : dv + 3]
        d.qvel[da + 3 : da + 6] = 0.0
        self._set_canopy_inertia(canopy_inertia_kgm2(chute, packed=False))
        m.tendon_limited[self._tether_id] = 1
        m.geom_rgba[self.canopy_geoms, 3] = 1.0
        self.deploy_time_ns = 0
        self.line_stretch_time_ns = 0
        self.canopy_fill_distance_m = self.aero_tables.parachute.fill_constant * chute.diameter_m

    def set_stack_state(self, r_BN_N, v_BN_N, q_BN, omega_BN_B) -> None:
        """Place the stack rigidly: lander at (r, q), every other free body (heat shield, backshell, canopy;
        separated or not) at its model-relative pose, all moving as one rigid body with velocity v (at the
        lander's origin) and body rate omega_B. Used by reset() and by tests that start mid-descent."""
        m, d = self.model, self.data
        r = np.asarray(r_BN_N, dtype=np.float64)
        q = np.asarray(q_BN, dtype=np.float64) / np.linalg.norm(q_BN)
        rot = quat_to_mat(q)
        omega_n = rot @ np.asarray(omega_BN_B, dtype=np.float64)
        _, qv0, _ = self.aero["vehicle"]
        p_ref = m.qpos0[qv0 : qv0 + 3]
        for _name, (_bid, qa, da) in self.aero.items():
            rel = m.qpos0[qa : qa + 3] - p_ref  # model-relative offset (all reference quats are identity)
            pos = r + rot @ rel
            d.qpos[qa : qa + 3] = pos
            d.qpos[qa + 3 : qa + 7] = q
            d.qvel[da : da + 3] = np.asarray(v_BN_N) + np.cross(omega_n, pos - r)
            d.qvel[da + 3 : da + 6] = omega_BN_B  # free-joint angular velocity is in the body frame
        d.qacc_warmstart[:] = 0.0

    def _set_prescribed(self, t_s: float) -> None:
        st = self.prescribed.state(t_s)
        mid = self.model.body_mocapid[self.vehicle_id]
        self.data.mocap_pos[mid] = st.r_BN_N
        self.data.mocap_quat[mid] = st.q_BN
        self._pstate = st

    # ------------------------------------------------------------------------------------------ stepping
    @property
    def time_s(self) -> float:
        return self.time_ns * 1e-9

    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps (loads re-applied before each). Raises WorldError on MuJoCo warnings."""
        m, d = self.model, self.data
        dt_ns = self.scenario.sim.physics_step_ns
        dt_s = dt_ns * 1e-9
        rk4 = m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
        for _ in range(n):
            before = d.warning.number.copy()
            if self.prescribed is None and not rk4:
                # mj_step1 computes the kinematics of the current state (site_xpos, xipos: the loads' points
                # and arms), the loads are applied on it, and mj_step2 integrates: mj_step's two halves.
                mujoco.mj_step1(m, d)
                self._apply_loads(dt_s)
                mujoco.mj_step2(m, d)
            elif self.prescribed is None:
                # RK4 has no step1 / step2 split (MuJoCo falls back to Euler): the current kinematics for the
                # table loads' points, then the whole step (the loads held over its four stages).
                if self.aero_tables is not None:
                    mujoco.mj_kinematics(m, d)
                self._apply_loads(dt_s)
                mujoco.mj_step(m, d)
            else:
                self._set_prescribed((self.time_ns + dt_ns) * 1e-9)
                mujoco.mj_step(m, d)
            self.time_ns += dt_ns
            self._check_warnings(before)

    def _check_warnings(self, before: np.ndarray) -> None:
        d = self.data
        now = d.warning.number
        if np.any(now > before):
            i = int(np.flatnonzero(now > before)[0])
            name = mujoco.mjtWarning(i).name
            raise WorldError(
                f"MuJoCo warning {name} at t = {self.time_ns} ns (info {d.warning[i].lastinfo}); the simulation "
                f"is not valid past this point (check the physics step, masses and constraint settings)"
            )

    def _apply_loads(self, dt_s: float) -> None:
        d = self.data
        qpos, qvel, xfrc = d.qpos, d.qvel, d.xfrc_applied
        if self.wind.turbulence is not None and self._step_count % self._wind_every == 0:
            # Gusts are held for _wind_every steps (zero-order hold at ~100 Hz; the gust bandwidth V / L is a
            # few rad/s at most, far below that rate).
            _, qa, da = self.aero["vehicle"]
            v_rel = qvel[da : da + 3] - self.wind(float(qpos[qa + 2]))
            # finite: mj_step1 (mj_checkVel) has reset a non-finite state, raised by _check_warnings
            airspeed = math.sqrt(float(v_rel @ v_rel))
            self.wind.step(dt_s * self._wind_every, airspeed)
        self._step_count += 1
        if self.aero_tables is not None:
            self._apply_table_loads(dt_s)
            return
        if self.deploy_time_ns is not None and "parachute" in self.aero:
            tin = self.scenario.parachute.inflation_time_s
            frac = min(1.0, ((self.time_ns - self.deploy_time_ns) * 1e-9 / tin) ** 2)
            self.cda["parachute"] = frac * self.scenario.parachute.cd * self.scenario.parachute.area_m2
        atm = self.atmosphere
        mean = self.wind.mean
        ge, gn, gu = self.wind.turbulence.value if self.wind.turbulence is not None else (0.0, 0.0, 0.0)
        for name, cda in self.cda.items():
            bid, qa, da = self.aero[name]
            if cda == 0.0:
                xfrc[bid, :3] = 0.0
                continue
            h = float(qpos[qa + 2])
            we, wn = mean.east_north(h)
            vx = float(qvel[da]) - we - ge
            vy = float(qvel[da + 1]) - wn - gn
            vz = float(qvel[da + 2]) - gu
            k = -0.5 * atm.density_scalar(h) * cda * math.sqrt(vx * vx + vy * vy + vz * vz)
            xfrc[bid, 0] = k * vx
            xfrc[bid, 1] = k * vy
            xfrc[bid, 2] = k * vz

    # ------------------------------------------------------------------------------ aero tables (loads)
    def configurations(self) -> list[tuple[str, str]]:
        """(body loaded, aero configuration) pairs flying now (aero_model "tables")."""
        if "heatshield" not in self.separated:
            return [("vehicle", "entry")]
        out = [("heatshield", "heatshield")]
        out.append(("vehicle", "lander" if "backshell" in self.separated else "backshell_lander"))
        return out

    def _wind_at(self, h: float) -> tuple[float, float, float]:
        we, wn = self.wind.mean.east_north(h)
        if self.wind.turbulence is not None:
            ge, gn, gu = self.wind.turbulence.value
            return we + ge, wn + gn, gu
        return we, wn, 0.0

    def _body_state(self, name: str):
        """(bid, h, v_rel (3,), R_N_body (3, 3), omega_N (3,)) of a free aero body (current qpos / qvel)."""
        bid, qa, da = self.aero[name]
        qpos, qvel = self.data.qpos, self.data.qvel
        h = float(qpos[qa + 2])
        w = self._wind_at(h)
        v_rel = (float(qvel[da]) - w[0], float(qvel[da + 1]) - w[1], float(qvel[da + 2]) - w[2])
        rot = quat_to_mat(qpos[qa + 3 : qa + 7])
        omega_n = rot @ qvel[da + 3 : da + 6]
        return bid, h, v_rel, rot, omega_n

    def _apply_table_loads(self, dt_s: float) -> None:
        """Axisymmetric table loads of every flying configuration + the canopy (edl.truth.aero)."""
        d = self.data
        xfrc = d.xfrc_applied
        veh = self.scenario.vehicle
        db = self.aero_tables
        atm = self.atmosphere
        for name in self.aero:
            xfrc[self.aero[name][0], :] = 0.0
        for body, cname in self.configurations():
            conf = db.configurations[cname]
            bid, h, v_rel, rot, omega_n = self._body_state(body)
            if conf.reference == "aeroshell":
                area, length = veh.aeroshell_area_m2, veh.aeroshell_diameter_m
            else:
                area = veh.lander_area_m2
                length = math.sqrt(4.0 * area / math.pi)
            f, mom, _ = axisymmetric_load(
                conf, atm.density_scalar(h), self._speed_of_sound, v_rel, tuple(-rot[:, 2]), tuple(omega_n),
                area, length,
            )  # fmt: skip
            members, shares = self._assembly(cname)
            com = self._composite_com(members)
            p = (
                com
                if conf.moment_reference == "cg"
                else tuple(d.site_xpos[self._sites[conf.moment_reference]])
            )
            # site_xpos / xipos are the current state's (World.step applies the loads between mj_step1 and
            # mj_step2); one-step-old points made the arm lag by omega dt, an O(dt) damping: the Mach 1.2
            # growth of test_aero came out 13 % low at 2 ms, 0.3 % high now.
            arm = (p[0] - com[0], p[1] - com[1], p[2] - com[2])
            tau = _add(mom, _cross(arm, f))
            self._load_assembly(members, shares, com, f, tau)
        if "backshell" in self.separated:
            # The backshell alone on the parachute: drag only (no table for it), cd_backshell on the aeroshell.
            bid, h, v_rel, _, _ = self._body_state("backshell")
            v = np.array(v_rel)
            xfrc[bid, :3] = (
                -0.5
                * atm.density_scalar(h)
                * veh.cd_backshell
                * veh.aeroshell_area_m2
                * float(np.linalg.norm(v))
                * v
            )
        if self.deploy_time_ns is not None and "parachute" in self.aero:
            self._canopy_load(dt_s)

    def _assembly(self, cname: str) -> tuple[list[tuple[int, float]], list[float]]:
        """(members, moment shares) of configuration ``cname`` now: the (body id, mass) of its attached
        bodies (the parachute while packed) and each one's share of the assembly's inertia (see
        :meth:`_load_assembly`); cached per configuration, separation state and lander mass."""
        key = (cname, len(self.separated), self.deploy_time_ns is None, self.mass_kg.get("vehicle"))
        hit = self._assembly_cache.get(key)
        if hit is not None:
            return hit
        bodies = CONFIG_BODIES[cname]
        members = []
        for name in bodies:
            if name not in self.aero or (len(bodies) > 1 and name != "vehicle" and name in self.separated):
                continue
            if name == "parachute" and self.deploy_time_ns is not None:
                continue
            bid = self.aero[name][0]
            members.append((bid, float(self.model.body_mass[bid])))
        com = np.array(self._composite_com(members))
        raw = []
        for bid, mass in members:
            r = self.data.xipos[bid] - com  # rigid assembly: |r| is fixed
            raw.append(float(self.model.body_inertia[bid].sum()) + 2.0 * mass * float(r @ r))
        shares = [x / sum(raw) for x in raw]
        self._assembly_cache[key] = (members, shares)
        return members, shares

    def _composite_com(self, members) -> tuple[float, float, float]:
        xipos = self.data.xipos
        total = x = y = z = 0.0
        for bid, mass in members:
            r = xipos[bid]
            total += mass
            x += mass * float(r[0])
            y += mass * float(r[1])
            z += mass * float(r[2])
        return x / total, y / total, z / total

    def _load_assembly(self, members, shares, com, f, tau) -> None:
        """Apply force ``f`` and moment ``tau`` (about the composite centre of mass ``com``) to a welded
        assembly as the rigid body it stands for: the force split by mass, (m_i / M) f at each body's centre
        of mass, which adds no moment about ``com``, and the moment split by each body's share of the
        assembly's inertia (trace of I_i + 2 m_i |r_i|^2, r_i from ``com``), as pure couples. So the welds
        carry only what the rigid-body motion needs. (The whole aerodynamic force on one body loads the soft
        welds with its full magnitude, and an axial force that follows the attitude on a compliant joint is
        a follower load, Beck's column, that flutters: measured, the stack diverged within 1 s.)"""
        xfrc = self.data.xfrc_applied
        if len(members) == 1:
            bid = members[0][0]
            r = self.data.xipos[bid]
            xfrc[bid, :3] = f
            xfrc[bid, 3:] = _add(tau, _cross((com[0] - r[0], com[1] - r[1], com[2] - r[2]), f))
            return
        total = sum(mass for _, mass in members)
        for (bid, mass), share in zip(members, shares, strict=True):
            k = mass / total
            xfrc[bid, :3] = (k * f[0], k * f[1], k * f[2])
            xfrc[bid, 3:] = (share * tau[0], share * tau[1], share * tau[2])

    def _canopy_load(self, dt_s: float) -> None:
        """Canopy: no drag in the bag until line stretch (the riser taut), then drag Cd(Mach) on an area
        growing as (s / (n D0))^2 with s the air distance flown since line stretch, at its centre of pressure
        (the body origin), plus its own static moment Cm_alpha sin(alpha) and pitch damping."""
        d = self.data
        chute = self.scenario.parachute
        pa = self.aero_tables.parachute
        if self.line_stretch_time_ns is None:
            riser = chute.tether_length_m - chute.line_length_m
            length = float(d.ten_length[self._tether_id])
            limited = self.model.tendon_limited
            if not limited[self._tether_id] and length < riser:
                limited[self._tether_id] = 1  # the confluence has passed the bridle: the riser can pull
            if not limited[self._tether_id] or length < riser - 1e-3:
                self.cda["parachute"] = 0.0
                return
            self.line_stretch_time_ns = self.time_ns
            self._open_canopy()
        bid, h, v_rel, rot, omega_n = self._body_state("parachute")
        vx, vy, vz = v_rel
        speed = math.sqrt(vx * vx + vy * vy + vz * vz)
        self.canopy_fill_distance_m += speed * dt_s
        frac = min(1.0, (self.canopy_fill_distance_m / (pa.fill_constant * chute.diameter_m)) ** 2)
        mach = speed / self._speed_of_sound
        cd = pa.drag_coefficient(mach)
        area = chute.area_m2 * frac
        if chute.area_oscillation > 0.0:
            self._area_phase += (
                2.0 * math.pi * chute.area_oscillation_strouhal * speed / chute.diameter_m * dt_s
            )
            amp = chute.area_oscillation * min(1.0, max(0.0, (mach - 0.8) / 0.2))
            area *= 1.0 + amp * math.sin(self._area_phase)
        self.cda["parachute"] = cd * area
        if speed < 1e-9:
            return
        rho = self.atmosphere.density_scalar(h)
        q = 0.5 * rho * speed * speed
        u = np.array(v_rel) / speed
        d.xfrc_applied[bid, :3] = -q * cd * area * u
        nose = -rot[:, 2]  # from the canopy towards the confluence: along the velocity when trailing
        c = float(np.clip(u @ nose, -1.0, 1.0))
        e = u - c * nose
        s = float(np.linalg.norm(e))
        length = chute.diameter_m * math.sqrt(frac)
        mom = np.zeros(3)
        if s > 1e-9:
            alpha = math.atan2(s, c)
            mom += q * area * length * pa.cm_alpha_per_rad * math.sin(alpha) * np.cross(e / s, nose)
        w_t = omega_n - float(omega_n @ nose) * nose
        mom += q * area * length * (length / (2.0 * speed)) * pa.cmq * w_t
        if not chute.swivel:
            mom += self._riser_torsion(dt_s, omega_n, q * cd * area)
        d.xfrc_applied[bid, 3:] = mom

    def _set_canopy_inertia(self, inertia: float) -> None:
        """The canopy's (isotropic) inertia in the model, with the free joint's mj_setConst quantities (the
        rotational dof_M0 and the inverse weights, as :meth:`set_lander_mass`)."""
        m = self.model
        pid = self.aero["parachute"][0]
        old = float(m.body_inertia[pid][0])
        a = int(m.body_dofadr[pid])
        m.body_inertia[pid] = inertia
        m.dof_M0[a + 3 : a + 6] = inertia
        m.dof_invweight0[a + 3 : a + 6] *= old / inertia
        m.body_invweight0[pid, 1] *= old / inertia

    def _open_canopy(self) -> None:
        """Line stretch: the packed canopy's inertia becomes the inflated shell's and its angular velocity
        drops by their ratio (its angular momentum kept)."""
        chute = self.scenario.parachute
        packed = canopy_inertia_kgm2(chute, packed=True)
        inflated = canopy_inertia_kgm2(chute, packed=False)
        self._set_canopy_inertia(inflated)
        da = self.aero["parachute"][2]
        self.data.qvel[da + 3 : da + 6] *= packed / inflated

    def _riser_torsion(self, dt_s: float, omega_canopy_n: np.ndarray, tension_n: float) -> np.ndarray:
        """No swivel: the torque of the twisted riser on the canopy (returned) and its reaction on the body
        the bridle is on (added to its assembly as couples by inertia share).

        u = the riser's direction (bridle -> confluence); the twist rate is (omega_canopy - omega_backshell) . u,
        integrated into ``riser_twist_rad``; the torque on the canopy is -(k theta + c theta_dot) u with the
        bridle's geometric stiffness k = T r_b^2 / l_b and c = 2 zeta sqrt(k I_eff), I_eff the reduced axial
        inertia of canopy and capsule."""
        d, m = self.data, self.model
        chute = self.scenario.parachute
        u = d.site_xpos[self._sites["confluence"]] - d.site_xpos[self._sites["bridle"]]
        n = float(np.linalg.norm(u))
        if n < 1e-9:
            return np.zeros(3)
        u = u / n
        _, _, _, _, omega_b = self._body_state("backshell")
        rate = float((omega_canopy_n - omega_b) @ u)
        self.riser_twist_rad += rate * dt_s
        if "backshell" in self.separated:
            members, shares = [(self.aero["backshell"][0], 0.0)], [1.0]
        else:
            members, shares = self._assembly(
                "entry" if "heatshield" not in self.separated else "backshell_lander"
            )
        i_capsule = 0.0
        for bid, _ in members:
            rot = d.ximat[bid].reshape(3, 3)  # the principal axes of body_inertia
            i_capsule += float(u @ rot @ (m.body_inertia[bid] * (rot.T @ u)))
        pid = self.aero["parachute"][0]
        rot = d.ximat[pid].reshape(3, 3)
        i_canopy = float(u @ rot @ (m.body_inertia[pid] * (rot.T @ u)))
        k = tension_n * chute.bridle_radius_m**2 / chute.bridle_leg_length_m
        c = 2.0 * chute.riser_torsion_damping * math.sqrt(k * i_canopy * i_capsule / (i_canopy + i_capsule))
        tau = -(k * self.riser_twist_rad + c * rate) * u
        xfrc = d.xfrc_applied
        for (bid, _), share in zip(members, shares, strict=True):
            xfrc[bid, 3:] -= share * tau
        return tau

    @property
    def angle_of_attack_deg(self) -> float:
        """Total angle of attack of the lander's axis: angle between -z_B and its air-relative velocity, deg."""
        if self.prescribed is not None:
            return math.nan
        v_rel = self.v_BN_N - self.wind_N
        n = float(np.linalg.norm(v_rel))
        if n < 1e-9:
            return 0.0
        return math.degrees(math.acos(float(np.clip(-self.R_NB[:, 2] @ v_rel / n, -1.0, 1.0))))

    # ---------------------------------------------------------------------------------------- events
    def _release(self, eq_name: str) -> None:
        self.data.eq_active[self._eq[eq_name]] = 0

    def deploy_parachute(self) -> None:
        """Mortar-fire the canopy: release its stowage weld, give it the mortar speed along +z_B (relative to
        the backshell) and start inflation (drag area ~ t^2 over ``inflation_time_s``)."""
        self._need_dynamic("deploy_parachute")
        if self.deploy_time_ns is not None:
            raise WorldError("deploy_parachute: the parachute is already deployed")
        self._release("parachute_stowed")
        _, _, da = self.aero["parachute"]
        _, qb, dbk = self.aero["backshell"]
        z_b = quat_to_mat(self.data.qpos[qb + 3 : qb + 7])[:, 2]
        self.data.qvel[da : da + 3] = (
            self.data.qvel[dbk : dbk + 3] + self.scenario.parachute.mortar_speed_mps * z_b
        )
        self.model.geom_rgba[self.canopy_geoms, 3] = 1.0
        self.deploy_time_ns = self.time_ns

    def separate_heatshield(self) -> None:
        """Release the heat shield; the backshell now carries the backshell+lander drag."""
        self._need_dynamic("separate_heatshield")
        self._separate("heatshield", "heatshield_weld")
        veh = self.scenario.vehicle
        self.cda["heatshield"] = veh.cd_heatshield * veh.aeroshell_area_m2
        self.cda["backshell"] = veh.cd_backshell * veh.aeroshell_area_m2

    def separate_backshell(self) -> None:
        """Release the lander from the backshell (which stays on the parachute); the lander gets its drag."""
        self._need_dynamic("separate_backshell")
        if "heatshield" not in self.separated:
            raise WorldError("separate_backshell: separate the heat shield first")
        self._separate("backshell", "backshell_weld")
        veh = self.scenario.vehicle
        self.cda["vehicle"] = veh.cd_lander * veh.lander_area_m2

    def _separate(self, part: str, eq_name: str) -> None:
        if part in self.separated:
            raise WorldError(f"separate {part}: already separated")
        self._release(eq_name)
        self.separated.add(part)

    def _need_dynamic(self, what: str) -> None:
        if self.prescribed is not None:
            raise WorldError(f"{what}: the scenario's vehicle motion is prescribed (mocap); no separations")

    # ---------------------------------------------------------------------------------------- actuators
    def set_thrust(self, throttle) -> None:
        """Command the 8 descent engines: throttle in [0, 1], a scalar (all engines) or shape (8,).
        Engine k pushes along +z_B at ``engine_pos_B[k]`` with ``throttle * engine_max_thrust_n``."""
        u = (
            np.broadcast_to(np.asarray(throttle, dtype=np.float64), (N_ENGINES,))
            if np.ndim(throttle) == 0
            else (np.asarray(throttle, dtype=np.float64))
        )
        if u.shape != (N_ENGINES,):
            raise ValueError(f"set_thrust: throttle shape {u.shape}; expected a scalar or ({N_ENGINES},)")
        if not np.all(np.isfinite(u)) or np.any(u < 0.0) or np.any(u > 1.0):
            raise ValueError(f"set_thrust: throttle {u.tolist()} outside [0, 1]; clip the command first")
        self.data.ctrl[self.engine_ids] = u

    def set_lander_mass(self, mass_kg: float) -> None:
        """Set the lander's mass (kg) for propellant depletion; its principal inertia scales with the mass.

        ``mass_kg`` must lie in (0, initial mass]; the body's mass, inertia and the subtree masses of it and
        its ancestors are updated in the MuJoCo model (read by the next :meth:`step`), and
        ``mass_kg["vehicle"]`` / ``lander_inertia_B`` follow."""
        mass = float(mass_kg)
        if not (math.isfinite(mass) and 0.0 < mass <= self.lander_mass0_kg * (1 + 1e-12)):
            raise ValueError(
                f"set_lander_mass: {mass_kg!r} kg; expected a mass in (0, {self.lander_mass0_kg}] kg "
                "(the initial lander mass)"
            )
        m, vid = self.model, self.vehicle_id
        delta = mass - float(m.body_mass[vid])
        ratio = mass / self.lander_mass0_kg
        m.body_mass[vid] = mass
        m.body_inertia[vid] = self._lander_inertia0_B * ratio
        # MuJoCo's mj_setConst quantities of the free body (MuJoCo >= 3 builds the free joint's mass matrix
        # from dof_M0: without this the translational mass stays the compiled one while gravity follows
        # body_mass). Inverse weights (constraint scaling) scale with 1 / mass (inertia scales with mass).
        a, n = int(m.body_dofadr[vid]), int(m.body_dofnum[vid])
        m.dof_M0[a : a + 3] = mass
        m.dof_M0[a + 3 : a + n] = m.body_inertia[vid]
        m.dof_invweight0[a : a + n] = self._lander_dof_invweight0 / ratio
        m.body_invweight0[vid] = self._lander_body_invweight0 / ratio
        b = vid
        while True:  # the subtree masses of the lander and every ancestor (MuJoCo's mj_setConst quantity)
            m.body_subtreemass[b] += delta
            if b == 0:
                break
            b = int(m.body_parentid[b])
        self.mass_kg["vehicle"] = mass
        self.lander_inertia_B = np.array(m.body_inertia[vid])

    @property
    def thrust_n(self) -> np.ndarray:
        """Current per-engine thrust, N, shape (8,)."""
        return self.data.ctrl[self.engine_ids] * self.scenario.vehicle.engine_max_thrust_n

    # ---------------------------------------------------------------------------------------- accessors
    @property
    def r_BN_N(self) -> np.ndarray:
        """Lander position (centre of mass) in N, m."""
        if self.prescribed is not None:
            return self._pstate.r_BN_N.copy()
        _, qa, _ = self.aero["vehicle"]
        return self.data.qpos[qa : qa + 3].copy()

    @property
    def v_BN_N(self) -> np.ndarray:
        """Lander velocity relative to N, expressed in N, m/s."""
        if self.prescribed is not None:
            return self._pstate.v_BN_N.copy()
        _, _, da = self.aero["vehicle"]
        return self.data.qvel[da : da + 3].copy()

    @property
    def q_BN(self) -> np.ndarray:
        """Attitude quaternion, scalar first (see module docstring), unit norm."""
        if self.prescribed is not None:
            return self._pstate.q_BN.copy()
        _, qa, _ = self.aero["vehicle"]
        q = self.data.qpos[qa + 3 : qa + 7]
        return q / np.linalg.norm(q)

    @property
    def R_NB(self) -> np.ndarray:
        """Rotation matrix [NB] (B components -> N components)."""
        return quat_to_mat(self.q_BN)

    @property
    def omega_BN_B(self) -> np.ndarray:
        """Angular velocity of B relative to N, in B, rad/s."""
        if self.prescribed is not None:
            return self._pstate.omega_BN_B.copy()
        _, _, da = self.aero["vehicle"]
        return self.data.qvel[da + 3 : da + 6].copy()

    def ground_height(self, x: float, y: float) -> float:
        """Terrain elevation under (x, y) in N from the finest level that contains it (0 if flat), m."""
        for lvl in self.levels:
            if lvl.contains(x, y):
                return float(lvl.height_at(x, y))
        if self.levels:
            return float(self.levels[-1].height_at(x, y))
        return 0.0

    @property
    def altitude(self) -> float:
        """Height of the lander's centre of mass above the terrain directly below, m."""
        r = self.r_BN_N
        return float(r[2] - self.ground_height(r[0], r[1]))

    @property
    def wind_N(self) -> np.ndarray:
        """Wind at the lander (mean + current gust), N frame, m/s."""
        return self.wind(float(self.r_BN_N[2]))

    @property
    def airspeed(self) -> float:
        """|v - w| at the lander, m/s."""
        return float(np.linalg.norm(self.v_BN_N - self.wind_N))

    @property
    def mach(self) -> float:
        return self.airspeed / self._speed_of_sound

    @property
    def dynamic_pressure(self) -> float:
        """1/2 rho |v - w|^2 at the lander, Pa."""
        return 0.5 * self.atmosphere.density_scalar(float(self.r_BN_N[2])) * self.airspeed**2

    def _sensor(self, name: str) -> np.ndarray:
        adr, dim = self._sensor_adr[name]
        return self.data.sensordata[adr : adr + dim].copy()

    def accelerometer(self) -> np.ndarray:
        """IMU specific force (acceleration minus gravity) in B, m/s^2 (at rest on the ground: +g z_B up)."""
        if self.prescribed is not None:
            g = np.array([0.0, 0.0, -self.gravity])
            return self.R_NB.T @ (self._pstate.a_BN_N - g)
        return self._sensor("imu_accel")

    def gyro(self) -> np.ndarray:
        """IMU angular rate omega_BN_B, rad/s."""
        if self.prescribed is not None:
            return self._pstate.omega_BN_B.copy()
        return self._sensor("imu_gyro")

    def radar_altitude(self) -> float:
        """Radar altimeter (ray from the "radar" site along -z_B): slant range to the first surface, m; NaN
        if none. Before heat-shield separation it sees the heat shield (about 1 m).

        Without LOD terrain this is MuJoCo's rangefinder sensor ``radar_altimeter``. Over LOD terrain the
        rangefinder would see whichever overlapping level is highest, so the range is computed on the
        physical terrain surface instead (see :meth:`_terrain_physics`): ``mj_rayHfield`` on those geoms
        and ``mj_ray`` over every non-terrain geom (lander excluded)."""
        if not self._terrain_ray_ids:
            val = float(self._sensor("radar_altimeter")[0])
            return math.nan if val < 0 else val
        m, d = self.model, self.data
        sid = m.site("radar").id
        pnt = d.site_xpos[sid].copy()
        vec = d.site_xmat[sid].reshape(3, 3)[:, 2].copy()
        hits = [mujoco.mj_rayHfield(m, d, gid, pnt, vec) for gid in self._terrain_ray_ids]
        gid = np.zeros(1, dtype=np.int32)
        hits.append(mujoco.mj_ray(m, d, pnt, vec, self._nonterrain_groups, 1, self.vehicle_id, gid))
        valid = [x for x in hits if x >= 0]
        return min(valid) if valid else math.nan

    def camera_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """(r_CN_N, R_NC): camera position in N (m) and [NC] (camera frame C: MuJoCo's, looking along -z_C,
        image up +y_C, image right +x_C)."""
        d = self.data
        return d.cam_xpos[self.camera_id].copy(), d.cam_xmat[self.camera_id].reshape(3, 3).copy()

    def ground_contact(self) -> bool:
        """True if a lander footpad touches the terrain."""
        d = self.data
        for k in range(d.ncon):
            c = d.contact[k]
            if c.geom1 in self.lander_geoms or c.geom2 in self.lander_geoms:
                return True
        return False

    def attached_mass_kg(self) -> float:
        """Mass moving with the lander (attached parts, plus the parachute while stowed), kg."""
        total = self.mass_kg.get("vehicle", 0.0)
        for part in ("heatshield", "backshell"):
            if part in self.mass_kg and part not in self.separated:
                total += self.mass_kg[part]
        if "parachute" in self.mass_kg and "backshell" not in self.separated:
            total += self.mass_kg["parachute"]
        return total

    def check_render_size(self, width: int, height: int) -> None:
        """Raise RenderError if a (width, height) image does not fit the offscreen buffer."""
        g = self.model.vis.global_
        if width > g.offwidth or height > g.offheight:
            raise RenderError(
                f"camera {width}x{height} px does not fit the offscreen buffer {g.offwidth}x{g.offheight} px "
                f"(scenario [camera] offscreen_width / offscreen_height); raise them to at least the camera size"
            )


def _cross(a, b) -> tuple[float, float, float]:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _add(a, b) -> tuple[float, float, float]:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def _has(accessor, name: str) -> bool:
    try:
        accessor(name)
    except KeyError:
        return False
    return True


def _load_scenario_aero(scenario: Scenario) -> AeroDatabase:
    """The scenario's aero tables ([vehicle] aero_file, relative to the scenario file; default packaged)."""
    path = scenario.vehicle.aero_file
    if path is not None and not Path(path).is_absolute() and scenario.source:
        path = Path(scenario.source).parent / path
    chute = scenario.parachute
    if chute.line_length_m >= chute.tether_length_m:
        raise ScenarioError(
            f"scenario {scenario.name!r}: [parachute] line_length_m = {chute.line_length_m} must be shorter "
            f'than tether_length_m = {chute.tether_length_m} with aero_model = "tables" (the riser is the difference)'
        )
    return load_aero(path)


def _frame_with_z(z: np.ndarray, ref) -> np.ndarray:
    """Rotation matrix whose third column is the unit vector ``z`` and whose first is ``ref x z`` normalised
    (x_N when ``ref`` is parallel to ``z``)."""
    x = np.cross(ref, z)
    x = x / np.linalg.norm(x) if np.linalg.norm(x) > 1e-9 else np.array([1.0, 0.0, 0.0])
    return np.column_stack([x, np.cross(z, x), z])


def canopy_inertia_kgm2(chute, *, packed: bool) -> float:
    """The canopy's isotropic inertia: packed, a solid sphere of ``packed_diameter_m`` (2/5 m r^2); inflated,
    a thin shell of ``diameter_m`` (2/3 m r^2; order of magnitude: no added air mass)."""
    if packed:
        return 0.4 * chute.mass_kg * (chute.packed_diameter_m / 2) ** 2
    return 2.0 / 3.0 * chute.mass_kg * (chute.diameter_m / 2) ** 2


def _check_drag_only_parachute(scenario: Scenario) -> None:
    """The canopy dynamics keys need the canopy as a body (aero_model "tables"): refuse them on drag_only."""
    chute = scenario.parachute
    bad = []
    if not chute.swivel:
        bad.append("[parachute] swivel = false")
    if chute.area_oscillation > 0.0:
        bad.append(f"[parachute] area_oscillation = {chute.area_oscillation:g}")
    if scenario.trajectory.canopy_open:
        bad.append("[trajectory] canopy_open = true")
    if bad:
        raise ScenarioError(
            f"scenario {scenario.name!r}: {' and '.join(bad)} needs the canopy dynamics of "
            '[vehicle] aero_model = "tables" (drag_only flies the canopy as a growing drag area); set '
            'aero_model = "tables" or remove the key'
        )


def camera_axes_B(world) -> tuple[np.ndarray, np.ndarray]:
    """(R_BC, r_CB_B) of the flight camera in MuJoCo's camera convention (looks along -z_C), body frame."""
    m = world.model
    cid = world.camera_id
    if m.body(m.cam_bodyid[cid]).name != "vehicle":
        raise MocSimError("the nav camera must be mounted on the 'vehicle' body")
    return quat_to_mat(m.cam_quat[cid]), np.array(m.cam_pos[cid], dtype=np.float64)
