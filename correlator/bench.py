"""Throughput and memory benchmark of the correlator: filter correlations per second at 512² (one frame vs K
filters, peaks included), and the process's peak resident memory.

Paths, timed in the same process on the same frame and bank:

- ``ideal``: :func:`correlator.match`, ``optics=None``, a prepared Hermitian bank (half spectra; FFTW
  ``c2r`` hot path on CPU, torch on CUDA), peaks + PSR + Lanczos sub-pixel for every filter;
- ``coded``: :func:`correlator.match`, ``optics=None``, the same filter coded for the 8-bit real SLM and
  held as its int8 codes (the complex ``c2c`` path: what the flight MOC correlates, digitally);
- ``planes``: :func:`correlator.correlate` + :func:`correlator.find_peaks` on the ideal bank (the
  documented two-step entry; it holds (1, K, H, W) planes, so it runs for K <= ``planes_max_k``);
- ``optics``: :func:`correlator.match` through a full :class:`correlator.optics.OpticalModel` (every stage
  on) on the coded bank, for K <= ``optics_max_k`` (its effective filters are cached up to 512 MB);
- ``baseline`` (``scipy_real``): the loop one writes first for a real filter, one filter at a time:
  ``c = scipy.fft.irfft2(X_half * H_half, workers=-1)``, ``numpy.argmax(c*c)``;
- ``scipy_complex``: the same loop for a complex filter: ``scipy.fft.ifft2(X * H)``, ``|c|²``, argmax.

Ratios: ``ideal_vs_baseline`` (ideal / scipy_real), ``coded_vs_scipy`` (coded / scipy_complex),
``planes_vs_match`` (planes / ideal). ``fft_ms`` gives the inverse FFT alone per 512² plane in batches of
``chunk`` (what bounds every rate), ``peak_rss_mb`` the process's peak resident set
(``resource.getrusage``) after each row and at the end, ``bank_mb`` the prepared banks' bytes.

Rate = filters correlated / median call time; the paths of one K are called in interleaved rounds (after one
warm-up call each) lasting ``min_time`` seconds per path, so a load that drifts during the run affects all
of them alike. The machine's load changes the rates; compare ratios within one run.
"""

from __future__ import annotations

import os
import platform
import resource
import sys
import time

import numpy as np
import scipy.fft
import torch

from . import otmach
from .correlate import PreparedFilters, clear_cache, correlate, match, prepare_filters
from .optics import Detector, FilterSLM, FourierLens, InputSLM, Misalignment, OpticalModel
from .peaks import find_peaks
from .slm import SLM, encode_filter


def full_optical_model() -> OpticalModel:
    """Every device stage on, at plausible bench values (documented in docs/optics.md), shot and read noise
    drawn as one normal (``Detector.noise_model``)."""
    return OpticalModel(
        input_slm=InputSLM(levels=256, contrast_ratio=100.0, dead_fraction=1e-3),
        fourier=FourierLens(pupil_cutoff=0.45),
        filter_slm=FilterSLM(slm=SLM.bipolar_real(8), contrast_ratio=100.0),
        misalignment=Misalignment(shift_px=(0.3, 0.2), rotation_deg=0.5, scale=1.002, defocus_waves=0.1),
        detector=Detector(
            electrons_per_unit=2.0e4,
            full_well_e=2.0e4,
            shot_noise=True,
            read_noise_e=10.0,
            dark_e=5.0,
            bits=12,
            noise_model="normal",  # as the flight MOC's (edl.config.settings.MOC_OPTICS): docs/optics.md
        ),
        seed=1,
    )


def _scene(n: int, rng: np.random.Generator) -> np.ndarray:
    f = np.hypot(np.fft.fftfreq(n)[:, None], np.fft.fftfreq(n)[None, :])
    f[0, 0] = 1.0
    spec = f**-1.6 * np.exp(2j * np.pi * rng.random((n, n)))
    return np.fft.ifft2(spec).real.astype(np.float32)


def _timed(fn, min_time: float, per_call: int, sync) -> float:
    fn()
    sync()
    n, t0 = 0, time.perf_counter()
    while True:
        fn()
        sync()
        n += 1
        dt = time.perf_counter() - t0
        if dt >= min_time:
            return n * per_call / dt


def _replicated(one: PreparedFilters, K: int) -> PreparedFilters:
    """A K-filter bank of copies of the one-filter ``one`` in its stored form (contiguous memory)."""

    def rep(t):
        return None if t is None else t.expand(K, *t.shape[1:]).contiguous()

    return PreparedFilters(
        shape=(K, *one.shape[1:]),
        half=rep(one.half),
        codes=rep(one.codes),
        full=None if one.half is not None or one.codes is not None else rep(one.full),
        lut=one.lut,
        code_scale=one.code_scale,
    )


def _rates(fns: dict, min_time: float, sync, warm: bool = True) -> dict:
    """Rates (items/s) of ``fns`` {name: (fn, items per call)} measured *interleaved*: after one warm-up
    call each (``warm``; skipped for long calls, whose FFT plans the first chunk makes), rounds call every fn once, until the rounds last ``min_time`` per fn (at least one round);
    rate = items / median call time. Interleaving makes the ratios robust to a load that drifts during
    the run (this 2-core VM is shared)."""
    for fn, _ in fns.values() if warm else ():
        fn()
        sync()
    times: dict = {name: [] for name in fns}
    t0 = time.perf_counter()
    while True:
        for name, (fn, _) in fns.items():
            t = time.perf_counter()
            fn()
            sync()
            times[name].append(time.perf_counter() - t)
        if time.perf_counter() - t0 >= min_time * len(fns):
            break
    return {name: fns[name][1] / float(np.median(v)) for name, v in times.items()}


def _peak_rss_mb() -> float:
    """Peak resident set of this process so far, MB (Linux reports KB, macOS bytes)."""
    r = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return r / 1024.0 if sys.platform != "darwin" else r / 2**20


def _fft_ms(size: int, chunk: int) -> dict:
    """Inverse FFT alone, ms per plane, batches of ``chunk``: FFTW c2r (the ideal path), pocketfft c2c
    (the coded path), scipy single-plane c2r / c2c (the loops)."""
    from ._fft import FullSpectrumIFFT, HalfSpectrumIFFT

    rng = np.random.default_rng(0)
    out = {}
    h = HalfSpectrumIFFT(chunk, size, size)
    h.input()[...] = rng.standard_normal(h.input().shape)
    f = FullSpectrumIFFT(chunk, size, size)
    f.input()[...] = rng.standard_normal(f.input().shape)
    x1 = f.input()[0].copy()
    xh = h.input()[0].copy()
    for name, fn, per in (
        ("c2r_batched", h.run, chunk),
        ("c2c_batched", f.run, chunk),
        ("scipy_c2r", lambda: scipy.fft.irfft2(xh, s=(size, size), workers=-1), 1),
        ("scipy_c2c", lambda: scipy.fft.ifft2(x1, workers=-1), 1),
    ):
        out[name] = 1e3 / _timed(fn, 0.3, per, lambda: None)
    return out


def run(
    Ks=(1, 8, 64, 1024),
    *,
    size: int = 512,
    device: str = "cpu",
    chunk: int | None = None,
    min_time: float = 1.5,
    baseline_max_k: int = 1024,
    planes_max_k: int = 64,
    optics_max_k: int = 64,
    optics: bool = True,
    seed: int = 0,
) -> dict:
    """Run the benchmark; returns a JSON-safe dict (see module docstring)."""
    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("--device cuda requested but torch.cuda.is_available() is False on this machine")
    sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)
    chunk = chunk or (8 if dev.type == "cpu" else 64)
    t_start = time.perf_counter()
    rng = np.random.default_rng(seed)
    frame = _scene(size, rng)
    H0 = otmach(np.stack([np.roll(frame, s, axis=1) for s in range(4)]), 1.0, 0.01, 0.1)
    slm = SLM.bipolar_real(8)
    coded0, _ = encode_filter(H0, slm)
    model = full_optical_model()
    gen = torch.Generator(device=dev).manual_seed(seed)
    x = torch.from_numpy(frame).to(dev)
    ideal1 = prepare_filters(H0, device=dev)
    coded1 = prepare_filters(coded0, device=dev, slm=slm)  # int8 codes
    Xh = scipy.fft.rfft2(frame, workers=-1)
    X = scipy.fft.fft2(frame, workers=-1)
    Hh = H0.numpy()[:, : size // 2 + 1].copy()
    Hc = coded0.numpy()
    rows = []
    for K in Ks:
        row = {"K": K}
        # one prepared filter repeated K times, each copy its own memory (a bank's layout and size; FFT cost
        # does not depend on the values, and preparing K copies would time the checks, not the correlator)
        bank, cb = _replicated(ideal1, K), _replicated(coded1, K)
        row["bank_mb"] = (bank.nbytes + cb.nbytes) / 2**20
        fns = {
            "ideal_per_s": (lambda b=bank: match(x, b, chunk=chunk), K),
            "coded_per_s": (lambda b=cb: match(x, b, chunk=chunk), K),
        }
        if planes_max_k >= K:
            fns["planes_per_s"] = (lambda b=bank: find_peaks(correlate(x, b, chunk=chunk)), K)
        if optics and optics_max_k >= K:
            fns["optics_per_s"] = (lambda b=cb: match(x, b, model, chunk=chunk, generator=gen), K)
        if baseline_max_k >= K:

            def base_real(K=K):
                for _ in range(K):
                    c = scipy.fft.irfft2(Xh * Hh, s=(size, size), workers=-1)
                    np.argmax(c * c)

            def base_complex(K=K):
                for _ in range(K):
                    c = scipy.fft.ifft2(X * Hc, workers=-1)
                    np.argmax(c.real**2 + c.imag**2)

            fns["baseline_per_s"] = (base_real, K)
            fns["scipy_complex_per_s"] = (base_complex, K)
        row.update(_rates(fns, min_time, sync, warm=K <= 64))
        if "planes_per_s" in row:
            row["planes_vs_match"] = row["planes_per_s"] / row["ideal_per_s"]
        if "baseline_per_s" in row:
            row["ideal_vs_baseline"] = row["ideal_per_s"] / row["baseline_per_s"]
            row["coded_vs_scipy"] = row["coded_per_s"] / row["scipy_complex_per_s"]
            if "optics_per_s" in row:
                row["optics_vs_baseline"] = row["optics_per_s"] / row["scipy_complex_per_s"]
        del bank, cb
        clear_cache()
        row["peak_rss_mb"] = _peak_rss_mb()
        rows.append(row)
    fft = _fft_ms(size, chunk) if dev.type == "cpu" else {}
    return {
        "benchmark": "correlator",
        "size": size,
        "device": str(dev) if dev.type == "cpu" else torch.cuda.get_device_name(dev),
        "chunk": chunk,
        "torch_threads": torch.get_num_threads(),
        "cpus": os.cpu_count(),
        "machine": platform.processor() or platform.machine(),
        "fftw": __import__("correlator._fft", fromlist=["HAVE_FFTW"]).HAVE_FFTW,
        "target_per_s": {"ideal": 3000, "coded": 1500, "vs_scipy": 1.5, "planes_vs_match": 0.8},
        "fft_ms": fft,
        "peak_rss_mb": _peak_rss_mb(),
        "wall_s": time.perf_counter() - t_start,
        "rows": rows,
    }


def format_table(result: dict) -> str:
    lines = [
        f"correlator benchmark: {result['size']}² frame vs K filters on {result['device']} "
        f"({result['cpus']} CPUs, torch threads {result['torch_threads']}, chunk {result['chunk']}, "
        f"FFTW {'on' if result['fftw'] else 'off'}), {result['wall_s']:.0f} s, peak RSS "
        f"{result['peak_rss_mb']:.0f} MB",
        f"{'K':>6} {'ideal/s':>8} {'coded/s':>8} {'planes/s':>9} {'optics/s':>9} {'scipy r/s':>10} "
        f"{'scipy c/s':>10} {'ideal x':>8} {'coded x':>8} {'planes/m':>9} {'bank MB':>8} {'RSS MB':>7}",
    ]
    for r in result["rows"]:

        def f(key, fmt="{:8.0f}", r=r):
            return fmt.format(r[key]) if key in r else " " * (len(fmt.format(0.0)))

        lines.append(
            f"{r['K']:>6} {f('ideal_per_s')} {f('coded_per_s')} {f('planes_per_s', '{:9.0f}')} "
            f"{f('optics_per_s', '{:9.0f}')} {f('baseline_per_s', '{:10.0f}')} "
            f"{f('scipy_complex_per_s', '{:10.0f}')} {f('ideal_vs_baseline', '{:8.2f}')} "
            f"{f('coded_vs_scipy', '{:8.2f}')} {f('planes_vs_match', '{:9.2f}')} {f('bank_mb', '{:8.0f}')} "
            f"{f('peak_rss_mb', '{:7.0f}')}"
        )
    if result.get("fft_ms"):
        lines.append(
            "inverse FFT alone, ms/plane: " + ", ".join(f"{k} {v:.2f}" for k, v in result["fft_ms"].items())
        )
    t = result["target_per_s"]
    lines.append(
        f"bars: ideal >= {t['ideal']}/s, coded >= {t['coded']}/s, each >= {t['vs_scipy']}x its scipy loop, "
        f"planes >= {t['planes_vs_match']}x match; peak RSS <= 2048 MB"
    )
    return "\n".join(lines)
