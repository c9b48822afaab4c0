"""The scenario's ``[sensor]`` effect schemas: the configs of the :mod:`edl.truth.sensor` effects (each
sub-table of ``[sensor]`` is the keyword arguments of one of them), validated once."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from edl.config.quantities import Count, Duration_s, Electrons, Fraction, Pixels, bounded, quantity
from edl.errors import ScenarioError

_OpticalDepth = quantity("an optical depth", "", 0.0, 100.0, why="exp(-100) transmits nothing")
_BlurPx = bounded(Pixels, hi=64.0)
_Substeps = bounded(Count, hi=10_000, why="sub-exposure renders per frame")


def _check(cond: bool, name: str, value, allowed: str) -> None:
    if not cond:
        raise ScenarioError(f"sensor.{name}: got {value!r}; allowed: {allowed}")


@dataclass(frozen=True)
class HazeConfig:
    """Dust haze: ``optical_depth`` tau >= 0 along the line of sight, ``veil`` A in [0, 1]."""

    optical_depth: _OpticalDepth = 0.1
    veil: Fraction = 0.6

    def __post_init__(self) -> None:
        _check(
            math.isfinite(self.optical_depth) and self.optical_depth >= 0,
            "haze.optical_depth",
            self.optical_depth,
            ">= 0",
        )
        _check(0 <= self.veil <= 1, "haze.veil", self.veil, "[0, 1]")

    @property
    def transmission(self) -> float:
        return math.exp(-self.optical_depth)


@dataclass(frozen=True)
class SpinBlurConfig:
    """Spin blur sampling: sub-exposure rotations spaced so a corner pixel moves <= ``arc_step_px``."""

    arc_step_px: _BlurPx = 1.0
    max_substeps: _Substeps = 96

    def __post_init__(self) -> None:
        _check(0 < self.arc_step_px <= 2, "spin.arc_step_px", self.arc_step_px, "(0, 2] px")
        _check(self.max_substeps >= 2, "spin.max_substeps", self.max_substeps, ">= 2")


@dataclass(frozen=True)
class JitterConfig:
    """Attitude jitter: per-axis rate rms ``rate_rms_rad_s`` (rad/s), Gauss-Markov ``correlation_time_s``."""

    rate_rms_rad_s: quantity("an angular rate rms", "rad/s", 0.0, 10.0) = 2e-3
    correlation_time_s: bounded(Duration_s, hi=1000.0) = 0.05
    substeps: _Substeps = 64

    def __post_init__(self) -> None:
        _check(
            math.isfinite(self.rate_rms_rad_s) and self.rate_rms_rad_s >= 0,
            "jitter.rate_rms_rad_s",
            self.rate_rms_rad_s,
            ">= 0 rad/s",
        )
        _check(self.correlation_time_s > 0, "jitter.correlation_time_s", self.correlation_time_s, "> 0 s")
        _check(self.substeps >= 2, "jitter.substeps", self.substeps, ">= 2")


@dataclass(frozen=True)
class DefocusConfig:
    """Defocus PSF: ``kind`` 'pillbox' (``radius_px`` = blur-circle radius) or 'gaussian' (= sigma)."""

    kind: str = "pillbox"
    radius_px: _BlurPx = 1.0

    def __post_init__(self) -> None:
        _check(self.kind in ("pillbox", "gaussian"), "defocus.kind", self.kind, "'pillbox' or 'gaussian'")
        _check(0 <= self.radius_px <= 32, "defocus.radius_px", self.radius_px, "[0, 32] px")


@dataclass(frozen=True)
class SpeckConfig:
    """Dust on the window: ``count`` grains, radius and opacity ranges, window defocus blur radius (px)."""

    count: bounded(Count, hi=10_000) = 12
    radius_px: tuple[_BlurPx, _BlurPx] = (2.0, 6.0)
    opacity: tuple[Fraction, Fraction] = (0.3, 0.8)
    blur_radius_px: _BlurPx = 8.0

    def __post_init__(self) -> None:
        _check(0 <= self.count <= 10_000, "specks.count", self.count, "[0, 10000]")
        r0, r1 = self.radius_px
        _check(0 < r0 <= r1, "specks.radius_px", self.radius_px, "0 < min <= max px")
        o0, o1 = self.opacity
        _check(0 <= o0 <= o1 <= 1, "specks.opacity", self.opacity, "0 <= min <= max <= 1")
        _check(0 <= self.blur_radius_px <= 64, "specks.blur_radius_px", self.blur_radius_px, "[0, 64] px")


@dataclass(frozen=True)
class DetectorConfig:
    """Detector (EMVA 1288 style), electrons (e-) unless stated.

    Attributes:
        signal_e: mean electrons for radiance factor 1 in the exposure; full_well_e: saturation level;
        read_noise_e: rms read noise; dark_current_e_s: mean dark current, e-/s;
        prnu: rms relative gain non-uniformity; bits: ADC bit depth (gain = full_well / (2^bits - 1));
        poisson_exact_below_e: shot noise is drawn exactly below this mean, by its normal approximation
        above (see :func:`shot_noise`); ``inf`` for exact everywhere (in code; a scenario's numbers are
        finite: there, a value above any mean, e.g. ``1e12``, does the same).
    """

    signal_e: bounded(Electrons, lo_open=True) = 8000.0
    full_well_e: bounded(Electrons, lo_open=True) = 10000.0
    read_noise_e: Electrons = 15.0
    dark_current_e_s: quantity("a dark current", "e-/s", 0.0, 1.0e12) = 50.0
    prnu: Fraction = 0.01
    bits: bounded(Count, lo=1, hi=16) = 8
    poisson_exact_below_e: Electrons = 100.0

    def __post_init__(self) -> None:
        _check(self.signal_e > 0, "detector.signal_e", self.signal_e, "> 0 e-")
        _check(self.full_well_e > 0, "detector.full_well_e", self.full_well_e, "> 0 e-")
        _check(self.read_noise_e >= 0, "detector.read_noise_e", self.read_noise_e, ">= 0 e-")
        _check(self.dark_current_e_s >= 0, "detector.dark_current_e_s", self.dark_current_e_s, ">= 0 e-/s")
        _check(0 <= self.prnu < 0.5, "detector.prnu", self.prnu, "[0, 0.5)")
        _check(
            isinstance(self.bits, int) and 1 <= self.bits <= 16, "detector.bits", self.bits, "integer 1..16"
        )

    @property
    def gain_e_per_dn(self) -> float:
        return self.full_well_e / (2**self.bits - 1)


@dataclass(frozen=True)
class SensorConfig:
    """All effects (``None`` disables one) plus the exposure time ``exposure_s`` and focal length ``f_px``."""

    exposure_s: float = 1e-3
    f_px: float = 955.4
    haze: HazeConfig | None = None
    spin: SpinBlurConfig | None = field(default_factory=SpinBlurConfig)
    jitter: JitterConfig | None = None
    defocus: DefocusConfig | None = None
    specks: SpeckConfig | None = None
    detector: DetectorConfig | None = field(default_factory=DetectorConfig)

    def __post_init__(self) -> None:
        _check(0 < self.exposure_s <= 1, "exposure_s", self.exposure_s, "(0, 1] s")
        _check(self.f_px > 0, "f_px", self.f_px, "> 0 px")
