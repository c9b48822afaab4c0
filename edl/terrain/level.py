"""The data contract of one terrain level, shared by the terrain builder, the MuJoCo world and the renderers.

Site frame N: the landing site's local east-north-up tangent plane, origin at the landing site on the
datum (z = 0 is the site's reference elevation, not the areoid). All lengths in metres.

Grid convention (georeferenced, "south-west origin"): ``height_m[i, j]`` is the elevation of the grid
point at east ``x = x0_m + j * spacing_m`` and north ``y = y0_m + i * spacing_m``; row index grows to the
north, column index to the east. ``(x0_m, y0_m)`` is the centre of the south-west grid point. Levels are
square (n x n) and centred on the site, so ``x0_m = y0_m = -(n - 1) / 2 * spacing_m`` for a centred level.

The texture rasters (``albedo``, ``shaded``) use the same orientation and extent with ``texture_factor``
texels per grid cell along each axis (texel spacing ``spacing_m / texture_factor``), texel centres
offset like the grid's: texel (k, l) centre at x = x0 - spacing/2 + (l + 0.5) * spacing / factor.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True, eq=False)
class TerrainLevel:
    """One nested terrain level (see module docstring for the grid convention).

    Attributes:
        index: 0 for the coarsest level, increasing towards the finest.
        spacing_m: grid spacing in metres.
        x0_m, y0_m: site-frame east/north of the south-west grid point, metres.
        height_m: (n, n) float32 elevation above the site datum, metres.
        albedo: (m, m) float32 normal albedo in [0, 1], m = n * texture_factor.
        shaded: (m, m) float32 rendered radiance factor in [0, 1]: albedo x shading x cast shadow.
        mask: (n, n) float32 valley-floor mask in [0, 1] (1 where artificial terrain was added).
        texture_factor: texels per grid cell along each axis (>= 1).
        meta: free-form provenance (parameters, hashes, seeds) for the rasters' metadata.
    """

    index: int
    spacing_m: float
    x0_m: float
    y0_m: float
    height_m: np.ndarray
    albedo: np.ndarray
    shaded: np.ndarray
    mask: np.ndarray
    texture_factor: int = 1
    meta: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        return int(self.height_m.shape[0])

    @property
    def extent_m(self) -> float:
        """Side length covered by the grid points, (n - 1) * spacing, metres."""
        return (self.n - 1) * self.spacing_m

    @property
    def bounds_m(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the grid points in the site frame, metres."""
        return (self.x0_m, self.x0_m + self.extent_m, self.y0_m, self.y0_m + self.extent_m)

    def contains(self, x: float, y: float, margin_m: float = 0.0) -> bool:
        x_min, x_max, y_min, y_max = self.bounds_m
        return x_min + margin_m <= x <= x_max - margin_m and y_min + margin_m <= y <= y_max - margin_m

    def height_at(self, x, y) -> np.ndarray:
        """Bilinear elevation at site-frame points (x, y) (arrays broadcast), metres; clamps at the edges."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        fj = np.clip((x - self.x0_m) / self.spacing_m, 0, self.n - 1)
        fi = np.clip((y - self.y0_m) / self.spacing_m, 0, self.n - 1)
        j0 = np.minimum(np.floor(fj).astype(int), self.n - 2)
        i0 = np.minimum(np.floor(fi).astype(int), self.n - 2)
        tj = fj - j0
        ti = fi - i0
        h = self.height_m
        return (
            h[i0, j0] * (1 - ti) * (1 - tj)
            + h[i0, j0 + 1] * (1 - ti) * tj
            + h[i0 + 1, j0] * ti * (1 - tj)
            + h[i0 + 1, j0 + 1] * ti * tj
        )
