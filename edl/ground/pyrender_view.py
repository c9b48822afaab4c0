"""Second, independent renderer of the terrain: pyrender draws the same hfield meshes from the same pose.

It renders the pre-launch training views of the filter bank, so the filters never train on the flight
camera's own pixels (MuJoCo). Same conventions as :mod:`edl.truth.camera`, by construction:

- Intrinsics: ``pyrender.IntrinsicsCamera(fx=fy=f_px, cx=W/2, cy=H/2)``. pyrender's projection matrix puts
  a camera-frame point at window pixel ``u = cx + fx x/(-z)`` and, after its vertical flip on read-back,
  ``v = cy - fy y/(-z)`` - the pinhole model of ``edl.truth.camera`` (continuous pixels, origin at the top-left
  corner, pixel centres at +0.5).
- Pose: the camera node's matrix is ``[[R_NC, r_CN_N], [0, 1]]`` (camera-to-world); pyrender's camera frame
  is OpenGL's, x right, y up, looking along -z, the same as MuJoCo's.
- Geometry: each :class:`~edl.terrain.scene.HfieldVariant` becomes a grid mesh with the variant's own
  heights, z = pos.z + size[2] * normalised data (what MuJoCo draws), each cell split along the
  (i, j)-(i+1, j+1) diagonal; the base box is not drawn (a camera above the terrain never sees it).
- Texture: the exact uint8 texture MuJoCo got (row 0 = north); pyrender flips the source rows on upload,
  so texture coordinate v = (y - y_min) / extent puts row 0 at the north edge like MuJoCo.
- Radiance: ``RenderFlags.FLAT`` (no lighting, no sRGB conversion in pyrender's flat shader) shows the
  baked texture as is, like MuJoCo's emissive, unlit materials. Level choice and clip planes come from
  :func:`edl.truth.camera.select_level` / :func:`edl.truth.camera.clip_planes`; the level is drawn alone
  (no parent, no backdrop) when :func:`edl.truth.camera.level_covers_frame` proves it fills the frame, as
  the flight camera does: the same image (tested) at ~60 % of the draw.

Process rules (docs/stack.md): MuJoCo and pyrender share a process only on the same GL platform (both ``egl``
or both ``osmesa``). On EGL, pyrender's own ``delete()`` terminates the process-wide EGL display under every
other renderer; :func:`import_pyrender` patches that (trap 3), so renderers may be closed in any order.
"""

from __future__ import annotations

import os

import numpy as np

from edl.errors import RenderError
from edl.terrain.scene import TerrainScene
from edl.truth.camera import (
    CameraFrame,
    CameraIntrinsics,
    CameraTruth,
    clip_planes,
    level_covers_frame,
    select_level,
)

_PYRENDER = None


def check_gl_platform(env) -> str:
    """Make ``PYOPENGL_PLATFORM`` agree with ``MUJOCO_GL`` in the mapping ``env`` (default it; refuse a clash)."""
    mj_gl = env.get("MUJOCO_GL", "").lower()
    pl = env.get("PYOPENGL_PLATFORM", "").lower()
    if not pl and mj_gl in ("egl", "osmesa"):
        env["PYOPENGL_PLATFORM"] = pl = mj_gl
    if mj_gl in ("egl", "osmesa") and pl != mj_gl:
        raise RenderError(
            f"pyrender: PYOPENGL_PLATFORM={pl!r} differs from MUJOCO_GL={mj_gl!r}; both renderers must use one "
            f"GL platform in a process: set PYOPENGL_PLATFORM={mj_gl}"
        )
    return pl


def import_pyrender():
    """Import pyrender once, working around its two known traps (the only place that does this).

    1. pyrender 0.1.45 pins ``PyOpenGL==3.1.0``, with which ``import mujoco`` fails under EGL and
       pyrender's OSMesa platform is broken; PyOpenGL >= 3.1.5 fixes both (installed with
       ``pip install --no-deps pyrender``, see scripts/setup.sh). Refuse an older PyOpenGL with the fix.
    2. numpy 2 removed the ``np.infty`` alias that ``pyrender.Mesh.bounds`` still uses (every bounds or
       shadow computation reaches it): restore it before importing pyrender.
    3. On EGL, pyrender's ``EGLPlatform.delete_context`` calls ``eglTerminate`` on the display, which is one
       per device and shared with MuJoCo's renderers and every other pyrender renderer of the process:
       any renderer deleted (or garbage-collected) ends the display under all the others (measured: later
       renderers fail with EGL_NOT_INITIALIZED in a long test session). The patched ``delete_context``
       destroys only its own context; the display lives until the process exits (MuJoCo terminates it
       at exit).

    ``PYOPENGL_PLATFORM`` defaults to ``MUJOCO_GL`` (egl/osmesa) so both libraries use one platform.
    """
    global _PYRENDER
    if _PYRENDER is not None:
        return _PYRENDER
    check_gl_platform(os.environ)
    try:
        import OpenGL
    except ImportError as exc:
        raise RenderError("pyrender: PyOpenGL is not installed: pip install 'PyOpenGL>=3.1.5'") from exc
    ver = tuple(int(p) for p in OpenGL.__version__.split(".")[:3] if p.isdigit())
    if ver < (3, 1, 5):
        raise RenderError(
            f"pyrender: PyOpenGL {OpenGL.__version__} breaks MuJoCo's EGL backend and OSMesa: install "
            "'PyOpenGL>=3.1.5' then 'pip install --no-deps pyrender==0.1.45'"
        )
    if not hasattr(np, "infty"):
        # numpy >= 2 removed the alias; pyrender.Mesh.bounds uses it. setattr with a string on purpose:
        # ruff's NPY201 autofix rewrites a literal `np.infty = ...` into `np.inf = np.inf` (a no-op).
        setattr(np, "infty", np.inf)  # noqa: B010
    try:
        import pyrender
    except ImportError as exc:
        raise RenderError("pyrender is not installed: pip install --no-deps pyrender==0.1.45") from exc
    if os.environ.get("PYOPENGL_PLATFORM") == "egl":
        from pyrender.platforms.egl import EGLPlatform

        def delete_context(self):  # trap 3: never eglTerminate the shared display
            from OpenGL.EGL import EGL_NO_CONTEXT, EGL_NO_SURFACE, eglDestroyContext, eglMakeCurrent

            if self._egl_display is not None and self._egl_context is not None:
                eglMakeCurrent(self._egl_display, EGL_NO_SURFACE, EGL_NO_SURFACE, EGL_NO_CONTEXT)
                eglDestroyContext(self._egl_display, self._egl_context)
            self._egl_context = None
            self._egl_display = None

        EGLPlatform.delete_context = delete_context
    _PYRENDER = pyrender
    return pyrender


def grid_mesh(variant):
    """(positions (n*n, 3) float32, uv (n*n, 2) float32, faces (2(n-1)^2, 3) uint32) of one hfield variant."""
    h = np.asarray(variant.height_m, dtype=np.float64)
    n = h.shape[0]
    rng = float(h.max() - h.min())
    data = ((h - h.min()) / rng).astype(np.float32) if rng > 0 else np.zeros_like(h, dtype=np.float32)
    z = variant.z_min_m + variant.z_range_m * data.astype(np.float64)
    t = np.linspace(0.0, 1.0, n)
    cx, cy = variant.center_xy_m
    half = variant.half_extent_m
    X, Y = np.meshgrid(cx - half + 2 * half * t, cy - half + 2 * half * t)  # row i = north index
    pos = np.stack([X, Y, z], axis=-1).reshape(-1, 3)
    U, V = np.meshgrid(t, t)
    uv = np.stack([U, V], axis=-1).reshape(-1, 2)
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a = (i * n + j).ravel()
    b, c, d = a + 1, a + n, a + n + 1  # b east of a, c north of a
    faces = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)]).astype(np.uint32)
    return pos.astype(np.float32), uv.astype(np.float32), faces


def _ordered_scene(pyrender):
    """A ``pyrender.Scene`` whose meshes are drawn in the order they were added.

    Why: pyrender keeps its mesh nodes in a ``set`` and draws the opaque ones in that set's iteration order
    (its distance sort ties: every node here has the identity pose), i.e. in the order of the nodes'
    memory addresses, which differs between processes and between renderers of one process. Where two
    shown meshes meet at equal depth (a level's seam with its sunk parent, the backdrop's rim) the first
    drawn wins under ``GL_LESS``, so the same pose gave different pixels from one renderer to the next
    (measured: 3 of a filter's 4 validation frames differed by up to 3e-3 of full scale between two
    processes, which changed a bank's tuning metric in the 7th digit). Drawn in insertion order (the
    scene's variants, as MuJoCo's geoms, then the backdrop), a pose renders the same bits in any process.
    """
    global _ORDERED_SCENE
    if _ORDERED_SCENE is None:

        class OrderedScene(pyrender.Scene):
            def __init__(self, *args, **kwargs):
                self._rank: dict = {}
                super().__init__(*args, **kwargs)

            def add_node(self, node, parent_node=None):
                self._rank.setdefault(node, len(self._rank))
                return super().add_node(node, parent_node=parent_node)

            @property
            def mesh_nodes(self):
                return sorted(self._mesh_nodes, key=self._rank.__getitem__)

        _ORDERED_SCENE = OrderedScene
    return _ORDERED_SCENE


_ORDERED_SCENE = None


class PyrenderView:
    """pyrender renderer of a :class:`~edl.terrain.scene.TerrainScene` (see module docstring).

    Args:
        scene: the terrain scene (its levels, hfield variants, textures and backdrop).
        intrinsics: camera intrinsics (the flight camera's, for cross-checks).
        coverage: level-of-detail margin, as :class:`~edl.truth.camera.CameraRenderer`.
    """

    def __init__(self, scene: TerrainScene, intrinsics: CameraIntrinsics, *, coverage: float = 1.25) -> None:
        pyrender = import_pyrender()
        self._pr = pyrender
        self.scene = scene
        self.intrinsics = intrinsics
        self.coverage = float(coverage)
        self._scene = _ordered_scene(pyrender)(bg_color=np.zeros(4), ambient_light=np.zeros(3))
        self._nodes: dict[str, object] = {}
        for v in scene.variants:
            tex = scene.textures[v.material]
            pos, uv, faces = grid_mesh(v)
            # grey -> RGB: a one-channel texture would sample as (r, 0, 0) in pyrender's flat shader
            rgb = np.ascontiguousarray(np.repeat(tex[..., None], 3, axis=2))
            texture = pyrender.Texture(source=rgb, source_channels="RGB")
            mat = pyrender.MetallicRoughnessMaterial(
                baseColorTexture=texture, baseColorFactor=np.ones(4), metallicFactor=0.0, roughnessFactor=1.0
            )
            prim = pyrender.Primitive(positions=pos, texcoord_0=uv, indices=faces, material=mat)
            self._nodes[v.geom] = self._scene.add(pyrender.Mesh([prim], name=v.geom))
        if scene.backdrop_mesh is not None:
            verts, faces = scene.backdrop_mesh
            mat = pyrender.MetallicRoughnessMaterial(baseColorFactor=np.array([*scene.backdrop_rgb, 1.0]))
            prim = pyrender.Primitive(
                positions=verts.astype(np.float32), indices=faces.astype(np.uint32), material=mat
            )
            self._nodes[scene.backdrop_geom] = self._scene.add(
                pyrender.Mesh([prim], name=scene.backdrop_geom)
            )
        w, h = intrinsics.width, intrinsics.height
        cu, cv = intrinsics.principal_point
        self._cam = pyrender.IntrinsicsCamera(fx=intrinsics.f_px, fy=intrinsics.f_px, cx=cu, cy=cv)
        self._cam_node = self._scene.add(self._cam, pose=np.eye(4))
        try:
            self._renderer = pyrender.OffscreenRenderer(w, h)
        except Exception as exc:  # GL platform errors come as many types
            raise RenderError(
                f"pyrender: cannot create a {w}x{h} offscreen renderer ({exc}); set PYOPENGL_PLATFORM=egl "
                "or osmesa (the same as MUJOCO_GL)"
            ) from exc
        # pyrender uploads RGB uint8 textures with OpenGL's default unpack alignment of 4 bytes: a texture
        # whose row (3 x width bytes) is not a multiple of 4 is sheared on upload (measured: a 254-texel level
        # correlated 0.05 with MuJoCo's rendering of it, 0.999998 with alignment 1). Set it in pyrender's own
        # context before the first texture upload (which happens at the first render).
        from OpenGL import GL

        self._renderer._platform.make_current()
        GL.glPixelStorei(GL.GL_UNPACK_ALIGNMENT, 1)
        # level k alone (its full variant) when it provably fills the frame, as the flight camera draws it
        # (edl.truth.camera.level_covers_frame: its parent and the backdrop would be hidden)
        self._full = {v.level: v.geom for v in scene.variants if not v.sunk}
        self.solo_frames = 0
        self._closed = False

    def render(self, r_CN_N, R_NC, *, level: int | None = None) -> CameraFrame:
        """Render from camera pose (r_CN_N metres, R_NC); returns RGB, depth (inf = nothing) and truth."""
        if self._closed:
            raise RenderError("PyrenderView.render: renderer is closed")
        r = np.asarray(r_CN_N, dtype=np.float64).reshape(3)
        R = np.asarray(R_NC, dtype=np.float64).reshape(3, 3)
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise RenderError(
                "PyrenderView.render: R_NC must be a proper rotation matrix (R^T R = I, det +1)"
            )
        levels = self.scene.levels
        if level is None:
            level = select_level(levels, self.intrinsics, r, R, coverage=self.coverage)
        elif not 0 <= level < len(levels):
            raise RenderError(f"PyrenderView.render: level must be in [0, {len(levels) - 1}], got {level!r}")
        znear, zfar, h = clip_planes(levels, self.intrinsics, r, R, level)
        if level_covers_frame(self.scene, self.intrinsics, level, r, R):
            shown = {self._full[level]} if level in self._full else set(self.scene.level_set(level))
            self.solo_frames += 1
        else:
            shown = set(self.scene.level_set(level))
        for name, node in self._nodes.items():
            node.mesh.is_visible = name in shown
        self._cam.znear, self._cam.zfar = znear, zfar
        pose = np.eye(4)
        pose[:3, :3] = R
        pose[:3, 3] = r
        self._scene.set_pose(self._cam_node, pose)
        color, depth = self._renderer.render(self._scene, flags=self._pr.RenderFlags.FLAT)
        depth = np.where(depth > 0, depth, np.inf).astype(np.float32)
        truth = CameraTruth(r, R, self.intrinsics, int(level), float(znear), float(zfar), h)
        return CameraFrame(np.ascontiguousarray(color[..., :3]), depth, truth)

    def close(self) -> None:
        """Delete the GL renderer (its context only; the shared EGL display stays, see import_pyrender)."""
        if not self._closed:
            self._renderer.delete()
            self._closed = True

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
