"""Terrain pyramid speed: fresh build of the default pyramid and its cached load, on this machine.

Prints the per-stage times of the build, the cached load time, the ratios to the targets (build <= 60 s,
cached load <= 2 s) and, as an in-process baseline, the time of one 2048² float64 FFT round trip
(the unit of work of a level's fBm), so numbers from different machines can be compared.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_terrain.py [--set KEY=VALUE ...]
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
import tomllib

import numpy as np
from scipy import fft

from edl.terrain import TerrainParams, build_pyramid

BUILD_TARGET_S = 60.0
LOAD_TARGET_S = 2.0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args(argv)
    table = {k: tomllib.loads(f"v = {v}")["v"] for k, v in (s.split("=", 1) for s in args.set)}
    params = TerrainParams.from_dict(table)

    a = np.random.default_rng(0).standard_normal((2048, 2048))
    t0 = time.perf_counter()
    for _ in range(3):
        fft.irfft2(fft.rfft2(a), s=a.shape)
    fft_s = (time.perf_counter() - t0) / 3

    with tempfile.TemporaryDirectory() as cache:
        t0 = time.perf_counter()
        fresh = build_pyramid(params, cache_dir=cache)
        build_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        cached = build_pyramid(params, cache_dir=cache)
        load_s = time.perf_counter() - t0
        assert cached.from_cache
        identical = all(
            getattr(x, n).tobytes() == getattr(y, n).tobytes()
            for x, y in zip(fresh.levels, cached.levels, strict=True)
            for n in ("height_m", "albedo", "shaded", "mask")
        )
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(
        f"terrain pyramid: {len(fresh.levels)} levels of {params.grid_size}^2 (texture x{params.texture_factor})"
    )
    for lv in fresh.levels:
        print(
            f"  level {lv.index}: grid {lv.spacing_m:g} m, texel {lv.spacing_m / lv.texture_factor:g} m,"
            f" extent {lv.extent_m / 1000:.2f} km, craters {lv.meta['n_craters_rendered']}, rocks {lv.meta['n_rocks_rendered']}"
        )
    for key, value in fresh.stats.items():
        if key.endswith("_s"):
            print(f"  {key:24s} {value:7.2f} s")
    print(f"baseline 2048^2 FFT round trip: {fft_s * 1000:.1f} ms")
    print(
        f"build:       {build_s:7.2f} s  ({build_s / BUILD_TARGET_S:.2f} x target {BUILD_TARGET_S:g} s, {build_s / fft_s:.0f} FFTs)"
    )
    print(f"cached load: {load_s:7.2f} s  ({load_s / LOAD_TARGET_S:.2f} x target {LOAD_TARGET_S:g} s)")
    print(f"cached load bit-identical: {identical};  peak RSS {rss_mb:.0f} MB")
    return 0 if identical else 1


if __name__ == "__main__":
    sys.exit(main())
