"""[terrain] landing_utc: the flight's sun from the landing time at the site (Mars24), validated at load."""

from __future__ import annotations

from datetime import UTC, datetime

import pytest

from edl.config.mars_time import sun_at_site
from edl.config.terrain import TerrainParams
from edl.errors import TerrainError

DAY = "2026-11-21T06:30:00Z"  # local true solar time ~12:50 at the default site (11 S, 41 W)
NIGHT = "2026-11-20T18:30:00Z"  # ~00:17 there


def test_default_has_no_landing_time_and_keeps_its_fixed_sun():
    p = TerrainParams()
    assert p.landing_utc is None
    assert (p.sun_azimuth_deg, p.sun_elevation_deg) == (135.0, 30.0)
    assert "landing_utc" not in p.model_dump()  # the dump (terrain cache key) is what it was before the key


def test_landing_time_sets_the_sun_at_the_site():
    p = TerrainParams.from_dict({"landing_utc": DAY, "site_lat_deg": -4.5, "site_lon_deg": -30.0})
    sun = sun_at_site(DAY, -4.5, -30.0)
    assert p.sun_azimuth_deg == pytest.approx(sun.azimuth_deg)
    assert p.sun_elevation_deg == pytest.approx(sun.elevation_deg)
    assert p.landing_utc == DAY
    # the dump keeps the time, not the derived sun: re-validating it (the cache, replace) recomputes the same
    dumped = p.model_dump(mode="json")
    assert "sun_azimuth_deg" not in dumped and dumped["landing_utc"] == DAY
    assert TerrainParams.model_validate(dumped) == p
    moved = p.replace(site_lat_deg=30.0)
    assert moved.sun_elevation_deg == pytest.approx(sun_at_site(DAY, 30.0, -30.0).elevation_deg)
    fixed = p.replace(landing_utc=None, sun_azimuth_deg=10.0, sun_elevation_deg=20.0)
    assert (fixed.landing_utc, fixed.sun_azimuth_deg, fixed.sun_elevation_deg) == (None, 10.0, 20.0)


def test_landing_time_accepts_a_toml_datetime_and_offsets():
    as_dt = TerrainParams.from_dict({"landing_utc": datetime(2026, 11, 21, 6, 30, tzinfo=UTC)})
    as_offset = TerrainParams.from_dict({"landing_utc": "2026-11-21T08:30:00+02:00"})
    assert as_dt.landing_utc == as_offset.landing_utc == DAY
    assert as_dt.sun_elevation_deg == as_offset.sun_elevation_deg


@pytest.mark.parametrize(
    ("table", "match"),
    [
        (
            {"landing_utc": DAY, "sun_azimuth_deg": 100.0},
            r"not both \(also given: \{'sun_azimuth_deg': 100.0\}",
        ),
        (
            {"landing_utc": NIGHT},
            r"landing_utc='2026-11-20T18:30:00Z'.*elevation is -8\d\.\d deg.*it is night",
        ),
        (
            {"landing_utc": "2026-11-21 06:30"},
            r"landing_utc='2026-11-21 06:30' has no UTC offset: append 'Z'",
        ),
        ({"landing_utc": "tomorrow"}, r"landing_utc='tomorrow' is not an ISO 8601 time"),
    ],
)
def test_landing_time_errors_name_the_field_and_value(table, match):
    with pytest.raises(TerrainError, match=match):
        TerrainParams.from_dict(table)
