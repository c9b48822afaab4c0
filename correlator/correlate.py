"""The correlation operator: frames against a bank of frequency-domain filters.

Ideal (digital) correlator, ``optics=None``:  plane = |IFFT2( FFT2(pre(frame)) · H )|²

``pre`` is :mod:`correlator.preprocess` (the same zero-mean + window the filters were trained with) and
``H`` a frequency-domain filter (DC at [0, 0]). A filter is Hermitian (H(−f) = conj H(f)) when its spatial
response is real — every OT-MACH filter of real views is — and then the correlation is real and is computed
exactly on the half spectrum (``rfft2``/``irfft2``), at about half the cost. Non-Hermitian filters (e.g. after
SLM coding) take the full complex path. ``optics`` replaces the ideal operator with a device model
(:class:`correlator.optics.OpticalModel`), which receives the *preprocessed* frames.

**Prepared once.** :func:`prepare_filters` checks a stack once and stores it in the form the hot path reads
(:class:`PreparedFilters`): Hermitian filters as their half spectra only (K × H × (W/2+1) complex64, 1.07 GB
for K = 1024 at 512²), SLM-coded filters as their SLM codes (``slm=``: int8 drive codes of the 8-bit real
SLM, 256 MB for K = 1024) expanded to values one chunk at a time, other filters as given. A raw tensor
passed to :func:`match` / :func:`correlate` is prepared once and remembered (a small identity cache keyed
by the tensor's memory, shape, strides, dtype and in-place version counter, holding a reference so that
memory cannot be reused under the key); passing it again costs a dictionary lookup (measured: the
Hermitian check alone was 93 of 148 ms a call before). numpy arrays are remembered only when read-only
(numpy has no version counter to see an in-place write).

**Bounded memory.** :func:`match` streams the bank in chunks of filters and reduces each chunk to its
peaks at once; no (B, K, H, W) tensor exists unless the caller asks for planes (:func:`correlate`). The
device model's effective filters are cached for a bank up to 512 MB and computed per chunk beyond that.

**CPU hot paths** (:func:`match`, :func:`correlate` with ``optics=None``): the frame spectrum once per call
(1/(H·W) folded in), then per chunk a numpy product into a reused buffer — with the coded int8 codes
directly, their scale folded into the frame spectrum — and a batched inverse FFT into a reused output:
FFTW ``c2r`` for Hermitian banks, pocketfft ``c2c`` for the others (:mod:`correlator._fft`). Peaks come
from the *field* (the signed real or the complex amplitude; :func:`correlator.peaks.peaks_of_field`):
Lanczos sub-pixel on the field is unbiased for every filter family, where √I was not (docs/correlator.md).
"""

from __future__ import annotations

import threading
from collections import OrderedDict

import numpy as np
import scipy.fft
import torch

from ._checks import as_tensor, check_finite, real_images
from ._fft import FullSpectrumIFFT, HalfSpectrumIFFT
from .errors import CorrelatorError
from .peaks import PeakModel, Peaks, _check_model, find_peaks, peak_model, peaks_of_field
from .preprocess import DEFAULT_PREPROCESS, Preprocess

EFFECTIVE_CACHE_BYTES = 512 << 20  # device-model filters cached per bank up to this size
_CACHE_BYTES = 512 << 20  # raw filter tensors the identity cache may keep alive, in all
_CACHE_ENTRIES = 8
_WINDOW_KW = {"k", "exclusion", "sidelobe", "psr_threshold", "subpixel"}


class PreparedFilters:
    """A filter stack checked once and stored in the form the hot path reads (one of three).

    Attributes:
        half: (K, H, W//2+1) complex half spectra when ``hermitian`` (the rest is their conjugate mirror),
            else None.
        codes: (K, H, W) SLM codes (int8 / int16 / uint8) when the bank was prepared with its ``slm``, else
            None; value = ``codes · code_scale`` (real linear SLMs) or ``lut[codes]``.
        hermitian: every filter has a real spatial response (``half`` holds it).
        model: the filters' :class:`~correlator.peaks.PeakModel` for the ``"model"`` sub-pixel fit, or None.

    ``full`` (K, H, W) complex is available for every form but *materialised* on access for the half and
    coded forms; the hot paths use :meth:`full_chunk` instead.
    """

    def __init__(
        self,
        *,
        shape: tuple[int, int, int],
        half: torch.Tensor | None = None,
        full: torch.Tensor | None = None,
        codes: torch.Tensor | None = None,
        lut: torch.Tensor | None = None,
        code_scale: float | None = None,
        model: PeakModel | None = None,
        _effective: dict | None = None,
    ):
        if sum(v is not None for v in (half, full, codes)) != 1:
            raise CorrelatorError("PreparedFilters: give exactly one of half, full or codes")
        if codes is not None and (lut is None) == (code_scale is None):
            raise CorrelatorError("PreparedFilters: codes need exactly one of lut or code_scale")
        self._shape = tuple(int(v) for v in shape)
        self.half, self._full, self.codes, self.lut, self.code_scale = half, full, codes, lut, code_scale
        self.model = model
        self._effective = {} if _effective is None else _effective
        self._parent: tuple[PreparedFilters, object] | None = None  # (stack, take) of a chunk / select

    # ----------------------------------------------------------------- form
    @property
    def hermitian(self) -> bool:
        return self.half is not None

    @property
    def coded(self) -> bool:
        return self.codes is not None

    @property
    def shape(self) -> tuple[int, int, int]:
        return self._shape

    def __len__(self) -> int:
        return self._shape[0]

    def __repr__(self) -> str:
        form = "half" if self.hermitian else "codes" if self.coded else "full"
        return f"PreparedFilters(K={len(self)}, {self._shape[1]}x{self._shape[2]}, {form}, model={self.model is not None})"

    @property
    def _store(self) -> torch.Tensor:
        return next(t for t in (self.half, self._full, self.codes) if t is not None)

    @property
    def device(self) -> torch.device:
        return self._store.device

    @property
    def dtype(self) -> torch.dtype:
        """Complex dtype of the filter values."""
        if self.coded:
            return torch.complex64
        return self._store.dtype

    @property
    def nbytes(self) -> int:
        """Bytes held (the stored form, plus the peak model)."""
        n = self._store.numel() * self._store.element_size()
        return n + (0 if self.model is None else self.model.templates.numel() * 4)

    @property
    def full(self) -> torch.Tensor:
        """(K, H, W) complex filter values (materialised for the half and coded forms: K·H·W·8 bytes)."""
        return self._full if self._full is not None else self.full_chunk(0, len(self))

    def full_chunk(self, start: int, stop: int) -> torch.Tensor:
        """(stop − start, H, W) complex filter values of filters ``start:stop``."""
        if self._full is not None:
            return self._full[start:stop]
        if self.half is not None:
            return _full_from_half(self.half[start:stop], self._shape[2])
        c = self.codes[start:stop]
        if self.code_scale is not None:
            return (c.to(torch.float32) * self.code_scale).to(torch.complex64)
        return self.lut[c.long()]

    # ----------------------------------------------------------------- device model
    def effective_chunk(self, optics, start: int, stop: int) -> torch.Tensor:
        """Filters ``start:stop`` as the device's filter SLM shows them (``optics.effective_filters``).
        The whole bank's are computed once per optical model and kept while they fit in
        :data:`EFFECTIVE_CACHE_BYTES` (the SLM pattern is fixed while a bank is loaded); beyond that they are
        computed per chunk, so memory stays bounded for any K."""
        key = id(optics)
        hit = self._effective.get(key)
        if hit is not None and hit[0] is optics:
            return hit[1][start:stop]
        K, H, W = self._shape
        if self._parent is not None:  # a subset: the stack it came from computes (and keeps) them once
            parent, take = self._parent
            if len(parent) * H * W * 8 <= EFFECTIVE_CACHE_BYTES:
                eff = take(parent.effective_chunk(optics, 0, len(parent)))
                self._effective[key] = (optics, eff)
                return eff[start:stop]
        with torch.no_grad():
            if K * H * W * 8 <= EFFECTIVE_CACHE_BYTES:
                eff = torch.empty((K, H, W), dtype=torch.complex64, device=self.device)
                for s in range(0, K, 16):
                    eff[s : s + 16] = optics.effective_filters(self.full_chunk(s, s + 16).to(torch.complex64))
                self._effective[key] = (optics, eff)
                return eff[start:stop]
            return optics.effective_filters(self.full_chunk(start, stop).to(torch.complex64))

    def effective(self, optics) -> torch.Tensor:
        """(K, H, W) :meth:`effective_chunk` of the whole bank (materialised)."""
        return self.effective_chunk(optics, 0, len(self))

    # ----------------------------------------------------------------- subsets
    def _sub(self, take, k: int) -> PreparedFilters:
        eff = {key: (o, take(e)) for key, (o, e) in self._effective.items()}
        sub = PreparedFilters(
            shape=(k, *self._shape[1:]),
            half=None if self.half is None else take(self.half),
            full=None if self._full is None else take(self._full),
            codes=None if self.codes is None else take(self.codes),
            lut=self.lut,
            code_scale=self.code_scale,
            model=None
            if self.model is None
            else PeakModel(take(self.model.templates), self.model.per_px, self.model.radius),
            _effective=eff,
        )
        sub._parent = (
            (self, take) if self._parent is None else (self._parent[0], _compose(self._parent[1], take))
        )
        return sub

    def chunk(self, start: int, stop: int) -> PreparedFilters:
        """Filters ``start:stop`` (views; cached device views kept)."""
        k = len(range(*slice(start, stop).indices(len(self))))
        return self._sub(lambda t: t[start:stop], k)

    def select(self, indices) -> PreparedFilters:
        """The filters at ``indices`` (a sequence or tensor of ints), in that order (cached device views kept)."""
        t = torch.as_tensor(indices, dtype=torch.long)
        if t.ndim != 1 or (t.numel() and (int(t.min()) < -len(self) or int(t.max()) >= len(self))):
            raise CorrelatorError(f"select: indices must be a 1-D sequence within 0..{len(self) - 1}")
        return self._sub(lambda x: x[t.to(x.device)], int(t.numel()))

    def to(self, device) -> PreparedFilters:
        dev = torch.device(device)
        return PreparedFilters(
            shape=self._shape,
            half=None if self.half is None else self.half.to(dev),
            full=None if self._full is None else self._full.to(dev),
            codes=None if self.codes is None else self.codes.to(dev),
            lut=None if self.lut is None else self.lut.to(dev),
            code_scale=self.code_scale,
            model=self.model,
        )

    def with_model(self, model: PeakModel | None) -> PreparedFilters:
        """The same filters with ``model`` as their peak model (one template per filter)."""
        _check_model(model, len(self))
        out = self._sub(lambda t: t, len(self))
        out.model = model
        return out


def _full_from_half(half: torch.Tensor, W: int) -> torch.Tensor:
    """(k, H, W) spectra of Hermitian filters from their (k, H, W//2+1) halves: H(f) = conj H(−f)."""
    H, n = half.shape[-2], half.shape[-1]
    rows = (-torch.arange(H, device=half.device)) % H
    cols = torch.arange(W - n, 0, -1, device=half.device)
    rest = half[..., rows[:, None], cols[None, :]].conj()
    return torch.cat([half, rest], dim=-1)


def _is_hermitian(f: torch.Tensor, rtol: float = 1e-5, step: int = 16) -> bool:
    """:func:`correlator.otmach.is_hermitian` over the whole stack, evaluated ``step`` filters at a time
    (its temporaries are ~5 copies of what it checks)."""
    diff = scale = 0.0
    for s in range(0, f.shape[0], step):
        c = f[s : s + step]
        flipped = torch.roll(torch.flip(c, dims=(-2, -1)), shifts=(1, 1), dims=(-2, -1))
        diff = max(diff, float((c - torch.conj(flipped)).abs().amax()))
        scale = max(scale, float(c.abs().amax()))
    return diff <= rtol * max(scale, 1e-30)


# ===================================================================== the identity cache
_cache_lock = threading.Lock()
_cache: OrderedDict = OrderedDict()


def _cache_key(t: torch.Tensor, extra) -> tuple:
    return (
        t.data_ptr(),
        t.storage_offset(),
        tuple(t.shape),
        tuple(t.stride()),
        t.dtype,
        str(t.device),
        t._version,
        extra,
    )


def _cached(filters, extra):
    """(key, hit) for a raw stack the cache may hold: torch tensors without grad, read-only numpy arrays."""
    if isinstance(filters, np.ndarray):
        if filters.flags.writeable:
            return None, None
        ai = filters.__array_interface__
        key = ("numpy", ai["data"][0], filters.shape, filters.strides, filters.dtype.str, extra)
    elif isinstance(filters, torch.Tensor) and not filters.requires_grad:
        key = _cache_key(filters, extra)
    else:
        return None, None
    if filters.nbytes > _CACHE_BYTES // 2:
        return None, None
    with _cache_lock:
        hit = _cache.get(key)
        if hit is not None:
            _cache.move_to_end(key)
            return key, hit[1]
    return key, None


def _remember(key, filters, prepared: PreparedFilters) -> None:
    with _cache_lock:
        _cache[key] = (filters, prepared)  # the reference keeps the memory under the key alive
        total = sum(v[0].nbytes for v in _cache.values())
        while len(_cache) > _CACHE_ENTRIES or (total > _CACHE_BYTES and len(_cache) > 1):
            _, (old, _) = _cache.popitem(last=False)
            total -= old.nbytes


def clear_cache() -> None:
    """Forget every remembered raw filter tensor (and release the references the cache holds)."""
    with _cache_lock:
        _cache.clear()


def prepare_filters(
    filters,
    *,
    device=None,
    slm=None,
    mean_views=None,
    model: PeakModel | None = None,
    preprocess: Preprocess = DEFAULT_PREPROCESS,
) -> PreparedFilters:
    """Validate a (K, H, W) (or (H, W)) complex frequency-domain filter stack once, for repeated use.

    Args:
        filters: the stack (torch or numpy), or a :class:`PreparedFilters` (returned as is, moved to
            ``device``).
        device: where the prepared form lives (default: the input's).
        slm: the :class:`correlator.slm.SLM` the filters are coded for: they are then held as its codes
            (every value must be one the SLM realises; :meth:`correlator.slm.SLM.index_of`).
        mean_views: (K, H, W) or (H, W) raw mean training views: builds the filters' peak model
            (:func:`correlator.peaks.peak_model`, ~40 ms a 512² filter) for the ``"model"`` sub-pixel fit.
        model: a ready :class:`~correlator.peaks.PeakModel` instead (e.g. stored with a bank).
        preprocess: the preprocessing of ``mean_views`` (the one shared with synthesis).

    A raw tensor prepared without ``mean_views`` / ``model`` is remembered (module docs): the next call with
    the same, unmodified tensor returns the same object.
    """
    if isinstance(filters, PreparedFilters):
        out = filters if device is None else filters.to(device)
    else:
        extra = (str(device), None if slm is None else (slm.kind, slm.params, slm.name))
        key, hit = (None, None) if (mean_views is not None or model is not None) else _cached(filters, extra)
        if hit is not None:
            return hit
        out = _prepare(filters, device, slm)
        if key is not None:
            _remember(key, filters, out)
    if mean_views is not None:
        if model is not None:
            raise CorrelatorError("prepare_filters: give mean_views or model, not both")
        m = as_tensor(mean_views, "mean_views")
        m = m[None].expand(len(out), -1, -1) if m.ndim == 2 else m
        if m.ndim != 3 or m.shape[0] != len(out):
            raise CorrelatorError(
                f"mean_views: expected (H, W) or ({len(out)}, H, W) (one per filter), got {tuple(m.shape)}"
            )
        parts = [  # one chunk of filter values at a time: never the whole (K, H, W) complex stack
            peak_model(out.full_chunk(s, s + 16).cpu(), m[s : s + 16], preprocess=preprocess)
            for s in range(0, len(out), 16)
        ]
        model = PeakModel(torch.cat([p.templates for p in parts]), parts[0].per_px, parts[0].radius)
    if model is not None:
        out = out.with_model(model)
    return out


def _prepare(filters, device, slm) -> PreparedFilters:
    if isinstance(filters, np.ndarray) and not filters.flags.writeable:
        filters = np.array(filters)  # torch refuses to wrap read-only memory silently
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
    K, H, W = f.shape
    if slm is not None:
        return _prepare_codes(f, slm)
    with torch.no_grad():
        herm = _is_hermitian(f.detach())
    if herm:
        return PreparedFilters(shape=(K, H, W), half=f[..., : W // 2 + 1].contiguous())
    return PreparedFilters(shape=(K, H, W), full=f if f.requires_grad else f.contiguous())


def _prepare_codes(f: torch.Tensor, slm) -> PreparedFilters:
    """The coded form: codes as small ints; values ``codes·scale`` for a real SLM whose values are a
    linear function of its drive code through zero (bipolar real, amplitude-only), else a lookup table."""
    from .slm import SLM

    if not isinstance(slm, SLM):
        raise CorrelatorError(f"slm: expected a correlator.slm.SLM, got {type(slm).__name__}")
    K, H, W = f.shape
    vals = slm.values
    lin = _linear_code(vals)
    offset = 0 if lin is None else lin[0]
    lo, hi = -offset, len(vals) - 1 - offset
    dt = next(
        t
        for t in (torch.int8, torch.uint8, torch.int16, torch.int32)
        if torch.iinfo(t).min <= lo and hi <= torch.iinfo(t).max
    )
    codes = torch.empty((K, H, W), dtype=dt, device=f.device)
    for s in range(0, K, 16):  # int64 indices one chunk at a time: a (K, H, W) int64 would be 8 B a pixel
        codes[s : s + 16] = slm.index_of(f[s : s + 16].detach(), name="filters") - offset
    if lin is not None:
        return PreparedFilters(shape=(K, H, W), codes=codes, code_scale=float(lin[1]))
    lut = torch.tensor(np.array(vals, dtype=np.complex64), device=f.device)
    return PreparedFilters(shape=(K, H, W), codes=codes, lut=lut)


def _linear_code(values: np.ndarray) -> tuple[int, float] | None:
    """(offset, scale) with ``values[i] == (i − offset)·scale`` to float32 rounding, for real value sets
    through zero (bipolar real: offset 127, scale 1/127; amplitude-only: 0, 1/255), else None."""
    v = np.asarray(values)
    if len(v) < 2 or np.any(v.imag != 0):
        return None
    re = v.real.astype(np.float64)
    step = (re[-1] - re[0]) / (len(re) - 1)
    if step == 0:
        return None
    off = -re[0] / step
    if abs(off - round(off)) > 1e-3:
        return None
    off = round(off)
    test = (np.arange(len(v)) - off) * step
    if np.abs(test - re).max() > 1e-6 * np.abs(re).max():
        return None
    return off, float(step)


def _check_pair(x: torch.Tensor, bank: PreparedFilters) -> None:
    if tuple(x.shape[-2:]) != tuple(bank.shape[-2:]):
        raise CorrelatorError(
            f"frames are {tuple(x.shape[-2:])} but filters are {tuple(bank.shape[-2:])}; synthesize the "
            "filters at the frame size (or crop/pad the frames to it)"
        )


def _ideal(x_pre: torch.Tensor, bank: PreparedFilters) -> torch.Tensor:
    """Reference torch planes (B, k, H, W) of a (small) prepared bank: differentiable, any device."""
    H, W = x_pre.shape[-2:]
    if bank.hermitian:
        X = torch.fft.rfft2(x_pre)
        c = torch.fft.irfft2(X[:, None] * bank.half[None].to(X.dtype), s=(H, W))
        return c * c
    X = torch.fft.fft2(x_pre)
    full = bank.full
    c = torch.fft.ifft2(X[:, None] * full[None].to(X.dtype))
    return c.real * c.real + c.imag * c.imag


def _frames(frames, bank: PreparedFilters) -> torch.Tensor:
    x = real_images(frames, "frames", layout="(B, H, W)", device=bank.device)
    _check_pair(x, bank)
    if x.dtype == torch.float64 and not (x.requires_grad or bank.dtype == torch.complex128):
        x = x.to(torch.float32)  # float32/complex64 hot path; float64 only for gradient checks
    return x


def _fast_cpu(x: torch.Tensor, bank: PreparedFilters) -> bool:
    return (
        x.device.type == "cpu"
        and not x.requires_grad
        and bank.dtype == torch.complex64
        and not bank._store.requires_grad
    )


def correlate(
    frames,
    filters,
    optics=None,
    *,
    preprocess: Preprocess = DEFAULT_PREPROCESS,
    generator: torch.Generator | None = None,
    chunk: int = 8,
) -> torch.Tensor:
    """Correlate frames with filters.

    Args:
        frames: (B, H, W) real raw frames (numpy or torch); (H, W) is one frame.
        filters: (K, H, W) complex frequency-domain filters (DC at [0, 0]) or a :class:`PreparedFilters`
            (a raw tensor is prepared once and remembered, module docs).
        optics: None for the ideal correlator, else an object with
            ``correlate(x_pre, filters, generator) -> (B, K, H, W)`` (:class:`correlator.optics.OpticalModel`).
        preprocess: the preprocessing shared with synthesis.
        generator: torch.Generator for the device model's noise (ignored by the ideal correlator).
        chunk: filters per FFT batch on the CPU fast path.

    Returns:
        (B, K, H, W) float32 intensity planes (float64 only when float64 frames or complex128 filters take
        part in autograd, for gradient checks). These are the only (B, K, H, W) tensors the correlator
        makes; :func:`match` never holds them.
    """
    _check_chunk(chunk)
    bank = prepare_filters(filters)
    x = _frames(frames, bank)
    B = x.shape[0]
    K, H, W = bank.shape
    if optics is None and _fast_cpu(x, bank):
        out = np.empty((B, K, H, W), dtype=np.float32)
        for s, b, fld in _cpu_fields(_pre_numpy(x, preprocess), bank, chunk):
            o = out[b, s : s + fld.shape[0]]
            if np.iscomplexobj(fld):
                _intensity(fld, o)
            else:
                np.multiply(fld, fld, out=o)
        return torch.from_numpy(out)
    x_pre = preprocess(x)
    if optics is not None:
        if bank._full is not None and bank.model is None and K * H * W * 8 <= EFFECTIVE_CACHE_BYTES:
            return optics.correlate(x_pre, bank._full, generator=generator)
        # chunks of the model's own chunk size: the same noise draws, in the same order, as one call
        step = max(1, int(getattr(optics, "chunk", 8)))
        out = torch.empty((B, K, H, W), dtype=torch.float32, device=x.device)
        for s in range(0, K, step):
            out[:, s : s + step] = optics.correlate(
                x_pre, bank.full_chunk(s, s + step).to(torch.complex64), generator=generator
            )
        return out
    parts = [_ideal(x_pre, bank.chunk(s, s + chunk)) for s in range(0, K, chunk)]
    return torch.cat(parts, dim=1)


def _compose(first, then):
    """``then(first(t))``: a subset of a subset, taken from the stack both came from."""
    return lambda t: then(first(t))


def _check_chunk(chunk) -> None:
    if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1:
        raise CorrelatorError(f"chunk={chunk!r}: expected a positive integer number of filters per chunk")


_tmp_lock = threading.Lock()
_tmp: dict = {}


def _buffer(name: str, shape: tuple, dtype) -> np.ndarray:
    """A reused scratch array per (name, shape, dtype, thread)."""
    key = (name, shape, np.dtype(dtype).str, threading.get_ident())
    with _tmp_lock:
        a = _tmp.get(key)
        if a is None:
            if len(_tmp) > 64:
                _tmp.clear()
            a = _tmp[key] = np.empty(shape, dtype=dtype)
    return a


def _intensity(c: np.ndarray, out: np.ndarray) -> np.ndarray:
    """|c|² of complex64 ``c`` into float32 ``out`` (two passes, one scratch buffer)."""
    np.multiply(c.real, c.real, out=out)
    t = _buffer("imag2", out.shape, np.float32)
    np.multiply(c.imag, c.imag, out=t)
    np.add(out, t, out=out)
    return out


def _pre_numpy(x: torch.Tensor, preprocess: Preprocess) -> np.ndarray:
    """``preprocess(x)`` as float32 numpy for the CPU hot path. The standard :class:`Preprocess` is applied
    in numpy (means accumulated in float64): the same formula, without torch's intra-op thread pool, which
    on this shared 2-core VM made the 512² preprocessing 70–120 ms with 2 threads against 0.7 ms with one
    and 1.7 ms in numpy (measured at load average ~15). Equal to torch's to float32 rounding
    (tested). Other preprocessors run as given."""
    if type(preprocess) is not Preprocess:
        return preprocess(x).to(torch.float32).numpy()
    a = x.numpy().astype(np.float32, copy=True)
    if preprocess.zero_mean:
        a -= a.mean(axis=(-2, -1), keepdims=True, dtype=np.float64).astype(np.float32)
    if preprocess.taper > 0:
        a *= preprocess.window(a.shape[-2], a.shape[-1]).numpy()
        if preprocess.zero_mean:
            a -= a.mean(axis=(-2, -1), keepdims=True, dtype=np.float64).astype(np.float32)
    return a


def _cpu_fields(x_pre: np.ndarray, bank: PreparedFilters, chunk: int):
    """Yield (start, frame, field) per filter chunk and frame: the correlation field (m, H, W) — float32
    signed amplitudes for a Hermitian bank, complex64 otherwise — in a reused buffer (overwritten by the
    next item). Unnormalised FFTs: the 1/(H·W) (and a coded bank's code scale) are folded into the frame
    spectrum once per call."""
    B, H, W = x_pre.shape
    K = len(bank)
    n = min(chunk, K)
    if bank.hermitian:
        X = scipy.fft.rfft2(x_pre, workers=1)
        X *= np.float32(1.0 / (H * W))
        half = bank.half.numpy()
        for s in range(0, K, n):
            m = min(n, K - s)
            ifft = HalfSpectrumIFFT(m, H, W)
            for b in range(B):
                np.multiply(X[b], half[s : s + m], out=ifft.input())
                yield s, b, ifft.run()
        return
    scale = bank.code_scale if bank.code_scale is not None else 1.0
    X = scipy.fft.fft2(x_pre, workers=1)
    X *= np.float32(scale / (H * W))
    full = bank._full.numpy() if bank._full is not None else None
    codes = bank.codes.numpy() if bank.codes is not None else None
    lut = bank.lut.numpy() if bank.lut is not None else None
    for s in range(0, K, n):
        m = min(n, K - s)
        ifft = FullSpectrumIFFT(m, H, W)
        if full is not None:
            src = full[s : s + m]
        elif lut is None:
            src = codes[s : s + m]  # int8 codes: numpy casts them inside the product, no expanded copy
        else:
            src = _buffer("lut", (m, H, W), np.complex64)
            np.take(lut, codes[s : s + m], out=src)
        for b in range(B):
            np.multiply(X[b], src, out=ifft.input())
            yield s, b, ifft.run()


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
        filters: (K, H, W) complex filters or :class:`PreparedFilters` (a raw tensor is prepared once and
            remembered; prepare explicitly to hold codes, ``slm=``, or a peak model).
        optics: device model as in :func:`correlate`, or None (ideal). Its effective filter-SLM pattern is
            computed once per (bank, model) and reused across calls (up to 512 MB; per chunk beyond).
        chunk: filters per chunk (4–16 keeps one chunk's planes in cache on a CPU; larger on a GPU).
        peak_kwargs: passed to :func:`correlator.find_peaks` (k, exclusion, sidelobe, psr_threshold,
            subpixel, ...). The bank's peak model, if any, is used (``subpixel="auto"``).

    Returns:
        :class:`Peaks` with fields of shape (B, K) (or (B, K, k)).
    """
    _check_chunk(chunk)
    if "model" in peak_kwargs:
        raise CorrelatorError(
            "match: the peak model travels with the filters: prepare_filters(..., model=...)"
        )
    bank = prepare_filters(filters)
    x = _frames(frames, bank)
    if optics is None and _fast_cpu(x, bank):
        return _match_cpu(_pre_numpy(x, preprocess), bank, chunk, peak_kwargs)
    x_pre = preprocess(x)
    K = len(bank)
    with torch.no_grad():
        parts = []
        for s in range(0, K, chunk):
            sub = bank.chunk(s, s + chunk)
            if optics is None:
                planes = _ideal(x_pre, sub)
            else:  # the filter-SLM pattern is computed once per (bank, model), see PreparedFilters
                planes = optics.correlate(
                    x_pre, bank.effective_chunk(optics, s, s + chunk), generator, prepared=True
                )
            parts.append(find_peaks(planes, model=sub.model, **peak_kwargs))
    if not parts:
        raise CorrelatorError("match: the bank is empty")
    return Peaks.cat(parts, dim=1)


def _match_cpu(x_pre: np.ndarray, bank: PreparedFilters, chunk: int, peak_kwargs: dict) -> Peaks:
    """CPU hot path: fields from :func:`_cpu_fields`; k = 1 peaks straight from the field
    (:func:`~correlator.peaks.peaks_of_field`), other requests via the chunk's intensity and
    :func:`find_peaks`. Same peaks as :func:`correlate` + :func:`find_peaks` to float32 rounding, except
    the Lanczos sub-pixel, which here reads the field rather than √I (tested)."""
    B, H, W = x_pre.shape
    single = peak_kwargs.get("k", 1) == 1 and set(peak_kwargs) <= _WINDOW_KW
    kw = {k: v for k, v in peak_kwargs.items() if k != "k"}
    rows: list[list[Peaks]] = [[] for _ in range(B)]
    for s, b, fld in _cpu_fields(x_pre, bank, chunk):
        m = fld.shape[0]
        model = None if bank.model is None else bank.model.chunk(s, s + m)
        cplx = np.iscomplexobj(fld)
        inten = _intensity(fld, _buffer("inten", (m, H, W), np.float32)) if cplx else None
        if single:
            p = peaks_of_field(fld, intensity=inten, model=model, **kw)
        else:
            if inten is None:
                inten = np.multiply(fld, fld, out=_buffer("inten", (m, H, W), np.float32))
            p = find_peaks(torch.from_numpy(inten), model=model, **peak_kwargs)
            p = Peaks(**{f: getattr(p, f).clone() for f in Peaks.__dataclass_fields__})
        rows[b].append(p)
    return Peaks(
        **{
            f: torch.stack([torch.cat([getattr(p, f) for p in r]) for r in rows])
            for f in Peaks.__dataclass_fields__
        }
    )
