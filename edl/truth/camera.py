"""The navigation camera: intrinsics, level-of-detail choice, MuJoCo offscreen rendering and per-frame truth.

Intrinsics (pinhole, square pixels, no distortion), from MuJoCo's vertical field of view ``fovy``:

    f_px = (H / 2) / tan(fovy / 2)            focal length in pixels (fx = fy = f_px)
    (c_u, c_v) = (W / 2, H / 2)               principal point
    p = 2 h tan(fovy / 2) / H = h / f_px      ground sampling (pixel footprint) at height h, nadir view

(the paper's ``p = 2 h tan(f/2) / N``: f = 30 deg, N = 512 gives p = 1.047e-3 h).

Pixel coordinates ``(u, v)`` are continuous, origin at the top-left *corner* of the image, u to the right
(columns), v down (rows); the centre of pixel (row i, column j) is (j + 0.5, i + 0.5). Camera frame C is
MuJoCo's (and OpenGL's / pyrender's): x_C right, y_C up in the image, boresight along -z_C. A point with
camera coordinates (x, y, z), z < 0, projects to

    u = c_u + f_px * x / (-z),    v = c_v - f_px * y / (-z).

Pose truth per frame: ``r_CN_N`` (camera position in the site frame N, metres) and ``R_NC`` (rotation
matrix taking C components to N components; its columns are C's axes in N), read from MuJoCo's
``data.cam_xpos`` / ``data.cam_xmat`` (MuJoCo's world frame is N: east, north, up).

Level of detail (:func:`select_level`): the four corner rays are intersected with the horizontal plane at
the terrain height below the camera; the bounding box of those hits, scaled by ``coverage`` (default 1.25)
about its centre, must lie inside the drawn level. The finest such level k is drawn full, with level k-1
sunk around it (``edl.terrain.scene``). With a nesting ratio r between levels and m texels per level
side, the parent shown just before a switch has texels ``r * coverage * N / m`` pixels wide; it is at least
as fine as the camera's footprint when ``m >= r * coverage * N`` (``required_texels``). Below the finest
level's own limit (texel > p) frames are coarser than p: :func:`sampling_margin` reports it.

Clipping (docs/stack.md: near ~0.3 h and far ~4 h kept every frame complete from 55 km to 30 m): the near
plane is ``0.3 * clearance * cos(tilt)`` (clearance = camera height above the highest terrain inside the
coverage box), the far plane ``1.5 x`` the largest boresight depth of the corner rays' hits on the plane of
the lowest terrain (a ray above the horizon uses the horizon distance). Both are set on the scene's GL
camera after ``mjv_updateScene``, so ``model.vis.map`` and ``model.stat`` are left untouched.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from edl.errors import RenderError
from edl.terrain.level import TerrainLevel
from edl.terrain.scene import HIDDEN_GROUP, MARS_RADIUS_M, SHOWN_GROUP, TerrainScene

# ----------------------------------------------------------------------------------------------------------
# intrinsics and projection


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics from the vertical field of view (see module docstring).

    Attributes:
        width, height: image size, pixels. fovy_deg: vertical field of view, degrees, in (0, 180).
    """

    width: int = 512
    height: int = 512
    fovy_deg: float = 30.0

    def __post_init__(self) -> None:
        if not (isinstance(self.width, int | np.integer) and self.width > 0):
            raise RenderError(f"CameraIntrinsics.width: must be a positive integer, got {self.width!r}")
        if not (isinstance(self.height, int | np.integer) and self.height > 0):
            raise RenderError(f"CameraIntrinsics.height: must be a positive integer, got {self.height!r}")
        if not (0.0 < float(self.fovy_deg) < 180.0):
            raise RenderError(
                f"CameraIntrinsics.fovy_deg: must be in (0, 180) degrees, got {self.fovy_deg!r}"
            )

    @property
    def f_px(self) -> float:
        """Focal length in pixels, (H/2) / tan(fovy/2)."""
        return (self.height / 2.0) / math.tan(math.radians(self.fovy_deg) / 2.0)

    @property
    def principal_point(self) -> tuple[float, float]:
        """(c_u, c_v) = (W/2, H/2), pixels from the top-left image corner."""
        return (self.width / 2.0, self.height / 2.0)

    @property
    def K(self) -> np.ndarray:
        """3x3 camera matrix for the computer-vision frame (x right, y down, z forward)."""
        cu, cv = self.principal_point
        return np.array([[self.f_px, 0.0, cu], [0.0, self.f_px, cv], [0.0, 0.0, 1.0]])

    @property
    def half_angles_rad(self) -> tuple[float, float]:
        """(horizontal, vertical) half fields of view, radians."""
        return (math.atan(self.width / 2.0 / self.f_px), math.atan(self.height / 2.0 / self.f_px))

    def footprint_m(self, h_m) -> np.ndarray:
        """Ground sampling p = 2 h tan(fovy/2) / H = h / f_px at height ``h_m`` above the ground, m/pixel."""
        return np.asarray(h_m, dtype=np.float64) / self.f_px

    def project_camera(self, points_C) -> tuple[np.ndarray, np.ndarray]:
        """Camera-frame points (M, 3) -> pixels (M, 2) and boresight depth (M,) = -z_C (metres).

        Points behind the camera (depth <= 0) get NaN pixels.
        """
        p = np.asarray(points_C, dtype=np.float64).reshape(-1, 3)
        depth = -p[:, 2]
        cu, cv = self.principal_point
        with np.errstate(divide="ignore", invalid="ignore"):
            u = cu + self.f_px * p[:, 0] / depth
            v = cv - self.f_px * p[:, 1] / depth
        bad = depth <= 0
        u[bad] = np.nan
        v[bad] = np.nan
        return np.stack([u, v], axis=1), depth

    def ray_C(self, uv) -> np.ndarray:
        """Unit viewing rays in C (M, 3) through pixels ``uv`` (M, 2)."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        cu, cv = self.principal_point
        d = np.stack([(uv[:, 0] - cu) / self.f_px, -(uv[:, 1] - cv) / self.f_px, -np.ones(len(uv))], axis=1)
        return d / np.linalg.norm(d, axis=1, keepdims=True)


@dataclass(frozen=True, eq=False)
class CameraTruth:
    """Ground truth of one frame.

    Attributes:
        r_CN_N: (3,) camera position in the site frame N, metres.
        R_NC: (3, 3) rotation C -> N (columns: C axes in N).
        intrinsics: the camera's intrinsics.
        level: finest terrain level drawn; znear_m, zfar_m: clip planes used, metres.
        height_m: camera height above the terrain directly below it, metres.
    """

    r_CN_N: np.ndarray
    R_NC: np.ndarray
    intrinsics: CameraIntrinsics
    level: int
    znear_m: float
    zfar_m: float
    height_m: float

    def project(self, points_N) -> np.ndarray:
        """Site-frame points (M, 3) -> pixel coordinates (M, 2) (NaN behind the camera)."""
        uv, _ = self.project_with_depth(points_N)
        return uv

    def project_with_depth(self, points_N) -> tuple[np.ndarray, np.ndarray]:
        """Site-frame points (M, 3) -> (pixels (M, 2), boresight depth (M,) metres)."""
        p = np.asarray(points_N, dtype=np.float64).reshape(-1, 3)
        p_C = (p - self.r_CN_N) @ self.R_NC  # R_CN @ (p - r) for each row
        return self.intrinsics.project_camera(p_C)

    @property
    def footprint_m(self) -> float:
        """Nadir ground sampling at this frame's height, m/pixel."""
        return float(self.intrinsics.footprint_m(self.height_m))


# ----------------------------------------------------------------------------------------------------------
# level of detail and clipping (shared by the MuJoCo and pyrender renderers)


def terrain_height(levels: Sequence[TerrainLevel], x: float, y: float) -> float:
    """Height of the finest level containing (x, y), metres (the coarsest level's clamped value outside)."""
    for lv in reversed(levels):
        if lv.contains(x, y):
            return float(lv.height_at(x, y))
    return float(levels[0].height_at(x, y))


def _corner_hits(intr: CameraIntrinsics, r_CN_N: np.ndarray, R_NC: np.ndarray, z_plane: float, far: float):
    """Ground-plane hits (4, 3) of the corner rays and their boresight depths (4,); far-clamped."""
    w, h = intr.width, intr.height
    rays_N = intr.ray_C([(0, 0), (w, 0), (w, h), (0, h)]) @ R_NC.T
    dz = rays_N[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (z_plane - r_CN_N[2]) / dz
    t = np.where((dz < -1e-9) & (t > 0), np.minimum(t, far), far)
    hits = r_CN_N + rays_N * t[:, None]
    depth = t * (-intr.ray_C([(0, 0), (w, 0), (w, h), (0, h)])[:, 2])
    return hits, depth


def level_covers_frame(
    scene, intr: CameraIntrinsics, level: int, r_CN_N, R_NC, z_lo: float | None = None
) -> bool:
    """True when terrain level ``level`` of ``scene`` alone provably fills every pixel of a camera at
    (r_CN_N, R_NC), so its parent and the backdrop would be hidden and can be skipped.

    Every pixel's ray descends from the camera to the plane of the level's lowest height ``z_lo`` (default:
    the level's minimum); the terrain is at or above ``z_lo``, so the ray meets it on the segment from the
    camera to that plane hit. The hits of all pixels lie in the convex quadrilateral of the four corner
    rays' hits; if the camera and those four hits are inside the level's grid (shrunk by two cells of the
    parent, where the sunk parent is not yet lowered), every segment is, and nothing else can be in view.
    Used by the flight camera (:class:`CameraRenderer`) and the bank's pyrender views alike.
    """
    lv = scene.levels[level]
    if z_lo is None:
        z_lo = float(np.min(lv.height_m))
    r = np.asarray(r_CN_N, dtype=np.float64)
    # a corner ray that does not descend to z_lo gets an infinite hit, which fails the bounds test
    hits, _ = _corner_hits(intr, r, np.asarray(R_NC, dtype=np.float64), z_lo, math.inf)
    pts = np.vstack([r[None, :2], hits[:, :2]])
    margin = 2.0 * scene.levels[max(level - 1, 0)].spacing_m
    x0, x1, y0, y1 = lv.bounds_m
    with np.errstate(invalid="ignore"):
        return bool(
            np.all(pts[:, 0] >= x0 + margin)
            and np.all(pts[:, 0] <= x1 - margin)
            and np.all(pts[:, 1] >= y0 + margin)
            and np.all(pts[:, 1] <= y1 - margin)
        )


def select_level(
    levels: Sequence[TerrainLevel],
    intr: CameraIntrinsics,
    r_CN_N,
    R_NC,
    *,
    coverage: float = 1.25,
) -> int:
    """Finest level whose grid contains the corner-ray footprint box scaled by ``coverage`` (see module doc)."""
    r = np.asarray(r_CN_N, dtype=np.float64)
    R = np.asarray(R_NC, dtype=np.float64)
    z_ground = terrain_height(levels, r[0], r[1])
    far = 10.0 * levels[0].extent_m
    hits, _ = _corner_hits(intr, r, R, z_ground, far)
    lo, hi = hits[:, :2].min(axis=0), hits[:, :2].max(axis=0)
    c, half = (lo + hi) / 2.0, (hi - lo) / 2.0 * coverage
    for lv in reversed(levels):
        x0, x1, y0, y1 = lv.bounds_m
        if x0 <= c[0] - half[0] and c[0] + half[0] <= x1 and y0 <= c[1] - half[1] and c[1] + half[1] <= y1:
            return lv.index
    return 0


def clip_planes(
    levels: Sequence[TerrainLevel], intr: CameraIntrinsics, r_CN_N, R_NC, level: int
) -> tuple[float, float, float]:
    """(znear, zfar, height above the terrain below the camera), metres (see module docstring)."""
    r = np.asarray(r_CN_N, dtype=np.float64)
    R = np.asarray(R_NC, dtype=np.float64)
    lv = levels[level]
    z_ground = terrain_height(levels, r[0], r[1])
    h = r[2] - z_ground
    # highest / lowest terrain among the drawn levels (the sunk parent only lowers its own inner part)
    z_hi = float(np.max(lv.height_m))
    z_lo = min(float(np.min(lv.height_m)), float(np.min(levels[max(level - 1, 0)].height_m)))
    boresight_N = -R[:, 2]
    cos_tilt = max(-boresight_N[2], 0.05)
    clearance = max(r[2] - max(z_hi, z_ground), 0.0)
    znear = max(0.3 * clearance * cos_tilt, 1e-3 * max(h, 1.0), 0.01)
    horizon = math.sqrt(2.0 * MARS_RADIUS_M * max(r[2] - z_lo, 1.0)) + levels[0].extent_m
    _, depth = _corner_hits(intr, r, R, z_lo, horizon)
    zfar = 1.5 * float(np.max(depth)) + (z_hi - z_lo)
    return znear, max(zfar, 2.0 * znear), float(h)


def required_texels(ratio: float, coverage: float = 1.25, n_pixels: int = 512) -> float:
    """Texels per level side needed so a parent level shown just before a switch is as fine as p."""
    return ratio * coverage * n_pixels


def sampling_margin(
    levels: Sequence[TerrainLevel],
    intr: CameraIntrinsics,
    altitudes_m: Sequence[float],
    *,
    coverage: float = 1.25,
) -> list[tuple[float, int, float, float]]:
    """For a nadir camera above the site at each altitude: (altitude, level, texel_m, p_m).

    ``texel_m <= p_m`` means the rendered ground is at least as fine as the camera's footprint.
    """
    out = []
    R = np.eye(3)
    for a in altitudes_m:
        z = terrain_height(levels, 0.0, 0.0) + float(a)
        k = select_level(levels, intr, (0.0, 0.0, z), R, coverage=coverage)
        lv = levels[k]
        out.append((float(a), k, lv.spacing_m / lv.texture_factor, float(intr.footprint_m(a))))
    return out


# ----------------------------------------------------------------------------------------------------------
# MuJoCo renderer


@dataclass(frozen=True, eq=False)
class CameraFrame:
    """One rendered frame.

    Attributes:
        rgb: (H, W, 3) uint8, row 0 = top of the image.
        depth: (H, W) float32 boresight depth (-z_C) in metres, ``inf`` where nothing was drawn; or None.
        truth: pose, intrinsics, level and clip planes of this frame.
    """

    rgb: np.ndarray
    depth: np.ndarray | None
    truth: CameraTruth

    @property
    def gray(self) -> np.ndarray:
        """(H, W) float32 radiance factor in [0, 1] (mean of the channels; the terrain is grey).

        ``((r + g + b) / 3) / 255`` in float32: the channel sum is exact (integers ≤ 765), so this is
        ``rgb.astype(float32).mean(axis=2) / 255`` bit for bit (tested) at ~1/8 of its cost (0.5 vs 4.3 ms
        for 512²)."""
        c = self.rgb
        s = c[..., 0].astype(np.float32)
        s += c[..., 1]
        s += c[..., 2]
        s /= np.float32(3.0)
        s /= np.float32(255.0)
        return s


class CameraRenderer:
    """Offscreen renderer of a MuJoCo camera over a :class:`~edl.terrain.scene.TerrainScene`.

    Wraps ``mujoco.Renderer`` (its GL context and MjrContext) and renders one RGB + depth pass per frame:
    choose the level set, rewrite the terrain geoms' ``geom_group`` (``SHOWN_GROUP`` / ``HIDDEN_GROUP``),
    update the scene with only ``SHOWN_GROUP`` (+ ``extra_groups``) enabled, set the clip planes and
    the principal point on the GL camera, drop all lights (the textures carry baked shading; materials are
    emissive), switch shadows/reflections/skybox off, render, read RGB and depth together.

    ``data`` must be current (``mj_forward``/``mj_step`` ran) so ``cam_xpos``/``cam_xmat`` hold the pose.
    This class owns ``model.geom_group`` of the terrain geoms (visualisation only).

    Raises:
        RenderError: unknown camera, camera with sensor-size intrinsics, or an image larger than the
            model's offscreen buffer (the message gives the ``<visual><global .../>`` fix).
    """

    def __init__(
        self,
        model,
        scene: TerrainScene,
        camera: str | int,
        *,
        width: int | None = None,
        height: int | None = None,
        coverage: float = 1.25,
        extra_groups: Sequence[int] = (),
        depth: bool = True,
    ) -> None:
        import mujoco

        self._mj = mujoco
        self.model = model
        self.scene = scene
        cam_id = (
            camera
            if isinstance(camera, int)
            else mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        )
        if not (0 <= cam_id < model.ncam):
            names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(model.ncam)]
            raise RenderError(f"CameraRenderer: camera {camera!r} not in the model; cameras: {names}")
        self.camera_id = int(cam_id)
        if np.any(model.cam_sensorsize[cam_id] > 0):
            raise RenderError(
                f"CameraRenderer: camera {camera!r} defines sensorsize/focal intrinsics; this renderer derives "
                "intrinsics from fovy only: give the camera a fovy instead"
            )
        res = model.cam_resolution[cam_id]
        w = int(width if width is not None else (res[0] if res[0] > 1 else 512))
        h = int(height if height is not None else (res[1] if res[1] > 1 else 512))
        self.intrinsics = CameraIntrinsics(w, h, float(model.cam_fovy[cam_id]))
        ow, oh = int(model.vis.global_.offwidth), int(model.vis.global_.offheight)
        if w > ow or h > oh:
            raise RenderError(
                f"CameraRenderer: camera {camera!r} image {w}x{h} does not fit the offscreen buffer {ow}x{oh}; "
                f'add <visual><global offwidth="{max(w, ow)}" offheight="{max(h, oh)}"/></visual> to the model'
            )
        if not coverage >= 1.0:
            raise RenderError(f"CameraRenderer.coverage: must be >= 1 (footprint margin), got {coverage!r}")
        self.coverage = float(coverage)
        self.want_depth = bool(depth)
        ids = []
        for g in scene.terrain_geoms:
            gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, g)
            if gid < 0:
                raise RenderError(
                    f"CameraRenderer: terrain geom {g!r} missing: splice scene.worldbody_xml in"
                )
            ids.append(gid)
        self._geom_ids = dict(zip(scene.terrain_geoms, ids, strict=True))
        self._sets = [
            np.array([self._geom_ids[g] for g in s if g in self._geom_ids]) for s in scene.level_groups
        ]
        self._all_ids = np.array(ids)
        # level k alone (its full variant), drawn when it provably fills the frame (:meth:`covers_frame`)
        full = {v.level: self._geom_ids[v.geom] for v in scene.variants if not v.sunk}
        self._solo = [np.array([full[k]]) if k in full else self._sets[k] for k in range(len(scene.levels))]
        self._z_lo = [float(np.min(lv.height_m)) for lv in scene.levels]
        self.solo_frames = 0  # frames drawn with the finest level alone (no parent, no backdrop)
        self._opt = mujoco.MjvOption()
        self._opt.geomgroup[:] = 0
        self._opt.geomgroup[SHOWN_GROUP] = 1
        # MuJoCo draws rangefinder rays by default; the radar altimeter's lies on the boresight and would put
        # a bright 3-px line through the centre of every flight frame (filters lock onto it)
        self._opt.flags[mujoco.mjtVisFlag.mjVIS_RANGEFINDER] = 0
        for g in extra_groups:
            if g in (SHOWN_GROUP, HIDDEN_GROUP) or not 0 <= g < len(self._opt.geomgroup):
                raise RenderError(
                    f"CameraRenderer.extra_groups: {g!r} invalid (0..5, not the terrain groups "
                    f"{SHOWN_GROUP}, {HIDDEN_GROUP})"
                )
            self._opt.geomgroup[g] = 1
        try:
            self._renderer = mujoco.Renderer(model, height=h, width=w)
        except ValueError as exc:  # buffer checks already done above; anything else is GL
            raise RenderError(f"CameraRenderer: mujoco.Renderer failed: {exc}") from exc
        self._rgb = np.empty((h, w, 3), np.uint8)
        self._zbuf = np.empty((h, w), np.float32)
        self._closed = False

    # -- per frame ---------------------------------------------------------------------------------------
    def pose(self, data) -> tuple[np.ndarray, np.ndarray]:
        """(r_CN_N, R_NC) of the camera from ``data`` (MuJoCo world frame = N)."""
        r = np.array(data.cam_xpos[self.camera_id], dtype=np.float64)
        R = np.array(data.cam_xmat[self.camera_id], dtype=np.float64).reshape(3, 3)
        return r, R

    def _show_ids(self, ids: np.ndarray) -> None:
        self.model.geom_group[self._all_ids] = HIDDEN_GROUP
        if ids.size:
            self.model.geom_group[ids] = SHOWN_GROUP

    def show_level(self, level: int, geoms: Sequence[str] | None = None) -> None:
        """Make level set ``level`` (or exactly the terrain ``geoms``) the drawn terrain (``model.geom_group``)."""
        if geoms is None:
            ids = self._sets[level]
        else:
            unknown = [g for g in geoms if g not in self._geom_ids]
            if unknown:
                raise RenderError(
                    f"CameraRenderer: unknown terrain geoms {unknown}; known: {list(self._geom_ids)}"
                )
            ids = np.array([self._geom_ids[g] for g in geoms], dtype=int)
        self._show_ids(ids)

    def covers_frame(self, level: int, r_CN_N: np.ndarray, R_NC: np.ndarray) -> bool:
        """True when level ``level`` alone provably fills every pixel (:func:`level_covers_frame`), so its
        parent and the backdrop can be skipped: the same image at ~60 % of the cost per frame."""
        return level_covers_frame(self.scene, self.intrinsics, level, r_CN_N, R_NC, self._z_lo[level])

    def render(self, data, *, level: int | None = None, geoms: Sequence[str] | None = None) -> CameraFrame:
        """Render the camera's current view.

        ``level`` forces the level set (default: :func:`select_level`); ``geoms`` (diagnostics) draws exactly
        these terrain geoms instead of the level set (clip planes still follow ``level``). With neither, the
        finest level is drawn alone when it fills the frame (:meth:`covers_frame`), else its level set.
        """
        if self._closed:
            raise RenderError("CameraRenderer.render: renderer is closed")
        mj = self._mj
        levels = self.scene.levels
        r, R = self.pose(data)
        if level is None:
            level = select_level(levels, self.intrinsics, r, R, coverage=self.coverage)
        elif not 0 <= level < len(levels):
            raise RenderError(
                f"CameraRenderer.render: level must be in [0, {len(levels) - 1}], got {level!r}"
            )
        znear, zfar, h = clip_planes(levels, self.intrinsics, r, R, level)
        if geoms is None and self.covers_frame(level, r, R):
            self._show_ids(self._solo[level])
            self.solo_frames += 1
        else:
            self.show_level(level, geoms)
        rd = self._renderer
        rd.update_scene(data, camera=self.camera_id, scene_option=self._opt)
        scn = rd.scene
        scn.nlight = 0
        for flag in (mj.mjtRndFlag.mjRND_SHADOW, mj.mjtRndFlag.mjRND_REFLECTION, mj.mjtRndFlag.mjRND_SKYBOX):
            scn.flags[flag] = 0
        half = math.tan(math.radians(self.intrinsics.fovy_deg) / 2.0)
        for glcam in scn.camera:
            glcam.frustum_near = znear
            glcam.frustum_far = zfar
            glcam.frustum_top = znear * half
            glcam.frustum_bottom = -znear * half
            glcam.frustum_center = 0.0
        gl = rd._gl_context  # mujoco.Renderer's own context and MjrContext (one RGB+depth pass)
        if gl is not None:
            gl.make_current()
        rect = rd._rect
        mj.mjr_render(rect, scn, rd._mjr_context)
        mj.mjr_readPixels(self._rgb, self._zbuf if self.want_depth else None, rect, rd._mjr_context)
        rgb = np.flipud(self._rgb).copy()
        depth = None
        if self.want_depth:
            depth = _reverse_z_to_depth(np.flipud(self._zbuf), znear, zfar)
        truth = CameraTruth(r, R, self.intrinsics, int(level), float(znear), float(zfar), h)
        return CameraFrame(rgb, depth, truth)

    def close(self) -> None:
        """Free the GL resources (on EGL: before any pyrender renderer is deleted, see pyrender_view)."""
        if not self._closed:
            self._renderer.close()
            self._closed = True

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _reverse_z_to_depth(zbuf: np.ndarray, znear: float, zfar: float) -> np.ndarray:
    """MuJoCo's reverse-Z depth buffer (1 at near, 0 at far) -> boresight depth in metres (inf = nothing).

    Same algebra as ``mujoco.Renderer.render`` (glFrustum coefficients in float32, inverted in float64).
    """
    zf, zn = np.float32(zfar), np.float32(znear)
    c = -(zf + zn) / (zf - zn)
    d = -(np.float32(2) * zf * zn) / (zf - zn)
    c = np.float32(-0.5) * c - np.float32(0.5)
    d = np.float32(-0.5) * d
    z = zbuf.astype(np.float64)
    with np.errstate(divide="ignore"):
        out = (d / (z + c)).astype(np.float32)
    out[zbuf <= 0.0] = np.inf
    return out


def scene_rotation_deg(R_NC: np.ndarray) -> float:
    """Image-plane rotation of the scene (ccw as displayed) relative to the north-up reference view, deg.

    The angle of north's direction in the image plane: ``-atan2(n·x_C, n·y_C)`` with n the site's north.
    For a nadir camera this is −ψ, ψ the azimuth of the camera's x axis (ccw from east); for a tilted camera
    it changes by exactly the roll angle when the camera rolls about its boresight, so rotating the image by
    minus this angle gives the north-up image of the same camera at any tilt (the device's derotation,
    :mod:`correlator.warp`). The azimuth of the x axis, an earlier definition, differs from the roll by up
    to 19° at a 45° tilt (the parachute phase's).
    """
    R = np.asarray(R_NC, dtype=np.float64)
    return float(-math.degrees(math.atan2(R[1, 0], R[1, 1])))


def project(points_N: np.ndarray, intr: CameraIntrinsics, r_CN_N: np.ndarray, R_NC: np.ndarray) -> np.ndarray:
    """Site-frame points (M, 3) -> pixels (M, 2) for one pose (NaN behind the camera)."""
    p_C = (np.asarray(points_N, dtype=np.float64).reshape(-1, 3) - r_CN_N) @ R_NC
    uv, _ = intr.project_camera(p_C)
    return uv


def look_at_pose(
    r_LN_N, altitude_m: float, rotation_deg: float, tilt_deg: float = 0.0, tilt_az_deg: float = 0.0
):
    """(r_CN_N, R_NC) of a camera ``altitude_m`` above the landmark, pointed at it.

    The scene appears rotated by ``rotation_deg`` (ccw as displayed) relative to north-up; the line of
    sight is tilted by ``tilt_deg`` from the vertical, the camera displaced towards azimuth ``tilt_az_deg``
    (ccw from east). The landmark projects exactly onto the principal point.
    """
    L = np.asarray(r_LN_N, dtype=np.float64)
    t, az = math.radians(tilt_deg), math.radians(tilt_az_deg)
    d = altitude_m / math.cos(t)
    r = L + d * np.array([math.sin(t) * math.cos(az), math.sin(t) * math.sin(az), math.cos(t)])
    z_c = (r - L) / np.linalg.norm(r - L)  # camera looks along -z_C at L
    psi = math.radians(-rotation_deg)
    x_c = np.array([math.cos(psi), math.sin(psi), 0.0])
    x_c = x_c - (x_c @ z_c) * z_c
    x_c /= np.linalg.norm(x_c)
    y_c = np.cross(z_c, x_c)
    R = np.column_stack([x_c, y_c, z_c])
    # roll about the boresight so that scene_rotation_deg(R) is exactly rotation_deg (a no-op at nadir)
    rho = math.radians(scene_rotation_deg(R) - rotation_deg)
    c, s_ = math.cos(rho), math.sin(rho)
    return r, R @ np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
