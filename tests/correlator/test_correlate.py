"""Ideal correlator: sub-pixel shift recovery, agreement with scikit-image, fast/slow path equality, errors."""

import sys

import numpy as np
import pytest
import torch
from scipy.ndimage import fourier_shift
from skimage.registration import phase_cross_correlation

import correlator as c
from correlator.correlate import _ideal, prepare_filters
from correlator.errors import CorrelatorError
from correlator.synthetic import mars_scene

SHIFTS = [(0.3, -0.7), (2.25, 5.5), (-10.4, 3.1), (17.8, -23.45), (0.0, 0.0), (-0.5, 0.5)]


def shifted(img: np.ndarray, dx: float, dy: float) -> np.ndarray:
    """Exact band-limited sub-pixel shift (Fourier shift theorem), +dx along columns, +dy along rows."""
    return np.fft.ifft2(fourier_shift(np.fft.fft2(img), (dy, dx))).real.astype(np.float32)


@pytest.fixture(scope="module")
def scene():
    return mars_scene(256, seed=3)


@pytest.mark.parametrize("dx,dy", SHIFTS)
def test_known_subpixel_shift_recovered_within_0p05px(scene, dx, dy):
    # Issue bar: a Fourier-injected sub-pixel shift is recovered within 0.05 px by the ideal correlator.
    H = c.otmach(scene, 1.0, 0.0, 0.0)
    p = c.find_peaks(c.correlate(shifted(scene, dx, dy), H))
    assert abs(float(p.dx) - dx) <= 0.05
    assert abs(float(p.dy) - dy) <= 0.05


@pytest.mark.parametrize("dx,dy", SHIFTS[:4])
def test_agrees_with_scikit_image_within_0p1px(scene, dx, dy):
    # Independent method: scikit-image's upsampled phase correlation (Guizar-Sicairos 2008), 1/100 px.
    moved = shifted(scene, dx, dy)
    ref_shift, _, _ = phase_cross_correlation(moved, scene, upsample_factor=100)  # (row, col) moved - ref
    H = c.otmach(scene, 1.0, 0.0, 0.0)
    p = c.match(moved, H)
    assert abs(float(p.dy) - ref_shift[0]) <= 0.1
    assert abs(float(p.dx) - ref_shift[1]) <= 0.1


def test_match_equals_correlate_then_find_peaks(scene):
    # The FFTW hot path gives the reference path's peaks (float32 rounding). Same sub-pixel rule ("fit",
    # both on the intensity): equal to 1e-3 px; the default Lanczos reads the signed field in match and
    # sqrt(I) on planes, which agree where the peak keeps one sign (this alpha-dominated filter): 0.01 px.
    views = np.stack([shifted(scene, d, -d / 2) for d in (0.0, 3.3, -7.6)])
    bank = torch.stack([c.otmach(np.roll(scene, s, axis=1), 1.0, 0.01 * s, 0.0) for s in range(5)])
    for sub, tol in (("fit", 1e-3), ("lanczos", 0.01)):
        fast = c.match(views, bank, chunk=2, subpixel=sub)
        ref = c.find_peaks(c.correlate(views, bank), subpixel=sub)
        assert fast.dx.shape == (3, 5)
        torch.testing.assert_close(fast.dx, ref.dx, atol=tol, rtol=0)
        torch.testing.assert_close(fast.dy, ref.dy, atol=tol, rtol=0)
        torch.testing.assert_close(fast.psr, ref.psr, rtol=1e-4, atol=1e-3)
        torch.testing.assert_close(fast.peak, ref.peak, rtol=1e-4, atol=0)


def test_raw_tensor_is_prepared_once_and_a_modified_one_again(scene, monkeypatch):
    # A raw stack passed again is neither re-checked nor re-transformed (the identity cache); an in-place
    # change (the tensor's version counter) or a new tensor is prepared afresh.
    cc = sys.modules["correlator.correlate"]  # the package attribute of that name is the function

    calls = []
    orig = cc._is_hermitian
    monkeypatch.setattr(cc, "_is_hermitian", lambda f: calls.append(1) or orig(f))
    cc.clear_cache()
    H = torch.stack([c.otmach(scene, 1.0, 0.1, 0.0)] * 2)
    a = prepare_filters(H)
    assert prepare_filters(H) is a and len(calls) == 1
    c.match(scene, H)
    c.correlate(scene, H)
    assert len(calls) == 1  # match and correlate found the prepared form
    assert prepare_filters(H[0:1]) is not a  # another view: its own entry
    H.mul_(2.0)  # in place: the version counter moves
    b = prepare_filters(H)
    assert b is not a
    torch.testing.assert_close(b.full, H)
    ro = H.numpy().copy()
    ro.flags.writeable = False  # numpy: remembered only when read-only
    assert prepare_filters(ro) is prepare_filters(ro)
    rw = H.numpy().copy()
    assert prepare_filters(rw) is not prepare_filters(rw)


def test_prepared_forms_hold_half_spectra_and_codes(scene):
    # Memory by design: Hermitian filters keep only their half spectra; coded filters their int8 SLM codes
    # (1 byte a pixel), expanded per chunk. Both forms give back exactly the values given.
    from correlator.slm import SLM, encode_filter

    H = torch.stack([c.otmach(np.roll(scene, s, axis=0), 1.0, 0.05, 0.0) for s in range(3)])
    half = prepare_filters(H)
    assert half.hermitian and half.half.shape == (3, 256, 129) and half.nbytes == 3 * 256 * 129 * 8
    # the mirrored half is conj H(-f): equal to the given values within the Hermitian check's 1e-5 of max|H|
    torch.testing.assert_close(half.full, H, rtol=0, atol=1e-5 * float(H.abs().max()))
    slm = SLM.bipolar_real(8)
    Hc, _ = encode_filter(H, slm)
    coded = prepare_filters(Hc, slm=slm)
    assert coded.codes.dtype == torch.int8 and coded.nbytes == 3 * 256 * 256
    torch.testing.assert_close(coded.full, Hc, rtol=1e-6, atol=1e-7)  # code / 127 in float32
    views = np.stack([shifted(scene, 1.2, -3.4), shifted(scene, -6.6, 0.3)])
    p_codes, p_vals = c.match(views, coded, chunk=2), c.match(views, Hc, chunk=2)
    for f in ("dx", "dy", "psr", "peak"):
        torch.testing.assert_close(getattr(p_codes, f), getattr(p_vals, f), rtol=1e-4, atol=1e-3)
    torch.testing.assert_close(c.correlate(views, coded), c.correlate(views, Hc), rtol=1e-4, atol=1e-6)
    phase = SLM.phase_only(16)  # a complex SLM: codes into a lookup table
    Hp, _ = encode_filter(H, phase)
    lut = prepare_filters(Hp, slm=phase)
    assert lut.codes.element_size() == 1 and lut.lut is not None  # 16 levels: one byte a pixel
    torch.testing.assert_close(lut.full, Hp, rtol=0, atol=0)
    torch.testing.assert_close(c.correlate(views, lut), c.correlate(views, Hp), rtol=1e-4, atol=1e-6)
    with pytest.raises(c.SLMError, match="not realisable"):
        prepare_filters(H, slm=slm)


def test_hermitian_half_spectrum_path_equals_full_complex_path(scene):
    H = c.otmach(scene, 1.0, 0.1, 0.5)
    bank = prepare_filters(H)
    assert bank.hermitian  # OT-MACH of real views has a real spatial response
    x = c.DEFAULT_PREPROCESS(torch.from_numpy(shifted(scene, 1.5, 2.5))[None])
    full = c.PreparedFilters(shape=bank.shape, full=bank.full)  # same values, forced through the complex path
    torch.testing.assert_close(_ideal(x, bank), _ideal(x, full), rtol=1e-4, atol=1e-6)


def test_non_hermitian_filter_uses_complex_path_and_matches_numpy(scene):
    rng = np.random.default_rng(0)
    H = (rng.standard_normal((256, 256)) + 1j * rng.standard_normal((256, 256))).astype(np.complex64)
    frame = scene
    planes = c.correlate(frame, H[None])
    x = c.DEFAULT_PREPROCESS(torch.from_numpy(frame)[None])[0].numpy().astype(np.float64)
    ref = np.abs(np.fft.ifft2(np.fft.fft2(x) * H)) ** 2
    np.testing.assert_allclose(planes[0, 0].numpy(), ref, rtol=2e-3, atol=1e-6 * ref.max())


@pytest.mark.parametrize("k", [1, 2])
def test_match_on_a_non_hermitian_bank_equals_correlate_then_find_peaks(scene, k):
    # the FFTW c2c hot path (SLM-coded filters are not Hermitian): same peaks as the reference planes,
    # 2 frames x 5 filters in chunks of 2 (a partial last chunk), k = 1 and 2, with a PSR threshold
    rng = np.random.default_rng(1)
    base = torch.stack([c.otmach(np.roll(scene, s, axis=0), 1.0, 0.02, 0.0) for s in range(5)])
    phase = torch.from_numpy(np.exp(0.3j * rng.standard_normal(base.shape[-2:])).astype(np.complex64))
    bank = prepare_filters(base * phase)
    assert not bank.hermitian and bank.full.dtype == torch.complex64
    views = np.stack([shifted(scene, 2.2, -1.4), shifted(scene, -5.1, 3.7)])
    # the same sub-pixel rule on both sides ("fit" reads the intensity; match's Lanczos reads the field)
    fast = c.match(views, bank, chunk=2, k=k, psr_threshold=5.0, subpixel="fit")
    ref = c.find_peaks(c.correlate(views, bank), k=k, psr_threshold=5.0, subpixel="fit")
    assert fast.dx.shape == ref.dx.shape
    for f in ("row", "col", "valid"):
        assert torch.equal(getattr(fast, f), getattr(ref, f)), f
    torch.testing.assert_close(fast.dx, ref.dx, atol=1e-3, rtol=0)
    torch.testing.assert_close(fast.dy, ref.dy, atol=1e-3, rtol=0)
    torch.testing.assert_close(fast.psr, ref.psr, rtol=1e-4, atol=1e-3)
    torch.testing.assert_close(fast.peak, ref.peak, rtol=1e-4, atol=0)


def test_shapes_and_batching(scene):
    frames = np.stack([scene, scene[::-1].copy()])
    bank = torch.stack([c.otmach(scene, 1, 0, 0)] * 3)
    assert c.correlate(frames, bank).shape == (2, 3, 256, 256)
    p = c.match(frames, bank, chunk=2, psr_threshold=5.0)
    assert p.psr.shape == (2, 3) and p.valid.dtype == torch.bool
    assert bool(p.valid[0].all())


@pytest.mark.parametrize(
    "frames,filters,match_msg",
    [
        (np.full((32, 32), np.nan, np.float32), np.ones((1, 32, 32), np.complex64), "NaN"),
        (np.zeros((2, 3, 32, 32), np.float32), np.ones((1, 32, 32), np.complex64), "rank"),
        (np.zeros((32, 32), np.float32), np.ones((1, 16, 16), np.complex64), "synthesize the filters"),
        (np.zeros((32, 32), np.complex64), np.ones((1, 32, 32), np.complex64), "real-valued"),
        (np.zeros((32, 32), np.float32), np.ones((2, 1, 32, 32), np.complex64), "filters"),
    ],
)
def test_bad_input_raises_clear_error(frames, filters, match_msg):
    with pytest.raises(CorrelatorError, match=match_msg):
        c.correlate(frames, filters)


def test_bad_chunk_rejected(scene):
    with pytest.raises(CorrelatorError, match="chunk"):
        c.match(scene, c.otmach(scene, 1, 0, 0), chunk=0)


def test_match_through_optics_reuses_the_effective_filters_and_equals_correlate(scene):
    # The device's filter-SLM pattern (coding, leakage, misalignment) is fixed while a bank is loaded:
    # match computes it once per (bank, model); results equal the uncached correlate path.
    from correlator.optics import FilterSLM, Misalignment, OpticalModel

    model = OpticalModel(
        filter_slm=FilterSLM(contrast_ratio=50.0), misalignment=Misalignment(rotation_deg=0.7)
    )
    bank = prepare_filters(torch.stack([c.otmach(scene, 1, 0.1, 0), c.otmach(scene[::-1].copy(), 1, 0.1, 0)]))
    frame = shifted(scene, 2.5, -1.25)
    calls = []
    orig = OpticalModel.effective_filters

    def counting(self, f):
        calls.append(f.shape[0])
        return orig(self, f)

    OpticalModel.effective_filters = counting
    try:
        p1 = c.match(frame, bank, model)
        p2 = c.match(frame, bank, model)
        # the MOC passes a new subset of its bank every frame (MocDevice: select of the scheduled filters):
        # the subsets take the pattern from the bank they came from, computed once there
        subs = [c.match(frame, bank.select(i), model) for i in ([1], [0], [1, 0])]
        subs.append(c.match(frame, bank.select([1, 0]).chunk(1, 2), model))
        fresh = prepare_filters(bank.full)
        sub_first = c.match(frame, fresh.select([1]), model)  # subsets asked before (or without) their bank
        sub_next = c.match(frame, fresh.select([0]), model)
    finally:
        OpticalModel.effective_filters = orig
    assert calls == [2, 2]  # once per bank, not per call, chunk or subset
    ref = c.find_peaks(c.correlate(frame, bank, model))
    for p in (p1, p2):
        torch.testing.assert_close(p.dx, ref.dx, atol=1e-3, rtol=0)
        torch.testing.assert_close(p.psr, ref.psr, rtol=1e-4, atol=1e-3)
    for p, cols in zip([*subs, sub_first, sub_next], ([1], [0], [1, 0], [0], [1], [0]), strict=True):
        assert torch.equal(p.dx, p1.dx[:, cols]) and torch.equal(p.psr, p1.psr[:, cols])


def test_numpy_preprocessing_of_the_hot_path_equals_torch(scene):
    # the CPU hot path applies the standard Preprocess in numpy (no torch thread pool): same formula, equal
    # to float32 rounding (1e-6 of the frame's range)
    from correlator.correlate import _pre_numpy

    frames = torch.from_numpy(np.stack([scene, scene[::-1].copy() * 3.0 + 1.0]))
    for pre in (c.DEFAULT_PREPROCESS, c.Preprocess(taper=0.0), c.Preprocess(taper=0.5, zero_mean=False)):
        ref = pre(frames).numpy()
        np.testing.assert_allclose(_pre_numpy(frames, pre), ref, rtol=0, atol=1e-6 * float(np.abs(ref).max()))


def test_the_c2c_inverse_fft_is_exact_and_the_same_for_any_thread_count():
    # correlator._fft.FullSpectrumIFFT (the coded bank's hot path): one plane on torch, several in place on
    # scipy's pocketfft with the torch thread count as workers. Both: the unnormalised inverse DFT (numpy's
    # ifft2 x H·W in float64, to float32 rounding: 1e-6 of the largest value) and bit-identical for 1 and 2
    # threads, which the closed loop's bit-identical telemetry relies on
    from correlator._fft import FullSpectrumIFFT

    rng = np.random.default_rng(4)
    for n in (1, 3):
        a = (rng.standard_normal((n, 64, 96)) + 1j * rng.standard_normal((n, 64, 96))).astype(np.complex64)
        ref = np.fft.ifft2(a.astype(np.complex128)) * (64 * 96)
        outs = []
        for threads in (1, 2):
            prev = torch.get_num_threads()
            torch.set_num_threads(threads)
            try:
                f = FullSpectrumIFFT(n, 64, 96)
                f.input()[...] = a
                out = f.run()
            finally:
                torch.set_num_threads(prev)
            assert f.workers == threads and (out is f.input()) == (n > 1)  # several: in place
            outs.append(out.copy())
        np.testing.assert_allclose(outs[0], ref, rtol=0, atol=1e-6 * np.abs(ref).max())
        assert np.array_equal(outs[0], outs[1])
