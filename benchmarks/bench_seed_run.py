"""The paper's own run, whole: seed-fast-descent (55 km -> 20 m at 7 km/s, 45 deg/s spin) per seed and MOC
configuration, with the tables of docs/seed_run.md.

Each configuration flies the full prescribed profile (62 s simulated) with the scenario's own bank for
that configuration (planned once per configuration, on disk: ``edl.ground.cache``), every seed the same
draws for every configuration (``--seed`` replaces the scenario's seed: sensor noise, optical detector
noise). Configurations (``--configs``):

- ``optical``: the scenario as shipped: virtual camera (the device derotates and zooms each frame with the
  navigation hint), the 4f optical correlation model (``[link] moc_device = "optical"``);
- ``coded``: the same bank, its SLM codes correlated digitally (no optics);
- ``ideal``: the same bank's unquantised filters, digitally;
- ``rotation``: the paper's way of handling the spin: no virtual camera, full-rotation filters
  (``[bank] virtual_camera = false``, ``sector_deg = 360``, ``angle_step_deg = 5``: each band's filter
  trained over its rotations and scales), the optical device; without the virtual camera's zoom the
  planner's bands need 10 filters at the same band ratio (3.1; the last band is not merged into the one
  above), so ``max_filters = 10``;
- ``imu+alt``: no MOC (the baseline of the wall-time ratio, and what navigation does without the MOC).

Printed per run: lock (covered frames with a LOCK fix), a LOCK fix within 3 px, hand-off gap frames,
LOCK fix error median / p95 (px, against the landmark projected with the true camera pose), the Table 1
rows at 50 km, 10 km and 1 km (median error px / m), the navigation error at the end (20 m), wall time and its ratio to the ``imu+alt`` run of the same seed in this process.

    .venv/bin/python benchmarks/bench_seed_run.py [--seeds 2004,1,2] [--configs optical,coded,rotation,imu+alt]
        [--out DIR] [--json FILE]

One run takes 4-6 min on the 2-core VM (the bank of a configuration ~2 min the first time).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

CONFIGS = {
    "optical": {},
    "coded": {"link": {"moc_device": "coded"}},
    "ideal": {"link": {"moc_device": "ideal"}},
    "rotation": {
        "bank": {"virtual_camera": False, "sector_deg": 360.0, "angle_step_deg": 5.0, "max_filters": 10}
    },
    "imu+alt": None,
}


def nav_error_end(tel) -> float:
    from edl.harness.report import truth_position_at

    nv = tel["nav"]
    e = np.linalg.norm(nv["r_BN_N"] - truth_position_at(tel["truth"], nv["t_ns"]), axis=1)
    return float(e[-1])


def fly_one(name: str, seed: int, out: Path) -> dict:
    from edl.config.scenario import load_scenario
    from edl.harness.report import table1_rows, tracking_summary
    from edl.harness.telemetry import read_telemetry
    from edl.mission import run_scenario

    sc = load_scenario("seed-fast-descent")
    ov = CONFIGS[name]
    sensors = "imu+alt" if ov is None else "imu+alt+moc"
    tel_path = out / f"{name}-{seed}.h5"
    t0 = time.perf_counter()
    s = run_scenario(sc, seed=seed, overrides=ov or None, nav_sensors=sensors, telemetry=tel_path)
    wall = time.perf_counter() - t0
    tel = read_telemetry(tel_path)
    c = s.consistency or {}
    row = {
        "config": name,
        "seed": seed,
        "wall_s": wall,
        "sim_s": s.sim_s,
        "nav_end_m": nav_error_end(tel),
        "first_fix_m": c.get("first_fix_height_m"),
        "nees_in_bounds": c.get("nees_in_bounds"),
    }
    if sensors != "imu+alt":
        t = tracking_summary(tel)
        rows = {r["height_m"]: r for r in table1_rows(tel, sc.camera.fovy_deg, sc.camera.width)}
        row.update(
            covered=t["covered_frames"],
            locked=t["locked"],
            correct=t["correct"],
            gap_frames=t["handoff_gap_frames"],
            median_px=t["median_px"],
            p95_px=t["p95_px"],
            fixes_used=s.fixes_used,
            table1={f"{h / 1000:g} km": rows[h] for h in (50_000.0, 10_000.0, 1_000.0)},
            inputs=t.get("inputs"),
        )
    return row


def fmt(v, f=".2f"):
    return "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, f)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="2004,1,2")
    ap.add_argument("--configs", default="optical,coded,rotation,imu+alt")
    ap.add_argument("--out", type=Path, default=Path("out/bench-seed-run"))
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args()
    seeds = [int(s) for s in a.seeds.split(",")]
    names = [c.strip() for c in a.configs.split(",")]
    bad = [c for c in names if c not in CONFIGS]
    if bad:
        raise SystemExit(f"--configs: unknown {bad}; known: {list(CONFIGS)}")
    a.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for seed in seeds:
        for name in names:
            r = fly_one(name, seed, a.out)
            rows.append(r)
            print(json.dumps(r, default=float), flush=True)
    base = {r["seed"]: r["wall_s"] for r in rows if r["config"] == "imu+alt"}
    print(
        "\n| config | seed | lock | ≤3 px | gap frames | LOCK median px | p95 px | 50 km px (m) | 10 km px (m) "
        "| 1 km px (m) | nav at 20 m (m) | wall s | × imu+alt |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        ratio = r["wall_s"] / base[r["seed"]] if r["seed"] in base else None
        if "locked" in r:
            t1 = [f"{fmt(v['median_error_px'])} ({fmt(v['median_error_m'])})" for v in r["table1"].values()]
            print(
                f"| {r['config']} | {r['seed']} | {r['locked']:.1%} | {r['correct']:.1%} | {r['gap_frames']} | "
                f"{fmt(r['median_px'])} | {fmt(r['p95_px'])} | {' | '.join(t1)} | {r['nav_end_m']:.2f} | "
                f"{r['wall_s']:.0f} | {fmt(ratio)} |"
            )
        else:
            print(
                f"| {r['config']} | {r['seed']} | — | — | — | — | — | — | — | — | {r['nav_end_m']:.1f} | "
                f"{r['wall_s']:.0f} | 1.00 |"
            )
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1, default=float))


if __name__ == "__main__":
    main()
