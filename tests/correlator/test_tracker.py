"""correlator.tracker: the per-landmark state machine, gating, PSR covariance and hand-off.

Peaks are synthetic (the tracker only sees dx, dy, psr), so each test controls exactly which frames hit;
one test runs the real correlator on a moving texture to check the Peaks interface end to end.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from correlator.bank import FilterSpec
from correlator.errors import CorrelatorError
from correlator.schedule import FilterScheduler, NavHint
from correlator.tracker import (
    Tracker,
    TrackerConfig,
    TrackState,
    fit_psr_sigma_c,
    lock_coverage,
    psr_to_sigma_px,
)

FRAME = (512, 512)
REF = (255.5, 255.5)
PERIOD_NS = 50_000_000  # 20 Hz camera
L, A, C_, Lo = TrackState.LOCK, TrackState.ACQUIRE, TrackState.COAST, TrackState.LOST


def one_landmark():
    specs = [FilterSpec("a", (10.0, 20.0, 0.0), (1000.0, 4000.0), (0.0, 360.0), REF)]
    sch = FilterScheduler(specs, FRAME, frame_rate_hz=20)
    return specs, sch


def peaks_of(*cands):
    """Peaks of one frame for one scheduled filter with len(cands) candidates (k): (1, 1, k) arrays."""
    dx = np.array([[[u - REF[0] for u, _, _ in cands]]])
    dy = np.array([[[v - REF[1] for _, v, _ in cands]]])
    psr = np.array([[[p for _, _, p in cands]]])
    return SimpleNamespace(dx=dx, dy=dy, psr=psr)


HIT = (300.0, 200.0, 20.0)  # (u, v, psr): the landmark, static
MISS = (40.0, 470.0, 4.0)  # a clutter peak below the PSR threshold (7)


def run(pattern, cfg=None, hint_px=None, target=None):
    """Feed one frame per pattern entry (a candidate tuple or a list of them); return the FrameResults."""
    specs, sch = one_landmark()
    tr = Tracker(specs, FRAME, cfg or TrackerConfig())
    out = []
    for i, p in enumerate(pattern):
        hint = NavHint(i * PERIOD_NS, 2000.0, 0.0, hint_px)
        s = tr.schedule(sch, hint)
        assert s.indices == (0,)
        cands = p if isinstance(p, list) else [p]
        out.append(tr.update(hint, s, peaks_of(*cands)))
    return out, tr


def states(results, lid="a"):
    return [r.states.get(lid) for r in results]


# ---- state machine ---------------------------------------------------------------------------------------


def test_lock_after_m_of_n_sliding_window():
    cfg = TrackerConfig(lock_m=3, lock_n=5)
    res, _ = run([HIT, MISS, HIT, MISS, HIT], cfg)
    assert states(res) == [A, A, A, A, L]  # 3 hits within 5 attempts
    # H M M M H H H: at frame 6 the window (frames 2..6) holds only 2 hits -> still acquiring; a
    # cumulative count would have locked there. Frame 7's window (3..7) holds 3.
    res, _ = run([HIT, MISS, MISS, MISS, HIT, HIT, HIT], cfg)
    assert states(res) == [A, A, A, A, A, A, L]


def test_acquisition_dropped_after_n_consecutive_misses():
    res, _ = run([HIT] + [MISS] * 5, TrackerConfig(lock_m=3, lock_n=5))
    assert states(res) == [A, A, A, A, A, Lo]
    assert res[-1].events == (("a", A, Lo, "5 misses in acquisition"),)


def test_coast_on_miss_and_relock_on_hit():
    res, _ = run([HIT, HIT, HIT, MISS, HIT])
    assert states(res) == [A, A, L, C_, L]
    assert [len(r.fixes) for r in res] == [1, 1, 1, 0, 1]  # a coasting frame reports no fix
    assert res[4].events == (("a", C_, L, "reacquired"),)


def test_lost_after_coast_timeout():
    cfg = TrackerConfig(coast_timeout_ns=250_000_000)
    res, _ = run([HIT, HIT, HIT] + [MISS] * 8, cfg)
    # Last hit at frame 2 (t = 100 ms). LOST at the first frame with t - 100 ms > 250 ms: t = 400 ms
    # (frame 8); frames 3..7 coast.
    t_hit = 2 * PERIOD_NS
    first_lost = next(i for i in range(20) if i * PERIOD_NS - t_hit > cfg.coast_timeout_ns)
    assert first_lost == 8
    assert states(res) == [A, A, L] + [C_] * (first_lost - 3) + [Lo] * (11 - first_lost)
    assert res[first_lost].events == (("a", C_, Lo, "timeout"),)


def test_gating_rejects_far_outlier_on_cv_prediction():
    # Landmark moving at +40 px/s in u (2 px per frame); no nav pixel prediction, so the gate uses the
    # CV Kalman prediction. After 10 frames of lock, a PSR-50 peak 60 px away must be rejected (the
    # innovation covariance is ~1 px^2: d^2 ~ 3600 >> 13.8), while a weaker true peak in the same frame
    # (k = 2 candidates) is accepted.
    def truth(i):
        return (200.0 + 2.0 * i, 300.0)

    pat = [(*truth(i), 20.0) for i in range(10)]
    outlier = lambda i: (truth(i)[0] + 60.0, truth(i)[1], 50.0)  # noqa: E731
    pat.append([outlier(10)])  # only the outlier: rejected -> miss -> COAST
    pat.append([outlier(11), (*truth(11), 12.0)])  # outlier + true peak: the gated true one wins
    res, tr = run(pat)
    assert states(res)[9] == L and states(res)[10] == C_ and res[10].fixes == ()
    assert states(res)[11] == L
    (fix,) = res[11].fixes
    assert (fix.u, fix.v, fix.psr) == (truth(11)[0], truth(11)[1], 12.0)
    # The CV model learned the image velocity: 40 px/s within 2 px/s (noise-free hits, q = 400 px^2/s^3).
    assert tr.tracks["a"].x[2] == pytest.approx(40.0, abs=2.0) and abs(tr.tracks["a"].x[3]) < 2.0


def test_nav_hint_gates_the_first_detection():
    # Navigation predicts the landmark at (300, 200) with sigma 5 px: a PSR-30 peak 40 px off is refused
    # (d^2 = 1600 / (25 + 0.11) = 64 > 13.8) even with no track; a peak 4 px off is accepted.
    res, _ = run([(340.0, 200.0, 30.0), (303.0, 202.0, 30.0)], hint_px={"a": (300.0, 200.0)})
    assert res[0].states == {} and res[0].fixes == ()
    assert states(res)[1] == A and len(res[1].fixes) == 1


def test_a_locked_track_gates_with_its_own_prediction_when_tighter_than_the_hint():
    # Navigation predicts the landmark with sigma 20 px (its whole position uncertainty: 3 m at 300 m):
    # the hint's gate is sqrt(13.8) * 20 = 74 px. A locked track knows the landmark to ~1 px, so a PSR-50
    # look-alike 50 px off must not replace a PSR-12 true peak, and alone it is a miss (COAST), not a fix
    # 50 px off (measured in the descent evaluation's tiny case before this rule: two such LOCK fixes 70 px
    # off in 31). While acquiring (not yet confirmed) the hint still gates.
    specs, sch = one_landmark()
    tr = Tracker(specs, FRAME, TrackerConfig())
    true, decoy = (300.0, 200.0), (350.0, 200.0)
    frames = [[(*true, 20.0)]] * 6 + [[(*decoy, 50.0), (*true, 12.0)], [(*decoy, 50.0)]]
    res = []
    for i, cands in enumerate(frames):
        hint = NavHint(i * PERIOD_NS, 2000.0, 0.0, {"a": true}, sigma_px=20.0)
        res.append(tr.update(hint, tr.schedule(sch, hint), peaks_of(*cands)))
    assert states(res)[5] == L
    (fix,) = res[6].fixes
    assert (fix.u, fix.v, fix.psr) == (*true, 12.0)
    assert states(res)[7] == C_ and res[7].fixes == ()
    # a fresh (acquiring) track: the decoy lies inside the hint's 74 px gate and is taken (PSR 50 > 12)
    tr2 = Tracker(specs, FRAME, TrackerConfig())
    hint = NavHint(0, 2000.0, 0.0, {"a": true}, sigma_px=20.0)
    (f2,) = tr2.update(hint, tr2.schedule(sch, hint), peaks_of((*decoy, 50.0), (*true, 12.0))).fixes
    assert (f2.u, f2.v) == decoy


def test_fix_record_and_psr_covariance():
    res, _ = run([HIT, HIT, (301.0, 199.0, 40.0)], TrackerConfig(psr_sigma_c=10.0))
    f = res[2].fixes[0]
    assert f.landmark_id == "a" and f.filter_index == 0 and f.t_ns == 2 * PERIOD_NS and f.state is L
    assert (f.u, f.v) == (301.0, 199.0) and (f.dx, f.dy) == (301.0 - REF[0], 199.0 - REF[1])
    assert f.r_LN_N == (10.0, 20.0, 0.0)
    # sigma = c / PSR = 10 / 40 = 0.25 px -> variance 0.0625 px^2 on the diagonal, no correlation.
    assert f.cov == ((0.0625, 0.0), (0.0, 0.0625))
    assert res[0].fixes[0].cov[0][0] == pytest.approx((10.0 / 20.0) ** 2)


def test_psr_sigma_mapping_and_clipping():
    assert psr_to_sigma_px(10.0, c=10.0) == 1.0
    assert psr_to_sigma_px(500.0) == 0.1  # clipped at sigma_min (the default c = 50: 0.1 at PSR 500)
    assert psr_to_sigma_px(100.0) == TrackerConfig().psr_sigma_c / 100.0  # one default for both
    assert psr_to_sigma_px(1.0) == 5.0  # clipped at sigma_max
    assert psr_to_sigma_px(0.0) == 5.0 and psr_to_sigma_px(-3.0) == 5.0
    np.testing.assert_allclose(psr_to_sigma_px(np.array([8.0, 20.0]), c=4.0), [0.5, 0.2])


def test_fit_psr_sigma_c_recovers_constant():
    # Errors drawn with sigma = c/PSR, c = 6 px; the MLE c_hat^2 is a mean of N chi^2_2/2 draws, relative
    # std of c_hat = 1/(2 sqrt(N)) = 0.56 % for N = 8000: 4 sigma is 2.3 %.
    rng = np.random.default_rng(7)
    psr = rng.uniform(6, 60, 8000)
    err = rng.standard_normal((8000, 2)) * (6.0 / psr)[:, None]
    assert fit_psr_sigma_c(psr, err) == pytest.approx(6.0, rel=0.023)
    with pytest.raises(CorrelatorError, match="fit_psr_sigma_c"):
        fit_psr_sigma_c([1.0, 2.0], np.zeros((3, 2)))


def test_update_input_errors():
    specs, sch = one_landmark()
    tr = Tracker(specs, FRAME)
    h0 = NavHint(0, 2000.0)
    s0 = tr.schedule(sch, h0)
    with pytest.raises(CorrelatorError, match="does not match the 1 scheduled"):
        tr.update(h0, s0, SimpleNamespace(dx=np.zeros((1, 2)), dy=np.zeros((1, 2)), psr=np.zeros((1, 2))))
    tr.update(h0, s0, peaks_of(HIT))
    with pytest.raises(CorrelatorError, match="advance in time"):
        tr.update(h0, s0, peaks_of(HIT))
    with pytest.raises(CorrelatorError, match="Schedule made for"):
        tr.update(NavHint(PERIOD_NS, 2000.0), s0, peaks_of(HIT))
    with pytest.raises(CorrelatorError, match="lock_m"):
        TrackerConfig(lock_m=6, lock_n=5)


# ---- hand-off --------------------------------------------------------------------------------------------

F_PX = 256.0 / math.tan(math.radians(15.0))  # 512 px over a 30 deg field of view (the paper's Table 1)
OMEGA_DEG_S = 36.0  # spin about the boresight


def pixel(r_ground, h, t):
    """Pinhole nadir camera at altitude h over the origin, rotated by the spin angle: (u, v) px."""
    th = math.radians(OMEGA_DEG_S * t)
    x, y = r_ground
    k = F_PX / h
    return (
        REF[0] + k * (math.cos(th) * x - math.sin(th) * y),
        REF[1] + k * (math.sin(th) * x + math.cos(th) * y),
    )


def edge(uv):
    return min(uv[0], 511 - uv[0], uv[1], 511 - uv[1])


def test_spiralling_pair_hands_off_with_overlap_and_no_gap():
    # Descent 5000 -> 500 m at 100 m/s, 20 Hz, spinning at 36 deg/s. Landmark A (400 m from nadir, band
    # 1000-6000 m) spirals out of the frame around 1.5-1.7 km; B (50 m from nadir, band 300-2500 m) stays
    # inside. Peaks: PSR 20-25 with sigma = c/PSR noise where the landmark is in the frame and in its
    # band, sub-threshold clutter (PSR 2-5) elsewhere. Navigation predicts pixels with 2 px noise.
    rng = np.random.default_rng(11)
    ground = {"A": (400.0, 0.0), "B": (0.0, 50.0)}
    specs = [
        FilterSpec("A", (400.0, 0.0, 0.0), (1000.0, 6000.0), (0.0, 360.0), REF),
        FilterSpec("B", (0.0, 50.0, 0.0), (300.0, 2500.0), (0.0, 360.0), REF),
    ]
    sch = FilterScheduler(specs, FRAME, frame_rate_hz=20, edge_margin_px=8.0)
    # this synthetic scene's peaks: sigma = c / PSR with c = 10 px (0.4-0.5 px at PSR 20-25), and the tracker
    # calibrated to them (the default c = 50 is the mars-edl bank's calibration)
    cfg = TrackerConfig(psr_sigma_c=10.0)
    tr = Tracker(specs, FRAME, cfg)
    results, truths, scheds = [], [], []
    for i in range(int(45.0 * 20) + 1):
        t = i / 20.0
        h = 5000.0 - 100.0 * t
        truth = {k: pixel(g, h, t) for k, g in ground.items()}
        nav = {k: (u + rng.normal(0, 2.0), v + rng.normal(0, 2.0)) for k, (u, v) in truth.items()}
        hint = NavHint(i * PERIOD_NS, h, (OMEGA_DEG_S * t) % 360.0, nav, sigma_px=5.0)
        s = tr.schedule(sch, hint)
        dx, dy, psr = [], [], []
        for fi in s.indices:
            sp = specs[fi]
            uv = truth[sp.landmark_id]
            if edge(uv) >= 0 and sp.in_band(h):
                p = rng.uniform(20, 25)
                sig = cfg.psr_sigma_c / p
                dx.append(uv[0] - REF[0] + rng.normal(0, sig))
                dy.append(uv[1] - REF[1] + rng.normal(0, sig))
            else:
                p = rng.uniform(2, 5)
                dx.append(rng.uniform(-256, 256))
                dy.append(rng.uniform(-256, 256))
            psr.append(p)
        results.append(
            tr.update(hint, s, SimpleNamespace(dx=np.array([dx]), dy=np.array([dy]), psr=np.array([psr])))
        )
        truths.append(truth)
        scheds.append(s)

    cov = lock_coverage(results)
    assert cov["gaps"] == [] and cov["fraction"] == 1.0
    assert cov["frames"] == len(results) - 2  # A locks at frame 2 (3 of 5) and some lock holds to the end
    (handoff,) = cov["handoffs"]
    assert handoff[:2] == ("A", "B")

    # Independent expectation from the geometry: acquisition is requested after the first frame k in which
    # A lies within handoff_margin of the edge; B is scheduled from k+1 and locks at k+3 (3 of 5 hits).
    # A's lock ends when navigation predicts it within the scheduler's 8 px edge margin (frame e): the
    # overlap is e - (k + 3) frames. +-1 frame: nav noise (2 px) vs A's motion of ~8-11 px per frame.
    k = next(i for i, tru in enumerate(truths) if edge(tru["A"]) <= cfg.handoff_margin_px)
    e = next(i for i, tru in enumerate(truths) if edge(tru["A"]) < 8.0)
    b_lock = next(i for i, r in enumerate(results) if r.states.get("B") is L)
    assert abs(b_lock - (k + 3)) <= 1
    assert abs(handoff[2] - (e - (k + 3))) <= 2
    assert handoff[2] >= 20  # a real overlap: >= 1 s with both landmarks locked
    assert "B" not in {lid for s in scheds[:k] for lid in s.landmark_ids}  # not acquired before needed
    a_lost = next(ev for r in results for ev in r.events if ev[0] == "A" and ev[2] is Lo)
    assert a_lost[3] == "left_frame"
    assert results[-1].states == {"A": Lo, "B": L}
    # Every fix lies within 5 sigma of the truth (the gate admitted no clutter).
    for r, tru in zip(results, truths, strict=True):
        for f in r.fixes:
            err = math.hypot(f.u - tru[f.landmark_id][0], f.v - tru[f.landmark_id][1])
            assert err <= 5 * math.sqrt(f.cov[0][0]) * math.sqrt(2)


def test_real_correlator_peaks_drive_the_tracker():
    # End to end on the real correlator: a 64x64 texture drifting +1 px/frame in u; the filter is the
    # texture's OT-MACH filter, reference pixel at the image centre. Lock at frame 2 (3 of 5), and every
    # fix within 0.3 px of the truth (integer circular shifts; sub-pixel bias of the windowed frame).
    from scipy import ndimage

    import correlator
    from correlator.bank import synthesize_bank

    rng = np.random.default_rng(3)
    img = ndimage.gaussian_filter(rng.standard_normal((64, 64)), 2.0).astype(np.float32)
    ref = (31.5, 31.5)
    spec = FilterSpec("t", (0.0, 0.0, 0.0), (100.0, 200.0), (0.0, 360.0), ref)
    bank = synthesize_bank([(spec, img[None])], tune=False, tradeoff=(0.3, 0.05, 0.8))
    sch = FilterScheduler(bank, (64, 64), frame_rate_hz=20)
    tr = Tracker(bank, (64, 64), TrackerConfig(handoff_margin_px=8.0))
    for i in range(8):
        frame = np.roll(img, shift=i, axis=1)
        hint = NavHint(i * PERIOD_NS, 150.0)
        s = tr.schedule(sch, hint)
        pk = correlator.match(frame[None], bank.coded[list(s.indices)])
        r = tr.update(hint, s, pk)
        (fix,) = r.fixes
        assert abs(fix.u - (ref[0] + i)) < 0.3 and abs(fix.v - ref[1]) < 0.3
        assert r.states["t"] is (L if i >= 2 else A)


def test_out_of_band_drops_the_track():
    # Band 1000-4000 m, band_margin 0.05: below 950 m the landmark can no longer be seen by any filter.
    specs, sch = one_landmark()
    tr = Tracker(specs, FRAME)
    alts = [2000.0, 1500.0, 1000.0, 960.0, 940.0]
    out = []
    for i, h in enumerate(alts):
        hint = NavHint(i * PERIOD_NS, h)
        s = tr.schedule(sch, hint)
        pk = (
            peaks_of(HIT)
            if s.indices
            else SimpleNamespace(dx=np.zeros((1, 0)), dy=np.zeros((1, 0)), psr=np.zeros((1, 0)))
        )
        out.append(tr.update(hint, s, pk))
    assert states(out) == [A, A, L, L, Lo]
    assert out[-1].events == (("a", L, C_, "not scheduled"), ("a", C_, Lo, "out_of_band"))


# ---- attitude-aided prediction ---------------------------------------------------------------------------


def _rot(axis, deg):
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R = np.eye(3)
    R[i, i] = R[j, j] = c
    R[i, j], R[j, i] = -s, s
    return R


F_PX = 256.0 / math.tan(math.radians(15.0))  # the 30-degree, 512-px camera


def _high_landmark():
    specs = [FilterSpec("a", (0.0, 0.0, 0.0), (1000.0, 10000.0), (0.0, 360.0), REF)]
    return specs, FilterScheduler(specs, FRAME, frame_rate_hz=20)


def _look_at(b):
    """Camera axes looking along unit ``b`` (x_C horizontal, y_C up in the image)."""
    z = -np.asarray(b, dtype=float) / np.linalg.norm(b)
    x = np.cross([0.0, 0.0, 1.0], z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


def _pixel(p_N, r_N, R_NC):
    """Pinhole projection in the MuJoCo/OpenGL camera (pixel-corner coordinates), independent of the tracker."""
    d = (np.asarray(p_N) - r_N) @ R_NC
    return np.array([256.0 + F_PX * d[0] / -d[2], 256.0 - F_PX * d[1] / -d[2]])


def test_rotation_aided_prediction_is_the_exact_pure_rotation_homography():
    # A camera that only rotates (same position): the landmark's pixel in the second frame follows from
    # the first by the infinite homography, whatever the depth; the tracker's prediction must match the
    # independent projection to numerical precision (and its zero initial velocity must not move it).
    specs, sch = _high_landmark()
    tr = Tracker(specs, FRAME)
    r = np.array([0.0, 0.0, 8000.0])
    p = np.array([900.0, -1400.0, 35.0])
    R1 = _look_at(p - r) @ _rot(0, 3.0) @ _rot(1, -2.0)
    R2 = R1 @ _rot(0, 4.0) @ _rot(2, 7.0) @ _rot(1, 2.5)
    u1, u2 = _pixel(p, r, R1), _pixel(p, r, R2)
    assert np.hypot(*(u2 - u1)) > 60  # a large image motion for one frame
    h1 = NavHint(0, 8000.0, camera_R_NC=R1, focal_px=F_PX)
    tr.update(h1, tr.schedule(sch, h1), peaks_of((u1[0], u1[1], 200.0)))
    h2 = NavHint(PERIOD_NS, 8000.0, camera_R_NC=R2, focal_px=F_PX)
    np.testing.assert_allclose(tr.predict_px(h2.t_ns, h2)["a"], u2, atol=1e-6)
    np.testing.assert_allclose(tr.predict_px(h2.t_ns)["a"], u1, atol=1e-9)  # without attitude: CV only


def test_swinging_camera_stays_locked_only_with_the_attitude_aid():
    # The parachute phase of mars-edl: the camera cones +-10 deg at 0.7 Hz, 45 deg off nadir, 8 km up,
    # 10 Hz frames; the correlator finds the landmark in every frame (0.3 px noise, PSR 100). The CV
    # model alone loses it on the first reversals (~40 px/frame with a 1-px covariance: gated out);
    # with the hint's attitude the prediction is exact up to the slow translation and it locks for good.
    rng = np.random.default_rng(7)
    p = np.array([8000.0 * math.tan(math.radians(45.0)), 0.0, 0.0])
    period = 100_000_000
    for aided in (False, True):
        specs, sch = _high_landmark()
        tr = Tracker(specs, FRAME)
        n_lock, n = 0, 40
        for i in range(n):
            t = i * period * 1e-9
            r = np.array([3.0 * t, 0.0, 8000.0 - 90.0 * t])
            R = (
                _look_at(p - np.array([0.0, 0.0, 8000.0]))
                @ _rot(0, 10.0 * math.sin(2 * math.pi * 0.7 * t))
                @ _rot(1, 10.0 * math.cos(2 * math.pi * 0.7 * t))
            )
            uv = _pixel(p, r, R) + 0.3 * rng.standard_normal(2)
            assert 0 < uv[0] < 512 and 0 < uv[1] < 512
            kw = {"camera_R_NC": R, "focal_px": F_PX} if aided else {}
            h = NavHint(i * period, float(r[2]), **kw)
            s = tr.schedule(sch, h)  # the CV prediction may leave the frame: then nothing is scheduled
            pk = peaks_of((uv[0], uv[1], 100.0)) if len(s) else SimpleNamespace(dx=[], dy=[], psr=[])
            res = tr.update(h, s, pk)
            n_lock += res.states.get("a") is TrackState.LOCK
        if aided:
            assert n_lock == n - 2  # locked from the third frame (M = 3 of N = 5) to the end
        else:
            assert n_lock < n // 2


def test_hint_attitude_is_validated():
    with pytest.raises(CorrelatorError, match="go together"):
        NavHint(0, 100.0, camera_R_NC=np.eye(3))
    with pytest.raises(CorrelatorError, match="not a rotation"):
        NavHint(0, 100.0, camera_R_NC=2 * np.eye(3), focal_px=F_PX)
    with pytest.raises(CorrelatorError, match="3x3"):
        NavHint(0, 100.0, camera_R_NC=np.eye(4), focal_px=F_PX)
    with pytest.raises(CorrelatorError, match="focal"):
        NavHint(0, 100.0, camera_R_NC=np.eye(3), focal_px=-1.0)
