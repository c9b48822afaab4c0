"""Training and test views of a reference image under the EDL distortions (OpenCV on the CPU, kornia batched elsewhere).

A view is the reference image seen by a camera that is rotated about its boresight (the vehicle's spin),
closer or farther (scale), tilted off nadir (perspective) and pointed slightly off the landmark (shift):

    x_view = warp(reference, Hom),   Hom = T(shift) · C · K R_tilt K⁻¹ · S(scale) · R(angle) · C⁻¹

with C the translation to the rotation centre (default the image centre, where the landmark sits in the
reference), R a rotation by ``angle`` (degrees, counter-clockwise in the image as displayed with row 0 at the
top), S an isotropic scale (>1 enlarges the scene, as when descending), and ``K R_tilt K⁻¹`` the homography of
a pure camera rotation by ``tilt`` degrees about an in-image axis at azimuth ``tilt_azimuth`` (degrees from
+x), for a pinhole camera of field of view ``fov_deg`` across the image (30° for the MOC camera), followed by
the translation that brings the centre back to the centre (the camera still points at the landmark, now
seen obliquely). Shifts are in pixels (+x columns, +y rows) and are applied last. Every warp fixes the centre,
so the true displacement of the landmark in a view is exactly its shift (returned as ``truth_px``, computed
by mapping the centre through the homography).

Pixels falling outside the reference are filled by reflection (the scene continues; a zero border would
plant a strong artificial edge into every training view), mirrored about the edge pixels' centres.

Resampling is bilinear at pixel centres on integer coordinates, by OpenCV (``cv2.warpPerspective``,
``BORDER_REFLECT_101``) for float32 CPU references without gradient, else by kornia (batched, any device,
differentiable: ``warp_perspective``, ``padding_mode="reflection"``, ``align_corners=True``). The two
compute the same image to float32 rounding of kornia's normalised grid (``tests/correlator/test_views.py``);
a 512² view costs 1.4 ms in OpenCV against 8.7 ms in kornia on this 2-core CPU (measured on a planner-like
set of 12 homographies), and the bank planner makes 54 of them a filter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import product

import cv2
import kornia
import numpy as np
import torch

from ._checks import real_images
from .errors import CorrelatorError


@dataclass(frozen=True)
class ViewSet:
    """A batch of views with their generating parameters.

    Attributes:
        images: (N, H, W) float32 views.
        angle_deg, scale, tilt_deg, tilt_azimuth_deg: (N,) float64 parameters of each view.
        truth_px: (N, 2) float64 true (dx, dy) of the reference centre in each view, px.
    """

    images: torch.Tensor
    angle_deg: np.ndarray
    scale: np.ndarray
    tilt_deg: np.ndarray
    tilt_azimuth_deg: np.ndarray
    truth_px: np.ndarray

    def __len__(self) -> int:
        return self.images.shape[0]

    def subset(self, idx) -> ViewSet:
        idx = np.asarray(idx)
        return ViewSet(
            self.images[torch.as_tensor(idx)],
            self.angle_deg[idx],
            self.scale[idx],
            self.tilt_deg[idx],
            self.tilt_azimuth_deg[idx],
            self.truth_px[idx],
        )


def view_homographies(
    h: int,
    w: int,
    angle_deg,
    scale,
    tilt_deg,
    tilt_azimuth_deg,
    shift_px,
    *,
    center=None,
    fov_deg: float = 30.0,
) -> np.ndarray:
    """(N, 3, 3) homographies mapping reference pixel (x, y, 1) → view pixel for each parameter row."""
    angle = np.radians(np.asarray(angle_deg, dtype=np.float64))
    scale = np.asarray(scale, dtype=np.float64)
    tilt = np.radians(np.asarray(tilt_deg, dtype=np.float64))
    az = np.radians(np.asarray(tilt_azimuth_deg, dtype=np.float64))
    shift = np.asarray(shift_px, dtype=np.float64).reshape(-1, 2)
    n = angle.shape[0]
    cx, cy = ((w - 1) / 2.0, (h - 1) / 2.0) if center is None else (float(center[0]), float(center[1]))
    f = (w / 2.0) / math.tan(math.radians(fov_deg) / 2.0)
    Kc = np.array([[f, 0, cx], [0, f, cy], [0, 0, 1.0]])
    Kinv = np.linalg.inv(Kc)
    out = np.empty((n, 3, 3))
    for i in range(n):
        c, s = math.cos(angle[i]), math.sin(angle[i])
        # counter-clockwise as displayed (row axis points down): x' = c x + s y, y' = -s x + c y
        RS = np.array([[c * scale[i], s * scale[i], 0], [-s * scale[i], c * scale[i], 0], [0, 0, 1.0]])
        C = np.array([[1, 0, cx], [0, 1, cy], [0, 0, 1.0]])
        Ci = np.array([[1, 0, -cx], [0, 1, -cy], [0, 0, 1.0]])
        # camera rotation by tilt about the in-image axis u = (cos az, sin az, 0) (Rodrigues)
        u = np.array([math.cos(az[i]), math.sin(az[i]), 0.0])
        ux = np.array([[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]])
        Rt = np.eye(3) + math.sin(tilt[i]) * ux + (1 - math.cos(tilt[i])) * (ux @ ux)
        Ht = Kc @ Rt @ Kinv
        # re-centre: the camera still points at the landmark, now seen obliquely
        q = Ht @ np.array([cx, cy, 1.0])
        Ht = np.array([[1, 0, cx - q[0] / q[2]], [0, 1, cy - q[1] / q[2]], [0, 0, 1.0]]) @ Ht
        T = np.array([[1, 0, shift[i, 0]], [0, 1, shift[i, 1]], [0, 0, 1.0]])
        out[i] = T @ Ht @ C @ RS @ Ci
    return out


def _apply(ref: torch.Tensor, hom: np.ndarray, batch: int, backend: str = "auto") -> torch.Tensor:
    h, w = ref.shape
    if backend == "opencv" or (
        backend == "auto"
        and ref.device.type == "cpu"
        and ref.dtype == torch.float32
        and not ref.requires_grad
    ):
        src = ref.detach().contiguous().numpy()
        out = np.empty((hom.shape[0], h, w), dtype=np.float32)
        for i in range(hom.shape[0]):
            m = hom[i].astype(np.float32).astype(np.float64)  # the float32 matrix kornia is given
            cv2.warpPerspective(
                src, m, (w, h), dst=out[i], flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101
            )
        return torch.from_numpy(out)
    outs = []
    src = ref[None, None]
    for s in range(0, hom.shape[0], batch):
        M = torch.as_tensor(hom[s : s + batch], dtype=torch.float32)
        outs.append(
            kornia.geometry.transform.warp_perspective(
                src.expand(M.shape[0], 1, h, w),
                M,
                (h, w),
                mode="bilinear",
                padding_mode="reflection",
                align_corners=True,
            )[:, 0]
        )
    return torch.cat(outs)


def make_views(
    reference,
    angle_deg,
    scale=1.0,
    tilt_deg=0.0,
    tilt_azimuth_deg=0.0,
    shift_px=(0.0, 0.0),
    *,
    center=None,
    fov_deg: float = 30.0,
    batch: int = 16,
) -> ViewSet:
    """Views for paired parameter arrays (broadcast to a common length N); see module docstring."""
    ref = real_images(reference, "reference", ranks=(2,), layout="(H, W)")[0]
    h, w = ref.shape
    arrays = np.broadcast_arrays(
        np.atleast_1d(np.asarray(angle_deg, dtype=np.float64)),
        np.atleast_1d(np.asarray(scale, dtype=np.float64)),
        np.atleast_1d(np.asarray(tilt_deg, dtype=np.float64)),
        np.atleast_1d(np.asarray(tilt_azimuth_deg, dtype=np.float64)),
    )
    n = arrays[0].shape[0]
    shift = np.broadcast_to(np.asarray(shift_px, dtype=np.float64).reshape(-1, 2), (n, 2))
    if np.any(arrays[1] <= 0) or not np.all(np.isfinite(arrays[1])):
        raise CorrelatorError("scale: every scale factor must be finite and > 0 (1.0 = reference size)")
    if np.any(np.abs(arrays[2]) >= 60):
        raise CorrelatorError(
            "tilt_deg: |tilt| must be < 60 degrees (the plane leaves a 30-degree camera's view)"
        )
    for name, a in zip(("angle_deg", "tilt_azimuth_deg"), (arrays[0], arrays[3]), strict=True):
        if not np.all(np.isfinite(a)):
            raise CorrelatorError(f"{name}: contains NaN/inf")
    if not np.all(np.isfinite(shift)):
        raise CorrelatorError("shift_px: contains NaN/inf")
    hom = view_homographies(h, w, *arrays, shift, center=center, fov_deg=fov_deg)
    cx, cy = ((w - 1) / 2.0, (h - 1) / 2.0) if center is None else (float(center[0]), float(center[1]))
    p = hom @ np.array([cx, cy, 1.0])
    truth = p[:, :2] / p[:, 2:3] - np.array([cx, cy])
    return ViewSet(_apply(ref, hom, batch), *arrays, truth)


def training_views(
    reference,
    angles_deg,
    scales=(1.0,),
    tilts_deg=(0.0,),
    tilt_azimuths_deg=(0.0,),
    shifts_px=((0.0, 0.0),),
    **kw,
) -> ViewSet:
    """Views over the Cartesian product of the given parameter lists (the training grid of a filter)."""
    grid = list(product(angles_deg, scales, tilts_deg, tilt_azimuths_deg, [tuple(s) for s in shifts_px]))
    if not grid:
        raise CorrelatorError(
            "training_views: an empty parameter list gives no views; pass at least one value each"
        )
    a, s, t, az, sh = zip(*grid, strict=True)
    return make_views(reference, a, s, t, az, np.array(sh), **kw)


def random_views(
    reference,
    n: int,
    *,
    angle_range_deg=(-15.0, 15.0),
    scale_range=(0.9, 1.1),
    tilt_range_deg=(0.0, 0.0),
    shift_range_px=(-20.0, 20.0),
    generator: np.random.Generator,
    **kw,
) -> ViewSet:
    """``n`` views with parameters drawn uniformly from the ranges (seeded numpy Generator required)."""
    if not isinstance(generator, np.random.Generator):
        raise CorrelatorError("generator: pass a numpy.random.Generator (e.g. np.random.default_rng(seed))")
    g = generator
    a = g.uniform(*angle_range_deg, n)
    s = g.uniform(*scale_range, n)
    t = g.uniform(*tilt_range_deg, n)
    az = g.uniform(0, 360, n)
    sh = g.uniform(*shift_range_px, (n, 2))
    return make_views(reference, a, s, t, az, sh, **kw)
