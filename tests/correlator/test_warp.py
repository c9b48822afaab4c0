"""The virtual camera (correlator.warp) and the device's use of it: derotation and zoom from the hint.

Bounds and why:
- the warp is the exact inverse of the views' rotation + scale homography (an independent construction in
  correlator.views): matrices agree to 1e-12;
- image level: a reference rotated by 50 deg and enlarged 1.25x (correlator.views), then warped back, equals
  the reference low-passed by a 0.5 px Gaussian (what two bilinear resamplings and the anti-alias leave of
  its pixel-scale texture; measured 6.0 %, 20 % against the unfiltered reference) to < 8 % mean abs error
  of its spread over the central disk; unwarped it differs by ~100 % (a wrong sign or centre fails);
- device: a north-up filter trained at 1000 m locates the landmark in frames rotated 70 deg and taken at
  1300 m to < 0.5 px in frame coordinates (the issue's median bar), with the fix's sigma scaled by
  1 / zoom; the same filter without the virtual camera does not find it within 3 px;
- backends (OpenCV for float32 CPU frames, kornia otherwise) on a real 512² photograph: each other within
  2e-4 px x the largest pixel step (kornia's float32 normalised grid); an integer shift is np.roll and a
  quarter turn np.rot90 (1e-6 OpenCV); both equal an independent blur + scipy map_coordinates of the
  inverse map within 5e-5.
"""

import math

import numpy as np
import pytest
import torch
from scipy.ndimage import gaussian_filter

from correlator.bank import FilterSpec, synthesize_bank
from correlator.device import DeviceConfig, MocDevice
from correlator.errors import CorrelatorError
from correlator.schedule import NavHint
from correlator.synthetic import mars_scene
from correlator.tracker import psr_to_sigma_px
from correlator.views import make_views, training_views, view_homographies
from correlator.warp import (
    FrameWarp,
    PointedWarp,
    antialias_sigma,
    hint_warp,
    north_up_pointing,
    pointed_warp,
    warp_frames,
)

C128 = (63.5, 63.5)  # array-index centre of a 128 px frame (the principal point)


@pytest.mark.parametrize("angle,scale", [(50.0, 1.25), (-130.0, 0.8), (0.0, 1.0), (10.0, 2.0)])
def test_warp_inverts_the_views_rotation_and_scale(angle, scale):
    hom = view_homographies(128, 128, [angle], [scale], [0.0], [0.0], [(0.0, 0.0)], center=C128)[0]
    w = FrameWarp(1.0 / scale, angle, C128)
    M = np.vstack([w.matrix(), [0, 0, 1.0]])
    np.testing.assert_allclose(M @ hom, np.eye(3), atol=1e-12)
    uv = np.array([[3.0, 100.0], [63.5, 63.5], [120.0, 7.5]])
    np.testing.assert_allclose(w.to_frame(w.to_virtual(uv)), uv, atol=1e-12)
    np.testing.assert_allclose(w.to_virtual([C128])[0], C128, atol=1e-12)  # the principal point is fixed


def test_an_anchored_warp_centres_its_anchor_and_inverts_exactly():
    anchor = (100.0, 30.0)
    w = FrameWarp(1.3, 40.0, C128, anchor)
    np.testing.assert_allclose(w.to_virtual([anchor])[0], C128, atol=1e-12)  # the anchor maps to the centre
    uv = np.array([[3.0, 100.0], [63.5, 63.5], [120.0, 7.5]])
    np.testing.assert_allclose(w.to_frame(w.to_virtual(uv)), uv, atol=1e-12)
    M = w.matrix()  # the matrix kornia applies is the same map
    np.testing.assert_allclose(uv @ M[:, :2].T + M[:, 2], w.to_virtual(uv), atol=1e-12)
    # image level: a Gaussian blob at the anchor lands on the centre of the virtual frame
    yy, xx = np.mgrid[0:128, 0:128].astype(np.float64)
    blob = np.exp(-0.5 * ((xx - anchor[0]) ** 2 + (yy - anchor[1]) ** 2) / 3.0**2)
    v = warp_frames(torch.from_numpy(blob.astype(np.float32)), w)[0].numpy().astype(np.float64)
    v = np.where(v > 0.05 * v.max(), v, 0.0)  # the blob (outside the frame is the frame's small mean)
    cx, cy = (v * xx).sum() / v.sum(), (v * yy).sum() / v.sum()
    assert math.hypot(cx - C128[0], cy - C128[1]) < 0.05, (cx, cy)
    assert FrameWarp(1.0, 0.0, C128, C128).is_identity and not FrameWarp(1.0, 0.0, C128, anchor).is_identity
    with pytest.raises(CorrelatorError, match="anchor"):
        FrameWarp(1.0, 0.0, C128, (float("nan"), 3.0))


def test_warped_view_is_the_reference_again_and_outside_is_the_mean():
    ref = mars_scene(256, seed=3)
    c = (127.5, 127.5)
    view = make_views(ref, [50.0], [1.25], center=c).images[0]
    back = warp_frames(view, FrameWarp(1.0 / 1.25, 50.0, c))[0].numpy()
    yy, xx = np.mgrid[0:256, 0:256]
    disk = np.hypot(xx - c[0], yy - c[1]) < 80
    spread = ref[disk].std()
    err = np.abs(back - gaussian_filter(ref, 0.5))[disk].mean() / spread
    raw = np.abs(view.numpy() - ref)[disk].mean() / spread
    assert err < 0.08 and raw > 0.5, (err, raw)
    # zoom 0.5: the frame shrinks into the centre; the rest is the frame's mean (no artificial edge)
    small = warp_frames(torch.from_numpy(ref), FrameWarp(0.5, 0.0, c))[0].numpy()
    assert np.allclose(small[:20, :20], ref.mean(), atol=1e-5)
    assert antialias_sigma(0.5) == pytest.approx(0.5 * math.sqrt(3.0)) and antialias_sigma(1.2) == 0.0
    # the identity warp leaves the frame bit-identical
    x = torch.from_numpy(ref)
    assert torch.equal(warp_frames(x, FrameWarp(1.0, 360.0, c))[0], x)


def test_bad_warps_are_refused():
    with pytest.raises(CorrelatorError, match="zoom"):
        FrameWarp(0.0, 0.0, C128)
    with pytest.raises(CorrelatorError, match="rotation"):
        FrameWarp(1.0, float("nan"), C128)
    with pytest.raises(CorrelatorError, match="above the landmark"):
        hint_warp(10.0, 0.0, ref_altitude_m=100.0, derotate=True, landmark_height_m=20.0, center=C128)
    with pytest.raises(CorrelatorError, match="ref_altitude_m"):
        FilterSpec("lm", (0, 0, 0), (1, 2), ref_altitude_m=-5.0)


def _bank(virtual: bool):
    ref = mars_scene(128, seed=4)
    views = training_views(ref, np.linspace(-4, 4, 5), [0.97, 1.0, 1.03], center=C128)
    spec = FilterSpec(
        "lm", (0.0, 0.0, 0.0), (500.0, 2000.0), (-4.0, 4.0) if virtual else (0.0, 360.0), (64.0, 64.0),
        ref_altitude_m=1000.0 if virtual else None, derotate=virtual,
    )  # fmt: skip
    return ref, synthesize_bank(
        [(spec, views.images)], tune=False, tradeoff=(1.0, 0.1, 0.0), slm="bipolar_real"
    )


def test_device_derotates_and_zooms_with_the_hint_and_maps_fixes_back():
    ref, bank = _bank(True)
    _, plain_bank = _bank(False)
    dev = MocDevice(bank, config=DeviceConfig(frame_rate_hz=500.0))
    plain = MocDevice(plain_bank, config=DeviceConfig(frame_rate_hz=500.0))
    errs, plain_errs = [], []
    for i in range(6):
        rot, h = 70.0 + 3.0 * i, 1300.0
        shift = (6.0 - 1.5 * i, -4.0 + i)
        # the scene rotated by rot and seen from h (scale h_ref / h), landmark shifted in the frame
        frame = make_views(ref, [rot], [1000.0 / h], shift_px=[shift], center=C128).images[0].numpy()
        truth = (64.0 + shift[0], 64.0 + shift[1])  # pixel-corner coordinates (ref_px = (64, 64))
        hint = NavHint(t_ns=i * 2_000_000, altitude_m=h, rotation_deg=rot)
        r = dev.process(frame, hint)
        (f,) = r.fixes
        errs.append(math.hypot(f.u - truth[0], f.v - truth[1]))
        # sigma in frame px = the PSR's sigma in virtual px / zoom (zoom 1.3: the frame px are coarser...)
        assert f.cov[0][0] == pytest.approx((psr_to_sigma_px(f.psr) / 1.3) ** 2, rel=1e-9)
        rp = plain.process(frame, hint)
        plain_errs += [math.hypot(g.u - truth[0], g.v - truth[1]) for g in rp.fixes]
    assert max(errs) < 0.5, errs
    assert not any(e < 3.0 for e in plain_errs), plain_errs


def test_the_zoom_bracket_recovers_a_height_error_of_the_hint():
    """A hint 6 % low in height (the closed loop's nav is 0.4-1 m off at 20 m) zooms the frame 6 % off the
    filter's scale: the peak of the mis-scaled patch moves (measured 0.30-0.39 px here, 0.6-0.9 px at
    20-60 m over the mars-edl site). With DeviceConfig.zoom_sigma_m the device correlates at z e^{±δ}
    and at the PSR parabola's vertex: back to the exact-height error (0.04-0.07 px measured; bound
    0.15 px), for 4 correlations per filter within the frame's budget, none when δ < zoom_bracket_min."""
    ref, bank = _bank(True)
    out = {}
    for sigma in (0.0, 52.0):  # 52 m at 1300 m: δ = 4 %
        dev = MocDevice(bank, config=DeviceConfig(frame_rate_hz=100.0, zoom_sigma_m=sigma))
        errs = []
        for i in range(6):
            rot, h = 70.0 + 3.0 * i, 1300.0
            shift = (6.0 - 1.5 * i, -4.0 + i)
            frame = make_views(ref, [rot], [1000.0 / h], shift_px=[shift], center=C128).images[0].numpy()
            truth = (64.0 + shift[0], 64.0 + shift[1])
            hint = NavHint(t_ns=i * 10_000_000, altitude_m=0.94 * h, rotation_deg=rot)
            (f,) = dev.process(frame, hint).fixes
            errs.append(math.hypot(f.u - truth[0], f.v - truth[1]))
        out[sigma] = (np.median(errs), max(errs), dev.filters_run)
    assert out[0.0][0] > 0.25 and out[0.0][2] == 6
    assert out[52.0][1] < 0.15 and out[52.0][2] == 24
    # below the minimum bracket no extra correlation: 1 m at 1300 m is 0.08 %
    dev = MocDevice(bank, config=DeviceConfig(frame_rate_hz=100.0, zoom_sigma_m=1.0))
    frame = make_views(ref, [0.0], [1000.0 / 1300.0], center=C128).images[0].numpy()
    dev.process(frame, NavHint(t_ns=0, altitude_m=1300.0))
    assert dev.filters_run == 1
    with pytest.raises(CorrelatorError, match="zoom_sigma_m"):
        DeviceConfig(zoom_sigma_m=-1.0)


def test_a_virtual_filter_off_the_principal_point_is_refused():
    ref = mars_scene(128, seed=4)
    spec = FilterSpec(
        "lm", (0, 0, 0), (500, 2000), (-4, 4), (63.5, 63.5), ref_altitude_m=1000.0, derotate=True
    )
    bank = synthesize_bank([(spec, ref[None])], tune=False, tradeoff=(1.0, 0.1, 0.0), slm=None)
    with pytest.raises(CorrelatorError, match="principal point"):
        MocDevice(bank)


def test_the_virtual_camera_points_at_the_predicted_landmark():
    """At zoom 1.3 the virtual view keeps only the frame's central 1/1.3, and a landmark r px off-centre
    sits 1.3 r off-centre there, its patch cut by the virtual frame's edge: unanchored, the PSR falls from
    ~200 (landmark near the centre) to 69 at 45 px off-centre (measured). Anchored on the hint's predicted
    pixel (1.8 px off the truth here), the view is centred on the landmark as the training views are: PSR
    >= 0.85 x the centred one at every offset (measured 212-248), fixes within 0.2 px either way."""
    ref, bank = _bank(True)
    psr = {False: [], True: []}
    for shift in [(6.0, -4.0), (20.0, -15.0), (30.0, -25.0), (35.0, 30.0), (-40.0, 20.0)]:
        rot, h = 70.0, 1300.0
        frame = make_views(ref, [rot], [1000.0 / h], shift_px=[shift], center=C128).images[0].numpy()
        truth = (64.0 + shift[0], 64.0 + shift[1])
        for pointed in (False, True):
            pred = {"lm": (truth[0] + 1.5, truth[1] - 1.0)} if pointed else None
            dev = MocDevice(bank, config=DeviceConfig(frame_rate_hz=500.0))
            hint = NavHint(t_ns=0, altitude_m=h, rotation_deg=rot, predicted_px=pred, sigma_px=5.0)
            (f,) = dev.process(frame, hint).fixes
            assert math.hypot(f.u - truth[0], f.v - truth[1]) < 0.2, (shift, pointed, f)
            psr[pointed].append(f.psr)
    assert min(psr[True]) >= 0.85 * psr[True][0], psr
    assert psr[False][-1] < 0.5 * psr[False][0] and min(psr[True]) > 2.0 * psr[False][-1], psr


def _rot(axis: str, deg: float) -> np.ndarray:
    c, s_ = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    if axis == "x":
        return np.array([[1.0, 0.0, 0.0], [0.0, c, -s_], [0.0, s_, c]])
    if axis == "y":
        return np.array([[c, 0.0, s_], [0.0, 1.0, 0.0], [-s_, 0.0, c]])
    return np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])


def _scene_rotation(R_NC) -> float:
    """North's image angle of a camera (edl.ground.plan.scene_rotation_deg, restated: correlator tests do not
    import edl)."""
    R = np.asarray(R_NC)
    return -math.degrees(math.atan2(R[1, 0], R[1, 1]))


F128 = 150.0  # a 128 px frame's focal length for the pointing tests, px (46 deg field of view)


def test_a_pointed_warp_centres_its_anchor_and_a_centred_one_is_the_similarity():
    R_NC = _rot("z", 35.0) @ _rot("x", 12.0) @ _rot("y", -5.0)
    anchor = (100.0, 30.0)
    w = pointed_warp(1.3, R_NC, F128, C128, anchor)
    np.testing.assert_allclose(w.to_virtual([anchor])[0], C128, atol=1e-9)  # the boresight through the anchor
    np.testing.assert_allclose(w.origin, anchor, atol=1e-9)
    uv = np.array([[3.0, 100.0], [63.5, 63.5], [120.0, 7.5]])
    np.testing.assert_allclose(w.to_frame(w.to_virtual(uv)), uv, atol=1e-9)
    R_V = np.asarray(R_NC) @ np.asarray(w.R_CV)  # the virtual camera is north-up (its scene rotation is 0)
    assert abs(_scene_rotation(R_V)) < 1e-9
    # pointed through the principal point it is the roll about the boresight + zoom: the similarity that
    # derotates by the scene rotation (an independent construction, correlator.warp.FrameWarp)
    wc = pointed_warp(1.3, R_NC, F128, C128, C128)
    M = np.vstack([FrameWarp(1.3, _scene_rotation(R_NC), C128).matrix(), [0, 0, 1.0]])
    Hn = wc.homography() / wc.homography()[2, 2]
    np.testing.assert_allclose(Hn, M, atol=1e-9)
    assert pointed_warp(1.0, np.eye(3), F128, C128, C128).is_identity
    # the fix's pixel scale: 1 / zoom on the boresight, larger off-axis (the frame is magnified there)
    assert wc.px_scale() == pytest.approx(1.0 / 1.3, rel=1e-6) and w.px_scale() > 1.0 / 1.3
    with pytest.raises(CorrelatorError, match="rotation"):
        PointedWarp(1.0, ((1.0, 0.0, 0.0), (0.0, 2.0, 0.0), (0.0, 0.0, 1.0)), F128, C128)
    with pytest.raises(CorrelatorError, match="focal"):
        PointedWarp(1.0, np.eye(3), -1.0, C128)
    with pytest.raises(CorrelatorError, match="anchor"):
        pointed_warp(1.0, np.eye(3), F128, C128, (float("nan"), 1.0))
    with pytest.raises(CorrelatorError, match="focal_px"):
        hint_warp(1300.0, 0.0, ref_altitude_m=1000.0, derotate=True, landmark_height_m=0.0, center=C128,
                  anchor=anchor, camera_R_NC=R_NC)  # fmt: skip


def test_the_pointed_virtual_camera_undoes_an_off_axis_view():
    """The training view is the camera pointed at the landmark; a flight frame sees it theta off-axis,
    where the image is that view through the rotation homography K R K^-1 (exact: same optical centre),
    magnified ~1/cos^2 theta radially. The anchored similarity (no attitude in the hint) leaves that
    distortion: measured 0.31 px at 10-16 deg, 1.24 px and PSR 74 (0.31x on-axis) at 20 deg; pointed (the
    hint's attitude): <= 0.09 px at 0-20 deg (bound 0.2), PSR >= 180 (0.75x on-axis at 20 deg, where the
    patch reaches the frame's edge; bound 0.7x)."""
    import kornia

    ref, bank = _bank(True)
    h = 1300.0  # zoom 1.3 to the filter's 1000 m
    psr = {False: [], True: []}
    errs = {False: [], True: []}
    for theta, az in ((0.0, 0.0), (10.0, 40.0), (16.0, 200.0), (20.0, 300.0)):
        # the real camera: the virtual (nadir, north-up: R_NV = I) rotated by theta about a horizontal axis
        # at azimuth az, then spun 70 deg about its own boresight
        R_NC = _rot("z", az) @ _rot("x", theta) @ _rot("z", -az) @ _rot("z", 70.0)
        ray = np.asarray(R_NC).T @ np.array([0.0, 0.0, -1.0])  # the landmark's direction, real camera axes
        np.testing.assert_allclose(north_up_pointing(R_NC, ray), np.asarray(R_NC).T, atol=1e-9)
        # the frame: the training (virtual) view at the filter's scale re-projected through the real
        # camera, focal F128 = the virtual's / 1.3
        src = torch.from_numpy(ref)[None, None]
        w13 = PointedWarp(1.3, np.asarray(R_NC).T, F128, C128)
        Hinv = torch.as_tensor(np.linalg.inv(w13.homography()), dtype=src.dtype)[None]
        frame = kornia.geometry.transform.warp_perspective(
            src, Hinv, (128, 128), mode="bilinear", padding_mode="reflection", align_corners=True
        )[0, 0].numpy()
        a = w13.to_frame(np.asarray(C128))  # the landmark's frame pixel, array indices
        truth = (a[0] + 0.5, a[1] + 0.5)
        for pointed in (False, True):
            att = {"camera_R_NC": R_NC, "focal_px": F128} if pointed else {}
            hint = NavHint(
                t_ns=0, altitude_m=h, rotation_deg=_scene_rotation(R_NC), sigma_px=5.0,
                predicted_px={"lm": (truth[0] + 1.5, truth[1] - 1.0)}, **att,
            )  # fmt: skip
            (f,) = MocDevice(bank, config=DeviceConfig(frame_rate_hz=500.0)).process(frame, hint).fixes
            errs[pointed].append(math.hypot(f.u - truth[0], f.v - truth[1]))
            psr[pointed].append(f.psr)
    assert max(errs[True]) < 0.2, errs
    assert min(psr[True]) >= 0.7 * psr[True][0], psr
    assert errs[False][-1] > 2.0 * max(errs[True]) and psr[False][-1] < 0.7 * psr[True][-1], (errs, psr)


# ---------------------------------------------------------------------------------- the two backends
def _moon() -> torch.Tensor:
    """A real photograph: scikit-image's 512² lunar surface, float32 in [0, 1]."""
    from skimage.data import moon

    return torch.from_numpy(moon().astype(np.float32) / 255.0)


C512 = (255.5, 255.5)  # array-index principal point of a 512 px frame


def _test_warps():
    tilt = _rot("z", 20.0) @ _rot("x", 17.0)
    return [
        FrameWarp(1.3, 37.0, C512),  # zoom in + rotation
        FrameWarp(0.6, -120.0, C512, (300.0, 180.0)),  # zoom out: anti-alias blur + anchor
        FrameWarp(1.0, 0.0, C512, (250.25, 260.75)),  # a sub-pixel translation
        pointed_warp(1.2, tilt, 955.0, C512, (350.0, 120.0)),  # homographies
        pointed_warp(0.7, _rot("x", 17.0), 955.0, C512, (100.0, 400.0)),
    ]


@pytest.mark.parametrize("i", range(5))
def test_opencv_and_kornia_warp_a_real_photograph_alike(i):
    """The OpenCV fast path (CPU float32) against the kornia path on a real 512² photograph. Bound: 2e-4 px
    of coordinate times the largest pixel-to-pixel step of the image (kornia resamples at float32
    coordinates normalised to [-1, 1], whose rounding at 512 px is ~6e-5 px, times the few operations of its
    normalisation and inversion; OpenCV 5 interpolates float32 at float coordinates from the
    float64 matrix). Measured 2-4.4e-5 x the step (max abs 0.9-1.9e-5)."""
    img = _moon()
    w = _test_warps()[i]
    step = float(max(img.diff(dim=0).abs().max(), img.diff(dim=1).abs().max()))
    a = warp_frames(img, w, backend="opencv")
    b = warp_frames(img, w, backend="kornia")
    assert a.shape == b.shape == (1, 512, 512) and a.dtype == b.dtype == torch.float32
    assert float((a - b).abs().max()) <= 2e-4 * step, float((a - b).abs().max())
    assert torch.equal(warp_frames(img, w), a)  # "auto" takes OpenCV for a float32 CPU tensor


@pytest.mark.parametrize("backend", ["opencv", "kornia"])
def test_an_integer_translation_is_a_roll_and_a_quarter_turn_is_rot90(backend):
    """Independent of any interpolation: a warp anchored (dx, dy) = (7, -12) px off the centre moves the frame
    by whole pixels, so the virtual frame is ``np.roll`` of it, with the uncovered strips at the frame's
    mean; undoing a +90° scene rotation about the centre of a square frame is ``np.rot90(frame, -1)``
    (counter-clockwise as displayed undone: clockwise). Bounds: OpenCV 1e-6 (its weights are 0 or 1 up to
    the float64 rounding of the matrix; the mean fill's float32 round trip); kornia 2e-4 px x the image's
    largest pixel step (its float32 grid, as above; measured 1.0e-5 abs)."""
    img = _moon()
    f = img.numpy()
    step = float(max(img.diff(dim=0).abs().max(), img.diff(dim=1).abs().max()))
    tol = 1e-6 if backend == "opencv" else 2e-4 * step
    dx, dy = 7, -12
    v = warp_frames(img, FrameWarp(1.0, 0.0, C512, (C512[0] + dx, C512[1] + dy)), backend=backend)[0].numpy()
    rolled = np.roll(f, (-dy, -dx), axis=(0, 1))
    inside = (slice(-dy, 512), slice(0, 512 - dx))  # virtual pixels whose source is inside the frame
    np.testing.assert_allclose(v[inside], rolled[inside], atol=tol)
    np.testing.assert_allclose(v[:, 512 - dx :], f.mean(dtype=np.float64), atol=tol)
    np.testing.assert_allclose(v[:-dy, :], f.mean(dtype=np.float64), atol=tol)
    q = warp_frames(img, FrameWarp(1.0, 90.0, C512), backend=backend)[0].numpy()
    np.testing.assert_allclose(q, np.rot90(f, -1), atol=tol)


@pytest.mark.parametrize("i", range(5))
def test_the_warp_is_blur_then_bilinear_sampling_at_the_inverse_map(i):
    """An independent computation of the whole virtual frame: scipy's Gaussian (the same taps, 2⌈3σ⌉ + 1,
    mirrored borders) when zoom < 1, then ``scipy.ndimage.map_coordinates`` (order 1, ``grid-constant``: zeros outside, interpolated) at the
    frame pixel ``warp.to_frame(x_v)`` of every virtual pixel (the inverse map, float64), plus the frame's
    mean where the source is outside. Bound 5e-5 (float32 images: OpenCV computes the sample coordinates
    in float32; measured <= 1.1e-5 for OpenCV, <= 2.6e-5 for kornia on the same warps)."""
    from scipy.ndimage import gaussian_filter, map_coordinates

    img = _moon()
    w = _test_warps()[i]
    f = img.numpy().astype(np.float64)
    sig = antialias_sigma(w.zoom)
    src = gaussian_filter(f, sig, mode="mirror", radius=math.ceil(3.0 * sig)) if sig > 0.05 else f
    yy, xx = np.mgrid[0:512, 0:512].astype(np.float64)
    uv = w.to_frame(np.stack([xx.ravel(), yy.ravel()], axis=-1))
    coords = np.stack([uv[:, 1], uv[:, 0]])
    val = map_coordinates(src, coords, order=1, mode="grid-constant", cval=0.0)
    cover = map_coordinates(np.ones_like(f), coords, order=1, mode="grid-constant", cval=0.0)
    expect = (val + (1.0 - cover) * f.mean()).reshape(512, 512)
    got = warp_frames(img, w)[0].numpy()
    assert np.abs(got - expect).max() < 5e-5, np.abs(got - expect).max()


def test_the_opencv_backend_refuses_what_it_cannot_compute_exactly():
    img = _moon()
    w = FrameWarp(1.3, 37.0, C512)
    with pytest.raises(CorrelatorError, match="float32 CPU"):
        warp_frames(img.double(), w, backend="opencv")  # OpenCV rounds float64 coordinates to 1/32 px
    with pytest.raises(CorrelatorError, match="backend"):
        warp_frames(img, w, backend="cuda")
    # auto: float64 and autograd go to kornia (gradients flow)
    x = img.double().requires_grad_(True)
    warp_frames(x, w).sum().backward()
    assert x.grad is not None and float(x.grad.abs().sum()) > 0


def test_input_slm_images_are_counted_and_a_bank_beyond_the_rate_is_refused():
    """Each distinct input of a frame is one input-SLM image: the frame as it came (filters without a
    virtual camera) and one warp per virtual-camera landmark (pointed at its own predicted pixel; unpointed
    warps of the same zoom and rotation share one). The worst frame of this bank (three virtual landmarks
    in band at 1425-2100 m, plus the raw frame) needs 4, 13 with zoom brackets (4 per warp), never more
    than the filter budget (each image meets at least one filter); a rate that gives 3 a frame is refused
    with the numbers."""
    ref = mars_scene(128, seed=4)
    views = training_views(ref, np.linspace(-4, 4, 5), [0.97, 1.0, 1.03], center=C128).images
    virt = dict(ref_altitude_m=1000.0, derotate=True)
    specs = [
        FilterSpec("a", (0.0, 0.0, 0.0), (500.0, 2000.0), (-4.0, 4.0), (64.0, 64.0), **virt),
        FilterSpec("b", (5.0, 0.0, 0.0), (500.0, 2000.0), (-4.0, 4.0), (64.0, 64.0), **virt),
        FilterSpec("c", (0.0, 5.0, 0.0), (1500.0, 4000.0), (-4.0, 4.0), (64.0, 64.0), **virt),
        FilterSpec("d", (5.0, 5.0, 0.0), (500.0, 2000.0), (0.0, 360.0), (64.0, 64.0)),
    ]
    bank = synthesize_bank(
        [(s, views) for s in specs], tune=False, tradeoff=(1.0, 0.1, 0.0), slm="bipolar_real"
    )
    dev = MocDevice(bank, config=DeviceConfig(frame_rate_hz=100.0))
    n, h = dev.input_demand()
    assert n == 4 and 1500.0 * 0.95 <= h <= 2000.0 * 1.05 and dev.input_budget == 10
    zoom = DeviceConfig(frame_rate_hz=50.0, zoom_sigma_m=52.0)
    assert MocDevice(bank, config=zoom).input_demand()[0] == 13
    zoom = DeviceConfig(frame_rate_hz=100.0, zoom_sigma_m=52.0)  # filter budget 10
    assert MocDevice(bank, config=zoom).input_demand()[0] == 10
    with pytest.raises(CorrelatorError, match=r"input SLM.* 4 input images.*allows 3 a frame"):
        MocDevice(bank, config=DeviceConfig(frame_rate_hz=100.0, input_slm_rate_hz=300.0))
    with pytest.raises(CorrelatorError, match="input_slm_rate_hz"):
        DeviceConfig(frame_rate_hz=100.0, input_slm_rate_hz=50.0)
    frame = make_views(ref, [30.0], [1000.0 / 1300.0], center=C128).images[0].numpy()
    dev.process(frame, NavHint(t_ns=0, altitude_m=1300.0, rotation_deg=30.0))
    assert len(dev.last_schedule) == 3 and dev.last_inputs == 2  # a and b share one unpointed warp; d raw
    pred = {"a": (60.0, 60.0), "b": (70.0, 66.0), "d": (64.0, 64.0)}
    dev.process(frame, NavHint(t_ns=10_000_000, altitude_m=1300.0, rotation_deg=30.0, predicted_px=pred))
    assert len(dev.last_schedule) == 3 and dev.last_inputs == 3  # a and b pointed apart: two warps
    assert dev.inputs_run == 5
