"""Automatic choice of the OT-MACH trade-off (α, β, γ) on a validation split of the training views.

JPL tuned the trade-off by hand for the mission's distortions (the paper §3.2: small β, high γ, α in between).
Here it is chosen by search. Because :func:`correlator.otmach` normalises C, D and S to unit mean, scaling
(α, β, γ) together only rescales H (and H is renormalised), so the search runs over directions: every triple
with components in ``levels`` (default 0, 1e-3, 1e-2, 1e-1, 1) whose largest component is 1 — the three
pure filters (MVSDF-, MACE- and MACH-like) and 58 mixtures in log steps.

**Metric** (``metric="psr_height"``, the default), computed on the validation views after adding seeded
white Gaussian noise of ``noise_rel`` × the views' standard deviation (the detector noise the α term guards
against):

    J = hit_rate · median_v(PSR_v) · median_v(a_v)

- ``hit_rate``: fraction of validation views whose peak lies within ``tol_px`` of the true displacement
  (a filter that mislocates is useless however sharp its peak);
- ``PSR_v``: peak-to-sidelobe ratio (:mod:`correlator.peaks` defaults) — sharpness and clutter rejection;
- ``a_v = √(peak intensity)``: correlation peak amplitude relative to the mean training view's (=1 by the
  filter's normalisation) — the height that distortion tolerance preserves.

Ties go to the earlier candidate. ``metric`` may also be a callable ``(peaks, truth_px) -> float`` (higher
is better) with ``peaks`` a :class:`correlator.Peaks` of shape (V, 1) and ``truth_px`` (V, 2).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from itertools import product

import numpy as np
import torch

from ._checks import real_images
from .correlate import match
from .errors import CorrelatorError
from .otmach import spectra_statistics
from .peaks import Peaks
from .preprocess import DEFAULT_PREPROCESS, Preprocess


@dataclass(frozen=True)
class TuneResult:
    """Outcome of :func:`tune_tradeoff`.

    Attributes:
        alpha, beta, gamma: the chosen weights (largest = 1).
        metric: the metric value of the chosen weights.
        filter: (H, W) complex64 OT-MACH filter for the chosen weights (trained on ``train``).
        table: one row per candidate: (alpha, beta, gamma, metric, hit_rate, median_psr, median_amplitude).
    """

    alpha: float
    beta: float
    gamma: float
    metric: float
    filter: torch.Tensor
    table: list[tuple[float, float, float, float, float, float, float]]


def candidate_weights(levels=(0.0, 1e-3, 1e-2, 1e-1, 1.0)) -> list[tuple[float, float, float]]:
    """Every (α, β, γ) with components in ``levels`` whose maximum is 1 (see module docstring)."""
    lv = sorted({float(v) for v in levels})
    if not lv or lv[-1] != 1.0 or lv[0] < 0:
        raise CorrelatorError(f"levels={levels!r}: need non-negative levels whose largest is 1.0")
    return [w for w in product(lv, repeat=3) if max(w) == 1.0]


def psr_height_metric(
    peaks: Peaks, truth_px: np.ndarray, tol_px: float = 2.0
) -> tuple[float, float, float, float]:
    """(J, hit_rate, median PSR, median amplitude) of the default metric (module docstring)."""
    err = np.hypot(peaks.dx[:, 0].numpy() - truth_px[:, 0], peaks.dy[:, 0].numpy() - truth_px[:, 1])
    hit = float(np.mean(err <= tol_px))
    psr = float(np.median(peaks.psr[:, 0].numpy()))
    amp = float(np.median(np.sqrt(np.maximum(peaks.peak[:, 0].numpy(), 0))))
    return hit * psr * amp, hit, psr, amp


def tune_tradeoff(
    train,
    val,
    truth_px=None,
    *,
    metric: str | Callable = "psr_height",
    levels=(0.0, 1e-3, 1e-2, 1e-1, 1.0),
    noise_rel: float = 0.1,
    tol_px: float = 2.0,
    noise_psd=None,
    preprocess: Preprocess = DEFAULT_PREPROCESS,
    generator: np.random.Generator | None = None,
    eps: float = 1e-6,
) -> TuneResult:
    """Choose (α, β, γ) maximising ``metric`` on validation views.

    Args:
        train: (N, H, W) training views (raw).
        val: (V, H, W) validation views (raw), disjoint from ``train``.
        truth_px: (V, 2) true (dx, dy) of the target in each validation view relative to the reference; zeros
            if None (views centred like the reference).
        metric: "psr_height" or a callable (see module docstring).
        levels: weight levels of the candidate grid.
        noise_rel: validation noise std relative to the views' std (0 disables); needs ``generator``.
        tol_px: localisation tolerance of a hit, px.
        generator: numpy Generator for the validation noise (required when noise_rel > 0).
    """
    x = real_images(train, "train")
    v = real_images(val, "val", layout="(V, H, W)")
    if v.shape[-2:] != x.shape[-2:]:
        raise CorrelatorError(
            f"val: views are {tuple(v.shape[-2:])}, train views {tuple(x.shape[-2:])}; same size needed"
        )
    V = v.shape[0]
    truth = np.zeros((V, 2)) if truth_px is None else np.asarray(truth_px, dtype=np.float64).reshape(V, 2)
    if noise_rel < 0 or not np.isfinite(noise_rel):
        raise CorrelatorError(f"noise_rel={noise_rel!r} must be finite and >= 0")
    if noise_rel > 0:
        if not isinstance(generator, np.random.Generator):
            raise CorrelatorError(
                "generator: noise_rel > 0 needs a numpy.random.Generator for the validation noise"
            )
        sd = float(v.std())
        v = v + torch.from_numpy(generator.standard_normal(tuple(v.shape)).astype(np.float32)) * (
            noise_rel * sd
        )
    if not (callable(metric) or metric == "psr_height"):
        raise CorrelatorError(f"metric={metric!r}: use 'psr_height' or a callable (peaks, truth_px) -> float")
    st = spectra_statistics(preprocess(x), noise_psd)
    conj_m = torch.conj(st["m"])
    m_abs2 = st["m"].real ** 2 + st["m"].imag ** 2
    table = []
    best = None
    for a, b, g in candidate_weights(levels):
        denom = a * st["C"] + b * st["D"] + g * st["S"] + eps * (a + b + g)
        H = conj_m / denom
        H = (H / (m_abs2 / denom).mean()).to(torch.complex64)
        pk = match(v, H[None], preprocess=preprocess)
        if callable(metric):
            J = float(metric(pk, truth))
            hit = psr = amp = float("nan")
        else:
            J, hit, psr, amp = psr_height_metric(pk, truth, tol_px)
        table.append((a, b, g, J, hit, psr, amp))
        if best is None or best[0] < J:
            best = (J, a, b, g, H)
    J, a, b, g, H = best
    return TuneResult(alpha=a, beta=b, gamma=g, metric=J, filter=H, table=table)


def split_views(n: int, val_fraction: float, generator: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Random disjoint (train_idx, val_idx) of ``n`` views, at least one of each."""
    if not (0 < val_fraction < 1):
        raise CorrelatorError(f"val_fraction={val_fraction!r} must be in (0, 1), e.g. 0.25")
    if n < 2:
        raise CorrelatorError(f"need at least 2 views to split into train and validation, got {n}")
    perm = generator.permutation(n)
    nv = min(n - 1, max(1, round(n * val_fraction)))
    return np.sort(perm[nv:]), np.sort(perm[:nv])
