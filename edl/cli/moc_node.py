"""``moc-sim moc-node``: the MOC as a standalone process (bank, device model, tracker, CAN node).

``moc-sim moc-node --bank DIR [--interface udp_multicast|socketcan] [--channel GROUP|DEVICE] [--port N]
[--frames tcp://HOST:PORT] [--timeout-s S]`` loads the bank (verified: checksums, shapes), listens for one
simulation on the video link (``--frames``; port 0 = a free port), prints ``moc-node listening on
tcp://HOST:PORT`` on stdout once it listens, builds the MOC from the session the simulation sends, and serves
its frames and link ticks until the simulation says goodbye (``edl.avionics.remote``). Fixes, heartbeats,
commands and state hints go over the CAN transport (``--interface``; the simulation's ``[link] interface``,
``channel`` and ``udp_port`` must name the same). On exit it prints its final record (counters, link and
video statistics) as one JSON line.

A simulation uses it with ``moc-sim run SCENARIO --moc external --frames tcp://HOST:PORT --udp-port N`` (or
``--moc spawn``, which starts this command itself).
"""

from __future__ import annotations

import argparse
import json
import sys

from edl.cli.options import integer, number

_PORT = integer(0, 65535)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "moc-node", help="the MOC as a standalone process on a CAN transport", description=__doc__
    )
    p.add_argument("--bank", required=True, help="bank directory (moc-sim bank build writes one)")
    p.add_argument("--interface", choices=("udp_multicast", "socketcan"), default="udp_multicast")
    p.add_argument(
        "--channel", default=None, help="multicast group (default 239.74.163.2) or CAN device (vcan0)"
    )
    p.add_argument("--port", type=_PORT, default=43113, help="udp_multicast port (default 43113)")
    p.add_argument(
        "--frames", default="tcp://127.0.0.1:0", help="video link address to listen on (port 0: any)"
    )
    p.add_argument(
        "--timeout-s", type=number(1.0, 86_400.0), default=600.0, help="longest wait for the simulation"
    )
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from correlator.bank import FilterBank
    from edl.avionics.bus import DEFAULT_UDP_GROUP, LinkBusConfig, open_bus
    from edl.avionics.remote import ANNOUNCE, parse_endpoint, serve
    from edl.cli.options import OptionError
    from edl.errors import LinkError

    try:
        parse_endpoint(args.frames)  # a bad address fails before the bank is read
    except LinkError as exc:
        raise OptionError(
            f"--frames {args.frames!r}: expected tcp://HOST:PORT (port 0: any free port)"
        ) from exc
    bank = FilterBank.load(args.bank)
    if args.interface == "udp_multicast":
        cfg = LinkBusConfig(
            interface="udp_multicast", channel=args.channel or DEFAULT_UDP_GROUP, kwargs={"port": args.port}
        )
    else:
        cfg = LinkBusConfig(interface="socketcan", channel=args.channel or "vcan0")

    def announce(endpoint: str) -> None:
        print(ANNOUNCE + endpoint, flush=True)

    final = serve(bank, lambda: open_bus(cfg), args.frames, announce=announce, timeout_s=args.timeout_s)
    print(json.dumps(final, separators=(",", ":"), default=str), flush=True)
    sys.stdout.flush()
    return 0
