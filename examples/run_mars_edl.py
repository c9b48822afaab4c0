"""Fly the mars-edl scenario closed loop (MOC + altimeter + IMU) and write the report folder.

    python examples/run_mars_edl.py [--out runs/example] [--quick]

--quick flies the terminal segment (2.6 km under the parachute to touchdown) with IMU + altimeter only,
for 10 simulated seconds, in well under a minute. Copy this file and edit OVERRIDES to make your case.
"""

from __future__ import annotations

import argparse

from edl.sim import run_scenario

# Terminal-descent segment of mars-edl (see tests/edl/sim_cases.py); {} flies the whole scenario.
OVERRIDES = {
    "trajectory": {
        "altitude_m": 2600.0,
        "east_m": -150.0,
        "north_m": 50.0,
        "speed_mps": 80.0,
        "flight_path_angle_deg": -80.0,
    },
    "phases": {"heatshield_delay_s": 1.0},
    "bank": {"min_altitude_m": 80.0},
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="runs/example-mars-edl")
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    summary = run_scenario(
        "mars-edl",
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
