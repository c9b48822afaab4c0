"""The co-simulation runner: truth world, camera, MOC, CAN link, navigation and guidance on one clock.

:func:`run_scenario` flies one scenario end to end and returns a :class:`RunSummary`; :class:`Simulation`
is the loop itself. Everything runs on one **integer-nanosecond clock** advanced in physics steps
(``[sim] physics_step_ns``); every component runs on a tick that is a whole number of physics steps
(a rate that does not divide is refused with a :class:`~edl.errors.ScenarioError` naming it):

=============  =========================================  ==================================================
component      rate                                       what runs
=============  =========================================  ==================================================
physics        ``physics_step_ns``                        MuJoCo step (drag, wind, engines), EDL sequencer
link           ``[link] rate_hz`` (default: every step)   ``MocNode.step`` (MOC I/O, fixes paced 1 per ms),
                                                          ``GncAdapter.poll`` -> fixes into the nav filter
IMU / nav      ``nav_rate_hz``                            one IMU sample (mean specific force and rate over
                                                          the interval, + bias + noise) -> ``NavFilter.imu``;
                                                          GNC_STATE_HINT (estimate) -> MOC
altimeter      ``[nav] altimeter_rate_hz``                radar slant range + noise -> ``NavFilter.altimeter``
camera         ``camera_rate_hz``                         MuJoCo render (terrain LOD) -> ``edl.sensor``
MOC frames     ``moc_rate_hz`` (a multiple of the camera  frame -> MOC video port (``MocNode.submit_frame``)
               period)
guidance       ``guidance_rate_hz``                       ``PoweredDescentGuidance.step`` on the nav estimate
                                                          -> thrust vector -> attitude control + allocation
                                                          -> 8 engine throttles (powered descent only)
=============  =========================================  ==================================================

Flight software vs truth (Basilisk's split): the nav filter, guidance law, attitude control and the GN&C
side of the link only see measurements (IMU, altimeter, CAN fixes) and their own estimates; truth is read
only by the sensor models and by telemetry.

Models owned here:

- **IMU** (``[nav]``): the world gives the true specific force and body rate after every physics step;
  the IMU sample of interval ``[t_k, t_k+1)`` is their mean over the interval (an integrating,
  delta-velocity IMU), plus a turn-on bias drawn once (``accel_bias_sigma_mps2``, ``gyro_bias_sigma_radps``),
  a bias random walk and white noise of the filter's own densities, from ``scenario.rng("imu")``. It is
  delivered at ``t_k+1`` stamped ``t_k`` (the filter holds a sample over ``[t_k, t_k+1)``).
- **Radar altimeter**: the world's slant range from the ``radar`` site along -z_B plus the site's 0.5 m
  offset along the beam (the filter measures from the body origin), plus N(0, sigma) noise; used after
  heat-shield separation and within ``[altimeter_min_range_m, altimeter_max_range_m]``.
- **Initial navigation error**: the estimate starts at truth minus ``initial_position_error_m`` (N frame),
  minus a velocity error drawn with ``initial_velocity_sigma_mps``, with attitude error drawn with
  ``initial_attitude_sigma_rad``.
- **Attitude control and allocation** (flight software, on the estimate): the engines push along +z_B, so
  the commanded thrust vector T is flown by pointing z_B along T with a PD law
  ``tau = I (w_n^2 e - 2 zeta w_n omega)`` (x, y; e = z_B x T_hat in B; the engines give no yaw torque),
  throttle from ``T . z_B`` split equally plus the differential part for tau (least squares over the
  engine lever arms, as ``edl.phases.TruthDescentController``), clipped to [0, 1].
- **Terminal descent and touchdown**: the powered-descent plan ends at rest ``[guidance] terminal_height_m``
  (20 m) above the target; the law then holds a ``terminal_rate_mps`` (0.75 m/s) descent until a footpad
  touches (engines then off), so the touchdown speed does not depend on the navigation's altitude error.
  With ``terminal_height_m = 0`` the plan ends at the target and the engines give
  ``touchdown_settle_fraction`` of the hover thrust until contact (``source == "touchdown"``).
- **Fuel and mass**: the propellant burned, ``sum |T| dt / (Isp g0)`` of the thrust produced, is taken off
  the lander's MuJoCo mass after every physics step (:meth:`edl.world.World.set_lander_mass`); the flight
  software's mass estimate (guidance, attitude-control inertia) integrates the same figure from its own
  throttle commands (ideal engines: commanded = delivered). Empty tanks (``[guidance] propellant_kg``) flame
  the engines out. The plan's thrust bound is ``[guidance] plan_thrust_fraction`` of the maximum (0.9); the
  tracking loop has the rest.

The MOC (``correlator.device.MocDevice``) runs inside ``edl.link.MocNode`` as its processor
(:class:`MocProcessor`): the GN&C state hint (altitude, ``q_BN``) gives ``NavHint.altitude_m``,
``NavHint.rotation_deg`` (``edl.bank_plan.scene_rotation_deg`` of the camera attitude: the virtual camera's
derotation) and ``NavHint.camera_R_NC`` (the tracker's attitude-aided prediction); each tracker fix goes out
as a link ``Fix`` with ``landmark_id`` = the index of its landmark in ``bank.landmark_ids``, (dx, dy) = its
pixel minus the landmark's reference pixel and the *frame-referred* PSR ``psr / px_scale`` (a peak on a
virtual frame zoomed by z is 1/z times less precise in frame pixels), valid when in LOCK. The GN&C rebuilds
the pixel as ``ref_px + (dx, dy)``, takes ``r_LN_N`` from the bank manifest and the pixel covariance from
the PSR (``correlator.tracker.psr_to_sigma_px``) and calls ``NavFilter.landmarks`` at the exposure time.

The filter bank is ``edl.bank_plan.build_bank`` for the *nominal* scenario (the one given to
:func:`run_scenario` before ``overrides``, with only the ``[bank]``, ``[terrain]`` and ``[camera]``
overrides applied: a pre-launch bank does not know the dispersions), cached on disk by content hash
under ``<cache>/bank/<hash>/`` (``$MOC_SIM_CACHE`` or ``~/.cache/moc-sim``), built in a child process so
its pyrender EGL context never meets the flight camera's.

Determinism: every random draw comes from ``scenario.rng(<component>)`` (or a ``torch.Generator``
seeded from it); the same scenario and seed give identical telemetry bytes (``edl.telemetry``).
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from edl.errors import MocSimError, ScenarioError
from edl.scenario import Scenario, _validate, load_scenario

NAV_SENSORS = ("imu", "imu+alt", "imu+alt+moc")
STANDARD_GRAVITY = 9.80665
RADAR_BEAM_OFFSET_M = 0.5
"""The radar site sits 0.5 m below the body origin along the beam (-z_B) (models/vehicle/vehicle.xml)."""

Vec3 = tuple[float, float, float]


# ------------------------------------------------------------------------------------------ settings
class _Table(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class NavSettings(_Table):
    """The scenario's ``[nav]`` table: sensor truth models and the filter's tuning (SI)."""

    initial_position_error_m: Vec3 = (2400.0, -1800.0, 0.0)
    """Truth minus estimate at the start, N frame, m (3 km horizontal by default, the bar's case)."""
    initial_position_sigma_m: Vec3 = (2000.0, 2000.0, 300.0)
    initial_velocity_sigma_mps: float = Field(1.0, gt=0)
    initial_attitude_sigma_rad: float = Field(2e-3, gt=0)
    accel_noise_density: float = Field(2e-3, gt=0)
    """m/s^2/sqrt(Hz) (velocity random walk), truth and filter."""
    gyro_noise_density: float = Field(1e-4, gt=0)
    accel_bias_rw: float = Field(1e-4, gt=0)
    gyro_bias_rw: float = Field(1e-6, gt=0)
    accel_bias_sigma_mps2: float = Field(5e-3, ge=0)
    gyro_bias_sigma_radps: float = Field(1e-5, ge=0)
    altimeter_rate_hz: float = Field(10.0, gt=0)
    altimeter_sigma_m: float = Field(1.0, gt=0)
    altimeter_min_range_m: float = Field(5.0, ge=0)
    altimeter_max_range_m: float = Field(20_000.0, gt=0)
    altimeter_terrain: Literal["map", "flat"] = "map"
    """Flight software's ground model for the range: "map" = the onboard site map (the terrain levels with a
    grid of ``altimeter_map_spacing_m`` or coarser, bilinear), "flat" = flat ground at the target's height."""
    altimeter_map_spacing_m: float = Field(32.0, gt=0)
    altimeter_map_sigma_m: float = Field(1.5, ge=0)
    """Height error of the onboard map (measured: the 32 m level is 1.1 m rms from the 2 m truth)."""
    gate_probability: float = Field(0.9999, gt=0, lt=1)
    history_s: float = Field(2.0, gt=0)
    iterations: int = Field(3, ge=1, le=50)
    psr_sigma_c_px: float = Field(50.0, gt=0)
    """Fix pixel sigma = clip(c / PSR, 0.1, 5) px (correlator.tracker; PSR frame-referred), used by the
    navigation and the MOC's tracker alike. Calibrated with ``correlator.tracker.fit_psr_sigma_c`` on the
    LOCK fixes of a mars-edl descent against truth (seed 20260412, 2514 fixes: c = 50; per-axis rms 0.14 /
    0.39 / 1.0 / 1.5 px at PSR > 200 / 100-200 / 50-100 / 20-50 vs c/PSR 0.18 / 0.33 / 0.63 / 1.4). The old
    c = 10 made the fixes 5x over-confident: the filter converged 20-30 m off at 8 km with a 5 m sigma."""
    acquisition_sigma_px: float = Field(30.0, gt=0)
    """Fixes predicted more uncertain than this (px) need a consistent set of landmarks (guidance.nav);
    ``inf`` = gate each fix alone."""
    acquisition_min_landmarks: int = Field(2, ge=2)


class GuidanceSettings(_Table):
    """The scenario's ``[guidance]`` table: target, powered-descent law and attitude control (SI)."""

    target_east_m: float = 0.0
    target_north_m: float = 0.0
    isp_s: float = Field(225.0, gt=0)
    propellant_kg: float = Field(400.0, gt=0)
    thrust_min_fraction: float = Field(0.2, gt=0, lt=1)
    # The plan may use this fraction of the engines' maximum thrust; the tracking loop, the fallbacks and the
    # terminal descent may use all of it (guidance.law.GuidanceConfig.plan_thrust_fraction).
    plan_thrust_fraction: float = Field(0.9, gt=0, le=1)
    plan_tilt_margin_deg: float = Field(0.0, ge=0, lt=90)
    """The plan's tilt cone is tilt_max_deg minus this; the commands may use the full cone."""
    glide_slope_deg: float = Field(5.0, ge=0, le=89)
    tilt_max_deg: float = Field(40.0, gt=0, le=90)
    n_intervals: int = Field(30, ge=5, le=400)
    solve_period_s: float = Field(1.0, gt=0)
    freeze_tgo_s: float = Field(3.0, ge=0)
    tf_max_s: float = Field(150.0, gt=1)
    attitude_bandwidth_radps: float = Field(2.0, gt=0)
    attitude_damping: float = Field(0.9, gt=0)
    touchdown_settle_fraction: float = Field(0.85, gt=0, lt=1)
    terminal_height_m: float = Field(20.0, ge=0)
    terminal_rate_mps: float = Field(0.75, gt=0, le=5)


class LinkSettings(_Table):
    """The scenario's ``[link]`` table: link tick and the fault mix on the MOC's transmit side."""

    rate_hz: float | None = Field(None, gt=0)
    """Link tick (MocNode.step + GncAdapter.poll); None = every physics step."""
    psr_threshold: float = Field(7.0, ge=0, le=655.35)
    faults: dict[str, Any] = Field(default_factory=dict)
    """edl.link.FaultConfig fields (times in ns), e.g. ``bus_off_windows = [[30_000_000_000, 200_000_000]]``."""
    max_fix_age_ms: float = Field(50.0, gt=0)
    predict_pixels: bool = True
    """The MOC predicts landmark pixels from the hint's position estimate (gating, scheduling); False = blind."""
    moc_filter_rate_hz: float = Field(1000.0, gt=0)
    """Filter correlations per second of the MOC device (seed: 1000); budget = rate / moc_rate_hz per frame."""
    moc_min_safe_tracks: int = Field(2, ge=0, le=8)
    """The MOC schedules acquisition while fewer locks are *safe* (correlator.tracker, hand-off): 2 keeps a
    second landmark locked beside the first, so a lock lost to a manoeuvre (the powered-descent pitch-over
    drops one landmark's PSR 167 -> 44 within 0.4 s) or at its band's end leaves no gap."""
    moc_zoom_sigma_m: float = Field(1.0, ge=0)
    """Height error of the hint the MOC's virtual camera brackets (correlator.device.DeviceConfig.zoom_sigma_m;
    0 = off): at 20 m the nav's height is 0.4-1 m off, a 2-5 % zoom error that moved the site's fixes by
    0.9-1.8 px (median, mars-edl 20-50 m)."""


class SensorSettings(_Table):
    """The scenario's ``[sensor]`` table: which edl.sensor effects act on the flight frames.

    Each sub-table is the keyword arguments of the edl.sensor config of that name (``haze``, ``spin``,
    ``jitter``, ``defocus``, ``specks``, ``detector``); ``false`` disables one. Defaults: spin blur and the
    detector on, the rest off (edl.sensor.SensorConfig).
    """

    haze: dict | bool = False
    spin: dict | bool = True
    jitter: dict | bool = False
    defocus: dict | bool = False
    specks: dict | bool = False
    detector: dict | bool = True
    thumbnail_every: int = Field(5, ge=1)
    """Every n-th MOC frame is kept as a 128 px thumbnail in the telemetry (video)."""


def _table(model: type[_Table], scenario: Scenario, section: str) -> Any:
    data = getattr(scenario, section)
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        parts = []
        for err in exc.errors():
            key = ".".join(str(p) for p in err["loc"])
            if err["type"] == "extra_forbidden":
                known = ", ".join(model.model_fields)
                parts.append(f"unknown key {key!r} (known keys: {known})")
            else:
                parts.append(f"{key} = {err.get('input')!r}: {err['msg']}")
        raise ScenarioError(
            f"scenario {scenario.source or scenario.name}: [{section}] " + "; ".join(parts)
        ) from exc


def settings_of(scenario: Scenario) -> dict[str, Any]:
    """Validate the runner's pass-through tables ([nav], [guidance], [link], [sensor]); ScenarioError if bad."""
    out = {
        "nav": _table(NavSettings, scenario, "nav"),
        "guidance": _table(GuidanceSettings, scenario, "guidance"),
        "link": _table(LinkSettings, scenario, "link"),
        "sensor": _table(SensorSettings, scenario, "sensor"),
    }
    from edl.bank_plan import BankPlanConfig
    from edl.link import FaultConfig

    BankPlanConfig.from_dict(scenario.bank)
    try:
        FaultConfig.from_mapping(dict(out["link"].faults))
    except MocSimError as exc:
        raise ScenarioError(f"scenario {scenario.name}: [link] faults: {exc}") from exc
    return out


# ------------------------------------------------------------------------------------------ overrides
def _deep_merge(base: dict, over: Mapping, where: str) -> dict:
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value, f"{where}.{key}" if where else key)
        else:
            out[key] = copy.deepcopy(value) if isinstance(value, dict | list) else value
    return out


def scenario_with_overrides(scenario: Scenario | str | Path, overrides: Mapping | None) -> Scenario:
    """Deep-merge a nested TOML-shaped dict into the scenario and re-validate.

    ``overrides`` like ``{"wind": {"sigma_horizontal_mps": 3.0}, "nav": {...}}``. Unknown sections or keys
    raise :class:`ScenarioError` naming them (the typed sections by pydantic, the runner's pass-through
    tables by :func:`settings_of`).
    """
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    if not overrides:
        return sc
    if not isinstance(overrides, Mapping):
        raise ScenarioError(f"overrides: expected a mapping of sections, got {type(overrides).__name__}")
    known = set(Scenario.model_fields) - {"source"}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise ScenarioError(f"overrides: unknown section(s) {unknown}; known sections: {sorted(known)}")
    data = _deep_merge(sc.model_dump(), overrides, "")
    out = _validate(data, (sc.source or sc.name) + " + overrides")
    settings_of(out)
    return out


# ------------------------------------------------------------------------------------------ summary
@dataclass(frozen=True)
class RunSummary:
    """Outcome of one run (SI). ``to_dict()`` is JSON-safe (NaN -> None).

    landing_error_m: horizontal distance touchdown -> target (or final position -> target if not landed).
    touchdown_speed_mps: vertical speed at first footpad contact (NaN if not landed).
    fuel_kg: propellant of the thrust produced (module docstring). lock_fraction: MOC frames with at least
    one landmark in LOCK / MOC frames processed (0 without the MOC).
    fixes_received: MOC fixes accepted by the link adapter; fixes_used: accepted by the nav filter;
    fixes_rejected: received - used (not valid in the MOC's judgement, gated, stale or outside the image).
    nav_error_final_m: |estimate - truth| position at the end. sim_s: simulated seconds; wall_s: wall time.
    """

    scenario: str
    seed: int
    nav_sensors: str
    landed: bool
    landing_error_m: float
    touchdown_speed_mps: float
    fuel_kg: float
    lock_fraction: float
    fixes_received: int
    fixes_used: int
    fixes_rejected: int
    nav_error_final_m: float
    sim_s: float
    wall_s: float
    telemetry_sha256: str | None

    def to_dict(self) -> dict:
        out = asdict(self)
        for k, v in out.items():
            if isinstance(v, float) and not math.isfinite(v):
                out[k] = None
        return out

    def format(self) -> str:
        """Human-readable summary lines."""
        land = (
            f"landed {self.landing_error_m:.2f} m from the target, touchdown {self.touchdown_speed_mps:.2f} m/s"
            if self.landed
            else f"NOT landed (final position {self.landing_error_m:.1f} m from the target)"
        )
        return "\n".join(
            [
                f"{self.scenario} seed {self.seed} sensors {self.nav_sensors}: {land}",
                f"  fuel {self.fuel_kg:.1f} kg, MOC lock {100 * self.lock_fraction:.1f} % of frames, fixes "
                f"received {self.fixes_received}, used {self.fixes_used}, rejected {self.fixes_rejected}",
                f"  final nav error {self.nav_error_final_m:.2f} m; {self.sim_s:.1f} s simulated in "
                f"{self.wall_s:.1f} s wall ({self.sim_s / max(self.wall_s, 1e-9):.2f}x real time)",
            ]
        )


# ------------------------------------------------------------------------------------------ helpers
def steps_per(rate_hz: float, step_ns: int, name: str) -> int:
    """Physics steps per tick of ``rate_hz``; ScenarioError naming ``name`` if the period does not divide."""
    period = 1e9 / rate_hz
    steps = period / step_ns
    if abs(period - round(period)) > 1e-6 or abs(steps - round(steps)) > 1e-9 or round(steps) < 1:
        raise ScenarioError(
            f"{name} = {rate_hz} Hz does not divide into the physics step: its period {period:.6g} ns is "
            f"{steps:.6g} steps of physics_step_ns = {step_ns} ns; choose a rate whose period is a whole "
            f"number (>= 1) of physics steps"
        )
    return round(steps)


def cache_dir() -> Path:
    from edl.terrain import default_cache_dir

    return Path(default_cache_dir())


def camera_axes_B(world) -> tuple[np.ndarray, np.ndarray]:
    """(R_BC, r_CB_B) of the flight camera in MuJoCo's camera convention (looks along -z_C), body frame."""
    from edl.world import quat_to_mat

    m = world.model
    cid = world.camera_id
    if m.body(m.cam_bodyid[cid]).name != "vehicle":
        raise MocSimError("the nav camera must be mounted on the 'vehicle' body")
    return quat_to_mat(m.cam_quat[cid]), np.array(m.cam_pos[cid], dtype=np.float64)


def sensor_config(settings: SensorSettings, scenario: Scenario, f_px: float):
    """edl.sensor.SensorConfig from the ``[sensor]`` table (exposure from ``[camera] exposure_s``)."""
    from edl import sensor as S

    kinds = {
        "haze": S.HazeConfig,
        "spin": S.SpinBlurConfig,
        "jitter": S.JitterConfig,
        "defocus": S.DefocusConfig,
        "specks": S.SpeckConfig,
        "detector": S.DetectorConfig,
    }
    kw = {}
    for name, cls in kinds.items():
        v = getattr(settings, name)
        if v is False:
            kw[name] = None
        elif v is True:
            kw[name] = cls()
        else:
            try:
                kw[name] = cls(**v)
            except TypeError as exc:
                raise ScenarioError(f"[sensor] {name}: {exc}") from exc
    return S.SensorConfig(exposure_s=scenario.camera.exposure_s, f_px=f_px, **kw)


# ------------------------------------------------------------------------------------------ the bank
def bank_scenario(base: Scenario, overrides: Mapping | None) -> Scenario:
    """The scenario the pre-launch bank is planned for: ``base`` with only [bank]/[terrain]/[camera] overrides."""
    keep = {k: v for k, v in (overrides or {}).items() if k in ("bank", "terrain", "camera")}
    return scenario_with_overrides(base, keep) if keep else base


def _code_digest(path: Path) -> bytes:
    """SHA-256 of a module's code without its docstrings and comments (its AST): editing the prose of a
    planner module does not invalidate the cached banks, any change to what it computes does."""
    import ast

    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (
            isinstance(body, list)
            and body
            and isinstance(body[0], ast.Expr)
            and isinstance(body[0].value, ast.Constant)
            and isinstance(body[0].value.value, str)
        ):
            node.body = body[1:] or [ast.Pass()]
    return hashlib.sha256(ast.dump(tree).encode()).digest()


def bank_key(scenario: Scenario) -> str:
    """Content hash of everything the bank planner reads (nominal flight, terrain, camera, bank, seed).

    With the guided nominal (``[bank] nominal = "guided"``, a physics descent) that includes the
    ``[guidance]`` table and the closed loop's code (the nominal flies on the true state: ``[nav]`` is not
    read)."""
    from edl.bank_plan import BankPlanConfig

    data = scenario.model_dump(mode="json")
    guided = (
        BankPlanConfig.from_dict(scenario.bank).nominal == "guided" and scenario.trajectory.mode == "dynamic"
    )
    for k in ("nav", "link", "sensor") if guided else ("nav", "guidance", "link", "sensor"):
        data.pop(k, None)
    data["scenario"].pop("description", None)
    data.pop("source", None)  # where it was read from, not what it says
    src = Path(__file__).resolve().parent
    code = hashlib.sha256()
    names = ["bank_plan.py", "pyrender_view.py", "terrain_scene.py", "world.py", "phases.py"]
    if guided:
        names += ["sim.py", "camera.py", "environment.py"]
    paths = [src / n for n in names]
    paths += [
        src.parent / "correlator" / n for n in ("bank.py", "otmach.py", "slm.py", "tuning.py", "warp.py")
    ]
    if guided:
        paths += [src.parent / "guidance" / n for n in ("law.py", "nav.py", "rotation.py")]
    for path in paths:
        code.update(_code_digest(path))
    blob = json.dumps({"scenario": data, "code": code.hexdigest()}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:32]


def _build_bank_child(scenario_json: str, out_dir: str) -> None:  # runs in a spawned process
    from edl.bank_plan import build_bank, terrain_levels

    sc = Scenario.model_validate_json(scenario_json)
    bank, _, _ = build_bank(sc, terrain_levels(sc))
    bank.save(out_dir)


def scenario_bank(scenario: Scenario, *, cache: Path | None = None, log=None):
    """The scenario's filter bank (``edl.bank_plan.build_bank``), cached by :func:`bank_key`."""
    import shutil
    import subprocess
    import sys

    from correlator.bank import FilterBank

    root = (cache or cache_dir()) / "bank"
    key = bank_key(scenario)
    path = root / key
    if (path / "manifest.json").is_file():
        return FilterBank.load(path)
    tmp = root / f".{key}.partial"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.parent.mkdir(parents=True, exist_ok=True)
    if log:
        log(f"planning the filter bank for {scenario.name} (cached afterwards in {path})")
    # a child interpreter (not multiprocessing: it would re-import an unguarded __main__)
    code = (
        "import sys; from edl.sim import _build_bank_child; _build_bank_child(sys.stdin.read(), sys.argv[1])"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code, str(tmp)],
        input=scenario.model_dump_json(),
        text=True,
        capture_output=True,
        cwd=str(Path(__file__).resolve().parent.parent),
    )
    if proc.returncode != 0 or not (tmp / "manifest.json").is_file():
        tail = "\n".join(proc.stderr.strip().splitlines()[-3:])
        raise MocSimError(
            f"bank planning for scenario {scenario.name!r} failed (exit code {proc.returncode}): {tail}"
        )
    shutil.rmtree(path, ignore_errors=True)
    tmp.rename(path)
    return FilterBank.load(path)


class TruthNavigation:
    """Perfect navigation, for the planned nominal flight (``Simulation(truth_nav=True)``,
    ``edl.bank_plan``): the calls the closed loop makes on ``guidance.nav.NavFilter``, with the estimate
    the world's true state (zero biases and covariance); sensor updates are ignored. Measured why: the
    IMU + altimeter flight with ideal sensors (no bias, 1000x less noise, no initial error) still ended
    44 m off on mars-edl (130 s of dead reckoning horizontally; the cause of that drift was not
    investigated), so its low bands' footprints missed the target."""

    def __init__(self, world, counters) -> None:
        self.world = world
        self.counters = counters

    @property
    def t_ns(self) -> int:
        return int(self.world.time_ns)

    def imu(self, t_ns, f_meas, omega_meas) -> None:
        pass

    def altimeter(self, t_ns, rho) -> None:
        pass

    def landmarks(self, t_ns, fixes):
        raise MocSimError("TruthNavigation: landmark fixes are not used by the truth-state nominal")

    def estimate(self, t_ns: int | None = None):
        from guidance.nav import NavEstimate

        w = self.world
        z = np.zeros(3)
        return NavEstimate(int(w.time_ns), w.r_BN_N, w.v_BN_N, w.q_BN, z, z.copy(), np.zeros((15, 15)))


# ------------------------------------------------------------------------------------------ the MOC
class MocProcessor:
    """``edl.link.MocNode`` processor: the MOC device (bank + scheduler + correlator + tracker).

    Args:
        device: ``correlator.device.MocDevice``.
        R_BC: flight camera axes in the body frame (MuJoCo convention), for the hint's image rotation.
        site_height_m: height in N of the point the hint's altitude is measured from (the target: the
            vehicle's centre of mass at touchdown, ``FOOTPAD_DEPTH_M`` above the ground).
        ground_height_m: the terrain's height at the site (None: ``site_height_m``). The MOC's own hint
            (``NavHint``) gives the *camera's* height above it: the vehicle's altitude + ``site_height_m`` +
            the mount's lever arm − ``ground_height_m``, the height the bands are planned in (camera above
            the terrain) and the virtual camera's zoom needs (measured on mars-edl: the vehicle's altitude
            put the zoom 2.5 % off at 20 m and the bands 0.85 m high, which cut the last filter at 21 m).
        intrinsics / r_CB_B: the flight camera's pinhole and lever arm; with them the MOC predicts every
            landmark's pixel from the hint's position estimate
            (``NavHint.predicted_px``): the scheduler drops filters whose landmark is predicted outside the
            frame, and the tracker gates peaks around the prediction with
            ``sigma_px = hypot(pos_sigma / gsd, attitude_sigma_rad * f, 1 px)`` (``gsd = altitude / f``).
            Without a position estimate (``pos_sigma`` unknown) or with ``sigma_px > blind_sigma_px`` the
            search is blind (no prediction), as before a first fix.

    Landmark ids on the link are indices into ``device.bank.landmark_ids`` (unique, bank order);
    (dx, dy) is the pixel minus the landmark's reference pixel (``ref_px`` of its first filter).
    """

    def __init__(
        self,
        device,
        R_BC: np.ndarray,
        *,
        intrinsics=None,
        r_CB_B=None,
        site_height_m: float = 0.0,
        ground_height_m: float | None = None,
        attitude_sigma_rad: float = 2e-3,
        blind_sigma_px: float = 128.0,
    ) -> None:
        from correlator.tracker import TrackState

        self.device = device
        self.intrinsics = intrinsics
        self.r_CB_B = np.zeros(3) if r_CB_B is None else np.asarray(r_CB_B, dtype=np.float64)
        self.site_height_m = float(site_height_m)
        self.ground_height_m = self.site_height_m if ground_height_m is None else float(ground_height_m)
        self.attitude_sigma_rad = float(attitude_sigma_rad)
        self.blind_sigma_px = float(blind_sigma_px)
        self.predictions = 0  # frames processed with pixel predictions (the rest blind)
        self._lock = TrackState.LOCK
        self.R_BC = np.asarray(R_BC, dtype=np.float64)
        bank = device.bank
        self.landmarks = list(dict.fromkeys(bank.landmark_ids))
        self.index = {lid: i for i, lid in enumerate(self.landmarks)}
        self.ref_px = {}
        self.r_LN_N = {}
        for e in bank.entries:
            lid = e.spec.landmark_id
            self.ref_px.setdefault(lid, e.spec.ref_px)
            self.r_LN_N.setdefault(lid, e.spec.r_LN_N)
        self._lm_points = np.array([self.r_LN_N[lid] for lid in self.landmarks], dtype=np.float64).reshape(
            -1, 3
        )
        self.hint = None
        self.results: list = []  # (t_exposure_ns, FrameResult, scheduled count)

    def on_state_hint(self, hint) -> None:
        self.hint = hint

    def active_filters(self) -> int:
        s = self.device.last_schedule
        return 0 if s is None else len(s)

    def __call__(self, image: np.ndarray, t_exposure_ns: int):
        from correlator.schedule import NavHint
        from edl.bank_plan import scene_rotation_deg
        from edl.link import Fix
        from edl.world import quat_to_mat

        h = self.hint
        if h is None or not h.altitude_m > 0:
            return []
        R_NB = quat_to_mat(np.asarray(h.q_BN, dtype=np.float64))
        R_NC = R_NB @ self.R_BC
        # the hint's altitude is the vehicle's above the target; the MOC's is the camera's above the ground
        z_cam = self.site_height_m + float(h.altitude_m) + float((R_NB @ self.r_CB_B)[2])
        alt_cam = z_cam - self.ground_height_m
        if not alt_cam > 0:
            return []
        pred, sigma_px = None, 10.0
        sig_m = float(getattr(h, "pos_sigma_m", math.inf))
        if self.intrinsics is not None and math.isfinite(sig_m):
            from edl.bank_plan import project

            f = self.intrinsics.f_px
            sigma_px = math.hypot(sig_m * f / alt_cam, self.attitude_sigma_rad * f, 1.0)
            if sigma_px <= self.blind_sigma_px:
                r_BN = np.array([h.east_m, h.north_m, self.site_height_m + float(h.altitude_m)])
                uv = project(self._lm_points, self.intrinsics, r_BN + R_NB @ self.r_CB_B, R_NC)
                pred = {lid: (float(p[0]), float(p[1])) for lid, p in zip(self.landmarks, uv, strict=True)
                        if np.all(np.isfinite(p))}  # fmt: skip
                self.predictions += 1
        hint = NavHint(
            int(t_exposure_ns),
            alt_cam,
            scene_rotation_deg(R_NC),
            predicted_px=pred,
            sigma_px=sigma_px,
            ground_height_m=self.ground_height_m,
            camera_R_NC=R_NC if self.intrinsics is not None else None,
            focal_px=self.intrinsics.f_px if self.intrinsics is not None else None,
        )
        res = self.device.process(image, hint)
        self.results.append((int(t_exposure_ns), res, self.active_filters()))
        out = []
        for slot, f in enumerate(res.fixes):
            ref = self.ref_px[f.landmark_id]
            out.append(
                Fix(
                    self.index[f.landmark_id],
                    float(f.u - ref[0]),
                    float(f.v - ref[1]),
                    float(f.psr) / f.px_scale,  # frame-referred PSR: GN&C's σ = c / psr is the fix's σ
                    valid=f.state is self._lock,
                    filter_slot=slot,
                )
            )
        return out


# ------------------------------------------------------------------------------------------ simulation
_CHANNELS = itertools.count()


class Simulation:
    """One closed-loop run of a scenario (see the module docstring).

    Args:
        scenario: the validated scenario (overrides applied).
        nav_sensors: ``"imu"``, ``"imu+alt"`` or ``"imu+alt+moc"``.
        bank: the MOC's FilterBank (required with ``"moc"``; see :func:`scenario_bank`).
        record_frames: keep MOC frame thumbnails in the telemetry.
        progress: show a tqdm progress bar (simulated seconds).
        pose_log: if a list, every camera tick appends ``(t_ns, r_CN_N, R_NC, phase)`` of the true camera
            (whether or not a frame is rendered): the guided nominal the bank is planned on
            (``edl.bank_plan.nominal_trajectory``).
        truth_nav: guidance and attitude control read the true state instead of the navigation filter's
            (:class:`TruthNavigation`): the planned nominal flight. Refused with the MOC (it would not be
            used).
    """

    def __init__(
        self,
        scenario: Scenario,
        *,
        nav_sensors: str = "imu+alt+moc",
        bank=None,
        record_frames: bool = True,
        progress: bool = False,
        pose_log: list | None = None,
        truth_nav: bool = False,
    ) -> None:
        if nav_sensors not in NAV_SENSORS:
            raise ScenarioError(f"nav_sensors = {nav_sensors!r}: expected one of {list(NAV_SENSORS)}")
        if scenario.trajectory.mode != "dynamic":
            raise ScenarioError(
                f"scenario {scenario.name}: [trajectory] mode = {scenario.trajectory.mode!r}; the closed loop "
                "needs a physics descent (mode = 'dynamic'): a prescribed profile cannot be guided"
            )
        self.scenario = sc = scenario
        self.nav_sensors = nav_sensors
        self.use_alt = "alt" in nav_sensors
        self.use_moc = "moc" in nav_sensors
        if self.use_moc and bank is None:
            raise MocSimError("Simulation: nav_sensors includes 'moc' but no filter bank was given")
        self.progress = progress
        self.record_frames = record_frames
        self.pose_log = pose_log
        self.truth_nav = bool(truth_nav)
        if self.truth_nav and self.use_moc:
            raise ScenarioError(
                "Simulation: truth_nav flies guidance on the true state; the MOC's fixes would be ignored "
                "(use nav_sensors 'imu' or 'imu+alt' with truth_nav, or drop truth_nav)"
            )
        st = settings_of(sc)
        self.nav_cfg: NavSettings = st["nav"]
        self.gd_cfg: GuidanceSettings = st["guidance"]
        self.link_cfg: LinkSettings = st["link"]
        self.sensor_cfg: SensorSettings = st["sensor"]
        s = sc.sim
        dt = s.physics_step_ns
        self.dt_ns = dt
        self.every = {
            "nav": s.steps_per_tick("nav_rate_hz"),
            "guidance": s.steps_per_tick("guidance_rate_hz"),
            "camera": s.steps_per_tick("camera_rate_hz"),
            "moc": s.steps_per_tick("moc_rate_hz"),
            "altimeter": steps_per(self.nav_cfg.altimeter_rate_hz, dt, "[nav] altimeter_rate_hz"),
            "link": 1
            if self.link_cfg.rate_hz is None
            else steps_per(self.link_cfg.rate_hz, dt, "[link] rate_hz"),
        }
        if self.every["moc"] % self.every["camera"]:
            raise ScenarioError(
                f"[sim] moc_rate_hz = {s.moc_rate_hz} Hz: the MOC takes camera frames, so its period must be a "
                f"whole number of camera periods (camera_rate_hz = {s.camera_rate_hz} Hz)"
            )
        if self.every["altimeter"] % self.every["nav"]:
            raise ScenarioError(
                f"[nav] altimeter_rate_hz = {self.nav_cfg.altimeter_rate_hz} Hz: its period must be a whole "
                f"number of nav periods (nav_rate_hz = {s.nav_rate_hz} Hz)"
            )
        self.bank = bank
        self._build()

    # -------------------------------------------------------------------------------------- build
    def _build(self) -> None:
        import torch

        from edl.bank_plan import terrain_levels
        from edl.camera import CameraIntrinsics, terrain_height
        from edl.phases import EdlSequencer
        from edl.world import N_ENGINES, World
        from guidance.law import GuidanceConfig, PoweredDescentGuidance
        from guidance.nav import ImuNoise, NavConfig, NavFilter, PinholeCamera, RadarAltimeter

        sc = self.scenario
        self.levels = terrain_levels(sc)
        self.world = w = World(sc, self.levels)
        self.seq = EdlSequencer(w, sc.phases)
        cam = sc.camera
        self.intrinsics = CameraIntrinsics(cam.width, cam.height, cam.fovy_deg)
        R_BCm, r_CB_B = camera_axes_B(w)
        self.R_BC_mj = R_BCm
        f = self.intrinsics.f_px
        cu, cv = self.intrinsics.principal_point
        # guidance.nav's camera looks along +z with v down: C' = (x_C, -y_C, -z_C) of MuJoCo's camera
        pin = PinholeCamera(f, f, cu, cv, cam.width, cam.height, R_BCm @ np.diag([1.0, -1.0, -1.0]), r_CB_B)
        from edl.terrain_scene import MARS_RADIUS_M  # noqa: F401  (terrain frame is flat; see docs/sim.md)

        coarse_first = sorted(self.levels, key=lambda lv: -lv.spacing_m)

        def dem(x: float, y: float) -> float:
            return terrain_height(coarse_first, x, y)

        self.dem = dem
        nc = self.nav_cfg
        gx0, gy0 = self.gd_cfg.target_east_m, self.gd_cfg.target_north_m
        imu = ImuNoise(nc.accel_noise_density, nc.gyro_noise_density, nc.accel_bias_rw, nc.gyro_bias_rw)
        # The radar's ground model. "flat": ground at the target's height; over this valley that is metres
        # off where the beam hits (measured on mars-edl-terminal: up to 17 m with the 20-30 deg tilt of
        # powered descent), which biased the vertical estimate and then locked the altimeter out of the
        # chi-square gate (a 50 m altitude error at touchdown). "map": the onboard site map, with the map's
        # height error in the noise and the horizontal position Schmidt-considered (a lookup at a position
        # 3 km wrong must not drag the horizontal estimate along the map's slopes).
        if nc.altimeter_terrain == "map":
            onboard = [lv for lv in coarse_first if lv.spacing_m >= nc.altimeter_map_spacing_m]
            if not onboard:
                raise ScenarioError(
                    f"[nav] altimeter_map_spacing_m = {nc.altimeter_map_spacing_m}: no terrain level is that "
                    f"coarse (levels: {sorted(lv.spacing_m for lv in self.levels)} m); lower it"
                )

            def flight_map(x: float, y: float) -> float:
                return terrain_height(onboard, x, y)

            alt = RadarAltimeter(
                [0.0, 0.0, -1.0],
                nc.altimeter_sigma_m,
                terrain=flight_map,
                gradient_step_m=0.5 * onboard[-1].spacing_m,  # the finest onboard grid
                map_sigma_m=nc.altimeter_map_sigma_m,
                consider_horizontal=True,
            )
        else:
            alt = RadarAltimeter([0.0, 0.0, -1.0], nc.altimeter_sigma_m, terrain=float(dem(gx0, gy0)))
        self.nav_config = NavConfig(
            imu=imu,
            gravity_N=np.array([0.0, 0.0, -sc.environment.gravity_mps2]),
            camera=pin if self.use_moc else None,
            altimeter=alt if self.use_alt else None,
            gate_probability=nc.gate_probability,
            history_ns=round(nc.history_s * 1e9),
            iterations=nc.iterations,
            acquisition_sigma_px=nc.acquisition_sigma_px,
            acquisition_min_landmarks=nc.acquisition_min_landmarks,
        )
        rng = sc.rng("nav_init")
        e_v = rng.standard_normal(3) * nc.initial_velocity_sigma_mps
        e_th = rng.standard_normal(3) * nc.initial_attitude_sigma_rad
        from guidance.rotation import quat_exp, quat_mul

        q_est = quat_mul(w.q_BN, quat_exp(-e_th))
        sig0 = np.array(
            [
                *nc.initial_position_sigma_m,
                *([nc.initial_velocity_sigma_mps] * 3),
                *([nc.initial_attitude_sigma_rad] * 3),
                *([max(nc.accel_bias_sigma_mps2, 1e-6)] * 3),
                *([max(nc.gyro_bias_sigma_radps, 1e-9)] * 3),
            ]
        )
        self.nav = NavFilter(
            self.nav_config,
            0,
            w.r_BN_N - np.asarray(nc.initial_position_error_m),
            w.v_BN_N - e_v,
            q_est,
            np.diag(sig0**2),
        )
        if self.truth_nav:
            self.nav = TruthNavigation(w, self.nav.counters)
        # IMU truth errors
        self.imu_rng = sc.rng("imu")
        self.b_a = self.imu_rng.standard_normal(3) * nc.accel_bias_sigma_mps2
        self.b_g = self.imu_rng.standard_normal(3) * nc.gyro_bias_sigma_radps
        self.alt_rng = sc.rng("altimeter")
        # guidance
        g = self.gd_cfg
        self.m_lander = w.mass_kg["vehicle"]  # wet mass at the start; propellant burns off in run()
        self.propellant_kg = g.propellant_kg
        self.m_fsw = self.m_lander  # flight software's mass estimate (kg)
        t_max = N_ENGINES * sc.vehicle.engine_max_thrust_n
        self.t_max_engine = sc.vehicle.engine_max_thrust_n
        self.isp = g.isp_s
        gx, gy = g.target_east_m, g.target_north_m
        from edl.world import FOOTPAD_DEPTH_M

        self.target_N = np.array([gx, gy, dem(gx, gy) + FOOTPAD_DEPTH_M])
        self.law = PoweredDescentGuidance(
            GuidanceConfig(
                m_wet_kg=self.m_lander,
                m_dry_kg=self.m_lander - g.propellant_kg,
                thrust_min_N=g.thrust_min_fraction * t_max,
                thrust_max_N=t_max,
                plan_thrust_fraction=g.plan_thrust_fraction,
                plan_tilt_margin_deg=g.plan_tilt_margin_deg,
                isp_s=g.isp_s,
                gravity_N=np.array([0.0, 0.0, -sc.environment.gravity_mps2]),
                glide_slope_deg=g.glide_slope_deg,
                tilt_max_deg=g.tilt_max_deg,
                n_intervals=g.n_intervals,
                tf_max_s=g.tf_max_s,
                solve_period_ns=round(g.solve_period_s * 1e9),
                freeze_tgo_s=g.freeze_tgo_s,
                terminal_height_m=g.terminal_height_m,
                terminal_rate_mps=g.terminal_rate_mps,
            ),
            target_N=self.target_N,
        )
        pos = w.engine_pos_B
        self._ex, self._ey = pos[:, 0], pos[:, 1]
        self._sx, self._sy = float(self._ex @ self._ex), float(self._ey @ self._ey)
        self.inertia = w.lander_inertia_B
        # camera, sensor, MOC, link
        self.renderer = None
        self.sensor = None
        self.moc = self.gnc = self.moc_bus = self.gnc_bus = None
        self.processor = None
        if self.use_moc:
            from correlator.device import DeviceConfig, MocDevice
            from correlator.tracker import TrackerConfig
            from edl.link import FaultConfig, FaultyBus, GncAdapter, GncConfig, MocConfig, MocNode, SimClock
            from edl.link.bus import LinkBusConfig, open_bus

            s = sc.sim
            self.torch_gen = torch.Generator().manual_seed(int(sc.rng("sensor_frames").integers(2**62)))
            fixed = torch.Generator().manual_seed(int(sc.rng("sensor_fixed").integers(2**62)))
            self.sensor = _sensor_model(sensor_config(self.sensor_cfg, sc, f), cam.height, cam.width, fixed)
            device = MocDevice(
                self.bank,
                config=DeviceConfig(
                    frame_rate_hz=s.moc_rate_hz,
                    filter_rate_hz=self.link_cfg.moc_filter_rate_hz,
                    use_coded=True,
                    zoom_sigma_m=self.link_cfg.moc_zoom_sigma_m,
                ),
                tracker_config=TrackerConfig(
                    min_safe_tracks=self.link_cfg.moc_min_safe_tracks, psr_sigma_c=self.nav_cfg.psr_sigma_c_px
                ),
            )
            self.processor = MocProcessor(
                device,
                R_BCm,
                intrinsics=self.intrinsics if self.link_cfg.predict_pixels else None,
                r_CB_B=r_CB_B,
                site_height_m=float(self.target_N[2]),
                ground_height_m=float(dem(gx, gy)),
                attitude_sigma_rad=self.nav_cfg.initial_attitude_sigma_rad,
            )
            self.clock = SimClock(0)
            channel = f"moc-sim-{next(_CHANNELS)}-{id(self)}"
            cfg = LinkBusConfig()
            raw_moc = open_bus(cfg, channel=channel)
            raw_gnc = open_bus(cfg, channel=channel)
            self.moc_bus = FaultyBus(
                raw_moc,
                FaultConfig.from_mapping(dict(self.link_cfg.faults)),
                sc.rng("link_faults"),
                self.clock,
            )
            self.gnc_bus = raw_gnc
            self.moc = MocNode(
                self.moc_bus,
                self.processor,
                self.clock,
                config=MocConfig(initial_psr_threshold=self.link_cfg.psr_threshold),
            )
            self.gnc = GncAdapter(
                self.gnc_bus,
                self.clock,
                config=GncConfig(max_age_ns=round(self.link_cfg.max_fix_age_ms * 1e6)),
            )
            self.lm_ref_px = [self.processor.ref_px[lid] for lid in self.processor.landmarks]
            self.lm_r_N = [np.array(self.processor.r_LN_N[lid]) for lid in self.processor.landmarks]

    def close(self) -> None:
        """Release the renderer and the CAN buses (idempotent)."""
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None
        for bus in (self.moc_bus, self.gnc_bus):
            if bus is not None:
                bus.shutdown()
        self.moc_bus = self.gnc_bus = None

    # -------------------------------------------------------------------------------------- pieces
    def _imu_sample(self, f_sum: np.ndarray, w_sum: np.ndarray, n: int):
        nc, rng = self.nav_cfg, self.imu_rng
        dt = n * self.dt_ns * 1e-9
        f = f_sum / n + self.b_a + rng.standard_normal(3) * nc.accel_noise_density / math.sqrt(dt)
        om = w_sum / n + self.b_g + rng.standard_normal(3) * nc.gyro_noise_density / math.sqrt(dt)
        self.b_a = self.b_a + rng.standard_normal(3) * nc.accel_bias_rw * math.sqrt(dt)
        self.b_g = self.b_g + rng.standard_normal(3) * nc.gyro_bias_rw * math.sqrt(dt)
        return f, om

    def _attitude_throttles(self, thrust_N: np.ndarray, est, omega_meas: np.ndarray) -> np.ndarray:
        from guidance.rotation import dcm_NB

        g = self.gd_cfg
        R = dcm_NB(est.q_BN)
        z_b = R[:, 2]
        n = float(np.linalg.norm(thrust_N))
        a_hat = thrust_N / n if n > 0 else np.array([0.0, 0.0, 1.0])
        thrust = max(0.0, float(thrust_N @ z_b))
        e_b = R.T @ np.cross(z_b, a_hat)
        om = omega_meas - est.b_g
        wn, zeta = g.attitude_bandwidth_radps, g.attitude_damping
        tau = self.inertia * (self.m_fsw / self.m_lander) * (wn**2 * e_b - 2 * zeta * wn * om)
        f = thrust / len(self._ex) + tau[0] * self._ey / self._sy - tau[1] * self._ex / self._sx
        return np.clip(f / self.t_max_engine, 0.0, 1.0)

    def _render(self):
        """Render the flight frame and apply the sensor chain; (image (H, W) float32, CameraTruth)."""
        import torch

        from edl.camera import CameraRenderer
        from edl.world import World

        if self.renderer is None:
            self.renderer = CameraRenderer(
                self.world.model, self.world.terrain_scene, World.CAMERA, depth=False
            )
        frame = self.renderer.render(self.world.data)
        spin = float(self.world.omega_BN_B @ (self.R_BC_mj[:, 2]))
        img = self.sensor.apply(
            torch.from_numpy(frame.gray)[None], generator=self.torch_gen, spin_rate_rad_s=spin
        )[0].numpy()
        return img, frame.truth

    # -------------------------------------------------------------------------------------- loop
    def run(self, max_sim_s: float | None = None, telemetry: str | Path | None = None) -> RunSummary:
        from edl.phases import Phase
        from edl.telemetry import TelemetryWriter
        from guidance.nav import LandmarkFix

        wall0 = time.perf_counter()
        sc, w, nav, law = self.scenario, self.world, self.nav, self.law
        nc = self.nav_cfg
        dt = self.dt_ns
        every = self.every
        limit_ns = round((max_sim_s if max_sim_s is not None else sc.sim.duration_s) * 1e9)
        rec = TelemetryWriter(sc, self.nav_sensors, self.target_N)
        from correlator.tracker import psr_to_sigma_px

        pc = time.perf_counter
        tm = self.timing = dict.fromkeys(("physics", "nav", "guidance", "camera+sensor", "link+moc"), 0.0)
        bar = None
        if self.progress:
            from tqdm import tqdm

            bar = tqdm(total=round(limit_ns * 1e-9), unit="sim s", desc=f"{sc.name} [{self.nav_sensors}]")
        f_sum = np.zeros(3)
        w_sum = np.zeros(3)
        n_imu = 0
        t_prev_imu = 0
        omega_meas = np.zeros(3)
        throttles = np.zeros(8)
        cmd = None
        fuel_kg = 0.0
        self.m_fsw = self.m_lander
        frame_id = 0
        frames_truth: dict[int, Any] = {}
        moc_frames = 0
        moc_locked = 0
        fixes_received = 0
        n_events = 0
        last_bar = 0
        k = 0
        try:
            while w.time_ns < limit_ns and not self.seq.done:
                t = w.time_ns
                # ---- link: MOC I/O and fixes into the filter (fixes exposed at <= t)
                if self.use_moc and k % every["link"] == 0:
                    c0 = pc()
                    self.clock.set(t)
                    self.moc.step()
                    new = self.gnc.poll()
                    fixes_received += len(new)
                    groups: dict[int, list] = {}
                    for m in new:
                        lid = m.landmark_id
                        ok = m.valid and 0 <= lid < len(self.lm_ref_px)
                        rec.fix(m, ok)
                        if not ok:
                            continue
                        sig = float(psr_to_sigma_px(m.psr, nc.psr_sigma_c_px))
                        ref = self.lm_ref_px[lid]
                        groups.setdefault(m.t_exposure_ns, []).append(
                            LandmarkFix(
                                np.array([ref[0] + m.dx_px, ref[1] + m.dy_px]),
                                self.lm_r_N[lid],
                                np.eye(2) * sig * sig,
                                lid,
                            )
                        )
                    c1 = pc()
                    for t_exp in sorted(groups):
                        res = nav.landmarks(t_exp, groups[t_exp])
                        rec.fix_outcome(t_exp, res)
                    tm["link+moc"] += c1 - c0
                    tm["nav"] += pc() - c1
                # ---- IMU / nav tick
                if k % every["nav"] == 0:
                    c0 = pc()
                    if n_imu:
                        f_meas, omega_meas = self._imu_sample(f_sum, w_sum, n_imu)
                        nav.imu(t_prev_imu, f_meas, omega_meas)
                    f_sum[:] = 0.0
                    w_sum[:] = 0.0
                    n_imu = 0
                    t_prev_imu = t
                    sep = "heatshield" in w.separated
                    if (
                        self.use_alt
                        and k % every["altimeter"] == 0
                        and sep
                        and self.seq.phase is not Phase.TOUCHDOWN
                    ):
                        rho = w.radar_altitude()
                        if math.isfinite(rho):
                            rho += RADAR_BEAM_OFFSET_M + self.alt_rng.standard_normal() * nc.altimeter_sigma_m
                            if nc.altimeter_min_range_m <= rho <= nc.altimeter_max_range_m:
                                nav.altimeter(max(t - dt, nav.t_ns), rho)
                    est = nav.estimate()
                    if self.use_moc:
                        alt = float(est.r_BN_N[2] - self.target_N[2] + 0.0)
                        q = est.q_BN / np.linalg.norm(est.q_BN)
                        if alt > 0:
                            sig = math.sqrt(max(est.P[0, 0], est.P[1, 1]))
                            east, north = float(est.r_BN_N[0]), float(est.r_BN_N[1])
                            if max(abs(east), abs(north)) > 999_999.0:  # beyond the DBC's range: unknown
                                east, north, sig = 0.0, 0.0, math.inf
                            self.gnc.send_state_hint(
                                min(alt, 199_999.0), q, est.t_ns, east_m=east, north_m=north, pos_sigma_m=sig
                            )
                    rec.state(t, w, est, self.seq.phase.value, throttles, cmd)
                    tm["nav"] += pc() - c0
                # ---- camera / MOC frame
                if self.pose_log is not None and k % every["camera"] == 0:
                    r_c, R_c = w.camera_pose()
                    self.pose_log.append((int(t), r_c, R_c, self.seq.phase.value))
                if (
                    self.use_moc
                    and k % every["camera"] == 0
                    and "heatshield" in w.separated
                    and self.seq.phase is not Phase.TOUCHDOWN
                ):
                    c0 = pc()
                    img, truth = self._render()
                    tm["camera+sensor"] += pc() - c0
                    t_exp = t - dt if t >= dt else 0  # MuJoCo's kinematics lag the state by one step
                    if k % every["moc"] == 0:
                        self.moc.submit_frame(frame_id, t_exp, img)
                        frames_truth[t_exp] = truth
                        keep = self.record_frames and frame_id % self.sensor_cfg.thumbnail_every == 0
                        rec.frame(frame_id, t_exp, truth, img if keep else None)
                        frame_id += 1
                # ---- guidance (powered descent only)
                if k % every["guidance"] == 0 and self.seq.phase is Phase.POWERED_DESCENT:
                    c0 = pc()
                    est = nav.estimate(t)
                    cmd = law.step(t, est.r_BN_N, est.v_BN_N, self.m_fsw)
                    thrust = cmd.thrust_N
                    if cmd.source == "touchdown":
                        thrust = (
                            -self.gd_cfg.touchdown_settle_fraction * self.m_fsw * self.nav_config.gravity_N
                        )
                    throttles = self._attitude_throttles(np.asarray(thrust), est, omega_meas)
                    if fuel_kg >= self.propellant_kg:
                        throttles = np.zeros(8)  # tanks empty: the engines flame out
                    w.set_thrust(throttles)
                    rec.command(t, cmd, throttles)
                    tm["guidance"] += pc() - c0
                # ---- physics
                c0 = pc()
                w.step()
                k += 1
                f_sum += w.accelerometer()
                w_sum += w.gyro()
                n_imu += 1
                burn = float(np.sum(w.thrust_n)) * dt * 1e-9 / (self.isp * STANDARD_GRAVITY)
                if burn > 0.0:
                    fuel_kg = min(fuel_kg + burn, self.propellant_kg)
                    # truth: the lander gets lighter; flight software: the same figure, integrated from its
                    # own throttle commands (the engine model is ideal, so commanded = delivered thrust)
                    self.m_fsw = self.m_lander - fuel_kg
                    if w.prescribed is None:
                        w.set_lander_mass(self.m_fsw)
                self.seq.update()
                tm["physics"] += pc() - c0
                if len(self.seq.events) > n_events:
                    for ev in self.seq.events[n_events:]:
                        rec.event(ev)
                    n_events = len(self.seq.events)
                    if self.seq.phase is Phase.TOUCHDOWN:
                        throttles = np.zeros(8)
                if bar is not None and w.time_ns - last_bar >= 1_000_000_000:
                    bar.update(1)
                    last_bar = w.time_ns
            # drain: let the last fixes arrive (counters complete), then close the books
            if self.use_moc:
                self.gnc.finalize()
                for res_t, res, nsched in self.processor.results:
                    moc_frames += 1
                    moc_locked += bool(res.locked)
                    rec.moc_frame(res_t, res, nsched, frames_truth)
        finally:
            if bar is not None:
                bar.close()
            self.close()
        # ---- summary
        est = nav.estimate()
        landed = self.seq.phase is Phase.TOUCHDOWN
        td = self.seq.event("touchdown")
        r_end = w.r_BN_N
        land_err = float(np.hypot(r_end[0] - self.target_N[0], r_end[1] - self.target_N[1]))
        td_speed = float(abs(self.seq.touchdown_velocity_N[2])) if landed else math.nan
        c = nav.counters
        used = int(c["landmark_accepted"])
        rec.finish(
            counters=dict(c),
            moc=None if self.moc is None else asdict(self.moc.counters),
            gnc=None if self.gnc is None else self.gnc.stats.summary(),
            faults=None if self.moc_bus is None and self.moc is None else _fault_counts(self.moc),
            guidance={
                "solve_count": law.solve_count,
                "fallback_count": law.fallback_count,
                "fallback_reasons": dict(law.fallback_reasons),
            },
            touchdown=None if td is None else {"time_ns": td.time_ns, "r_N": r_end.tolist()},
        )
        sha = rec.write(telemetry) if telemetry is not None else None
        return RunSummary(
            scenario=sc.name,
            seed=sc.seed,
            nav_sensors=self.nav_sensors,
            landed=landed,
            landing_error_m=land_err,
            touchdown_speed_mps=td_speed,
            fuel_kg=float(fuel_kg),
            lock_fraction=float(moc_locked / moc_frames) if moc_frames else 0.0,
            fixes_received=int(fixes_received),
            fixes_used=used,
            fixes_rejected=int(fixes_received - used),
            nav_error_final_m=float(np.linalg.norm(est.r_BN_N - r_end)),
            sim_s=w.time_ns * 1e-9,
            wall_s=time.perf_counter() - wall0,
            telemetry_sha256=sha,
        )


def _fault_counts(moc) -> dict:
    bus = moc.bus
    counts = getattr(bus, "counts", {})
    return {f"{e}:{i:#x}": int(n) for (e, i), n in sorted(counts.items())}


def _sensor_model(config, height: int, width: int, generator):
    from edl.sensor import SensorModel

    return SensorModel(config, height, width, generator=generator)


# ------------------------------------------------------------------------------------------ entry point
def run_scenario(
    scenario: Scenario | str,
    *,
    seed: int | None = None,
    overrides: Mapping | None = None,
    nav_sensors: str = "imu+alt+moc",
    telemetry: str | Path | None = None,
    report_dir: str | Path | None = None,
    max_sim_s: float | None = None,
    progress: bool = False,
    bank=None,
) -> RunSummary:
    """Fly ``scenario`` (a Scenario, a name or a .toml path) closed loop; see the module docstring.

    Args:
        seed: replaces ``[scenario] seed`` (every component's generator); None keeps the scenario's.
        overrides: nested TOML-shaped dict deep-merged into the scenario (:func:`scenario_with_overrides`).
        nav_sensors: ``"imu"``, ``"imu+alt"`` or ``"imu+alt+moc"``.
        telemetry: HDF5 path to write (``edl.telemetry``); with ``report_dir`` and no path, the telemetry
            goes to ``report_dir/telemetry.h5``.
        report_dir: write the report (``edl.report.write_report``) there.
        max_sim_s: stop after this many simulated seconds (default ``[sim] duration_s``).
        progress: tqdm progress bar.
        bank: a FilterBank to use instead of the scenario's planned one (tests, studies).
    """
    base = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    sc = scenario_with_overrides(base, overrides)
    if seed is not None:
        sc = scenario_with_overrides(sc, {"scenario": {"seed": int(seed)}})
    if nav_sensors not in NAV_SENSORS:
        raise ScenarioError(f"nav_sensors = {nav_sensors!r}: expected one of {list(NAV_SENSORS)}")
    if "moc" in nav_sensors and bank is None:
        bank = scenario_bank(bank_scenario(base, overrides), log=print if progress else None)
    if report_dir is not None and telemetry is None:
        Path(report_dir).mkdir(parents=True, exist_ok=True)
        telemetry = Path(report_dir) / "telemetry.h5"
    sim = Simulation(sc, nav_sensors=nav_sensors, bank=bank, progress=progress)
    summary = sim.run(max_sim_s, telemetry)
    if report_dir is not None:
        from edl.report import write_report

        write_report(telemetry, report_dir, summary=summary)
    return summary


__all__ = [
    "NAV_SENSORS",
    "GuidanceSettings",
    "LinkSettings",
    "MocProcessor",
    "NavSettings",
    "RunSummary",
    "SensorSettings",
    "Simulation",
    "TruthNavigation",
    "bank_key",
    "bank_scenario",
    "run_scenario",
    "scenario_bank",
    "scenario_with_overrides",
    "settings_of",
]
