"""Per-frame filter scheduling: which bank filters the MOC cycles for the next frame.

The MOC tests one filter per filter-SLM cycle, ``filter_rate_hz`` of them per second (the paper §2: 1000 frames/s
for filter cycling), so at a camera frame rate ``frame_rate_hz`` it can test at most

    budget = floor(filter_rate_hz / frame_rate_hz)          filters per frame (1000 / 20 Hz -> 50)

filters against each frame. :class:`FilterScheduler` picks them from the navigation hint.

**Eligibility.** Filter f (landmark L) is eligible when

- the hint altitude lies in f's altitude band widened by ``band_margin`` (fraction) on each side,
- the hint's image-plane rotation lies in f's rotation sector widened by ``angle_margin_deg`` each side
  (attitude knowledge error), and
- L's predicted pixel (from the hint, else from the tracker's own prediction ``track_px``) lies inside
  the frame shrunk by ``edge_margin_px`` (a hint's prediction: less ``search_sigmas`` times its 1-σ
  ``sigma_px``, so that under a wide prior a landmark predicted just outside is still searched). A landmark with no prediction is eligible only when the hint
  has no pixel predictions at all (``predicted_px=None``: blind search, e.g. first acquisition without a
  nav fix) or it has an active track.

**Priority** (documented order; ties broken by the lower bank index, so the schedule is deterministic):

1. classes, by the state of L's track: ``lock`` (0), then ``coast`` (1, re-acquiring a lost lock), then
   ``acquire`` (2, an M-of-N acquisition in progress), then new candidates (3);
2. within a class, by **expected visibility**, the product of three factors in [0, 1]:

   - edge factor ``min(1, d_edge / ((min(H, W) − 1) / 2))``, d_edge the predicted pixel's distance to
     the nearest frame edge (1 at the frame centre) (1 without predictions): a landmark near the edge is about to leave and is
     partly cut off;
   - band factor ``1 − ½·min(1, |ln(h / h_c)| / (½ ln(h_max / h_min)))``, h_c the band's geometric
     centre: the training views are densest in scale there;
   - sector factor ``1 − ½·min(1, |Δψ| / (½ width))``, Δψ the rotation's offset from the sector centre
     (1 for a full-circle filter);

3. **coverage before redundancy**: first every landmark's single best filter (in the order above), then
   the remaining eligible filters (neighbouring bands or sectors of the same landmarks) in the same order.

With ``acquire=False`` (the tracker has enough safely locked landmarks, see
:meth:`correlator.tracker.Tracker.wants_acquisition`) class 3 is not scheduled at all: fewer filters
tried means fewer false locks. Filters beyond the budget are reported in ``Schedule.dropped``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from .bank import FilterBank, FilterSpec
from .errors import CorrelatorError

#: Priority class of a landmark by its track state (see module docstring); absent/lost = 3.
CLASS_OF_STATE = {"lock": 0, "coast": 1, "acquire": 2}
CLASS_NAMES = ("lock", "coast", "acquire", "candidate")


def filter_budget(filter_rate_hz: float, frame_rate_hz: float) -> int:
    """Filters the device can test per frame: ``floor(filter_rate_hz / frame_rate_hz)`` (>= 1 required)."""
    fr, cam = float(filter_rate_hz), float(frame_rate_hz)
    if not (math.isfinite(fr) and fr > 0):
        raise CorrelatorError(f"filter_rate_hz={filter_rate_hz!r}: expected a positive rate, e.g. 1000.0")
    if not (math.isfinite(cam) and cam > 0):
        raise CorrelatorError(f"frame_rate_hz={frame_rate_hz!r}: expected a positive camera frame rate")
    budget = math.floor(fr / cam + 1e-9)  # 1e-9 guards 1000/25 -> 39.999999 in floating point
    if budget < 1:
        raise CorrelatorError(
            f"frame_rate_hz={cam}: the device tests {fr} filters/s, fewer than one per frame; lower the "
            "camera frame rate below the filter rate"
        )
    return budget


@dataclass(frozen=True)
class NavHint:
    """What navigation predicts for one frame.

    Attributes:
        t_ns: frame time, integer ns.
        altitude_m: altitude above the site, m.
        rotation_deg: image-plane rotation of the scene relative to the filters' reference orientation,
            deg (from the attitude: the spin angle about the boresight for a nadir camera).
        predicted_px: landmark id -> predicted (u, v) = (column, row) pixel in the frame; None when
            navigation has no pixel prediction (blind acquisition).
        sigma_px: 1-σ uncertainty of each predicted pixel coordinate, px.
        ground_height_m: height in the site frame N of the ground ``altitude_m`` is measured from (the
            site's), m: the camera is at z = ground_height_m + altitude_m, and ``that − z_L`` above a
            landmark at z_L (the virtual camera's zoom, :mod:`correlator.warp`).
        camera_R_NC: optional 3x3 rotation of the camera axes into N from navigation's attitude (columns
            x_C = image +u, y_C = image −v, z_C = −boresight: the MuJoCo/OpenGL camera). With
            ``focal_px`` the tracker predicts each track's pixel motion between frames from the camera's
            rotation (:mod:`correlator.tracker`, attitude-aided prediction); only relative rotations are
            used, so a constant attitude bias cancels.
        focal_px: the camera's focal length, px (needed with ``camera_R_NC``).
    """

    t_ns: int
    altitude_m: float
    rotation_deg: float = 0.0
    predicted_px: Mapping[str, tuple[float, float]] | None = None
    sigma_px: float = 10.0
    ground_height_m: float = 0.0
    camera_R_NC: tuple[tuple[float, float, float], ...] | None = None
    focal_px: float | None = None

    def __post_init__(self):
        if (self.camera_R_NC is None) != (self.focal_px is None):
            raise CorrelatorError(
                "NavHint: camera_R_NC and focal_px go together (attitude-aided prediction needs both); "
                f"got camera_R_NC={'set' if self.camera_R_NC is not None else None}, focal_px={self.focal_px!r}"
            )
        if self.camera_R_NC is not None:
            R = np.asarray(self.camera_R_NC, dtype=np.float64)
            if R.shape != (3, 3) or not np.all(np.isfinite(R)):
                raise CorrelatorError(
                    f"NavHint.camera_R_NC: expected a finite 3x3 matrix, got shape {R.shape}"
                )
            if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
                raise CorrelatorError(
                    "NavHint.camera_R_NC: not a rotation (R^T R != I or det < 0); pass the camera-to-site "
                    "rotation matrix, not a quaternion or an image homography"
                )
            object.__setattr__(self, "camera_R_NC", tuple(tuple(float(c) for c in row) for row in R))
            if not (math.isfinite(float(self.focal_px)) and float(self.focal_px) > 0):
                raise CorrelatorError(
                    f"NavHint.focal_px={self.focal_px!r}: expected a positive focal length, px"
                )
        if isinstance(self.t_ns, bool) or not isinstance(self.t_ns, int):
            raise CorrelatorError(f"NavHint.t_ns={self.t_ns!r}: expected an integer time in ns")
        for name in ("altitude_m", "rotation_deg", "ground_height_m"):
            if not math.isfinite(float(getattr(self, name))):
                raise CorrelatorError(f"NavHint.{name}={getattr(self, name)!r}: expected a finite number")
        if not float(self.altitude_m) > 0:
            raise CorrelatorError(f"NavHint.altitude_m={self.altitude_m!r}: expected > 0 m above the site")
        if not (math.isfinite(float(self.sigma_px)) and float(self.sigma_px) > 0):
            raise CorrelatorError(f"NavHint.sigma_px={self.sigma_px!r}: expected a positive px sigma")
        if self.predicted_px is not None:
            clean = {}
            for k, uv in self.predicted_px.items():
                try:
                    u, v = (float(c) for c in uv)
                except (TypeError, ValueError) as exc:
                    raise CorrelatorError(f"NavHint.predicted_px[{k!r}]={uv!r}: expected (u, v) px") from exc
                if not (math.isfinite(u) and math.isfinite(v)):
                    raise CorrelatorError(f"NavHint.predicted_px[{k!r}]={uv!r}: not finite")
                clean[str(k)] = (u, v)
            object.__setattr__(self, "predicted_px", clean)


@dataclass(frozen=True)
class Schedule:
    """The filters chosen for one frame, in priority order.

    Attributes:
        t_ns: the frame time the schedule is for.
        indices: bank indices of the filters to test, highest priority first (len <= budget).
        landmark_ids: the landmark of each scheduled filter.
        classes: the priority class name of each (``lock``, ``coast``, ``acquire``, ``candidate``).
        scores: the expected-visibility score of each, in [0, 1].
        budget: the device's filter budget for this frame.
        dropped: eligible filters that did not fit the budget, in priority order.
    """

    t_ns: int
    indices: tuple[int, ...]
    landmark_ids: tuple[str, ...]
    classes: tuple[str, ...]
    scores: tuple[float, ...]
    budget: int
    dropped: tuple[int, ...] = ()

    def __len__(self) -> int:
        return len(self.indices)


def _specs_of(bank) -> tuple[FilterSpec, ...]:
    if isinstance(bank, FilterBank):
        return bank.specs
    specs = tuple(bank) if isinstance(bank, Sequence) else ()
    if not specs or not all(isinstance(s, FilterSpec) for s in specs):
        raise CorrelatorError("bank: expected a FilterBank or a non-empty sequence of FilterSpec")
    return specs


class FilterScheduler:
    """Chooses up to ``budget`` bank filters per frame (see module docstring for the rules).

    Args:
        bank: a :class:`~correlator.bank.FilterBank` or its specs (filter order = bank index).
        frame_shape: (H, W) of the frames, px.
        frame_rate_hz: camera frame rate, Hz.
        filter_rate_hz: filters the device tests per second (the paper's MOC: 1000).
        band_margin: fractional widening of each altitude band (altimeter/nav error), >= 0.
        angle_margin_deg: widening of each rotation sector on each side, deg, >= 0.
        edge_margin_px: a landmark predicted closer than this to the frame edge is not scheduled, px.
        search_sigmas: a landmark the *hint* predicts (1-σ ``NavHint.sigma_px``) stays eligible up to
            ``search_sigmas · sigma_px`` outside that margin: under a wide prior (acquisition, σ tens of px
            up to the blind threshold) a landmark predicted just outside the frame may be in it. 0: the
            prediction is taken as exact. The tracker's own predictions (px-level) are always exact.
    """

    def __init__(
        self,
        bank,
        frame_shape: tuple[int, int],
        *,
        frame_rate_hz: float,
        filter_rate_hz: float = 1000.0,
        band_margin: float = 0.05,
        angle_margin_deg: float = 5.0,
        edge_margin_px: float = 0.0,
        search_sigmas: float = 0.0,
    ):
        self.specs = _specs_of(bank)
        try:
            H, W = (int(n) for n in frame_shape)
        except (TypeError, ValueError) as exc:
            raise CorrelatorError(f"frame_shape={frame_shape!r}: expected (H, W) in px") from exc
        if H < 8 or W < 8:
            raise CorrelatorError(f"frame_shape={frame_shape!r}: expected at least 8 x 8 px")
        self.frame_shape = (H, W)
        for name, val in (("band_margin", band_margin), ("angle_margin_deg", angle_margin_deg)):
            if not (math.isfinite(float(val)) and float(val) >= 0):
                raise CorrelatorError(f"{name}={val!r}: expected a finite value >= 0")
        if not (math.isfinite(float(edge_margin_px)) and 0 <= float(edge_margin_px) < min(H, W) / 2):
            raise CorrelatorError(f"edge_margin_px={edge_margin_px!r}: expected 0 <= margin < min(H, W)/2")
        self.band_margin = float(band_margin)
        self.angle_margin_deg = float(angle_margin_deg)
        self.edge_margin_px = float(edge_margin_px)
        if not (math.isfinite(float(search_sigmas)) and 0 <= float(search_sigmas) <= 10):
            raise CorrelatorError(f"search_sigmas={search_sigmas!r}: expected 0..10 (sigmas of the hint)")
        self.search_sigmas = float(search_sigmas)
        self.budget = filter_budget(filter_rate_hz, frame_rate_hz)

    # ---- scores ----------------------------------------------------------------------------------------
    def edge_distance(self, uv: tuple[float, float]) -> float:
        """Distance of pixel (u, v) to the nearest frame edge, px (negative outside the frame)."""
        H, W = self.frame_shape
        u, v = uv
        return min(u, W - 1 - u, v, H - 1 - v)

    def visibility(self, spec: FilterSpec, altitude_m: float, rotation_deg: float, uv) -> float:
        """Expected-visibility score in [0, 1] of ``spec`` (module docstring, priority item 2)."""
        H, W = self.frame_shape
        edge = 1.0 if uv is None else min(1.0, max(0.0, self.edge_distance(uv)) / ((min(H, W) - 1) / 2))
        lo, hi = spec.band_m
        half_log = 0.5 * math.log(hi / lo)
        band = 1.0 - 0.5 * min(1.0, abs(math.log(altitude_m / math.sqrt(lo * hi))) / half_log)
        width = spec.sector_width_deg
        if spec.derotate:
            rotation_deg = 0.0  # the device derotates the frame for this filter (correlator.warp)
        if width >= 360.0:
            sector = 1.0
        else:
            centre = spec.sector_deg[0] + 0.5 * width
            off = abs((rotation_deg - centre + 180.0) % 360.0 - 180.0)
            sector = 1.0 - 0.5 * min(1.0, off / (0.5 * width))
        return edge * band * sector

    # ---- selection -------------------------------------------------------------------------------------
    def select(
        self,
        hint: NavHint,
        tracks: Mapping[str, object] | None = None,
        *,
        track_px: Mapping[str, tuple[float, float]] | None = None,
        acquire: bool = True,
    ) -> Schedule:
        """The schedule for the frame of ``hint``.

        Args:
            hint: the navigation hint for the frame.
            tracks: landmark id -> track state (a :class:`correlator.tracker.TrackState` or its string
                value ``"lock"``, ``"coast"``, ``"acquire"``, ``"lost"``); absent = no track.
            track_px: landmark id -> the tracker's own predicted pixel, used where the hint has none.
            acquire: schedule new candidates (class 3) too.
        """
        if not isinstance(hint, NavHint):
            raise CorrelatorError(f"hint: expected a NavHint, got {type(hint).__name__}")
        tracks = dict(tracks or {})
        track_px = dict(track_px or {})
        h, rot = float(hint.altitude_m), float(hint.rotation_deg)
        rows = []  # (class, -score, index, landmark)
        for i, s in enumerate(self.specs):
            state = tracks.get(s.landmark_id)
            state = getattr(state, "value", state)
            cls = CLASS_OF_STATE.get(state, 3)
            if cls == 3 and not acquire:
                continue
            if not (s.in_band(h, self.band_margin) and s.in_sector(rot, self.angle_margin_deg)):
                continue
            if s.ref_altitude_m is not None and not h + float(hint.ground_height_m) - s.r_LN_N[2] > 0:
                continue  # the camera is not above the landmark: no virtual view of it (correlator.warp)
            uv, slack = None, 0.0
            if hint.predicted_px is not None and s.landmark_id in hint.predicted_px:
                uv = hint.predicted_px[s.landmark_id]
                slack = self.search_sigmas * float(hint.sigma_px)
            elif s.landmark_id in track_px:
                uv = track_px[s.landmark_id]
            elif hint.predicted_px is not None and cls == 3:
                continue  # navigation predicts pixels but not this landmark's: not expected in view
            if uv is not None and self.edge_distance(uv) < self.edge_margin_px - slack:
                continue
            rows.append((cls, -self.visibility(s, h, rot, uv), i, s.landmark_id))
        rows.sort()
        best, extra, seen = [], [], set()
        for r in rows:
            (extra if r[3] in seen else best).append(r)
            seen.add(r[3])
        extra.sort()
        ordered = best + extra
        chosen, dropped = ordered[: self.budget], ordered[self.budget :]
        return Schedule(
            t_ns=hint.t_ns,
            indices=tuple(r[2] for r in chosen),
            landmark_ids=tuple(r[3] for r in chosen),
            classes=tuple(CLASS_NAMES[r[0]] for r in chosen),
            scores=tuple(-r[1] for r in chosen),
            budget=self.budget,
            dropped=tuple(r[2] for r in dropped),
        )
