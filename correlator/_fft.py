"""CPU hot-path inverse FFTs of the correlator: FFTW plans (pyfftw) cached per shape for c2r (torch fallback),
pocketfft for c2c (torch for one plane, scipy in place for several).

:class:`HalfSpectrumIFFT` (c2r) serves Hermitian banks, :class:`FullSpectrumIFFT` (c2c) the general complex
banks (e.g. SLM-coded filters that are not Hermitian).

Measured on the 2-core build machine (512², 8 planes): torch/pocketfft ``irfft2`` ~1600 planes/s,
FFTW with an ``FFTW_MEASURE`` plan ~2150 planes/s. The plan (≈0.3 s to measure) and its aligned buffers are
made once per (chunk, H, W, threads) and reused, so the hot loop allocates nothing. Without pyfftw the
same functions run on ``torch.fft`` with preallocated outputs. Results agree to float32 rounding.
"""

from __future__ import annotations

import os
import threading

import numpy as np
import scipy.fft
import torch

try:  # optional accelerator (extra "fast")
    import pyfftw

    HAVE_FFTW = os.environ.get("MOC_SIM_NO_FFTW", "") == ""
except ImportError:  # pragma: no cover - exercised on machines without the extra
    pyfftw = None
    HAVE_FFTW = False

_lock = threading.Lock()
_plans: dict[tuple, tuple] = {}

MMAP_THRESHOLD_BYTES = 8 << 20


def _bound_heap_growth() -> bool:
    """Have glibc serve allocations of >= 8 MB by mmap (returned to the system on free).

    Why: each filter chunk's inverse FFT (torch ``ifft2``) allocates a 16 MB complex output (8 × 512²) and
    frees it a chunk later while small allocations (the peaks) land in between; glibc's *dynamic* mmap
    threshold then serves those blocks from the heap, whose holes get split and are not reused: resident
    memory grew ~16 MB a chunk (K = 512 coded: 1.49 GB against 0.45 GB with this setting, measured
    with ``MALLOC_MMAP_THRESHOLD_`` by ``moc-sim bench correlator``), i.e. unbounded in K. A fixed threshold keeps it bounded
    at a measured cost of ~0–20 % of the coded rate (page faults of a fresh mapping). Process-wide, glibc
    only, set once at import; ``MOC_SIM_NO_MALLOPT=1`` (or the ``MALLOC_MMAP_THRESHOLD_`` variable itself)
    leaves the allocator alone."""
    if os.environ.get("MOC_SIM_NO_MALLOPT") or "MALLOC_MMAP_THRESHOLD_" in os.environ:
        return False
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6")
        return bool(libc.mallopt(-3, MMAP_THRESHOLD_BYTES))  # M_MMAP_THRESHOLD = -3
    except (OSError, AttributeError):  # not glibc
        return False


HEAP_BOUNDED = _bound_heap_growth()


class HalfSpectrumIFFT:
    """Batched c2r inverse FFT of (n, H, W//2+1) complex64 half spectra into (n, H, W) float32 planes.

    Use :meth:`input` to get the buffer to fill, then :meth:`run`, which returns the output buffer
    (overwritten by the next call) **unnormalised**: the caller folds the 1/(H·W) into its spectra once.
    """

    def __init__(self, n: int, H: int, W: int):
        self.n, self.H, self.W = n, H, W
        self.threads = max(1, torch.get_num_threads())
        key = (n, H, W, self.threads)
        with _lock:
            entry = _plans.get(key)
            if entry is None:
                if HAVE_FFTW:
                    a = pyfftw.empty_aligned((n, H, W // 2 + 1), dtype="complex64")
                    o = pyfftw.empty_aligned((n, H, W), dtype="float32")
                    plan = pyfftw.FFTW(
                        a,
                        o,
                        axes=(1, 2),
                        direction="FFTW_BACKWARD",
                        flags=("FFTW_MEASURE",),
                        threads=self.threads,
                    )
                else:
                    a = np.empty((n, H, W // 2 + 1), dtype=np.complex64)
                    o = np.empty((n, H, W), dtype=np.float32)
                    plan = None
                entry = (a, o, plan)
                _plans[key] = entry
        self._a, self._o, self._plan = entry

    def input(self) -> np.ndarray:
        return self._a

    def run(self) -> np.ndarray:
        if self._plan is not None:
            self._plan.execute()  # raw FFTW: unnormalised (FFTW_DESTROY_INPUT is fine, the input is refilled)
        else:
            torch.fft.irfft2(
                torch.from_numpy(self._a), s=(self.H, self.W), norm="forward", out=torch.from_numpy(self._o)
            )
        return self._o


class FullSpectrumIFFT:
    """Batched c2c inverse FFT of (n, H, W) complex64 spectra into (n, H, W) complex64 planes: one plane on
    ``torch.fft`` (pocketfft, threaded within the plane) into a second buffer, several in place on
    ``scipy.fft`` (pocketfft, the torch thread count as workers over the batch).

    Same contract as :class:`HalfSpectrumIFFT`: fill :meth:`input`, call :meth:`run` (output reused by the
    next call, **unnormalised**; for n > 1 the output *is* the input buffer). Not FFTW, by measurement
    (512², 8 planes, 2 cores, per correlation incl. product, |c|² and peaks): FFTW_MEASURE 1.5–2.0 ms, but its
    plan is chosen by timing and may differ between processes, and this path feeds the closed loop, whose
    telemetry must be bit-identical for the same scenario and seed; FFTW_ESTIMATE 6.8 ms. pocketfft is
    deterministic and its result does not depend on the worker count (tested). The transform alone, ms a
    512² plane, this VM otherwise idle, n = 1 / 2 / 3 / 8 planes: torch ``ifft2(out=)`` 0.79 / 1.18 / 1.19 /
    1.06, scipy in place with 2 workers 1.07 / 0.83 / 0.86 / 0.87 — hence the split (the closed loop's MOC
    correlates mostly one filter per input image).
    """

    def __init__(self, n: int, H: int, W: int):
        self.n, self.H, self.W = n, H, W
        self.workers = max(1, torch.get_num_threads())
        key = ("c2c", n, H, W)
        with _lock:
            entry = _plans.get(key)
            if entry is None:
                a = np.empty((n, H, W), dtype=np.complex64)
                entry = (a, np.empty((n, H, W), dtype=np.complex64) if n == 1 else a)
                _plans[key] = entry
        self._a, self._o = entry

    def input(self) -> np.ndarray:
        return self._a

    def run(self) -> np.ndarray:
        if self.n == 1:
            torch.fft.ifft2(torch.from_numpy(self._a), norm="forward", out=torch.from_numpy(self._o))
            return self._o
        out = scipy.fft.ifft2(self._a, norm="forward", workers=self.workers, overwrite_x=True)
        if not np.shares_memory(out, self._a):  # pocketfft declined to work in place
            self._a[...] = out
        return self._a
