"""The MOC node's processor in the closed loop (:class:`MocProcessor`): GN&C state hint -> the device's
navigation hint (camera height, image rotation, attitude, predicted landmark pixels), a camera frame ->
the device -> link fixes."""

from __future__ import annotations

import math
import time

import numpy as np

from edl.avionics.moc_node import Fix
from edl.truth.camera import project, scene_rotation_deg
from edl.truth.world import quat_to_mat


def landmark_tables(bank) -> tuple[list[str], dict, dict]:
    """The link's landmark tables of a bank: ``(landmarks, ref_px, r_LN_N)`` — the landmark ids in bank
    order (a fix's link id is the index), and per landmark the reference pixel and map position of its first
    filter (what the GN&C rebuilds a fix's pixel and line of sight from)."""
    landmarks = list(dict.fromkeys(bank.landmark_ids))
    ref_px: dict = {}
    r_LN_N: dict = {}
    for e in bank.entries:
        lid = e.spec.landmark_id
        ref_px.setdefault(lid, e.spec.ref_px)
        r_LN_N.setdefault(lid, e.spec.r_LN_N)
    return landmarks, ref_px, r_LN_N


class MocProcessor:
    """``edl.avionics.MocNode`` processor: the MOC device (bank + scheduler + correlator + tracker).

    Args:
        device: ``correlator.device.MocDevice`` (read: ``bank``, ``process``, ``last_schedule``, ``last_inputs``).
        R_BC: flight camera axes in the body frame (MuJoCo convention), for the hint's image rotation.
        site_height_m: height in N of the point the hint's altitude is measured from (the target: the
            vehicle's centre of mass at touchdown, ``FOOTPAD_DEPTH_M`` above the ground).
        ground_height_m: the terrain's height at the site (None: ``site_height_m``). The MOC's own hint
            (``NavHint``) gives the *camera's* height above it: the vehicle's altitude + ``site_height_m`` +
            the mount's lever arm − ``ground_height_m``, the height the bands are planned in (camera above
            the terrain) and the virtual camera's zoom needs (measured on mars-edl: the vehicle's altitude
            put the zoom 2.5 % off at 20 m and the bands 0.85 m high, which cut the last filter at 21 m).
        intrinsics / r_CB_B: the flight camera's pinhole and lever arm; with them the MOC predicts every
            landmark's pixel from the hint's position estimate
            (``NavHint.predicted_px``): the scheduler drops filters whose landmark is predicted outside the
            frame, and the tracker gates peaks around the prediction with
            ``sigma_px = hypot(pos_sigma / gsd, attitude_sigma_rad * f, 1 px)`` (``gsd = altitude / f``).
            Without a position estimate (``pos_sigma`` unknown) or with ``sigma_px > blind_sigma_px`` the
            search is blind (no prediction), as before a first fix.

    Landmark ids on the link are indices into ``device.bank.landmark_ids`` (unique, bank order);
    (dx, dy) is the pixel minus the landmark's reference pixel (``ref_px`` of its first filter).
    """

    def __init__(
        self,
        device,
        R_BC: np.ndarray,
        *,
        intrinsics=None,
        r_CB_B=None,
        site_height_m: float = 0.0,
        ground_height_m: float | None = None,
        attitude_sigma_rad: float = 2e-3,
        blind_sigma_px: float = 128.0,
    ) -> None:
        from correlator.tracker import TrackState

        self.device = device
        self.intrinsics = intrinsics
        self.r_CB_B = np.zeros(3) if r_CB_B is None else np.asarray(r_CB_B, dtype=np.float64)
        self.site_height_m = float(site_height_m)
        self.ground_height_m = self.site_height_m if ground_height_m is None else float(ground_height_m)
        self.attitude_sigma_rad = float(attitude_sigma_rad)
        self.blind_sigma_px = float(blind_sigma_px)
        self.predictions = 0  # frames processed with pixel predictions (the rest blind)
        self._lock = TrackState.LOCK
        self.R_BC = np.asarray(R_BC, dtype=np.float64)
        self.landmarks, self.ref_px, self.r_LN_N = landmark_tables(device.bank)
        self.index = {lid: i for i, lid in enumerate(self.landmarks)}
        self._lm_points = np.array([self.r_LN_N[lid] for lid in self.landmarks], dtype=np.float64).reshape(
            -1, 3
        )
        self.hint = None
        self.results: list = []  # (t_exposure_ns, FrameResult, scheduled count)
        self.inputs: list[int] = []  # input-SLM images of each result's frame (MocDevice.last_inputs)
        self.seconds = 0.0  # wall time spent in __call__ (time.perf_counter), the loop's "moc" stage

    def on_state_hint(self, hint) -> None:
        self.hint = hint

    def active_filters(self) -> int:
        s = self.device.last_schedule
        return 0 if s is None else len(s)

    def __call__(self, image: np.ndarray, t_exposure_ns: int):
        t0 = time.perf_counter()
        try:
            return self._process(image, t_exposure_ns)
        finally:
            self.seconds += time.perf_counter() - t0

    def _process(self, image: np.ndarray, t_exposure_ns: int):
        from correlator.schedule import NavHint

        h = self.hint
        if h is None or not h.altitude_m > 0:
            return []
        R_NB = quat_to_mat(np.asarray(h.q_BN, dtype=np.float64))
        R_NC = R_NB @ self.R_BC
        # the hint's altitude is the vehicle's above the target; the MOC's is the camera's above the ground
        z_cam = self.site_height_m + float(h.altitude_m) + float((R_NB @ self.r_CB_B)[2])
        alt_cam = z_cam - self.ground_height_m
        if not alt_cam > 0:
            return []
        pred, sigma_px = None, 10.0
        sig_m = float(getattr(h, "pos_sigma_m", math.inf))
        if self.intrinsics is not None and math.isfinite(sig_m):
            f = self.intrinsics.f_px
            sigma_px = math.hypot(sig_m * f / alt_cam, self.attitude_sigma_rad * f, 1.0)
            if sigma_px <= self.blind_sigma_px:
                r_BN = np.array([h.east_m, h.north_m, self.site_height_m + float(h.altitude_m)])
                uv = project(self._lm_points, self.intrinsics, r_BN + R_NB @ self.r_CB_B, R_NC)
                pred = {lid: (float(p[0]), float(p[1])) for lid, p in zip(self.landmarks, uv, strict=True)
                        if np.all(np.isfinite(p))}  # fmt: skip
                self.predictions += 1
        hint = NavHint(
            int(t_exposure_ns),
            alt_cam,
            scene_rotation_deg(R_NC),
            predicted_px=pred,
            sigma_px=sigma_px,
            ground_height_m=self.ground_height_m,
            camera_R_NC=R_NC if self.intrinsics is not None else None,
            focal_px=self.intrinsics.f_px if self.intrinsics is not None else None,
        )
        res = self.device.process(image, hint)
        self.results.append((int(t_exposure_ns), res, self.active_filters()))
        self.inputs.append(self.device.last_inputs)
        out = []
        for slot, f in enumerate(res.fixes):
            ref = self.ref_px[f.landmark_id]
            out.append(
                Fix(
                    self.index[f.landmark_id],
                    float(f.u - ref[0]),
                    float(f.v - ref[1]),
                    float(f.psr) / f.px_scale,  # frame-referred PSR: GN&C's σ = c / psr is the fix's σ
                    valid=f.state is self._lock,
                    filter_slot=slot,
                )
            )
        return out
