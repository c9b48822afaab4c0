"""Correlation-peak detection: location, sub-pixel refinement, peak-to-sidelobe ratio (PSR).

**PSR** = (peak − mean(sidelobe)) / std(sidelobe). The sidelobe region is the ``(2·sidelobe+1)²`` square
centred on the peak minus the ``(2·exclusion+1)²`` core around it. Defaults: ``sidelobe=20`` (41 × 41
window), ``exclusion=5`` (11 × 11 core, as OpenCV's MOSSE excludes); groups differ (Bolme's MOSSE uses the
whole plane minus 11 × 11, JPL a window), so both are parameters — pass ``sidelobe=None`` for the whole
plane minus the core. Windows wrap around the plane edges (the FFT correlation is circular). ``std`` is the
population standard deviation. Planes are intensities |c|² as the MOC's detector sees them.

**Displacement.** A plane index (row i, col j) is a circular shift; ``dx``/``dy`` wrap it to
[−W/2, W/2) × [−H/2, H/2): the displacement of the target in the frame relative to its place in the
filter's reference view, +x along columns, +y along rows.

**Sub-pixel** (``subpixel=``):

- ``"lanczos"`` (default): the correlation amplitude is a band-limited signal, so it is interpolated with a
  Lanczos-8 kernel (a windowed sinc over the 17 × 17 samples around the maximum) and the interpolant's maximum
  is searched on a 0.05-px grid over ±0.6 px, then a 0.002-px grid around the best node. The detector only
  gives the intensity I = |c|², so the amplitude is taken as √I: exact while c keeps one sign over the kernel
  support, which holds for the broad peaks of noise-tolerant filters (α-weighted; measured ≤ 0.03 px on
  Fourier-shifted Mars scenes). MACE-like peaks (β-dominated, sinc-shaped, with sign-alternating lobes next
  to the peak) lose that sign and are located to ~0.2 px.
- ``"fit"``: separable three-point fit of a Gaussian (parabola on log-intensity) through the maximum and its
  neighbours on each axis; exact for Gaussian peaks, cheaper, biased up to ~0.2 px on sharp peaks.
- ``"none"``: integer positions.

Refinements are clipped to ±0.6 px of the integer maximum.

**Top-k** peaks are found greedily: after each maximum a ``(2·min_separation+1)²`` square around it is
suppressed before the next search.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import torch

from ._checks import as_tensor, check_finite, check_real
from .errors import CorrelatorError


@dataclass(frozen=True)
class Peaks:
    """Peaks of correlation planes; every field has shape (B, K) for k = 1, else (B, K, k).

    Attributes:
        dx, dy: sub-pixel displacement in px (float32), wrapped to [−W/2, W/2) and [−H/2, H/2).
        psr: peak-to-sidelobe ratio (float32).
        peak: peak intensity at the integer maximum (float32, plane units).
        valid: psr >= psr_threshold (all True when no threshold was given).
        row, col: integer plane indices of the maximum (int64).
    """

    dx: torch.Tensor
    dy: torch.Tensor
    psr: torch.Tensor
    peak: torch.Tensor
    valid: torch.Tensor
    row: torch.Tensor
    col: torch.Tensor

    def __getitem__(self, idx) -> Peaks:
        return Peaks(**{f: getattr(self, f)[idx] for f in self.__dataclass_fields__})

    @staticmethod
    def cat(parts: list[Peaks], dim: int = 1) -> Peaks:
        return Peaks(
            **{f: torch.cat([getattr(p, f) for p in parts], dim=dim) for f in Peaks.__dataclass_fields__}
        )


def _check_window(name: str, value, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise CorrelatorError(f"{name}={value!r}: expected an integer >= {minimum} (half-width in px)")
    return int(value)


def _offsets(half: int, device) -> torch.Tensor:
    return torch.arange(-half, half + 1, device=device)


def _argmax_flat(flat: torch.Tensor) -> torch.Tensor:
    """Argmax along the last axis; numpy on CPU (several times faster than torch's CPU argmax here)."""
    if flat.device.type == "cpu" and not flat.requires_grad:
        return torch.from_numpy(np.argmax(flat.numpy(), axis=-1))
    return flat.argmax(dim=-1)


def _subpixel(f_m: torch.Tensor, f_0: torch.Tensor, f_p: torch.Tensor) -> torch.Tensor:
    """Offset in (−0.5, 0.5) of the extremum through three equally spaced samples (see module docs)."""
    tiny = torch.finfo(torch.float32).tiny
    pos = (f_m > tiny) & (f_0 > tiny) & (f_p > tiny)
    lm, l0, lp = (torch.log(v.clamp_min(tiny)) for v in (f_m, f_0, f_p))
    den_g = lm - 2 * l0 + lp
    off_g = 0.5 * (lm - lp) / torch.where(den_g.abs() > 1e-12, den_g, torch.full_like(den_g, -1e-12))
    am, a0, ap = (v.clamp_min(0).sqrt() for v in (f_m, f_0, f_p))
    den_p = am - 2 * a0 + ap
    off_p = 0.5 * (am - ap) / torch.where(den_p.abs() > 1e-12, den_p, torch.full_like(den_p, -1e-12))
    off = torch.where(pos, off_g, off_p)
    return off.clamp(-0.6, 0.6)


_LANCZOS_A = 8
_COARSE = np.linspace(-0.6, 0.6, 25)  # 0.05 px
_FINE = np.linspace(-0.05, 0.05, 51)  # 0.002 px


def _lanczos(d: np.ndarray, a: int) -> np.ndarray:
    return np.sinc(d) * np.sinc(d / a) * (np.abs(d) < a)


@lru_cache(maxsize=8)
def _lanczos_tables(a: int) -> tuple[np.ndarray, np.ndarray]:
    """Kernel rows of the two search stages: coarse (25, 2a+1) and, per coarse node, fine (25, 51, 2a+1)."""
    k = np.arange(-a, a + 1)
    coarse = _lanczos(_COARSE[:, None] - k[None, :], a)
    fine = _lanczos((_COARSE[:, None, None] + _FINE[None, :, None]) - k[None, None, :], a)
    return coarse, fine


def _lanczos_refine(win_amp: np.ndarray, a: int) -> tuple[np.ndarray, np.ndarray]:
    """Maximum of the Lanczos-a interpolant of (P, 2a+1, 2a+1) amplitude windows → (ox, oy) offsets (P,)."""
    L, fine = _lanczos_tables(a)
    U = L @ win_amp @ L.T  # (P, 25, 25)
    P = win_amp.shape[0]
    flat = U.reshape(P, -1).argmax(axis=1)
    iy, ix = flat // len(_COARSE), flat % len(_COARSE)
    Ly, Lx = fine[iy], fine[ix]  # (P, 51, 2a+1) each
    U2 = Ly @ win_amp @ Lx.transpose(0, 2, 1)  # (P, 51, 51)
    flat2 = U2.reshape(P, -1).argmax(axis=1)
    return _COARSE[ix] + _FINE[flat2 % len(_FINE)], _COARSE[iy] + _FINE[flat2 // len(_FINE)]


def _lanczos_refine_torch(win_amp: torch.Tensor, a: int) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`_lanczos_refine` on the tensors' device (CUDA: no host round trip per chunk)."""
    dev, dt = win_amp.device, win_amp.dtype
    k = torch.arange(-a, a + 1, device=dev, dtype=dt)
    coarse = torch.as_tensor(_COARSE, device=dev, dtype=dt)
    fine = torch.as_tensor(_FINE, device=dev, dtype=dt)

    def lz(d):
        return torch.sinc(d) * torch.sinc(d / a) * (d.abs() < a)

    L = lz(coarse[:, None] - k[None, :])
    U = L @ win_amp @ L.T
    P = win_amp.shape[0]
    flat = U.reshape(P, -1).argmax(dim=1)
    oy = coarse[flat // len(_COARSE)]
    ox = coarse[flat % len(_COARSE)]
    Ly = lz((oy[:, None] + fine[None, :])[:, :, None] - k[None, None, :])
    Lx = lz((ox[:, None] + fine[None, :])[:, :, None] - k[None, None, :])
    U2 = Ly @ win_amp @ Lx.transpose(1, 2)
    flat2 = U2.reshape(P, -1).argmax(dim=1)
    return ox + fine[flat2 % len(_FINE)], oy + fine[flat2 // len(_FINE)]


def _peaks_at(
    planes3: torch.Tensor,
    idx: torch.Tensor,
    exclusion: int,
    sidelobe: int | None,
    H: int,
    W: int,
    amplitude: bool = False,
    subpixel: str = "lanczos",
):
    """PSR and sub-pixel for planes3 (P, H, W) at flat indices idx (P,). Returns tensors of shape (P,).

    With ``amplitude`` the planes hold real amplitudes c and every gathered value is squared (intensity
    |c|²), so the hot path never squares whole planes.
    """
    dev = planes3.device
    flat = planes3.reshape(planes3.shape[0], -1)
    r = idx // W
    c = idx % W

    def gather(index):
        v = flat.gather(1, index)
        return v * v if amplitude else v

    peak = gather(idx[:, None])[:, 0]

    def at(dr, dc):  # neighbours for the sub-pixel fit (wrapping)
        return gather((((r + dr) % H) * W + (c + dc) % W)[:, None])[:, 0]

    a = min(_LANCZOS_A, (min(H, W) - 1) // 2)
    if subpixel == "lanczos" and a >= 2:
        o = _offsets(a, dev)
        widx = ((r[:, None, None] + o[None, :, None]) % H) * W + (c[:, None, None] + o[None, None, :]) % W
        w = gather(widx.reshape(len(idx), -1)).double().clamp_min(0).sqrt()
        w = w.reshape(len(idx), 2 * a + 1, 2 * a + 1)
        if dev.type == "cpu":
            ox_np, oy_np = _lanczos_refine(w.numpy(), a)
            ox = torch.from_numpy(ox_np).to(torch.float32)
            oy = torch.from_numpy(oy_np).to(torch.float32)
        else:
            ox, oy = (t.to(torch.float32) for t in _lanczos_refine_torch(w, a))
    elif subpixel in ("fit", "lanczos"):
        ox = _subpixel(at(0, -1), peak, at(0, 1))
        oy = _subpixel(at(-1, 0), peak, at(1, 0))
    else:
        ox = oy = torch.zeros(len(idx), device=dev)
    if sidelobe is None:
        inten = flat.double() ** 2 if amplitude else flat.double()
        total = inten.sum(dim=1)
        total_sq = (inten**2).sum(dim=1)
        oc = _offsets(exclusion, dev)
        core_idx = ((r[:, None, None] + oc[None, :, None]) % H) * W + (
            c[:, None, None] + oc[None, None, :]
        ) % W
        core = gather(core_idx.reshape(len(idx), -1)).double()
        n = H * W - core.shape[1]
        s1 = total - core.sum(dim=1)
        s2 = total_sq - (core**2).sum(dim=1)
        mean = s1 / n
        var = (s2 / n - mean**2).clamp_min(0)
    else:
        o = _offsets(sidelobe, dev)
        win_idx = ((r[:, None, None] + o[None, :, None]) % H) * W + (c[:, None, None] + o[None, None, :]) % W
        win = gather(win_idx.reshape(len(idx), -1)).double()
        side = 2 * sidelobe + 1
        keep = torch.ones(side, side, dtype=torch.bool, device=dev)
        keep[
            sidelobe - exclusion : sidelobe + exclusion + 1, sidelobe - exclusion : sidelobe + exclusion + 1
        ] = False
        sl = win[:, keep.reshape(-1)]
        mean = sl.mean(dim=1)
        var = sl.var(dim=1, unbiased=False)
    std = var.sqrt()
    psr = ((peak.double() - mean) / std.clamp_min(1e-300)).to(torch.float32)
    psr = torch.where(std > 0, psr, torch.full_like(psr, float("inf")))
    fr = r.to(torch.float32) + oy
    fc = c.to(torch.float32) + ox
    dy = torch.remainder(fr + H / 2, H) - H / 2
    dx = torch.remainder(fc + W / 2, W) - W / 2
    return dx, dy, psr, peak.to(torch.float32), r, c


def _validate_windows(H: int, W: int, k, exclusion, sidelobe, min_separation):
    k = _check_window("k", k, 1)
    exclusion = _check_window("exclusion", exclusion, 0)
    if sidelobe is not None:
        sidelobe = _check_window("sidelobe", sidelobe, exclusion + 1)
        if 2 * sidelobe + 1 > min(H, W):
            raise CorrelatorError(
                f"sidelobe={sidelobe}: the {2 * sidelobe + 1}-px window exceeds the {H}x{W} plane; use a smaller "
                "half-width or sidelobe=None (whole plane)"
            )
    if 2 * exclusion + 1 >= min(H, W):
        raise CorrelatorError(
            f"exclusion={exclusion}: core covers the whole {H}x{W} plane; use a smaller one"
        )
    sep = exclusion if min_separation is None else _check_window("min_separation", min_separation, 0)
    return k, exclusion, sidelobe, sep


def _check_subpixel(subpixel) -> None:
    if subpixel not in ("lanczos", "fit", "none"):
        raise CorrelatorError(f"subpixel={subpixel!r}: use 'lanczos' (default), 'fit' or 'none'")


def _valid(psr: torch.Tensor, psr_threshold) -> torch.Tensor:
    if psr_threshold is None:
        return torch.ones_like(psr, dtype=torch.bool)
    if not np.isfinite(psr_threshold):
        raise CorrelatorError(f"psr_threshold={psr_threshold!r} must be a finite number or None")
    return psr >= float(psr_threshold)


@lru_cache(maxsize=16)
def _sidelobe_mask(R: int, sidelobe: int, exclusion: int) -> np.ndarray:
    m = np.zeros((2 * R + 1, 2 * R + 1), bool)
    m[R - sidelobe : R + sidelobe + 1, R - sidelobe : R + sidelobe + 1] = True
    m[R - exclusion : R + exclusion + 1, R - exclusion : R + exclusion + 1] = False
    return m.reshape(-1)


def _amplitude_windows_numpy(amp: np.ndarray, idx: np.ndarray, exclusion: int, sidelobe: int, psr_threshold):
    """The hot path's peak statistics in numpy on one gathered window per plane (same definitions as
    :func:`_peaks_at`: PSR over the sidelobe square minus the core, Lanczos sub-pixel on √I)."""
    P, H, W = amp.shape
    a = _LANCZOS_A
    R = max(sidelobe, a)
    r, c = np.divmod(idx, W)
    o = np.arange(-R, R + 1)
    ri = (r[:, None] + o[None, :]) % H
    ci = (c[:, None] + o[None, :]) % W
    win = amp[np.arange(P)[:, None, None], ri[:, :, None], ci[:, None, :]].astype(np.float64)
    inten = win * win  # (P, 2R+1, 2R+1)
    peak = inten[:, R, R]
    sl = inten.reshape(P, -1)[:, _sidelobe_mask(R, sidelobe, exclusion)]
    mean = sl.mean(axis=1)
    std = sl.std(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        psr = np.where(std > 0, (peak - mean) / np.where(std > 0, std, 1.0), np.inf)
    ox, oy = _lanczos_refine(np.sqrt(inten[:, R - a : R + a + 1, R - a : R + a + 1]), a)
    dy = np.remainder(r + oy + H / 2, H) - H / 2
    dx = np.remainder(c + ox + W / 2, W) - W / 2
    psr_t = torch.from_numpy(psr.astype(np.float32))
    return Peaks(
        dx=torch.from_numpy(dx.astype(np.float32)),
        dy=torch.from_numpy(dy.astype(np.float32)),
        psr=psr_t,
        peak=torch.from_numpy(peak.astype(np.float32)),
        valid=_valid(psr_t, psr_threshold),
        row=torch.from_numpy(r.astype(np.int64)),
        col=torch.from_numpy(c.astype(np.int64)),
    )


def peaks_of_amplitude(
    amp: np.ndarray,
    *,
    exclusion: int = 5,
    sidelobe: int | None = 20,
    psr_threshold: float | None = None,
    subpixel: str = "lanczos",
) -> Peaks:
    """Hot-path single peak of real *amplitude* planes ``amp`` (P, H, W) float32 (CPU numpy, not copied).

    Same definitions as :func:`find_peaks` on the intensity ``amp**2`` (the strongest of the positive and
    negative extremes), without squaring the planes. Returns fields of shape (P,).
    """
    P, H, W = amp.shape
    _, exclusion, sidelobe, _ = _validate_windows(H, W, 1, exclusion, sidelobe, None)
    _check_subpixel(subpixel)
    flat = amp.reshape(P, -1)
    i_max = np.argmax(flat, axis=1)
    i_min = np.argmin(flat, axis=1)
    rows = np.arange(P)
    idx = np.where(np.abs(flat[rows, i_min]) > np.abs(flat[rows, i_max]), i_min, i_max)
    if sidelobe is not None and subpixel == "lanczos" and (min(H, W) - 1) // 2 >= _LANCZOS_A:
        return _amplitude_windows_numpy(amp, idx, exclusion, sidelobe, psr_threshold)
    t = torch.from_numpy(amp)
    dx, dy, psr, peak, r, c = _peaks_at(
        t, torch.from_numpy(idx), exclusion, sidelobe, H, W, amplitude=True, subpixel=subpixel
    )
    return Peaks(dx=dx, dy=dy, psr=psr, peak=peak, valid=_valid(psr, psr_threshold), row=r, col=c)


def find_peaks(
    planes,
    *,
    k: int = 1,
    exclusion: int = 5,
    sidelobe: int | None = 20,
    min_separation: int | None = None,
    psr_threshold: float | None = None,
    subpixel: str = "lanczos",
) -> Peaks:
    """Locate the strongest peak(s) of correlation planes and score them by PSR.

    Args:
        planes: (B, K, H, W) (or (K, H, W) / (H, W)) real intensity planes, as from ``correlate``.
        k: number of peaks per plane (greedy, see module docs).
        exclusion: half-width of the excluded core around the peak (px); default 5 → 11 × 11.
        sidelobe: half-width of the sidelobe window (px); default 20 → 41 × 41; None = whole plane.
        min_separation: half-width of the suppression square between top-k peaks; default = exclusion.
        psr_threshold: PSR below which a peak is "no target" (``valid`` False); None = all valid.
        subpixel: "lanczos" (default), "fit" or "none" (see module docs).

    Returns:
        :class:`Peaks` with fields of shape (B, K) for k = 1 or (B, K, k), batch dims as given
        (a 2-D plane gives shape () / (k,), a 3-D stack (K,) / (K, k)).
    """
    t = as_tensor(planes, "planes")
    check_real(t, "planes")
    if t.ndim not in (2, 3, 4):
        raise CorrelatorError(
            f"planes: expected (B, K, H, W), (K, H, W) or (H, W), got shape {tuple(t.shape)}"
        )
    check_finite(t, "planes")
    t = t.to(torch.float32) if t.dtype != torch.float32 else t
    H, W = t.shape[-2:]
    k, exclusion, sidelobe, sep = _validate_windows(H, W, k, exclusion, sidelobe, min_separation)
    _check_subpixel(subpixel)
    batch = t.shape[:-2]
    p3 = t.reshape(-1, H, W).contiguous()
    flat = p3.reshape(p3.shape[0], -1)
    outs = []
    work = flat
    for j in range(k):
        idx = _argmax_flat(work).to(t.device)
        outs.append(_peaks_at(p3, idx, exclusion, sidelobe, H, W, subpixel=subpixel))
        if j + 1 < k:
            if work is flat:
                work = flat.clone()
            o = _offsets(sep, t.device)
            r, c = idx // W, idx % W
            sup = ((r[:, None, None] + o[None, :, None]) % H) * W + (c[:, None, None] + o[None, None, :]) % W
            work.scatter_(1, sup.reshape(len(idx), -1), float("-inf"))
    fields = [torch.stack([o[i] for o in outs], dim=-1) for i in range(6)]
    if k == 1:
        fields = [f[..., 0] for f in fields]
    shape = tuple(batch) + ((k,) if k > 1 else ())
    dx, dy, psr, peak, row, col = (f.reshape(shape) for f in fields)
    return Peaks(dx=dx, dy=dy, psr=psr, peak=peak, valid=_valid(psr, psr_threshold), row=row, col=col)
