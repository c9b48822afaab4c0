"""The correlation operator: frames against a bank of frequency-domain filters.

Ideal (digital) correlator, ``optics=None``:  plane = |IFFT2( FFT2(pre(frame)) · H )|²

``pre`` is :mod:`correlator.preprocess` (the same zero-mean + window the filters were trained with) and
``H`` a frequency-domain filter (DC at [0, 0]). A filter is Hermitian (H(−f) = conj H(f)) when its spatial
response is real — every OT-MACH filter of real views is — and then the correlation is real and is computed
exactly on the half spectrum (``rfft2``/``irfft2``), at about half the cost. Non-Hermitian filters (e.g. after
SLM coding) take the full complex path. ``optics`` replaces the ideal operator with a device model
(:class:`correlator.optics.OpticalModel`), which receives the *preprocessed* frames.

:func:`match` streams a bank through the correlator in chunks of filters (planes of one chunk stay in
cache) and reduces each chunk to its peaks, so a K = 1024 bank never holds K planes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from ._checks import as_tensor, check_finite, real_images
from ._fft import FullSpectrumIFFT, HalfSpectrumIFFT
from .errors import CorrelatorError
from .otmach import is_hermitian
from .peaks import Peaks, find_peaks, peaks_of_amplitude
from .preprocess import DEFAULT_PREPROCESS, Preprocess


@dataclass(frozen=True, eq=False)
class PreparedFilters:
    """A filter stack checked once and laid out for the ideal hot path.

    Attributes:
        full: (K, H, W) complex64 filters as given (frequency domain, DC at [0, 0]).
        half: (K, H, W//2+1) complex64 half spectrum when ``hermitian``, else None.
        hermitian: every filter has a real spatial response.
    """

    full: torch.Tensor
    half: torch.Tensor | None
    hermitian: bool
    _effective: dict = field(default_factory=dict, repr=False)

    def effective(self, optics) -> torch.Tensor:
        """The filters as the device's filter SLM shows them (``optics.effective_filters``), computed once
        per optical model and kept: the SLM pattern and its misalignment are fixed while a bank is loaded."""
        key = id(optics)
        hit = self._effective.get(key)
        if hit is None or hit[0] is not optics:
            with torch.no_grad():
                hit = (optics, optics.effective_filters(self.full.to(torch.complex64)))
            self._effective[key] = hit
        return hit[1]

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(self.full.shape)

    def __len__(self) -> int:
        return self.full.shape[0]

    def chunk(self, start: int, stop: int) -> PreparedFilters:
        half = None if self.half is None else self.half[start:stop]
        sub = PreparedFilters(self.full[start:stop], half, self.hermitian)
        for key, (optics, eff) in self._effective.items():
            sub._effective[key] = (optics, eff[start:stop])
        return sub

    def select(self, indices) -> PreparedFilters:
        """The filters at ``indices`` (a sequence or tensor of ints), in that order (cached device views kept)."""
        t = torch.as_tensor(indices, dtype=torch.long)
        half = None if self.half is None else self.half[t]
        sub = PreparedFilters(self.full[t], half, self.hermitian)
        for key, (optics, eff) in self._effective.items():
            sub._effective[key] = (optics, eff[t])
        return sub

    def to(self, device) -> PreparedFilters:
        half = None if self.half is None else self.half.to(device)
        return PreparedFilters(self.full.to(device), half, self.hermitian)


def prepare_filters(filters, *, device=None) -> PreparedFilters:
    """Validate a (K, H, W) (or (H, W)) complex frequency-domain filter stack once, for repeated use."""
    if isinstance(filters, PreparedFilters):
        return filters if device is None else filters.to(device)
    f = as_tensor(filters, "filters", device=device)
    if f.ndim == 2:
        f = f.unsqueeze(0)
    if f.ndim != 3:
        raise CorrelatorError(f"filters: expected shape (K, H, W), got {tuple(f.shape)}")
    if not f.is_complex():
        f = f.to(torch.complex64)
    check_finite(f, "filters")
    if f.dtype == torch.complex128 and not f.requires_grad:
        f = f.to(torch.complex64)
    herm = is_hermitian(f.detach())
    half = f[..., : f.shape[-1] // 2 + 1].contiguous() if herm else None
    return PreparedFilters(f, half, herm)


def _check_pair(x: torch.Tensor, bank: PreparedFilters) -> None:
    if tuple(x.shape[-2:]) != tuple(bank.full.shape[-2:]):
        raise CorrelatorError(
            f"frames are {tuple(x.shape[-2:])} but filters are {tuple(bank.full.shape[-2:])}; synthesize the "
            "filters at the frame size (or crop/pad the frames to it)"
        )


def _ideal(x_pre: torch.Tensor, bank: PreparedFilters) -> torch.Tensor:
    H, W = x_pre.shape[-2:]
    if bank.hermitian:
        X = torch.fft.rfft2(x_pre)
        c = torch.fft.irfft2(X[:, None] * bank.half[None].to(X.dtype), s=(H, W))
        return c * c
    X = torch.fft.fft2(x_pre)
    c = torch.fft.ifft2(X[:, None] * bank.full[None].to(X.dtype))
    return c.real * c.real + c.imag * c.imag


def correlate(
    frames,
    filters,
    optics=None,
    *,
    preprocess: Preprocess = DEFAULT_PREPROCESS,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Correlate frames with filters.

    Args:
        frames: (B, H, W) real raw frames (numpy or torch); (H, W) is one frame.
        filters: (K, H, W) complex frequency-domain filters (DC at [0, 0]) or a :class:`PreparedFilters`.
        optics: None for the ideal correlator, else an object with
            ``correlate(x_pre, filters, generator) -> (B, K, H, W)`` (:class:`correlator.optics.OpticalModel`).
        preprocess: the preprocessing shared with synthesis.
        generator: torch.Generator for the device model's noise (ignored by the ideal correlator).

    Returns:
        (B, K, H, W) float32 intensity planes (float64 only when float64 frames or complex128 filters take
        part in autograd, for gradient checks).
    """
    bank = prepare_filters(filters)
    x = real_images(frames, "frames", layout="(B, H, W)", device=bank.full.device)
    _check_pair(x, bank)
    if x.dtype == torch.float64 and not (
        x.requires_grad or bank.full.requires_grad or bank.full.dtype == torch.complex128
    ):
        x = x.to(torch.float32)  # float32/complex64 hot path; float64 only for gradient checks
    x_pre = preprocess(x)
    if optics is not None:
        return optics.correlate(x_pre, bank.full, generator=generator)
    return _ideal(x_pre, bank)


def match(
    frames,
    filters,
    optics=None,
    *,
    chunk: int = 8,
    preprocess: Preprocess = DEFAULT_PREPROCESS,
    generator: torch.Generator | None = None,
    **peak_kwargs,
) -> Peaks:
    """Correlate frames against a filter bank and return only the peaks, streaming over filter chunks.

    Args:
        frames: (B, H, W) real raw frames.
        filters: (K, H, W) complex filters or :class:`PreparedFilters` (prepare once for repeated calls).
        optics: device model as in :func:`correlate`, or None (ideal). Its effective filter-SLM pattern is
            computed once per (bank, model) and reused across calls.
        chunk: filters per chunk (4–16 keeps one chunk's planes in cache on a CPU; larger on a GPU).
        peak_kwargs: passed to :func:`correlator.find_peaks` (k, exclusion, sidelobe, psr_threshold, ...).

    Returns:
        :class:`Peaks` with fields of shape (B, K) (or (B, K, k)).
    """
    if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1:
        raise CorrelatorError(f"chunk={chunk!r}: expected a positive integer number of filters per chunk")
    bank = prepare_filters(filters)
    x = real_images(frames, "frames", layout="(B, H, W)", device=bank.full.device)
    _check_pair(x, bank)
    x_pre = preprocess(x)
    parts = []
    single = peak_kwargs.get("k", 1) == 1 and set(peak_kwargs) <= {
        "k",
        "exclusion",
        "sidelobe",
        "psr_threshold",
        "subpixel",
    }
    with torch.no_grad():
        if optics is None and bank.hermitian and x.device.type == "cpu" and single:
            return _match_cpu_hermitian(x_pre, bank, chunk, peak_kwargs)
        if (
            optics is None
            and not bank.hermitian
            and x.device.type == "cpu"
            and bank.full.dtype == torch.complex64
        ):
            return _match_cpu_complex(x_pre, bank, chunk, peak_kwargs)
        if optics is None and bank.hermitian:
            X = torch.fft.rfft2(x_pre)
            H, W = x_pre.shape[-2:]
            for s in range(0, len(bank), chunk):
                c = torch.fft.irfft2(X[:, None] * bank.half[None, s : s + chunk], s=(H, W))
                parts.append(find_peaks(c.mul_(c), **peak_kwargs))
        else:
            for s in range(0, len(bank), chunk):
                if optics is None:
                    planes = _ideal(x_pre, bank.chunk(s, s + chunk))
                else:  # the filter-SLM pattern is computed once per (bank, model), see PreparedFilters
                    eff = bank.effective(optics)[s : s + chunk]
                    planes = optics.correlate(x_pre, eff, generator, prepared=True)
                parts.append(find_peaks(planes, **peak_kwargs))
    return Peaks.cat(parts, dim=1)


def _match_cpu_complex(x_pre: torch.Tensor, bank: PreparedFilters, chunk: int, peak_kwargs: dict) -> Peaks:
    """CPU path for general complex (non-Hermitian) banks: numpy products into a reused c2c input buffer
    (:class:`~correlator._fft.FullSpectrumIFFT`, pocketfft), intensity ``|c|^2`` into a float32 array, then
    :func:`find_peaks`. Same planes as
    :func:`_ideal` to float32 rounding (tested); the 1/(H·W) is folded into the frame spectrum."""
    B, H, W = x_pre.shape
    X = (torch.fft.fft2(x_pre.to(torch.float32)) / (H * W)).to(torch.complex64).numpy()
    full = bank.full.numpy()
    K = len(bank)
    n = min(chunk, K)
    parts = []
    for s in range(0, K, n):
        m = min(n, K - s)
        ifft = FullSpectrumIFFT(m, H, W)
        inten = np.empty((B, m, H, W), dtype=np.float32)
        for b in range(B):
            np.multiply(X[b], full[s : s + m], out=ifft.input())
            c = ifft.run()
            np.multiply(c.real, c.real, out=inten[b])
            inten[b] += c.imag * c.imag
        parts.append(find_peaks(torch.from_numpy(inten), **peak_kwargs))
    return Peaks.cat(parts, dim=1)


def _match_cpu_hermitian(x_pre: torch.Tensor, bank: PreparedFilters, chunk: int, peak_kwargs: dict) -> Peaks:
    """CPU hot path: numpy products into a reused FFTW input buffer, amplitude-plane peaks (no squaring).

    The 1/(H·W) of the inverse FFT is folded into the frame spectrum once per frame.
    """
    B, H, W = x_pre.shape
    kw = {k: v for k, v in peak_kwargs.items() if k != "k"}
    X = (torch.fft.rfft2(x_pre.to(torch.float32)) / (H * W)).to(torch.complex64).numpy()
    half = bank.half.numpy() if bank.half.dtype == torch.complex64 else bank.half.to(torch.complex64).numpy()
    K = len(bank)
    n = min(chunk, K)
    out = {f: [] for f in Peaks.__dataclass_fields__}
    for b in range(B):
        row = {f: [] for f in Peaks.__dataclass_fields__}
        for s in range(0, K, n):
            m = min(n, K - s)
            ifft = HalfSpectrumIFFT(m, H, W)
            np.multiply(X[b], half[s : s + m], out=ifft.input())
            p = peaks_of_amplitude(ifft.run(), **kw)
            for f in row:
                row[f].append(getattr(p, f))
        for f in out:
            out[f].append(torch.cat(row[f]))
    return Peaks(**{f: torch.stack(v) for f, v in out.items()})
