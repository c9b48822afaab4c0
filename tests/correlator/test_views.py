"""Training views: geometry of the kornia warps checked against independent transforms."""

import numpy as np
import pytest
import torch
from scipy.ndimage import rotate as nd_rotate

import correlator as c
from correlator.errors import CorrelatorError
from correlator.synthetic import mars_scene
from correlator.views import make_views, random_views, training_views


@pytest.fixture(scope="module")
def ref():
    return mars_scene(128, seed=5)


def test_identity_view_is_reference(ref):
    v = make_views(ref, 0.0)
    np.testing.assert_allclose(v.images[0].numpy(), ref, atol=1e-5)


def test_rotation_matches_scipy_rotate(ref):
    # scipy.ndimage.rotate (reshape=False) rotates counter-clockwise as displayed, about the centre.
    v = make_views(ref, 12.0)
    sp = nd_rotate(ref, 12.0, reshape=False, order=1, mode="reflect")
    inner = (slice(30, 98), slice(30, 98))  # away from the border, where fill rules differ
    err = np.abs(v.images[0].numpy()[inner] - sp[inner])
    assert np.median(err) < 0.02 * ref.std() + 1e-3


def test_shift_and_truth_recovered_by_correlation(ref):
    v = make_views(ref, [0.0, 0.0], 1.0, shift_px=np.array([[5.5, -3.25], [-12.0, 7.75]]))
    np.testing.assert_allclose(v.truth_px, [[5.5, -3.25], [-12.0, 7.75]])
    p = c.match(v.images, c.otmach(ref, 1, 0, 0))
    np.testing.assert_allclose(p.dx[:, 0].numpy(), v.truth_px[:, 0], atol=0.15)
    np.testing.assert_allclose(p.dy[:, 0].numpy(), v.truth_px[:, 1], atol=0.15)


def test_scale_enlarges_about_centre(ref):
    # A point at distance r from the centre moves to s*r: check with the homography on a marker image.
    img = np.zeros((128, 128), np.float32)
    img[63:65, 95:97] = 1.0  # marker at x=96, 32 px right of centre (63.5)
    v = make_views(img, 0.0, 1.25)
    ys, xs = np.nonzero(v.images[0].numpy() > 0.2)
    w = v.images[0].numpy()[ys, xs]
    x_c = (xs * w).sum() / w.sum()
    assert x_c == pytest.approx(63.5 + 1.25 * (95.5 - 63.5), abs=0.3)


def test_tilt_keeps_centre_and_foreshortens(ref):
    v = make_views(ref, 0.0, 1.0, 20.0, 0.0)
    np.testing.assert_allclose(v.truth_px, [[0.0, 0.0]], atol=1e-9)
    assert not torch.allclose(v.images[0], torch.from_numpy(ref), atol=1e-2)


def test_grid_and_random_counts(ref):
    assert len(training_views(ref, [0, 5, 10], [0.9, 1.1], shifts_px=[(0, 0), (1, 1)])) == 12
    g1 = random_views(ref, 4, generator=np.random.default_rng(3))
    g2 = random_views(ref, 4, generator=np.random.default_rng(3))
    torch.testing.assert_close(g1.images, g2.images)  # same seed, same views


@pytest.mark.parametrize(
    "kw,msg",
    [({"scale": 0.0}, "scale"), ({"tilt_deg": 75.0}, "tilt"), ({"angle_deg": np.nan}, "angle_deg")],
)
def test_bad_parameters(ref, kw, msg):
    args = {"angle_deg": 0.0} | kw
    with pytest.raises(CorrelatorError, match=msg):
        make_views(ref, **args)


def test_random_views_needs_generator(ref):
    with pytest.raises(CorrelatorError, match="Generator"):
        random_views(ref, 3, generator=None)


def test_opencv_and_kornia_views_agree_to_float32_grid_rounding():
    # make_views resamples float32 CPU references with OpenCV and everything else with kornia: the same
    # bilinear sampling at pixel centres with reflection about the edge pixels (module docstring). On a
    # 512² planetary-like texture, planner-like homographies (±15°, 0.8-1.2×, tilts to 30°, shifts to
    # ±80 px: reflected borders included) agree within 2e-4 px × the largest pixel step (kornia's
    # normalised float32 grid; measured 1.7e-4), as correlator.warp's two backends do
    from correlator.views import _apply, view_homographies

    ref = torch.from_numpy(np.ascontiguousarray(mars_scene(512, seed=5), dtype=np.float32))
    rng = np.random.default_rng(1)
    n = 6
    hom = view_homographies(
        512,
        512,
        rng.uniform(-15, 15, n),
        rng.uniform(0.8, 1.2, n),
        rng.uniform(0, 30, n),
        rng.uniform(0, 360, n),
        rng.uniform(-80, 80, (n, 2)),
    )
    a, b = _apply(ref, hom, 16, "opencv"), _apply(ref, hom, 16, "kornia")
    step = max(float((ref[:, 1:] - ref[:, :-1]).abs().max()), float((ref[1:] - ref[:-1]).abs().max()))
    assert float((a - b).abs().max()) < 2e-4 * step
    # the auto choice: OpenCV for this float32 CPU reference
    one = view_homographies(512, 512, [7.0], [1.1], [0.0], [0.0], np.zeros((1, 2)))
    assert torch.equal(make_views(ref, 7.0, 1.1).images, _apply(ref, one, 16, "opencv"))
