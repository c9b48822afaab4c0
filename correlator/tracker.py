"""Multi-landmark tracking on correlation peaks: acquisition, lock, coast, loss, and hand-off (the paper §3.3).

Per landmark a track runs the state machine

    (none) --valid gated peak--> ACQUIRE --M hits in last N attempts--> LOCK
    ACQUIRE --N consecutive misses--> LOST
    LOCK --miss (or not scheduled)--> COAST --hit--> LOCK
    COAST --no hit for longer than coast_timeout_ns--> LOST
    any active state --estimate within exit_margin_px of the frame edge--> LOST ("left_frame")
    any active state --altitude below every band of the landmark (less band_margin)--> LOST ("out_of_band")
    any active state --below its trained band (FilterSpec.trained_lo_m), other locks safe--> LOST ("handed_off")
    LOST --valid gated peak--> ACQUIRE (a fresh track)

**Detections.** For each scheduled filter of a landmark, each of its peaks (k >= 1 per filter) is a
candidate at ``(u, v) = ref_px + (dx, dy)`` (see :mod:`correlator.bank`). A candidate is *valid* when its
PSR >= ``psr_threshold`` and it lies in the frame; the landmark's *hit* is the valid, gated candidate of
highest PSR (ties: the smaller gate distance); no such candidate is a *miss*.

**Prediction and gating.** The prediction comes from the navigation hint when it predicts that landmark
(``NavHint.predicted_px``, 1-σ ``NavHint.sigma_px``), otherwise from the track's own constant-velocity
image-plane Kalman filter (state u, v, du/dt, dv/dt in px and px/s; white-noise acceleration of spectral
density ``accel_psd`` px²/s³: Q = q [[dt³/3, dt²/2], [dt²/2, dt]] per axis; Bar-Shalom et al. 2001 §6.2).
A confirmed track (LOCK or COAST: M-of-N hits agreed with the hint) whose own prediction is tighter
than the hint's (trace of its position covariance below 2 ``sigma_px``²) gates with its own: a locked track knows where its landmark is to a pixel or two, while
the hint's σ is navigation's whole position uncertainty (~20 px at 300 m with 3 m). Measured on the
descent evaluation's tiny case with the pointed virtual camera: the weak second landmark (PSR 7-13) took
a look-alike 70 px off inside the hint's 74 px gate twice while locked (p95 43 px); gated by the track,
not.

**Attitude-aided prediction.** When the hint carries the camera attitude (``NavHint.camera_R_NC`` and
``focal_px``), the camera's rotation between a track's last frame and this one is taken out of the image
motion exactly: after the CV step the predicted pixel is carried through the infinite homography
``H = K R_tᵀ R_{t-1} K⁻¹`` (a rotation moves every pixel of a distant scene by H, whatever its depth; the
residual motion is the translation's, which the CV velocity keeps), the velocity and the covariance through
H's Jacobian J at that pixel (T = diag(J, J), P ← T P Tᵀ). Under the parachute the camera swings ±10° at
0.7 Hz (~40 px per 10 Hz frame, reversing): a plain CV model mispredicts by tens of pixels with a 1-px
covariance; the rotation-aided one by the translation's few. Only R_tᵀ R_{t-1} enters: an attitude bias
cancels, the gyro's drift over a frame is negligible.
A candidate with innovation r passes the gate if ``rᵀ S⁻¹ r <= gate_chi2`` (S = prediction covariance +
measurement covariance; default 13.8: the 99.9 % point of χ² with 2 degrees of freedom) or
``|r| <= gate_min_px`` (a floor that protects an over-confident track). A first detection with neither
prediction is accepted ungated; M-of-N then demands that later hits agree with it.

**PSR → pixel covariance.** Each fix carries ``cov = σ² I`` with

    σ = clip(c / PSR, sigma_min_px, sigma_max_px) · s         (px, per axis)

where s is the peaks' ``px_scale`` of the filter (frame px per correlation px: ``1 / zoom`` for a filter
correlated on a virtual frame, :mod:`correlator.warp`; 1 otherwise).

because the localisation error of a correlation peak scales as its width over its signal-to-noise
ratio (Cramér–Rao bound for a peak position; Kumar, Mahalanobis & Juday, *Correlation Pattern
Recognition*, 2005, §6), and PSR is that SNR measured on the plane. ``c`` (px) absorbs the peak width;
the default ``c = 50`` px (:data:`PSR_SIGMA_C_PX`, calibrated with :func:`fit_psr_sigma_c` on the LOCK
fixes of a rendered mars-edl descent against truth) gives σ = 1 px at PSR 50, clipped to [0.1, 5] px.
Calibrate ``c`` for another bank or sensor the same way, on (PSR, error) pairs from rendered frames with
ground truth.

**Hand-off.** A LOCK track is *safe* when its estimate is farther than ``handoff_margin_px`` from the frame
edge and the altitude is above ``(1 + band_handoff_frac)`` times the lowest band of its landmark.
:meth:`Tracker.wants_acquisition` is True while fewer than ``min_safe_tracks`` tracks are safe; the
scheduler then adds acquisition candidates. So the next landmark is acquired *before* the current one
nears the edge, both stay tracked (the overlap) until the old one leaves the frame, and the nav filter
receives fixes of both meanwhile. :func:`lock_coverage` measures the result (gaps and overlaps).
Safety and hand-off use the band a filter was *trained* for: a virtual-camera filter may serve below it by
zooming out (``FilterSpec.trained_lo_m``), 1/zoom times less precise in frame pixels; a lock there is
never safe, so the next band's landmarks are acquired, and it is dropped ("handed_off") as soon as
``min_safe_tracks`` (at least one) other locks are safe.

Times are integer ns; pixels (u, v) = (column, row).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from .bank import FilterSpec
from .errors import CorrelatorError
from .schedule import NavHint, Schedule, _specs_of


class TrackState(StrEnum):
    """Track state of one landmark (string-valued: ``TrackState.LOCK == "lock"``)."""

    ACQUIRE = "acquire"
    LOCK = "lock"
    COAST = "coast"
    LOST = "lost"


ACTIVE = (TrackState.ACQUIRE, TrackState.LOCK, TrackState.COAST)


PSR_SIGMA_C_PX = 50.0
"""c of the fix sigma c / PSR, px: fitted with :func:`fit_psr_sigma_c` on the LOCK fixes of a mars-edl
descent against truth (frame-referred PSR). The one default of the tracker, :func:`psr_to_sigma_px` and the
scenario's ``[nav] psr_sigma_c_px``."""


@dataclass(frozen=True)
class TrackerConfig:
    """Tracker parameters (validated; see module docstring for their roles).

    Attributes:
        psr_threshold: minimum PSR of a valid peak.
        lock_m, lock_n: lock after ``lock_m`` hits in the last ``lock_n`` attempts (1 <= M <= N).
        coast_timeout_ns: COAST -> LOST after this long without a hit, ns.
        psr_sigma_c: c of σ = c / PSR, px (50: fitted by fit_psr_sigma_c on a mars-edl descent's LOCK fixes).
        sigma_min_px, sigma_max_px: clip of σ, px.
        accel_psd: white-noise acceleration spectral density q of the CV model, px²/s³.
        init_vel_sigma_px_s: 1-σ of the unknown initial image velocity, px/s.
        gate_chi2: Mahalanobis gate on the 2-D innovation.
        gate_min_px: innovations shorter than this always pass, px.
        handoff_margin_px: a lock nearer than this to the edge is not *safe*, px.
        exit_margin_px: a track nearer than this to the edge is dropped (left the frame), px.
        band_handoff_frac: a lock below (1 + frac) x its landmark's lowest band is not *safe*.
        band_margin: a track below (1 − margin) x its landmark's lowest band is dropped (out of band);
            keep it equal to the scheduler's ``band_margin``.
        min_safe_tracks: acquisition is wanted while fewer safe locks exist.
    """

    psr_threshold: float = 7.0
    lock_m: int = 3
    lock_n: int = 5
    coast_timeout_ns: int = 500_000_000
    psr_sigma_c: float = PSR_SIGMA_C_PX
    sigma_min_px: float = 0.1
    sigma_max_px: float = 5.0
    accel_psd: float = 400.0
    init_vel_sigma_px_s: float = 300.0
    gate_chi2: float = 13.8
    gate_min_px: float = 3.0
    handoff_margin_px: float = 64.0
    exit_margin_px: float = 4.0
    band_handoff_frac: float = 0.15
    band_margin: float = 0.05
    min_safe_tracks: int = 1

    def __post_init__(self):
        for name in ("lock_m", "lock_n", "coast_timeout_ns", "min_safe_tracks"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < (0 if name == "min_safe_tracks" else 1):
                raise CorrelatorError(f"TrackerConfig.{name}={v!r}: expected a positive integer")
        if self.lock_m > self.lock_n:
            raise CorrelatorError(
                f"TrackerConfig.lock_m={self.lock_m} > lock_n={self.lock_n}: lock needs M <= N (M of N)"
            )
        for name in (
            "psr_threshold", "psr_sigma_c", "sigma_min_px", "sigma_max_px", "accel_psd",
            "init_vel_sigma_px_s", "gate_chi2", "gate_min_px", "handoff_margin_px", "exit_margin_px",
            "band_handoff_frac", "band_margin",
        ):  # fmt: skip
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v >= 0):
                raise CorrelatorError(f"TrackerConfig.{name}={getattr(self, name)!r}: expected finite >= 0")
        if not (0 < self.sigma_min_px <= self.sigma_max_px):
            raise CorrelatorError(
                f"TrackerConfig: sigma_min_px={self.sigma_min_px} and sigma_max_px={self.sigma_max_px} need "
                "0 < sigma_min_px <= sigma_max_px"
            )
        if not self.psr_sigma_c > 0 or not self.gate_chi2 > 0:
            raise CorrelatorError("TrackerConfig: psr_sigma_c and gate_chi2 must be > 0")


def psr_to_sigma_px(psr, c: float = PSR_SIGMA_C_PX, sigma_min_px: float = 0.1, sigma_max_px: float = 5.0):
    """σ = clip(c / PSR, sigma_min_px, sigma_max_px), px; PSR <= 0 gives sigma_max_px. Arrays broadcast."""
    p = np.asarray(psr, dtype=np.float64)
    with np.errstate(divide="ignore"):
        s = np.where(p > 0, c / np.where(p > 0, p, 1.0), np.inf)
    out = np.clip(s, sigma_min_px, sigma_max_px)
    return float(out) if out.ndim == 0 else out


def fit_psr_sigma_c(psr, err_px) -> float:
    """Maximum-likelihood c of σ = c / PSR from N fixes with known error (unclipped model).

    Args:
        psr: (N,) PSR of each fix.
        err_px: (N, 2) error (du, dv) of each fix against ground truth, px.

    Model: du, dv ~ N(0, (c/PSR)²) independent, so ``ĉ² = (1/2N) Σ PSR² (du² + dv²)``.
    """
    p = np.asarray(psr, dtype=np.float64).reshape(-1)
    e = np.asarray(err_px, dtype=np.float64).reshape(-1, 2)
    if p.size == 0 or e.shape[0] != p.size:
        raise CorrelatorError(f"fit_psr_sigma_c: psr {p.shape} and err_px {e.shape} must be (N,) and (N, 2)")
    if not (np.isfinite(p).all() and np.isfinite(e).all() and (p > 0).all()):
        raise CorrelatorError("fit_psr_sigma_c: psr must be finite and > 0, err_px finite")
    return float(np.sqrt(np.mean(p**2 * (e**2).sum(axis=1)) / 2.0))


@dataclass(frozen=True)
class Fix:
    """One landmark measurement in one frame (what the MOC reports to navigation).

    Attributes:
        landmark_id: the landmark.
        filter_index: bank index of the filter that gave the peak.
        t_ns: frame time, ns.
        u, v: landmark pixel in the frame (column, row), px.
        dx, dy: the correlation peak's displacement from the filter's reference pixel, px.
        psr: peak-to-sidelobe ratio.
        cov: 2x2 covariance of (u, v), px² (σ² I, σ from PSR; module docstring).
        state: the track state after this fix (navigation should use LOCK fixes).
        r_LN_N: the landmark's map position, m (site ENU frame).
        px_scale: frame px per correlation px of the peak (``1 / zoom`` on a virtual frame, else 1): the
            PSR referred to frame pixels, ``psr / px_scale``, gives σ = c / that (what a receiver that only
            sees the PSR, e.g. GN&C over CAN, must use).
    """

    landmark_id: str
    filter_index: int
    t_ns: int
    u: float
    v: float
    dx: float
    dy: float
    psr: float
    cov: tuple[tuple[float, float], tuple[float, float]]
    state: TrackState
    r_LN_N: tuple[float, float, float]
    px_scale: float = 1.0


@dataclass(frozen=True)
class FrameResult:
    """The tracker's output for one frame.

    Attributes:
        t_ns: frame time, ns.
        fixes: accepted measurements, one per landmark at most.
        states: landmark id -> state after this frame, for every landmark that has a track.
        events: (landmark id, old state or None, new state, reason) for every transition.
        acquisition_wanted: whether the next frame should schedule acquisition candidates.
    """

    t_ns: int
    fixes: tuple[Fix, ...]
    states: Mapping[str, TrackState]
    events: tuple[tuple[str, TrackState | None, TrackState, str], ...]
    acquisition_wanted: bool

    @property
    def locked(self) -> tuple[str, ...]:
        return tuple(k for k, s in self.states.items() if s is TrackState.LOCK)


@dataclass
class _Track:
    landmark_id: str
    state: TrackState
    x: np.ndarray  # (4,) u, v, du/dt, dv/dt
    P: np.ndarray  # (4, 4)
    t_ns: int
    t_hit_ns: int
    history: deque = field(default_factory=deque)
    misses: int = 0
    reason: str = ""
    R_NC: np.ndarray | None = None  # camera attitude of the frame the state is expressed in (if known)


class Tracker:
    """Per-landmark tracks over a bank's filters (see module docstring).

    Args:
        bank: the :class:`~correlator.bank.FilterBank` (or its specs) whose filters are scheduled.
        frame_shape: (H, W) of the frames, px.
        config: :class:`TrackerConfig`.
    """

    def __init__(self, bank, frame_shape: tuple[int, int], config: TrackerConfig | None = None):
        self.specs: tuple[FilterSpec, ...] = _specs_of(bank)
        self.frame_shape = tuple(int(n) for n in frame_shape)
        if len(self.frame_shape) != 2 or min(self.frame_shape) < 8:
            raise CorrelatorError(f"frame_shape={frame_shape!r}: expected (H, W) of at least 8 x 8 px")
        self.config = config or TrackerConfig()
        if not isinstance(self.config, TrackerConfig):
            raise CorrelatorError(f"config: expected a TrackerConfig, got {type(self.config).__name__}")
        self.tracks: dict[str, _Track] = {}
        self._lowest_band: dict[str, float] = {}
        self._lowest_trained: dict[str, float] = {}
        self._r_LN_N: dict[str, tuple[float, float, float]] = {}
        for s in self.specs:
            lo = self._lowest_band.get(s.landmark_id, math.inf)
            self._lowest_band[s.landmark_id] = min(lo, s.band_m[0])
            lo = self._lowest_trained.get(s.landmark_id, math.inf)
            self._lowest_trained[s.landmark_id] = min(lo, s.trained_band_m[0])
            self._r_LN_N[s.landmark_id] = s.r_LN_N
        self._t_ns: int | None = None

    # ---- model -----------------------------------------------------------------------------------------
    def _predict(self, tr: _Track, t_ns: int, hint: NavHint | None = None) -> tuple[np.ndarray, np.ndarray]:
        dt = (t_ns - tr.t_ns) * 1e-9
        F = np.eye(4)
        F[0, 2] = F[1, 3] = dt
        q = self.config.accel_psd
        Q = np.zeros((4, 4))
        Q[0, 0] = Q[1, 1] = q * dt**3 / 3.0
        Q[0, 2] = Q[2, 0] = Q[1, 3] = Q[3, 1] = q * dt**2 / 2.0
        Q[2, 2] = Q[3, 3] = q * dt
        x, P = F @ tr.x, F @ tr.P @ F.T + Q
        R_to = _hint_R(hint)
        if R_to is not None and tr.R_NC is not None:
            x, P = self._rotate(x, P, tr.R_NC.T @ R_to, float(hint.focal_px))
        return x, P

    def _rotate(self, x: np.ndarray, P: np.ndarray, R_rel: np.ndarray, f: float):
        """Carry state and covariance through the rotation homography (module docstring); ``R_rel`` =
        R_{t-1}ᵀ R_t, whose transpose maps old camera rays to new ones."""
        H, W = self.frame_shape
        cu, cv = W / 2.0, H / 2.0  # pixel-corner coordinates, as the fixes (correlator.bank)

        def h(uv):
            d = np.array([(uv[0] - cu) / f, -(uv[1] - cv) / f, -1.0]) @ R_rel  # R_relᵀ d
            if d[2] > -1e-3:  # the ray turned behind the new camera: no prediction from rotation
                return None
            return np.array([cu + f * d[0] / -d[2], cv - f * d[1] / -d[2]])

        u0 = h(x[:2])
        if u0 is None:
            return x, P
        J = np.empty((2, 2))
        e = 0.5
        for k in range(2):
            dp = np.zeros(2)
            dp[k] = e
            a, b = h(x[:2] + dp), h(x[:2] - dp)
            if a is None or b is None:
                return x, P
            J[:, k] = (a - b) / (2 * e)
        T = np.zeros((4, 4))
        T[:2, :2] = T[2:, 2:] = J
        return np.concatenate([u0, J @ x[2:]]), T @ P @ T.T

    def predict_px(self, t_ns: int, hint: NavHint | None = None) -> dict[str, tuple[float, float]]:
        """The pixel prediction of every active track at ``t_ns`` (CV model, attitude-aided when ``hint``
        carries the camera attitude; no state change)."""
        out = {}
        for lid, tr in self.tracks.items():
            if tr.state in ACTIVE:
                x, _ = self._predict(tr, int(t_ns), hint)
                out[lid] = (float(x[0]), float(x[1]))
        return out

    def states(self) -> dict[str, TrackState]:
        return {lid: tr.state for lid, tr in self.tracks.items()}

    def sigma_px(self, psr) -> float:
        c = self.config
        return psr_to_sigma_px(psr, c.psr_sigma_c, c.sigma_min_px, c.sigma_max_px)

    def _edge(self, u: float, v: float) -> float:
        H, W = self.frame_shape
        return min(u, W - 1 - u, v, H - 1 - v)

    # ---- hand-off --------------------------------------------------------------------------------------
    def safe_tracks(self, altitude_m: float | None = None) -> tuple[str, ...]:
        """LOCK tracks farther than ``handoff_margin_px`` from the edge and above their band hand-off."""
        c = self.config
        out = []
        for lid, tr in self.tracks.items():
            if tr.state is not TrackState.LOCK or self._edge(tr.x[0], tr.x[1]) <= c.handoff_margin_px:
                continue
            if altitude_m is not None and altitude_m <= self._lowest_trained[lid] * (
                1.0 + c.band_handoff_frac
            ):
                continue
            out.append(lid)
        return tuple(out)

    def wants_acquisition(self, altitude_m: float | None = None) -> bool:
        """True while fewer than ``min_safe_tracks`` locks are safe (module docstring, Hand-off)."""
        return len(self.safe_tracks(altitude_m)) < self.config.min_safe_tracks

    def schedule(self, scheduler, hint: NavHint) -> Schedule:
        """Ask ``scheduler`` for the frame of ``hint`` with this tracker's states, predictions and wish."""
        return scheduler.select(
            hint,
            self.states(),
            track_px=self.predict_px(hint.t_ns, hint),
            acquire=self.wants_acquisition(hint.altitude_m),
        )

    # ---- update ----------------------------------------------------------------------------------------
    def _peaks_arrays(self, peaks, k_sched: int):
        arrs = []
        for name in ("dx", "dy", "psr"):
            a = getattr(peaks, name, None)
            if a is None:
                raise CorrelatorError(f"peaks: has no field {name!r}; pass a correlator.Peaks")
            a = a.detach().cpu().numpy() if hasattr(a, "detach") else np.asarray(a)
            a = np.asarray(a, dtype=np.float64)
            if a.ndim in (2, 3) and a.shape[0] == 1:
                a = a[0]  # Peaks layout: (B=1, K) for k = 1, (B=1, K, k) for top-k
            elif a.ndim != 1:
                a = np.empty((0, 0))  # refused below
            if a.ndim == 1:
                a = a[:, None]
            if a.shape[0] != k_sched or a.shape[1] < 1:
                raise CorrelatorError(
                    f"peaks.{name}: shape {np.shape(getattr(peaks, name))} does not match the {k_sched} "
                    "scheduled filters; pass the Peaks of one frame: (1, K), (1, K, k) or (K,)"
                )
            arrs.append(a)
        return arrs

    def update(self, hint: NavHint, schedule: Schedule, peaks) -> FrameResult:
        """Advance every track to the frame of ``hint`` with the peaks of the ``schedule``'s filters.

        Args:
            hint: the frame's navigation hint (time, altitude, optional pixel predictions).
            schedule: the schedule the frame was correlated with (``schedule.t_ns`` must equal ``hint.t_ns``).
            peaks: :class:`correlator.Peaks` (or any object with ``dx``, ``dy``, ``psr``) of one frame,
                shaped (1, K), (1, K, k) (top-k candidates per filter) or (K,), K = len(schedule).
        """
        if not isinstance(hint, NavHint):
            raise CorrelatorError(f"hint: expected a NavHint, got {type(hint).__name__}")
        if not isinstance(schedule, Schedule) or schedule.t_ns != hint.t_ns:
            raise CorrelatorError(
                f"schedule: expected the Schedule made for t_ns={hint.t_ns}, got "
                f"{getattr(schedule, 't_ns', type(schedule).__name__)}"
            )
        t = int(hint.t_ns)
        if self._t_ns is not None and t <= self._t_ns:
            raise CorrelatorError(
                f"hint.t_ns={t}: frames must advance in time (last frame at {self._t_ns} ns)"
            )
        dx, dy, psr = self._peaks_arrays(peaks, len(schedule))
        scale = getattr(peaks, "px_scale", None)  # frame px per correlation px (correlator.warp), per filter
        scale = np.ones(len(schedule)) if scale is None else np.asarray(scale, dtype=np.float64).reshape(-1)
        if scale.shape != (len(schedule),) or not np.all(np.isfinite(scale) & (scale > 0)):
            raise CorrelatorError(
                f"peaks.px_scale: expected {len(schedule)} positive scale factors, got {np.shape(scale)}"
            )
        for j, fi in enumerate(schedule.indices):
            if not (0 <= fi < len(self.specs)):
                raise CorrelatorError(
                    f"schedule.indices[{j}]={fi}: not a filter of this bank (K={len(self.specs)})"
                )
        self._t_ns = t
        R_hint = _hint_R(hint)  # the frame's camera attitude (shared, read-only), or None
        c = self.config
        H, W = self.frame_shape

        # Candidates per attempted landmark: (psr, u, v, dx, dy, filter index).
        cands: dict[str, list] = {}
        for j, fi in enumerate(schedule.indices):
            s = self.specs[fi]
            lst = cands.setdefault(s.landmark_id, [])
            for kk in range(dx.shape[1]):
                p = psr[j, kk]
                u, v = s.ref_px[0] + dx[j, kk], s.ref_px[1] + dy[j, kk]
                if math.isfinite(p) and p >= c.psr_threshold and 0 <= u <= W - 1 and 0 <= v <= H - 1:
                    lst.append(
                        (float(p), float(u), float(v), float(dx[j, kk]), float(dy[j, kk]), int(fi), scale[j])
                    )

        fixes, events = [], []

        def move(lid, tr, new, reason):
            old = tr.state if tr is not None else None
            if old is not new:
                events.append((lid, old, new, reason))
            if tr is not None:
                tr.state, tr.reason = new, reason

        for lid, lst in cands.items():
            tr = self.tracks.get(lid)
            active = tr is not None and tr.state in ACTIVE
            nav = hint.predicted_px.get(lid) if hint.predicted_px is not None else None
            if active:
                x_pred, P_pred = self._predict(tr, t, hint)
            if nav is not None:
                z_pred, S_pred = np.asarray(nav, dtype=np.float64), np.eye(2) * hint.sigma_px**2
                confirmed = active and tr.state in (TrackState.LOCK, TrackState.COAST)
                if confirmed and np.trace(P_pred[:2, :2]) < np.trace(S_pred):  # the tighter prior gates
                    z_pred, S_pred = x_pred[:2], P_pred[:2, :2]
            elif active:
                z_pred, S_pred = x_pred[:2], P_pred[:2, :2]
            else:
                z_pred = S_pred = None
            best = None
            for cand in lst:
                p, u, v = cand[:3]
                sig2 = (self.sigma_px(p) * cand[6]) ** 2
                if z_pred is None:
                    d2 = 0.0
                else:
                    r = np.array([u, v]) - z_pred
                    S = S_pred + np.eye(2) * sig2
                    d2 = float(r @ np.linalg.solve(S, r))
                    if not (d2 <= c.gate_chi2 or math.hypot(*r) <= c.gate_min_px):
                        continue
                key = (p, -d2)
                if best is None or key > best[0]:
                    best = (key, cand, sig2)

            if best is None:  # miss
                if active:
                    tr.x, tr.P, tr.t_ns, tr.R_NC = x_pred, P_pred, t, R_hint
                    self._on_miss(lid, tr, t, move)
                continue
            _, (p, u, v, ddx, ddy, fi, px_scale), sig2 = best
            R = np.eye(2) * sig2
            if active:
                Hm = np.zeros((2, 4))
                Hm[0, 0] = Hm[1, 1] = 1.0
                S = Hm @ P_pred @ Hm.T + R
                K = P_pred @ Hm.T @ np.linalg.inv(S)
                tr.x = x_pred + K @ (np.array([u, v]) - x_pred[:2])
                IKH = np.eye(4) - K @ Hm
                tr.P = IKH @ P_pred @ IKH.T + K @ R @ K.T  # Joseph form: stays symmetric positive definite
                tr.t_ns, tr.t_hit_ns, tr.R_NC = t, t, R_hint
                tr.history.append(True)
                tr.misses = 0
                if tr.state is TrackState.ACQUIRE and sum(tr.history) >= c.lock_m:
                    move(lid, tr, TrackState.LOCK, f"{c.lock_m} of {c.lock_n}")
                elif tr.state is TrackState.COAST:
                    move(lid, tr, TrackState.LOCK, "reacquired")
            else:
                P0 = np.diag([sig2, sig2, c.init_vel_sigma_px_s**2, c.init_vel_sigma_px_s**2])
                old = tr.state if tr is not None else None
                tr = _Track(
                    lid, TrackState.ACQUIRE, np.array([u, v, 0.0, 0.0]), P0, t, t, deque(maxlen=c.lock_n),
                    R_NC=R_hint,
                )  # fmt: skip
                tr.history.append(True)
                self.tracks[lid] = tr
                events.append((lid, old, TrackState.ACQUIRE, "detected"))
                if c.lock_m == 1:
                    move(lid, tr, TrackState.LOCK, f"{c.lock_m} of {c.lock_n}")
            s = float(math.sqrt(sig2))
            fixes.append(
                Fix(
                    lid,
                    fi,
                    t,
                    u,
                    v,
                    ddx,
                    ddy,
                    p,
                    ((s * s, 0.0), (0.0, s * s)),
                    tr.state,
                    self._r_LN_N[lid],
                    float(px_scale),
                )
            )

        # Tracks not attempted this frame, then frame-exit and band checks for all active tracks.
        for lid, tr in self.tracks.items():
            if tr.state not in ACTIVE:
                continue
            if lid not in cands and tr.t_ns != t:
                tr.x, tr.P = self._predict(tr, t, hint)
                tr.t_ns, tr.R_NC = t, R_hint
                if tr.state is TrackState.LOCK:
                    move(lid, tr, TrackState.COAST, "not scheduled")
                elif tr.state is TrackState.COAST:
                    self._coast_timeout(lid, tr, t, move)
            if tr.state in ACTIVE and self._edge(tr.x[0], tr.x[1]) < c.exit_margin_px:
                move(lid, tr, TrackState.LOST, "left_frame")
            elif tr.state in ACTIVE and hint.altitude_m < self._lowest_band[lid] * (1.0 - c.band_margin):
                move(lid, tr, TrackState.LOST, "out_of_band")
        # hand-off from the served (zoomed-out) extension of a band: once enough other locks are safe
        below = [
            lid for lid, tr in self.tracks.items()
            if tr.state in ACTIVE and hint.altitude_m < self._lowest_trained[lid] * (1.0 - c.band_margin)
        ]  # fmt: skip
        if below:
            safe = set(self.safe_tracks(hint.altitude_m))
            for lid in below:
                if len(safe - {lid}) >= max(c.min_safe_tracks, 1):
                    move(lid, self.tracks[lid], TrackState.LOST, "handed_off")

        return FrameResult(
            t_ns=t,
            fixes=tuple(fixes),
            states=self.states(),
            events=tuple(events),
            acquisition_wanted=self.wants_acquisition(hint.altitude_m),
        )

    def _on_miss(self, lid, tr: _Track, t: int, move) -> None:
        tr.history.append(False)
        tr.misses += 1
        if tr.state is TrackState.ACQUIRE:
            if tr.misses >= self.config.lock_n:
                move(lid, tr, TrackState.LOST, f"{tr.misses} misses in acquisition")
        elif tr.state is TrackState.LOCK:
            move(lid, tr, TrackState.COAST, "miss")
        else:
            self._coast_timeout(lid, tr, t, move)

    def _coast_timeout(self, lid, tr: _Track, t: int, move) -> None:
        if t - tr.t_hit_ns > self.config.coast_timeout_ns:
            move(lid, tr, TrackState.LOST, "timeout")


def _hint_R(hint: NavHint | None) -> np.ndarray | None:
    """The hint's camera attitude as an array, or None."""
    if hint is None or hint.camera_R_NC is None:
        return None
    return np.asarray(hint.camera_R_NC, dtype=np.float64)


def lock_coverage(results: Sequence[FrameResult], *, count_coast: bool = False) -> dict:
    """Lock statistics of a run of frames (the issue's bars).

    Returns a dict with ``frames`` (from the first frame with a lock to the last), ``locked_frames``,
    ``fraction``, ``gaps`` (list of (first, last) frame indices without any lock inside that span),
    and ``handoffs``: for each landmark whose lock span ends while another's continues,
    ``(from_id, to_id, overlap_frames)`` with overlap the frames both were locked. COAST counts as held
    when ``count_coast``.
    """
    held = {TrackState.LOCK, TrackState.COAST} if count_coast else {TrackState.LOCK}
    locked = [{k for k, s in r.states.items() if s in held} for r in results]
    idx = [i for i, s in enumerate(locked) if s]
    if not idx:
        return {"frames": 0, "locked_frames": 0, "fraction": 0.0, "gaps": [], "handoffs": []}
    first, last = idx[0], idx[-1]
    gaps, start = [], None
    for i in range(first, last + 1):
        if not locked[i] and start is None:
            start = i
        if locked[i] and start is not None:
            gaps.append((start, i - 1))
            start = None
    spans: dict[str, list[int]] = {}
    for i, s in enumerate(locked):
        for k in s:
            spans.setdefault(k, [i, i])[1] = i
    handoffs = []
    for a, (a0, a1) in spans.items():
        if a1 >= len(results) - 1:
            continue
        for b, (b0, b1) in spans.items():
            if b != a and b0 <= a1 < b1:
                overlap = sum(1 for i in range(max(a0, b0), a1 + 1) if a in locked[i] and b in locked[i])
                handoffs.append((a, b, overlap))
    n = last - first + 1
    nl = sum(1 for i in range(first, last + 1) if locked[i])
    return {"frames": n, "locked_frames": nl, "fraction": nl / n, "gaps": gaps, "handoffs": handoffs}
