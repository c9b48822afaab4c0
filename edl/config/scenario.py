"""Scenario files: TOML, validated once at load into frozen pydantic models.

``load_scenario(path_or_name)`` reads a ``.toml`` path or the name of an embedded scenario in
``scenarios/`` (``"mars-edl"``, ``"seed-fast-descent"``). Every section rejects unknown keys
(``extra="forbid"``): a typo raises :class:`edl.errors.ScenarioError` naming the section and the key.

Sections (units in the field names; SI):
    [scenario]     name, seed, description
    [sim]          physics_step_ns and the rates (Hz) of camera, MOC, nav and guidance. Time is integer ns;
                   every rate's period must be a whole number of physics steps (else ScenarioError naming the
                   rate, its period and the step).
    [vehicle]      masses, inertias, drag coefficients of the stack and the descent engines
    [parachute]    disk-gap-band canopy: diameter, Cd, mass, tether, inflation, mortar
    [environment]  gravity and atmosphere;  [wind]  mean profile and Dryden turbulence
    [phases]       EDL event triggers and the truth-side descent controller (edl.truth.phases)
    [trajectory]   initial state: ``mode = "dynamic"`` (physics from a state) or ``"prescribed"``
                   (the paper's fast spinning descent as MuJoCo mocap motion, edl.truth.world.PrescribedDescent)
    [camera]       fovy, resolution, mount tilt, exposure, offscreen buffer
    [sensor], [terrain], [bank], [link], [guidance], [nav], [map]
                   kept as the plain tables given (so ``model_dump()`` is the file's data), validated at load
                   against their schemas (edl.config.settings, .bank, .terrain, .link, .sensor, .map); the
                   typed versions are ``scenario.tables``. An empty ``[map]`` is left out of the dump (so a
                   scenario without one dumps, keys its bank and logs its telemetry as before the table existed).

Overrides: :func:`merge_tables` is the one merge, used by ``extends``, :meth:`Scenario.with_overrides` and
:func:`scenario_with_overrides`: tables merge key by key, every other value (arrays included) replaces.

Randomness: ``scenario.rng(name)`` gives each component its own ``numpy.random.Generator`` from
``SeedSequence([seed, blake2b(name)])``: a component's stream depends only on the scenario seed and its
own name, so adding a component never changes another's draws.
"""

from __future__ import annotations

import copy
import hashlib
import importlib.resources
import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    ValidationError,
    field_validator,
    model_serializer,
    model_validator,
)

from edl.config.quantities import (
    Altitude_m,
    Angle_deg,
    AngularRate_radps,
    Area_m2,
    Damping,
    Density_kgpm3,
    DragCoefficient,
    Duration_s,
    Force_n,
    Fraction,
    Gain_per_s,
    GasConstant,
    Gravity_mps2,
    HeatRatio,
    Height_m,
    Inertia_kgm2,
    Length_m,
    Mach,
    Mass_kg,
    NonNegDuration_s,
    Offset_m,
    PhysicsStep_ns,
    PosFinite,
    Rate_hz,
    Seed,
    Sigma,
    Speed_mps,
    SpinRate_dps,
    Temperature_k,
    WindSpeed_mps,
    bounded,
    with_range,
)
from edl.config.settings import Tables, validate_tables
from edl.errors import ScenarioError

SCENARIO_DIR = Path(str(importlib.resources.files("scenarios")))  # package data, also when installed
DEFAULT_SCENARIO = "mars-edl"
MAX_RENDER_SIDE = 8192
"""Largest camera / offscreen side accepted, px (a conservative bound on GL renderbuffer sizes)."""


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ScenarioMeta(_Section):
    name: str = Field(min_length=1)
    seed: Seed
    description: str = ""


class SimConfig(_Section):
    """Clock. physics_step_ns: integer nanoseconds per MuJoCo step; rates in Hz."""

    physics_step_ns: PhysicsStep_ns = 2_000_000
    camera_rate_hz: Rate_hz = 10.0
    moc_rate_hz: Rate_hz = 10.0
    nav_rate_hz: Rate_hz = 50.0
    guidance_rate_hz: Rate_hz = 10.0
    duration_s: Duration_s = 600.0
    integrator: Literal["Euler", "implicitfast", "implicit", "RK4"] = "implicitfast"

    @model_validator(mode="after")
    def _rates_divide(self) -> SimConfig:
        for name in ("camera_rate_hz", "moc_rate_hz", "nav_rate_hz", "guidance_rate_hz"):
            rate = getattr(self, name)
            period = 1e9 / rate
            steps = period / self.physics_step_ns
            if not math.isfinite(period):  # a rate so small that its period overflows (e.g. 1e-300 Hz)
                raise ValueError(
                    f"{name} = {rate} Hz: its period 1e9 / rate is not a finite number of ns; use a rate of "
                    f"at least 1/duration_s (e.g. 1 Hz)"
                )
            if abs(period - round(period)) > 1e-6 or abs(steps - round(steps)) > 1e-9 or round(steps) < 1:
                ok = [r for r in (1, 2, 4, 5, 10, 20, 25, 50, 100) if (1e9 / r) % self.physics_step_ns == 0]
                raise ValueError(
                    f"{name} = {rate} Hz does not divide into the physics step: its period {period:.6g} ns is "
                    f"{steps:.6g} steps of physics_step_ns = {self.physics_step_ns} ns, not a whole number >= 1. "
                    f"Choose a rate whose period is a multiple of the step, e.g. {ok[-3:]} Hz"
                )
        return self

    @property
    def physics_step_s(self) -> float:
        return self.physics_step_ns * 1e-9

    def steps_per_tick(self, rate_field: str) -> int:
        """Physics steps per tick of ``rate_field`` (e.g. ``"camera_rate_hz"``)."""
        return round(1e9 / getattr(self, rate_field) / self.physics_step_ns)


class VehicleConfig(_Section):
    """MSL-class stack (see models/vehicle/vehicle.xml). Inertias: principal moments about the body axes."""

    lander_mass_kg: Mass_kg = 2400.0
    lander_inertia_kgm2: tuple[Inertia_kgm2, Inertia_kgm2, Inertia_kgm2] = (2600.0, 2600.0, 3200.0)
    heatshield_mass_kg: Mass_kg = 385.0
    heatshield_inertia_kgm2: tuple[Inertia_kgm2, Inertia_kgm2, Inertia_kgm2] = (490.0, 490.0, 975.0)
    backshell_mass_kg: Mass_kg = 470.0
    backshell_inertia_kgm2: tuple[Inertia_kgm2, Inertia_kgm2, Inertia_kgm2] = (900.0, 900.0, 1250.0)
    aeroshell_diameter_m: bounded(Length_m, hi=100.0) = 4.5
    cd_aeroshell: DragCoefficient = 1.5
    """Supersonic drag coefficient of the 70-degree sphere-cone (MSL ~1.4-1.6)."""
    cd_backshell: DragCoefficient = 1.2
    """Backshell + lander after heat-shield separation (same 4.5 m reference area)."""
    cd_heatshield: DragCoefficient = 1.0
    """Free-flying heat shield after separation (4.5 m reference area)."""
    cd_lander: DragCoefficient = 1.0
    lander_area_m2: Area_m2 = 7.0
    engine_max_thrust_n: Force_n = 3100.0
    """Per engine; MSL's 8 Mars Lander Engines gave ~3.1 kN each."""
    aero_model: Literal["drag_only", "tables"] = "tables"
    """``"tables"`` (default): axial + normal force, pitching moment and pitch damping per configuration from
    ``aero_file`` (edl.truth.aero), the canopy as a pendulum on its lines with Cd(Mach) and inflation over a
    fill distance (see docs/world.md). ``"drag_only"``: drag ``Cd A`` at each body's centre of mass (the cd_*
    keys above), no moments (the stack attitude-neutral in the air), the parachute's drag area growing over
    ``inflation_time_s``."""
    aero_file: str | None = None
    """Aero tables (TOML) for ``aero_model = "tables"``; None = the packaged models/aero/msl_70deg.toml; a
    relative path resolves against the scenario file's folder."""
    backshell_cg_offset_m: tuple[
        bounded(Offset_m, lo=-1.0, hi=1.0, why="ballast within the backshell radius"),
        bounded(Offset_m, lo=-1.0, hi=1.0, why="ballast within the backshell radius"),
    ] = (0.0, 0.0)
    """Radial (x_B, y_B) offset of the backshell's centre of mass (ballast), m: moves the stack's centre of
    mass off the axis, so that (aero_model "tables") the capsule trims at a non-zero angle of attack."""

    @model_validator(mode="after")
    def _inertias(self) -> VehicleConfig:
        for name in ("lander_inertia_kgm2", "heatshield_inertia_kgm2", "backshell_inertia_kgm2"):
            a, b, c = sorted(getattr(self, name))
            if a + b < c:
                raise ValueError(
                    f"{name} = {list(getattr(self, name))}: principal moments of a rigid body satisfy the "
                    f"triangle inequality (the two smaller sum to at least the largest; MuJoCo refuses others)"
                )
        return self

    @property
    def aeroshell_area_m2(self) -> float:
        return math.pi * self.aeroshell_diameter_m**2 / 4.0

    @property
    def entry_mass_kg(self) -> float:
        """Stack mass without the parachute, kg."""
        return self.lander_mass_kg + self.heatshield_mass_kg + self.backshell_mass_kg


class ParachuteConfig(_Section):
    """Disk-gap-band parachute (MSL: D0 = 21.5 m, Cd ~0.6 supersonic to ~0.65 subsonic)."""

    diameter_m: bounded(Length_m, hi=200.0) = 21.5
    cd: DragCoefficient = 0.6
    mass_kg: Mass_kg = 45.0
    tether_length_m: bounded(Length_m, hi=1000.0) = 40.0
    inflation_time_s: bounded(Duration_s, hi=60.0) = 1.0
    mortar_speed_mps: bounded(Speed_mps, hi=1000.0) = 40.0
    line_length_m: bounded(Length_m, hi=1000.0) = 30.0
    """(aero_model "tables") distance from the confluence, where the riser attaches, to the canopy's centre
    of pressure: the canopy + suspension lines fly as one rigid body hinged at the confluence (its pendulum
    mode); the tether (riser) is then ``tether_length_m - line_length_m`` long, so the trailing distance stays
    ``tether_length_m``; it must be shorter than that (checked when a "tables" world is built). Viking-type
    DGB lines are ~1.7 D0; 30 m here keeps mars-edl's 40 m trailing distance with a 10 m riser."""
    packed_diameter_m: bounded(Length_m, hi=10.0, why="a mortar canister within the backshell") = 0.8
    """(aero_model "tables") the packed canopy, a solid sphere of this diameter (inertia 2/5 m r^2), until line
    stretch; from then on the inflated canopy, a thin shell of ``diameter_m`` (2/3 m r^2), and the canopy's
    angular velocity drops by the inertia ratio (angular momentum conserved: the packed bag's spin is lost
    in the opening canopy). ``drag_only`` keeps the shell's inertia throughout."""
    swivel: bool = True
    """(aero_model "tables") True: a swivel between the riser and the backshell's bridle, so the riser carries
    no torsion and a spinning capsule does not spin the canopy (MSL, Mars 2020). False: no swivel; the triple
    bridle resists a twist of the riser against the backshell with its geometric stiffness
    ``k = T r_b^2 / l_b`` (T the riser tension, taken as the canopy's drag; ``bridle_radius_m`` r_b the legs'
    spread on the backshell; ``bridle_leg_length_m`` l_b) and a damping ratio ``riser_torsion_damping``, so
    the capsule and the canopy exchange spin (no aerodynamic roll moment acts on either: the axial angular
    momentum of the two is conserved)."""
    bridle_radius_m: bounded(Length_m, hi=10.0, why="within the backshell") = 1.0
    bridle_leg_length_m: bounded(Length_m, hi=100.0) = 3.0
    riser_torsion_damping: bounded(Damping, lo_open=False, hi=2.0) = 0.05
    """Damping ratio of the no-swivel riser's torsion mode (structural: webbing under load)."""
    area_oscillation: bounded(Fraction, hi=0.5, why="the canopy's projected area stays positive") = 0.0
    """(aero_model "tables") amplitude of the supersonic DGB's area oscillation ("breathing"), a fraction of the
    inflated projected area: ``A = A_inflated (1 + a(M) sin(phi))``, ``a(M) = area_oscillation`` from Mach 1
    up, falling linearly to 0 at Mach 0.8 (the canopy is steady subsonic), ``d phi / dt = 2 pi St V / D0``
    (``area_oscillation_strouhal``), the phase starting at a seeded draw (``scenario.rng("parachute_area")``).
    0 (default) is off; supersonic DGB wind-tunnel and flight data show oscillations of order +-10-20 %."""
    area_oscillation_strouhal: bounded(PosFinite, hi=1.0) = 0.05
    """Strouhal number ``f D0 / V`` of the area oscillation (0.05: ~1 Hz at 430 m/s for D0 = 21.5 m)."""

    @property
    def area_m2(self) -> float:
        return math.pi * self.diameter_m**2 / 4.0


class EnvironmentConfig(_Section):
    gravity_mps2: Gravity_mps2 = 3.711
    rho0_kgpm3: Density_kgpm3 = 0.020
    scale_height_m: bounded(Length_m, hi=1.0e13, why="a huge H approximates a uniform atmosphere (tests)") = (
        11_100.0
    )
    site_elevation_m: bounded(Height_m, lo=-10_000.0, hi=25_000.0) = 0.0
    gamma: HeatRatio = 1.29
    gas_constant: GasConstant = 188.92
    temperature_k: Temperature_k | None = None


class WindConfig(_Section):
    """Mean wind table (east/north against altitude) + Dryden turbulence."""

    altitudes_m: tuple[
        bounded(Height_m, hi=200_000.0, why="from below the site to the top of the descent"), ...
    ] = (0.0, 2000.0, 10_000.0, 60_000.0)
    east_mps: tuple[WindSpeed_mps, ...] = (5.0, 8.0, 15.0, 20.0)
    north_mps: tuple[WindSpeed_mps, ...] = (2.0, 3.0, 5.0, 5.0)
    turbulence: bool = True
    sigma_horizontal_mps: bounded(Sigma, hi=100.0) = 2.0
    sigma_vertical_mps: bounded(Sigma, hi=100.0) = 1.0
    length_horizontal_m: bounded(Length_m, hi=1.0e5) = 500.0
    length_vertical_m: bounded(Length_m, hi=1.0e5) = 250.0

    @model_validator(mode="after")
    def _table(self) -> WindConfig:
        n = len(self.altitudes_m)
        if n == 0 or len(self.east_mps) != n or len(self.north_mps) != n:
            raise ValueError(
                f"altitudes_m, east_mps and north_mps must have the same non-zero length "
                f"(got {n}, {len(self.east_mps)}, {len(self.north_mps)})"
            )
        if any(b <= a for a, b in zip(self.altitudes_m, self.altitudes_m[1:], strict=False)):
            raise ValueError(f"altitudes_m = {list(self.altitudes_m)} must be strictly increasing")
        return self


class TruthDescentConfig(_Section):
    """Gains of edl.truth.phases.TruthDescentController (documented there)."""

    time_constant_s: bounded(Duration_s, hi=1000.0) = 8.0
    max_descent_speed_mps: bounded(Speed_mps, lo_open=True) = 90.0
    touchdown_speed_mps: bounded(Speed_mps, lo_open=True, hi=100.0) = 0.75
    velocity_gain_per_s: Gain_per_s = 1.5
    attitude_bandwidth_radps: AngularRate_radps = 1.5
    attitude_damping: Damping = 0.9


class PhasesConfig(_Section):
    """EDL event triggers (edl.truth.phases). Mach from the wind-relative speed; altitude above ground."""

    deploy_mach: Mach = 1.7
    deploy_max_altitude_m: Altitude_m = 13_000.0
    heatshield_delay_s: bounded(Duration_s, hi=3600.0) = 20.0
    heatshield_max_mach: Mach = 0.8
    backshell_altitude_m: Altitude_m = 2000.0
    powered_descent_delay_s: bounded(NonNegDuration_s, hi=3600.0) = 1.0
    truth_descent: TruthDescentConfig = TruthDescentConfig()


class DynamicTrajectory(_Section):
    """Initial state for a physics descent (site frame N = local ENU at the landing site)."""

    mode: Literal["dynamic"] = "dynamic"
    altitude_m: Altitude_m = 12_000.0
    east_m: Offset_m = -3000.0
    north_m: Offset_m = 0.0
    speed_mps: bounded(Speed_mps, lo_open=True) = 470.0
    flight_path_angle_deg: bounded(Angle_deg, lo=-90.0, hi=0.0, why="0 = level, -90 = straight down") = -25.0
    heading_deg: Angle_deg = 90.0
    """Direction of the horizontal velocity, degrees clockwise from north (90 = towards east)."""
    spin_rate_dps: SpinRate_dps = 0.0
    """Spin about the body symmetry axis z_B, deg/s (the heat shield faces the air-relative velocity)."""
    canopy_open: bool = False
    """(aero_model "tables") start hanging under the open parachute, for a segment that begins under the
    canopy: the canopy inflated, trailing the stack along its air-relative velocity with the riser taut (line
    stretch and inflation done, not the opening shock of a deployment), the sequencer in its parachute phase
    from t = 0 (the deploy event at t = 0). False: the parachute packed, the mortar firing when the deploy
    trigger holds."""


class PrescribedTrajectory(_Section):
    """The paper's run as prescribed (mocap) motion: see edl.truth.world.PrescribedDescent.

    The altitude decays exponentially from ``start_altitude_m`` to ``end_altitude_m`` with initial downward
    speed ``initial_descent_speed_mps`` (constant relative rate hdot / (h - h_end)); the horizontal offset
    shrinks with the same law; the body spins at ``spin_rate_dps`` about its axis, which cones at
    ``coning_deg`` around the vertical. No physical vehicle can brake like this: it is prescribed.
    """

    mode: Literal["prescribed"] = "prescribed"
    start_altitude_m: Altitude_m = 55_000.0
    end_altitude_m: Altitude_m = 20.0
    initial_descent_speed_mps: bounded(Speed_mps, lo_open=True) = 7000.0
    start_east_m: Offset_m = 2000.0
    start_north_m: Offset_m = -1500.0
    spin_rate_dps: SpinRate_dps = 45.0
    coning_deg: bounded(Angle_deg, lo=0.0, hi=60.0, hi_open=True) = 3.0
    coning_rate_dps: SpinRate_dps = 10.0

    @model_validator(mode="after")
    def _order(self) -> PrescribedTrajectory:
        if self.end_altitude_m >= self.start_altitude_m:
            raise ValueError(
                f"end_altitude_m = {self.end_altitude_m} must be below start_altitude_m = {self.start_altitude_m}"
            )
        return self


Trajectory = Annotated[DynamicTrajectory | PrescribedTrajectory, Field(discriminator="mode")]


class CameraConfig(_Section):
    """Down-looking navigation camera (the paper's Table 1: 30 deg, 512 x 512)."""

    fovy_deg: bounded(Angle_deg, lo=0.0, lo_open=True, hi=180.0, hi_open=True) = 30.0
    width: int = Field(512, ge=8, le=MAX_RENDER_SIDE)
    height: int = Field(512, ge=8, le=MAX_RENDER_SIDE)
    mount_tilt_deg: bounded(Angle_deg, lo=-80.0, hi=80.0) = 0.0
    """Rotation of the boresight from -z_B about the camera's x axis, degrees."""
    exposure_s: bounded(Duration_s, hi=1.0) = 0.002
    offscreen_width: int | None = Field(None, ge=8, le=MAX_RENDER_SIDE)
    offscreen_height: int | None = Field(None, ge=8, le=MAX_RENDER_SIDE)
    """Offscreen framebuffer (MuJoCo visual/global offwidth, offheight); defaults to the camera size."""

    @model_validator(mode="after")
    def _fits(self) -> CameraConfig:
        for side in ("width", "height"):
            buf = getattr(self, f"offscreen_{side}")
            if buf is not None and buf < getattr(self, side):
                raise ValueError(
                    f"{side} = {getattr(self, side)} px does not fit the offscreen buffer offscreen_{side} = "
                    f"{buf} px; raise offscreen_{side} to >= {getattr(self, side)} or leave it unset"
                )
        return self

    @property
    def buffer_size(self) -> tuple[int, int]:
        return (self.offscreen_width or self.width, self.offscreen_height or self.height)


class Scenario(_Section):
    scenario: ScenarioMeta
    sim: SimConfig = SimConfig()
    vehicle: VehicleConfig = VehicleConfig()
    parachute: ParachuteConfig = ParachuteConfig()
    environment: EnvironmentConfig = EnvironmentConfig()
    wind: WindConfig = WindConfig()
    phases: PhasesConfig = PhasesConfig()
    trajectory: Trajectory = DynamicTrajectory()
    camera: CameraConfig = CameraConfig()
    sensor: dict[str, Any] = Field(default_factory=dict)
    terrain: dict[str, Any] = Field(default_factory=dict)
    bank: dict[str, Any] = Field(default_factory=dict)
    link: dict[str, Any] = Field(default_factory=dict)
    guidance: dict[str, Any] = Field(default_factory=dict)
    nav: dict[str, Any] = Field(default_factory=dict)
    map: dict[str, Any] = Field(default_factory=dict)
    """The onboard map the bank planner trains on (edl.config.map, edl.ground.onboard_map)."""
    source: str | None = Field(None, exclude=True)
    """Where the scenario came from (path), for messages."""
    _tables: Tables | None = PrivateAttr(None)

    @model_validator(mode="before")
    @classmethod
    def _trajectory_mode(cls, data: Any) -> Any:
        """A ``[trajectory]`` without ``mode`` is the default, dynamic one (the discriminator needs the tag)."""
        tr = data.get("trajectory") if isinstance(data, Mapping) else None
        if isinstance(tr, Mapping) and "mode" not in tr:
            data = {**data, "trajectory": {**tr, "mode": "dynamic"}}
        return data

    @field_validator("sensor", "terrain", "bank", "link", "guidance", "nav", "map")
    @classmethod
    def _plain(cls, v: dict[str, Any]) -> dict[str, Any]:
        return dict(v)

    @model_serializer(mode="wrap")
    def _dump_without_empty_map(self, handler):
        """No ``map`` key when the table is empty (module docstring: dumps as before ``[map]`` existed)."""
        out = handler(self)
        if isinstance(out, dict) and not out.get("map"):
            out.pop("map", None)
        return out

    @property
    def tables(self) -> Tables:
        """The pass-through tables, typed (:class:`edl.config.settings.Tables`; validated at load)."""
        if self._tables is None:
            self._tables = _tables_of(self.model_dump(), self.source or self.name)
        return self._tables

    @property
    def seed(self) -> int:
        return self.scenario.seed

    @property
    def name(self) -> str:
        return self.scenario.name

    def rng(self, name: str) -> np.random.Generator:
        """The generator of component ``name`` (stable: depends on the seed and the name only)."""
        if not name:
            raise ValueError("Scenario.rng(name): name must be a non-empty string")
        digest = int.from_bytes(hashlib.blake2b(name.encode(), digest_size=8).digest(), "little")
        return np.random.default_rng(np.random.SeedSequence([self.scenario.seed, digest]))

    def with_overrides(self, **sections: dict[str, Any]) -> Scenario:
        """A copy with some sections' fields replaced (validated), e.g. ``with_overrides(wind={...})``.

        The same merge as :func:`scenario_with_overrides` (keeps ``source``, so relative paths still resolve).
        """
        return _overlay(self, sections, self.source or "<overrides>")


def _format_error(exc: ValidationError, source: str) -> str:
    lines = []
    for err in exc.errors():
        loc = [str(p) for p in err["loc"]]
        if len(loc) >= 2 and loc[0] == "trajectory" and loc[1] in ("dynamic", "prescribed"):
            loc = [loc[0], *loc[2:]]  # drop the discriminator tag pydantic inserts
        section = f"[{loc[0]}]" if loc else "[]"
        key = ".".join(loc[1:])
        value = err.get("input")
        if err["type"] == "extra_forbidden" and len(loc) == 1:
            known = ", ".join(f"[{k}]" for k in Scenario.model_fields if k != "source")
            lines.append(f"unknown section {section} (known sections: {known})")
        elif err["type"] == "extra_forbidden":
            model = _model_at(err["loc"][:-1])
            known = (
                ""
                if model is None
                else f", known keys: {', '.join(k for k in model.model_fields if k != 'source')}"
            )
            lines.append(f"{section} unknown key {key!r} (value {value!r}{known}); check the spelling")
        elif err["type"] == "missing" and not key:
            lines.append(
                f"missing section {section}" + (" (with name and seed)" if section == "[scenario]" else "")
            )
        elif err["type"] == "missing":
            lines.append(f"{section}: missing key {key!r}")
        else:
            where = f"{section} {key}" if key else section
            shown = "" if isinstance(value, dict) else f" = {value!r}"
            model = _model_at(err["loc"][:-1])
            field = None if model is None else model.model_fields.get(str(err["loc"][-1]))
            lines.append(f"{where}{shown}: {with_range(err['msg'], err['type'], field)}")
    return f"scenario {source}: " + "; ".join(lines)


_TRAJECTORY_MODES = {"dynamic": DynamicTrajectory, "prescribed": PrescribedTrajectory}


def _model_at(loc) -> type[BaseModel] | None:
    """The section model at pydantic location ``loc`` (None where it is not a model)."""
    model: type[BaseModel] | None = Scenario
    for part in loc:
        if part in _TRAJECTORY_MODES:
            model = _TRAJECTORY_MODES[part]
            continue
        field = None if model is None else model.model_fields.get(str(part))
        ann = None if field is None else field.annotation
        model = ann if isinstance(ann, type) and issubclass(ann, BaseModel) else None
    return model


def _base_dir(source: str | None) -> Path | None:
    """Folder that a scenario's relative paths resolve against: its file's (as edl.terrain does)."""
    return Path(source).parent if source else None


def _tables_of(data: dict[str, Any], source: str) -> Tables:
    try:
        return validate_tables(data, _base_dir(source))
    except ScenarioError as exc:
        raise ScenarioError(f"scenario {source}: {exc}") from exc


def _validate(data: dict[str, Any], source: str) -> Scenario:
    """Every section and table validated: the typed sections by pydantic, the pass-through tables by
    :func:`edl.config.settings.validate_tables` (kept typed in ``scenario.tables``)."""
    try:
        sc = Scenario.model_validate({**data, "source": source})
    except ValidationError as exc:
        raise ScenarioError(_format_error(exc, source)) from exc
    sc._tables = _tables_of(sc.model_dump(), source)
    return sc


def merge_tables(base: Mapping, over: Mapping) -> dict:
    """``over`` laid on ``base``: tables merge key by key, every other value (arrays too) replaces.

    The one merge of scenario data (``extends``, overrides). Lists and tables are deep-copied, so the result
    shares nothing mutable with either input.
    """
    out = {k: copy.deepcopy(v) if isinstance(v, dict | list) else v for k, v in base.items()}
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = merge_tables(out[k], v)
        elif isinstance(v, Mapping):
            out[k] = copy.deepcopy(dict(v))
        else:
            out[k] = copy.deepcopy(v) if isinstance(v, list) else v
    return out


def _check_sections(sections: Any, what: str) -> None:
    """ScenarioError unless ``sections`` is a mapping of the scenario's section names."""
    if not isinstance(sections, Mapping):
        raise ScenarioError(f"{what}: expected a mapping of sections, got {type(sections).__name__}")
    known = [k for k in Scenario.model_fields if k != "source"]
    unknown = sorted(str(k) for k in sections if k not in known)
    if unknown:
        raise ScenarioError(f"{what}: unknown section(s) {unknown}; known sections: {sorted(known)}")


def _overlay(sc: Scenario, overrides: Mapping, source: str) -> Scenario:
    _check_sections(overrides, "overrides")
    return _validate(merge_tables(sc.model_dump(), overrides), source)


def scenario_with_overrides(scenario: Scenario | str | Path, overrides: Mapping | None) -> Scenario:
    """Deep-merge a nested TOML-shaped dict into the scenario (:func:`merge_tables`) and re-validate.

    ``overrides`` like ``{"wind": {"sigma_horizontal_mps": 3.0}, "nav": {...}}``; ``scenario`` a Scenario or
    a path / embedded name. Unknown sections or keys raise :class:`ScenarioError` naming them.
    """
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    if not overrides:
        return sc
    return _overlay(sc, overrides, (sc.source or sc.name) + " + overrides")


def scenario_with_tables(scenario: Scenario | str | Path, tables: Mapping) -> Scenario:
    """The scenario with whole sections replaced (not merged, as :func:`scenario_with_overrides` does) and
    re-validated: ``{"trajectory": {"mode": "prescribed", ...}}`` switches the trajectory mode, whose
    dynamic keys an overlay would keep. Unknown sections raise :class:`ScenarioError` naming them."""
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    _check_sections(tables, "tables")
    data = {**sc.model_dump(), **{k: dict(v) if isinstance(v, Mapping) else v for k, v in tables.items()}}
    return _validate(data, (sc.source or sc.name) + " + replaced " + ", ".join(sorted(tables)))


def available_scenarios() -> list[str]:
    """Names of the embedded scenarios."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def _resolve_path(path_or_name: str | Path, base_dir: Path | None = None) -> Path:
    """The file of a ``.toml`` path or an embedded scenario name; a relative path resolves against
    ``base_dir`` (the extending file's folder) where given, else the working directory."""
    path = Path(path_or_name)
    if base_dir is not None and not path.is_absolute():
        path = base_dir / path
    if path.suffix != ".toml" and not path.exists():
        path = SCENARIO_DIR / f"{path_or_name}.toml"
        if not path.exists():
            raise ScenarioError(
                f"scenario {str(path_or_name)!r}: no such file and no embedded scenario of that name "
                f"(embedded: {', '.join(available_scenarios())})"
            )
    if not path.is_file():
        where = "" if base_dir is None else " (relative paths resolve against the extending file's folder)"
        raise ScenarioError(f"scenario {str(path)!r}: no such file{where}")
    return path


def _read_text(path: Path) -> str:
    """A scenario file's text: ScenarioError (not OSError / UnicodeDecodeError) where it cannot be read."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ScenarioError(f"scenario {str(path)!r}: cannot be read: {exc.strerror or exc}") from exc
    return _decode(raw, str(path))


def _decode(raw: bytes, source: str) -> str:
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(
            f"scenario {source}: not a text file (byte {exc.start} is not UTF-8); a scenario is a UTF-8 TOML file"
        ) from exc


def _raw(text: str, source: str, seen: tuple[str, ...] = ()) -> dict[str, Any]:
    """TOML data of a scenario with its ``extends`` chain resolved.

    A scenario may start with ``extends = "<embedded name or .toml path>"``: its tables are laid over the
    base scenario's (key by key; arrays and values replace), so a variant states only what differs. A
    relative path resolves against the extending file's folder (``source``'s), not the working directory.
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"scenario {source}: not valid TOML: {exc}") from exc
    if not data:
        raise ScenarioError(
            f"scenario {source}: the file is empty (no keys or tables); a scenario needs [scenario] with name "
            f'and seed, or extends = "<embedded name or .toml path>"'
        )
    base = data.pop("extends", None)
    if base is None:
        return data
    if not isinstance(base, str) or not base:
        raise ScenarioError(f"scenario {source}: extends = {base!r}: expected a scenario name or .toml path")
    base_dir = None if source.startswith("<") else _base_dir(source)
    try:
        path = _resolve_path(base, base_dir)
    except ScenarioError as exc:
        raise ScenarioError(f"scenario {source}: extends = {base!r}: {exc}") from exc
    key = str(path.resolve())
    if key in seen:
        raise ScenarioError(f"scenario {source}: extends {base!r} forms a cycle ({' -> '.join(seen)})")
    base_data = _raw(_read_text(path), str(path), (*seen, key))
    return merge_tables(base_data, data)


def parse_scenario(text: str | bytes, source: str = "<string>") -> Scenario:
    """Validate a scenario from TOML text (``extends`` resolved, see :func:`_raw`; bytes must be UTF-8)."""
    if isinstance(text, bytes | bytearray):
        text = _decode(bytes(text), source)
    if not isinstance(text, str):
        raise ScenarioError(f"scenario {source}: expected TOML text, got {type(text).__name__}")
    return _validate(_raw(text, source), source)


def load_scenario(path_or_name: str | Path = DEFAULT_SCENARIO) -> Scenario:
    """Load a scenario from a ``.toml`` path or by the name of an embedded one (see available_scenarios)."""
    path = _resolve_path(path_or_name)
    return parse_scenario(_read_text(path), source=str(path))
