"""Closed-loop speed: simulated seconds per wall second for mars-edl with the MOC in the loop.

Flies the full mars-edl descent (11.5 km to touchdown; ``--scenario mars-edl-terminal`` for the segment
from 2.6 km) with 8 filters per frame at the camera rate ([link] moc_filter_rate_hz = 8 x camera_rate_hz),
and prints sim s / wall s (target >= 1.0) and the wall-time split per component, next to an IMU + altimeter
baseline of the same segment in the same process (no camera, no MOC). A third run forces the full budget:
8 correlations on every MOC frame (``DeviceConfig.fill_budget``: the scheduler offers fewer eligible
filters; the padding correlates in a call of its own and its peaks are discarded), the bar's workload.

    .venv/bin/python benchmarks/bench_closed_loop.py [--scenario NAME] [--quick]   # --quick: the first 40 s only
"""

from __future__ import annotations

import argparse
import sys


def _force_full_budget(device) -> None:
    """Make the MOC correlate exactly its budget on every frame (``DeviceConfig.fill_budget``): the
    scheduler offers fewer eligible filters than the budget (2 landmarks per band, one sector), so this is
    the workload the bar names (8 correlations per frame at the camera rate) without changing what the
    tracker sees (tests/correlator/test_device.py)."""
    from dataclasses import replace

    device.config = replace(device.config, fill_budget=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--scenario", default="mars-edl", help="embedded scenario (default mars-edl)")
    args = ap.parse_args(argv)
    from edl.config.scenario import load_scenario, scenario_with_overrides
    from edl.ground.cache import scenario_bank
    from edl.harness.loop import Simulation

    sc = load_scenario(args.scenario)
    cam = sc.sim.camera_rate_hz
    sc8 = scenario_with_overrides(sc, {"link": {"moc_filter_rate_hz": 8 * cam}})
    bank = scenario_bank(sc)
    limit = 40.0 if args.quick else None
    out = {}
    for name, scen, sensors in (
        ("imu+alt (baseline)", sc, "imu+alt"),
        ("imu+alt+moc, 8 filters/frame", sc8, "imu+alt+moc"),
        ("imu+alt+moc, 8 correlations every frame (forced)", sc8, "imu+alt+moc"),
    ):
        sim = Simulation(scen, nav_sensors=sensors, bank=bank)
        if "forced" in name:
            _force_full_budget(sim.processor.device)
        s = sim.run(limit)
        sched = [n for _, _, n in sim.processor.results] if sim.processor is not None else []
        corr = sim.processor.device.filters_run / max(len(sched), 1) if sim.processor is not None else 0.0
        out[name] = (s, dict(sim.timing), sched, corr)
    print(f"scenario {sc.name} seed {sc.seed}")
    base = out["imu+alt (baseline)"][0]
    for name, (s, tm, sched, corr) in out.items():
        ratio = s.sim_s / s.wall_s
        print(
            f"{name}: {s.sim_s:.1f} sim s in {s.wall_s:.1f} wall s = {ratio:.2f} sim s / wall s"
            + (
                f" (target >= 1.0); scheduled filters per frame mean {sum(sched) / max(len(sched), 1):.2f}, "
                f"max {max(sched or [0])}; correlations per MOC frame {corr:.2f}"
                if sched
                else ""
            )
        )
        total = sum(tm.values())
        print(
            "   split: "
            + ", ".join(f"{k} {v:.1f} s ({100 * v / max(total, 1e-9):.0f} %)" for k, v in tm.items())
        )
    for key in ("imu+alt+moc, 8 filters/frame", "imu+alt+moc, 8 correlations every frame (forced)"):
        moc = out[key][0]
        print(f"ratio [{key}] / baseline speed: {(moc.sim_s / moc.wall_s) / (base.sim_s / base.wall_s):.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
