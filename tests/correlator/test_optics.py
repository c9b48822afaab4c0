"""The 4f optical device model (correlator.optics): each stage's expected physical effect."""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import replace

import numpy as np
import pytest
import torch

import correlator
from correlator.errors import CorrelatorError, SLMError
from correlator.optics import Detector, FilterSLM, FourierLens, InputSLM, Misalignment, OpticalModel
from correlator.preprocess import DEFAULT_PREPROCESS
from correlator.slm import SLM, encode_filter

N = 64


def _texture(n: int, seed: int = 0) -> torch.Tensor:
    """Red-noise texture (power law ~ f^-2.6), a stand-in for terrain albedo."""
    rng = np.random.default_rng(seed)
    f = np.fft.fftfreq(n)
    ff = np.sqrt(f[:, None] ** 2 + f[None, :] ** 2)
    img = np.real(np.fft.ifft2(np.fft.fft2(rng.standard_normal((n, n))) / (ff + 0.03) ** 1.3))
    return torch.tensor(img, dtype=torch.float32)


@pytest.fixture(scope="module")
def scene():
    """A preprocessed frame x (1, N, N) and its matched filter H = conj(FFT x) (1, N, N); H[0, 0] = 0."""
    img = _texture(N)
    x = DEFAULT_PREPROCESS(img[None])
    H = torch.conj(torch.fft.fft2(x))
    return img, x, H


def _psr(plane: torch.Tensor) -> float:
    p = correlator.find_peaks(plane[None, None] if plane.ndim == 2 else plane)
    return float(p.psr.reshape(-1)[0])


def _delta(n: int = N) -> torch.Tensor:
    d = torch.zeros(1, n, n)
    d[0, 0, 0] = 1.0
    return d


# ------------------------------------------------------------------ ideal
def test_default_model_is_the_ideal_correlator(scene):
    img, _x, H = scene
    frames = torch.stack([img, torch.roll(img, (3, -4), (0, 1))])
    Hs = torch.cat([H, H * torch.exp(1j * torch.rand(N, N, generator=torch.Generator().manual_seed(0)))])
    ideal = correlator.correlate(frames, Hs)
    dev = correlator.correlate(frames, Hs, optics=OpticalModel())
    assert dev.shape == (2, 2, N, N) and dev.dtype == torch.float32
    # same arithmetic up to float32 FFT round-off (rfft vs fft path): 1e-5 of the peak
    assert float((dev - ideal).abs().max() / ideal.max()) < 1e-5
    direct = OpticalModel().correlate(DEFAULT_PREPROCESS(frames), Hs)
    assert torch.equal(direct, dev)  # correlator.correlate hands the preprocessed frames to the model


def test_chunking_and_prepared_filters_do_not_change_planes(scene):
    _, x, H = scene
    Hs = torch.cat([H * (k + 1) for k in range(5)])
    om = OpticalModel(filter_slm=FilterSLM(contrast_ratio=30.0), misalignment=Misalignment(rotation_deg=2.0))
    a = om.correlate(x, Hs)
    b = OpticalModel(
        filter_slm=FilterSLM(contrast_ratio=30.0), misalignment=Misalignment(rotation_deg=2.0), chunk=2
    ).correlate(x, Hs)
    c = om.correlate(x, om.effective_filters(Hs), prepared=True)
    assert torch.allclose(a, b, rtol=1e-6, atol=0) and torch.equal(a, c)


# ------------------------------------------------------------------ input SLM
def test_input_slm_gray_levels_quantise_the_field(scene):
    _, x, H = scene
    u_cont = OpticalModel(input_slm=InputSLM(contrast_ratio=math.inf)).input_field(x)
    for L in (2, 16, 256):
        u = OpticalModel(input_slm=InputSLM(levels=L)).input_field(x)
        vals = torch.unique(u)
        # the frame spans the drive range [0, 1]; only the levels k/(L-1) occur (all of them for L ≤ 16,
        # the heavy-tailed texture leaves some of 256 unused), within half a step of the continuous field
        assert float(vals.min()) == 0 and float(vals.max()) == 1
        assert len(vals) == L if L <= 16 else len(vals) <= L
        assert torch.allclose(vals * (L - 1), torch.round(vals * (L - 1)), atol=1e-4)
        assert float((u - u_cont).abs().max()) <= 0.5 / (L - 1) + 1e-6
    # Quantisation noise decorrelates the field from the scene the filter is matched to. The peak amplitude
    # normalised by the field's AC energy is that correlation coefficient ρ: ≈ 1 for 256 levels, and for
    # 1 bit √(2/π) ≈ 0.80 on a Gaussian scene — lower here (measured 0.74), since the min–max drive range
    # of a heavy-tailed texture leaves most pixels in the middle levels.
    cont = OpticalModel(input_slm=InputSLM(contrast_ratio=math.inf))  # mapping to [0, 1] only
    peak_c = cont.correlate(x, H).max()
    rho = {}
    for L in (2, 16, 256):
        om = OpticalModel(input_slm=InputSLM(levels=L))
        u = om.input_field(x)
        rho[L] = float(
            (om.correlate(x, H).max() / peak_c).sqrt()
            * (u_cont - u_cont.mean()).norm()
            / (u - u.mean()).norm()
        )
    assert rho[256] > 0.999 and rho[16] > 0.98 and rho[2] < 0.8, rho


def test_input_slm_contrast_scales_the_signal_by_one_minus_floor(scene):
    # Field = floor + (1 − floor)·u: the floor adds pure DC, which the matched filter blocks (H[0, 0] = 0),
    # so the plane is exactly (1 − 1/CR)² times the infinite-contrast one.
    _, x, H = scene
    assert abs(float(H[0, 0, 0])) < 1e-3 * float(H.abs().max())
    base = OpticalModel(input_slm=InputSLM(contrast_ratio=math.inf)).correlate(x, H)
    for cr in (2.0, 10.0, 100.0):
        pl = OpticalModel(input_slm=InputSLM(contrast_ratio=cr)).correlate(x, H)
        assert float(pl.max() / base.max()) == pytest.approx((1 - 1 / cr) ** 2, rel=1e-4)


def test_dead_pixels_fixed_by_seed_and_lower_the_peak(scene):
    _, x, H = scene
    om = OpticalModel(input_slm=InputSLM(dead_fraction=0.1, stuck_on_fraction=0.0), seed=7)
    off, on = om.dead_mask((N, N))
    assert int(off.sum()) == round(0.1 * N * N) and int(on.sum()) == 0
    off2, _ = OpticalModel(input_slm=InputSLM(dead_fraction=0.1), seed=7).dead_mask((N, N))
    off3, _ = OpticalModel(input_slm=InputSLM(dead_fraction=0.1), seed=8).dead_mask((N, N))
    assert torch.equal(off, off2) and not torch.equal(off, off3)
    u = om.input_field(x)
    assert torch.all(u[0][off] == 0)
    # Stuck-off pixels remove their share of the signal: peak amplitude ≈ (1 − p)·ideal, so intensity
    # ≈ (1 − p)² = 0.81. The random map's sampling error on Σ x² over a windowed 64² frame is ≈ 3 %;
    # allow ± 0.05.
    live = OpticalModel(input_slm=InputSLM(contrast_ratio=math.inf)).correlate(x, H).max()
    dead = om.correlate(x, H).max()
    assert float(dead / live) == pytest.approx(0.81, abs=0.05)
    # half of them stuck on: same count, split evenly
    off4, on4 = OpticalModel(input_slm=InputSLM(dead_fraction=0.1, stuck_on_fraction=0.5)).dead_mask((N, N))
    assert int(off4.sum() + on4.sum()) == round(0.1 * N * N) and abs(int(on4.sum()) - int(off4.sum())) <= 1


# ------------------------------------------------------------------ Fourier lens
def test_pupil_gives_the_airy_pattern():
    # Point source, flat filter: the plane is |IFFT(pupil)|², the Airy pattern of a circular aperture of
    # radius c cycles/px: amplitude πc²·2J1(2πcr)/(2πcr). Peak = (pupil area / N²)² exactly; the profile
    # along a row matches the continuous Airy function to 2 % of the peak (disc sampled on a grid).
    from scipy.special import j1

    n, c = 256, 0.1
    om = OpticalModel(fourier=FourierLens(pupil_cutoff=c))
    pl = om.correlate(_delta(n), torch.ones(1, n, n, dtype=torch.complex64))[0, 0]
    area = int(om.pupil((n, n)).sum())
    assert float(pl[0, 0]) == pytest.approx((area / n**2) ** 2, rel=1e-5)
    r = np.arange(1, 12)
    v = 2 * np.pi * c * r
    airy = (np.pi * c**2 * 2 * j1(v) / v) ** 2
    assert np.max(np.abs(pl[0, 1:12].numpy() - airy)) < 0.02 * float(pl[0, 0])
    # the first dark ring at r = 0.61/c = 6.1 px
    assert int(np.argmin(pl[0, 3:10].numpy())) + 3 == 6
    # energy through the pupil = fraction of the flat spectrum inside it (Parseval)
    assert float(pl.sum()) == pytest.approx(area / n**2, rel=1e-4)


# ------------------------------------------------------------------ filter SLM
def test_filter_slm_quantises_and_coded_filters_pass_unchanged(scene):
    _, _x, H = scene
    slm = SLM.bipolar_real(8)
    om = OpticalModel(filter_slm=FilterSLM(slm=slm))
    Hq = om.effective_filters(H / H.abs().max())
    assert torch.allclose(Hq.real * 127, torch.round(Hq.real * 127), atol=1e-4) and torch.all(Hq.imag == 0)
    Hc, _ = encode_filter(H[0], slm)
    assert torch.equal(om.effective_filters(Hc[None]), Hc[None])  # idempotent on coded filters
    assert OpticalModel(
        filter_slm=FilterSLM(slm={"type": "phase_only", "levels": 8})
    ).filter_slm.slm == SLM.phase_only(8)


def test_filter_leakage_adds_the_input_image_and_lowers_psr(scene):
    # Off pixels transmit ε = 1/CR: H_dev = (1−ε)H + ε·a_full, so c = (1−ε)c₀ + ε·a_full·u (the constant term
    # of the filter passes the input field itself). Checked against that formula, then PSR vs ε.
    img, _x, H = scene
    frame = DEFAULT_PREPROCESS(torch.roll(img, (5, 9), (0, 1))[None])
    c0 = torch.fft.ifft2(torch.fft.fft2(frame) * H)
    a = H.abs().max()
    psrs = []
    for cr in (math.inf, 1000.0, 100.0, 10.0, 3.0):
        pl = OpticalModel(filter_slm=FilterSLM(contrast_ratio=cr)).correlate(frame, H)[0, 0]
        eps = 0.0 if math.isinf(cr) else 1 / cr
        expect = ((1 - eps) * c0 + eps * a * frame).abs() ** 2
        assert float((pl - expect[0]).abs().max() / expect.max()) < 1e-4
        psrs.append(_psr(pl))
    assert all(p1 > p2 for p1, p2 in itertools.pairwise(psrs)), psrs


# ------------------------------------------------------------------ misalignment
def test_integer_fourier_shift_is_a_roll(scene):
    _, _, H = scene
    Hs = OpticalModel(misalignment=Misalignment(shift_px=(1.0, -2.0))).effective_filters(H)
    # H'(f) = H(f − s): +1 bin along columns, −2 along rows
    assert torch.allclose(Hs, torch.roll(H, (-2, 1), (-2, -1)), atol=1e-4 * float(H.abs().max()))


def test_subpixel_fourier_shift_exact_effects(scene):
    _, x, H = scene
    s = (0.37, -1.25)
    om = OpticalModel(misalignment=Misalignment(shift_px=s))
    # 1) Point source (flat spectrum): the shift only multiplies h by a linear phase → intensity unchanged.
    pl = om.correlate(_delta(), H)[0, 0]
    ref = torch.fft.ifft2(H[0]).abs() ** 2
    assert float((pl - ref).abs().max() / ref.max()) < 1e-5
    # 2) Matched filter on its own scene: c(0) = Σ_t x(t)² φ(−t), φ the phase ramp on the array indices
    #    (independent float64 numpy evaluation of the closed form).
    xn = x[0].numpy().astype(np.float64)
    t = np.arange(N)
    neg = (-t) % N
    phi = np.exp(2j * np.pi * (s[0] * neg[None, :] / N + s[1] * neg[:, None] / N))
    c_expect = abs(np.sum(xn**2 * phi)) ** 2
    pl = om.correlate(x, H)[0, 0]
    assert float(pl[0, 0]) == pytest.approx(c_expect, rel=1e-4)
    assert float(pl.max()) < float(OpticalModel().correlate(x, H).max())  # a misaligned filter loses peak


def test_rotation_of_the_filter_plane(scene):
    img, x, H = scene
    ideal = float(OpticalModel().correlate(x, H).max())
    # A +90° rotated filter is matched to the +90° rotated scene (the spectrum rotates with the image)
    frame = DEFAULT_PREPROCESS(torch.rot90(img, 1, (-2, -1))[None])
    rot = OpticalModel(misalignment=Misalignment(rotation_deg=90.0))
    assert float(rot.correlate(frame, H).max()) / ideal > 0.95  # only the Nyquist row/column is lost
    assert float(OpticalModel().correlate(frame, H).max()) / ideal < 0.2
    assert (
        float(OpticalModel(misalignment=Misalignment(rotation_deg=-90.0)).correlate(frame, H).max()) / ideal
        < 0.2
    )
    # A small rotation of the filter against the unrotated scene lowers the peak monotonically
    peaks = [
        float(OpticalModel(misalignment=Misalignment(rotation_deg=a)).correlate(x, H).max())
        for a in (0, 1, 3, 6, 12)
    ]
    assert all(p1 > p2 for p1, p2 in itertools.pairwise(peaks)), peaks
    assert peaks[-1] / ideal < 0.5


def test_scale_of_the_fourier_plane(scene):
    _, x, H = scene
    peaks = [
        float(OpticalModel(misalignment=Misalignment(scale=s)).correlate(x, H).max())
        for s in (1.0, 1.01, 1.03, 1.1)
    ]
    assert all(p1 > p2 for p1, p2 in itertools.pairwise(peaks)), peaks
    # scale 1 and rotation 0 are the identity
    assert torch.equal(OpticalModel(misalignment=Misalignment(scale=1.0)).effective_filters(H), H)


def test_defocus_is_a_pure_phase_conserving_energy(scene):
    # Quadratic phase in the Fourier plane: |H| unchanged → plane energy unchanged (Parseval), but the
    # correlation spreads (Fresnel chirp), so the peak falls monotonically with W20.
    _, x, H = scene
    base = OpticalModel().correlate(x, H)
    peaks = []
    for w in (0.0, 0.25, 0.5, 1.0, 2.0):
        pl = OpticalModel(misalignment=Misalignment(defocus_waves=w)).correlate(x, H)
        assert float(pl.sum()) == pytest.approx(float(base.sum()), rel=1e-5)
        peaks.append(float(pl.max()))
    assert all(p1 > p2 for p1, p2 in itertools.pairwise(peaks)), peaks


# ------------------------------------------------------------------ detector
def _noiseless(x, H, gain, **kw):
    return OpticalModel(detector=Detector(electrons_per_unit=gain, **kw)).correlate(x, H)


def test_detector_gain_dark_and_shot_noise_variance(scene):
    _, x, H = scene
    inten = OpticalModel().correlate(x, H)
    gain = 5e4 / float(inten.max())  # 5·10⁴ e- at the peak
    mean = _noiseless(x, H, gain, dark_e=20.0)
    assert torch.allclose(mean, inten * gain + 20.0, rtol=1e-5)
    g = torch.Generator().manual_seed(1)
    shot = OpticalModel(detector=Detector(electrons_per_unit=gain, dark_e=20.0, shot_noise=True))
    draws = torch.stack([shot.correlate(x, H, generator=g) for _ in range(8)])
    # Poisson: variance = mean. Over 8·64² samples the ratio's standard error is ~√(2/n) ≈ 0.8 %; allow 4 %.
    ratio = float(((draws - mean) ** 2).sum() / (mean.expand_as(draws)).sum())
    assert ratio == pytest.approx(1.0, abs=0.04)
    assert torch.all(draws == torch.round(draws))  # whole electrons
    with pytest.raises(CorrelatorError, match="generator"):
        shot.correlate(x, H)
    # reproducible with the same seed, different with another
    a = shot.correlate(x, H, generator=torch.Generator().manual_seed(3))
    b = shot.correlate(x, H, generator=torch.Generator().manual_seed(3))
    c = shot.correlate(x, H, generator=torch.Generator().manual_seed(4))
    assert torch.equal(a, b) and not torch.equal(a, c)


def test_detector_read_noise(scene):
    _, x, H = scene
    gain = 1e6 / float(OpticalModel().correlate(x, H).max())
    mean = _noiseless(x, H, gain)
    om = OpticalModel(detector=Detector(electrons_per_unit=gain, read_noise_e=12.0))
    r = om.correlate(x, H, generator=torch.Generator().manual_seed(2)) - mean
    keep = mean > 100  # away from the clip at 0 e-
    # Gaussian σ = 12 e-: the sample std over ≥ 3000 pixels is within ~1.3 %; allow 5 %
    assert int(keep.sum()) > 3000
    assert float(r[keep].std()) == pytest.approx(12.0, rel=0.05)
    assert abs(float(r[keep].mean())) < 1.0


@pytest.mark.parametrize("mean_e", [5.0, 50.0, 200.0, 2000.0, 15000.0])
def test_normal_noise_model_matches_poisson_plus_read_noise_after_the_adc(mean_e):
    # noise_model="normal" draws N(λ, λ + σ_r²) in place of Poisson(λ) + N(0, σ_r²). Checked against an
    # independent draw of the exact sum (numpy), both through the MOC's 12-bit ADC over a 2e4 e- full well
    # (4.9 e- a code), at 10 e- read noise: the sum's skewness is ≤ 0.385/σ_r = 0.038 at any λ (largest at
    # λ = 2σ_r² = 200 e-). n = 2·128² codes per side: the two-sample KS statistic's 99.9 % point is
    # 1.95·√(2/n) = 0.015; allowed 0.02. Mean within 0.1 e- + 3 standard errors, variance within 4 %
    # (its standard error ≈ √(2/n) = 0.8 %).
    sig_r, fw, bits = 10.0, 2.0e4, 12
    det = Detector(
        electrons_per_unit=1.0,
        full_well_e=fw,
        shot_noise=True,
        read_noise_e=sig_r,
        bits=bits,
        noise_model="normal",
    )
    n = 2 * 128 * 128
    got = (
        OpticalModel(detector=det)
        .detect(torch.full((2, 128, 128), mean_e), torch.Generator().manual_seed(11))
        .double()
        .flatten()
        .numpy()
    )
    rng = np.random.default_rng(12)
    step = fw / (2**bits - 1)
    ref = np.clip(rng.poisson(mean_e, n) + sig_r * rng.standard_normal(n), 0.0, fw)
    ref = np.round(ref / step) * step
    assert np.allclose(got / step, np.round(got / step), atol=1e-3)  # on the ADC grid
    se = math.sqrt((mean_e + sig_r**2) / n)
    assert abs(got.mean() - ref.mean()) < 0.1 + 3 * math.sqrt(2) * se
    assert got.var() == pytest.approx(ref.var(), rel=0.04)
    codes = [np.round(a / step).astype(np.int64) for a in (got, ref)]  # compared as ADC codes
    grid = np.union1d(*codes)
    cdf = lambda a: np.searchsorted(np.sort(a), grid, side="right") / a.size  # noqa: E731
    assert float(np.abs(cdf(codes[0]) - cdf(codes[1])).max()) < 0.02
    # the exact model draws whole electrons before the read noise: same moments, other draws
    exact = (
        OpticalModel(detector=replace(det, noise_model="exact"))
        .detect(torch.full((2, 128, 128), mean_e), torch.Generator().manual_seed(11))
        .double()
        .flatten()
        .numpy()
    )
    assert exact.var() == pytest.approx(ref.var(), rel=0.04) and not np.array_equal(exact, got)


def test_noise_model_is_validated():
    with pytest.raises(CorrelatorError, match=r"detector.noise_model='gauss'.*exact.*normal"):
        Detector(electrons_per_unit=1.0, noise_model="gauss")
    with pytest.raises(CorrelatorError, match=r"noise_model set but detector\.electrons_per_unit is None"):
        Detector(noise_model="normal")


def test_detector_saturation_and_bit_depth(scene):
    _, x, H = scene
    gain = 1e5 / float(OpticalModel().correlate(x, H).max())
    mean = _noiseless(x, H, gain)
    fw = 2e4
    sat = _noiseless(x, H, gain, full_well_e=fw)
    assert float(sat.max()) == fw
    assert torch.equal(sat[mean >= fw], torch.full_like(sat[mean >= fw], fw))  # clipped at full well
    assert torch.equal(sat[mean < fw], mean[mean < fw])  # untouched below it
    q = _noiseless(x, H, gain, full_well_e=fw, bits=6)
    step = fw / 63
    # 6-bit ADC: values on the 64-level grid, error ≤ half a step
    assert len(torch.unique(q)) <= 64
    assert torch.allclose(q / step, torch.round(q / step), atol=1e-3)
    assert float((q - sat).abs().max()) <= step / 2 * (1 + 1e-5)


# ------------------------------------------------------------------ config and errors
def test_round_trip_through_a_dict():
    om = OpticalModel(
        input_slm=InputSLM(levels=256, contrast_ratio=100.0, dead_fraction=1e-3),
        fourier=FourierLens(pupil_cutoff=0.4),
        filter_slm=FilterSLM(slm=SLM.bipolar_real(8), contrast_ratio=200.0),
        misalignment=Misalignment(shift_px=(0.2, -0.1), rotation_deg=0.5, scale=1.01, defocus_waves=0.1),
        detector=Detector(
            electrons_per_unit=1e4, full_well_e=2e4, shot_noise=True, read_noise_e=8.0, bits=10
        ),
        seed=5,
    )
    d = json.loads(json.dumps(om.to_dict()))
    assert OpticalModel.from_dict(d) == om
    assert OpticalModel.from_dict({}) == OpticalModel()


@pytest.mark.parametrize(
    ("build", "match"),
    [
        (lambda: InputSLM(levels=1), r"input_slm.levels=1"),
        (lambda: InputSLM(contrast_ratio=0.5), r"input_slm.contrast_ratio=0.5"),
        (lambda: InputSLM(dead_fraction=1.0), r"input_slm.dead_fraction=1.0"),
        (lambda: FourierLens(pupil_cutoff=0.0), r"fourier.pupil_cutoff=0.0"),
        (lambda: FilterSLM(contrast_ratio=1.0), r"filter_slm.contrast_ratio=1.0"),
        (lambda: Misalignment(shift_px=(1.0,)), r"shift_px"),
        (lambda: Misalignment(scale=0.0), r"misalignment.scale=0.0"),
        (lambda: Misalignment(shift_px=(math.nan, 0.0)), r"shift_px\[0\]=nan"),
        (lambda: Detector(bits=8), r"bits set but detector.electrons_per_unit is None"),
        (lambda: Detector(electrons_per_unit=1.0, bits=8), r"needs detector.full_well_e"),
        (lambda: Detector(electrons_per_unit=-1.0), r"electrons_per_unit=-1.0"),
        (lambda: Detector(electrons_per_unit=1.0, read_noise_e=-2), r"read_noise_e=-2"),
        (lambda: OpticalModel(seed=-1), r"seed=-1"),
        (lambda: OpticalModel(chunk=0), r"chunk=0"),
        (lambda: OpticalModel(detector="on"), r"detector: expected a Detector"),
        (lambda: OpticalModel.from_dict({"lens": {}}), r"unknown key\(s\) \['lens'\]"),
        (lambda: OpticalModel.from_dict({"detector": {"gain": 2}}), r"optics.detector: unknown key"),
    ],
)
def test_bad_parameters_raise_clear_errors(build, match):
    with pytest.raises(CorrelatorError, match=match):
        build()


def test_bad_inputs_to_correlate(scene):
    _, x, H = scene
    om = OpticalModel()
    with pytest.raises(CorrelatorError, match="x_pre"):
        om.correlate(x[0], H)
    with pytest.raises(CorrelatorError, match="synthesize the filters at the frame size"):
        om.correlate(x, H[:, :32, :32])
    with pytest.raises(CorrelatorError, match="NaN"):
        om.correlate(x * math.nan, H)
    bad = H.clone()
    bad[0, 3, 4] = complex(math.inf, 0.0)
    with pytest.raises(CorrelatorError, match=r"filters: contains 1 NaN/inf"):
        om.correlate(x, bad)
    with pytest.raises(CorrelatorError, match=r"filters: contains 1 NaN/inf"):
        om.correlate(x, torch.conj(bad))  # lazily conjugated tensors are checked too
    with pytest.raises(SLMError, match="unknown"):
        FilterSLM(slm={"type": "hologram"})


@pytest.mark.cuda
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_matches_cpu(scene):
    _, x, H = scene
    om = OpticalModel(
        input_slm=InputSLM(levels=256, contrast_ratio=100.0, dead_fraction=1e-2),
        fourier=FourierLens(pupil_cutoff=0.4),
        filter_slm=FilterSLM(contrast_ratio=50.0),
        misalignment=Misalignment(shift_px=(0.3, 0.1), rotation_deg=2.0, scale=1.01, defocus_waves=0.2),
    )
    cpu = om.correlate(x, H)
    gpu = om.correlate(x.cuda(), H.cuda())
    assert gpu.device.type == "cuda"
    assert float((gpu.cpu() - cpu).abs().max() / cpu.max()) < 1e-4
