"""``moc-sim`` command line.

Each subsystem owns its sub-commands: a module listed in ``_COMMAND_MODULES`` exposes
``register(subparsers)``, which adds its parser(s) and sets ``func`` (a callable taking the parsed
``argparse.Namespace`` and returning an exit code). Modules are imported lazily, only when their command
runs (``moc-sim --help`` stays fast and a missing optional extra only breaks its own command).
"""

from __future__ import annotations

import argparse
import importlib
import sys

# command name -> (module, one-line help). The module's register() adds the parser for that name.
_COMMAND_MODULES: dict[str, tuple[str, str]] = {
    "demo": ("edl.cli.demo", "short self-contained demonstrations (correlator)"),
    "bench": ("edl.cli.bench", "speed benchmarks (correlator, ...), printed or as JSON"),
    "terrain": ("edl.cli.terrain", "build or preview the multi-resolution terrain pyramid"),
    "link": ("edl.cli.link", "the MOC <-> GN&C CAN link (demo with faults)"),
    "bank": ("edl.cli.bank", "build or show a pre-launch filter bank"),
    "view": ("edl.cli.view", "MuJoCo interactive viewer on a running scenario"),
    "run": ("edl.cli.run", "run a scenario end to end (the main job)"),
    "campaign": ("edl.cli.campaign", "Monte Carlo campaign over dispersions"),
}


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="moc-sim", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    wanted = next((a for a in argv if not a.startswith("-")), None)
    for name, (module, helptext) in _COMMAND_MODULES.items():
        if name == wanted:
            try:
                mod = importlib.import_module(module)
            except ModuleNotFoundError as exc:
                if exc.name and module.startswith(exc.name):
                    parser.error(f"command {name!r} is not available in this build ({module} is missing)")
                raise
            mod.register(sub)
        else:
            sub.add_parser(name, help=helptext, add_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 0 if args.command is None else 2
    return int(func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
