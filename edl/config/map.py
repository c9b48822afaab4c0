"""The scenario's ``[map]`` table: the onboard map the bank planner trains on (``edl.ground.onboard_map``).

``kind = "world"`` (default): the planner renders its training views from the terrain the flight camera sees
(same sun, same texels, exact landmark positions). ``kind = "orbital"``: from an orbital product of the site
made from that terrain, as an orbiter camera and its ground processing would deliver it (docs/onboard_map.md):

- its own illumination: ``acquisition_utc`` (the sun at the site at that time, Mars24,
  :mod:`edl.config.mars_time`) or ``sun_azimuth_deg``/``sun_elevation_deg``; neither: the flight's sun
  (``[terrain]``);
- ground sampling ``gsd_m`` (area average over each map pixel), an optics PSF (a Gaussian of
  ``psf_sigma_px`` map pixels, or the one whose MTF at Nyquist is ``mtf_nyquist``: MTF(f) =
  exp(-2 pi^2 sigma^2 f^2), f = 0.5 cycle/px, so sigma = sqrt(-2 ln MTF_N) / pi), detector noise (Gaussian, per
  map pixel: ``snr`` = mean I/F / sigma, or ``noise_sigma`` in I/F), drawn from ``scenario.rng("map")``;
- an orthorectification tie error: the map shows a ground point at its true position rotated by
  ``tie_rotation_deg`` (counter-clockwise seen from above, about the site) and then moved by
  (``tie_east_m``, ``tie_north_m``), so a landmark's map position, and every fix made from it, is off by it;
- a surface changed since it was imaged: the map lacks ``missing_crater_fraction`` of the world's craters
  up to ``missing_crater_max_diameter_m`` (default 50 m: fresh impacts are small), drawn per crater from
  the terrain's own stream (``[terrain] crater_omit_fraction`` of the map's re-built pyramid); the heights
  stay the world's, the map's texture (shading and albedo) does not show them.

Defaults of an orbital map (HiRISE-like: 0.25 m/px, MTF at Nyquist ~0.3, SNR ~100; Kirk et al. 2008, McEwen
et al. 2007): ``gsd_m = 0.25``, ``psf_sigma_px = 0.5`` (MTF_N = exp(-pi^2/8) = 0.29), ``snr = 100``, no tie
error. Every number is checked finite and in range at load; errors name the key, the value and the range.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from edl.config import mars_time
from edl.config._schema import check_mapping, check_model_table
from edl.config.quantities import Angle_deg, Offset_m, bounded, quantity
from edl.errors import ScenarioError

MAP_KINDS = ("world", "orbital")
DEFAULT_PSF_SIGMA_PX = 0.5
"""Optics PSF of an orbital map by default, map pixels: MTF at Nyquist exp(-pi^2 sigma^2 / 2) = 0.29."""
DEFAULT_SNR = 100.0
"""Detector SNR (mean I/F over noise sigma) of an orbital map by default (HiRISE: > 100 in typical images)."""

_Gsd_m = quantity(
    "a ground sampling distance", "m", 0.0, 100.0, lo_open=True, why="coarser than 100 m is no landing map"
)
_PsfPx = quantity("a PSF sigma", "px", 0.0, 10.0, why="wider than 10 pixels is no longer a map")
_Mtf = quantity("an MTF value", "", 0.0, 1.0, lo_open=True)
_Snr = quantity("a signal-to-noise ratio", "", 0.0, 1.0e6, lo_open=True)
_NoiseIF = quantity("a noise sigma", "I/F", 0.0, 1.0, why="I/F itself is in [0, 1]")
_TieRot = bounded(Angle_deg, lo=-180.0, hi=180.0, why="half a turn either way")
_Fraction = quantity("a fraction", "", 0.0, 1.0)
_CraterD_m = quantity("a crater diameter", "m", 0.0, 1.0e5, lo_open=True)
_SunEl = quantity("a sun elevation", "deg", 0.5, 90.0, lo_open=True, why="below 0.5 deg it is night")

_ORBITAL_ONLY = (
    "acquisition_utc",
    "sun_azimuth_deg",
    "sun_elevation_deg",
    "gsd_m",
    "psf_sigma_px",
    "mtf_nyquist",
    "snr",
    "noise_sigma",
    "tie_east_m",
    "tie_north_m",
    "tie_rotation_deg",
    "missing_crater_fraction",
    "missing_crater_max_diameter_m",
)


class MapConfig(BaseModel):
    """The ``[map]`` table (module docstring; every key optional)."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    kind: Literal["world", "orbital"] = Field("world", description="world: the flight's terrain; orbital")
    acquisition_utc: str | None = Field(None, description="ISO 8601 UTC time the orbital image was taken")
    sun_azimuth_deg: Angle_deg | None = Field(None, description="the map's sun, clockwise from north")
    sun_elevation_deg: _SunEl | None = Field(None, description="the map's sun elevation")
    gsd_m: _Gsd_m = Field(0.25, description="ground sampling distance of the map, m/px")
    psf_sigma_px: _PsfPx | None = Field(None, description="Gaussian PSF sigma, map px (default 0.5)")
    mtf_nyquist: _Mtf | None = Field(None, description="MTF at Nyquist; sets psf_sigma_px")
    snr: _Snr | None = Field(None, description="mean I/F / noise sigma per map pixel (default 100)")
    noise_sigma: _NoiseIF | None = Field(None, description="noise sigma per map pixel, I/F")
    tie_east_m: Offset_m = Field(0.0, description="tie error east, m")
    tie_north_m: Offset_m = Field(0.0, description="tie error north, m")
    tie_rotation_deg: _TieRot = Field(0.0, description="tie error rotation about the site, ccw from above")
    missing_crater_fraction: _Fraction = Field(
        0.0, description="fraction of the world's craters up to missing_crater_max_diameter_m the map lacks"
    )
    missing_crater_max_diameter_m: _CraterD_m = Field(50.0, description="largest crater the map may lack, m")

    @field_validator("acquisition_utc", mode="before")
    @classmethod
    def _utc(cls, v: Any) -> Any:
        if v is None:
            return v
        if not isinstance(v, str | datetime):
            raise ValueError(f"expected an ISO 8601 UTC time string (e.g. '2026-03-14T12:00:00Z'), got {v!r}")
        return mars_time.format_utc(mars_time.parse_utc(v, name="acquisition_utc"))

    @model_validator(mode="after")
    def _consistent(self) -> MapConfig:
        if self.kind == "world":
            given = [k for k in _ORBITAL_ONLY if k in self.model_fields_set]
            if given:
                raise ValueError(
                    f'{", ".join(given)} describe an orbital map: set kind = "orbital" (kind = "world" '
                    "trains on the flight's own terrain)"
                )
        if (self.sun_azimuth_deg is None) != (self.sun_elevation_deg is None):
            raise ValueError("give both sun_azimuth_deg and sun_elevation_deg, or neither")
        if self.acquisition_utc is not None and self.sun_azimuth_deg is not None:
            raise ValueError(
                f"acquisition_utc={self.acquisition_utc!r} sets the map's sun (Mars24 at the site): give it or "
                "sun_azimuth_deg/sun_elevation_deg, not both"
            )
        if self.psf_sigma_px is not None and self.mtf_nyquist is not None:
            raise ValueError(
                f"psf_sigma_px={self.psf_sigma_px} and mtf_nyquist={self.mtf_nyquist} both set the PSF: give one"
            )
        if self.snr is not None and self.noise_sigma is not None:
            raise ValueError(
                f"snr={self.snr} and noise_sigma={self.noise_sigma} both set the noise: give one"
            )
        return self

    # --- derived -----------------------------------------------------------------------------------------
    @property
    def psf_sigma(self) -> float:
        """The PSF's Gaussian sigma in map pixels: given, from ``mtf_nyquist`` (sqrt(-2 ln MTF_N) / pi), or the
        default :data:`DEFAULT_PSF_SIGMA_PX`."""
        if self.psf_sigma_px is not None:
            return float(self.psf_sigma_px)
        if self.mtf_nyquist is not None:
            return math.sqrt(-2.0 * math.log(self.mtf_nyquist)) / math.pi
        return DEFAULT_PSF_SIGMA_PX

    def noise_sigma_for(self, mean_if: float) -> float:
        """Noise sigma per map pixel (I/F) for a map of mean radiance factor ``mean_if``: ``noise_sigma``, or
        ``mean_if / snr`` (default SNR :data:`DEFAULT_SNR`)."""
        if self.noise_sigma is not None:
            return float(self.noise_sigma)
        return float(mean_if) / (self.snr if self.snr is not None else DEFAULT_SNR)

    @property
    def has_tie_error(self) -> bool:
        return bool(self.tie_east_m or self.tie_north_m or self.tie_rotation_deg)

    def sun(self, terrain) -> tuple[float, float]:
        """(azimuth, elevation) of the map's sun, deg, at the site of ``terrain`` (``TerrainParams``).

        Raises:
            ScenarioError: ``acquisition_utc`` at which the sun is not above 0.5 deg at the site (night).
        """
        if self.sun_azimuth_deg is not None:
            return float(self.sun_azimuth_deg), float(self.sun_elevation_deg)
        if self.acquisition_utc is None:
            return float(terrain.sun_azimuth_deg), float(terrain.sun_elevation_deg)
        lat, lon = terrain.site_lat_deg, terrain.site_lon_deg
        s = mars_time.sun_at_site(self.acquisition_utc, lat, lon)
        if s.elevation_deg <= 0.5:
            raise ScenarioError(
                f"[map] acquisition_utc = {self.acquisition_utc!r}: at the site (lat {lat} deg, lon {lon} deg E) "
                f"the sun's elevation is {s.elevation_deg:.1f} deg (local true solar time "
                f"{mars_time.format_hours(s.ltst_h)}): it is night there; an orbital image needs the sun above "
                "0.5 deg (choose a time in the site's daytime; orbiters in sun-synchronous orbits image at "
                "~15:00 local time)"
            )
        return s.azimuth_deg, s.elevation_deg

    @classmethod
    def from_dict(cls, d: Mapping | None, terrain=None) -> MapConfig:
        """Validate a ``[map]`` table (and, given the site's ``TerrainParams``, that its sun is up).

        Raises:
            ScenarioError: unknown key, wrong type, value out of range or inconsistent keys (naming the key,
                the value and the allowed range); an acquisition time at night.
        """
        cfg = check_model_table("map", cls, check_mapping("map", d if d is not None else {}))
        if terrain is not None and cfg.kind == "orbital":
            cfg.sun(terrain)
        return cfg


__all__ = ["DEFAULT_PSF_SIGMA_PX", "DEFAULT_SNR", "MAP_KINDS", "MapConfig"]
