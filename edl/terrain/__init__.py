"""Multi-resolution crater terrain of the landing site (the paper §3.1): nested DEM levels with albedo,
baked shading and cast shadows, a planetary backdrop, cached on disk.

Public API:

- :class:`TerrainParams` — the scenario's ``[terrain]`` table (``TerrainParams.from_dict``).
- :func:`build_pyramid` — build or load the :class:`TerrainPyramid` (cached by content hash).
- :class:`TerrainLevel` — one level (grid convention in :mod:`edl.terrain.level`).
- :mod:`edl.terrain.export` — GeoTIFF, MuJoCo hfield data, textured trimesh for pyrender.
"""

from edl.config.terrain import MARS_RADIUS_M, TerrainParams
from edl.terrain.backdrop import Backdrop
from edl.terrain.level import TerrainLevel
from edl.terrain.pyramid import TerrainPyramid, build_pyramid, default_cache_dir, terrain_levels

__all__ = [
    "MARS_RADIUS_M",
    "Backdrop",
    "TerrainLevel",
    "TerrainParams",
    "TerrainPyramid",
    "build_pyramid",
    "default_cache_dir",
    "terrain_levels",
]
