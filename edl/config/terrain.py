"""Parameters of the terrain pyramid: the scenario's ``[terrain]`` table, validated once at load.

Every length is in metres, every angle in degrees, the crater age in Gyr. The defaults describe the paper's
site (Kuo et al., §3.1): the floor of a ~40 km wide valley like Eos Chasma (VM41A2), the landing ellipse in
the middle, four nested 512² levels refined by 4 from 128 m down to a 2 m grid carrying a 0.5 m/texel
texture over the last ~1 km.

Level geometry (see :mod:`edl.terrain.level` for the grid convention): level ``k`` has grid spacing
``coarsest_spacing_m / refinement**k``, ``grid_size`` points a side, and ``texture_factor`` texels per grid
cell. Consecutive levels nest exactly (a block of ``refinement²`` fine cells is one coarse cell) when
``grid_size * (refinement - 1)`` is a multiple of ``2 * refinement``; the validator enforces it.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_serializer, model_validator

from edl.config import mars_time
from edl.config._schema import unknown_key_message
from edl.config.quantities import (
    Angle_deg,
    Fraction,
    Length_m,
    NonNegLength_m,
    Offset_m,
    Pixels,
    Seed,
    bounded,
    quantity,
    with_range,
)
from edl.errors import TerrainError

#: Mars mean radius, metres (IAU 2015 / MOLA sphere), the backdrop sphere and geographic DEMs.
MARS_RADIUS_M = 3_389_500.0

_Crs_m = quantity("a projected coordinate", "m", -1.0e8, 1.0e8, why="larger than any body's map projection")
_Spacing_m = bounded(Length_m, hi=1.0e5, why="a grid coarser than 100 km is not a landing-site map")
_Relief_m = bounded(NonNegLength_m, hi=30_000.0, why="Mars' whole relief is ~30 km")


class TerrainParams(BaseModel):
    """The ``[terrain]`` table (all fields optional; see the module docstring for units)."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    # --- site: a synthetic valley (default) or a georeferenced DEM --------------------------------------
    dem_path: str | None = Field(
        None,
        description="DEM: GeoTIFF, PDS3 (.IMG/.LBL), PDS4 (.xml label) or ISIS3 cube; None builds the valley",
    )
    mask_path: str | None = Field(None, description="valley-floor mask raster on the DEM's grid (0..1)")
    dem_nodata: float | None = Field(
        None,
        description="DEM fill value read as nodata (raw, before the band's scale/offset) besides the file's",
    )
    site_x_m: _Crs_m | None = Field(None, description="site easting in the DEM's projected CRS")
    site_y_m: _Crs_m | None = Field(None, description="site northing in the DEM's projected CRS")
    site_lon_deg: float = Field(-41.0, ge=-360.0, le=360.0, description="site longitude (east positive)")
    site_lat_deg: float = Field(-11.0, ge=-89.0, le=89.0, description="site latitude")
    body_radius_m: bounded(Length_m, hi=1.0e8) = Field(
        MARS_RADIUS_M, description="sphere radius for lon/lat DEMs"
    )
    base_spacing_m: _Spacing_m = Field(200.0, description="synthetic base DEM spacing (MOLA-like)")
    valley_width_m: Length_m = Field(40_000.0, description="floor width between the wall feet")
    valley_azimuth_deg: Angle_deg = Field(95.0, description="valley axis direction, clockwise from north")
    valley_offset_m: Offset_m = Field(0.0, description="cross-axis offset of the valley centre from the site")
    wall_height_m: _Relief_m = Field(4000.0, description="wall height above the floor")
    wall_slope_deg: float = Field(25.0, gt=0.0, lt=80.0, description="steepest wall slope")
    wall_wiggle_m: bounded(NonNegLength_m, hi=1.0e5) = Field(
        1500.0, description="RMS along-axis meander of the wall line"
    )
    floor_tilt_deg: float = Field(0.1, ge=0.0, lt=5.0, description="regional floor tilt along the axis")
    base_relief_m: _Relief_m = Field(25.0, description="RMS of the base DEM's own coarse relief")

    # --- valley-floor mask (derived from the base DEM unless mask_path is given) -----------------------
    mask_floor_slope_deg: float = Field(6.0, gt=0.0, lt=90.0, description="max slope counted as floor")
    mask_floor_height_m: bounded(Length_m, hi=30_000.0) = Field(
        400.0, description="max |h - h_site| counted as floor"
    )
    mask_edge_m: bounded(NonNegLength_m, hi=1.0e6) = Field(
        2000.0, description="width of the smooth mask edge (inside)"
    )

    # --- levels -------------------------------------------------------------------------------------------
    n_levels: int | None = Field(None, ge=1, le=12, description="number of levels (default 4)")
    coarsest_spacing_m: _Spacing_m = Field(128.0, description="grid spacing of level 0")
    finest_spacing_m: _Spacing_m | None = Field(None, description="target grid spacing of the finest")
    refinement: int = Field(4, ge=2, le=8, description="spacing ratio of consecutive levels")
    grid_size: int = Field(512, ge=16, le=4096, description="grid points per side of every level")
    texture_factor: int = Field(4, ge=1, le=8, description="texels per grid cell per axis")

    # --- fractal (fBm) roughness of the floor --------------------------------------------------------------
    fbm_hurst: float = Field(0.8, gt=0.0, lt=1.0, description="Hurst exponent H; PSD ~ f^-(2H+2)")
    fbm_rms_dh_m: bounded(
        NonNegLength_m, hi=1000.0, why="a 1 km rms step at the baseline is a cliff field"
    ) = Field(3.0, description="RMS height difference at fbm_baseline_m")
    fbm_baseline_m: _Spacing_m = Field(100.0, description="baseline of fbm_rms_dh_m")
    fbm_outer_scale_m: bounded(Length_m, hi=1.0e6) = Field(
        2000.0, description="roll-off scale of the fBm spectrum"
    )

    # --- craters -------------------------------------------------------------------------------------------
    crater_age_gyr: float = Field(3.0, ge=0.0, le=4.5, description="surface age (Hartmann-Neukum)")
    crater_density_scale: quantity("a density multiplier", "", 0.0, 1000.0) = Field(
        1.0, description="multiplier on the crater density"
    )
    crater_equilibrium_fraction: float | None = Field(
        0.05, gt=0.0, le=1.0, description="equilibrium cap as a fraction of geometric saturation"
    )
    crater_min_px: bounded(Pixels, lo=2.0) = Field(4.0, description="smallest crater per level, in texels")
    crater_max_diameter_m: bounded(Length_m, hi=1.0e6) = Field(
        5000.0, description="largest crater on the floor"
    )
    crater_transition_m: bounded(Length_m, hi=1.0e6) = Field(8000.0, description="simple-to-complex diameter")
    crater_ejecta_extent: float = Field(3.0, gt=1.2, le=6.0, description="ejecta outer radius / R")
    crater_degradation_max: float = Field(0.8, ge=0.0, lt=1.0, description="max degradation state")
    crater_ejecta_albedo: float = Field(-0.04, ge=-0.3, le=0.3, description="fresh ejecta albedo offset")
    crater_fill_albedo: float = Field(0.04, ge=-0.3, le=0.3, description="dust-fill albedo offset")
    crater_omit_fraction: Fraction = Field(
        0.0,
        description="fraction of the craters up to crater_omit_max_diameter_m left out (one draw per crater, "
        "its own stream: the others stay where they are); the onboard map of a surface that has changed since "
        "it was imaged ([map] missing_crater_fraction, edl.ground.onboard_map); 0: none",
    )
    crater_omit_max_diameter_m: bounded(Length_m, hi=1.0e6) = Field(
        50.0, description="largest crater crater_omit_fraction applies to"
    )

    # --- rocks (Golombek & Rapp 1997) ----------------------------------------------------------------------
    rock_abundance_k: float = Field(0.05, ge=0.0, lt=0.5, description="total rock area fraction k")
    rock_min_px: bounded(Pixels, lo=1.0) = Field(2.0, description="smallest rock per level, in texels")
    rock_max_diameter_m: bounded(Length_m, hi=100.0) = Field(4.0, description="largest rock")
    rock_height_ratio: float = Field(0.5, gt=0.0, le=1.0, description="rock height / diameter")
    rock_albedo: float = Field(-0.03, ge=-0.3, le=0.3, description="rock albedo offset")

    # --- albedo --------------------------------------------------------------------------------------------
    albedo_mean: float = Field(0.22, gt=0.0, lt=1.0, description="mean normal albedo (dusty Mars)")
    albedo_rms_da: Fraction = Field(0.015, description="RMS albedo difference at fbm_baseline_m")
    albedo_hurst: float = Field(0.3, gt=0.0, lt=1.0, description="Hurst exponent of albedo patterns")

    # orthoimage as the albedo (edl.terrain.products): a = albedo_mean (1 + albedo_contrast (v / v_ref - 1))
    albedo_path: str | None = Field(
        None, description="orthoimage (GeoTIFF, PDS3, PDS4, ISIS3) read as the levels' albedo; needs dem_path"
    )
    albedo_nodata: float | None = Field(
        None, description="orthoimage fill value (raw, before scale/offset) besides the file's own nodata"
    )
    albedo_dn_ref: quantity("an orthoimage value", "DN", 1.0e-12, 1.0e12) | None = Field(
        None,
        description="orthoimage value (after scale/offset) mapped to albedo_mean; default: its mean over level 0",
    )
    albedo_contrast: quantity(
        "a contrast factor", "", 0.0, 10.0, lo_open=True, why="10x the image's own contrast"
    ) = Field(1.0, description="multiplier on the orthoimage's relative deviations from albedo_dn_ref")

    # --- illumination --------------------------------------------------------------------------------------
    sun_azimuth_deg: Angle_deg = Field(135.0, description="direction to the sun, clockwise from north")
    sun_elevation_deg: float = Field(30.0, gt=0.5, le=90.0, description="sun elevation")
    landing_utc: str | None = Field(
        None,
        description="ISO 8601 UTC landing time: the sun from Mars24 at site_lat_deg/site_lon_deg instead of "
        "sun_azimuth_deg/sun_elevation_deg",
    )
    lunar_lambert_L: float = Field(0.5, ge=0.0, le=1.0, description="Lunar-Lambert limb parameter")
    ambient: float = Field(0.1, ge=0.0, le=1.0, description="diffuse skylight, fraction of direct")

    @model_validator(mode="before")
    @classmethod
    def _sun_from_landing_time(cls, data: Any) -> Any:
        """``landing_utc`` given: the sun's azimuth and elevation at the site at that time (Mars24,
        :func:`edl.config.mars_time.sun_at_site`, the site's latitude read as planetographic) fill
        ``sun_azimuth_deg``/``sun_elevation_deg``; giving those too is refused (two suns), and so is a time
        at which the sun is not above 0.5 deg at the site (night: nothing to shade the texture with)."""
        if not isinstance(data, dict) or data.get("landing_utc") is None:
            return data
        value = data["landing_utc"]
        given = {k: data[k] for k in ("sun_azimuth_deg", "sun_elevation_deg") if k in data}
        if given:
            raise ValueError(
                f"landing_utc={value!r} sets the sun (Mars24 at the site): give it or "
                f"sun_azimuth_deg/sun_elevation_deg, not both (also given: {given})"
            )
        utc = mars_time.parse_utc(value, name="landing_utc")
        lat = data.get("site_lat_deg", cls.model_fields["site_lat_deg"].default)
        lon = data.get("site_lon_deg", cls.model_fields["site_lon_deg"].default)
        if not all(
            isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in (lat, lon)
        ):
            return data  # the field checks report the bad site coordinate
        sun = mars_time.sun_at_site(utc, float(lat), float(lon))
        if sun.elevation_deg <= 0.5:
            raise ValueError(
                f"landing_utc={value!r}: at the site (lat {lat} deg, lon {lon} deg E) the sun's elevation is "
                f"{sun.elevation_deg:.1f} deg (local true solar time "
                f"{mars_time.format_hours(sun.ltst_h)}): it is night there; the sun must be above 0.5 deg "
                "(choose a time in the site's daytime, local true solar time ~07:00-17:00)"
            )
        return {
            **data,
            "landing_utc": mars_time.format_utc(utc),
            "sun_azimuth_deg": sun.azimuth_deg,
            "sun_elevation_deg": sun.elevation_deg,
        }

    @model_serializer(mode="wrap")
    def _dump_without_derived_sun(self, handler):
        """With ``landing_utc`` the dump carries the time, not the sun it gives (re-validating a dump, as
        :meth:`replace` and the terrain cache do, recomputes it); without, no ``landing_utc`` key (the dump of
        a table without it is what it was before the key existed). Likewise no ``crater_omit_*`` keys while
        ``crater_omit_fraction`` is 0 (every terrain built before them keeps its cache key)."""
        out = handler(self)
        if not self.crater_omit_fraction:
            out.pop("crater_omit_fraction", None)
            out.pop("crater_omit_max_diameter_m", None)
        if self.landing_utc is None:
            out.pop("landing_utc", None)
        else:
            out.pop("sun_azimuth_deg", None)
            out.pop("sun_elevation_deg", None)
        return out

    # --- planetary backdrop --------------------------------------------------------------------------------
    backdrop_lat_span_deg: float = Field(30.0, gt=0.0, le=90.0, description="latitude span (the paper: 30)")
    backdrop_lon_span_deg: float = Field(45.0, gt=0.0, le=120.0, description="longitude span (the paper: 45)")
    backdrop_width_px: int = Field(1024, ge=32, le=8192, description="backdrop texture width")

    seed: Seed = Field(0, description="root seed of every random draw")

    @model_validator(mode="after")
    def _check(self) -> TerrainParams:
        if self.n_levels is not None and self.finest_spacing_m is not None:
            raise ValueError(
                "give either n_levels or finest_spacing_m, not both "
                f"(n_levels={self.n_levels}, finest_spacing_m={self.finest_spacing_m})"
            )
        if self.finest_spacing_m is not None and self.finest_spacing_m > self.coarsest_spacing_m:
            raise ValueError(
                f"finest_spacing_m={self.finest_spacing_m} is coarser than coarsest_spacing_m="
                f"{self.coarsest_spacing_m}; the finest level must have the smaller spacing "
                "(swap them, or lower finest_spacing_m)"
            )
        n, r = self.grid_size, self.refinement
        if n % 2 or (n * (r - 1)) % (2 * r):
            raise ValueError(
                f"grid_size={n} with refinement={r}: levels nest cell-exactly only if grid_size is even "
                f"and grid_size*(refinement-1) is a multiple of 2*refinement (e.g. grid_size a multiple of "
                f"{2 * r})"
            )
        if self.dem_path is None and (self.site_x_m is not None or self.site_y_m is not None):
            raise ValueError("site_x_m/site_y_m are raster-CRS coordinates: they need dem_path")
        if self.mask_path is not None and self.dem_path is None:
            raise ValueError("mask_path is a raster on the DEM's grid: it needs dem_path")
        if self.albedo_path is not None and self.dem_path is None:
            raise ValueError(
                "albedo_path is an orthoimage placed by its georeferencing in the DEM's CRS: it needs dem_path "
                "(the synthetic valley has no CRS)"
            )
        if self.albedo_path is None:
            for key in ("albedo_nodata", "albedo_dn_ref"):
                if getattr(self, key) is not None:
                    raise ValueError(
                        f"{key}={getattr(self, key)!r} describes the orthoimage: it needs albedo_path"
                    )
            if self.albedo_contrast != 1.0:
                raise ValueError(
                    f"albedo_contrast={self.albedo_contrast!r} scales the orthoimage: it needs albedo_path"
                )
        if (self.site_x_m is None) != (self.site_y_m is None):
            raise ValueError("give both site_x_m and site_y_m, or neither")
        return self

    # --- derived geometry ----------------------------------------------------------------------------------
    @property
    def level_count(self) -> int:
        if self.finest_spacing_m is not None:
            ratio = self.coarsest_spacing_m / self.finest_spacing_m
            return 1 + max(0, math.ceil(math.log(ratio) / math.log(self.refinement) - 1e-9))
        return 4 if self.n_levels is None else self.n_levels

    @property
    def spacings_m(self) -> list[float]:
        """Grid spacing of every level, coarsest first, metres."""
        return [self.coarsest_spacing_m / self.refinement**k for k in range(self.level_count)]

    @property
    def texel_spacings_m(self) -> list[float]:
        return [s / self.texture_factor for s in self.spacings_m]

    # --- construction --------------------------------------------------------------------------------------
    @classmethod
    def from_dict(cls, d: dict[str, Any] | None, base_dir: str | Path | None = None) -> TerrainParams:
        """Validate a ``[terrain]`` table; relative ``dem_path``/``mask_path``/``albedo_path`` resolve against
        ``base_dir``.

        Raises:
            TerrainError: unknown key, wrong type or out-of-range value (names the key, the value and the
                allowed range).
        """
        d = dict(d or {})
        for key in d:
            if key not in cls.model_fields:
                raise TerrainError(
                    unknown_key_message("terrain", str(key), cls.model_fields) + " (check the spelling)"
                )
        if base_dir is not None:
            for key in ("dem_path", "mask_path", "albedo_path"):
                if d.get(key) is not None and not Path(d[key]).is_absolute():
                    d[key] = str(Path(base_dir) / d[key])
        try:
            return cls.model_validate(d)
        except ValidationError as exc:
            lines = []
            for err in exc.errors():
                loc = ".".join(str(p) for p in err["loc"]) or "[terrain]"
                value = err.get("input")
                if isinstance(value, dict):
                    value = "(table)"
                field = cls.model_fields.get(str(err["loc"][0])) if err["loc"] else None
                lines.append(f"[terrain].{loc} = {value!r}: {with_range(err['msg'], err['type'], field)}")
            raise TerrainError("invalid terrain parameters:\n  " + "\n  ".join(lines)) from exc

    def replace(self, **changes: Any) -> TerrainParams:
        """A validated copy with some fields changed (raises TerrainError like :meth:`from_dict`)."""
        return type(self).from_dict({**self.model_dump(), **changes})
