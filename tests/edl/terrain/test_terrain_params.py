"""TerrainParams: validation at the boundary, with errors that name the key, the value and the fix."""

import pytest

from edl.errors import TerrainError
from edl.terrain import TerrainParams


def test_defaults_describe_the_seed_site():
    p = TerrainParams()
    # four 512² levels from 128 m to a 2 m grid; the finest texture is 0.5 m/texel over ~1 km
    assert p.spacings_m == [128.0, 32.0, 8.0, 2.0]
    assert p.texel_spacings_m[-1] == 0.5
    assert (p.grid_size - 1) * p.spacings_m[-1] == pytest.approx(1022.0)
    assert p.valley_width_m == 40_000.0


def test_unknown_key_is_named():
    with pytest.raises(TerrainError, match="crater_agee"):
        TerrainParams.from_dict({"crater_agee": 3.0})


def test_out_of_range_value_names_field_and_value():
    with pytest.raises(TerrainError, match=r"sun_elevation_deg = -5"):
        TerrainParams.from_dict({"sun_elevation_deg": -5})


def test_finest_coarser_than_coarsest_is_refused():
    with pytest.raises(
        TerrainError, match=r"finest_spacing_m=500\.0 is coarser than coarsest_spacing_m=128\.0"
    ):
        TerrainParams.from_dict({"finest_spacing_m": 500.0})


def test_finest_spacing_sets_the_level_count():
    # 128 m / 4^k <= 0.5 m needs k = 4 (128/256 = 0.5): five levels
    p = TerrainParams.from_dict({"finest_spacing_m": 0.5})
    assert p.level_count == 5 and p.spacings_m[-1] == 0.5


def test_grid_size_that_cannot_nest_is_refused():
    with pytest.raises(TerrainError, match="grid_size=100 with refinement=4"):
        TerrainParams.from_dict({"grid_size": 100})


def test_site_xy_needs_a_dem():
    with pytest.raises(TerrainError, match="need dem_path"):
        TerrainParams.from_dict({"site_x_m": 1.0, "site_y_m": 2.0})


def test_relative_dem_path_resolves_against_the_scenario(tmp_path):
    p = TerrainParams.from_dict({"dem_path": "dem.tif", "site_x_m": 0.0, "site_y_m": 0.0}, base_dir=tmp_path)
    assert p.dem_path == str(tmp_path / "dem.tif")
