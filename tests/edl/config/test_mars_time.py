"""Mars24 (edl.config.mars_time) against the GISS worked examples, physical checks, and marstime if present."""

from __future__ import annotations

import math
from datetime import UTC, datetime, timedelta

import pytest

from edl.config.mars_time import (
    format_hours,
    mars_time,
    parse_utc,
    sun_at_site,
    sun_direction,
    tt_minus_utc_s,
)

# The GISS "Mars24 Algorithm and Worked Examples" page prints 5 decimals: half a unit of the last digit plus
# float rounding.
PRINTED = 1.5e-5


def test_worked_example_a_2000_01_06():
    """Example A: 2000-01-06 00:00:00 UTC at the prime meridian (the page's intermediate values)."""
    m = mars_time("2000-01-06T00:00:00Z")
    assert m.jd_ut == 2451549.5
    assert m.tt_utc_s == pytest.approx(64.184, abs=1e-9)
    assert m.jd_tt == pytest.approx(2451549.500743, abs=1e-6)
    assert m.dt_j2000_d == pytest.approx(4.500743, abs=1e-6)
    assert m.pbs_deg == pytest.approx(0.00142, abs=PRINTED)
    assert m.eoc_deg == pytest.approx(4.44193, abs=PRINTED)
    assert m.ls_deg == pytest.approx(277.18758, abs=PRINTED)
    assert m.eot_deg == pytest.approx(-5.18774, abs=PRINTED)
    assert m.eot_h == pytest.approx(-0.34585, abs=PRINTED)
    assert m.mst_h == pytest.approx(23.99431, abs=PRINTED)
    assert m.lmst_h(0.0) == pytest.approx(23.99431, abs=PRINTED)
    assert m.ltst_h(0.0) == pytest.approx(23.64846, abs=PRINTED)


def test_worked_example_b_spirit_at_gusev():
    """Example B: 2004-01-03 13:46:31 UTC at 184.702 W (Spirit's landing site): L_s and LTST 00:00:01."""
    m = mars_time("2004-01-03T13:46:31Z")
    assert m.tt_utc_s == pytest.approx(64.184, abs=1e-9)
    assert m.ls_deg == pytest.approx(327.32416, abs=PRINTED)
    assert m.ltst_h(-184.702) == pytest.approx(0.00025, abs=PRINTED)


def test_tt_minus_utc_leap_seconds():
    assert tt_minus_utc_s(datetime(1972, 1, 1, tzinfo=UTC)) == pytest.approx(42.184)
    assert tt_minus_utc_s(datetime(2016, 12, 31, 23, 59, 59, tzinfo=UTC)) == pytest.approx(68.184)
    assert tt_minus_utc_s(datetime(2026, 6, 1, tzinfo=UTC)) == pytest.approx(69.184)
    # the pre-1972 polynomial joins the table to within a few seconds (it models TT - UT, not UTC)
    assert abs(tt_minus_utc_s(datetime(1971, 12, 31, tzinfo=UTC)) - 42.184) < 5.0


def _ls_crossing(start: datetime, days: int) -> datetime:
    """The instant in [start, start + days] where L_s wraps through 0 (bisection to a second)."""
    lo, hi = start, start + timedelta(days=days)
    for _ in range(40):
        mid = lo + (hi - lo) / 2
        if mars_time(mid).ls_deg > 180.0:
            lo = mid
        else:
            hi = mid
    return hi


@pytest.mark.parametrize(
    ("search_from", "equinox"),
    [
        # Mars Year 25 and 36 begin (L_s = 0): 2000-05-31 and 2021-02-07 (Piqueux et al. 2015's MY calendar)
        (datetime(2000, 5, 1, tzinfo=UTC), datetime(2000, 5, 31, 12, tzinfo=UTC)),
        (datetime(2021, 1, 10, tzinfo=UTC), datetime(2021, 2, 7, 12, tzinfo=UTC)),
    ],
)
def test_ls_zero_at_the_northern_spring_equinox(search_from, equinox):
    t0 = _ls_crossing(search_from, 60)
    assert abs((t0 - equinox).total_seconds()) < 1.0 * 86400  # the calendar's dates are whole days


def test_declination_bounds_and_subsolar_point():
    """|delta| <= asin(0.42565) + 0.25 deg = 25.44 deg over a Mars year (extremes at L_s 90 and 270), and the
    sun is at the zenith of the subsolar point (latitude delta, west longitude Lambda_s)."""
    bound = math.degrees(math.asin(0.42565)) + 0.25
    decs = []
    t = datetime(2024, 1, 1, tzinfo=UTC)
    for k in range(0, 687, 3):
        m = mars_time(t + timedelta(days=k))
        decs.append((m.declination_deg, m.ls_deg))
        assert abs(m.declination_deg) <= bound + 1e-12
        sun = sun_at_site(t + timedelta(days=k), m.declination_deg, -m.subsolar_lon_west_deg)
        assert sun.elevation_deg == pytest.approx(90.0, abs=1e-5)
    dmax, ls_max = max(decs)
    dmin, ls_min = min(decs)
    assert dmax > bound - 0.05 and abs(ls_max - 90.0) < 3.0
    assert dmin < -bound + 0.05 and abs(ls_min - 270.0) < 3.0


@pytest.mark.parametrize("lat", [-11.0, 4.5, 45.0, -70.0])
def test_noon_elevation_is_90_minus_lat_minus_declination(lat):
    """At LTST 12:00 (hour angle 0) e = 90 - |phi - delta|, the sun due north when delta > phi, else south."""
    lon = -41.0
    t = datetime(2026, 3, 14, tzinfo=UTC)
    for _ in range(6):  # Newton on LTST (24 h of LTST per sol of 1.0275 days)
        err = (mars_time(t).ltst_h(lon) - 12.0 + 12.0) % 24.0 - 12.0
        t -= timedelta(days=err / 24.0 * 1.0274912517)
    sun = sun_at_site(t, lat, lon)
    assert abs(sun.hour_angle_deg) < 1e-6
    assert format_hours(sun.ltst_h) == "12:00"
    assert sun.elevation_deg == pytest.approx(90.0 - abs(lat - sun.declination_deg), abs=1e-6)
    expected = 0.0 if sun.declination_deg > lat else 180.0
    assert (sun.azimuth_deg - expected + 180.0) % 360.0 - 180.0 == pytest.approx(0.0, abs=1e-4)


def test_morning_sun_in_the_east_afternoon_in_the_west():
    az_am, el_am = sun_direction(-11.0, -5.0, -45.0)
    az_pm, el_pm = sun_direction(-11.0, -5.0, 45.0)
    assert 0.0 < az_am < 180.0 and 180.0 < az_pm < 360.0
    assert el_am == pytest.approx(el_pm)
    assert az_am + az_pm == pytest.approx(360.0)
    # midnight at the equator at equinox: the sun straight below
    assert sun_direction(0.0, 0.0, 180.0)[1] == pytest.approx(-90.0)


def test_parse_utc_refuses_ambiguous_or_bad_times():
    assert parse_utc("2026-03-14T12:00:00+02:00") == datetime(2026, 3, 14, 10, tzinfo=UTC)
    with pytest.raises(ValueError, match="no UTC offset"):
        parse_utc("2026-03-14T12:00:00", name="landing_utc")
    with pytest.raises(ValueError, match=r"landing_utc='noon'.*ISO 8601"):
        parse_utc("noon", name="landing_utc")
    with pytest.raises(ValueError, match="outside the supported range"):
        parse_utc("2300-01-01T00:00:00Z")
    with pytest.raises(ValueError, match="expected an ISO 8601"):
        parse_utc(12.0)


def test_cross_check_with_marstime_if_installed():
    """marstime 0.5.6 implements AM2000 with its original constants (M = 19.3870 + 0.52402075 dt,
    alpha_FMS = 270.3863 + 0.52403840 dt): at the same dt_J2000 its L_s differs from the revised Mars24
    constants by 0.0008 deg + 1.6e-8 deg/day x dt (< 0.003 deg within 2000-2050); MST, whose formula is the
    same, agrees to float rounding. Not a dependency: skipped where it is not installed."""
    mt = pytest.importorskip("marstime")
    for iso in (
        "2000-01-06T00:00:00Z",
        "2004-01-03T13:46:31Z",
        "2012-08-06T05:17:57Z",
        "2026-11-20T18:30:00Z",
    ):
        m = mars_time(iso)
        d = m.dt_j2000_d
        assert (m.ls_deg - float(mt.Mars_Ls(d)) + 180) % 360 - 180 == pytest.approx(0.0, abs=3e-3)
        assert m.mst_h == pytest.approx(float(mt.Coordinated_Mars_Time(d)), abs=1e-9)
        assert m.eot_deg == pytest.approx(float(mt.equation_of_time(d)), abs=3e-3)
        assert m.declination_deg == pytest.approx(float(mt.solar_declination(mt.Mars_Ls(d))), abs=3e-3)
