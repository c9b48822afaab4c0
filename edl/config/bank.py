"""The scenario's ``[bank]`` table: how the pre-launch filter bank is planned (``edl.ground.plan``)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass

from edl.config._schema import check_dataclass_table
from edl.config.quantities import Altitude_m, Angle_deg, Count, Fraction, Pixels, bounded, quantity
from edl.errors import ScenarioError

NOMINAL_FLIGHTS = ("guided", "truth")
TUNE_METRICS = ("psr_height", "psr_height_loc")
BANK_COVERS = ("ellipse", "nominal")
"""What a campaign's one pre-launch bank is planned over (``edl.mission.run_campaign``, ``moc-sim campaign
--bank``): the campaign's landing ellipse or the nominal flight alone."""

_Px = bounded(Pixels, hi=512.0, why="the frame is 512 px")
_Few = bounded(Count, lo=1, hi=64, why="each costs filters (seconds of planning each, docs/bank_planning.md)")


@dataclass(frozen=True)
class BankPlanConfig:
    """The scenario's ``[bank]`` table (every key optional), validated once.

    Attributes:
        band_ratio: widest h_hi / h_lo of an altitude band (> 1); default 2^1.5 (each band also tries its
            square root, ...): measured on both scenarios, with the virtual camera bands of 2.83 hold the
            tracking bars with 21 / 17 filters where ratio 2 took 26 / 21 (ratio 4: 9 filters on
            mars-edl-terminal, but a 29-frame gap in the pitch-over; docs/bank_planning.md).
        landmarks_per_band: landmarks every pose of a band keeps in view (>= 1; the bars need 2).
        max_landmarks_per_band: a band may plan up to this many landmarks (>= landmarks_per_band) where the
            camera sweeps across the ground and landmarks must follow each other (:func:`choose_landmarks`).
        acquisition_landmarks: the first band (the descent's top, where navigation acquires from its
            widest prior) keeps at least this many landmarks in view (0: ``landmarks_per_band``). Why: the
            navigation filter confirms a fix whose predicted pixel is uncertain only with fixes of
            ``acquisition_min_landmarks`` (2) distinct landmarks in one frame (``guidance.nav``,
            "Acquisition": a lone fix cannot tell its landmark from a look-alike inside its gate). A bank
            of one landmark a band (the paper's: the landing site) needs a second one where navigation
            acquires; measured on seed-fast-descent (2 km prior, the site alone in every band): all 560
            fixes rejected as unconfirmed, the 2.1 km initial error kept to 20 m.
        patch_radius_px: radius of a landmark patch in the frame, px.
        patch_taper_px: width of the patch's cosine edge, px.
        n_scales: training altitudes per band (geometric across the band).
        angle_step_deg: spacing of the training rotations, deg.
        sector_deg: rotation sector width; 360 = one full-rotation filter per (landmark, band).
        angle_margin_deg: training rotations extend this far beyond each sector edge (the scheduler's
            attitude margin), deg.
        max_offset_px: validation frames put the landmark up to this far from the image centre, px.
        n_val: validation views per filter for the (α, β, γ) search.
        tune_levels: weight levels of the trade-off search (:func:`correlator.tuning.candidate_weights`).
        tune_metric: the search's objective (:func:`correlator.tuning.tune_tradeoff`): ``"psr_height"``
            (default; hit rate x PSR x peak height) or ``"psr_height_loc"`` (the same divided by the
            sub-pixel error's median / 0.5 px + p95 / 2 px, :func:`correlator.tuning.psr_height_loc_metric`;
            measured on real texture: docs/bank_planning.md; the planned banks still use the default).
        slm: filter SLM spec for :func:`correlator.slm.make_slm` (None = ideal, uncoded filters).
        min_altitude_m: lowest altitude the bank covers, m (also the end of the evaluated descent).
        edge_margin_px: a trackable landmark stays this far inside the frame over its band, px.
        grid_points: candidate grid points per side of the band's lowest footprint.
        search_factor: saliency search region radius / patch radius.
        band_margin: fractional band widening used to collect the band's poses (= the scheduler's).
        virtual_camera: train each filter north-up at its band's reference height h_ref (the band's
            geometric centre) and let the device warp every frame to that virtual camera (derotated by the
            hint's image rotation, scaled by h / h_ref: :mod:`correlator.warp`). One filter per (landmark,
            band) then serves any rotation, and a band can be wider than the filter's own scale tolerance.
            False: the frames go in as they come; rotations are covered by sectors, scale by the band.
        min_reference_altitude_m: with ``virtual_camera``, no band is trained whose reference height
            would fall below this: the band above serves down to ``min_altitude_m`` by zooming out.
            What sets it is the finest map's texel in camera pixels at the reference height. Measured on
            0.5 m-texel maps (four terrain levels): the 20-45 m band's best filters tuned to metric 7-13
            (3 cm/px: ~20 px a texel, little texture) and locked 9-15 % of its frames, while the band
            above served down to 20 m locked all of them, 0.6-0.8 px (2 cm) in 20-50 m. The mars-edl
            scenarios map the site at 0.125 m/texel (five levels) and set 30 m: a 28-55 m band (ref 39 m,
            ~3 px a texel) then locks every frame, 0.37 px median in 20-50 m (mars-edl-terminal).
        serve_below: with ``virtual_camera``, each band's filters also serve this fraction below the
            band (``serve_to_m = (1 - serve_below) h_lo``), where the frames zoom out into its virtual
            view, so the next band's landmarks are acquired while the old ones are still locked (measured
            on mars-edl: a fresh band's filters first detect ~6 % below its top, zoom 1.35, while the old
            band's locks hold at PSR 170 at zoom 0.67; without the overlap each band change left a
            3-frame gap).
        site_every_band: add the landing site to every band whose nominal poses do not keep it in view
            (an extra landmark, not counted as trackable): the guided flight converges on the site and
            pitches over differently from the nominal (truth-controller) flight the bank is planned on.
            Measured on mars-edl seed 2: the guided pitch-over at 1.8 km turned every landmark of the
            1.4-2.9 km band out of the frame for 7 s while the site stayed in view.
        nominal: the flight the bank is planned on, for a physics descent: ``"guided"`` (default) flies the
            scenario's own closed loop (``edl.harness.loop.Simulation``: the powered-descent guidance law and the
            attitude control on the true state), ``"truth"`` the truth-state descent controller of
            ``edl.truth.phases`` (no guidance law). Measured on
            mars-edl-terminal: the guidance law's minimum-fuel divert brakes on its tilt cone (34 deg at
            1.8 km) where the truth controller tilts 20 deg; a bank planned on the latter lost every landmark
            for 4.5 s there.
        max_filters: a plan needing more filters is refused (each costs its renders, tuning and SLM coding,
            docs/bank_planning.md "Planning time", and 4 MiB per 512² filter).
        ellipse_sigma_m: (along, cross) 1-σ of the delivery error at the scenario's initial state, m
            (``edl.harness.campaign.Dispersions.along_track_m`` / ``cross_track_m``); (0, 0), the default,
            plans on the nominal flight alone. Otherwise the planner also flies the closed loop from
            ``ellipse_points`` points on each of ``ellipse_rings`` rings of the ``ellipse_probability``
            ellipse (:func:`edl.ground.plan.ellipse_offsets`) and covers every pose of every flight
            (``edl.ground.plan``, item 1): the bank for the landing ellipse, not for one trajectory.
        ellipse_probability: probability mass of the covered ellipse (0.99: ``k = sqrt(-2 ln 0.01)
            = 3.035`` σ).
        ellipse_points: flights per ring (evenly spaced in angle, alternate rings offset half a step).
        ellipse_rings: rings at radii ``k i / ellipse_rings``, i = 1..rings.
        ellipse_pose_stride: every n-th camera pose of a dispersed flight is planned on (the nominal keeps
            all): the cost of the cover grows with the poses.
    """

    band_ratio: quantity("a band ratio h_hi / h_lo", "", 1.05, 100.0, lo_open=True) = 2.8284
    landmarks_per_band: _Few = 2
    max_landmarks_per_band: _Few = 4
    acquisition_landmarks: bounded(Count, lo=0, hi=64, why="each costs a filter") = 0
    patch_radius_px: _Px = 64.0
    patch_taper_px: _Px = 16.0
    n_scales: _Few = 6
    angle_step_deg: Angle_deg = 1.0
    sector_deg: Angle_deg = 20.0
    angle_margin_deg: Angle_deg = 2.0
    max_offset_px: _Px = 80.0
    n_val: bounded(Count, lo=1, hi=1000) = 6
    tune_levels: tuple[Fraction, ...] = (0.0, 1e-2, 1e-1, 1.0)
    tune_metric: str = "psr_height"
    slm: str | dict | None = "bipolar_real"
    min_altitude_m: Altitude_m = 20.0
    edge_margin_px: _Px = 40.0
    grid_points: Count = 7
    search_factor: quantity("a search factor", "patch radii", 1.2, 6.0) = 2.5
    band_margin: Fraction = 0.05
    virtual_camera: bool = True
    min_reference_altitude_m: bounded(Altitude_m, lo_open=False) = 40.0
    serve_below: Fraction = 0.3
    site_every_band: bool = True
    nominal: str = "guided"
    max_filters: bounded(Count, lo=1, hi=10_000) = 64
    ellipse_sigma_m: tuple[float, float] = (0.0, 0.0)
    ellipse_probability: quantity("a probability", "", 0.5, 0.99999) = 0.99
    ellipse_points: bounded(Count, lo=3, hi=64) = 8
    ellipse_rings: bounded(Count, lo=1, hi=8) = 2
    ellipse_pose_stride: bounded(Count, lo=1, hi=100) = 4

    def __post_init__(self) -> None:
        def bad(name, allowed):
            raise ScenarioError(f"[bank] {name} = {getattr(self, name)!r}: {allowed}")

        if not (math.isfinite(self.band_ratio) and self.band_ratio > 1.05):
            bad("band_ratio", "expected a ratio > 1.05 (h_hi / h_lo of a band), e.g. 2.6")
        for name, lo in (("landmarks_per_band", 1), ("n_scales", 1), ("n_val", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                bad(name, f"expected an integer >= {lo}")
        a = self.acquisition_landmarks
        if isinstance(a, bool) or not isinstance(a, int) or a < 0:
            bad("acquisition_landmarks", "expected an integer >= 0 (0: landmarks_per_band)")
        m = self.max_landmarks_per_band
        if isinstance(m, bool) or not isinstance(m, int) or m < self.landmarks_per_band:
            bad(
                "max_landmarks_per_band",
                f"expected an integer >= landmarks_per_band ({self.landmarks_per_band})",
            )
        if (
            isinstance(self.max_filters, bool)
            or not isinstance(self.max_filters, int)
            or self.max_filters < 1
        ):
            bad("max_filters", "expected a positive integer")
        if not isinstance(self.grid_points, int) or not 2 <= self.grid_points <= 32:
            bad("grid_points", "expected an integer in [2, 32]")
        if not (8.0 <= self.patch_radius_px <= 240.0):
            bad("patch_radius_px", "expected 8..240 px (the patch must fit a 512 px frame)")
        if not (0.0 <= self.patch_taper_px < self.patch_radius_px):
            bad("patch_taper_px", "expected 0 <= taper < patch_radius_px")
        if not (0.05 <= self.angle_step_deg <= 45.0):
            bad("angle_step_deg", "expected 0.05..45 deg")
        if not (0.0 <= self.angle_margin_deg <= 30.0):
            bad("angle_margin_deg", "expected 0..30 deg")
        if not (0.0 <= self.max_offset_px <= 200.0):
            bad("max_offset_px", "expected 0..200 px")
        if not (0.0 < self.sector_deg <= 360.0):
            bad("sector_deg", "expected a sector width in (0, 360] deg (360 = full rotation)")
        if abs(360.0 / self.sector_deg - round(360.0 / self.sector_deg)) > 1e-9:
            bad("sector_deg", "expected a width that divides 360 (e.g. 360, 180, 90, 45)")
        if not (math.isfinite(self.min_altitude_m) and self.min_altitude_m > 0):
            bad("min_altitude_m", "expected a positive altitude in m")
        if not (0.0 <= self.edge_margin_px < 200.0):
            bad("edge_margin_px", "expected 0 <= margin < 200 px")
        if not (1.2 <= self.search_factor <= 6.0):
            bad("search_factor", "expected 1.2..6 patch radii")
        if not (0.0 <= self.band_margin < 0.5):
            bad("band_margin", "expected a fraction in [0, 0.5)")
        if not isinstance(self.virtual_camera, bool):
            bad("virtual_camera", "expected true or false")
        if not isinstance(self.site_every_band, bool):
            bad("site_every_band", "expected true or false")
        if self.tune_metric not in TUNE_METRICS:
            bad("tune_metric", f"expected one of {list(TUNE_METRICS)}")
        if self.nominal not in NOMINAL_FLIGHTS:
            bad("nominal", f"expected one of {list(NOMINAL_FLIGHTS)}")
        if not (math.isfinite(self.min_reference_altitude_m) and self.min_reference_altitude_m >= 0):
            bad("min_reference_altitude_m", "expected an altitude >= 0 m (0: every band is trained)")
        if not (0.0 <= self.serve_below < 0.9):
            bad("serve_below", "expected a fraction in [0, 0.9)")
        try:
            es = tuple(float(x) for x in self.ellipse_sigma_m)
        except (TypeError, ValueError):
            es = ()
        if len(es) != 2 or not all(math.isfinite(x) and 0.0 <= x <= 50_000.0 for x in es):
            bad("ellipse_sigma_m", "expected [along, cross], two 1-sigma distances in [0, 50000] m")
        object.__setattr__(self, "ellipse_sigma_m", es)
        lv = sorted(float(x) for x in self.tune_levels)
        if not lv or lv[-1] != 1.0 or lv[0] < 0:
            bad("tune_levels", "expected non-negative levels whose largest is 1.0")
        object.__setattr__(self, "tune_levels", tuple(lv))

    @classmethod
    def from_dict(cls, d: Mapping | None) -> BankPlanConfig:
        """Validate a ``[bank]`` table; an unknown key or a wrong type is refused naming the key (and the known ones)."""
        d = check_dataclass_table("bank", cls, d or {})  # unknown keys, value types
        if "tune_levels" in d:
            d["tune_levels"] = tuple(d["tune_levels"])
        if "ellipse_sigma_m" in d and isinstance(d["ellipse_sigma_m"], list):
            d["ellipse_sigma_m"] = tuple(d["ellipse_sigma_m"])
        try:
            return cls(**d)
        except TypeError as exc:
            raise ScenarioError(f"[bank]: {exc}") from exc

    def to_dict(self) -> dict:
        out = asdict(self)
        out["tune_levels"] = list(self.tune_levels)
        out["ellipse_sigma_m"] = list(self.ellipse_sigma_m)
        return out
