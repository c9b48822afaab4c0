"""The 4f optical correlator as a device model: input SLM → lens FT → filter SLM → lens FT → detector.

The MOC (the paper §2–3.2) is a VanderLugt/4f correlator: the frame is written on an input SLM, a lens forms its
Fourier transform on a filter SLM that carries the coded filter, a second lens transforms the product back
and a detector records the intensity of the correlation plane. :class:`OpticalModel` composes one frozen
config per stage; **every stage is off by default**, and ``OpticalModel()`` is the ideal digital correlator
``|IFFT2(FFT2(x_pre) · H)|²`` (the same arithmetic as :func:`correlator.correlate` with ``optics=None``).

Stages, in light-path order (all device imperfections are parameters):

1. :class:`InputSLM` — amplitude SLM showing the preprocessed frame. When any of its parameters is set,
   each frame is mapped linearly to the device's amplitude range ``[1/CR, 1]`` (its own min → floor, max →
   1: the frame grabber's drive range spans the frame), quantised to ``levels`` gray levels, and a fixed
   fraction of **dead pixels** (positions drawn once from ``numpy.random.default_rng(OpticalModel.seed)``
   for the frame size, a device property) is stuck off (at the floor) or on (at 1). The pedestal this
   mapping adds is a pure DC term that an ideal filter (H(0) = 0 for zero-mean training views) blocks;
   filter leakage lets it through, as on the bench.
2. :class:`FourierLens` — the optical FT is the FFT; ``pupil_cutoff`` (cycles/px) is the lens' finite
   aperture, a circular pupil zeroing the spatial frequencies beyond it.
3. :class:`FilterSLM` — the coded filter (already coded, :func:`correlator.slm.encode_filter`), optionally
   re-quantised to ``slm`` values, and finite contrast: the device transmits
   ``(1 − ε)·H + ε·a_full`` with ``ε = 1/contrast_ratio`` and ``a_full`` the full-scale amplitude (the
   SLM's largest value, else each filter's max |H|): an "off" pixel (H = 0) leaks ε of full amplitude, a
   full-scale pixel transmits full scale. Contrast ratios are **amplitude** ratios (an intensity
   contrast of C:1 is an amplitude contrast of √C).
4. :class:`Misalignment` — the filter plane relative to the Fourier plane of the input:
   *lateral shift* by (sx, sy) frequency bins, ``H'(f) = H(f − s)``, applied exactly as a linear phase on
   the filter's spatial response, ``h'(x) = h(x)·exp(2πj(sx·x/W + sy·y/H))`` with x, y the array indices
   0..N−1 (equivalently: trigonometric (Fourier) interpolation of the filter samples; integer shifts are
   exact rolls; the phase ramp's wrap lies at the frame edge, where the windowed frame is zero);
   *rotation* (degrees, counter-clockwise as displayed, row 0 at the top — the sense of
   ``torch.rot90(x, 1, (-2, -1))``) and *scale* (``H'(f) = H(f/scale)``, a focal-length error) about the
   optical axis, by bilinear resampling (``torch.nn.functional.grid_sample``) of the spectrum referred to
   the frame centre (the optical axis; that spectrum is smooth, the DFT-origin one carries a
   checkerboard phase that interpolation would destroy); *defocus* of the filter plane: quadratic phase
   ``exp(2πj·W20·(ρ/ρ_N)²)`` over the Fourier plane (Goodman, *Fourier Optics* §5.2: an object off the
   front focal plane gives a quadratic phase across the back focal plane), ρ_N = 0.5 cycles/px, W20 in
   waves at the Nyquist radius.
5. :class:`Detector` — intensity ``|c|²`` times ``electrons_per_unit`` (exposure × QE × throughput) plus
   ``dark_e`` mean dark electrons; Poisson shot noise on that mean (``shot_noise``); Gaussian read noise
   (``read_noise_e``) — drawn exactly, or (``noise_model = "normal"``) as the one normal draw
   ``N(λ, λ + σ_r²)`` with the sum's mean and variance, whose skewness ``λ/(λ + σ_r²)^{3/2}`` is at most
   ``2/(3^{3/2} σ_r) ≈ 0.385/σ_r`` over all λ (its maximum at λ = 2σ_r²; 0.038 at 10 e- read noise); clip at 0 and at ``full_well_e`` (saturation); ADC of ``bits`` bits over
   [0, full well] (output re-expressed in electrons, values on the ADC's grid). Random draws come from
   the ``generator`` passed to :meth:`OpticalModel.correlate` — none is ever created here.

Shapes: frames (B, H, W) float32, filters (K, H, W) complex64 (frequency domain, DC at [0, 0]), planes
(B, K, H, W) float32. Filters are processed in chunks of ``chunk``; everything runs on the tensors' device.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields
from functools import lru_cache

import numpy as np
import torch
import torch.nn.functional as F

from ._checks import as_tensor, check_finite
from .errors import CorrelatorError
from .slm import SLM, make_slm

__all__ = ["Detector", "FilterSLM", "FourierLens", "InputSLM", "Misalignment", "OpticalModel"]


# ===================================================================== validation helpers
def _num(value, name: str, *, lo=None, hi=None, lo_open=False, hi_open=False, hint: str = "") -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise CorrelatorError(f"{name}={value!r}: expected a number{hint and ' (' + hint + ')'}")
    v = float(value)
    bad = math.isnan(v)
    if lo is not None:
        bad |= v <= lo if lo_open else v < lo
    if hi is not None:
        bad |= v >= hi if hi_open else v > hi
    if bad:
        lb = "" if lo is None else ("(" if lo_open else "[") + f"{lo}"
        ub = "" if hi is None else f"{hi}" + (")" if hi_open else "]")
        rng = f"{lb or '(-inf'}, {ub or 'inf)'}"
        raise CorrelatorError(f"{name}={value!r}: outside the allowed range {rng}{hint and '; ' + hint}")
    return v


def _int(value, name: str, lo: int, hi: int, hint: str = "") -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise CorrelatorError(
            f"{name}={value!r}: expected an integer in [{lo}, {hi}]{hint and ' (' + hint + ')'}"
        )
    if not lo <= int(value) <= hi:
        raise CorrelatorError(f"{name}={value!r}: outside [{lo}, {hi}]{hint and ' (' + hint + ')'}")
    return int(value)


def _contrast(value, name: str) -> None:
    """A contrast ratio is None/inf (ideal) or a finite amplitude ratio > 1."""
    if value is not None:
        _num(value, name, lo=1.0, lo_open=True, hint="amplitude contrast ratio > 1; None or inf = ideal")


# ===================================================================== stage configs
@dataclass(frozen=True)
class InputSLM:
    """Input (frame) amplitude SLM. All None/0 = ideal (the preprocessed frame is used as the field).

    Attributes:
        levels: gray levels of the drive (e.g. 256 for 8 bits), ≥ 2; None = continuous.
        contrast_ratio: amplitude contrast ratio (> 1; inf = none): the amplitude floor is 1/CR.
        dead_fraction: fraction of dead pixels in [0, 1).
        stuck_on_fraction: of the dead pixels, the fraction stuck on (amplitude 1); the rest are stuck off
            (at the floor). In [0, 1].
    """

    levels: int | None = None
    contrast_ratio: float | None = None
    dead_fraction: float = 0.0
    stuck_on_fraction: float = 0.0

    def __post_init__(self):
        if self.levels is not None:
            _int(self.levels, "input_slm.levels", 2, 1 << 16, "gray levels, e.g. 256; None = continuous")
        _contrast(self.contrast_ratio, "input_slm.contrast_ratio")
        _num(self.dead_fraction, "input_slm.dead_fraction", lo=0.0, hi=1.0, hi_open=True, hint="e.g. 1e-3")
        _num(self.stuck_on_fraction, "input_slm.stuck_on_fraction", lo=0.0, hi=1.0)

    @property
    def active(self) -> bool:
        return self.levels is not None or self.contrast_ratio is not None or self.dead_fraction > 0

    @property
    def floor(self) -> float:
        cr = self.contrast_ratio
        return 0.0 if cr is None or math.isinf(cr) else 1.0 / float(cr)


@dataclass(frozen=True)
class FourierLens:
    """The optical Fourier transform. ``pupil_cutoff``: radius of the circular pupil in cycles/px
    (0 < c; c ≥ √0.5 passes everything), None = unlimited aperture."""

    pupil_cutoff: float | None = None

    def __post_init__(self):
        if self.pupil_cutoff is not None:
            _num(self.pupil_cutoff, "fourier.pupil_cutoff", lo=0.0, lo_open=True, hint="cycles/px, e.g. 0.35")

    @property
    def active(self) -> bool:
        return self.pupil_cutoff is not None


@dataclass(frozen=True)
class FilterSLM:
    """Filter SLM. ``slm``: re-quantise the given (coded) filters to this SLM's values (``slm.nearest``;
    values in SLM units, as :func:`correlator.slm.encode_filter` returns them); None = as given.
    ``contrast_ratio``: amplitude contrast (> 1), leakage ε = 1/CR; None = perfect."""

    slm: SLM | None = None
    contrast_ratio: float | None = None

    def __post_init__(self):
        if self.slm is not None and not isinstance(self.slm, SLM):
            object.__setattr__(self, "slm", make_slm(self.slm))
        _contrast(self.contrast_ratio, "filter_slm.contrast_ratio")

    @property
    def leakage(self) -> float:
        cr = self.contrast_ratio
        return 0.0 if cr is None or math.isinf(cr) else 1.0 / float(cr)

    @property
    def active(self) -> bool:
        return self.slm is not None or self.leakage > 0


@dataclass(frozen=True)
class Misalignment:
    """Filter plane vs Fourier plane (see module docstring for the exact operations).

    Attributes:
        shift_px: (sx, sy) lateral shift of the filter in frequency bins (+x columns, +y rows).
        rotation_deg: rotation about the optical axis, degrees, counter-clockwise as displayed.
        scale: magnification of the filter pattern (> 0; 1 = none).
        defocus_waves: W20, quadratic phase at the Nyquist radius in waves.
    """

    shift_px: tuple[float, float] = (0.0, 0.0)
    rotation_deg: float = 0.0
    scale: float = 1.0
    defocus_waves: float = 0.0

    def __post_init__(self):
        s = self.shift_px
        if not isinstance(s, (tuple, list)) or len(s) != 2:
            raise CorrelatorError(f"misalignment.shift_px={s!r}: expected (sx, sy) in frequency bins")
        sx = _num(s[0], "misalignment.shift_px[0]", hint="frequency bins")
        sy = _num(s[1], "misalignment.shift_px[1]", hint="frequency bins")
        if not (math.isfinite(sx) and math.isfinite(sy)):
            raise CorrelatorError(f"misalignment.shift_px={s!r}: must be finite")
        object.__setattr__(self, "shift_px", (sx, sy))
        _num(self.rotation_deg, "misalignment.rotation_deg", lo=-360.0, hi=360.0)
        _num(self.scale, "misalignment.scale", lo=0.0, lo_open=True, hi=10.0, hint="1 = no scale error")
        _num(self.defocus_waves, "misalignment.defocus_waves", lo=-1e3, hi=1e3, hint="waves at Nyquist")

    @property
    def active(self) -> bool:
        return (
            self.shift_px != (0.0, 0.0)
            or self.rotation_deg != 0
            or self.scale != 1
            or self.defocus_waves != 0
        )


NOISE_MODELS = ("exact", "normal")
"""Detector noise draws (:attr:`Detector.noise_model`)."""


@dataclass(frozen=True)
class Detector:
    """Correlation-plane camera. ``electrons_per_unit`` None = the detector stage is off (planes are the
    optical intensity |c|²); then every other field must keep its default.

    Attributes:
        electrons_per_unit: photo-electrons per unit of |c|² (exposure × QE × throughput), > 0.
        full_well_e: saturation level in e- (> 0); None = no saturation.
        shot_noise: Poisson noise on the mean electron count (signal + dark).
        read_noise_e: Gaussian read noise std in e- (≥ 0).
        noise_model: ``"exact"`` (a Poisson draw per pixel, then the read noise) or ``"normal"`` (shot and
            read noise as one draw ``N(λ, λ + σ_r²)``: the same mean and variance; the sum's skewness is at
            most 0.385/σ_r over all means (module docstring), against 0.1 that the camera's sensor chain
            accepts above 100 e-; on a CPU one 512² normal draw costs ~1 ms, the Poisson draw ~9 ms).
        dark_e: mean dark electrons per pixel per exposure (≥ 0).
        bits: ADC bits over [0, full_well_e] (1..24; needs ``full_well_e``); None = no quantisation.
    """

    electrons_per_unit: float | None = None
    full_well_e: float | None = None
    shot_noise: bool = False
    read_noise_e: float = 0.0
    dark_e: float = 0.0
    bits: int | None = None
    noise_model: str = "exact"

    def __post_init__(self):
        if self.noise_model not in NOISE_MODELS:
            raise CorrelatorError(
                f"detector.noise_model={self.noise_model!r}: expected one of {list(NOISE_MODELS)} "
                '("exact": Poisson per pixel; "normal": shot + read noise as one normal draw)'
            )
        if self.electrons_per_unit is None:
            defaults = {
                "full_well_e": None,
                "shot_noise": False,
                "read_noise_e": 0.0,
                "dark_e": 0.0,
                "bits": None,
                "noise_model": "exact",
            }
            set_ = [k for k, v in defaults.items() if getattr(self, k) != v]
            if set_:
                raise CorrelatorError(
                    f"detector: {', '.join(set_)} set but detector.electrons_per_unit is None; give the "
                    "exposure in photo-electrons per unit intensity (e.g. 1e4) to enable the detector"
                )
            return
        _num(self.electrons_per_unit, "detector.electrons_per_unit", lo=0.0, lo_open=True, hint="e-/unit")
        if self.full_well_e is not None:
            _num(self.full_well_e, "detector.full_well_e", lo=0.0, lo_open=True, hint="e.g. 2e4 e-")
        if not isinstance(self.shot_noise, bool):
            raise CorrelatorError(f"detector.shot_noise={self.shot_noise!r}: expected True or False")
        _num(self.read_noise_e, "detector.read_noise_e", lo=0.0, hint="e- rms, e.g. 10")
        _num(self.dark_e, "detector.dark_e", lo=0.0, hint="mean e- per pixel per exposure")
        if self.bits is not None:
            _int(self.bits, "detector.bits", 1, 24, "ADC bits, e.g. 10")
            if self.full_well_e is None:
                raise CorrelatorError(
                    "detector.bits needs detector.full_well_e (the ADC spans [0, full well])"
                )

    @property
    def active(self) -> bool:
        return self.electrons_per_unit is not None

    @property
    def random(self) -> bool:
        return self.active and (self.shot_noise or self.read_noise_e > 0)


_STAGES = {
    "input_slm": InputSLM,
    "fourier": FourierLens,
    "filter_slm": FilterSLM,
    "misalignment": Misalignment,
    "detector": Detector,
}


# ===================================================================== the model
@dataclass(frozen=True)
class OpticalModel:
    """4f correlator device model (module docstring). ``OpticalModel()`` is the ideal correlator.

    Attributes:
        input_slm, fourier, filter_slm, misalignment, detector: stage configs (all off by default).
        seed: integer seed of the device's fixed defects (dead-pixel map).
        chunk: filters per chunk (memory: B·chunk·H·W complex64 at a time).
    """

    input_slm: InputSLM = field(default_factory=InputSLM)
    fourier: FourierLens = field(default_factory=FourierLens)
    filter_slm: FilterSLM = field(default_factory=FilterSLM)
    misalignment: Misalignment = field(default_factory=Misalignment)
    detector: Detector = field(default_factory=Detector)
    seed: int = 0
    chunk: int = 8

    def __post_init__(self):
        for name, cls in _STAGES.items():
            v = getattr(self, name)
            if isinstance(v, Mapping):
                object.__setattr__(self, name, _stage_from_dict(cls, v, name))
            elif not isinstance(v, cls):
                raise CorrelatorError(f"{name}: expected a {cls.__name__} or a dict, got {type(v).__name__}")
        _int(self.seed, "seed", 0, 2**63 - 1, "device defect seed")
        _int(self.chunk, "chunk", 1, 1 << 20, "filters per chunk, e.g. 8")

    # ----------------------------------------------------------------- config round trip
    @classmethod
    def from_dict(cls, d: Mapping) -> OpticalModel:
        """Build from a nested dict (scenario files): ``{"input_slm": {"levels": 256}, "seed": 3, ...}``."""
        if not isinstance(d, Mapping):
            raise CorrelatorError(f"optics: expected a table/dict, got {type(d).__name__}")
        allowed = {*_STAGES, "seed", "chunk"}
        extra = sorted(set(d) - allowed)
        if extra:
            raise CorrelatorError(f"optics: unknown key(s) {extra}; allowed: {sorted(allowed)}")
        kw = {k: (_stage_from_dict(_STAGES[k], v, k) if k in _STAGES else v) for k, v in d.items()}
        return cls(**kw)

    def to_dict(self) -> dict:
        out = {}
        for name in _STAGES:
            st = (
                asdict(getattr(self, name))
                if name != "filter_slm"
                else {
                    "slm": None if self.filter_slm.slm is None else self.filter_slm.slm.to_dict(),
                    "contrast_ratio": self.filter_slm.contrast_ratio,
                }
            )
            if name == "misalignment":
                st["shift_px"] = list(st["shift_px"])
            out[name] = st
        out["seed"] = self.seed
        out["chunk"] = self.chunk
        return out

    # ----------------------------------------------------------------- stages
    def dead_mask(self, shape: tuple[int, int], device=None) -> tuple[torch.Tensor, torch.Tensor] | None:
        """(stuck_off, stuck_on) boolean (H, W) maps of the input SLM's dead pixels, or None.

        Exactly ``round(dead_fraction·H·W)`` pixels, chosen without replacement by
        ``numpy.random.default_rng(seed)``; the first ``round(stuck_on_fraction·n)`` of them are stuck on.
        """
        s = self.input_slm
        if s.dead_fraction <= 0:
            return None
        off, on = _dead_maps(
            int(shape[0]), int(shape[1]), float(s.dead_fraction), float(s.stuck_on_fraction), self.seed
        )
        return off.to(device), on.to(device)

    def input_field(self, x_pre: torch.Tensor) -> torch.Tensor:
        """Stage 1: the (B, H, W) real amplitude field leaving the input SLM."""
        s = self.input_slm
        if not s.active:
            return x_pre
        lo = x_pre.amin(dim=(-2, -1), keepdim=True)
        hi = x_pre.amax(dim=(-2, -1), keepdim=True)
        u = (x_pre - lo) / (hi - lo).clamp_min(torch.finfo(x_pre.dtype).tiny)
        if s.levels is not None:
            u = torch.round(u * (s.levels - 1)) / (s.levels - 1)
        floor = s.floor
        a = floor + (1.0 - floor) * u
        dm = self.dead_mask(tuple(x_pre.shape[-2:]), x_pre.device)
        if dm is not None:
            off, on = dm
            a = torch.where(off, torch.full_like(a, floor), a)
            a = torch.where(on, torch.ones_like(a), a)
        return a

    def pupil(self, shape: tuple[int, int], device=None) -> torch.Tensor | None:
        """Stage 2: the (H, W) boolean pupil on the unshifted frequency grid, or None."""
        c = self.fourier.pupil_cutoff
        if c is None:
            return None
        return _pupil(int(shape[0]), int(shape[1]), float(c)).to(device)

    def effective_filters(self, filters: torch.Tensor) -> torch.Tensor:
        """Stages 3–4: the (K, H, W) complex64 transmittance the Fourier-plane field actually meets."""
        Hf = filters
        fs = self.filter_slm
        if fs.slm is not None:
            Hf = fs.slm.nearest(Hf)
        if fs.leakage > 0:
            eps = fs.leakage
            if fs.slm is not None:
                full = torch.full((Hf.shape[0], 1, 1), fs.slm.max_amplitude, device=Hf.device)
            else:
                full = Hf.abs().amax(dim=(-2, -1), keepdim=True)
            Hf = (1.0 - eps) * Hf + eps * full.to(Hf.dtype)
        m = self.misalignment
        if not m.active:
            return Hf
        h, w = Hf.shape[-2:]
        if m.rotation_deg != 0 or m.scale != 1:
            Hf = _rotate_scale(Hf, float(m.rotation_deg), float(m.scale))
        if m.shift_px != (0.0, 0.0):
            sx, sy = m.shift_px
            ramp = _shift_ramp(h, w, float(sx), float(sy), str(Hf.device))
            Hf = torch.fft.fft2(torch.fft.ifft2(Hf) * ramp)
        if m.defocus_waves != 0:
            Hf = Hf * _defocus(h, w, float(m.defocus_waves), str(Hf.device))
        return Hf

    def detect(self, intensity: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """Stage 5: intensity planes (any shape) → detector output in photo-electrons (or unchanged)."""
        d = self.detector
        if not d.active:
            return intensity
        if d.random and generator is None:
            raise CorrelatorError(
                "generator: the detector draws shot/read noise but no torch.Generator was passed; pass "
                "generator=torch.Generator(device).manual_seed(seed) for reproducible noise"
            )
        e = intensity * float(d.electrons_per_unit)
        if d.dark_e > 0:
            e = e + float(d.dark_e)
        r2 = float(d.read_noise_e) ** 2
        if d.noise_model == "normal" and d.random:
            z = torch.randn(e.shape, generator=generator, device=e.device, dtype=e.dtype)
            var = e.clamp_min(0.0) if d.shot_noise else torch.zeros_like(e)
            e = e + torch.sqrt_(var.add_(r2)).mul_(z)
        else:
            if d.shot_noise:
                e = torch.poisson(e.clamp_min(0.0), generator=generator)
            if d.read_noise_e > 0:
                e = e + float(d.read_noise_e) * torch.randn(
                    e.shape, generator=generator, device=e.device, dtype=e.dtype
                )
        e = e.clamp_min(0.0)
        if d.full_well_e is not None:
            fw = float(d.full_well_e)
            e = e.clamp_max(fw)
            if d.bits is not None:
                step = fw / (2**d.bits - 1)
                e = torch.round(e / step) * step
        return e

    # ----------------------------------------------------------------- operator
    def correlate(
        self, x_pre, filters, generator: torch.Generator | None = None, *, prepared: bool = False
    ) -> torch.Tensor:
        """Correlation planes of preprocessed frames against frequency-domain filters through the device.

        Args:
            x_pre: (B, H, W) real, already preprocessed frames (:mod:`correlator.preprocess`).
            filters: (K, H, W) complex filters, frequency domain, DC at [0, 0] (coded values for a device).
            generator: torch.Generator on the tensors' device for the detector noise (required if noisy).
            prepared: ``filters`` are already :meth:`effective_filters` output (a bank reuses them across
                frames: the filter SLM's pattern is fixed while it is displayed).

        Returns:
            (B, K, H, W) float32 planes: intensity |c|², or photo-electrons when the detector is on.
        """
        x = as_tensor(x_pre, "x_pre")
        if x.is_complex() or x.ndim != 3:
            raise CorrelatorError(
                f"x_pre: expected real (B, H, W) preprocessed frames, got {tuple(x.shape)} {x.dtype}"
            )
        _check_finite_fast(x, "x_pre")
        f = as_tensor(filters, "filters", device=x.device)
        if f.ndim != 3:
            raise CorrelatorError(
                f"filters: expected (K, H, W) frequency-domain filters, got {tuple(f.shape)}"
            )
        if tuple(f.shape[-2:]) != tuple(x.shape[-2:]):
            raise CorrelatorError(
                f"filters are {tuple(f.shape[-2:])} but frames are {tuple(x.shape[-2:])}; synthesize the filters "
                "at the frame size"
            )
        _check_finite_fast(f, "filters")
        x = x.to(torch.float32)
        f = f.to(torch.complex64)
        B, K = x.shape[0], f.shape[0]
        h, w = x.shape[-2:]
        U = torch.fft.fft2(self.input_field(x))
        P = self.pupil((h, w), x.device)
        if P is not None:
            U = U * P
        out = torch.empty((B, K, h, w), dtype=torch.float32, device=x.device)
        for s in range(0, K, self.chunk):
            Hc = f[s : s + self.chunk]
            if not prepared:
                Hc = self.effective_filters(Hc)
            c = torch.fft.ifft2(U[:, None] * Hc[None])
            inten = c.real * c.real + c.imag * c.imag
            out[:, s : s + self.chunk] = self.detect(inten, generator)
        return out


def _check_finite_fast(t: torch.Tensor, name: str) -> None:
    """Exact NaN/inf check at the cost of one sum: a sum of finite values is finite unless it overflows,
    and only then (or for a real NaN/inf) the element-wise check runs. ``isfinite`` on complex tensors is
    ~20-60x slower than this on a CPU (8 x 512² complex64: ~50 ms vs ~3 ms)."""
    r = torch.view_as_real(t.resolve_conj()) if t.is_complex() else t
    if t.numel() == 0 or not bool(torch.isfinite(r.sum())):
        check_finite(r, name)


def _stage_from_dict(cls, d, name: str):
    if isinstance(d, cls):
        return d
    if not isinstance(d, Mapping):
        raise CorrelatorError(f"optics.{name}: expected a table/dict, got {type(d).__name__}")
    allowed = {f.name for f in fields(cls)}
    extra = sorted(set(d) - allowed)
    if extra:
        raise CorrelatorError(f"optics.{name}: unknown key(s) {extra}; allowed: {sorted(allowed)}")
    kw = dict(d)
    if cls is Misalignment and "shift_px" in kw and isinstance(kw["shift_px"], list):
        kw["shift_px"] = tuple(kw["shift_px"])
    return cls(**kw)


# ===================================================================== cached geometry
@lru_cache(maxsize=16)
def _dead_maps(h: int, w: int, frac: float, on_frac: float, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    rng = np.random.default_rng(seed)
    n = round(frac * h * w)
    idx = rng.choice(h * w, size=n, replace=False)
    n_on = round(on_frac * n)
    on = np.zeros(h * w, dtype=bool)
    off = np.zeros(h * w, dtype=bool)
    on[idx[:n_on]] = True
    off[idx[n_on:]] = True
    return torch.from_numpy(off.reshape(h, w)), torch.from_numpy(on.reshape(h, w))


def _freqs(h: int, w: int) -> tuple[torch.Tensor, torch.Tensor]:
    fy = torch.fft.fftfreq(h, dtype=torch.float64)[:, None]
    fx = torch.fft.fftfreq(w, dtype=torch.float64)[None, :]
    return fy, fx


@lru_cache(maxsize=16)
def _pupil(h: int, w: int, cutoff: float) -> torch.Tensor:
    fy, fx = _freqs(h, w)
    return (fy * fy + fx * fx) <= cutoff * cutoff


@lru_cache(maxsize=16)
def _defocus(h: int, w: int, waves: float, device: str) -> torch.Tensor:
    fy, fx = _freqs(h, w)
    rho2 = (fy * fy + fx * fx) / 0.25
    return torch.polar(torch.ones_like(rho2), 2 * math.pi * waves * rho2).to(torch.complex64).to(device)


@lru_cache(maxsize=16)
def _shift_ramp(h: int, w: int, sx: float, sy: float, device: str) -> torch.Tensor:
    y = torch.arange(h, dtype=torch.float64)[:, None]
    x = torch.arange(w, dtype=torch.float64)[None, :]
    phase = 2 * math.pi * (sx * x / w + sy * y / h)
    return torch.polar(torch.ones_like(phase), phase).to(torch.complex64).to(device)


@lru_cache(maxsize=16)
def _centre_phase(h: int, w: int, device: str) -> torch.Tensor:
    """exp(+2πj(k·cy/H + l·cx/W)), (cy, cx) = (H//2, W//2), the optical axis' index.

    A frame whose content is centred on the axis has DFT ``X = X_axis·conj(cph)``; the filter that gives
    its peak at plane index 0 is ``H = H_axis·cph``. ``H·conj(cph)`` is therefore the filter referred to
    the optical axis — the smooth pattern the physical filter SLM carries, which is what rotates."""
    k = torch.arange(h, dtype=torch.float64)[:, None]
    l_ = torch.arange(w, dtype=torch.float64)[None, :]
    phase = 2 * math.pi * (k * (h // 2) / h + l_ * (w // 2) / w)
    return torch.polar(torch.ones_like(phase), phase).to(torch.complex64).to(device)


def _rotate_scale(Hf: torch.Tensor, angle_deg: float, scale: float) -> torch.Tensor:
    """H'(f) = H(R(−θ) f / scale) about DC, frequencies in cycles/px, bilinear, zero outside the grid."""
    K, h, w = Hf.shape
    dev = Hf.device
    cph = _centre_phase(h, w, str(dev))
    Hc = torch.fft.fftshift(Hf * torch.conj(cph), dim=(-2, -1))  # smooth spectrum, DC at (h//2, w//2)
    img = torch.stack([Hc.real, Hc.imag], dim=1)  # (K, 2, h, w)
    # output pixel (i, j) ↔ frequency (fy, fx) = ((i − h//2)/h, (j − w//2)/w) cycles/px
    fy = (torch.arange(h, dtype=torch.float64) - h // 2) / h
    fx = (torch.arange(w, dtype=torch.float64) - w // 2) / w
    FY, FX = torch.meshgrid(fy, fx, indexing="ij")
    t = math.radians(angle_deg)
    # Counter-clockwise as displayed (rows down) is the rotation (x, y) → (x cos t + y sin t, −x sin t + y cos t);
    # the source of output f is its inverse image: R(−t) f / scale.
    c, s = math.cos(t), math.sin(t)
    sx = (c * FX - s * FY) / scale
    sy = (s * FX + c * FY) / scale
    # source index → grid_sample coordinates (align_corners=True: −1 ↔ index 0, +1 ↔ index n−1)
    jx = sx * w + w // 2
    iy = sy * h + h // 2
    grid = torch.stack([2 * jx / (w - 1) - 1, 2 * iy / (h - 1) - 1], dim=-1).to(torch.float32).to(dev)
    out = F.grid_sample(
        img, grid[None].expand(K, h, w, 2), mode="bilinear", padding_mode="zeros", align_corners=True
    )
    Ho = torch.complex(out[:, 0], out[:, 1])
    return torch.fft.ifftshift(Ho, dim=(-2, -1)) * cph
