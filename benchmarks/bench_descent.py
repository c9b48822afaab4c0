"""Rendered-descent evaluation of both scenarios: plan + build the bank on a segment, fly, print the table.

    MUJOCO_GL=egl PYOPENGL_PLATFORM=egl .venv/bin/python benchmarks/bench_descent.py [--segment LO HI] [--out DIR]

The full descents need more filters than [bank] max_filters (see docs/bank_planning.md: ~420 filters for
seed-fast-descent at the tolerances measured there), so by default each scenario is evaluated on one
segment of its visible descent (seed-fast-descent 3000-5000 m, mars-edl 1000-2000 m). Prints the bank
build cost, the lock / hand-off / fix-error table per altitude band beside the paper's Table 1 sampling,
and writes the figures.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

SEGMENTS = {"seed-fast-descent": (3000.0, 5000.0), "mars-edl": (1000.0, 2000.0)}


def main() -> None:
    from edl.config.scenario import load_scenario
    from edl.ground import descent_eval as de
    from edl.ground import plan as bp

    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", action="append", default=None)
    ap.add_argument("--segment", type=float, nargs=2, default=None)
    ap.add_argument("--out", default="out/descent")
    a = ap.parse_args()
    for name in a.scenario or list(SEGMENTS):
        sc = load_scenario(name)
        lo, hi = a.segment or SEGMENTS[name]
        levels = bp.terrain_levels(sc)
        t0 = time.perf_counter()
        plan = bp.plan_bank(sc, levels, altitude_range_m=(lo, hi))
        print("\n".join(plan.summary()))
        bank, plan, st = bp.build_bank(sc, levels, plan=plan)
        print(
            f"{name}: bank of {len(bank)} filters built in {time.perf_counter() - t0:.0f} s "
            f"(render {st['render_s']:.0f} s, synthesis {st['synth_s']:.0f} s)"
        )
        res = de.run_descent(sc, levels, bank, config=de.EvalConfig(start_altitude_m=hi))
        print(de.format_summary(de.summarize(res)))
        for p in de.write_figures(res, Path(a.out) / name):
            print("wrote", p)


if __name__ == "__main__":
    main()
