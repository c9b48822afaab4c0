"""The terrain as an MJCF fragment: one MuJoCo hfield per terrain level, textured with its baked radiance.

What this module builds (``terrain_mjcf``) is spliced into the full scene by ``edl.truth.world``: an ``<asset>``
fragment, a ``<worldbody>`` fragment and a dict of in-memory asset files (binary hfields, PNG textures) to
pass to ``mujoco.MjModel.from_xml_string(xml, assets=...)``.

Heights (docs/stack.md, measured): MuJoCo normalises each hfield's elevation data to [0, 1] and rescales it by
``size[2]``. Heights are only consistent across levels if every level gets its own
``size[2] = max - min`` and the geom sits at ``pos.z = min``; this module does exactly that. Elevation is
written as MuJoCo's binary hfield format (int32 nrow, int32 ncol, float32 data, row-major), already
normalised, so the data keep float32 precision. Row 0 of the data is the south edge (y = -size[1]),
matching :class:`~edl.terrain.level.TerrainLevel` (verified against ``mj_ray`` in the tests).

Textures: MuJoCo maps a 2-D texture once over the hfield's extent with texture row 0 at the *north* edge
(image orientation), so the level's ``shaded`` raster (row 0 = south) is flipped. The TerrainLevel
texture covers ``n * spacing`` (half a cell beyond the outer grid points on every side), the hfield only
``(n - 1) * spacing``: the raster is cropped (even ``texture_factor``) or resampled (odd) to the grid
extent so texels stay registered to the ground. Materials are emissive (``emission=1``) and the camera
renderer draws with no lights, so the rendered colour is the baked radiance factor itself (albedo x
shading x cast shadows, as in the paper's texture maps); real-time shadows would cost ~3x (docs/stack.md).

Z-fighting (docs/stack.md): two overlapping nested hfields z-fight. Every level except the finest therefore
exists twice: ``full`` and ``sunk`` (its vertices lying at least one of its cells inside the next finer
level's footprint are lowered below that level's minimum). Per frame the camera draws the *level set*
``k`` = {level k full, level k-1 sunk, backdrop}; see :meth:`TerrainScene.level_set`. The choice is made
by rewriting ``model.geom_group`` of the terrain geoms between two groups (``SHOWN_GROUP`` /
``HIDDEN_GROUP``) and rendering with only the shown group enabled. This needs two MuJoCo geom groups
whatever the number of levels (MuJoCo has six), rather than one group per level. ``geom_group`` only
affects visualisation (and ``mj_ray`` calls that pass a group filter); collisions use contype/conaffinity.
Sunk variants and the backdrop have contype = conaffinity = 0 (no contacts); full levels collide.

Backdrop: a spherical-cap annulus (Mars mean radius) around and below the coarsest level, coloured with
that level's mean radiance, so a tilted or high view never shows empty space next to the map. Its
surface drops as ``r^2 / (2R)`` (curvature) and starts ``sink_m`` under the coarsest level's minimum.

``calibration_levels`` builds an analytic test pyramid (multi-scale gratings, optional landmark dots)
that satisfies the TerrainLevel contract; tests and ``benchmarks/render.py`` use it until the terrain
builder's pyramid is available, and it remains the camera's calibration target.
"""

from __future__ import annotations

import io
import math
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from edl.errors import TerrainError
from edl.terrain.level import TerrainLevel

#: Geom group of the terrain geoms drawn in the current frame (the camera enables only this group).
SHOWN_GROUP = 2
#: Geom group of the terrain geoms not drawn in the current frame (off in MuJoCo's viewer by default).
HIDDEN_GROUP = 4
#: Mars mean radius, metres (IAU 2015 / MOLA mean radius 3389.5 km).
MARS_RADIUS_M = 3_389_500.0


@dataclass(frozen=True)
class Backdrop:
    """Spherical-cap annulus around the coarsest level.

    Attributes:
        outer_radius_m: outer edge, metres from the site (default 650 km: beyond the horizon
            distance sqrt(2 R h) = 610 km seen from 55 km).
        sink_m: how far the cap starts below the coarsest level's minimum height, metres (> 0). ``None``:
            1 % of the coarsest level's extent.
        planet_radius_m: radius of curvature, metres.
        rgb: colour in [0, 1]; ``None``: the coarsest level's mean shaded radiance (grey).
        rings, sectors: tessellation (the drop r^2/2R is sampled on geometrically spaced rings).
    """

    outer_radius_m: float = 650_000.0
    sink_m: float | None = None
    planet_radius_m: float = MARS_RADIUS_M
    rgb: tuple[float, float, float] | None = None
    rings: int = 24
    sectors: int = 48

    def __post_init__(self) -> None:
        if not (self.outer_radius_m > 0 and math.isfinite(self.outer_radius_m)):
            raise TerrainError(f"Backdrop.outer_radius_m: must be > 0 m, got {self.outer_radius_m!r}")
        if self.sink_m is not None and not self.sink_m > 0:
            raise TerrainError(
                f"Backdrop.sink_m: must be > 0 m (or None for 1 % of the extent), got {self.sink_m!r}"
            )
        if not self.planet_radius_m > self.outer_radius_m:
            raise TerrainError(
                f"Backdrop.planet_radius_m: must exceed outer_radius_m={self.outer_radius_m}, "
                f"got {self.planet_radius_m!r}"
            )
        if self.rings < 2 or self.sectors < 8:
            raise TerrainError(
                f"Backdrop.rings/sectors: need rings >= 2 and sectors >= 8, got {self.rings}, {self.sectors}"
            )
        if self.rgb is not None and (len(self.rgb) != 3 or not all(0 <= c <= 1 for c in self.rgb)):
            raise TerrainError(f"Backdrop.rgb: expected three values in [0, 1], got {self.rgb!r}")


@dataclass(frozen=True, eq=False)
class HfieldVariant:
    """One hfield geom as written to MJCF (also what ``edl.ground.pyrender_view`` meshes).

    Attributes:
        geom: geom name; hfield: hfield asset name; material: material name.
        level: index of the TerrainLevel it comes from; sunk: True for the sunk variant.
        height_m: (n, n) float32 heights actually used (sunk vertices lowered), row 0 = south.
        z_min_m, z_range_m: geom ``pos.z`` and hfield ``size[2]``, metres.
        center_xy_m: geom (x, y) position = centre of the grid, metres; half_extent_m: hfield size[0] = size[1].
    """

    geom: str
    hfield: str
    material: str
    level: int
    sunk: bool
    height_m: np.ndarray
    z_min_m: float
    z_range_m: float
    center_xy_m: tuple[float, float]
    half_extent_m: float


@dataclass(frozen=True, eq=False)
class TerrainScene:
    """The terrain MJCF fragment and what the renderers need to drive it.

    Attributes:
        asset_xml: ``<hfield>``, ``<texture>``, ``<material>`` (and backdrop ``<mesh>``) elements, to go
            inside ``<asset>``.
        worldbody_xml: the terrain ``<geom>`` elements, to go inside ``<worldbody>``.
        assets: in-memory files named by the XML (``mujoco.MjModel.from_xml_string(..., assets=assets)``).
        levels: the TerrainLevel list, coarsest first.
        variants: every hfield geom (full and sunk variants), see :class:`HfieldVariant`.
        level_groups: ``level_groups[k]`` = names of the geoms drawn when level k is the finest drawn.
        textures: material name -> (H, W) uint8 texture exactly as uploaded (row 0 = north edge).
        backdrop_geom: name of the backdrop geom (always drawn) or ``None``.
        backdrop_mesh: (vertices (V, 3) float64, faces (F, 3) int) of the backdrop, or ``None``.
        backdrop_rgb: backdrop colour in [0, 1].
    """

    asset_xml: str
    worldbody_xml: str
    assets: dict[str, bytes]
    levels: tuple[TerrainLevel, ...]
    variants: tuple[HfieldVariant, ...]
    level_groups: tuple[tuple[str, ...], ...]
    textures: dict[str, np.ndarray] = field(repr=False)
    backdrop_geom: str | None = None
    backdrop_mesh: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)
    backdrop_rgb: tuple[float, float, float] = (0.5, 0.5, 0.5)

    @property
    def terrain_geoms(self) -> tuple[str, ...]:
        """All terrain geom names whose group the camera rewrites (hfield variants, not the backdrop)."""
        return tuple(v.geom for v in self.variants)

    def level_set(self, k: int) -> tuple[str, ...]:
        """Geoms drawn when level ``k`` is the finest: level k full, level k-1 sunk, and the backdrop."""
        if not 0 <= k < len(self.levels):
            raise TerrainError(f"level_set: k must be in [0, {len(self.levels) - 1}], got {k!r}")
        return self.level_groups[k]

    def variant(self, geom: str) -> HfieldVariant:
        for v in self.variants:
            if v.geom == geom:
                return v
        raise TerrainError(f"variant: no terrain geom named {geom!r}; known: {self.terrain_geoms}")


# ----------------------------------------------------------------------------------------------------------
# validation


def check_levels(levels: Sequence[TerrainLevel]) -> tuple[TerrainLevel, ...]:
    """Validate a nested pyramid (coarsest first) and return it as a tuple; raises TerrainError."""
    levels = tuple(levels)
    if not levels:
        raise TerrainError("levels: empty; pass at least one TerrainLevel (coarsest first)")
    for k, lv in enumerate(levels):
        if not isinstance(lv, TerrainLevel):
            raise TerrainError(f"levels[{k}]: expected TerrainLevel, got {type(lv).__name__}")
        if lv.index != k:
            raise TerrainError(f"levels[{k}].index: expected {k} (coarsest first, no gaps), got {lv.index}")
        h = np.asarray(lv.height_m)
        if h.ndim != 2 or h.shape[0] != h.shape[1] or h.shape[0] < 2:
            raise TerrainError(
                f"levels[{k}].height_m: expected a square (n, n) array with n >= 2, got {h.shape}"
            )
        if not np.all(np.isfinite(h)):
            raise TerrainError(
                f"levels[{k}].height_m: contains NaN/inf; fill voids before building the scene"
            )
        if not (lv.spacing_m > 0 and math.isfinite(lv.spacing_m)):
            raise TerrainError(f"levels[{k}].spacing_m: must be > 0, got {lv.spacing_m!r}")
        tf = int(lv.texture_factor)
        if tf < 1:
            raise TerrainError(f"levels[{k}].texture_factor: must be >= 1, got {lv.texture_factor!r}")
        s = np.asarray(lv.shaded)
        if s.shape != (lv.n * tf, lv.n * tf):
            raise TerrainError(
                f"levels[{k}].shaded: expected shape {(lv.n * tf, lv.n * tf)} (n * texture_factor), got {s.shape}"
            )
        if not np.all(np.isfinite(s)) or s.min() < 0 or s.max() > 1:
            raise TerrainError(f"levels[{k}].shaded: values must be finite and in [0, 1]")
        if k > 0:
            parent = levels[k - 1]
            x0, x1, y0, y1 = lv.bounds_m
            px0, px1, py0, py1 = parent.bounds_m
            if not (px0 <= x0 and x1 <= px1 and py0 <= y0 and y1 <= py1):
                raise TerrainError(
                    f"levels[{k}]: bounds {lv.bounds_m} not inside levels[{k - 1}] bounds {parent.bounds_m}; "
                    "levels must be nested"
                )
            if lv.spacing_m >= parent.spacing_m:
                raise TerrainError(
                    f"levels[{k}].spacing_m={lv.spacing_m} must be finer than levels[{k - 1}].spacing_m="
                    f"{parent.spacing_m}"
                )
    return levels


# ----------------------------------------------------------------------------------------------------------
# rasters


def grid_texture(level: TerrainLevel) -> np.ndarray:
    """The level's ``shaded`` raster restricted to the grid extent, row 0 = south, float32 in [0, 1].

    Returns ((n - 1) * tf, (n - 1) * tf): texel spacing ``spacing / tf``; the first texel's south-west
    corner lies on the south-west grid point. Even ``tf``: an exact crop of tf/2 texels per side; odd
    ``tf``: bilinear resampling at the cropped texel centres (half-texel shift).
    """
    tf = int(level.texture_factor)
    s = np.asarray(level.shaded, dtype=np.float32)
    m = (level.n - 1) * tf
    if tf % 2 == 0:
        c = tf // 2
        return np.ascontiguousarray(s[c : c + m, c : c + m])
    from scipy.ndimage import map_coordinates

    # cropped texel l' has its centre tf/2 + l' texels east of the raster's west edge minus half a texel,
    # i.e. at raster index tf/2 + l' (raster sample l sits at index l): fractional for odd tf.
    idx = tf / 2.0 + np.arange(m)
    ii, jj = np.meshgrid(idx, idx, indexing="ij")
    return map_coordinates(s, [ii, jj], order=1, mode="nearest").astype(np.float32)


def _png(gray_u8: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(gray_u8, mode="L").save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


def _hfield_bytes(height: np.ndarray) -> tuple[bytes, float, float]:
    """MuJoCo binary hfield (normalised to [0, 1]) plus (z_min, z_range)."""
    h = np.asarray(height, dtype=np.float64)
    z_min = float(h.min())
    z_range = float(h.max() - z_min)
    if z_range <= 0.0:
        # A flat level: MuJoCo needs size[2] > 0; data all zero renders the plane at pos.z = z_min.
        z_range = 1e-3
        data = np.zeros_like(h, dtype=np.float32)
    else:
        data = ((h - z_min) / z_range).astype(np.float32)
    n_row, n_col = data.shape
    return struct.pack("<ii", n_row, n_col) + data.tobytes(order="C"), z_min, z_range


def sunk_heights(parent: TerrainLevel, child: TerrainLevel, sink_m: float | None = None) -> np.ndarray:
    """Parent heights with the vertices at least one parent cell inside the child's bounds lowered.

    The lowered vertices go to ``min(child heights) - sink_m`` (default: 2 parent cells, at least 1 m),
    so inside the child's footprint the parent lies strictly below the child and the child wins the depth
    test everywhere except in a band at most one parent cell wide along the child's edge (where the two
    surfaces coincide; the camera keeps that band outside its view, see ``edl.truth.camera.select_level``).
    """
    sink = max(2.0 * parent.spacing_m, 1.0) if sink_m is None else float(sink_m)
    h = np.array(parent.height_m, dtype=np.float64, copy=True)
    x = parent.x0_m + np.arange(parent.n) * parent.spacing_m
    y = parent.y0_m + np.arange(parent.n) * parent.spacing_m
    cx0, cx1, cy0, cy1 = child.bounds_m
    d = parent.spacing_m * (1.0 - 1e-9)
    inside_x = (x >= cx0 + d) & (x <= cx1 - d)
    inside_y = (y >= cy0 + d) & (y <= cy1 - d)
    mask = inside_y[:, None] & inside_x[None, :]
    h[mask] = float(np.min(child.height_m)) - sink
    return h.astype(np.float32)


def backdrop_mesh(
    levels: Sequence[TerrainLevel], backdrop: Backdrop
) -> tuple[np.ndarray, np.ndarray, tuple[float, float, float]]:
    """Vertices (V, 3), faces (F, 3) (counter-clockwise seen from above) and colour of the backdrop."""
    top = levels[0]
    inner = 0.45 * top.extent_m  # inside the coarsest level (half-extent 0.5): no gap at the map's edge
    sink = 0.01 * top.extent_m if backdrop.sink_m is None else backdrop.sink_m
    z0 = float(np.min(top.height_m)) - sink
    radii = np.geomspace(inner, backdrop.outer_radius_m, backdrop.rings)
    ang = np.linspace(0.0, 2 * np.pi, backdrop.sectors, endpoint=False)
    cx = top.x0_m + top.extent_m / 2
    cy = top.y0_m + top.extent_m / 2
    R = backdrop.planet_radius_m
    verts = []
    for r in radii:
        drop = R - math.sqrt(R * R - r * r)  # exact spherical drop (~ r^2 / 2R)
        for a in ang:
            verts.append((cx + r * math.cos(a), cy + r * math.sin(a), z0 - drop))
    faces = []
    S = backdrop.sectors
    for i in range(backdrop.rings - 1):
        for j in range(S):
            a, b = i * S + j, i * S + (j + 1) % S
            c, d = a + S, b + S
            faces.append((a, b, d))
            faces.append((a, d, c))
    rgb = backdrop.rgb or (float(np.mean(top.shaded)),) * 3
    return np.asarray(verts, dtype=np.float64), np.asarray(faces, dtype=np.int64), tuple(rgb)


# ----------------------------------------------------------------------------------------------------------
# MJCF


def terrain_mjcf(
    levels: Sequence[TerrainLevel],
    *,
    backdrop: Backdrop | None = None,
    prefix: str = "terrain",
    sink_m: float | None = None,
) -> TerrainScene:
    """Build the terrain MJCF fragment for a nested pyramid (coarsest first). See the module docstring.

    Args:
        levels: TerrainLevel list, ``levels[k].index == k``, each nested inside its parent and finer.
        backdrop: backdrop parameters, ``None`` for no backdrop.
        prefix: name prefix of every asset and geom (unique in the full scene).
        sink_m: depth of the sunk variants below the child's minimum (see :func:`sunk_heights`).

    Raises:
        TerrainError: a level violates the contract (names the level and field).
    """
    levels = check_levels(levels)
    assets: dict[str, bytes] = {}
    asset_xml: list[str] = []
    body_xml: list[str] = []
    variants: list[HfieldVariant] = []
    textures: dict[str, np.ndarray] = {}
    for k, lv in enumerate(levels):
        mat = f"{prefix}_mat_L{k}"
        tex_name = f"{prefix}_tex_L{k}"
        tex = np.flipud(np.clip(np.rint(grid_texture(lv) * 255.0), 0, 255).astype(np.uint8))
        tex = np.ascontiguousarray(tex)
        textures[mat] = tex
        assets[f"{tex_name}.png"] = _png(tex)
        asset_xml.append(f'<texture name="{tex_name}" type="2d" file="{tex_name}.png"/>')
        asset_xml.append(
            f'<material name="{mat}" texture="{tex_name}" texrepeat="1 1" emission="1" specular="0" '
            f'shininess="0" reflectance="0" rgba="1 1 1 1"/>'
        )
        kinds = [(False, np.asarray(lv.height_m, dtype=np.float32))]
        if k + 1 < len(levels):
            kinds.append((True, sunk_heights(lv, levels[k + 1], sink_m)))
        half = lv.extent_m / 2.0
        cx, cy = lv.x0_m + half, lv.y0_m + half
        for sunk, h in kinds:
            tag = f"L{k}_sunk" if sunk else f"L{k}"
            hf, geom = f"{prefix}_hf_{tag}", f"{prefix}_{tag}"
            data, z_min, z_range = _hfield_bytes(h)
            assets[f"{hf}.bin"] = data
            base = max(0.01 * lv.extent_m, 1.0)
            asset_xml.append(
                f'<hfield name="{hf}" file="{hf}.bin" size="{half!r} {half!r} {z_range!r} {base!r}"/>'
            )
            contact = ' contype="0" conaffinity="0"' if sunk else ""
            group = HIDDEN_GROUP if sunk else SHOWN_GROUP
            body_xml.append(
                f'<geom name="{geom}" type="hfield" hfield="{hf}" material="{mat}" group="{group}" '
                f'pos="{cx!r} {cy!r} {z_min!r}"{contact}/>'
            )
            variants.append(HfieldVariant(geom, hf, mat, k, sunk, h, z_min, z_range, (cx, cy), half))
    bd_geom = None
    bd_mesh = None
    bd_rgb = (0.5, 0.5, 0.5)
    if backdrop is not None:
        verts, faces, bd_rgb = backdrop_mesh(levels, backdrop)
        bd_mesh = (verts, faces)
        bd_geom = f"{prefix}_backdrop"
        vtxt = " ".join(f"{v:.3f}" for v in verts.ravel())
        ftxt = " ".join(str(int(i)) for i in faces.ravel())
        # inertia="shell": an open surface has no volume; the geom is static (worldbody) anyway.
        asset_xml.append(f'<mesh name="{bd_geom}_mesh" vertex="{vtxt}" face="{ftxt}" inertia="shell"/>')
        r, g, b = bd_rgb
        # emission=1 like the terrain: drawn unlit at its own colour
        asset_xml.append(
            f'<material name="{bd_geom}_mat" emission="1" specular="0" shininess="0" reflectance="0" '
            f'rgba="{r:.4f} {g:.4f} {b:.4f} 1"/>'
        )
        body_xml.append(
            f'<geom name="{bd_geom}" type="mesh" mesh="{bd_geom}_mesh" material="{bd_geom}_mat" '
            f'group="{SHOWN_GROUP}" contype="0" conaffinity="0"/>'
        )
    groups = []
    for k in range(len(levels)):
        names = [f"{prefix}_L{k}"]
        if k > 0:
            names.append(f"{prefix}_L{k - 1}_sunk")
        if bd_geom:
            names.append(bd_geom)
        groups.append(tuple(names))
    return TerrainScene(
        asset_xml="\n".join(asset_xml),
        worldbody_xml="\n".join(body_xml),
        assets=assets,
        levels=levels,
        variants=tuple(variants),
        level_groups=tuple(groups),
        textures=textures,
        backdrop_geom=bd_geom,
        backdrop_mesh=bd_mesh,
        backdrop_rgb=bd_rgb,
    )


def camera_rig_xml(
    scene: TerrainScene,
    *,
    fovy_deg: float = 30.0,
    width: int = 512,
    height: int = 512,
    camera: str = "nav_cam",
    rig: str = "camera_rig",
    offscreen: tuple[int, int] | None = None,
    offsamples: int = 0,
) -> str:
    """A stand-alone scene: the terrain plus a mocap body ``rig`` carrying a camera ``camera``.

    The camera frame is MuJoCo's (x right, y up, looking along -z); with the rig's identity orientation
    it looks straight down with image-up = north. Used by the tests, the benchmark and pre-launch view
    rendering; ``edl.truth.world`` assembles the flight scene with the vehicle's own camera instead.
    ``offscreen`` = (width, height) of the offscreen buffer (default: the image size). ``offsamples``:
    MSAA samples of the offscreen buffer; 0 by default, since the terrain is anti-aliased by its mipmapped
    textures and level edges stay out of view, and 4x MSAA costs ~2x on a software rasteriser.
    """
    ow, oh = offscreen or (width, height)
    return f"""<mujoco model="terrain_camera_rig">
  <compiler angle="degree"/>
  <visual>
    <global offwidth="{int(ow)}" offheight="{int(oh)}"/>
    <headlight active="0" ambient="0 0 0" diffuse="0 0 0" specular="0 0 0"/>
    <quality shadowsize="0" offsamples="{int(offsamples)}"/>
  </visual>
  <asset>
{scene.asset_xml}
  </asset>
  <worldbody>
{scene.worldbody_xml}
    <body name="{rig}" mocap="true" pos="0 0 1000">
      <camera name="{camera}" fovy="{float(fovy_deg)!r}" mode="fixed" resolution="{int(width)} {int(height)}"/>
    </body>
  </worldbody>
</mujoco>"""


# ----------------------------------------------------------------------------------------------------------
# analytic calibration pyramid

#: texture(x_east (m,), y_north (m,), texel_m) -> (m, m) raster in [0, 1], row i = north coordinate y[i].
TextureFn = Callable[[np.ndarray, np.ndarray, float], np.ndarray]


@dataclass(frozen=True)
class GratingPattern:
    """Multi-scale cosine gratings: a texture whose ground scale can be measured from any frame.

    Grating j has wavelength ``lambda_max_m * 2**-j`` and orientation ``(j * 30 + 7) deg`` (six
    orientations, so gratings of equal orientation are 64x apart in wavelength and never confused in an
    image spectrum spanning less than that). A level only carries gratings of wavelength >= ``min_texels``
    texels (a raised-cosine taper between 1x and 2x that limit), i.e. each level is the band-limited
    version of the same continuous pattern, as a terrain builder's low-pass pyramid would be.
    """

    lambda_max_m: float = 20_000.0
    lambda_min_m: float = 2e-3
    amplitude: float = 0.06
    min_texels: float = 3.0

    def wavelengths(self) -> np.ndarray:
        j = np.arange(0, 64)
        lam = self.lambda_max_m * 2.0 ** (-j)
        return lam[lam >= self.lambda_min_m]

    @staticmethod
    def orientation_rad(j: int) -> float:
        return math.radians((j * 30 + 7) % 180)

    def __call__(self, x: np.ndarray, y: np.ndarray, texel_m: float) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        out = np.full((y.size, x.size), 0.5, dtype=np.float64)
        for j, lam in enumerate(self.wavelengths()):
            t = lam / (self.min_texels * texel_m)  # >= 2: full weight, <= 1: absent
            if t <= 1.0:
                continue
            w = 1.0 if t >= 2.0 else 0.5 - 0.5 * math.cos(math.pi * (t - 1.0))
            th = self.orientation_rad(j)
            phase = 2 * np.pi * ((j * 0.618034) % 1.0)
            # cos(a x + b y + phi) = Re(e^{i(a x + phi)} e^{i b y}): two outer products instead of m^2 cosines
            ex = np.exp(1j * (2 * np.pi * x * math.cos(th) / lam + phase))
            ey = np.exp(1j * (2 * np.pi * y * math.sin(th) / lam))
            out += (w * self.amplitude) * (np.outer(ey.real, ex.real) - np.outer(ey.imag, ex.imag))
        return np.clip(out, 0.0, 1.0)


def calibration_levels(
    *,
    n_levels: int = 8,
    extent0_m: float = 40_000.0,
    ratio: float = 3.0,
    n: int = 65,
    texture_factor: int = 32,
    relief: float = 1e-3,
    texture: TextureFn | None = None,
) -> list[TerrainLevel]:
    """Nested analytic levels centred on the site (coarsest first), satisfying the TerrainLevel contract.

    Level k: extent ``extent0_m / ratio**k``, ``n`` x ``n`` grid, ``n * texture_factor`` texels. Height is
    a sum of smooth undulations of amplitude ``relief * wavelength`` (slopes ~ 2 pi relief, i.e. nearly flat
    so the ground sampling p is well defined); each level samples the same continuous surface. The
    texture is ``texture(x, y, texel_m)`` (see ``TextureFn``; default :class:`GratingPattern`) at texel centres.
    """
    if n_levels < 1 or ratio <= 1 or n < 2 or texture_factor < 1:
        raise TerrainError(
            f"calibration_levels: need n_levels >= 1, ratio > 1, n >= 2, texture_factor >= 1; got "
            f"{n_levels}, {ratio}, {n}, {texture_factor}"
        )
    tex_fn = texture or GratingPattern()
    out = []
    for k in range(n_levels):
        extent = extent0_m / ratio**k
        s = extent / (n - 1)
        x0 = -extent / 2
        g = x0 + np.arange(n) * s
        X, Y = np.meshgrid(g, g)  # row = north index, col = east index
        h = np.zeros_like(X)
        for i, lam in enumerate(extent0_m / 2.0 ** np.arange(1, 40)):
            if lam < 4 * s:
                break
            th = 0.9 + 1.3 * i
            h += relief * lam * np.sin(2 * np.pi * (X * math.cos(th) + Y * math.sin(th)) / lam + 0.7 * i)
        m = n * texture_factor
        texel = s / texture_factor
        t = x0 - s / 2 + (np.arange(m) + 0.5) * texel
        shaded = np.asarray(tex_fn(t, t, texel), dtype=np.float32)
        out.append(
            TerrainLevel(
                index=k,
                spacing_m=s,
                x0_m=x0,
                y0_m=x0,
                height_m=h.astype(np.float32),
                albedo=shaded,
                shaded=shaded,
                mask=np.zeros((n, n), np.float32),
                texture_factor=texture_factor,
                meta={
                    "source": "edl.terrain.scene.calibration_levels",
                    "ratio": ratio,
                    "extent0_m": extent0_m,
                },
            )
        )
    return out


# ----------------------------------------------------------------------------------------------------------
# procedural refinement below the finest stored level


def refine_level(
    parent: TerrainLevel,
    *,
    ratio: float = 3.0,
    detail_rms: float = 0.08,
    slope: float = 1.0,
    seed: int = 0,
) -> TerrainLevel:
    """A synthetic child level, ``ratio`` times finer, centred on the parent: honest detail below the data.

    No stored data is finer than the finest level, yet at 20 m the camera's footprint is ~2 cm/px. This
    builds the next level from the parent: heights are the parent's (bilinear; relief below the parent's
    grid is unknown and not invented); the texture is the parent's radiance, bilinearly resampled, times
    ``1 + d`` where ``d`` is seeded fractal noise (amplitude spectrum ~ f^-slope) confined to the new band
    between the parent's texel Nyquist frequency and the child's, with rms ``detail_rms``. The child thus
    low-passes to its parent (a level switch adds only fine detail) and carries texture down to its own
    texel size. ``meta["synthetic"] = True`` marks it: correlation results against such ground measure
    the pipeline, not the real terrain.
    """
    if not ratio > 1:
        raise TerrainError(f"refine_level.ratio: must be > 1, got {ratio!r}")
    if not 0 <= detail_rms < 0.5:
        raise TerrainError(f"refine_level.detail_rms: must be in [0, 0.5), got {detail_rms!r}")
    from scipy.ndimage import map_coordinates

    n, tf = parent.n, int(parent.texture_factor)
    extent = parent.extent_m / ratio
    s = extent / (n - 1)
    cx = parent.x0_m + parent.extent_m / 2
    cy = parent.y0_m + parent.extent_m / 2
    x0, y0 = cx - extent / 2, cy - extent / 2
    g = np.arange(n) * s
    X, Y = np.meshgrid(x0 + g, y0 + g)
    height = parent.height_at(X, Y).astype(np.float32)
    # child texel centres in the parent's raster index space (texel l centre at x0 - s/2 + (l + 0.5) s/tf)
    m = n * tf
    t = (np.arange(m) + 0.5) * (s / tf) - s / 2
    p_tex = parent.spacing_m / tf
    col = (x0 + t - (parent.x0_m - parent.spacing_m / 2)) / p_tex - 0.5
    row = (y0 + t - (parent.y0_m - parent.spacing_m / 2)) / p_tex - 0.5
    R, C = np.meshgrid(row, col, indexing="ij")
    base = map_coordinates(np.asarray(parent.shaded, np.float64), [R, C], order=1, mode="nearest")
    rng = np.random.default_rng(seed)
    f = np.fft.fftfreq(m)  # cycles per child texel
    fr = np.hypot(f[:, None], f[None, :])
    f_lo = 0.5 / ratio  # the parent's Nyquist in child-texel units
    band = (fr > f_lo) & (fr <= 0.5)
    amp = np.zeros_like(fr)
    amp[band] = fr[band] ** (-slope)
    noise = np.real(np.fft.ifft2(np.fft.fft2(rng.standard_normal((m, m))) * amp))
    sd = noise.std()
    detail = noise * (detail_rms / sd) if sd > 0 else noise
    shaded = np.clip(base * (1.0 + detail), 0.0, 1.0).astype(np.float32)
    meta = {
        "synthetic": True,
        "source": "edl.terrain.scene.refine_level",
        "parent_index": parent.index,
        "ratio": ratio,
        "detail_rms": detail_rms,
        "slope": slope,
        "seed": seed,
    }
    return TerrainLevel(
        index=parent.index + 1,
        spacing_m=s,
        x0_m=x0,
        y0_m=y0,
        height_m=height,
        albedo=shaded,
        shaded=shaded,
        mask=np.zeros((n, n), np.float32),
        texture_factor=tf,
        meta=meta,
    )
