"""``moc-sim link demo``: the MOC and GN&C nodes on a faulty bus, with the fix accounting printed.

Options checked at parse time (probabilities in [0, 1], times finite and >= 0, sizes and counts in range,
``--log`` an .asc or .blf file whose folder can be written); link errors (a CAN interface that cannot be
opened, a bad fault mix) exit 2 with one line (``edl.cli``). Exit 1 when the accounting does not balance.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from edl.cli.options import PROBABILITY, OptionError, integer, number, seed, writable_file

_MS = number(0.0, 60_000.0)  # a duration or an instant in ms, finite, up to a minute


def _demo(args: argparse.Namespace) -> int:
    from edl.avionics.bus import LinkBusConfig
    from edl.avionics.demo import combined_faults, format_accounting, fourier_shift, run_link, synthetic_scene
    from edl.avionics.faults import FaultConfig
    from edl.avionics.moc_node import CorrelatorProcessor

    if args.log:
        if Path(args.log).suffix.lower() not in (".asc", ".blf"):
            raise OptionError(f"--log {args.log!r}: expected an .asc or .blf file name")
        writable_file(args.log, "--log")
    base = combined_faults() if not args.no_faults else FaultConfig()
    overrides = {
        k: v
        for k, v in {
            "drop_rate": args.drop,
            "corrupt_rate": args.corrupt,
            "latency_ns": None if args.latency_ms is None else int(args.latency_ms * 1e6),
            "jitter_ns": None if args.jitter_ms is None else int(args.jitter_ms * 1e6),
            "reorder_rate": args.reorder,
        }.items()
        if v is not None
    }
    if args.bus_off_ms is not None:
        overrides["bus_off_windows"] = (
            ((int(args.bus_off_at_ms * 1e6), int(args.bus_off_ms * 1e6)),) if args.bus_off_ms > 0 else ()
        )
    faults = FaultConfig(**{**{f: getattr(base, f) for f in base.__dataclass_fields__}, **overrides})

    rng = np.random.default_rng(args.seed)
    scene, filters, ids = synthetic_scene(rng, size=args.size, n_landmarks=args.landmarks)
    drift = rng.uniform(-0.2, 0.2, size=2)  # px per frame

    def truth(fid: int) -> tuple[float, float]:
        return float(drift[0] * fid), float(drift[1] * fid)

    processor = CorrelatorProcessor(filters, ids, psr_threshold=6.0)
    run = run_link(
        processor,
        lambda fid: fourier_shift(scene, *truth(fid)),
        faults=faults,
        seed=args.seed,
        duration_ns=int(args.seconds * 1e9),
        frame_period_ns=int(args.frame_period_ms * 1e6),
        bus=LinkBusConfig(interface=args.interface, channel=args.channel),
        log_path=args.log,
        truth=truth,
    )
    err = [
        max(abs(m.dx_px - run.truth[m.frame_counter][0]), abs(m.dy_px - run.truth[m.frame_counter][1]))
        for m in run.measurements
        if m.frame_counter in run.truth
    ]
    if args.json:
        print(
            json.dumps(
                {"accounting": run.accounting, "gnc": run.gnc.summary(), "faults": run.faults}, indent=2
            )
        )
    else:
        print(f"faults: {faults}")
        print(format_accounting(run.accounting))
        print(f"GN&C: {json.dumps(run.gnc.summary())}")
        if err:
            print(
                f"fix error vs true drift: median {np.median(err):.3f} px, max {np.max(err):.3f} px over {len(err)} fixes"
            )
        if args.log:
            print(f"log written to {args.log} (replay with edl.avionics.replay)")
    ok = (
        run.accounting["moc_balanced"]
        and run.accounting["link_balanced"]
        and run.accounting.get("missing_explained", True)
    )
    return 0 if ok else 1


def register(subparsers) -> None:
    p = subparsers.add_parser("link", help="the MOC <-> GN&C CAN link (demo with faults)")
    sub = p.add_subparsers(dest="link_command", metavar="SUBCOMMAND", required=True)
    d = sub.add_parser("demo", help="run MOC and GN&C nodes with faults on and print the fix accounting")
    d.add_argument(
        "--seconds",
        type=number(0.0, 3600.0, lo_open=True),
        default=2.0,
        help="simulated time with video frames, (0, 3600] (default 2 s)",
    )
    d.add_argument("--seed", type=seed, default=1, help="random seed, in [0, 2**63) (default 1)")
    d.add_argument(
        "--size", type=integer(32, 2048), default=128, help="image size in px, 32..2048 (default 128)"
    )
    d.add_argument(
        "--landmarks",
        type=integer(1, 1000),
        default=20,
        help="filters = fixes per frame, 1..1000 (default 20)",
    )
    d.add_argument(
        "--frame-period-ms",
        type=number(0.0, 10_000.0, lo_open=True),
        default=20.0,
        help="video frame period, (0, 10000] ms (default 20 ms)",
    )
    d.add_argument(
        "--no-faults", action="store_true", help="start from a clean link instead of the combined mix"
    )
    d.add_argument("--drop", type=PROBABILITY, help="independent drop probability, 0..1 (default 0.10)")
    d.add_argument("--corrupt", type=PROBABILITY, help="payload corruption probability, 0..1 (default 0.01)")
    d.add_argument("--latency-ms", type=_MS, help="added latency, ms (>= 0)")
    d.add_argument("--jitter-ms", type=_MS, help="latency jitter, ms (>= 0)")
    d.add_argument("--reorder", type=PROBABILITY, help="reorder probability, 0..1")
    d.add_argument("--bus-off-ms", type=_MS, help="bus-off duration (default 200 ms; 0 = none)")
    d.add_argument("--bus-off-at-ms", type=_MS, default=600.0, help="bus-off start, ms (default 600)")
    d.add_argument("--interface", default="virtual", help="python-can interface (virtual, socketcan, ...)")
    d.add_argument("--channel", default="moc-link", help="channel (e.g. vcan0 for socketcan)")
    d.add_argument("--log", help="record the GN&C side to this .asc or .blf file")
    d.add_argument("--json", action="store_true", help="print the accounting as JSON")
    d.set_defaults(func=_demo)
