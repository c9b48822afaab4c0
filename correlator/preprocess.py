"""Preprocessing shared, identically, by filter synthesis and correlation.

The MOC's input is an intensity image. Before its spectrum is taken, both in the ground segment (training
views for OT-MACH) and on board (the live frame), the same two steps run:

1. **zero mean** — the image mean is removed, so the DC term of every spectrum is 0 and a bright or dark
   scene does not produce a plane-wide correlation pedestal;
2. **window** — multiplication by a separable Tukey (tapered cosine) window with taper fraction
   ``taper`` (default 0.25: a cosine roll-off over the outer 12.5 % on each side). This removes the
   wrap-around edge discontinuity of the circular FFT correlation, which otherwise produces a cross-shaped
   false peak along the axes. ``taper=0`` is a rectangular window (no taper), ``taper=1`` a Hann window.
   After windowing the mean is removed once more (the window re-introduces a small DC term).

Only the *frame* is windowed in the optical correlator (its input SLM); the filter is a frequency-domain
object. Training views are windowed the same way so the filter expects exactly what the device sees.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import torch

from .errors import CorrelatorError


@dataclass(frozen=True)
class Preprocess:
    """Zero-mean + Tukey window preprocessing (see module docstring). ``taper`` in [0, 1]."""

    taper: float = 0.25
    zero_mean: bool = True

    def __post_init__(self):
        if not (0.0 <= float(self.taper) <= 1.0):
            raise CorrelatorError(f"Preprocess.taper={self.taper!r} is outside [0, 1]; use e.g. 0.25")

    def window(self, h: int, w: int, device=None, dtype=torch.float32) -> torch.Tensor:
        """The (H, W) window, cached per size/taper."""
        return _window(h, w, float(self.taper), str(device or "cpu"), dtype)

    def __call__(self, images: torch.Tensor) -> torch.Tensor:
        """Apply to ``images`` of shape (..., H, W); returns a new float tensor of the same shape."""
        x = images
        if self.zero_mean:
            x = x - x.mean(dim=(-2, -1), keepdim=True)
        if self.taper > 0:
            x = x * self.window(x.shape[-2], x.shape[-1], x.device, x.dtype)
            if self.zero_mean:
                x = x - x.mean(dim=(-2, -1), keepdim=True)
        return x

    def to_dict(self) -> dict:
        return {"taper": float(self.taper), "zero_mean": bool(self.zero_mean)}


DEFAULT_PREPROCESS = Preprocess()


def tukey(n: int, taper: float, dtype=torch.float64) -> torch.Tensor:
    """1-D Tukey window of length ``n`` with taper fraction ``taper`` (scipy.signal.windows.tukey, sym=False)."""
    if taper <= 0:
        return torch.ones(n, dtype=dtype)
    x = torch.arange(n, dtype=torch.float64) / n  # periodic (DFT-even) window
    w = torch.ones(n, dtype=torch.float64)
    edge = taper / 2.0
    lo = x < edge
    hi = x >= 1.0 - edge
    w[lo] = 0.5 * (1 + torch.cos(torch.pi * (2 * x[lo] / taper - 1)))
    w[hi] = 0.5 * (1 + torch.cos(torch.pi * (2 * x[hi] / taper - 2 / taper + 1)))
    return w.to(dtype)


@lru_cache(maxsize=32)
def _window(h: int, w: int, taper: float, device: str, dtype) -> torch.Tensor:
    return (tukey(h, taper)[:, None] * tukey(w, taper)[None, :]).to(device=device, dtype=dtype)
