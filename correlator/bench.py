"""Throughput benchmark of the correlator: filter correlations per second at 512² (one frame vs K filters).

Three paths, timed in the same process on the same frame and bank:

- ``ideal``: :func:`correlator.match` with ``optics=None`` (FFTW half-spectrum hot path on CPU, torch on
  CUDA), peaks + PSR + Lanczos sub-pixel for every filter;
- ``optics``: :func:`correlator.match` through a full :class:`correlator.optics.OpticalModel` (every stage
  on: input SLM levels/contrast/dead pixels, pupil, filter-SLM coding and leakage, misalignment, detector
  noise, ADC) — the complex 4f path;
- ``baseline``: a straightforward loop, one filter at a time, ``scipy.fft.ifft2(scipy.fft.fft2(x) * H)``
  (all cores, ``workers=-1``), intensity, ``numpy.argmax`` — what one writes first.

Rate = filters correlated / wall time, over repeated calls lasting at least ``min_time`` seconds after one
warm-up call. The machine's load changes these numbers; compare ratios within one run.
"""

from __future__ import annotations

import os
import platform
import time

import numpy as np
import scipy.fft
import torch

from . import otmach
from .correlate import match, prepare_filters
from .optics import Detector, FilterSLM, FourierLens, InputSLM, Misalignment, OpticalModel
from .slm import SLM, encode_filter


def full_optical_model() -> OpticalModel:
    """Every device stage on, at plausible bench values (documented in docs/optics.md)."""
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


def run(
    Ks=(1, 8, 64, 1024),
    *,
    size: int = 512,
    device: str = "cpu",
    chunk: int | None = None,
    min_time: float = 1.5,
    baseline_max_k: int = 64,
    optics: bool = True,
    seed: int = 0,
) -> dict:
    """Run the benchmark; returns a JSON-safe dict (see module docstring)."""
    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("--device cuda requested but torch.cuda.is_available() is False on this machine")
    sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)
    chunk = chunk or (8 if dev.type == "cpu" else 64)
    rng = np.random.default_rng(seed)
    frame = _scene(size, rng)
    H0 = otmach(np.stack([np.roll(frame, s, axis=1) for s in range(4)]), 1.0, 0.01, 0.1)
    coded0, _ = encode_filter(H0, SLM.bipolar_real(8))
    model = full_optical_model()
    gen = torch.Generator(device=dev).manual_seed(seed)
    x = torch.from_numpy(frame).to(dev)
    rows = []
    for K in Ks:
        bank = prepare_filters(H0[None].expand(K, -1, -1).contiguous(), device=dev)
        row = {"K": K}
        row["ideal_per_s"] = _timed(lambda b=bank: match(x, b, chunk=chunk), min_time, K, sync)
        if optics:
            cb = prepare_filters(coded0[None].expand(K, -1, -1).contiguous(), device=dev)
            row["optics_per_s"] = _timed(
                lambda b=cb: match(x, b, model, chunk=chunk, generator=gen), min_time, K, sync
            )
        if baseline_max_k >= K:
            Hn = H0.numpy()

            def base(K=K, Hn=Hn):
                X = scipy.fft.fft2(frame, workers=-1)
                for _ in range(K):
                    c = scipy.fft.ifft2(X * Hn, workers=-1)
                    np.argmax(c.real**2 + c.imag**2)

            row["baseline_per_s"] = _timed(base, min_time, K, lambda: None)
            row["ideal_vs_baseline"] = row["ideal_per_s"] / row["baseline_per_s"]
            if optics:
                row["optics_vs_baseline"] = row["optics_per_s"] / row["baseline_per_s"]
        rows.append(row)
        del bank
    return {
        "benchmark": "correlator",
        "size": size,
        "device": str(dev) if dev.type == "cpu" else torch.cuda.get_device_name(dev),
        "chunk": chunk,
        "torch_threads": torch.get_num_threads(),
        "cpus": os.cpu_count(),
        "machine": platform.processor() or platform.machine(),
        "fftw": __import__("correlator._fft", fromlist=["HAVE_FFTW"]).HAVE_FFTW,
        "target_per_s": 1000,
        "rows": rows,
    }


def format_table(result: dict) -> str:
    lines = [
        f"correlator benchmark: {result['size']}² frame vs K filters on {result['device']} "
        f"({result['cpus']} CPUs, torch threads {result['torch_threads']}, chunk {result['chunk']}, "
        f"FFTW {'on' if result['fftw'] else 'off'})",
        f"{'K':>6} {'ideal/s':>10} {'optics/s':>10} {'scipy loop/s':>13} {'ideal x':>8} {'optics x':>9}",
    ]
    for r in result["rows"]:

        def f(key, fmt="{:10.0f}", r=r):
            return fmt.format(r[key]) if key in r else " " * (len(fmt.format(0.0)))

        lines.append(
            f"{r['K']:>6} {f('ideal_per_s')} {f('optics_per_s')} {f('baseline_per_s', '{:13.0f}')} "
            f"{f('ideal_vs_baseline', '{:8.2f}')} {f('optics_vs_baseline', '{:9.2f}')}"
        )
    lines.append(f"target: >= {result['target_per_s']} filter correlations/s for every K >= 8 (ideal path)")
    return "\n".join(lines)
