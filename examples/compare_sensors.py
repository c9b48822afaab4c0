"""Compare navigation sensor sets on one scenario and seed: IMU, IMU + altimeter, IMU + altimeter + MOC.

    python examples/compare_sensors.py [--out runs/compare] [--quick]

--quick compares IMU and IMU + altimeter over the first 10 s of the terminal segment (no MOC, no bank).
"""

from __future__ import annotations

import argparse

from edl.harness.report import write_comparison
from edl.mission import run_scenario

SCENARIO = "mars-edl-terminal"  # the mars-edl terminal segment (scenarios/mars-edl-terminal.toml)
OVERRIDES: dict = {}  # TOML-shaped tables laid over the scenario, the same for every sensor set


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="runs/example-compare")
    ap.add_argument("--seed", type=int, default=None)
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    sets = ("imu", "imu+alt") if args.quick else ("imu", "imu+alt", "imu+alt+moc")
    runs = [
        run_scenario(
            SCENARIO,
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
