"""CPU hot-path inverse FFTs for the ideal correlator: FFTW plans (pyfftw) cached per shape, torch fallback.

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
import torch

try:  # optional accelerator (extra "fast")
    import pyfftw

    HAVE_FFTW = os.environ.get("MOC_SIM_NO_FFTW", "") == ""
except ImportError:  # pragma: no cover - exercised on machines without the extra
    pyfftw = None
    HAVE_FFTW = False

_lock = threading.Lock()
_plans: dict[tuple, tuple] = {}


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
    """Batched c2c inverse FFT of (n, H, W) complex64 spectra into (n, H, W) complex64 planes, on
    ``torch.fft`` (pocketfft) into preallocated buffers.

    Same contract as :class:`HalfSpectrumIFFT`: fill :meth:`input`, call :meth:`run` (output reused by the
    next call, **unnormalised**). Not FFTW, by measurement (512², 8 planes, 2 cores, per correlation incl.
    product, |c|² and peaks): FFTW_MEASURE 1.5–2.0 ms, but its plan is chosen by timing and may differ
    between processes, and this path feeds the closed loop, whose telemetry must be bit-identical for the
    same scenario and seed; FFTW_ESTIMATE 6.8 ms; pocketfft 1.9 ms and deterministic.
    """

    def __init__(self, n: int, H: int, W: int):
        self.n, self.H, self.W = n, H, W
        key = ("c2c", n, H, W)
        with _lock:
            entry = _plans.get(key)
            if entry is None:
                entry = (np.empty((n, H, W), dtype=np.complex64), np.empty((n, H, W), dtype=np.complex64))
                _plans[key] = entry
        self._a, self._o = entry

    def input(self) -> np.ndarray:
        return self._a

    def run(self) -> np.ndarray:
        torch.fft.ifft2(torch.from_numpy(self._a), norm="forward", out=torch.from_numpy(self._o))
        return self._o
