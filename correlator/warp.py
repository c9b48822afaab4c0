"""The virtual camera: a frame re-presented as the filter's training camera would have seen it.

The navigation hint tells the MOC the camera's attitude and altitude. Two parts of the appearance change
they cause are exact image operations, with no parallax and no knowledge of the terrain:

- **roll** about the boresight rotates the image about the principal point (a pure-rotation homography).
  The hint's image rotation θ (the angle of north's direction at the principal point,
  ``edl.bank_plan.scene_rotation_deg``) is undone by rotating the frame by −θ: the frame becomes the image
  of the same camera rolled to north-up, at any tilt;
- **range**: a camera ``h`` above the landmark sees it at ``f / h`` px per m. Scaling the frame by
  ``zoom = h / h_ref`` about the principal point is the image of the same camera with focal length
  ``f · zoom`` (a pinhole camera's focal length only scales the image), so the landmark appears at the
  filter's reference scale ``f / h_ref``. Zoom < 1 is low-pass filtered first (Gaussian of
  σ = ½·√(1/zoom² − 1) px, the anti-alias of a down-sampling by 1/zoom); zoom > 1 interpolates.

So a filter trained north-up at ``h_ref`` serves every rotation and a band of altitudes: what is left to
its composite training is the perspective (tilt) and the terrain's relief, not the spin and the scale.
This replaces rotation sectors and narrow altitude bands by one warp per frame and filter group
(``correlator.device``). The warp is a 2-D similarity
``x_v = c + zoom · Rot(−θ) · (x − a)`` (c the principal point; Rot the counter-clockwise-as-displayed
rotation of :mod:`correlator.views`; ``a`` the *anchor*, c by default); a peak found at ``x_v`` maps back
to the frame exactly by the inverse, and its pixel uncertainty scales by ``1 / zoom``. Pixels of the
virtual frame that fall outside the frame are filled with the frame's mean (zero after the correlator's
zero-mean preprocessing: no artificial edge).

**Anchor** (the virtual camera pointed at the landmark): with the landmark's predicted pixel as ``a`` the
virtual frame is centred on it, as the filter's training views are (camera pointed at the landmark). The
correlation is shift-invariant, so the anchor changes no peak, only which part of the frame the virtual
view keeps: at zoom z > 1 the virtual view holds only the frame's central 1/z, and a landmark ``r`` px off
the principal point sits ``z r`` px off it there, its patch cut by the virtual frame's edge (measured on
mars-edl-terminal: a fresh band's filters at zoom 1.31 found nothing for 7 frames while their landmarks
were 180 px off-centre, then locked at PSR 119 once ``1.27 r`` + the patch radius fitted). Anchored, the
patch stays whole while the landmark's patch is inside the real frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import kornia
import numpy as np
import torch

from .errors import CorrelatorError

#: Smallest and largest zoom the device applies (a filter's band is planned well inside).
ZOOM_RANGE = (0.2, 5.0)


@dataclass(frozen=True)
class FrameWarp:
    """A similarity about ``center``: frame pixel x -> virtual pixel ``c + zoom · Rot(−rotation) (x − c)``.

    Attributes:
        zoom: scale factor (> 0); ``h / h_ref`` for a frame taken ``h`` above the landmark.
        rotation_deg: the scene's image rotation to undo (ccw as displayed), deg.
        center: (cx, cy) the principal point, px (array indices).
        anchor: (ax, ay) the frame pixel the virtual view is centred on (array indices; None: ``center``).
            The map is ``x_v = center + A (x − anchor)``.
    """

    zoom: float
    rotation_deg: float
    center: tuple[float, float]
    anchor: tuple[float, float] | None = None

    def __post_init__(self):
        z, r = float(self.zoom), float(self.rotation_deg)
        if not (math.isfinite(z) and ZOOM_RANGE[0] <= z <= ZOOM_RANGE[1]):
            raise CorrelatorError(
                f"FrameWarp.zoom={self.zoom!r}: expected {ZOOM_RANGE[0]}..{ZOOM_RANGE[1]} (h / h_ref of the "
                "filter); a hint altitude this far from the filter's reference altitude is outside its band"
            )
        if not math.isfinite(r):
            raise CorrelatorError(f"FrameWarp.rotation_deg={self.rotation_deg!r}: expected a finite angle")
        try:
            cx, cy = (float(c) for c in self.center)
        except (TypeError, ValueError) as exc:
            raise CorrelatorError(f"FrameWarp.center={self.center!r}: expected (cx, cy) px") from exc
        object.__setattr__(self, "zoom", z)
        object.__setattr__(self, "rotation_deg", r)
        object.__setattr__(self, "center", (cx, cy))
        if self.anchor is not None:
            try:
                ax, ay = (float(c) for c in self.anchor)
            except (TypeError, ValueError) as exc:
                raise CorrelatorError(
                    f"FrameWarp.anchor={self.anchor!r}: expected (ax, ay) px or None"
                ) from exc
            if not (math.isfinite(ax) and math.isfinite(ay)):
                raise CorrelatorError(f"FrameWarp.anchor={self.anchor!r}: expected finite px")
            object.__setattr__(self, "anchor", (ax, ay))

    @property
    def origin(self) -> tuple[float, float]:
        """The frame pixel that maps onto ``center``: the anchor, else the centre itself."""
        return self.center if self.anchor is None else self.anchor

    @property
    def is_identity(self) -> bool:
        return self.zoom == 1.0 and self.rotation_deg % 360.0 == 0.0 and self.origin == self.center

    def linear(self) -> np.ndarray:
        """(2, 2) linear part A of x_v - c = A (x - c): zoom times the rotation by −rotation_deg."""
        a = math.radians(-self.rotation_deg)
        c, s = math.cos(a), math.sin(a)
        # counter-clockwise as displayed (row axis down), as correlator.views: x' = c x + s y, y' = -s x + c y
        return self.zoom * np.array([[c, s], [-s, c]])

    def matrix(self) -> np.ndarray:
        """(2, 3) affine matrix frame px -> virtual px (kornia's ``warp_affine`` convention)."""
        A = self.linear()
        c, a = np.asarray(self.center), np.asarray(self.origin)
        return np.hstack([A, (c - A @ a)[:, None]])

    def to_frame(self, uv_virtual) -> np.ndarray:
        """Virtual pixel(s) (..., 2) -> frame pixel(s), exact inverse of the warp."""
        uv = np.asarray(uv_virtual, dtype=np.float64)
        c, a = np.asarray(self.center), np.asarray(self.origin)
        return a + (uv - c) @ np.linalg.inv(self.linear()).T

    def to_virtual(self, uv_frame) -> np.ndarray:
        """Frame pixel(s) (..., 2) -> virtual pixel(s)."""
        uv = np.asarray(uv_frame, dtype=np.float64)
        c, a = np.asarray(self.center), np.asarray(self.origin)
        return c + (uv - a) @ self.linear().T


def antialias_sigma(zoom: float) -> float:
    """Gaussian σ (px, frame pixels) low-passing a frame before it is scaled by ``zoom`` (0 for zoom >= 1)."""
    return 0.0 if zoom >= 1.0 else 0.5 * math.sqrt(1.0 / zoom**2 - 1.0)


def warp_frames(frames, warp: FrameWarp) -> torch.Tensor:
    """The virtual frames (B, H, W) of real frames (B, H, W) or (H, W) (module docstring).

    The identity warp returns the input unchanged (the same tensor values).
    """
    x = torch.as_tensor(frames)
    if x.ndim == 2:
        x = x[None]
    if x.ndim != 3 or x.is_complex() or not x.is_floating_point():
        raise CorrelatorError(
            f"frames: expected real float (B, H, W) or (H, W), got {tuple(x.shape)} {x.dtype}"
        )
    if not isinstance(warp, FrameWarp):
        raise CorrelatorError(f"warp: expected a FrameWarp, got {type(warp).__name__}")
    if warp.is_identity:
        return x
    B, H, W = x.shape
    src = x[:, None]
    sig = antialias_sigma(warp.zoom)
    if sig > 0.05:
        k = 2 * math.ceil(3.0 * sig) + 1
        src = kornia.filters.gaussian_blur2d(src, (k, k), (sig, sig), border_type="reflect")
    M = torch.as_tensor(warp.matrix(), dtype=x.dtype, device=x.device)[None].expand(B, 2, 3)
    out = kornia.geometry.transform.warp_affine(
        src, M, (H, W), mode="bilinear", padding_mode="zeros", align_corners=True
    )
    cover = kornia.geometry.transform.warp_affine(
        torch.ones_like(src[:1]), M[:1], (H, W), mode="bilinear", padding_mode="zeros", align_corners=True
    )
    mean = x.mean(dim=(-2, -1)).view(B, 1, 1, 1)
    return (out + (1.0 - cover) * mean)[:, 0]


def hint_warp(
    altitude_m: float,
    rotation_deg: float,
    *,
    ref_altitude_m: float | None,
    derotate: bool,
    landmark_height_m: float,
    center: tuple[float, float],
    anchor: tuple[float, float] | None = None,
) -> FrameWarp:
    """The warp for one filter and one hint: zoom = (altitude − landmark height) / ref_altitude_m (1 when
    the filter has no reference altitude), rotation = the hint's (0 when the filter is not derotated),
    centred on ``anchor`` (the landmark's predicted pixel, array indices; None: the principal point)."""
    zoom = 1.0
    if ref_altitude_m is not None:
        h = float(altitude_m) - float(landmark_height_m)
        if not h > 0:
            raise CorrelatorError(
                f"hint altitude {altitude_m} m is not above the landmark ({landmark_height_m} m): no virtual view"
            )
        zoom = h / float(ref_altitude_m)
    return FrameWarp(zoom, float(rotation_deg) if derotate else 0.0, center, anchor)


__all__ = ["ZOOM_RANGE", "FrameWarp", "antialias_sigma", "hint_warp", "warp_frames"]
