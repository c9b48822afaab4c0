"""Pre-launch filter-bank planning from the terrain maps and the nominal EDL profile (the ground segment).

The paper §3.3: composite filters are pre-synthesized from the site maps along the planned descent; the MOC
cycles them in flight and hands off from one landmark to the next. This module turns a scenario into a
:class:`correlator.bank.FilterBank`:

1. **Nominal trajectory** (:func:`nominal_trajectory`): the scenario's camera poses at the camera rate.
   A prescribed scenario: its mocap profile. A physics descent (``nominal = "guided"``, default): the
   scenario's own closed loop, ``edl.harness.loop.Simulation`` with guidance and attitude control on the true state
   (``edl.harness.truth_nav.TruthNavigation``), so the powered-descent pitch-over is the guidance law's (measured on
   mars-edl-terminal at 1.7 km: nominal 33°, flown 34°; the truth-state controller of ``edl.truth.phases``,
   ``nominal = "truth"``, tilts 19°). A pose is *visible* when the ground is in view: always for a
   prescribed run; after heat-shield separation for a physics descent (the shield fills the view before),
   with the boresight within 60 deg of nadir. Visibility runs from the first such pose down to
   ``min_altitude_m`` (the lowest altitude the bank must cover).
2. **Altitude bands** (:func:`_adaptive_bands`): from the first visible altitude down to the lowest; each
   band tries the ratios ``band_ratio`` (h_hi / h_lo), its square root, fourth root, ... down to 1.1 and
   keeps the one whose landmarks keep ``landmarks_per_band`` of them in view in every pose for the fewest
   filters per unit of log-altitude (n / ln ratio); a sliver left above ``min_altitude_m`` joins the last
   band. (Under the parachute the camera swings and drifts: two landmarks stay in view over a ratio of
   ~1.2 there, over 2 in the powered descent.) With the virtual
   camera no band is trained below ``min_reference_altitude_m``, and a band whose lower edge would leave an
   untrainable rest (below ``top = min_reference_altitude_m² / h_min``) stops at ``top`` instead, so that
   ``[h_min, top]`` (reference height ``min_reference_altitude_m``) is trained and closes the descent
   (mars-edl: 45-97 m and 20-45 m, where 34-97 m would have left the 20 m hover to 57 m filters zoomed
   out to 0.35: a 10-frame gap, measured). Where no such split exists the last band above it *serves* the rest
   of the descent (``BandPlan.serve_to_m``, the filters' ``band_m`` lower end) by zooming the frames out
   (the frame fills the middle of the virtual view: no texture is invented; a map whose texels span many
   camera pixels there is too smooth to train a filter on, ``min_reference_altitude_m``). Every other band
   serves ``serve_below`` (30 %) below itself the same way: the overlap in which the next band's landmarks
   are acquired while the old ones are still locked (hand-off without a gap).
3. **Landmarks** per band (:func:`choose_landmarks`): candidates are the landing site itself and a grid of
   ground points over the footprint of the band's lowest pose (and of its first and middle poses where the
   camera points elsewhere); a candidate is *in view* in a pose when its projection (terrain height from
   the maps) is ``edge_margin_px`` inside the frame, *trackable* when it is in view in every pose of the
   band. Candidates are ranked by a **PSR self-test on the shaded map at the
   band's resolution** (:func:`saliency_psr`): the patch of radius ``patch_radius_px`` around the candidate,
   resampled to the band's central ground sampling ``p_c = h_c / f_px`` and averaged over the rotations the
   filter must accept (±2·``angle_margin_deg`` with the virtual camera; else the band's rotation sector,
   the azimuthal mean for a full-rotation filter), is correlated (zero-mean, normalised) with the map
   around it over a region of ``search_factor`` patch radii; the score is the correlation's PSR at the true
   place (exclusion disk of ``patch_radius_px / 4``), zero if the strongest peak is elsewhere (the patch
   is ambiguous). The site is taken first when trackable and not ambiguous (the paper's target); then a
   greedy cover: each step takes, of the candidates at least two patch radii from those chosen, the ones in
   view in the most poses that still see fewer than ``landmarks_per_band`` chosen landmarks, and of those
   the best-scoring, up to ``max_landmarks_per_band``. Where landmarks stay in view over the whole band
   that is the best-scoring trackable ones; through the powered-descent pitch-over (the camera sweeps
   ~20° in 1.5 s) landmarks follow each other. With ``site_every_band`` a band whose plan does not
   include the site gets it as an *extra* landmark (``BandPlan.extra``, not counted for the band's
   cover): the guidance converges on the site.
4. **Training views** (:func:`base_views`, :func:`training_views`) rendered with **pyrender from the maps**
   (``edl.ground.pyrender_view``, never the flight camera; the scenario's onboard map, ``[map]``,
   :func:`edl.ground.onboard_map.onboard_map_levels`: the world's own texture by default, or an orbital
   product with its own sun, sampling, blur, noise and tie error; landmarks are chosen on it too): camera pointed at the landmark (so it sits at the
   principal point, the filter's reference pixel) from ``n_scales`` of the band's nominal poses spread
   over its altitudes, each with its own line of sight (height, nadir angle and azimuth of the camera seen
   from the landmark, :func:`sight_geometry`: the flight's perspective tilt and range), rolled north-up.
   With ``virtual_camera`` (default) each view is then warped as the device warps a flight frame
   (:mod:`correlator.warp`: scaled by h / h_ref to the band's reference height) and the training rotations
   span only ±2·``angle_margin_deg`` (the device derotates by the hint's image rotation); without, the
   rotations span the band's sectors. Each view is the grey radiance factor times a soft disk of radius
   ``patch_radius_px`` (cosine edge of ``patch_taper_px``), filled with the patch mean outside: a landmark
   filter, not a whole-scene template. Validation views: ``n_val`` full frames from random band poses' lines
   of sight, at random rotations, through the nominal sensor and the device's warp (seeded by
   ``scenario.rng("bank")``), for the trade-off search.
5. :func:`correlator.bank.synthesize_bank` tunes (α, β, γ) per filter on the validation views
   (``tune_levels``), synthesizes OT-MACH, codes it for the scenario's filter SLM (``[bank] slm``, default
   the paper's 8-bit bipolar real SLM) and the bank is written with :meth:`FilterBank.save`.

Rotation convention (as :mod:`correlator.views`): a view at angle ``a`` shows the scene rotated by ``a``
counter-clockwise as displayed. :func:`scene_rotation_deg` is the angle of north's image direction at the
principal point: −ψ for a nadir camera whose x axis points at azimuth ψ (counter-clockwise from east, seen
from above), and it follows a roll about the boresight exactly at any tilt; the MOC's
``NavHint.rotation_deg`` uses the same function in flight.

Sectors vs full rotation: measured by :func:`sector_study` (the benchmark prints it; see
docs/bank_planning.md for the numbers and the decision).

All lengths m, angles deg unless a name says otherwise; pixels (u, v) = (column, row), continuous, origin
at the image's top-left corner (``edl.truth.camera``).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Sequence
from contextlib import contextmanager
from dataclasses import dataclass, replace

import numpy as np

from edl.config.bank import BankPlanConfig
from edl.config.scenario import Scenario
from edl.errors import ScenarioError
from edl.ground.onboard_map import onboard_map_levels
from edl.terrain import terrain_levels
from edl.truth.camera import CameraIntrinsics, look_at_pose, project, scene_rotation_deg, terrain_height

# ------------------------------------------------------------------------------------------- trajectory


@dataclass(frozen=True, eq=False)
class TrajectoryPoint:
    """One nominal camera pose.

    Attributes:
        t_ns: time, ns. r_CN_N: camera position in N, m. R_NC: rotation C -> N.
        altitude_m: camera height above the terrain below it, m. phase: EDL phase name.
        visible: the ground is in view (module docstring, item 1).
        track: 0 for the nominal flight, i >= 1 for the i-th dispersed flight of the landing ellipse
            (:func:`ellipse_offsets`).
    """

    t_ns: int
    r_CN_N: np.ndarray
    R_NC: np.ndarray
    altitude_m: float
    phase: str
    visible: bool
    track: int = 0


def sight_geometry(point_N, pose) -> tuple[float, float, float]:
    """(height above the point m, nadir angle of the line of sight deg, azimuth of the camera seen from the
    point deg ccw from east) of a camera pose: the arguments of :func:`look_at_pose` that put a camera at
    the pose's position, pointed at ``point_N``."""
    d = np.asarray(pose.r_CN_N, dtype=np.float64) - np.asarray(point_N, dtype=np.float64)
    return (
        float(d[2]),
        float(math.degrees(math.atan2(math.hypot(d[0], d[1]), d[2]))),
        float(math.degrees(math.atan2(d[1], d[0]))),
    )


def nominal_trajectory(
    scenario: Scenario, *, levels=None, min_altitude_m: float | None = None, max_points: int | None = None
) -> list[TrajectoryPoint]:
    """The scenario's nominal camera poses at ``[sim] camera_rate_hz`` (module docstring, item 1).

    Args:
        scenario: the scenario (prescribed or dynamic trajectory).
        levels: terrain levels for the height of the ground below the camera (None: the datum z = 0).
        min_altitude_m: stop below this camera altitude (default: ``[bank] min_altitude_m``).
        max_points: stop after this many poses (tests).
    """
    from edl.truth.phases import EdlSequencer, TruthDescentController, advance
    from edl.truth.world import World

    cfg = BankPlanConfig.from_dict(scenario.bank)
    h_stop = cfg.min_altitude_m if min_altitude_m is None else float(min_altitude_m)
    if cfg.nominal == "guided" and scenario.trajectory.mode == "dynamic":
        return _guided_trajectory(scenario, levels, h_stop, max_points)
    world = World(scenario)
    seq = EdlSequencer(world, scenario.phases)
    ctrl = TruthDescentController(world, scenario.phases) if world.prescribed is None else None
    every = scenario.sim.steps_per_tick("camera_rate_hz")
    limit_ns = round(scenario.sim.duration_s * 1e9)
    out: list[TrajectoryPoint] = []
    while world.time_ns <= limit_ns:
        r, R = world.camera_pose()
        out.append(_trajectory_point(levels, int(world.time_ns), r, R, seq.phase))
        h = out[-1].altitude_m
        if h < h_stop or seq.done or (max_points is not None and len(out) >= max_points):
            break
        advance(world, seq, ctrl, every)
    return out


# edl.truth.phases.Phase values of the phases that see the ground (edl.truth.phases is not imported here: MuJoCo)
_SEES_GROUND = ("heatshield_off", "free_fall", "powered_descent", "prescribed")


def _trajectory_point(levels, t_ns: int, r, R, phase) -> TrajectoryPoint:
    phase = getattr(phase, "value", phase)
    ground = terrain_height(levels, r[0], r[1]) if levels else 0.0
    down = -R[:, 2]
    vis = phase in _SEES_GROUND and down[2] < -math.cos(math.radians(60.0))
    return TrajectoryPoint(int(t_ns), r, R, float(r[2] - ground), str(phase), bool(vis))


def _guided_trajectory(scenario: Scenario, levels, h_stop: float, max_points: int | None):
    """``nominal = "guided"``: the scenario's closed loop (the powered-descent guidance law and attitude
    control on the true state: ``edl.harness.truth_nav.TruthNavigation``) flown to touchdown, its camera poses at every
    camera tick up to the first below ``h_stop``."""
    from edl.harness.loop import Simulation

    log: list = []
    max_s = None
    if max_points is not None:
        max_s = max_points / scenario.sim.camera_rate_hz
    Simulation(scenario, nav_sensors="imu", record_frames=False, pose_log=log, truth_nav=True).run(
        max_sim_s=max_s
    )
    out: list[TrajectoryPoint] = []
    for t, r, R, phase in log:
        out.append(_trajectory_point(levels, t, r, R, phase))
        if out[-1].altitude_m < h_stop or (max_points is not None and len(out) >= max_points):
            break
    return out


def ellipse_offsets(cfg: BankPlanConfig) -> list[tuple[float, float]]:
    """(along, cross) offsets of the dispersed flights the bank is planned on, m (``[bank] ellipse_*``).

    Ring i = 1..R of the ``ellipse_probability`` ellipse of the delivery error (1-σ ``ellipse_sigma_m``):
    a 2-D normal holds probability p inside ``k = sqrt(-2 ln(1 - p))`` σ (3.035 σ at 99 %), so ring i has
    semi-axes ``k i / R`` (σ_along, σ_cross) and ``ellipse_points`` flights at angles ``2π (j + i/2) / n``
    (alternate rings offset by half a step). [] when the ellipse is (0, 0): the nominal flight alone.
    """
    sa, sc = cfg.ellipse_sigma_m
    if sa == 0.0 and sc == 0.0:
        return []
    k = math.sqrt(-2.0 * math.log(1.0 - cfg.ellipse_probability))
    n, rings = cfg.ellipse_points, cfg.ellipse_rings
    out = []
    for i in range(1, rings + 1):
        a = k * i / rings
        for j in range(n):
            th = 2.0 * math.pi * (j + 0.5 * (i % 2 == 0)) / n
            out.append((a * sa * math.cos(th), a * sc * math.sin(th)))
    return out


def _offset_scenario(scenario: Scenario, along_m: float, cross_m: float) -> Scenario:
    """The scenario with its initial horizontal position moved by (along, cross) track, m: the campaign's
    delivery error (``edl.harness.campaign.along_cross_to_east_north``, the same rotation)."""
    from edl.config.scenario import scenario_with_overrides
    from edl.harness.campaign import along_cross_to_east_north

    de, dn = along_cross_to_east_north(scenario, along_m, cross_m)
    t = scenario.trajectory
    if t.mode == "dynamic":
        ov = {"east_m": t.east_m + de, "north_m": t.north_m + dn}
    else:
        ov = {"start_east_m": t.start_east_m + de, "start_north_m": t.start_north_m + dn}
    return scenario_with_overrides(scenario, {"trajectory": ov})


def _dispersed_flight(scenario: Scenario, along_m: float, cross_m: float, track: int, stride: int, levels=None):
    """One flight of :func:`dispersed_trajectories` (a worker task: the terrain levels come from the
    terrain cache when not passed)."""
    sc = _offset_scenario(scenario, along_m, cross_m)
    traj = nominal_trajectory(sc, levels=terrain_levels(sc) if levels is None else levels)
    return [replace(p, track=track) for p in traj[::stride]]


def dispersed_trajectories(
    scenario: Scenario, levels, cfg: BankPlanConfig, *, workers: int | None = None
) -> list[list[TrajectoryPoint]]:
    """The flights from :func:`ellipse_offsets`, each :func:`nominal_trajectory` of the offset scenario
    (the guided closed loop on the true state for a physics descent: it diverts to the target as a flight
    that knows where it is would), every ``ellipse_pose_stride``-th pose, ``track`` = 1, 2, ...; flown on
    ``workers`` processes (default :func:`default_workers`; 0: here, one after the other). Measured on
    mars-edl-terminal: ~34 s a flight on one core (the 1 kHz physics step's Python is most of it)."""
    offsets = ellipse_offsets(cfg)
    if not offsets:
        return []
    n = default_workers() if workers is None else int(workers)
    stride = cfg.ellipse_pose_stride
    if n == 0:
        return [_dispersed_flight(scenario, a, c, i, stride, levels) for i, (a, c) in enumerate(offsets, 1)]
    pool = _executor(min(n, len(offsets)))
    try:
        futs = [pool.submit(_dispersed_flight, scenario, a, c, i, stride) for i, (a, c) in enumerate(offsets, 1)]
        return [f.result() for f in futs]
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def visible_span(traj: Sequence[TrajectoryPoint], min_altitude_m: float) -> list[TrajectoryPoint]:
    """The poses from the first visible one down to the last at or above ``min_altitude_m``."""
    first = next((i for i, p in enumerate(traj) if p.visible), None)
    if first is None:
        raise ScenarioError("nominal trajectory: the ground never comes into view (no visible pose)")
    span = [p for p in traj[first:] if p.altitude_m >= min_altitude_m]
    if len(span) < 2:
        raise ScenarioError(
            f"nominal trajectory: fewer than 2 visible poses above min_altitude_m = {min_altitude_m} m"
        )
    return span


def altitude_bands(h_max: float, h_min: float, ratio: float) -> list[tuple[float, float]]:
    """Geometric bands (h_lo, h_hi), highest first, covering [h_min, h_max]; the last ends at h_min."""
    if not (0 < h_min < h_max):
        raise ScenarioError(f"altitude_bands: need 0 < h_min ({h_min}) < h_max ({h_max}) in m")
    n = max(1, math.ceil(math.log(h_max / h_min) / math.log(ratio) - 1e-9))
    r = (h_max / h_min) ** (1.0 / n)  # equal ratios that end exactly at h_min
    edges = [h_max / r**k for k in range(n + 1)]
    edges[-1] = h_min
    return [(edges[k + 1], edges[k]) for k in range(n)]


# ------------------------------------------------------------------------------------------- saliency


def _best_level(levels, x: float, y: float, radius_m: float, texel_m_wanted: float):
    """Finest level containing the disk (x, y, radius) whose texel is not finer than needed... or finest."""
    inside = [
        lv
        for lv in levels
        if lv.contains(x - radius_m, y - radius_m) and lv.contains(x + radius_m, y + radius_m)
    ]
    if not inside:
        return levels[0]
    ok = [lv for lv in inside if lv.spacing_m / lv.texture_factor <= texel_m_wanted]
    return ok[0] if ok else inside[-1]  # coarsest of the fine-enough ones (least aliasing), else the finest


def map_patch(levels, x: float, y: float, p_m: float, half_px: int) -> np.ndarray:
    """The shaded map around (x, y) resampled to ``p_m`` m/px, (2 half_px, 2 half_px), row 0 = north.

    Box-prefiltered (Gaussian of sigma = 0.5 p / texel texels) before bilinear sampling, so a texture
    finer than p does not alias. Pixel (i, j) centre at x + (j + 0.5 - half_px) p, y - (i + 0.5 - half_px) p
    (the same orientation as a north-up nadir view).
    """
    from scipy import ndimage

    lv = _best_level(levels, x, y, half_px * p_m * 1.42, p_m)
    texel = lv.spacing_m / lv.texture_factor
    tex = np.asarray(lv.shaded, dtype=np.float32)
    off = (np.arange(2 * half_px) + 0.5 - half_px) * p_m
    X = x + off[None, :]
    Y = y - off[:, None]
    # texel (k, l) centre at x0 - spacing/2 + (l + 0.5) * texel (edl.terrain.level)
    col = (X - (lv.x0_m - lv.spacing_m / 2)) / texel - 0.5
    row = (Y - (lv.y0_m - lv.spacing_m / 2)) / texel - 0.5
    row, col = np.broadcast_arrays(row, col)
    sigma = 0.5 * p_m / texel
    r0, r1 = int(max(row.min() - 4 * sigma - 2, 0)), int(min(row.max() + 4 * sigma + 3, tex.shape[0]))
    c0, c1 = int(max(col.min() - 4 * sigma - 2, 0)), int(min(col.max() + 4 * sigma + 3, tex.shape[1]))
    sub = tex[r0:r1, c0:c1]
    if sigma > 0.5:
        sub = ndimage.gaussian_filter(sub, sigma)
    return ndimage.map_coordinates(sub, [row - r0, col - c0], order=1, mode="nearest").astype(np.float32)


def disk_mask(n: int, radius_px: float, taper_px: float, center=None) -> np.ndarray:
    """(n, n) soft disk: 1 inside radius - taper, cosine roll-off to 0 at radius (pixel centres)."""
    c = (n / 2.0, n / 2.0) if center is None else center
    yy, xx = np.mgrid[0:n, 0:n]
    r = np.hypot(xx + 0.5 - c[0], yy + 0.5 - c[1])
    if taper_px <= 0:
        return (r <= radius_px).astype(np.float32)
    t = np.clip((radius_px - r) / taper_px, 0.0, 1.0)
    return (0.5 - 0.5 * np.cos(np.pi * t)).astype(np.float32)


def apply_patch(view: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``mask * view + (1 - mask) * masked mean``: the landmark patch on a flat background."""
    m = float((view * mask).sum() / max(mask.sum(), 1e-9))
    return (mask * view + (1.0 - mask) * m).astype(np.float32)


def rotational_average(patch: np.ndarray, sector_deg: float, n_angles: int = 12) -> np.ndarray:
    """Mean of the patch over rotations in the sector about its centre (azimuthal mean for 360 deg)."""
    n = patch.shape[0]
    if sector_deg >= 360.0:
        yy, xx = np.mgrid[0:n, 0:n]
        r = np.hypot(xx + 0.5 - n / 2, yy + 0.5 - n / 2)
        ri = np.floor(r).astype(int)
        f = r - ri
        w0 = np.bincount(ri.ravel(), (1 - f).ravel(), minlength=ri.max() + 2)
        w1 = np.bincount((ri + 1).ravel(), f.ravel(), minlength=ri.max() + 2)
        s0 = np.bincount(ri.ravel(), ((1 - f) * patch).ravel(), minlength=ri.max() + 2)
        s1 = np.bincount((ri + 1).ravel(), (f * patch).ravel(), minlength=ri.max() + 2)
        prof = (s0 + s1) / np.maximum(w0 + w1, 1e-9)
        return ((1 - f) * prof[ri] + f * prof[ri + 1]).astype(np.float32)
    from scipy import ndimage

    angles = np.linspace(-sector_deg / 2, sector_deg / 2, n_angles)
    return np.mean(
        [ndimage.rotate(patch, a, reshape=False, order=1, mode="nearest") for a in angles], axis=0
    ).astype(np.float32)


def saliency_psr(
    levels, x: float, y: float, p_m: float, radius_px: float, *, sector_deg: float = 360.0, search_factor=2.5
) -> float:
    """PSR self-test of the landmark patch at (x, y) on the map at ``p_m`` m/px (module docstring, item 3).

    Returns the normalised cross-correlation plane's PSR at the true place over the search region minus an
    exclusion disk of radius_px / 4, or 0 if the plane's maximum lies more than 2 px from the true place.
    """
    half = math.ceil(radius_px * search_factor)
    region = map_patch(levels, x, y, p_m, half)
    n = region.shape[0]
    mask = disk_mask(n, radius_px, radius_px / 6)
    if sector_deg > 0:
        # only the disk of the mask (zero beyond radius_px) is used: average the rotations of the central
        # square that holds it (the same centre, so the same values inside the disk; ~6x fewer pixels
        # than the search region)
        c = min(n // 2, math.ceil(radius_px) + 3)
        tmpl = np.zeros_like(region)
        sl = slice(n // 2 - c, n // 2 + c)
        tmpl[sl, sl] = rotational_average(region[sl, sl], sector_deg)
    else:
        tmpl = region
    tmpl = (tmpl - (tmpl * mask).sum() / mask.sum()) * mask
    if float(np.abs(tmpl).max()) < 1e-9:
        return 0.0
    reg = region - region.mean()
    c = np.fft.irfft2(np.fft.rfft2(reg) * np.conj(np.fft.rfft2(tmpl)), s=reg.shape)
    # normalise by the local energy of the region under the template footprint
    e = np.fft.irfft2(np.fft.rfft2(reg**2) * np.conj(np.fft.rfft2(mask**2)), s=reg.shape)
    c = c / np.sqrt(np.maximum(e, 1e-12))
    c = np.fft.fftshift(c)
    ic = n // 2
    yy, xx = np.mgrid[0:n, 0:n]
    rr = np.hypot(xx - ic, yy - ic)
    # only shifts that keep the template inside the region (no wrap-around comparison)
    valid = rr <= (half - radius_px)
    i, j = np.unravel_index(np.argmax(np.where(valid, c, -np.inf)), c.shape)
    if math.hypot(i - ic, j - ic) > 2.0:
        return 0.0
    side = valid & (rr > radius_px / 4)
    s = c[side]
    return float((c[ic, ic] - s.mean()) / max(s.std(), 1e-12))


# ------------------------------------------------------------------------------------------- landmarks


@dataclass(frozen=True)
class Landmark:
    """A planned landmark: ``landmark_id``, map position ``r_LN_N`` (m, site ENU, on the terrain), score."""

    landmark_id: str
    r_LN_N: tuple[float, float, float]
    saliency: float


@dataclass(frozen=True)
class BandPlan:
    """One altitude band: (h_lo, h_hi) m, its nominal pose indices, landmarks, expected tilt (deg)."""

    band_m: tuple[float, float]
    pose_indices: tuple[int, ...]
    landmarks: tuple[Landmark, ...]
    tilt_deg: float
    candidates: int
    serve_to_m: float | None = None  # the filters serve down to here (zooming out), below band_m[0]
    extra: int = 0  # landmarks beyond the trackable ones (the site, ``site_every_band``), listed last
    min_cover: int | None = None  # fewest planned landmarks in view in any pose (None: all but the extra)

    @property
    def cover(self) -> int:
        """The fewest planned (not extra) landmarks any of the band's nominal poses keeps in view."""
        return len(self.landmarks) - self.extra if self.min_cover is None else self.min_cover

    @property
    def served_m(self) -> tuple[float, float]:
        """The altitudes the band's filters are scheduled over: ``band_m``, extended to ``serve_to_m``."""
        lo = self.band_m[0] if self.serve_to_m is None else min(self.band_m[0], self.serve_to_m)
        return (lo, self.band_m[1])


def in_view(points_N, intr, poses: Sequence[TrajectoryPoint], margin_px: float) -> np.ndarray:
    """(M, P) bool: point m projects at least ``margin_px`` inside the frame of pose p."""
    out = np.zeros((len(points_N), len(poses)), dtype=bool)
    for j, p in enumerate(poses):
        uv = project(points_N, intr, p.r_CN_N, p.R_NC)
        out[:, j] = (
            np.isfinite(uv).all(axis=1)
            & (uv[:, 0] >= margin_px)
            & (uv[:, 0] <= intr.width - margin_px)
            & (uv[:, 1] >= margin_px)
            & (uv[:, 1] <= intr.height - margin_px)
        )
    return out


def trackable(points_N, intr, poses: Sequence[TrajectoryPoint], margin_px: float) -> np.ndarray:
    """(M,) bool: each point projects at least ``margin_px`` inside the frame in every pose."""
    return in_view(points_N, intr, poses, margin_px).all(axis=1)


def _ground_hit(intr, pose: TrajectoryPoint, uv, levels) -> np.ndarray:
    ray = intr.ray_C([uv])[0] @ pose.R_NC.T
    z = terrain_height(levels, pose.r_CN_N[0], pose.r_CN_N[1])
    t = (z - pose.r_CN_N[2]) / min(ray[2], -1e-6)
    return pose.r_CN_N + t * ray


def band_pose_indices(traj: Sequence[TrajectoryPoint], band_m, margin: float) -> list[int]:
    """Indices of the poses of ``traj`` whose altitude lies in ``band_m`` = (lo, hi) widened by the fraction
    ``margin`` on each side, ``lo (1 - margin) <= h <= hi (1 + margin)`` (the scheduler's band test)."""
    lo, hi = band_m
    return [i for i, p in enumerate(traj) if lo * (1 - margin) <= p.altitude_m <= hi * (1 + margin)]


def choose_landmarks(
    levels,
    intr: CameraIntrinsics,
    traj: Sequence[TrajectoryPoint],
    band_m: tuple[float, float],
    cfg: BankPlanConfig,
    *,
    band_index: int = 0,
) -> BandPlan:
    """Landmarks of one band (module docstring, item 3).

    Greedy cover of the band's poses: each step takes, among the candidates at least two patch radii from
    those chosen, the ones in view in the most poses that still see fewer than ``landmarks_per_band``
    chosen landmarks, and of those the best-scoring; up to ``max_landmarks_per_band``. Where two
    landmarks stay in view over the whole band this is the two best-scoring of them (the site first);
    where the camera sweeps (the powered-descent pitch-over) landmarks follow each other."""
    lo, hi = band_m
    idx = band_pose_indices(traj, band_m, cfg.band_margin)
    if not idx:  # a band thinner than one frame step: use the nearest pose
        c = math.sqrt(lo * hi)
        idx = [int(np.argmin([abs(math.log(p.altitude_m / c)) for p in traj]))]
    poses = [traj[i] for i in idx]
    tracks = sorted({p.track for p in poses})
    first = [p for p in poses if p.track == tracks[0]]  # the nominal's (track 0) when it is in the band
    low = min(first, key=lambda p: p.altitude_m)
    # candidate grid over the lowest pose's footprint (inset by the edge margin), and over the first and
    # the middle pose's where the camera points elsewhere (their grid points not already in view at `low`);
    # with the landing ellipse's flights, over each flight's lowest pose of the band as well (the points
    # no pose gridded before sees)
    g = np.linspace(cfg.edge_margin_px + 8, intr.width - cfg.edge_margin_px - 8, cfg.grid_points)
    site = np.array([0.0, 0.0, terrain_height(levels, 0.0, 0.0)])

    def grid(pose):
        pts = [_ground_hit(intr, pose, (u, v), levels) for v in g for u in g]
        return [np.array([q[0], q[1], terrain_height(levels, q[0], q[1])]) for q in pts]

    cand = [site, *grid(low)]
    for extra_pose in (first[0], first[len(first) // 2]):
        more = np.array(grid(extra_pose))
        keep = ~in_view(more, intr, [low], cfg.edge_margin_px)[:, 0]
        cand += list(more[keep])
    gridded = [low, first[0], first[len(first) // 2]]
    for t in tracks[1:]:
        pose = min((p for p in poses if p.track == t), key=lambda p: p.altitude_m)
        more = np.array(grid(pose))
        cand += list(more[~in_view(more, intr, gridded, cfg.edge_margin_px).any(axis=1)])
        gridded.append(pose)
    cand = np.array(cand)
    vis = in_view(cand, intr, poses, cfg.edge_margin_px)
    ok = vis.all(axis=1)
    h_c = math.sqrt(lo * hi)
    p_c = h_c / intr.f_px
    scores: dict[int, float] = {}

    def score(k: int) -> float:
        if k not in scores:
            scores[k] = saliency_psr(
                levels, cand[k, 0], cand[k, 1], p_c, cfg.patch_radius_px,
                sector_deg=_saliency_sector(cfg), search_factor=cfg.search_factor,
            )  # fmt: skip
        return scores[k]

    need = cfg.landmarks_per_band
    count = np.zeros(len(poses), dtype=int)
    chosen: list[int] = []
    if ok[0] and score(0) > 0:  # the site first, unless its patch is ambiguous at this scale (PSR test 0)
        chosen.append(0)
        count += vis[0]
    min_sep = 2.0 * cfg.patch_radius_px * p_c
    dead: set[int] = set()
    while len(chosen) < cfg.max_landmarks_per_band and (count < need).any():
        free = [
            k for k in range(1, len(cand))
            if k not in dead and k not in chosen
            and all(np.hypot(*(cand[k, :2] - cand[j, :2])) >= min_sep for j in chosen)
        ]  # fmt: skip
        gain = {k: int((vis[k] & (count < need)).sum()) for k in free}
        best = max(gain.values(), default=0)
        if best == 0:
            break
        tier = sorted((k for k in free if gain[k] == best), key=lambda k: (-score(k), k))
        pick = next((k for k in tier if score(k) > 0), None)
        if pick is None:  # every candidate of this tier is ambiguous at this scale
            dead.update(tier)
            continue
        chosen.append(pick)
        count += vis[pick]
    lms = []
    for j in chosen:
        name = "site" if j == 0 else f"b{band_index}_lm{len(lms)}"
        lms.append(Landmark(name, tuple(float(c) for c in cand[j]), float(score(j))))
    tilt = max(
        (sight_geometry(cand[j], p)[1] for j in chosen for p, seen in zip(poses, vis[j], strict=True) if seen),
        default=0.0,
    )  # the lines of sight of the poses that see each landmark
    extra = 0
    if cfg.site_every_band and 0 not in chosen and lms and score(0) > 0:
        lms.append(Landmark("site", tuple(float(c) for c in cand[0]), float(score(0))))
        extra = 1
    cover = int(count.min()) if len(count) else 0
    return BandPlan(
        (float(lo), float(hi)),
        tuple(idx),
        tuple(lms),
        float(tilt),
        int(ok.sum()),
        extra=extra,
        min_cover=cover,
    )


# ------------------------------------------------------------------------------------------- rendering


def _adaptive_bands(levels, intr, span, h_max: float, h_min: float, cfg: BankPlanConfig) -> list[BandPlan]:
    """Bands from ``h_max`` down to ``h_min``. Each band tries the ratios ``band_ratio``, its square root,
    fourth root, ... down to 1.1, and keeps the one that covers every pose with ``landmarks_per_band``
    landmarks (``BandPlan.cover``) for the fewest filters per unit of log-altitude (landmarks / ln ratio;
    the wider on a tie); a ratio whose plan is not complete is not taken while one is; if none is, the
    widest with the best cover. Under the parachute the camera swings and drifts, so a landmark leaves the
    frame within a smaller altitude ratio there than in the powered descent: fixed bands would either fail
    there or waste filters below; in the powered descent's pitch-over the camera sweeps across the ground
    within a few hundred metres, and a band there needs landmarks that follow each other."""
    ratios = []
    k = cfg.band_ratio
    while k > 1.1 + 1e-9:
        ratios.append(k)
        k = math.sqrt(k)
    ratios.append(min(1.1, cfg.band_ratio))
    need = cfg.landmarks_per_band
    out: list[BandPlan] = []
    # the lowest top a last band [h_min, top] may have and still be trained (reference height
    # sqrt(h_min top) >= min_reference_altitude_m): a band above it stops there rather than leave the descent's
    # last metres to be served by zooming out a filter trained far above them
    top_min = (
        cfg.min_reference_altitude_m**2 / h_min * (1.0 + 1e-9) if cfg.virtual_camera and h_min > 0 else 0.0
    )
    hi = h_max
    acq = cfg.acquisition_landmarks
    first_cfg = cfg
    if acq > cfg.landmarks_per_band:  # the first band: where navigation acquires (BankPlanConfig)
        first_cfg = replace(
            cfg, landmarks_per_band=acq, max_landmarks_per_band=max(acq, cfg.max_landmarks_per_band)
        )
    while hi > h_min * (1.0 + 1e-9):
        bcfg = first_cfg if not out else cfg
        need = bcfg.landmarks_per_band
        if (
            cfg.virtual_camera
            and out
            and math.sqrt(hi * max(h_min, hi / cfg.band_ratio)) < (cfg.min_reference_altitude_m)
        ):  # too low to train a filter on: the band above serves the rest by zooming out
            out[-1] = replace(out[-1], serve_to_m=h_min)
            break
        best, best_cost, fallback = None, math.inf, None
        for k in ratios:
            lo = hi / k
            if lo < h_min * 1.15:  # the rest is a thin sliver: close the descent with this band
                lo = h_min
            elif lo < top_min:  # the rest [h_min, lo] could not be trained: leave a trainable last band,
                if top_min < hi:  # [h_min, top_min], below this one,
                    lo = top_min
                elif hi >= top_min * (1.0 - 1e-12):  # or be it (hi is that top: reference min_reference)
                    lo = h_min
            w = math.log(hi / lo)
            if best is not None and need / w >= best_cost:
                break  # a narrower band cannot do better (it needs at least `need` landmarks)
            bp = choose_landmarks(levels, intr, span, (lo, hi), bcfg, band_index=len(out))
            n = len(bp.landmarks) - bp.extra
            if bp.cover >= need and n / w < best_cost - 1e-12:
                best, best_cost = bp, n / w
            if fallback is None or bp.cover > fallback.cover:
                fallback = bp
        bp = best or fallback
        out.append(bp)
        hi = bp.band_m[0]
    if cfg.virtual_camera and cfg.serve_below > 0:
        for k, b in enumerate(out):
            lo = max(h_min, (1.0 - cfg.serve_below) * b.band_m[0])
            if b.serve_to_m is None and lo < b.band_m[0]:
                out[k] = replace(b, serve_to_m=lo)
    return out


def nominal_sensor(scenario: Scenario, f_px: float):
    """The camera's nominal sensor chain: haze, spin blur, attitude jitter, a 0.5 px Gaussian defocus,
    PRNU, shot, read and dark noise and the 8-bit ADC (``edl.truth.sensor`` defaults), at the scenario's
    exposure. The bank's validation frames and the evaluated descent use it."""
    from edl.truth.sensor import (
        DefocusConfig,
        DetectorConfig,
        HazeConfig,
        JitterConfig,
        SensorConfig,
        SpinBlurConfig,
    )

    return SensorConfig(
        exposure_s=scenario.camera.exposure_s,
        f_px=f_px,
        haze=HazeConfig(),
        spin=SpinBlurConfig(),
        jitter=JitterConfig(),
        defocus=DefocusConfig(kind="gaussian", radius_px=0.5),
        detector=DetectorConfig(),
    )


def pyrender_view(levels, intr: CameraIntrinsics):
    """A :class:`edl.ground.pyrender_view.PyrenderView` of the levels (with the flight scene's backdrop)."""
    from edl.ground.pyrender_view import PyrenderView
    from edl.terrain.scene import Backdrop, terrain_mjcf

    return PyrenderView(terrain_mjcf(list(levels), backdrop=Backdrop()), intr)


def _center_idx(intr: CameraIntrinsics) -> tuple[float, float]:
    """The principal point in array-index coordinates (pixel j's centre at j), the warps' fixed point."""
    return (intr.width / 2.0 - 0.5, intr.height / 2.0 - 0.5)


def _saliency_sector(cfg: BankPlanConfig) -> float:
    """The rotation range a landmark patch must be unique over (the device derotates: only the margin)."""
    return min(360.0, 4.0 * cfg.angle_margin_deg) if cfg.virtual_camera else cfg.sector_deg


def reference_height_m(band_m) -> float:
    """The height above the landmark a virtual-camera filter is trained at: the band's geometric centre."""
    return math.sqrt(float(band_m[0]) * float(band_m[1]))


def virtual_frames(
    frames: np.ndarray, zooms, rotations, intr: CameraIntrinsics, anchors=None, attitudes=None
) -> np.ndarray:
    """The device's virtual-camera warp (:func:`correlator.warp.warp_frames`) of each frame, (N, H, W);
    ``anchors`` (N, 2): the frame pixel (array indices) each virtual view is centred on (None: the
    principal point, :class:`correlator.warp.FrameWarp`); with ``attitudes`` (N, 3, 3) the frames' R_NC
    as well, the virtual camera is pointed through the anchor (:class:`correlator.warp.PointedWarp`, the
    device's warp when the hint carries the attitude; ``rotations`` is then not used)."""
    import torch

    from correlator.warp import FrameWarp, pointed_warp, warp_frames

    c = _center_idx(intr)
    anchors = [None] * len(frames) if anchors is None else [tuple(map(float, a)) for a in anchors]
    if attitudes is not None and any(a is None for a in anchors):
        raise ScenarioError("virtual_frames: attitudes need an anchor per frame (the pixel to point at)")
    attitudes = [None] * len(frames) if attitudes is None else list(attitudes)
    out = []
    for f, z, a, p, R in zip(frames, zooms, rotations, anchors, attitudes, strict=True):
        w = FrameWarp(float(z), float(a), c, p) if R is None else pointed_warp(float(z), R, intr.f_px, c, p)
        out.append(warp_frames(torch.from_numpy(np.ascontiguousarray(f)), w)[0].numpy())
    return np.stack(out).astype(np.float32)


def base_views(
    renderer, r_LN_N, band_m, cfg: BankPlanConfig, tilt_deg: float, poses: Sequence[TrajectoryPoint] = ()
) -> tuple[np.ndarray, np.ndarray]:
    """pyrender views of the landmark at ``n_scales`` altitudes over the band, scene rotation 0 (north up).

    With the band's nominal ``poses``: seen from ``n_scales`` of them spread over the band's altitudes, each
    with its own line of sight to the landmark (:func:`sight_geometry`: height, nadir angle, azimuth; the
    camera pointed at the landmark, rolled north-up). The perspective and the range are then the flight's:
    under the parachute the camera looks ~45° off nadir, so a landmark near the boresight is seen 1.4 times
    farther than its height and foreshortened by cos 45°. (Measured why: views tilted by the landmark's
    off-*boresight* angle, 14° there, gave a filter that hit nadir renders to 0.1 px and locked a look-alike
    190 px away in every flight frame.) With ``cfg.virtual_camera`` each view is then warped as the device
    warps a frame, to the band's reference height (:func:`reference_height_m`), so the filter learns the
    resampled appearance it will be shown.
    Without poses: ``n_scales`` altitudes spaced geometrically across the band, odd-numbered ones with
    ``tilt_deg`` at azimuths 137.5 deg apart (golden angle).
    Returns (images (S, H, W) float32 grey radiance factors, heights above the landmark (S,) m).
    """
    lo, hi = band_m
    if poses:
        ps = sorted(poses, key=lambda p: p.altitude_m)
        pick = np.unique(np.round(np.linspace(0, len(ps) - 1, cfg.n_scales)).astype(int))
        geo = [sight_geometry(r_LN_N, ps[i]) for i in pick]
    else:
        hs = np.geomspace(lo, hi, cfg.n_scales) if cfg.n_scales > 1 else np.array([math.sqrt(lo * hi)])
        geo = [(float(h), tilt_deg if i % 2 else 0.0, (137.5 * i) % 360.0) for i, h in enumerate(hs)]
    imgs = []
    for h, t, az in geo:
        r, R = look_at_pose(r_LN_N, h, 0.0, t, az)
        lv = patch_level(renderer, r_LN_N, h / math.cos(math.radians(t)), t, cfg)
        imgs.append(renderer.render(r, R, level=lv).gray)
    imgs = np.stack(imgs)
    heights = np.array([g[0] for g in geo])
    if cfg.virtual_camera:
        imgs = virtual_frames(
            imgs, heights / reference_height_m(band_m), np.zeros(len(imgs)), renderer_intr(renderer)
        )
    return imgs, heights


def patch_level(renderer, r_LN_N, slant_m: float, tilt_deg: float, cfg: BankPlanConfig) -> int | None:
    """The finest terrain level that holds the landmark's whole patch seen from ``slant_m`` at ``tilt_deg``
    off nadir (ground radius ``patch_radius_px · slant / (f cos tilt)``, widened by the renderer's level
    coverage margin): the level a training or validation view of the landmark is rendered at. None for a
    renderer without levels (its own choice).

    The renderer alone would pick the level for the pointed view's whole footprint, and a view pointed at
    a landmark away from the site, near a level's edge, then got a coarser level than the map holds for the
    landmark (the flight camera, pointed elsewhere, shows the finer one there). Measured on the descent
    evaluation's tiny case (a 254 m finest level): the second landmark, 57 m south of the site, was trained
    from the 4x coarser level; flight PSR 7-13 against the site's ~190, fixes 2-5 px off, and blind it
    locked a look-alike (p95 362 px). At the patch's level: PSR ~124, median 0.16 px; blind p95 0.20 px.
    The filter learns the landmark from the best map of it, as the ground segment would (the flight
    renderer's level of detail is the simulator's, not the terrain's)."""
    levels = getattr(getattr(renderer, "scene", None), "levels", None)
    if not levels:
        return None
    intr = renderer_intr(renderer)
    rad = cfg.patch_radius_px * slant_m / (intr.f_px * max(math.cos(math.radians(tilt_deg)), 0.2))
    rad *= getattr(renderer, "coverage", 1.25)
    x, y = float(r_LN_N[0]), float(r_LN_N[1])
    for lv in reversed(levels):
        x0, x1, y0, y1 = lv.bounds_m
        if x0 <= x - rad and x + rad <= x1 and y0 <= y - rad and y + rad <= y1:
            return lv.index
    return 0


def renderer_intr(renderer) -> CameraIntrinsics:
    """The intrinsics a renderer draws with."""
    intr = getattr(renderer, "intr", None) or getattr(renderer, "intrinsics", None)
    if intr is None:
        raise ScenarioError(
            "renderer: has no camera intrinsics (expected an edl.ground.pyrender_view.PyrenderView)"
        )
    return intr


def sector_angles(sector, cfg: BankPlanConfig) -> np.ndarray:
    """Training rotations of a sector: ``angle_step_deg`` apart over the sector widened by the margin."""
    s0, s1 = sector
    if s1 - s0 >= 360.0:
        return np.arange(0.0, 360.0, cfg.angle_step_deg)
    m = cfg.angle_margin_deg
    n = max(1, round((s1 - s0 + 2 * m) / cfg.angle_step_deg) + 1)
    return np.linspace(s0 - m, s1 + m, n)


def training_views(base: np.ndarray, sector, cfg: BankPlanConfig, mask: np.ndarray) -> np.ndarray:
    """(S * A, H, W) masked training views: every base view rotated to every sector angle.

    A camera roll about its boresight is an exact rotation of the image about the principal point (a
    pure-rotation homography, no parallax), so the rotated views are kornia warps of the pyrender renders
    (:func:`correlator.views.make_views`, reflection padding outside; the patch mask is applied after).
    """
    from correlator.views import make_views

    h, w = base.shape[-2:]
    angs = sector_angles(sector, cfg)
    out = []
    for b in base:
        vs = make_views(b, angs, center=(w / 2.0 - 0.5, h / 2.0 - 0.5)).images.numpy()
        out.extend(apply_patch(v, mask) for v in vs)
    return np.stack(out).astype(np.float32)


def validation_frames(
    renderer, r_LN_N, band_m, sector, cfg: BankPlanConfig, tilt_deg, rng, intr, sensor=None, poses=()
):
    """``n_val`` full (unmasked) pyrender frames at random poses of the band and sector, with the landmark
    up to ``max_offset_px`` off-centre, through ``sensor`` (an :class:`edl.truth.sensor.SensorModel`, the
    camera's nominal noise) when given; returns (frames (V, H, W), truth (V, 2) = (dx, dy) from ref_px).

    With the band's nominal ``poses`` each frame takes the line of sight (height, nadir angle, azimuth) of a
    random one of them (as :func:`base_views`); without, a random altitude of the band and a random tilt up
    to ``tilt_deg``. With ``cfg.virtual_camera`` the frame is rendered at a random rotation of the full
    circle and, after the sensor, warped as the device would with an exact hint (derotated, scaled to the
    band's reference height, pointed at the landmark's true pixel as the device points its virtual
    camera at the predicted one, :class:`correlator.warp.PointedWarp`); ``truth`` is then in the virtual
    frame."""
    lo, hi = band_m
    s0, s1 = sector
    L = np.asarray(r_LN_N, dtype=np.float64)
    out, truth, zooms, rots, atts = [], [], [], [], []
    for _ in range(cfg.n_val):
        if poses:
            h, t, az = sight_geometry(L, poses[int(rng.integers(len(poses)))])
        else:
            h = math.exp(rng.uniform(math.log(lo), math.log(hi)))
            t = rng.uniform(0.0, max(tilt_deg, 0.0))
            az = rng.uniform(0.0, 360.0)
        a = rng.uniform(-180.0, 180.0) if cfg.virtual_camera else rng.uniform(s0, s1)
        r, R = look_at_pose(L, h, a, t, az)
        off = rng.uniform(-cfg.max_offset_px, cfg.max_offset_px, 2) * h / intr.f_px
        r = r + R[:, 0] * off[0] + R[:, 1] * off[1]  # translate the camera in its own image plane
        out.append(
            renderer.render(r, R, level=patch_level(renderer, L, h / math.cos(math.radians(t)), t, cfg)).gray
        )
        truth.append(project(L[None], intr, r, R)[0] - np.asarray(intr.principal_point))
        zooms.append(h / reference_height_m(band_m))
        rots.append(scene_rotation_deg(R))
        atts.append(R)
    frames = np.stack(out).astype(np.float32)
    truth = np.stack(truth)
    if sensor is not None:  # the camera's noise model, as the flight frames will have it
        import torch

        gen = torch.Generator().manual_seed(int(rng.integers(2**62)))
        frames = sensor.apply(torch.from_numpy(frames), generator=gen).numpy()
    if cfg.virtual_camera:
        anchors = np.asarray(intr.principal_point) + truth - 0.5  # the landmark's pixel, array indices
        frames = virtual_frames(frames, zooms, rots, intr, anchors, atts)
        truth = np.zeros_like(truth)  # the anchor maps onto the principal point: the landmark at ref_px
    return frames, truth


def band_sectors(poses: Sequence[TrajectoryPoint], cfg: BankPlanConfig) -> tuple[tuple[float, float], ...]:
    """Sectors of width ``sector_deg`` (centred on multiples of it) that the band's poses rotate through.

    The nominal image rotation of every pose (:func:`scene_rotation_deg`), widened by ``angle_margin_deg``,
    must fall in a planned sector; a sector no pose reaches is not built. Full rotation: ``(0, 360)``.
    """
    if cfg.virtual_camera:  # the device derotates: one sector, the residual rotation (attitude error)
        return ((-cfg.angle_margin_deg, cfg.angle_margin_deg),)
    w = cfg.sector_deg
    if w >= 360.0:
        return ((0.0, 360.0),)
    ks = set()
    for p in poses:
        a = scene_rotation_deg(p.R_NC)
        for d in (-cfg.angle_margin_deg, 0.0, cfg.angle_margin_deg):
            ks.add(math.floor((a + d) / w + 0.5) % round(360.0 / w))
    return tuple((k * w - w / 2, k * w + w / 2) for k in sorted(ks))


# --------------------------------------------------------------------------------------------- the plan


@dataclass(frozen=True, eq=False)
class BankPlan:
    """The plan of a bank: config, bands (with landmarks and sectors), the poses it was planned on."""

    config: BankPlanConfig
    bands: tuple[BandPlan, ...]
    sectors: tuple[tuple[tuple[float, float], ...], ...]
    trajectory: tuple[TrajectoryPoint, ...]
    intrinsics: CameraIntrinsics

    @property
    def n_filters(self) -> int:
        return sum(len(b.landmarks) * len(s) for b, s in zip(self.bands, self.sectors, strict=True))

    def summary(self) -> list[str]:
        lines = []
        for k, (b, secs) in enumerate(zip(self.bands, self.sectors, strict=True)):
            lms = ", ".join(
                f"{lm.landmark_id}@({lm.r_LN_N[0]:.0f},{lm.r_LN_N[1]:.0f}) psr={lm.saliency:.1f}"
                for lm in b.landmarks
            )
            serve = "" if b.serve_to_m is None else f" (serves down to {b.serve_to_m:.0f} m)"
            lines.append(
                f"band {k}: {b.band_m[0]:.0f}-{b.band_m[1]:.0f} m{serve}, {len(b.pose_indices)} poses, tilt "
                f"{b.tilt_deg:.1f} deg, {len(secs)} sectors, {b.candidates} trackable candidates: {lms}"
            )
        return lines


def plan_bank(
    scenario: Scenario,
    levels,
    *,
    trajectory=None,
    config: BankPlanConfig | None = None,
    altitude_range_m: tuple[float, float] | None = None,
    dispersed: Sequence[Sequence[TrajectoryPoint]] | None = None,
) -> BankPlan:
    """Bands, landmarks and sectors for the scenario on the terrain ``levels`` (module docstring, 1-3).

    ``dispersed``: the landing ellipse's flights (default :func:`dispersed_trajectories`, none unless
    ``[bank] ellipse_sigma_m`` is set); their visible poses join the nominal's in every band's cover.

    ``altitude_range_m`` restricts the plan to a segment (h_min, h_max) of the visible descent (tests,
    benchmarks of a segment); default: first visibility down to ``min_altitude_m``.
    """
    cfg = config or BankPlanConfig.from_dict(scenario.bank)
    cam = scenario.camera
    intr = CameraIntrinsics(cam.width, cam.height, cam.fovy_deg)
    traj = list(trajectory) if trajectory is not None else nominal_trajectory(scenario, levels=levels)
    span = visible_span(traj, cfg.min_altitude_m)
    h_max = max(p.altitude_m for p in span)
    h_min = max(cfg.min_altitude_m, min(p.altitude_m for p in span))
    if altitude_range_m is not None:
        h_min, h_max = max(h_min, altitude_range_m[0]), min(h_max, altitude_range_m[1])
        span = [span[i] for i in band_pose_indices(span, (h_min, h_max), cfg.band_margin)]
    if dispersed is None:
        dispersed = dispersed_trajectories(scenario, levels, cfg)
    for tr in dispersed:  # the landing ellipse's flights, over the nominal's altitudes
        first = next((i for i, p in enumerate(tr) if p.visible), len(tr))  # as visible_span
        span += [
            p for p in tr[first:] if h_min * (1 - cfg.band_margin) <= p.altitude_m <= h_max * (1 + cfg.band_margin)
        ]  # fmt: skip
    # the landmarks are chosen and scored on the onboard map ([map]; the world itself by default), the
    # flights above were flown over the world
    plans = tuple(_adaptive_bands(onboard_map_levels(scenario, levels), intr, span, h_max, h_min, cfg))
    for k, bp in enumerate(plans):
        if not bp.landmarks:
            raise ScenarioError(
                f"bank plan: band {k} ({bp.band_m[0]:.0f}-{bp.band_m[1]:.0f} m) has no trackable landmark; "
                "lower [bank] edge_margin_px or patch_radius_px, or raise grid_points"
            )
    sectors = tuple(band_sectors([span[i] for i in bp.pose_indices], cfg) for bp in plans)
    plan = BankPlan(cfg, plans, sectors, tuple(span), intr)
    if plan.n_filters > cfg.max_filters:
        raise ScenarioError(
            f"bank plan for {scenario.name!r}: {plan.n_filters} filters needed ({len(plans)} bands of ratio "
            f"{cfg.band_ratio} from {h_max:.0f} m to {h_min:.0f} m, {sum(len(x) for x in sectors)} band "
            f"sectors of {cfg.sector_deg} deg), more than [bank] max_filters = {cfg.max_filters}; raise "
            "max_filters (each filter costs seconds of planning and 4 MiB), widen band_ratio / sector_deg (less tolerance, see "
            "docs/bank_planning.md) or plan a segment (moc-sim bank build --min-altitude/--max-altitude)"
        )
    return plan


WORKERS_ENV = "MOC_SIM_BANK_WORKERS"
"""Environment variable: worker processes :func:`build_bank` synthesizes with by default (an integer >= 0;
default: the cores this process may run on)."""


def default_workers() -> int:
    """``$MOC_SIM_BANK_WORKERS`` if set, else the number of cores this process may run on."""
    env = os.environ.get(WORKERS_ENV)
    if env is not None:
        try:
            n = int(env)
        except ValueError:
            n = -1
        if n < 0:
            raise ScenarioError(f"{WORKERS_ENV}={env!r}: expected an integer >= 0 (0: synthesize in-process)")
        return n
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


@contextmanager
def _one_torch_thread():
    """Synthesis runs on one torch thread wherever it runs (in-process or in a worker), so a bank is the
    same bit for bit whatever the worker count (a reduction's rounding may depend on the thread count)."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(n)


def _worker_init(parent_pid: int) -> None:
    """A synthesis worker: one torch thread and the deterministic inverse FFT (pocketfft, not an FFTW plan
    chosen by timing, which may differ between processes: ``MOC_SIM_NO_FFTW``, correlator._fft), so every
    worker computes the same bits; ends with the process that started it (Linux ``PR_SET_PDEATHSIG``), so
    a killed planning leaves no workers behind."""
    import sys

    os.environ["MOC_SIM_NO_FFTW"] = "1"
    import torch

    import correlator._fft

    correlator._fft.HAVE_FFTW = False  # already imported with the task's module: read at plan time
    torch.set_num_threads(1)
    if sys.platform.startswith("linux"):
        try:
            import ctypes
            import signal

            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent_pid:
        os._exit(3)


class _InProcess:
    """The executor interface of ``workers=0``: each task runs at once, here, on one torch thread."""

    def submit(self, fn, *args, **kwargs):
        from concurrent.futures import Future

        fut = Future()
        try:
            with _one_torch_thread():
                fut.set_result(fn(*args, **kwargs))
        except Exception as exc:  # handed to the caller by fut.result(), as a pool would
            fut.set_exception(exc)
        return fut

    def shutdown(self, wait: bool = True, cancel_futures: bool = False) -> None:
        pass


def _executor(workers: int):
    if workers == 0:
        return _InProcess()
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    # spawn: a fresh interpreter per worker (the planner's process holds a GL context and torch's thread
    # pool, neither of which survives a fork)
    return ProcessPoolExecutor(
        max_workers=workers, mp_context=mp.get_context("spawn"), initializer=_worker_init,
        initargs=(os.getpid(),),
    )  # fmt: skip


def build_bank(
    scenario: Scenario,
    levels,
    *,
    plan: BankPlan | None = None,
    renderer=None,
    log=None,
    bar=None,
    workers: int | None = None,
):
    """Render the plan's views with pyrender and synthesize the bank (module docstring, items 4-5).

    The views are rendered here, one filter after the other in plan order (one GL context, and the
    validation poses drawn from ``scenario.rng("bank")`` in that order); each filter's synthesis (tuning,
    OT-MACH, SLM coding: :func:`correlator.bank.synthesize_coded`, a pure function of its views) goes to
    one of ``workers`` spawned processes while the next filter renders. Every worker runs on one torch
    thread with the deterministic inverse FFT (:func:`_worker_init`), so the bank is the same bit for bit
    for any ``workers`` >= 1 (tested); ``workers=0`` synthesizes in this process (one torch thread, this
    process's FFT: the same filters to float32 rounding). Spawned workers import the caller's ``__main__``
    module: a script calling this must guard its body with ``if __name__ == "__main__":`` (as for any
    multiprocessing) or pass ``workers=0``.

    Args:
        scenario: the scenario (its ``[bank]`` table and seed).
        levels: terrain levels (coarsest first) the views are rendered from.
        plan: a :class:`BankPlan` (default: :func:`plan_bank`).
        renderer: a :class:`edl.ground.pyrender_view.PyrenderView` over these levels (default: made and closed here).
        log: optional callable(str) for progress lines (one per landmark of a band).
        bar: optional progress bar (``edl.harness.progress.StepBar``): advanced once per filter made, its
            note says which band, landmark and sector is being rendered.
        workers: synthesis processes (0: in this process; default :func:`default_workers`, the cores).

    Returns:
        (FilterBank, BankPlan, stats dict: ``render_s`` (rendering and view warps, this process),
        ``synth_wait_s`` = ``synth_s`` (waiting for the workers after the last render), ``renders``, ``train_views``,
        ``filters``, ``workers``, ``wall_s`` (the whole call)).
    """
    from concurrent.futures import FIRST_COMPLETED, as_completed, wait

    import torch

    # correlator.bank imports what the workers run (tuning, otmach, slm): this process has those modules
    # too, so the bank cache's code key (edl.ground.cache: the planning process's modules) covers them
    from correlator.bank import FilterSpec, assemble_bank, synthesize_coded

    t_start = time.perf_counter()
    plan = plan or plan_bank(scenario, levels)
    cfg = plan.config
    intr = plan.intrinsics
    n_workers = default_workers() if workers is None else int(workers)
    if n_workers < 0:
        raise ScenarioError(f"build_bank: workers={workers!r}, expected an integer >= 0")
    own = renderer is None
    if own:
        renderer = pyrender_view(onboard_map_levels(scenario, levels), intr)  # the onboard map, not the world
    rng = scenario.rng("bank")

    from edl.truth.sensor import SensorModel

    sensor = SensorModel(
        nominal_sensor(scenario, intr.f_px), intr.height, intr.width,
        generator=torch.Generator().manual_seed(int(rng.integers(2**62))),
    )  # fmt: skip
    mask = disk_mask(intr.width, cfg.patch_radius_px, cfg.patch_taper_px)
    ref_px = intr.principal_point
    provenance = {
        "scenario": scenario.name,
        "seed": scenario.seed,
        "planner": "edl.ground.plan",
        "bank_config": cfg.to_dict(),
        "bands_m": [list(b.band_m) for b in plan.bands],
        "tilt_deg": [b.tilt_deg for b in plan.bands],
    }
    if scenario.tables.map.kind != "world":  # (a world-map bank's provenance is what it was before [map])
        provenance["map"] = scenario.tables.map.model_dump(mode="json")
    synth_kw = {
        "tune": True,
        "slm": cfg.slm,
        "tune_kwargs": {"levels": cfg.tune_levels, "noise_rel": 0.0, "metric": cfg.tune_metric},
    }
    # One view set at a time (a set is ~60 views of 1 MiB) is rendered and handed to a worker; at most two
    # per worker wait, so memory stays a few view sets whatever the plan's size.
    futures, pending = [], set()
    t_render = 0.0
    renders = n_train = 0
    pool = _executor(n_workers)
    try:
        for k, (bp, secs) in enumerate(zip(plan.bands, plan.sectors, strict=True)):
            for lm in bp.landmarks:
                t0 = time.perf_counter()
                if bar is not None:
                    bar.note(f"band {k} {lm.landmark_id}: rendering")
                poses = [plan.trajectory[i] for i in bp.pose_indices]
                if k == len(plan.bands) - 1 and bp.served_m[0] < bp.band_m[0]:
                    # the last band serves the rest of the descent by zooming out (to ~0.3): its views and
                    # validation frames come from those poses too, so the filter learns the zoomed-out,
                    # near-nadir frames of the last tens of metres
                    served = band_pose_indices(plan.trajectory, bp.served_m, cfg.band_margin)
                    poses = [plan.trajectory[i] for i in served]
                if len({p.track for p in poses}) > 1:  # the ellipse's flights: the poses that see it
                    seen = in_view(np.asarray([lm.r_LN_N]), intr, poses, cfg.edge_margin_px)[0]
                    poses = [p for p, s in zip(poses, seen, strict=True) if s] or poses
                base, _ = base_views(renderer, lm.r_LN_N, bp.band_m, cfg, bp.tilt_deg, poses)
                renders += len(base)
                t_render += time.perf_counter() - t0
                for j, sec in enumerate(secs):
                    t0 = time.perf_counter()
                    if bar is not None:
                        bar.note(f"band {k} {lm.landmark_id}: sector {j + 1}/{len(secs)}")
                    train = training_views(base, sec, cfg, mask)
                    val, truth = validation_frames(
                        renderer, lm.r_LN_N, bp.band_m, sec, cfg, bp.tilt_deg, rng, intr, sensor, poses
                    )
                    renders += len(val)
                    n_train += len(train)
                    t_render += time.perf_counter() - t0
                    spec = FilterSpec(
                        lm.landmark_id, lm.r_LN_N, bp.served_m, sec, ref_px,
                        ref_altitude_m=reference_height_m(bp.band_m) if cfg.virtual_camera else None,
                        derotate=cfg.virtual_camera,
                        trained_lo_m=bp.band_m[0] if bp.served_m != bp.band_m else None,
                    )  # fmt: skip
                    while len(pending) >= 2 * max(n_workers, 1):
                        done, pending = wait(pending, return_when=FIRST_COMPLETED)
                        _advance(bar, done)
                    fut = pool.submit(
                        synthesize_coded, (spec, train, val, truth), index=len(futures), **synth_kw
                    )
                    futures.append(fut)
                    pending.add(fut)
                    done = {f for f in pending if f.done()}
                    pending -= done
                    _advance(bar, done)
                if log:
                    log(
                        f"band {k} ({bp.band_m[0]:.0f}-{bp.band_m[1]:.0f} m) {lm.landmark_id}: {len(secs)} sectors"
                    )
        t_wait = time.perf_counter()
        for f in as_completed(pending):
            _advance(bar, (f,))
        results = [f.result() for f in futures]  # in plan order; a worker's error is raised here
        t_wait = time.perf_counter() - t_wait
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
        if own:
            renderer.close()
    bank = assemble_bank(
        [r[0] for r in results],
        None if cfg.slm is None else [(r[1], r[2]) for r in results],
        slm=cfg.slm,
        provenance=provenance,
    )
    stats = {
        "render_s": t_render,
        "synth_wait_s": t_wait,
        "synth_s": t_wait,  # the name `moc-sim bank build` prints: synthesis time not hidden by rendering
        "renders": renders,
        "train_views": n_train,
        "filters": len(bank),
        "workers": n_workers,
        "wall_s": time.perf_counter() - t_start,
    }
    return bank, plan, stats


def _advance(bar, done) -> None:
    """Advance the progress bar once per finished synthesis in ``done`` (its error is raised later, in
    plan order)."""
    if bar is not None:
        for _ in done:
            bar.advance()


__all__ = [
    "BandPlan",
    "BankPlan",
    "BankPlanConfig",
    "Landmark",
    "TrajectoryPoint",
    "altitude_bands",
    "band_sectors",
    "build_bank",
    "choose_landmarks",
    "look_at_pose",
    "nominal_trajectory",
    "plan_bank",
    "saliency_psr",
    "scene_rotation_deg",
    "terrain_levels",
    "trackable",
]
