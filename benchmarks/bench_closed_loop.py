"""Closed-loop speed: simulated seconds per wall second, per stage, with the MOC's device switched.

Flies one scenario (default ``mars-edl``; ``--scenario mars-edl-terminal`` for the segment from 2.6 km)
several times in one process and prints, for each run, the real-time factor (sim s / wall s), its ratio to
the IMU + altimeter baseline of the same process (no camera, no MOC), the wall time per stage and the LOCK
fix error against the frames' true camera poses:

- ``imu+alt``: the baseline;
- ``moc <device>`` for each ``--devices`` entry (``[link] moc_device``: ``coded`` = the MOC as flown so far,
  ``ideal``, ``optical`` = the coded filters through ``correlator.optics.OpticalModel``), the scenario's
  own filter rate (what ``moc-sim run`` flies);
- with ``--compare-warps``: ``coded`` again with the virtual-camera warps on kornia
  (``correlator.warp.warp_frames(..., backend="kornia")``, the path before the OpenCV one): the speed-up
  and the change of the LOCK fix error that the warp backend makes (interpolation rounding);
- with ``--forced``: ``coded`` at 8 correlations on every MOC frame (``DeviceConfig.fill_budget`` with
  ``[link] moc_filter_rate_hz = 8 x moc_rate_hz``; the padding correlates in a call of its own and its
  peaks are discarded), the workload of the issue-20 bar as first measured.

Stages (``edl.harness.loop.TIMING_STAGES``, timers in the loop): physics, nav, guidance, render setup (the
GL context, once), render, sensor, link, moc; the moc stage split by timers this script wraps around the
device's calls for the run (``correlator.device``'s ``warp_frames`` and ``match``, the peak functions of
``correlator.correlate`` / ``correlator.peaks`` (outermost call only), ``Tracker.schedule`` /
``Tracker.update``): warps, correlations (match
minus its peaks), peaks, tracker, other (hint, pixel predictions, fix mapping).

``--warps`` first times one 512² virtual-camera warp with each ``correlator.warp.warp_frames`` backend
(OpenCV, kornia) on the same frame, median of 15.

    .venv/bin/python benchmarks/bench_closed_loop.py [--scenario NAME] [--max-sim-s S | --quick]
        [--devices coded,optical] [--compare-warps] [--forced] [--warps] [--bank DIR]

``--quick``: the first 40 simulated seconds. ``--bank DIR`` loads a bank directory
(``correlator.bank.FilterBank.load``) instead of the scenario's cached one (``edl.ground.cache``), e.g. to
time the loop while the cache would re-plan after a code change. Timings vary 10-50 % with the load on the
2-core VM: compare within one run.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import math
import statistics
import sys
import time
from contextlib import contextmanager


class StageTimers:
    """Wall-time accumulators around callables, installed for the duration of a ``with`` block."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self._depth: dict[str, int] = {}

    def _wrap(self, fn, name: str):
        @functools.wraps(fn)
        def timed(*a, **kw):
            # only the outermost call of a stage counts (a wrapped peak function calling another one)
            depth = self._depth.get(name, 0)
            self._depth[name] = depth + 1
            t0 = time.perf_counter()
            try:
                return fn(*a, **kw)
            finally:
                self._depth[name] = depth
                if depth == 0:
                    self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - t0

        return timed

    @contextmanager
    def installed(self):
        """Wrap the MOC's inner calls: (owner, attribute, stage) where the attribute exists."""
        from correlator.tracker import Tracker

        # the modules themselves (``correlator.correlate`` the attribute is the function of that name)
        cc, cd, cp = (importlib.import_module(f"correlator.{m}") for m in ("correlate", "device", "peaks"))

        targets = [(cd, "warp_frames", "warps"), (cd, "match", "match"), (Tracker, "schedule", "tracker")]
        targets += [(Tracker, "update", "tracker")]
        peak_fns = ("find_peaks", "peaks_of_field", "peaks_of_amplitude")
        targets += [(m, n, "peaks") for m in (cc, cp) for n in peak_fns]
        saved = []
        for owner, attr, stage in targets:
            if hasattr(owner, attr):
                fn = getattr(owner, attr)
                saved.append((owner, attr, fn))
                setattr(owner, attr, self._wrap(fn, stage))
        try:
            yield self
        finally:
            for owner, attr, fn in reversed(saved):
                setattr(owner, attr, fn)

    def moc_split(self, moc_s: float) -> dict[str, float]:
        s = self.seconds
        warps, match, peaks, tracker = (s.get(k, 0.0) for k in ("warps", "match", "peaks", "tracker"))
        return {
            "warps": warps,
            "correlations": match - peaks,
            "peaks": peaks,
            "tracker": tracker,
            "other": moc_s - warps - match - tracker,
        }


@contextmanager
def kornia_warps(on: bool):
    """While on: ``correlator.device`` warps with ``warp_frames(..., backend="kornia")``."""
    cd = importlib.import_module("correlator.device")
    fn = cd.warp_frames
    if on:
        cd.warp_frames = functools.partial(fn, backend="kornia")
    try:
        yield
    finally:
        cd.warp_frames = fn


def lock_errors_px(sim) -> list[float]:
    """LOCK fix errors of the run, px: each fix against its landmark projected with the frame's true pose."""
    from correlator.tracker import TrackState
    from edl.harness.loop import fixes_with_truth

    return [e for _, f, _, e in fixes_with_truth(sim) if f.state is TrackState.LOCK]


def time_warps(n: int = 15) -> dict[str, float]:
    """Median ms of one 512² pointed (homography) warp with zoom < 1 (blur included) per backend."""
    import numpy as np
    import torch

    from correlator.warp import pointed_warp, warp_frames

    rng = np.random.default_rng(0)
    x = torch.from_numpy(rng.random((512, 512), dtype=np.float32))
    c, s = math.cos(0.3), math.sin(0.3)
    R = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    w = pointed_warp(0.8, R, 955.0, (255.5, 255.5), (320.0, 200.0))
    out = {}
    for backend in ("opencv", "kornia"):
        ts = []
        for _ in range(n):
            t0 = time.perf_counter()
            warp_frames(x, w, backend=backend)
            ts.append(time.perf_counter() - t0)
        out[backend] = 1e3 * statistics.median(ts)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="mars-edl", help="embedded scenario (default mars-edl)")
    ap.add_argument("--max-sim-s", type=float, default=None, help="stop each run after S simulated seconds")
    ap.add_argument("--quick", action="store_true", help="the first 40 simulated seconds")
    ap.add_argument("--devices", default="coded,optical", help="comma-separated [link] moc_device values")
    ap.add_argument("--forced", action="store_true", help="also coded at 8 correlations every frame")
    ap.add_argument("--warps", action="store_true", help="time one 512² warp per backend first")
    ap.add_argument("--compare-warps", action="store_true", help="also coded with the kornia warp backend")
    ap.add_argument("--bank", default=None, help="bank directory to load instead of the cached one")
    args = ap.parse_args(argv)
    devices = [d.strip() for d in args.devices.split(",") if d.strip()]
    from edl.config.scenario import load_scenario, scenario_with_overrides
    from edl.harness.loop import TIMING_STAGES, Simulation

    if args.warps:
        ms = time_warps()
        print(
            f"one 512² homography warp (zoom 0.8, blur included), median of 15: OpenCV {ms['opencv']:.2f} ms, "
            f"kornia {ms['kornia']:.2f} ms, ratio {ms['kornia'] / ms['opencv']:.1f}x"
        )
    sc = load_scenario(args.scenario)
    if args.bank is not None:
        from correlator.bank import FilterBank

        bank = FilterBank.load(args.bank)
    else:
        from edl.ground.cache import scenario_bank

        bank = scenario_bank(sc)
    limit = 40.0 if args.quick else args.max_sim_s
    runs = [("imu+alt (baseline)", sc, "imu+alt", None)]
    for d in devices:
        runs.append((f"moc {d}", scenario_with_overrides(sc, {"link": {"moc_device": d}}), "imu+alt+moc", None))
    if args.compare_warps:
        coded = scenario_with_overrides(sc, {"link": {"moc_device": "coded"}})
        runs.append(("moc coded, kornia warps", coded, "imu+alt+moc", "kornia"))
    if args.forced:
        every = scenario_with_overrides(sc, {"link": {"moc_filter_rate_hz": 8 * sc.sim.moc_rate_hz}})
        runs.append(("moc coded, 8 correlations every frame (forced)", every, "imu+alt+moc", "forced"))
    print(f"scenario {sc.name} seed {sc.seed}, bank of {len(bank)} filters, max_sim_s {limit}")
    base_rt = None
    for name, scen, sensors, variant in runs:
        sim = Simulation(scen, nav_sensors=sensors, bank=bank if "moc" in sensors else None)
        if variant == "forced":
            from dataclasses import replace

            dev = sim.processor.device
            dev.config = replace(dev.config, fill_budget=True)
        timers = StageTimers()
        with kornia_warps(variant == "kornia"), timers.installed():
            s = sim.run(limit)
        rt = s.sim_s / s.wall_s
        base_rt = rt if base_rt is None else base_rt
        tm = {k: sim.timing.get(k, 0.0) for k in TIMING_STAGES}
        line = f"{name}: {s.sim_s:.1f} sim s in {s.wall_s:.1f} wall s = {rt:.2f}x real time"
        line += f" ({rt / base_rt:.2f} of the baseline)"
        if sim.processor is not None:
            frames = len(sim.processor.results)
            corr = sim.processor.device.filters_run / max(frames, 1)
            errs = sorted(lock_errors_px(sim))
            med = statistics.median(errs) if errs else math.nan
            p95 = errs[min(len(errs) - 1, int(0.95 * len(errs)))] if errs else math.nan
            line += (
                f"; {frames} MOC frames, {corr:.2f} correlations per frame; {len(errs)} LOCK fixes, "
                f"error median {med:.3f} px, p95 {p95:.3f} px; lock {s.lock_fraction:.3f} of "
                f"{s.covered_frames} covered frames"
            )
        print(line)
        total = sum(tm.values())
        print("   stages: " + ", ".join(f"{k} {v:.1f} s ({100 * v / max(total, 1e-9):.0f} %)" for k, v in tm.items()))
        if sim.processor is not None:
            split = timers.moc_split(tm["moc"])
            print(
                "   moc:    "
                + ", ".join(f"{k} {v:.2f} s ({100 * v / max(tm['moc'], 1e-9):.0f} %)" for k, v in split.items())
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
