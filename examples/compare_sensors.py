"""Compare navigation sensor sets on one scenario and seed: IMU, IMU + altimeter, IMU + altimeter + MOC.

    python examples/compare_sensors.py [--out runs/compare] [--quick]

--quick compares IMU and IMU + altimeter over the first 10 s of the terminal segment (no MOC, no bank).
"""

from __future__ import annotations

import argparse

from edl.report import write_comparison
from edl.sim import run_scenario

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
    ap.add_argument("--out", default="runs/example-compare")
    ap.add_argument("--seed", type=int, default=None)
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    sets = ("imu", "imu+alt") if args.quick else ("imu", "imu+alt", "imu+alt+moc")
    runs = [
        run_scenario(
            "mars-edl",
            seed=args.seed,
            overrides=OVERRIDES,
            nav_sensors=s,
            max_sim_s=10.0 if args.quick else None,
        )
        for s in sets
    ]
    files = write_comparison(runs, args.out)
    print(files["table"].read_text())


if __name__ == "__main__":
    main()
