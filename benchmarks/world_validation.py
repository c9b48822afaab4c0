"""The EDL world's timeline and attitude per phase, the table of docs/world.md ("Validation against MSL").

    .venv/bin/python benchmarks/world_validation.py [--scenario mars-edl] [--set vehicle.aero_model=tables ...]

Flies each scenario's truth loop (edl.truth.validation.attitude_timeline: World + sequencer + truth-side
controller, no camera) and prints the events and the per-phase statistics as markdown. ``--set`` overrides a
scenario key (``section.key=value``, the value parsed as TOML), e.g. ``--set parachute.swivel=false``.
About 10-30 s of wall time a full descent on the 2-core VM.
"""

from __future__ import annotations

import argparse
import time
import tomllib


def _overrides(items: list[str]) -> dict:
    out: dict = {}
    for item in items:
        key, _, value = item.partition("=")
        section, _, name = key.partition(".")
        if not (section and name and value):
            raise SystemExit(f"--set {item!r}: expected section.key=value, e.g. vehicle.aero_model=tables")
        out.setdefault(section, {})[name] = tomllib.loads(f"v = {value}")["v"]
    return out


def main() -> None:
    from edl.config.scenario import load_scenario
    from edl.truth.validation import attitude_timeline

    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", action="append", default=None)
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    a = ap.parse_args()
    for name in a.scenario or ["mars-edl"]:
        sc = load_scenario(name)
        if a.set:
            sc = sc.with_overrides(**_overrides(a.set))
        t0 = time.perf_counter()
        tl = attitude_timeline(sc)
        wall = time.perf_counter() - t0
        print(f"## {sc.name} (aero_model {sc.vehicle.aero_model}, seed {sc.seed}; {wall:.1f} s wall)\n")
        print("| event | t (s) | altitude AGL (m) | Mach | speed (m/s) |\n|---|---:|---:|---:|---:|")
        for ev, (t, h, m, v) in tl.events.items():
            print(f"| {ev} | {t:.2f} | {h:.0f} | {m:.3f} | {v:.1f} |")
        print(
            "\n| phase | s | AoA max (deg) | AoA p95 | rate max (deg/s) | rate p95 | rate period (s) "
            "| spin (deg/s) | canopy spin |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|"
        )
        for ph, s in tl.phases.items():
            print(
                f"| {ph} | {s.duration_s:.1f} | {s.aoa_max_deg:.2f} | {s.aoa_p95_deg:.2f} | {s.rate_max_dps:.2f} "
                f"| {s.rate_p95_dps:.2f} | {s.rate_period_s:.2f} | {s.spin_mean_dps:.2f} "
                f"| {s.canopy_spin_mean_dps:.2f} |"
            )
        print()


if __name__ == "__main__":
    main()
