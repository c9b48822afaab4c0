"""``moc-sim view``: the MuJoCo interactive viewer on a running scenario (``edl.harness.viewer``).

Options checked at parse time: ``--duration`` finite in (0, 1e6] s, ``--realtime`` finite in [0, 1000],
``--frames`` and ``--max-ticks`` integers >= 1. Errors exit 2 with one line (``edl.cli``).
"""

from __future__ import annotations

import argparse

from edl.cli.options import SIM_SECONDS, integer, number
from edl.config.scenario import DEFAULT_SCENARIO, load_scenario
from edl.harness import viewer as _viewer
from edl.harness.viewer import ViewerSession, run_viewer

_VIEWER_DOC = _viewer.__doc__


def _main(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    if args.duration is not None:
        scenario = scenario.with_overrides(sim={"duration_s": args.duration})
    session = ViewerSession(scenario, args.terrain, camera=not args.no_camera)
    try:
        if args.frames is not None:
            for _ in range(args.frames):
                if not session.tick():
                    break
            ticks = session.frames
        else:
            ticks = run_viewer(session, realtime=args.realtime, max_ticks=args.max_ticks)
    finally:
        session.close()
    w = session.world
    print(
        f"view {scenario.name}: t = {w.time_s:.2f} s, phase {session.sequencer.phase.value}, "
        f"altitude {w.altitude:.1f} m, ticks {ticks}, camera frames {session.frames}, "
        f"events {[e.name for e in session.sequencer.events]}"
    )
    return 0


def register(subparsers) -> None:
    """Add the ``view`` sub-command (edl.cli dispatches to it lazily)."""
    p = subparsers.add_parser(
        "view", help="MuJoCo interactive viewer on a running scenario", description=_VIEWER_DOC
    )
    p.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO, help="scenario name or .toml path")
    p.add_argument("--terrain", choices=("calibration", "flat"), default="calibration")
    p.add_argument("--no-camera", action="store_true", help="do not render the navigation camera")
    p.add_argument(
        "--duration", type=SIM_SECONDS, default=None, help="simulated seconds, > 0 (default: the scenario's)"
    )
    p.add_argument(
        "--realtime",
        type=number(0.0, 1000.0),
        default=1.0,
        help="sim seconds per wall second, 0..1000 (0 = max speed)",
    )
    p.add_argument(
        "--max-ticks", type=integer(1), default=None, help="stop the viewer after this many camera ticks"
    )
    p.add_argument(
        "--frames", type=integer(1), default=None, help="no window: run N camera ticks, print a summary"
    )
    p.set_defaults(func=_main)
