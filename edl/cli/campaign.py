"""``moc-sim campaign``: a Monte Carlo campaign over dispersions (``edl.mission.run_campaign``).

Options are checked before any run: ``--runs`` >= 1, ``--workers`` 1..4096, ``--scale`` finite in
[0, 100], ``--max-sim-s`` finite in (0, 1e6], ``--seed`` in [0, 2**63), ``--out`` writable (created).
``--compare`` flies ``imu+alt`` and ``imu+alt+moc`` (plus ``--sensors``) on the same draws (the draws
depend only on the seed, the run index and the dispersions) and writes ``compare.md`` and
``landing_cdf.png`` beside one folder per sensor set. ``--bank-dir`` flies a given bank directory (loaded
and checked before the runs) instead of planning the ``--bank`` cover. Errors exit 2 with one line (``edl.cli``); exit 1
when some runs failed.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from edl.cli.options import SIM_SECONDS, integer, number, seed, writable_dir
from edl.config.bank import BANK_COVERS
from edl.harness.campaign import (
    ENGINES,
    NAV_SENSORS,
    Dispersions,
    format_summary,
    write_comparison,
    write_outputs,
)

COMPARE_SENSORS = ("imu+alt", "imu+alt+moc")
"""``--compare`` flies these sensor sets (and ``--sensors``) on the same draws."""


def _bank_dir(path: str) -> Path:
    """``--bank-dir``: a bank directory that loads (every check of ``correlator.bank.FilterBank.load``),
    before any run."""
    from correlator.bank import FilterBank
    from correlator.errors import CorrelatorError
    from edl.errors import ScenarioError

    try:
        FilterBank.load(path)
    except (CorrelatorError, OSError) as e:
        raise ScenarioError(f"--bank-dir {path}: not a loadable filter bank ({e}); build one with moc-sim bank "
                            "build, or drop --bank-dir to plan the campaign's bank") from e  # fmt: skip
    return Path(path)


def _cli(args: argparse.Namespace) -> int:
    disp = Dispersions.from_toml(args.dispersions) if args.dispersions else Dispersions()
    if args.scale != 1.0:
        disp = disp.scaled(args.scale)
    writable_dir(args.out, "--out")  # before the runs, not after them
    bank_dir = _bank_dir(args.bank_dir) if args.bank_dir else None
    from edl.mission import run_campaign

    sets = [args.sensors]
    if args.compare:
        sets = [x for x in COMPARE_SENSORS if x != args.sensors] + [args.sensors]
    results = []
    for sensors in sets:
        out = Path(args.out) / sensors if args.compare else Path(args.out)
        result = run_campaign(
            args.scenario,
            args.runs,
            engine=args.engine,
            workers=args.workers,
            seed=args.seed,
            dispersions=disp,
            nav_sensors=sensors,
            max_sim_s=args.max_sim_s,
            telemetry_dir=(out / "telemetry") if args.telemetry else None,
            progress=not args.quiet,
            bank_cover=args.bank,
            **({"bank_dir": bank_dir} if bank_dir is not None else {}),
        )
        paths = write_outputs(result, out)
        print(format_summary(result))
        print(f"written: {', '.join(str(p) for p in paths.values())}")
        results.append(result)
    if args.compare:
        paths = write_comparison(results, args.out)
        print(paths["markdown"].read_text(encoding="utf-8"))
        print(f"written: {', '.join(str(p) for p in paths.values())}")
    return 0 if all(r.stats["failed"] == 0 for r in results) else 1


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "campaign",
        help="Monte Carlo campaign over dispersions",
        description="Run a scenario N times over dispersions (initial state, winds, IMU errors, sensor noise, "
        "link faults) on a local process pool or Ray; writes campaign.json, runs.csv and landing_scatter.png.",
    )
    p.add_argument("scenario", help="embedded scenario name (mars-edl, ...) or a .toml path")
    p.add_argument("--runs", type=integer(1), required=True, help="number of runs N (>= 1)")
    p.add_argument(
        "--engine", choices=ENGINES, default="local", help="local process pool (default), ray, serial"
    )
    p.add_argument(
        "--workers", type=integer(1, 4096), default=None, help="processes / Ray CPUs (default: all cores)"
    )
    p.add_argument("--seed", type=seed, default=None, help="campaign seed (default: the scenario's seed)")
    p.add_argument("--sensors", choices=NAV_SENSORS, default="imu+alt+moc", help="navigation sensors")
    p.add_argument("--out", default="campaign-out", help="output folder (default ./campaign-out)")
    p.add_argument(
        "--dispersions", default=None, help="TOML file with a [dispersions] table (see docs/campaign.md)"
    )
    p.add_argument(
        "--scale",
        type=number(0.0, 100.0),
        default=1.0,
        help="multiply every sigma by this factor, 0..100 (0: nominal runs)",
    )
    p.add_argument(
        "--max-sim-s",
        type=SIM_SECONDS,
        default=None,
        help="stop each run after this many simulated seconds (finite, > 0, <= 1e6)",
    )
    p.add_argument(
        "--telemetry", action="store_true", help="also write each run's HDF5 telemetry to OUT/telemetry"
    )
    p.add_argument(
        "--compare",
        action="store_true",
        help="also fly imu+alt (and imu+alt+moc) on the same draws: OUT/<sensors>/ each, OUT/compare.md and "
        "OUT/landing_cdf.png",
    )
    p.add_argument(
        "--bank",
        choices=BANK_COVERS,
        default="ellipse",
        help="the one pre-launch bank covers the dispersions' landing ellipse (default) or the nominal "
        "flight only (the bank moc-sim run flies)",
    )
    p.add_argument(
        "--bank-dir",
        default=None,
        help="fly this bank directory (moc-sim bank build, or a campaign's cached bank) instead of planning "
        "the --bank cover: the same bank for campaigns of different navigation settings",
    )
    p.add_argument("--quiet", action="store_true", help="no per-run progress lines")
    p.set_defaults(func=_cli)
