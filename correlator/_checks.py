"""Boundary checks shared by the correlator's public functions.

Each check converts its input to a torch tensor and raises :class:`~correlator.errors.CorrelatorError`
naming the argument, what was wrong and the fix. They are cheap (one ``isfinite`` reduction at most) and
run once per public call, never inside inner loops.
"""

from __future__ import annotations

import numpy as np
import torch

from .errors import CorrelatorError


def as_tensor(x, name: str, *, dtype=None, device=None) -> torch.Tensor:
    """Return ``x`` as a torch tensor (numpy arrays and sequences accepted, no copy when possible)."""
    if isinstance(x, torch.Tensor):
        t = x
    elif isinstance(x, np.ndarray):
        if x.dtype == object:
            raise CorrelatorError(f"{name}: object array given; pass a numeric numpy array or torch tensor")
        t = torch.from_numpy(np.ascontiguousarray(x))
    else:
        try:
            t = torch.as_tensor(np.asarray(x))
        except (TypeError, ValueError) as exc:
            raise CorrelatorError(
                f"{name}: expected a numpy array or torch tensor, got {type(x).__name__}"
            ) from exc
    if dtype is not None or device is not None:
        t = t.to(dtype=dtype or t.dtype, device=device or t.device)
    return t


def check_rank(t: torch.Tensor, name: str, ranks: tuple[int, ...], layout: str) -> None:
    if t.ndim not in ranks:
        raise CorrelatorError(
            f"{name}: expected shape {layout} (rank {' or '.join(map(str, ranks))}), got shape {tuple(t.shape)}"
        )


def check_finite(t: torch.Tensor, name: str) -> None:
    if t.numel() == 0:
        raise CorrelatorError(f"{name}: is empty (shape {tuple(t.shape)}); pass at least one image")
    # one reduction first: a finite sum proves every element finite (any NaN/inf makes it non-finite);
    # only a non-finite sum (bad data, or float overflow of huge values) pays the element-wise test
    if (t.is_floating_point() or t.is_complex()) and bool(torch.isfinite(t.sum())):
        return
    if not bool(torch.isfinite(t).all()):
        bad = int((~torch.isfinite(t)).sum())
        raise CorrelatorError(
            f"{name}: contains {bad} NaN/inf value(s); clean or inpaint the images before correlating"
        )


def check_real(t: torch.Tensor, name: str) -> None:
    if t.is_complex():
        raise CorrelatorError(f"{name}: must be real-valued images, got dtype {t.dtype}; pass intensities")


def real_images(x, name: str, *, ranks=(2, 3), layout="(N, H, W)", device=None) -> torch.Tensor:
    """Validate a batch of real images and return it as float32 (N, H, W) (a single (H, W) gets N=1)."""
    t = as_tensor(x, name, device=device)
    check_real(t, name)
    check_rank(t, name, ranks, layout)
    if not (t.dtype.is_floating_point or t.dtype in (torch.uint8, torch.int16, torch.int32, torch.int64)):
        raise CorrelatorError(f"{name}: unsupported dtype {t.dtype}; pass float or integer images")
    t = t.to(torch.float32) if t.dtype != torch.float64 else t
    check_finite(t, name)
    if t.ndim == 2:
        t = t.unsqueeze(0)
    if t.shape[-1] < 8 or t.shape[-2] < 8:
        raise CorrelatorError(f"{name}: images of {tuple(t.shape[-2:])} px are too small; need at least 8x8")
    return t
