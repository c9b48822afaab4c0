"""The MOC's on-board loop: one frame in, landmark fixes out (bank + scheduler + correlator + tracker).

Per frame, with the navigation hint the GN&C sends (altitude, image rotation, optionally predicted
landmark pixels)::

    schedule = tracker.schedule(scheduler, hint)          # <= filter budget of this frame
    peaks    = correlator.match(frame, bank[schedule], optics, k=top_k)
    result   = tracker.update(hint, schedule, peaks)      # fixes with covariance, track states

This is the device as a whole, independent of how frames arrive or fixes leave (the CAN node in
``edl.avionics`` and the descent evaluation both drive it). The frame budget is
``floor(filter_rate_hz / frame_rate_hz)`` (the paper's MOC: 1000 filters/s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import torch

from .bank import FilterBank
from .correlate import match, prepare_filters
from .errors import CorrelatorError
from .schedule import FilterScheduler, NavHint, Schedule, filter_budget
from .tracker import FrameResult, Tracker, TrackerConfig
from .warp import ZOOM_RANGE, FrameWarp, PointedWarp, hint_warp, warp_frames


@dataclass(frozen=True)
class DeviceConfig:
    """MOC device parameters.

    Attributes:
        frame_rate_hz: camera frame rate, Hz.
        filter_rate_hz: filter correlations per second of the device (the paper: 1000).
        top_k: peaks per filter passed to the tracker (> 1 lets gating pick a weaker true peak).
        use_coded: correlate with the SLM-coded filters (the device) rather than the ideal ones.
        chunk: filters per correlation chunk.
        band_margin, angle_margin_deg, edge_margin_px, search_sigmas: scheduler margins (see
            correlator.schedule); ``search_sigmas`` 2: a landmark the hint predicts within 2σ outside the
            frame is searched (the virtual camera then points at its prediction clipped into the frame).
        fill_budget: correlate the full budget on every frame (an optical correlator tests filters at its
            fixed rate whether or not they are wanted): the scheduled filters first, then other bank
            filters in index order, in a correlation call of their own after the scheduled ones' (so the
            scheduled peaks are computed exactly as without it: a batch of other shape may round
            differently in float32); only the scheduled filters' peaks reach the tracker. For workload measurements (benchmarks/closed_loop.py); results are unchanged, except
            that the padding takes the spare budget a zoom bracket (``zoom_sigma_m``) would use.
        zoom_sigma_m: 1-σ error of the hint's height above a landmark that the virtual camera brackets, m
            (0: off). A relative height error ε zooms the frame ε off the filter's scale, and the peak of a
            mis-scaled patch moves by ~ε times the offset of the patch's texture from its centre, / zoom in
            frame px (measured open loop at 20-60 m over the site: median 0.1-0.2 px with exact heights,
            0.6-0.9 px with a 3 % height error; the closed loop's nav is 0.4-1 m off at 20 m). Where
            ``δ = zoom_sigma_m / h`` is at least ``zoom_bracket_min``, each virtual group is correlated at
            zooms ``z e^{-δ}``, ``z``, ``z e^{+δ}``; the vertex of the parabola through the three PSRs
            (log-zoom) gives the zoom of a fourth correlation, whose peaks are the group's (3 extra
            correlations per group, within the frame's filter budget; groups beyond it are not bracketed).
        zoom_bracket_min: smallest relative bracket δ worth the extra correlations.
        input_slm_rate_hz: images per second the input SLM displays. Every distinct input of a frame is
            one image: the frame as it came, each virtual-camera warp (one per landmark: each is pointed
            at its own landmark's predicted pixel), each zoom of a bracket. Default 1000/s: the paper
            gives its MOC "1000 frames/sec for filter cycling" and no separate input figure, so the input
            SLM is taken as the same device class. A frame may use ``floor(input_slm_rate_hz /
            frame_rate_hz)`` images; :class:`MocDevice` refuses a bank whose worst frame could need more
            (:meth:`MocDevice.input_demand`) and counts the images each frame used
            (``MocDevice.last_inputs``).
    """

    frame_rate_hz: float = 20.0
    filter_rate_hz: float = 1000.0
    top_k: int = 1
    use_coded: bool = True
    chunk: int = 8
    band_margin: float = 0.05
    angle_margin_deg: float = 5.0
    edge_margin_px: float = 0.0
    search_sigmas: float = 2.0
    fill_budget: bool = False
    zoom_sigma_m: float = 0.0
    zoom_bracket_min: float = 0.01
    input_slm_rate_hz: float = 1000.0

    def __post_init__(self):
        if not (self.frame_rate_hz > 0 and self.filter_rate_hz >= self.frame_rate_hz):
            raise CorrelatorError(
                f"DeviceConfig: frame_rate_hz={self.frame_rate_hz} and filter_rate_hz={self.filter_rate_hz} "
                "need 0 < frame rate <= filter rate (at least one filter per frame)"
            )
        r = self.input_slm_rate_hz
        if not (isinstance(r, int | float) and math.isfinite(r) and r >= self.frame_rate_hz):
            raise CorrelatorError(
                f"DeviceConfig.input_slm_rate_hz={r!r}: expected a finite rate >= frame_rate_hz "
                f"({self.frame_rate_hz} Hz: at least the frame itself on the input SLM each frame)"
            )
        if isinstance(self.top_k, bool) or not isinstance(self.top_k, int) or self.top_k < 1:
            raise CorrelatorError(f"DeviceConfig.top_k={self.top_k!r}: expected an integer >= 1")
        for name in ("zoom_sigma_m", "zoom_bracket_min"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise CorrelatorError(f"DeviceConfig.{name}={v!r}: expected a finite number >= 0")


class MocDevice:
    """The MOC: a loaded bank, an optical model (None = ideal), a scheduler and a tracker.

    Args:
        bank: the :class:`~correlator.bank.FilterBank` loaded from its file.
        optics: :class:`correlator.optics.OpticalModel` or None (ideal correlator).
        config: :class:`DeviceConfig`.
        tracker_config: :class:`correlator.tracker.TrackerConfig`.
        generator: torch.Generator for the optical model's detector noise (required when it is noisy).
    """

    def __init__(
        self,
        bank: FilterBank,
        *,
        optics=None,
        config: DeviceConfig | None = None,
        tracker_config: TrackerConfig | None = None,
        generator: torch.Generator | None = None,
    ):
        if not isinstance(bank, FilterBank):
            raise CorrelatorError(f"bank: expected a correlator.bank.FilterBank, got {type(bank).__name__}")
        self.bank = bank
        self.optics = optics
        self.config = config or DeviceConfig()
        self.generator = generator
        self.frame_shape = tuple(bank.frame_shape)
        self._filters = _prepared(bank, self.config.use_coded)
        self.scheduler = FilterScheduler(
            bank,
            self.frame_shape,
            frame_rate_hz=self.config.frame_rate_hz,
            filter_rate_hz=self.config.filter_rate_hz,
            band_margin=self.config.band_margin,
            angle_margin_deg=self.config.angle_margin_deg,
            edge_margin_px=self.config.edge_margin_px,
            search_sigmas=self.config.search_sigmas,
        )
        self.tracker = Tracker(bank, self.frame_shape, tracker_config)
        H, W = self.frame_shape
        # the virtual camera's fixed point, array indices (edl.truth.camera's (W/2, H/2) in pixel-corner coordinates)
        self.principal_point = ((W - 1) / 2.0, (H - 1) / 2.0)
        for i, s in enumerate(bank.specs):
            if s.virtual and tuple(s.ref_px) != (W / 2.0, H / 2.0):
                raise CorrelatorError(
                    f"bank filter {i} ({s.landmark_id}): a virtual-camera filter (ref_altitude_m / derotate) "
                    f"must have its landmark at the principal point, ref_px = {(W / 2.0, H / 2.0)} in "
                    f"pixel-corner coordinates (the frame is warped about it), got {tuple(s.ref_px)}; rebuild "
                    "the bank"
                )
        self.input_budget = filter_budget(self.config.input_slm_rate_hz, self.config.frame_rate_hz)
        demand, at_m = self.input_demand()
        if demand > self.input_budget:
            raise CorrelatorError(
                f"input SLM: this bank's worst frame needs up to {demand} input images (at {at_m:.0f} m: one "
                "per virtual-camera landmark in band, x4 with zoom brackets, + the raw frame), but "
                f"input_slm_rate_hz {self.config.input_slm_rate_hz:g} / frame_rate_hz "
                f"{self.config.frame_rate_hz:g} allows {self.input_budget} a frame; raise the input SLM "
                "rate, lower the frame rate or plan fewer landmarks per band"
            )
        self.last_schedule: Schedule | None = None
        self.filters_run = 0
        self.inputs_run = 0
        self.last_inputs = 0

    @property
    def budget(self) -> int:
        return self.scheduler.budget

    def input_demand(self) -> tuple[int, float]:
        """(images, altitude m): the most input-SLM images one frame can need with this bank and config,
        and an altitude where it does. Per altitude: each landmark whose virtual-camera filters serve it
        (band widened by ``band_margin``; up to the filter budget) is one warp, four with zoom brackets
        (``zoom_sigma_m`` > 0: three bracket zooms and the vertex), plus one for the frame as it came
        (filters without a virtual camera, identity warps) and one for ``fill_budget``'s padding; never
        more than the filter budget (each image is correlated with at least one filter). An upper bound: a
        frame schedules only the landmarks expected in view."""
        specs, m = self.bank.specs, self.config.band_margin
        edges = sorted({e for s in specs for e in (s.band_m[0] * (1 - m), s.band_m[1] * (1 + m))})
        per_warp = 4 if self.config.zoom_sigma_m > 0 else 1
        best = (min(1 + int(self.config.fill_budget), self.budget), edges[0] if edges else 0.0)
        for h in edges:
            lms = {s.landmark_id for s in specs if s.virtual and s.in_band(h, m)}
            n = min(len(lms) * per_warp + 1 + int(self.config.fill_budget), self.budget)
            if n > best[0]:
                best = (n, h)
        return best

    def process(self, frame, hint: NavHint) -> FrameResult:
        """Correlate one (H, W) frame with the filters scheduled for ``hint`` and update the tracks."""
        schedule = self.tracker.schedule(self.scheduler, hint)
        self.last_schedule = schedule
        self.last_inputs = 0
        idx = list(schedule.indices)
        run = idx
        if self.config.fill_budget and len(idx) < self.budget and len(self.bank):
            taken = set(idx)
            rest = [i for i in range(len(self.bank)) if i not in taken] or list(range(len(self.bank)))
            run = idx + [rest[j % len(rest)] for j in range(self.budget - len(idx))]
        if not run:
            return self.tracker.update(hint, schedule, _no_peaks())
        x = torch.as_tensor(frame)
        if x.ndim != 2:
            raise CorrelatorError(f"frame: expected one (H, W) frame, got shape {tuple(x.shape)}")
        # one correlation call per frame warp (correlator.warp): filters without a virtual camera share
        # the frame as it came; the padding of fill_budget runs on the raw frame. The virtual camera points
        # at the landmark's predicted pixel (the scheduler's: the hint's, else the track's), as the filter's
        # training views point at it (FrameWarp.anchor; with the hint's attitude a rotation of the camera,
        # PointedWarp)
        pred = {**self.tracker.predict_px(hint.t_ns, hint), **(hint.predicted_px or {})}
        warps = [
            self._warp(i, hint, pred.get(self.bank.specs[i].landmark_id)) if j < len(idx) else None
            for j, i in enumerate(run)
        ]
        groups: dict = {}
        for j, w in enumerate(warps):  # the padding of fill_budget in its own call: it changes no peak
            groups.setdefault(("pad",) if j >= len(idx) else None if w is None else w.key, []).append(j)
        fields_ = {}
        spare = self.budget - len(run)
        for js in groups.values():
            w = warps[js[0]]
            filters = self._filters.select([run[j] for j in js])
            delta = self._bracket(run[js[0]], w)
            if delta > 0 and spare >= 3 * len(js):
                spare -= 3 * len(js)
                self.filters_run += 3 * len(js)
                w, pk = self._bracketed(x, filters, w, delta)
            else:
                pk = self._match(x[None] if w is None else warp_frames(x, w), filters)
            for n, j in enumerate(js):
                fields_[j] = self._to_frame(pk, n, run[j], w)
        self.filters_run += len(run)
        n = len(idx)
        if n == 0:
            return self.tracker.update(hint, schedule, _no_peaks())
        peaks = FramePeaks(
            dx=np.stack([fields_[j][0] for j in range(n)])[None],
            dy=np.stack([fields_[j][1] for j in range(n)])[None],
            psr=np.stack([fields_[j][2] for j in range(n)])[None],
            px_scale=np.array([fields_[j][3] for j in range(n)]),
        )
        return self.tracker.update(hint, schedule, peaks)

    def _match(self, xin, filters):
        """One input image (the frame or one warp of it) against ``filters``: one input-SLM image."""
        self.last_inputs += 1
        self.inputs_run += 1
        return match(
            xin,
            filters,
            self.optics,
            chunk=self.config.chunk,
            generator=self.generator,
            k=self.config.top_k,
            psr_threshold=self.tracker.config.psr_threshold,
        )

    def _bracket(self, i: int, w) -> float:
        """The relative zoom bracket δ of bank filter ``i`` under warp ``w`` (0: none; see DeviceConfig)."""
        c = self.config
        ref = self.bank.specs[i].ref_altitude_m
        if w is None or c.zoom_sigma_m <= 0 or ref is None:
            return 0.0
        delta = c.zoom_sigma_m / (w.zoom * ref)  # the warp's zoom is the height above the landmark / ref
        return delta if delta >= c.zoom_bracket_min else 0.0

    def _bracketed(self, x, filters, w: FrameWarp | PointedWarp, delta: float):
        """(warp, peaks) of the group at the zoom of best PSR near ``w.zoom`` (DeviceConfig.zoom_sigma_m)."""
        lo, hi = ZOOM_RANGE
        zs = [min(hi, max(lo, w.zoom * math.exp(t))) for t in (-delta, 0.0, delta)]
        ws = [replace(w, zoom=z) for z in zs]
        pks = [self._match(warp_frames(x, v), filters) for v in ws]
        p = [float(pk.psr[0].reshape(pk.psr.shape[1], -1)[:, 0].sum()) for pk in pks]  # top peak per filter
        curv = p[0] - 2.0 * p[1] + p[2]
        if curv < 0:  # concave: the vertex, within the bracket
            t = max(-delta, min(delta, 0.5 * delta * (p[0] - p[2]) / curv))
        else:  # no maximum inside: the best end
            t = (-delta, 0.0, delta)[int(np.argmax(p))]
        if t in (-delta, 0.0, delta):
            k = (-delta, 0.0, delta).index(t)
            return ws[k], pks[k]
        best = replace(w, zoom=min(hi, max(lo, w.zoom * math.exp(t))))
        return best, self._match(warp_frames(x, best), filters)

    def _warp(self, i: int, hint: NavHint, uv=None):
        """The frame warp of bank filter ``i`` for ``hint`` (None: the frame as it came), pointed at the
        landmark's predicted pixel ``uv`` ((u, v) in the camera's pixel-corner coordinates; None: not
        pointed, the principal point)."""
        s = self.bank.specs[i]
        if not s.virtual:
            return None
        w = hint_warp(
            hint.altitude_m + hint.ground_height_m,
            hint.rotation_deg,
            ref_altitude_m=s.ref_altitude_m,
            derotate=s.derotate,
            landmark_height_m=s.r_LN_N[2],  # hint_warp: zoom = (z_camera - z_L) / ref_altitude_m
            center=self.principal_point,
            anchor=None if uv is None else self._anchor(uv),
            camera_R_NC=hint.camera_R_NC,  # pointed through the anchor (correlator.warp.PointedWarp)
            focal_px=hint.focal_px,
        )
        return None if w.is_identity else w

    def _anchor(self, uv) -> tuple[float, float]:
        """The virtual camera's aim for a predicted pixel (u, v): array indices (pixel-corner − 0.5),
        clipped into the frame (a landmark predicted up to ``search_sigmas`` σ outside it is searched)."""
        H, W = self.frame_shape
        return (min(max(float(uv[0]) - 0.5, 0.0), W - 1.0), min(max(float(uv[1]) - 0.5, 0.0), H - 1.0))

    def _to_frame(self, pk, n: int, i: int, w):
        """(dx, dy, psr, px_scale) of filter n of a match call, dx/dy mapped back to frame px from the
        bank filter ``i``'s reference pixel, arrays (k,)."""
        dx = pk.dx[0, n].detach().cpu().numpy().astype(np.float64).reshape(-1)
        dy = pk.dy[0, n].detach().cpu().numpy().astype(np.float64).reshape(-1)
        psr = pk.psr[0, n].detach().cpu().numpy().astype(np.float64).reshape(-1)
        if w is None:
            return dx, dy, psr, 1.0
        ref = np.asarray(self.bank.specs[i].ref_px, dtype=np.float64)
        # ref_px + d is in pixel-corner coordinates (the camera's: centre of pixel j at j + 0.5); the warp
        # works on array indices (centre of pixel j at j)
        uv = w.to_frame(np.stack([ref[0] + dx, ref[1] + dy], axis=-1) - 0.5) + 0.5
        return uv[:, 0] - ref[0], uv[:, 1] - ref[1], psr, w.px_scale()


def _prepared(bank: FilterBank, use_coded: bool):
    """The bank in the correlator's prepared form: coded filters held as their SLM codes when every entry
    names the same SLM and the values are its own (1 byte a pixel for the 8-bit SLMs), else as values."""
    if not use_coded:
        return prepare_filters(bank.ideal)
    slms = {None if e.slm is None else repr(sorted(e.slm.items())) for e in bank.entries}
    if len(slms) == 1 and None not in slms:
        from .errors import SLMError
        from .slm import make_slm

        try:
            return prepare_filters(bank.coded, slm=make_slm(bank.entries[0].slm))
        except SLMError:  # values not exactly the SLM's (e.g. a bank written by other tools): keep them
            pass
    return prepare_filters(bank.coded)


@dataclass(frozen=True)
class FramePeaks:
    """The peaks the tracker receives for one frame, in frame pixels.

    Attributes:
        dx, dy: (1, K, k) displacement of each candidate from its filter's reference pixel, frame px (a
            peak found on a virtual frame mapped back through the inverse warp, :mod:`correlator.warp`).
        psr: (1, K, k) peak-to-sidelobe ratios.
        px_scale: (K,) frame px per correlation px (1 / zoom of the filter's warp; 1 without one).
    """

    dx: np.ndarray
    dy: np.ndarray
    psr: np.ndarray
    px_scale: np.ndarray


def _no_peaks():
    from .peaks import Peaks

    z = torch.zeros(1, 0)
    return Peaks(dx=z, dy=z, psr=z, peak=z, valid=z.bool(), row=z.long(), col=z.long())
