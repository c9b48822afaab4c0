"""The planetary backdrop: a coarse Mars texture on a patch of a sphere of Mars radius (the paper §3.1).

The seed mapped a 30° x 45° picture of the Martian surface onto the matching patch of a sphere of
Martian radius, so that high-altitude views and the horizon are filled and coincide with the DEM. No
orbital image ships with moc-sim, so the picture is synthesised the way the levels are: a planar
tangent-plane grid (site ENU, square pixels of side ``L / width``) carries the valley (the synthetic
valley continues along its axis; a DEM site keeps its DEM where it has one), large-scale fBm relief,
craters from the same Mars production function (D >= 3 px, complex craters with d = 0.25 D^0.49 above
8 km) and an albedo pattern; it is shaded with the site's sun (the sun direction is taken as uniform over
the patch) and the coarsest level's shaded texture is pasted, block-averaged, over its footprint so the
backdrop and the terrain coincide. The planar texture is then resampled onto an equirectangular
lat/lon grid: ``texture[i, j]`` is at latitude ``lat_min + (i + 0.5) dlat`` (row 0 is the south edge,
like the levels) and longitude ``lon_min + (j + 0.5) dlon``.

Geometry: :meth:`Backdrop.site_frame_points` maps (lat, lon) on the sphere to the site frame N
(east-north-up at the site, origin on the sphere surface at the site, so the sphere's centre is at
(0, 0, -R)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from edl.terrain.craters import CRATER_DTYPE, CraterLaw, CraterMorphology, TexelGrid, sample_diameters
from edl.terrain.fbm import fbm_surface, psd_constant
from edl.terrain.level import TerrainLevel
from edl.terrain.shading import cast_shadows, shade


@dataclass(frozen=True, eq=False)
class Backdrop:
    """Equirectangular Mars texture on a sphere patch (see module docstring for the conventions).

    Attributes:
        texture: (H, W) float32 shaded radiance factor in [0, 1], row 0 = south edge.
        albedo: (H, W) float32 normal albedo.
        lat_range_deg, lon_range_deg: (min, max) of the patch, degrees (east-positive longitude).
        radius_m: sphere radius (Mars mean radius 3389.5 km by default).
        site_lat_deg, site_lon_deg: the site (origin of frame N).
    """

    texture: np.ndarray
    albedo: np.ndarray
    lat_range_deg: tuple[float, float]
    lon_range_deg: tuple[float, float]
    radius_m: float
    site_lat_deg: float
    site_lon_deg: float

    @property
    def angular_extent_deg(self) -> tuple[float, float]:
        """(latitude span, longitude span), degrees."""
        return (self.lat_range_deg[1] - self.lat_range_deg[0], self.lon_range_deg[1] - self.lon_range_deg[0])

    def site_frame_points(self, lat_deg, lon_deg, height_m=0.0) -> np.ndarray:
        """Site-frame ENU position (..., 3) of sphere points at (lat, lon) and ``height_m`` above it, metres."""
        lat = np.radians(np.asarray(lat_deg, dtype=np.float64))
        lon = np.radians(np.asarray(lon_deg, dtype=np.float64))
        r = self.radius_m + np.asarray(height_m, dtype=np.float64)
        p = np.stack([r * np.cos(lat) * np.cos(lon), r * np.cos(lat) * np.sin(lon), r * np.sin(lat)], axis=-1)
        lat0, lon0 = math.radians(self.site_lat_deg), math.radians(self.site_lon_deg)
        p0 = self.radius_m * np.array(
            [math.cos(lat0) * math.cos(lon0), math.cos(lat0) * math.sin(lon0), math.sin(lat0)]
        )
        east = np.array([-math.sin(lon0), math.cos(lon0), 0.0])
        north = np.array([-math.sin(lat0) * math.cos(lon0), -math.sin(lat0) * math.sin(lon0), math.cos(lat0)])
        up = np.array([math.cos(lat0) * math.cos(lon0), math.cos(lat0) * math.sin(lon0), math.sin(lat0)])
        d = p - p0
        return np.stack([d @ east, d @ north, d @ up], axis=-1)

    def texel_lat_lon(self) -> tuple[np.ndarray, np.ndarray]:
        """Latitudes (H,) and longitudes (W,) of the texel centres, degrees."""
        h, w = self.texture.shape
        lat = (
            self.lat_range_deg[0] + (np.arange(h) + 0.5) * (self.lat_range_deg[1] - self.lat_range_deg[0]) / h
        )
        lon = (
            self.lon_range_deg[0] + (np.arange(w) + 0.5) * (self.lon_range_deg[1] - self.lon_range_deg[0]) / w
        )
        return lat, lon

    def to_dict(self) -> tuple[dict, dict[str, np.ndarray]]:
        meta = {
            "lat_range_deg": list(self.lat_range_deg),
            "lon_range_deg": list(self.lon_range_deg),
            "radius_m": self.radius_m,
            "site_lat_deg": self.site_lat_deg,
            "site_lon_deg": self.site_lon_deg,
        }
        return meta, {"texture": self.texture, "albedo": self.albedo}

    @classmethod
    def from_dict(cls, meta: dict, arrays: dict[str, np.ndarray]) -> Backdrop:
        return cls(
            texture=arrays["texture"],
            albedo=arrays["albedo"],
            lat_range_deg=tuple(meta["lat_range_deg"]),
            lon_range_deg=tuple(meta["lon_range_deg"]),
            radius_m=meta["radius_m"],
            site_lat_deg=meta["site_lat_deg"],
            site_lon_deg=meta["site_lon_deg"],
        )


def build_backdrop(params, base, level0: TerrainLevel, rng: np.random.Generator) -> Backdrop:
    """Synthesize the backdrop for ``params`` around the coarsest level (see module docstring)."""
    from edl.terrain.base import valley_height

    r_m = params.body_radius_m
    lat0, lon0 = params.site_lat_deg, params.site_lon_deg
    lat_span, lon_span = params.backdrop_lat_span_deg, params.backdrop_lon_span_deg
    w = params.backdrop_width_px
    h_px = max(8, round(w * lat_span / lon_span))
    bd = Backdrop(
        texture=np.zeros((1, 1), np.float32),
        albedo=np.zeros((1, 1), np.float32),
        lat_range_deg=(lat0 - lat_span / 2, lat0 + lat_span / 2),
        lon_range_deg=(lon0 - lon_span / 2, lon0 + lon_span / 2),
        radius_m=r_m,
        site_lat_deg=lat0,
        site_lon_deg=lon0,
    )
    # planar tangent grid covering the patch
    lat_e = np.linspace(*bd.lat_range_deg, 9)
    lon_e = np.linspace(*bd.lon_range_deg, 9)
    corners = bd.site_frame_points(*np.meshgrid(lat_e, lon_e, indexing="ij"))
    side = 2.0 * float(np.max(np.abs(corners[..., :2]))) * 1.02
    mp = w
    texel = side / mp
    grid = TexelGrid(mp, texel, -side / 2, -side / 2)
    xs = grid.centres()
    X, Y = np.meshgrid(xs, xs)
    # relief: the valley (synthetic) or the DEM where it has data, plus large-scale fBm and craters
    if params.dem_path is None:
        relief = valley_height(params, X, Y)
    else:
        relief = np.zeros_like(X)
        inside = (
            (base.x0_m <= X)
            & (base.x0_m + (base.height_m.shape[1] - 1) * base.spacing_m >= X)
            & (base.y0_m <= Y)
            & (base.y0_m + (base.height_m.shape[0] - 1) * base.spacing_m >= Y)
        )
        relief[inside] = base.sample(X[inside], Y[inside], order=1)
    c = psd_constant(0.8, 300.0, 10_000.0, 500_000.0)
    relief = relief + fbm_surface(mp, texel, c, 0.8, 500_000.0, rng)
    law = CraterLaw(params.crater_age_gyr, params.crater_density_scale, params.crater_equilibrium_fraction)
    d = sample_diameters(rng, law.cumulative_per_m2, side * side, 3.0 * texel, 200_000.0)
    craters = np.zeros(len(d), CRATER_DTYPE)
    craters["diameter_m"] = d
    craters["x_m"] = grid.x_edge_m + rng.random(len(d)) * side
    craters["y_m"] = grid.y_edge_m + rng.random(len(d)) * side
    craters["degradation"] = rng.random(len(d)) * params.crater_degradation_max
    ch, _ca = CraterMorphology(params.crater_transition_m, params.crater_ejecta_extent, 0.0, 0.0).render(
        grid, craters
    )
    relief = relief + ch
    ca_c = psd_constant(0.5, 0.04, 100_000.0, 500_000.0)
    albedo = np.clip(params.albedo_mean + fbm_surface(mp, texel, ca_c, 0.5, 500_000.0, rng), 0.05, 0.6)
    lit, _ = cast_shadows(grid, relief, params.sun_azimuth_deg, params.sun_elevation_deg)
    shaded = shade(
        relief,
        texel,
        albedo,
        lit,
        params.sun_azimuth_deg,
        params.sun_elevation_deg,
        params.lunar_lambert_L,
        params.ambient,
    )
    # paste the coarsest level's texture (block-averaged to the backdrop pixel) over its footprint
    t0 = level0.spacing_m / level0.texture_factor
    m0 = level0.shaded.shape[0]
    half0 = m0 * t0 / 2
    blur = max(0.0, 0.5 * texel / t0)
    for src, dst in ((level0.shaded, shaded), (level0.albedo, albedo)):
        sm = ndimage.gaussian_filter(src.astype(np.float64), blur) if blur > 0 else src
        inside = (np.abs(X) < half0) & (np.abs(Y) < half0)
        col = (X[inside] + half0) / t0 - 0.5
        row = (Y[inside] + half0) / t0 - 0.5
        vals = ndimage.map_coordinates(sm, [row, col], order=1, mode="nearest")
        # feather over the outer 10 % so the seam is soft
        edge = np.minimum(half0 - np.abs(X[inside]), half0 - np.abs(Y[inside])) / (0.1 * half0)
        wgt = np.clip(edge, 0.0, 1.0)
        dst[inside] = wgt * vals + (1 - wgt) * dst[inside]
    # resample to equirectangular
    lat_c = bd.lat_range_deg[0] + (np.arange(h_px) + 0.5) * lat_span / h_px
    lon_c = bd.lon_range_deg[0] + (np.arange(w) + 0.5) * lon_span / w
    enu = bd.site_frame_points(*np.meshgrid(lat_c, lon_c, indexing="ij"))
    col = (enu[..., 0] - grid.x_edge_m) / texel - 0.5
    row = (enu[..., 1] - grid.y_edge_m) / texel - 0.5
    tex = ndimage.map_coordinates(shaded.astype(np.float64), [row, col], order=1, mode="nearest")
    alb = ndimage.map_coordinates(albedo, [row, col], order=1, mode="nearest")
    return Backdrop(
        texture=np.clip(tex, 0, 1).astype(np.float32),
        albedo=alb.astype(np.float32),
        lat_range_deg=bd.lat_range_deg,
        lon_range_deg=bd.lon_range_deg,
        radius_m=r_m,
        site_lat_deg=lat0,
        site_lon_deg=lon0,
    )
