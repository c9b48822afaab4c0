"""Flight software of moc-sim: navigation filter and guidance law (numbers in, numbers out).

``guidance`` imports nothing of ``edl`` or ``correlator``. Frames: site frame N (ENU at the landing site),
body B; quaternions scalar-first (``q_BN``); SI units; time in integer nanoseconds.

- :mod:`guidance.nav` — :class:`NavFilter`, a 15-state error-state EKF fusing IMU, radar altimeter and
  MOC landmark fixes (pinhole camera model, chi-square gating, exact handling of late fixes).
- :mod:`guidance.law` — :class:`PoweredDescentGuidance`, fuel-optimal powered-descent guidance in the
  spirit of G-FOLD (CasADi + Ipopt, built once), run as MPC with counted fallbacks.
- :mod:`guidance.rotation` — quaternion helpers and the attitude conventions.
- :mod:`guidance.errors` — :class:`GuidanceError`, :class:`GuidanceInputError`, :class:`GuidanceSolveError`.

See docs/guidance.md.
"""

from guidance.errors import GuidanceError, GuidanceInputError, GuidanceSolveError
from guidance.law import GuidanceCommand, GuidanceConfig, PoweredDescentGuidance, PoweredDescentPlan
from guidance.nav import (
    ImuNoise,
    LandmarkFix,
    NavConfig,
    NavEstimate,
    NavFilter,
    PinholeCamera,
    RadarAltimeter,
    UpdateResult,
)

__all__ = [
    "GuidanceCommand",
    "GuidanceConfig",
    "GuidanceError",
    "GuidanceInputError",
    "GuidanceSolveError",
    "ImuNoise",
    "LandmarkFix",
    "NavConfig",
    "NavEstimate",
    "NavFilter",
    "PinholeCamera",
    "PoweredDescentGuidance",
    "PoweredDescentPlan",
    "RadarAltimeter",
    "UpdateResult",
]
