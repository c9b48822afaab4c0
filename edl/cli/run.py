"""``moc-sim run``: fly a scenario closed loop, print the summary, write the report folder.

``moc-sim run [scenario] [--seed N] [--out DIR] [--sensors imu|imu+alt|imu+alt+moc] [--compare]
[--max-sim-s S] [--no-progress] [--moc inprocess|spawn|external] [--frames tcp://HOST:PORT]
[--interface udp_multicast|socketcan] [--udp-port N]``. ``scenario`` is an embedded name (default ``mars-edl``) or a ``.toml``
path. ``--compare`` flies the same scenario and seed with the three sensor sets and writes
``compare.md`` and ``landing_error.png`` (each run's report in ``DIR/<sensors>/``).

``--moc`` sets ``[link] moc`` (``spawn``: the run starts a ``moc-sim moc-node`` process; ``external``: it
talks to the node at ``--frames``), on ``--interface`` (default for a separate MOC: ``udp_multicast``) and
``--udp-port`` (a spawned node gets a free one); see ``edl.avionics.remote``. Lock-step (default): the
telemetry is the in-process run's. ``--realtime [FACTOR]`` paces the run and the node on the wall clock
(FACTOR simulated seconds per wall second) and reports deadline misses, dropped frames and the latency from
exposure to the fix's use, with its histogram.

Options are checked before anything flies: ``--max-sim-s`` finite in (0, 1e6], ``--seed`` in [0, 2**63),
``--out`` a folder that can be written (created). Errors exit 2 with one line (``edl.cli``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from edl.cli.options import SIM_SECONDS, integer, number, seed, writable_dir

# = edl.config.scenario.DEFAULT_SCENARIO (tests/edl/cli/test_cli_errors.py checks), not imported here: that
# module loads the whole stack (torch, CasADi), and `moc-sim run --help` or a bad option should answer at once.
DEFAULT_SCENARIO = "mars-edl"


def register(subparsers) -> None:
    p = subparsers.add_parser("run", help="run a scenario end to end (the main job)", description=__doc__)
    p.add_argument(
        "scenario",
        nargs="?",
        default=DEFAULT_SCENARIO,
        help=f"embedded scenario name or .toml path (default {DEFAULT_SCENARIO}: the full descent from 11.5 km, "
        "MOC in the loop; its bank is planned on the first run, ~6 min, then cached)",
    )
    p.add_argument("--seed", type=seed, default=None, help="replace the scenario's seed, in [0, 2**63)")
    p.add_argument("--out", type=Path, default=None, help="report folder (default runs/<scenario>-<seed>)")
    p.add_argument("--sensors", choices=("imu", "imu+alt", "imu+alt+moc"), default="imu+alt+moc")
    p.add_argument("--compare", action="store_true", help="fly the three sensor sets and compare them")
    p.add_argument(
        "--max-sim-s",
        type=SIM_SECONDS,
        default=None,
        help="stop after this many simulated seconds (finite, > 0, <= 1e6)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--moc",
        choices=("inprocess", "spawn", "external"),
        default=None,
        help="where the MOC runs: this process, a spawned moc-node, or a node already at --frames",
    )
    p.add_argument(
        "--frames",
        dest="frames_addr",
        default=None,
        help="the external node's video link address tcp://HOST:PORT",
    )
    p.add_argument("--interface", choices=("virtual", "udp_multicast", "socketcan"), default=None)
    p.add_argument("--udp-port", type=integer(1, 65535), default=None, help="udp_multicast port of the link")
    p.add_argument(
        "--realtime",
        nargs="?",
        type=number(1e-3, 100.0),
        const=1.0,
        default=None,
        metavar="FACTOR",
        help="pace the run and a MOC node on the wall clock, FACTOR simulated s per wall s (default 1); "
        "implies --moc spawn unless --moc is given",
    )
    p.set_defaults(func=main)


def link_overrides(
    moc: str | None = None,
    frames_addr: str | None = None,
    interface: str | None = None,
    udp_port: int | None = None,
    realtime: float | None = None,
) -> dict:
    """The ``[link]`` keys the transport options set (none given: the scenario's own). ``realtime``: the
    wall-clock factor (implies a spawned node unless ``moc`` is given); a separate MOC implies
    ``udp_multicast`` unless ``interface`` is given."""
    link = {}
    if realtime is not None:
        link["clock"] = "realtime"
        link["realtime_factor"] = realtime
        moc = moc or "spawn"
    if moc is not None:
        link["moc"] = moc
        if moc != "inprocess" and interface is None:
            link["interface"] = "udp_multicast"
    if interface is not None:
        link["interface"] = interface
    if frames_addr is not None:
        link["moc_frames"] = frames_addr
    if udp_port is not None:
        link["udp_port"] = udp_port
    return {"link": link} if link else {}


def main(args: argparse.Namespace) -> int:
    from edl.config.scenario import load_scenario
    from edl.harness.loop import NAV_SENSORS
    from edl.harness.report import write_comparison
    from edl.mission import run_scenario

    sc = load_scenario(args.scenario)
    overrides = link_overrides(args.moc, args.frames_addr, args.interface, args.udp_port, args.realtime)
    if overrides:
        from edl.config.scenario import scenario_with_overrides

        scenario_with_overrides(sc, overrides)  # a bad transport is refused now, before a bank is planned
    seed_ = sc.seed if args.seed is None else args.seed
    out = args.out if args.out is not None else Path("runs") / f"{sc.name}-{seed_}"
    writable_dir(out, "--out")  # now, not after the flight
    sets = NAV_SENSORS if args.compare else (args.sensors,)
    summaries = []
    for sensors in sets:
        where = out / sensors if args.compare else out
        s = run_scenario(
            sc,
            overrides=overrides or None,
            seed=seed_,
            nav_sensors=sensors,
            report_dir=where,
            max_sim_s=args.max_sim_s,
            progress=not args.no_progress,
        )
        summaries.append(s)
        print(s.format())
        print(f"  report: {where}")
    if args.compare:
        files = write_comparison(summaries, out)
        print((out / "compare.md").read_text())
        print(f"comparison: {files['table']}, {files['plot']}")
    return 0
