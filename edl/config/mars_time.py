"""Mars solar time and the sun's position at a site: the Mars24 algorithm (Allison & McEwen 2000).

References: M. Allison & M. McEwen (2000), "A post-Pathfinder evaluation of areocentric solar coordinates
with improved timing recipes for Mars seasonal/diurnal climate studies", Planet. Space Sci. 48, 215-235
(AM2000); NASA GISS, "Mars24 Sunclock - Algorithm and Worked Examples"
(https://www.giss.nasa.gov/tools/mars24/help/algorithm.html), whose step numbers the code follows:

    A-1  JD_UT = 2440587.5 + (Unix seconds) / 86400                       (UTC read as UT, as Mars24 does)
    A-4  TT - UTC = 32.184 s + (TAI - UTC)                                (leap-second table, 1972 on)
         before 1972: TT - UT = 64.184 + 59 T - 51.2 T^2 - 67.1 T^3 - 16.4 T^4 s, T = (JD_UT - 2451545)/36525
    A-5  JD_TT = JD_UT + (TT - UTC) / 86400
    A-6  dt = JD_TT - 2451545.0                                           (days since J2000, TT)
    B-1  M = 19.3871 + 0.52402073 dt                                      (Mars mean anomaly, deg)
    B-2  alpha_FMS = 270.3871 + 0.524038496 dt                            (fictitious mean sun, deg)
    B-3  PBS = sum_i A_i cos(0.985626 dt / tau_i + phi_i)                 (7 planetary perturbers, deg)
    B-4  nu - M = (10.691 + 3.0e-7 dt) sin M + 0.623 sin 2M + 0.050 sin 3M + 0.005 sin 4M
                  + 0.0005 sin 5M + PBS                                   (equation of centre, deg)
    B-5  L_s = alpha_FMS + (nu - M)                                       (areocentric solar longitude)
    C-1  EOT = 2.861 sin 2L_s - 0.071 sin 4L_s + 0.002 sin 6L_s - (nu - M)  (equation of time, deg)
    C-2  MST = mod24{ 24 h ((dt - 4.5) / 1.027491252 + 44796.0 - 0.00096) } (mean solar time at 0 deg)
    C-3  LMST = MST - Lambda / 15 (Lambda west longitude, deg) = MST + lambda_E / 15
    C-4  LTST = LMST + EOT / 15                                           (local true solar time, h)
    C-5  Lambda_s = 15 MST + EOT + 180                                    (subsolar west longitude, deg)
    D-1  delta_s = asin(0.42565 sin L_s) + 0.25 sin L_s                   (planetographic declination)
    D-2  R = 1.52367934 (1.00436 - 0.09309 cos M - 0.004336 cos 2M - 0.00031 cos 3M
                          - 0.00003 cos 4M)                               (heliocentric distance, AU)

C-2 is the 2015 edition's form, whose worked example (2000-01-06 00:00:00 UTC: MST = 23.99431 h) the tests
check; the 2023 edition writes it (JD_TT - 2451549.5) / 1.0274912517 + 44796.0 - 0.0009626, which moves MST
by 5.4 s (0.02 deg of hour angle): immaterial for illumination.

The sun seen from a site at planetographic latitude phi, east longitude lambda_E (the local vertical is the
planetographic normal; the site frame is east-north-up): hour angle H = lambda_E - lambda_E,s
= 15 (LTST - 12) deg (positive in the afternoon), and, with delta = delta_s,

    sin e = sin phi sin delta + cos phi cos delta cos H                        (elevation e)
    A = atan2(-cos delta sin H, cos phi sin delta - sin phi cos delta cos H)   (azimuth, clockwise from north)

the unit vector to the sun being (E, N, U) = (-cos d sin H, cos phi sin d - sin phi cos d cos H, sin e).
Refraction is ignored (Mars' atmosphere bends the sun by < 0.1 deg above a few degrees of elevation) and so
is the light time (L_s is the instantaneous areocentric longitude, as in Mars24).

The module imports nothing of the project (edl.config's validators use it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import UTC, datetime

J2000_JD = 2451545.0
UNIX_EPOCH_JD = 2440587.5
_UNIX_EPOCH = datetime(1970, 1, 1, tzinfo=UTC)

#: TAI - UTC (s) from each date on (IERS Bulletin C); no leap second since 2017-01-01.
LEAP_SECONDS: tuple[tuple[datetime, int], ...] = tuple(
    (datetime(y, m, 1, tzinfo=UTC), s)
    for y, m, s in (
        (1972, 1, 10), (1972, 7, 11), (1973, 1, 12), (1974, 1, 13), (1975, 1, 14), (1976, 1, 15),
        (1977, 1, 16), (1978, 1, 17), (1979, 1, 18), (1980, 1, 19), (1981, 7, 20), (1982, 7, 21),
        (1983, 7, 22), (1985, 7, 23), (1988, 1, 24), (1990, 1, 25), (1991, 1, 26), (1992, 7, 27),
        (1993, 7, 28), (1994, 7, 29), (1996, 1, 30), (1997, 7, 31), (1999, 1, 32), (2006, 1, 33),
        (2009, 1, 34), (2012, 7, 35), (2015, 7, 36), (2017, 1, 37),
    )
)  # fmt: skip

#: B-3's perturbers: amplitude A_i (deg), period tau_i (Julian years), phase phi_i (deg).
PERTURBERS: tuple[tuple[float, float, float], ...] = (
    (0.0071, 2.2353, 49.409),
    (0.0057, 2.7543, 168.173),
    (0.0039, 1.1177, 191.837),
    (0.0037, 15.7866, 21.736),
    (0.0021, 2.1354, 15.704),
    (0.0020, 2.4694, 95.528),
    (0.0018, 32.8493, 49.095),
)

#: Earliest and latest accepted times: the pre-1972 TT - UT polynomial and the series hold over centuries.
EARLIEST_UTC = datetime(1900, 1, 1, tzinfo=UTC)
LATEST_UTC = datetime(2200, 1, 1, tzinfo=UTC)


def parse_utc(value: str | datetime, *, name: str = "time") -> datetime:
    """An ISO 8601 time with a UTC offset (``"2026-03-14T12:00:00Z"``, or a TOML datetime) as aware UTC.

    Raises:
        ValueError: not ISO 8601, no UTC offset (a local time is ambiguous: append ``Z``), or outside
            [1900-01-01, 2200-01-01); the message names ``name`` and the value.
    """
    if isinstance(value, datetime):
        dt = value
    elif isinstance(value, str):
        try:
            dt = datetime.fromisoformat(value.strip())
        except ValueError as exc:
            raise ValueError(
                f"{name}={value!r} is not an ISO 8601 time (expected e.g. '2026-03-14T12:00:00Z')"
            ) from exc
    else:
        raise ValueError(
            f"{name}={value!r}: expected an ISO 8601 UTC time string, e.g. '2026-03-14T12:00:00Z'"
        )
    if dt.tzinfo is None or dt.utcoffset() is None:
        raise ValueError(
            f"{name}={value!r} has no UTC offset: append 'Z' for UTC (e.g. '2026-03-14T12:00:00Z')"
        )
    dt = dt.astimezone(UTC)
    if not EARLIEST_UTC <= dt < LATEST_UTC:
        raise ValueError(
            f"{name}={value!r} is outside the supported range [{EARLIEST_UTC:%Y-%m-%d}, {LATEST_UTC:%Y-%m-%d})"
        )
    return dt


def format_utc(dt: datetime) -> str:
    """``YYYY-MM-DDTHH:MM:SS[.ffffff]Z`` of an aware time (the canonical form kept in configs)."""
    s = dt.astimezone(UTC).replace(tzinfo=None).isoformat()
    return s + "Z"


def tt_minus_utc_s(dt: datetime) -> float:
    """TT - UTC in seconds at UTC time ``dt`` (A-4): 32.184 s + TAI - UTC; the polynomial before 1972."""
    if dt < LEAP_SECONDS[0][0]:
        t = (julian_date_ut(dt) - J2000_JD) / 36525.0
        return 64.184 + 59.0 * t - 51.2 * t**2 - 67.1 * t**3 - 16.4 * t**4
    tai_utc = LEAP_SECONDS[0][1]
    for since, s in LEAP_SECONDS:
        if dt >= since:
            tai_utc = s
    return 32.184 + tai_utc


def julian_date_ut(dt: datetime) -> float:
    """A-1: JD_UT = 2440587.5 + (seconds since 1970-01-01 UTC) / 86400."""
    return UNIX_EPOCH_JD + (dt - _UNIX_EPOCH).total_seconds() / 86400.0


@dataclass(frozen=True)
class MarsTime:
    """Every intermediate of the Mars24 algorithm at one UTC instant (module docstring; deg, h, days, AU).

    Attributes:
        jd_ut, jd_tt: Julian dates (UT, TT). tt_utc_s: TT - UTC, s. dt_j2000_d: days since J2000 (TT).
        mean_anomaly_deg (M), alpha_fms_deg, pbs_deg, eoc_deg (nu - M), ls_deg (L_s, in [0, 360)),
        eot_deg (equation of time), mst_h (mean solar time at the prime meridian, in [0, 24)),
        subsolar_lon_west_deg (in [0, 360)), declination_deg (planetographic delta_s),
        heliocentric_distance_au.
    """

    jd_ut: float
    tt_utc_s: float
    jd_tt: float
    dt_j2000_d: float
    mean_anomaly_deg: float
    alpha_fms_deg: float
    pbs_deg: float
    eoc_deg: float
    ls_deg: float
    eot_deg: float
    mst_h: float
    subsolar_lon_west_deg: float
    declination_deg: float
    heliocentric_distance_au: float

    @property
    def eot_h(self) -> float:
        return self.eot_deg / 15.0

    def lmst_h(self, lon_east_deg: float) -> float:
        """C-3: local mean solar time at east longitude ``lon_east_deg``, h in [0, 24)."""
        return (self.mst_h + lon_east_deg / 15.0) % 24.0

    def ltst_h(self, lon_east_deg: float) -> float:
        """C-4: local true solar time at east longitude ``lon_east_deg``, h in [0, 24)."""
        return (self.mst_h + lon_east_deg / 15.0 + self.eot_deg / 15.0) % 24.0

    def hour_angle_deg(self, lon_east_deg: float) -> float:
        """The sun's hour angle at east longitude ``lon_east_deg``: 15 (LTST - 12), deg in [-180, 180)."""
        return (15.0 * (self.ltst_h(lon_east_deg) - 12.0) + 180.0) % 360.0 - 180.0


def mars_time(utc: str | datetime) -> MarsTime:
    """The Mars24 quantities at UTC time ``utc`` (ISO 8601 string or aware datetime; see :func:`parse_utc`)."""
    dt_utc = parse_utc(utc)
    jd_ut = julian_date_ut(dt_utc)
    tt_utc = tt_minus_utc_s(dt_utc)
    jd_tt = jd_ut + tt_utc / 86400.0
    d = jd_tt - J2000_JD
    m = 19.3871 + 0.52402073 * d
    alpha = 270.3871 + 0.524038496 * d
    pbs = sum(a * math.cos(math.radians(0.985626 * d / tau + phi)) for a, tau, phi in PERTURBERS)
    mr = math.radians(m)
    eoc = (
        (10.691 + 3.0e-7 * d) * math.sin(mr)
        + 0.623 * math.sin(2 * mr)
        + 0.050 * math.sin(3 * mr)
        + 0.005 * math.sin(4 * mr)
        + 0.0005 * math.sin(5 * mr)
        + pbs
    )
    ls = (alpha + eoc) % 360.0
    lr = math.radians(ls)
    eot = 2.861 * math.sin(2 * lr) - 0.071 * math.sin(4 * lr) + 0.002 * math.sin(6 * lr) - eoc
    mst = (24.0 * ((d - 4.5) / 1.027491252 + 44796.0 - 0.00096)) % 24.0
    subsolar_w = (15.0 * mst + eot + 180.0) % 360.0
    dec = math.degrees(math.asin(0.42565 * math.sin(lr))) + 0.25 * math.sin(lr)
    r_au = 1.52367934 * (
        1.00436 - 0.09309 * math.cos(mr) - 0.004336 * math.cos(2 * mr) - 0.00031 * math.cos(3 * mr)
        - 0.00003 * math.cos(4 * mr)
    )  # fmt: skip
    return MarsTime(
        jd_ut=jd_ut,
        tt_utc_s=tt_utc,
        jd_tt=jd_tt,
        dt_j2000_d=d,
        mean_anomaly_deg=m % 360.0,
        alpha_fms_deg=alpha % 360.0,
        pbs_deg=pbs,
        eoc_deg=eoc,
        ls_deg=ls,
        eot_deg=eot,
        mst_h=mst,
        subsolar_lon_west_deg=subsolar_w,
        declination_deg=dec,
        heliocentric_distance_au=r_au,
    )


@dataclass(frozen=True)
class SunAtSite:
    """The sun seen from a site (module docstring): angles in degrees, times in hours.

    Attributes:
        azimuth_deg: direction to the sun, clockwise from north, in [0, 360).
        elevation_deg: above the local horizontal (negative at night).
        ltst_h, lmst_h: local true / mean solar time. hour_angle_deg: 15 (LTST - 12).
        declination_deg, ls_deg: the sun's planetographic declination and L_s at that instant.
        utc: the instant (aware, UTC).
    """

    azimuth_deg: float
    elevation_deg: float
    ltst_h: float
    lmst_h: float
    hour_angle_deg: float
    declination_deg: float
    ls_deg: float
    utc: datetime


def sun_direction(lat_deg: float, declination_deg: float, hour_angle_deg: float) -> tuple[float, float]:
    """(azimuth clockwise from north, elevation), deg, of a sun at declination delta and hour angle H seen
    from planetographic latitude phi (module docstring formulas)."""
    phi, dec, h = (math.radians(v) for v in (lat_deg, declination_deg, hour_angle_deg))
    east = -math.cos(dec) * math.sin(h)
    north = math.cos(phi) * math.sin(dec) - math.sin(phi) * math.cos(dec) * math.cos(h)
    up = math.sin(phi) * math.sin(dec) + math.cos(phi) * math.cos(dec) * math.cos(h)
    elevation = math.degrees(math.asin(max(-1.0, min(1.0, up))))
    azimuth = math.degrees(math.atan2(east, north)) % 360.0
    return azimuth, elevation


def sun_at_site(utc: str | datetime, lat_deg: float, lon_east_deg: float) -> SunAtSite:
    """The sun at planetographic latitude ``lat_deg``, east longitude ``lon_east_deg`` at UTC time ``utc``."""
    mt = mars_time(utc)
    h = mt.hour_angle_deg(lon_east_deg)
    az, el = sun_direction(lat_deg, mt.declination_deg, h)
    return SunAtSite(
        azimuth_deg=az,
        elevation_deg=el,
        ltst_h=mt.ltst_h(lon_east_deg),
        lmst_h=mt.lmst_h(lon_east_deg),
        hour_angle_deg=h,
        declination_deg=mt.declination_deg,
        ls_deg=mt.ls_deg,
        utc=parse_utc(utc),
    )


def format_hours(h: float) -> str:
    """``HH:MM`` of a time of day in hours."""
    minutes = round(h * 60.0) % (24 * 60)
    return f"{minutes // 60:02d}:{minutes % 60:02d}"


__all__ = [
    "LEAP_SECONDS",
    "MarsTime",
    "SunAtSite",
    "format_hours",
    "format_utc",
    "mars_time",
    "parse_utc",
    "sun_at_site",
    "sun_direction",
    "tt_minus_utc_s",
]
