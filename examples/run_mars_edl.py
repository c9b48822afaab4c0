"""Fly the mars-edl terminal segment closed loop (MOC + altimeter + IMU) and write the report folder.

    python examples/run_mars_edl.py [--out runs/example] [--quick]

The scenario is the embedded ``mars-edl-terminal`` (2.6 km under the parachute to touchdown). --quick flies
it with IMU + altimeter only, for 10 simulated seconds, in well under a minute. Copy this file and edit
OVERRIDES (TOML-shaped tables laid over the scenario) to make your case, e.g. stronger winds.
"""

from __future__ import annotations

import argparse

from edl.mission import run_scenario

SCENARIO = "mars-edl-terminal"
# e.g. {"wind": {"sigma_horizontal_mps": 4.0}} for stronger gusts; {} flies the scenario as it is
OVERRIDES: dict = {}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="runs/example-mars-edl")
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    summary = run_scenario(
        SCENARIO,
        overrides=OVERRIDES,
        nav_sensors="imu+alt" if args.quick else "imu+alt+moc",
        report_dir=args.out,
        max_sim_s=10.0 if args.quick else None,
        progress=not args.quick,
    )
    print(summary.format())
    print(f"report: {args.out}")


if __name__ == "__main__":
    main()
