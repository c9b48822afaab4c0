"""``moc-sim bank``: build the pre-launch filter bank of a scenario, or show a bank file.

    moc-sim bank build <scenario> [--out DIR] [--min-altitude M] [--max-altitude M]
    moc-sim bank show <bank dir or manifest.json> [--out PNG] [--max-filters N]

``build`` plans landmarks, bands and sectors on the scenario's terrain maps along its nominal trajectory,
renders the training views with pyrender and writes the bank directory (``edl.ground.plan``), with a
progress bar over the filters on stderr; the optional altitude limits plan a segment only. ``show`` loads
a bank (every check of :meth:`correlator.bank.FilterBank.load`: version, checksums, shapes) and writes a
contact sheet of the filters. A bank that fails its checks is refused with exit code 2 and the loader's
message on stderr (``moc-sim bank show: error: refused: ...``); every other expected failure (scenario,
altitudes, an output folder that cannot be written, checked before the work) exits 2 with one line too
(``edl.cli``).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from edl.cli.options import NONNEGATIVE, OptionError, integer, writable_dir, writable_file


def register(subparsers) -> None:
    p = subparsers.add_parser("bank", help="build or show a pre-launch filter bank", description=__doc__)
    sub = p.add_subparsers(dest="bank_command", metavar="ACTION")
    b = sub.add_parser("build", help="plan, render and synthesize the bank of a scenario")
    b.add_argument("scenario", help="embedded scenario name or .toml path")
    b.add_argument("--out", default=None, help="bank directory (default: out/bank-<scenario>)")
    b.add_argument(
        "--min-altitude", type=NONNEGATIVE, default=None, help="plan only down to this altitude, m (>= 0)"
    )
    b.add_argument(
        "--max-altitude", type=NONNEGATIVE, default=None, help="plan only up from this altitude, m (>= 0)"
    )
    b.set_defaults(func=_build)
    s = sub.add_parser("show", help="check a bank file and write a contact sheet of its filters")
    s.add_argument("bank", help="bank directory or its manifest.json")
    s.add_argument("--out", default=None, help="contact sheet PNG (default: <bank>/contact_sheet.png)")
    s.add_argument(
        "--max-filters", type=integer(1, 10_000), default=24, help="filters drawn, 1..10000 (default 24)"
    )
    s.set_defaults(func=_show)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def _gl_env() -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])


def _build(args) -> int:
    from edl.config.scenario import load_scenario
    from edl.ground.plan import build_bank, plan_bank, terrain_levels
    from edl.harness.progress import StepBar

    _gl_env()
    lo, hi = args.min_altitude, args.max_altitude
    if lo is not None and hi is not None and lo >= hi:
        raise OptionError(f"--min-altitude {lo:g} must be below --max-altitude {hi:g}")
    sc = load_scenario(args.scenario)
    out = Path(args.out) if args.out else Path("out") / f"bank-{sc.name}"
    writable_dir(out, "--out")  # before the renders, not after them
    levels = terrain_levels(sc)
    rng = None
    if lo is not None or hi is not None:
        rng = (lo or 0.0, float("inf") if hi is None else hi)
    plan = plan_bank(sc, levels, altitude_range_m=rng)
    for line in plan.summary():
        print(line)
    print(f"{plan.n_filters} filters planned")
    bar = StepBar(f"bank {sc.name}", plan.n_filters)
    try:
        bank, plan, stats = build_bank(sc, levels, plan=plan, log=bar.write, bar=bar)
    finally:
        bar.close()
    bank.save(out)
    print(
        f"wrote {out}: {len(bank)} filters, {stats['renders']} pyrender renders + {stats['train_views']} "
        f"training views in {stats['render_s']:.1f} s, synthesis {stats['synth_s']:.1f} s"
    )
    return 0


def _show(args) -> int:
    from correlator.bank import FilterBank
    from correlator.errors import BankFileError

    try:
        bank = FilterBank.load(args.bank)
    except BankFileError as exc:
        raise BankFileError(f"refused: {exc}") from exc
    src = Path(args.bank)
    d = src.parent if src.name == "manifest.json" else src
    out = Path(args.out) if args.out else d / "contact_sheet.png"
    writable_file(out, "--out")
    bank.contact_sheet(out, max_filters=args.max_filters)
    print(f"{bank!r}")
    for i, e in enumerate(bank.entries[: args.max_filters]):
        lo, hi = e.spec.band_m
        s0, s1 = e.spec.sector_deg
        print(
            f"#{i:3d} {e.landmark_id:12s} {lo:8.0f}-{hi:<8.0f} m  {s0:6.1f}..{s1:<6.1f} deg  "
            f"a/b/g = {e.alpha:g}/{e.beta:g}/{e.gamma:g}  metric {e.metric if e.metric is None else round(e.metric, 3)}"
        )
    print(f"wrote {out}")
    return 0


def main(argv=None) -> int:  # pragma: no cover - convenience for `python -m edl.cli.bank`
    parser = argparse.ArgumentParser(prog="moc-sim")
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return int(args.func(args) or 0)
