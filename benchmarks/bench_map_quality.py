"""Map-quality sweep (issue 19, item 4): how good an onboard map the MOC needs, one factor at a time.

The bank planner trains on an onboard map (``[map]``, docs/onboard_map.md); the flight camera sees the world.
Around a reference orbital map (``kind = "orbital"``, ``gsd_m = 0.25``, the flight's own sun, no tie error,
the default PSF and noise) one factor is changed at a time, and ``map = "world"`` (the planner trains on the
flight's own texture) is the baseline:

- ``sun``: the map's sun azimuth minus the flight's (``[terrain]`` 135 deg, elevation 30 deg kept): 0, 30,
  60, 90 deg (``[map] sun_azimuth_deg`` / ``sun_elevation_deg``);
- ``tie``: an orthorectification tie error east (``[map] tie_east_m``): 0, 3, 10, 30 m;
- ``gsd``: the map's ground sampling (``[map] gsd_m``): 0.25, 0.5, 1, 6 m/px;
- ``change``: the fraction of the world's craters up to 50 m the map lacks (a surface changed since it was
  imaged, ``[map] missing_crater_fraction``): 0, 0.1, 0.3, 0.6.

The reference map is one configuration, flown once, and is the 0 / 0 / 0.25 / 0 point of every axis.

For each point: a one-band bank is planned from that map (``edl.ground.plan.plan_bank`` with
``altitude_range_m`` + ``build_bank``, as tests/edl/harness/test_map_in_loop.py), a short window is flown
closed loop (``edl.harness.loop.Simulation``, seed 20260412, the MOC on ``[link] moc_device``: ``coded`` by
default, ``--device optical``), and the MOC's LOCK fixes are scored against the frames' true camera poses:

- error px: |fix pixel - the landmark's map position projected with the true pose| (telemetry
  ``moc_fixes``' ``u_px - u_true_px``); error m: that times the frame's nadir ground sampling (telemetry
  ``error_m``); median, p95, max, and the number of LOCK fixes over 10 m;
- the offset east / north (median and mean, m) that the fix implies: the landmark's map position minus the ground point
  (on the landmark's height plane) of the ray through the fix pixel with the true pose. A map tie error d
  shows here as +d (the fix puts the camera d off, the way the map is);
- navigation: fixes received / used / rejected, the nav position error at the end of the window
  (``RunSummary``), lock fraction of covered frames.

Windows (``--window``):

- ``band1``: mars-edl-terminal from 2.6 km under the parachute (heat shield at 1 s, camera from then), the
  bank for the first band 2.5 -> 1.8 km (``altitude_range_m = (1800, inf)``); the camera (h / 955 m/px,
  30 deg over 512 px) at 2.6 -> 2.1 m/px over 7 s;
- ``low``: mars-edl-terminal with a prescribed descent (``[trajectory] mode = "prescribed"``, no spin, no
  coning) from ``--low-start-m`` (default 150 m) at 10 m/s initial descent speed, the navigation starting
  (3, -2, 0) m off with sigma (5, 5, 3) m (``[nav]``), the bank for the segment down to ``--low-band-min-m``
  (default 60 m); the camera (h / 955 m/px) at ~0.16 -> 0.10 m/px over 7 s, finer than a 0.25 m map. A map
  on which the planner finds no trackable landmark is recorded as such (``plan_error``), not flown.

    .venv/bin/python benchmarks/bench_map_quality.py [--window band1|low] [--max-sim-s S] [--device coded]
        [--axes world,sun,tie,gsd | --points world:0,ref:0,tie:3] [--json FILE] [--plot FILE]
    .venv/bin/python benchmarks/bench_map_quality.py --from-json A.json [B.json ...] [--plot FILE]

Wall time per point (2-core VM, coded, 7 s): ~1 min (the bank: map product, planning, rendering and
synthesis of the band's filters, ~40 s in band1; the flight ~20 s); the first map at a new sun also builds
the terrain at that sun (terrain cache, ~30 s), which is in ``map_s``. Every fix goes into the JSON
(``fixes``); the table's "bank s" is ``map_s + plan_s``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

SEED = 20260412
# the flight's sun: mars-edl's [terrain] default (edl.config.terrain; neither scenario file sets it),
# azimuth clockwise from north, elevation, deg
FLIGHT_SUN = (135.0, 30.0)
REFERENCE = {"kind": "orbital", "gsd_m": 0.25}
AXES = {
    "sun": ("sun azimuth difference, deg", [0.0, 30.0, 60.0, 90.0]),
    "tie": ("tie error east, m", [0.0, 3.0, 10.0, 30.0]),
    "gsd": ("map gsd, m/px", [0.25, 0.5, 1.0, 6.0]),
    "change": ("craters <= 50 m the map lacks, fraction", [0.0, 0.1, 0.3, 0.6]),
}


def map_table(axis: str, value: float, flight_sun=FLIGHT_SUN) -> dict:
    """The ``[map]`` table of one point (``axis == "world"``: the world)."""
    if axis == "world":
        return {"kind": "world"}
    m = dict(REFERENCE)
    if axis == "sun" and value:
        m["sun_azimuth_deg"] = (flight_sun[0] + value) % 360.0
        m["sun_elevation_deg"] = flight_sun[1]
    elif axis == "tie" and value:
        m["tie_east_m"] = float(value)
    elif axis == "gsd":
        m["gsd_m"] = float(value)
    elif axis == "change" and value:
        m["missing_crater_fraction"] = float(value)  # of the craters up to 50 m (the key's default)
    return m


def window_overrides(window: str, low_start_m: float) -> tuple[dict, tuple[float, float]]:
    """(scenario overrides, the bank's altitude_range_m) of a window."""
    if window == "band1":
        return {}, (1800.0, math.inf)
    if window == "low":
        traj = {
            "mode": "prescribed",
            "start_altitude_m": low_start_m,
            "end_altitude_m": 20.0,
            "initial_descent_speed_mps": 10.0,
            "start_east_m": -30.0,
            "start_north_m": 10.0,
            "spin_rate_dps": 0.0,
            "coning_deg": 0.0,
            "coning_rate_dps": 0.0,
        }
        # a navigation that has already been aided down to here: a few metres, not mars-edl's 3 km (at 150 m
        # the 3 km error would put every landmark's predicted pixel far outside the image)
        nav = {"initial_position_error_m": [3.0, -2.0, 0.0], "initial_position_sigma_m": [5.0, 5.0, 3.0]}
        return {"trajectory": traj, "nav": nav}, (None, math.inf)
    raise SystemExit(f"unknown window {window!r}")


def scenario_for(base_name: str, window: str, low_start_m: float, device: str, map_tab: dict):
    from edl.config.scenario import load_scenario, scenario_with_overrides

    base = load_scenario(base_name)
    ov, _ = window_overrides(window, low_start_m)
    if "trajectory" in ov:
        # another trajectory mode: the table is replaced, not overlaid (an overlay keeps the dynamic keys,
        # which the prescribed mode refuses)
        from edl.config.scenario import scenario_with_tables

        base = scenario_with_tables(base, {"trajectory": ov.pop("trajectory")})
    ov = {**ov, "link": {"moc_device": device}, "map": map_tab, "scenario": {"seed": SEED}}
    return scenario_with_overrides(base, ov)


def fix_records(sim) -> list[dict]:
    """Every MOC fix of the run with its truth: state, error px / m, implied offset east / north (m)."""
    from correlator.tracker import TrackState
    from edl.harness.loop import fixes_with_truth

    out = []
    for t, f, truth, err_px in fixes_with_truth(sim):
        r_l = np.asarray(f.r_LN_N, dtype=np.float64)
        ray = truth.intrinsics.ray_C([(f.u, f.v)]) @ np.asarray(truth.R_NC).T
        r_c = np.asarray(truth.r_CN_N, dtype=np.float64)
        s = (r_l[2] - r_c[2]) / ray[0, 2]
        hit = r_c + s * ray[0]
        out.append(
            {
                "t_ns": t,
                "landmark": str(f.landmark_id),
                "lock": f.state is TrackState.LOCK,
                "height_m": float(truth.height_m),
                "error_px": err_px,
                "error_m": err_px * float(truth.footprint_m),
                "offset_e_m": float(r_l[0] - hit[0]),
                "offset_n_m": float(r_l[1] - hit[1]),
            }
        )
    return out


def pct(x, q) -> float:
    return float(np.percentile(x, q)) if len(x) else math.nan


def run_point(args, axis: str, value: float) -> dict:
    from edl.errors import ScenarioError
    from edl.ground.onboard_map import onboard_map_levels
    from edl.ground.plan import build_bank, plan_bank, terrain_levels
    from edl.harness.loop import Simulation

    tab = map_table(axis, value)
    sc = scenario_for(args.scenario, args.window, args.low_start_m, args.device, tab)
    _, (lo, hi) = window_overrides(args.window, args.low_start_m)
    lo = args.low_band_min_m if lo is None else lo
    t0 = time.perf_counter()
    levels = terrain_levels(sc)
    onboard_map_levels(sc, levels)  # the map product (and a terrain at the map's sun): built or cached
    t1 = time.perf_counter()
    try:
        plan = plan_bank(sc, levels, altitude_range_m=(lo, hi))
    except ScenarioError as exc:  # the planner finds no trackable landmark on this map: a result, not a crash
        return {
            "axis": axis, "value": value, "map": tab, "window": args.window, "device": args.device,
            "seed": SEED, "max_sim_s": args.max_sim_s, "map_s": t1 - t0, "plan_s": time.perf_counter() - t1,
            "plan_error": str(exc),
        }  # fmt: skip
    bank, _, _ = build_bank(sc, levels, plan=plan)
    t2 = time.perf_counter()
    sim = Simulation(sc, nav_sensors="imu+alt+moc", bank=bank)
    s = sim.run(args.max_sim_s)
    t3 = time.perf_counter()
    fixes = fix_records(sim)
    lock = [f for f in fixes if f["lock"]]
    e_m = np.array([f["error_m"] for f in lock])
    e_px = np.array([f["error_px"] for f in lock])
    off_e = np.array([f["offset_e_m"] for f in lock])
    off_n = np.array([f["offset_n_m"] for f in lock])
    hs = [f["height_m"] for f in lock]
    return {
        "axis": axis,
        "value": value,
        "map": tab,
        "window": args.window,
        "device": args.device,
        "seed": SEED,
        "max_sim_s": args.max_sim_s,
        "plan_error": None,
        "bank_filters": len(bank),
        "bank_bands": [list(map(float, b.band_m)) for b in plan.bands],
        "bank_landmarks": [[e.spec.landmark_id, *map(float, e.spec.r_LN_N)] for e in bank.entries],
        "map_s": t1 - t0,
        "plan_s": t2 - t1,
        "fly_s": t3 - t2,
        "sim_s": s.sim_s,
        "covered_frames": s.covered_frames,
        "lock_fraction": s.lock_fraction,
        "fixes_all": len(fixes),
        "lock_fixes": len(lock),
        "lock_height_m": [min(hs), max(hs)] if hs else None,
        "err_m_median": pct(e_m, 50),
        "err_m_p95": pct(e_m, 95),
        "err_px_median": pct(e_px, 50),
        "err_px_p95": pct(e_px, 95),
        "err_m_max": float(e_m.max()) if len(e_m) else math.nan,
        "lock_fixes_over_10m": int((e_m > 10.0).sum()),
        "offset_e_m_mean": float(off_e.mean()) if len(off_e) else math.nan,
        "offset_n_m_mean": float(off_n.mean()) if len(off_n) else math.nan,
        "offset_e_m_median": pct(off_e, 50),
        "offset_n_m_median": pct(off_n, 50),
        "fixes_received": s.fixes_received,
        "fixes_used": s.fixes_used,
        "fixes_rejected": s.fixes_rejected,
        "nav_error_final_m": s.nav_error_final_m,
        **(
            {"fixes": [{k: (round(v, 4) if isinstance(v, float) else v) for k, v in f.items()} for f in fixes]}
            if args.with_fixes
            else {}
        ),  # every MOC fix (LOCK or not) with its truth, for checks by hand
    }


HEADER = (
    "| axis | value | filters | bank s | fly s | covered | lock | LOCK fixes | err m med | err m p95 | err m max "
    "| > 10 m | err px med | err px p95 | offset E/N m median | offset E/N m mean | used | rejected | nav err m |"
)


def row_md(r: dict) -> str:
    def f(x, p=2):
        return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{p}f}"

    if r.get("plan_error"):
        return f"| {r['axis']} | {r['value']:g} | no bank: {r['plan_error']} |"
    return (
        f"| {r['axis']} | {r['value']:g} | {r['bank_filters']} | {r['map_s'] + r['plan_s']:.0f} | "
        f"{r['fly_s']:.0f} | {r['covered_frames']} | {f(r['lock_fraction'])} | {r['lock_fixes']} | "
        f"{f(r['err_m_median'])} | {f(r['err_m_p95'])} | {f(r['err_m_max'], 1)} | {r['lock_fixes_over_10m']} | "
        f"{f(r['err_px_median'], 3)} | {f(r['err_px_p95'], 3)} | "
        f"{f(r['offset_e_m_median'])} / {f(r['offset_n_m_median'])} | "
        f"{f(r['offset_e_m_mean'])} / {f(r['offset_n_m_mean'])} | {r['fixes_used']} | {r['fixes_rejected']} | "
        f"{f(r['nav_error_final_m'])} |"
    )


def plot(groups: list[tuple[str, list[dict]]], path: Path) -> None:
    """One row of panels (one per axis of :data:`AXES`) per (title, rows) group: LOCK fix error median / p95 against
    the factor, the map = world run as horizontal lines, 10 m dotted."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(AXES)
    fig, axes = plt.subplots(len(groups), n, figsize=(4.4 * n, 3.8 * len(groups)), sharey="row", squeeze=False)
    for axs, (title, rows) in zip(axes, groups, strict=True):
        world = next((r for r in rows if r["axis"] == "world" and not r.get("plan_error")), None)
        ref = next((r for r in rows if r["axis"] == "ref"), None)
        for ax, (name, (label, values)) in zip(axs, AXES.items(), strict=True):
            pts = [(v, ref if _is_ref(name, v) else _row(rows, name, v)) for v in values]
            if all(r is None for v, r in pts if not _is_ref(name, v)):
                ax.set_title(f"{title}: not swept", fontsize=8)
                ax.set_xlabel(label)
                continue
            bad = [v for v, r in pts if r is not None and r.get("plan_error")]
            pts = [(v, r) for v, r in pts if r is not None and not r.get("plan_error") and r["lock_fixes"]]
            xs = [v for v, _ in pts]
            ax.plot(xs, [r["err_m_median"] for _, r in pts], "o-", label="LOCK fix error, median")
            ax.plot(xs, [r["err_m_p95"] for _, r in pts], "s--", label="LOCK fix error, p95")
            for v in bad:
                ax.axvline(v, color="k", lw=0.8, ls="-.")
                ax.annotate("no bank", (v, 0.5), xycoords=("data", "axes fraction"), rotation=90, fontsize=7)
            if world is not None:
                ax.axhline(world["err_m_median"], color="0.5", lw=1, label="map = world, median")
                ax.axhline(world["err_m_p95"], color="0.5", lw=1, ls="--", label="map = world, p95")
            ax.axhline(10.0, color="r", lw=1, ls=":", label="10 m")
            ax.set_xlabel(label)
            ax.set_yscale("log")
            ax.grid(True, which="both", alpha=0.3)
            ax.set_title(title, fontsize=8)
        axs[0].set_ylabel("LOCK fix ground error, m")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


def _row(rows: list[dict], axis: str, value: float) -> dict | None:
    return next((r for r in rows if r["axis"] == axis and r["value"] == value), None)


def _is_ref(axis: str, value: float) -> bool:
    return {"sun": 0.0, "tie": 0.0, "gsd": 0.25, "change": 0.0}[axis] == value


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--scenario", default="mars-edl-terminal", help="embedded scenario (default mars-edl-terminal)"
    )
    ap.add_argument("--window", default="band1", choices=["band1", "low"])
    ap.add_argument(
        "--max-sim-s", type=float, default=7.0, help="simulated seconds flown per point (default 7)"
    )
    ap.add_argument("--device", default="coded", help="[link] moc_device (default coded; optical, ideal)")
    ap.add_argument(
        "--axes", default="world,sun,tie,gsd,change", help="comma-separated: world, ref, sun, tie, gsd, change"
    )
    ap.add_argument("--points", default=None, help="explicit points axis:value,... (overrides --axes)")
    ap.add_argument("--low-start-m", type=float, default=150.0, help="low window: start altitude, m")
    ap.add_argument("--low-band-min-m", type=float, default=60.0, help="low window: bank band bottom, m")
    ap.add_argument(
        "--json", type=Path, default=None, help="write the rows as JSON (rewritten after each point)"
    )
    ap.add_argument("--plot", type=Path, default=None, help="save the plot, a panel per axis (PNG)")
    ap.add_argument("--with-fixes", action="store_true", help="keep every fix with its truth in the JSON rows")
    ap.add_argument(
        "--from-json", type=Path, nargs="+", default=None, help="only print the tables / plot of JSON files"
    )
    args = ap.parse_args(argv)
    axes = [a.strip() for a in args.axes.split(",") if a.strip()]
    title = f"{args.scenario}, window {args.window}, {args.max_sim_s:g} s, device {args.device}, seed {SEED}"
    if args.from_json:
        groups = []
        for path in args.from_json:
            doc = json.loads(path.read_text())
            groups.append((doc["meta"]["title"], doc["rows"]))
    else:
        points = [("world", 0.0)] if "world" in axes else []
        if any(a in axes for a in ("ref", *AXES)):
            points.append(("ref", 0.0))
        for name in AXES:
            if name in axes:
                points += [(name, v) for v in AXES[name][1] if not _is_ref(name, v)]
        if args.points:  # an explicit subset, e.g. "world:0,ref:0,tie:3"
            points = [(a, float(v)) for a, v in (p.split(":") for p in args.points.split(","))]
        rows = []
        for axis, value in points:
            r = run_point(args, axis, value)
            rows.append(r)
            print(json.dumps(r, default=float), flush=True)
            if args.json:
                args.json.parent.mkdir(parents=True, exist_ok=True)
                meta = {"title": title, "argv": sys.argv[1:], "flight_sun": FLIGHT_SUN}
                args.json.write_text(json.dumps({"meta": meta, "rows": rows}, indent=1, default=float))
        groups = [(title, rows)]
    for title, rows in groups:
        print(title)
        print("reference map ('ref'): orbital, gsd 0.25 m/px, the flight's sun, no tie, default PSF / noise")
        print(HEADER)
        print("|" + "---|" * (HEADER.count("|") - 1))
        for r in rows:
            print(row_md(r))
        print()
    if args.plot is not None:
        plot(groups, args.plot)
    return 0


if __name__ == "__main__":
    sys.exit(main())
