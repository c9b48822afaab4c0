"""``moc-sim view``: the MuJoCo interactive viewer on a running scenario (``edl.harness.viewer``).

Options checked at parse time: ``--duration`` finite in (0, 1e6] s, ``--realtime`` finite in [0, 1000],
``--frames`` and ``--max-ticks`` integers >= 1. Errors exit 2 with one line (``edl.cli``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from edl.cli.options import SIM_SECONDS, integer, number, writable_dir
from edl.config.scenario import DEFAULT_SCENARIO, load_scenario
from edl.harness import viewer as _viewer
from edl.harness.viewer import ViewerSession, run_viewer

_VIEWER_DOC = _viewer.__doc__


def _session(args: argparse.Namespace, scenario):
    """The session ``--terrain`` asks for: the closed loop over the scenario's terrain (default; the MOC's
    bank from the ground cache, planned on first use) or the truth-side quick look."""
    if args.terrain != "scenario":
        return ViewerSession(scenario, args.terrain, camera=not args.no_camera)
    from edl.cli.run import link_overrides
    from edl.harness.viewer import LoopViewerSession

    overrides = link_overrides(args.moc, args.frames_addr, args.interface, args.udp_port) or None
    if overrides:
        from edl.config.scenario import scenario_with_overrides

        scenario_with_overrides(scenario, overrides)  # a bad transport is refused before a bank is planned
    bank = None
    if "moc" in args.sensors:
        from edl.ground.cache import scenario_bank
        from edl.mission import bank_scenario

        bank = scenario_bank(bank_scenario(scenario, overrides), progress=True)
    return LoopViewerSession(scenario, bank, nav_sensors=args.sensors, overrides=overrides)


def _main(args: argparse.Namespace) -> int:
    from pathlib import Path

    scenario = load_scenario(args.scenario)
    if args.duration is not None:
        scenario = scenario.with_overrides(sim={"duration_s": args.duration})
    if args.save_overlay is not None:
        writable_dir(args.save_overlay, "--save-overlay")
    session = _session(args, scenario)
    saved = 0
    summary = None
    try:
        if args.frames is not None:
            for _ in range(args.frames):
                running = session.tick()
                full = getattr(session, "overlay_full", lambda: None)()
                if args.save_overlay is not None and full is not None:
                    from PIL import Image

                    Image.fromarray(full).save(Path(args.save_overlay) / f"overlay_{session.frames:05d}.png")
                    saved += 1
                if not running:
                    break
            ticks = session.frames
        else:
            ticks = run_viewer(
                session, realtime=args.realtime, max_ticks=args.max_ticks, screenshot=args.screenshot
            )
    finally:
        summary = session.close()
    w = session.world
    print(
        f"view {scenario.name}: t = {w.time_s:.2f} s, phase {session.sequencer.phase.value}, "
        f"altitude {w.altitude:.1f} m, ticks {ticks}, camera frames {session.frames}, "
        f"events {[e.name for e in session.sequencer.events]}"
    )
    if args.frames is not None and hasattr(session, "status"):
        labels, values = session.status()
        for a, b in zip(labels.split("\n"), values.split("\n"), strict=True):
            print(f"  {a:>14}: {b}")
    if saved:
        print(f"  {saved} overlay images in {args.save_overlay}")
    if summary is not None:
        print(summary.format())
    return 0


def register(subparsers) -> None:
    """Add the ``view`` sub-command (edl.cli dispatches to it lazily)."""
    p = subparsers.add_parser(
        "view", help="MuJoCo interactive viewer on a running scenario", description=_VIEWER_DOC
    )
    p.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO, help="scenario name or .toml path")
    p.add_argument(
        "--terrain",
        choices=("scenario", "calibration", "flat"),
        default="scenario",
        help="scenario (default): the closed loop over the scenario's terrain with guidance, navigation and "
        "the MOC; calibration / flat: the truth-side descent only, no bank needed",
    )
    p.add_argument("--sensors", choices=("imu", "imu+alt", "imu+alt+moc"), default="imu+alt+moc")
    p.add_argument(
        "--save-overlay", type=Path, default=None, help="with --frames: write each overlay PNG here"
    )
    p.add_argument(
        "--screenshot", type=Path, default=None, help="window mode: grab the X display to this PNG at the end"
    )
    p.add_argument("--moc", choices=("inprocess", "spawn", "external"), default=None, help="as moc-sim run")
    p.add_argument(
        "--frames-endpoint", dest="frames_addr", default=None, help="external node's video link address"
    )
    p.add_argument("--interface", choices=("virtual", "udp_multicast", "socketcan"), default=None)
    p.add_argument("--udp-port", type=integer(1, 65535), default=None)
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
