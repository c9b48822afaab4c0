"""The runner's scenario tables ``[nav]``, ``[guidance]``, ``[link]``, ``[sensor]`` (typed, SI), and the one
path that lays overrides on a scenario (:func:`scenario_with_overrides`)."""

from __future__ import annotations

import copy
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from edl.config.scenario import Scenario, _validate, load_scenario
from edl.errors import MocSimError, ScenarioError

Vec3 = tuple[float, float, float]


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
    """edl.avionics.FaultConfig fields (times in ns), e.g. ``bus_off_windows = [[30_000_000_000, 200_000_000]]``."""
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
    """The scenario's ``[sensor]`` table: which edl.truth.sensor effects act on the flight frames.

    Each sub-table is the keyword arguments of the edl.truth.sensor config of that name (``haze``, ``spin``,
    ``jitter``, ``defocus``, ``specks``, ``detector``); ``false`` disables one. Defaults: spin blur and the
    detector on, the rest off (edl.truth.sensor.SensorConfig).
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
    from edl.avionics import FaultConfig
    from edl.config.bank import BankPlanConfig

    BankPlanConfig.from_dict(scenario.bank)
    try:
        FaultConfig.from_mapping(dict(out["link"].faults))
    except MocSimError as exc:
        raise ScenarioError(f"scenario {scenario.name}: [link] faults: {exc}") from exc
    return out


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


__all__ = [
    "GuidanceSettings",
    "LinkSettings",
    "NavSettings",
    "SensorSettings",
    "scenario_with_overrides",
    "settings_of",
]
