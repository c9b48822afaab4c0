"""Shared small pyramids for the terrain tests (built once per session, without the disk cache)."""

import pytest

from edl.terrain import TerrainParams, build_pyramid
from tests.edl.terrain._terrain_cases import NO_ARTIFICIAL, SMALL


@pytest.fixture(scope="session")
def small_params():
    return TerrainParams.from_dict(SMALL)


@pytest.fixture(scope="session")
def small_pyramid(small_params):
    return build_pyramid(small_params, use_cache=False)


@pytest.fixture(scope="session")
def base_only_pyramid():
    return build_pyramid(TerrainParams.from_dict({**SMALL, **NO_ARTIFICIAL}), use_cache=False)
