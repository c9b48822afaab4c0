"""``moc-sim bench correlator [--json] [--device cpu|cuda] [--ks ...]``: speed benchmarks."""

from __future__ import annotations

import json
import sys


def _correlator(args) -> int:
    from correlator import bench

    result = bench.run(
        tuple(args.ks),
        size=args.size,
        device=args.device,
        chunk=args.chunk,
        min_time=args.min_time,
        optics=not args.no_optics,
    )
    print(json.dumps(result, indent=2) if args.json else bench.format_table(result))
    return 0


def register(sub) -> None:
    p = sub.add_parser("bench", help="speed benchmarks")
    bsub = p.add_subparsers(dest="bench", metavar="WHAT", required=True)
    c = bsub.add_parser(
        "correlator", help="filter correlations per second at 512² (ideal, optics, scipy loop)"
    )
    c.add_argument("--json", action="store_true", help="print the result as JSON")
    c.add_argument("--device", default="cpu", help="cpu or cuda (default cpu)")
    c.add_argument("--ks", type=int, nargs="+", default=[1, 8, 64, 1024], help="bank sizes K")
    c.add_argument("--size", type=int, default=512, help="frame size in px (default 512)")
    c.add_argument("--chunk", type=int, default=None, help="filters per chunk (default 8 CPU, 64 CUDA)")
    c.add_argument("--min-time", type=float, default=1.5, help="seconds per measurement (default 1.5)")
    c.add_argument("--no-optics", action="store_true", help="skip the full optical model column")
    c.set_defaults(func=_correlator)


def main(argv: list[str]) -> int:
    """Entry for the scripts in benchmarks/: ``main(["correlator"])`` + the script's own arguments."""
    from edl.cli import main as cli_main

    return cli_main(["bench", *argv, *sys.argv[1:]])
