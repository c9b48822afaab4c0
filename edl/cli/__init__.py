"""``moc-sim`` command line.

Each subsystem owns its sub-commands: a module listed in ``_COMMAND_MODULES`` exposes
``register(subparsers)``, which adds its parser(s) and sets ``func`` (a callable taking the parsed
``argparse.Namespace`` and returning an exit code). Modules are imported lazily, only when their command
runs (``moc-sim --help`` stays fast and a missing optional extra only breaks its own command).

Errors and exit codes (one boundary, :func:`main`; commands do not catch these themselves):

- ``0`` — success.
- ``1`` — the command ran but its result failed its own check (a campaign with failed runs, an unbalanced
  link accounting; the output says which), **or** an internal error: an exception no check anticipated
  (a bug). Then one line ``moc-sim <command>: internal error: <Type>: <message> (full traceback in <file>)``
  is printed on stderr and the traceback (with the command line and versions) is written to ``<file>``
  under ``$MOC_SIM_CACHE/logs/`` (default ``~/.cache/moc-sim/logs/``; the system temp folder if that is not
  writable). ``MOC_SIM_TRACEBACK=1`` also prints the traceback on stderr.
- ``2`` — bad input: an invalid option (argparse's usage line and ``moc-sim <command>: error: ...``), or an
  expected failure raised while running: :class:`edl.errors.MocSimError` (scenario, terrain, world, render,
  link, bank cache), :class:`correlator.errors.CorrelatorError` (bank files, SLM),
  :class:`guidance.errors.GuidanceError`, :class:`OSError` (a missing file, an unwritable ``--out``),
  :class:`UnicodeDecodeError` (a binary file given as text) and other :class:`ValueError` from the input.
  One line ``moc-sim <command>: error: <message>`` on stderr, no traceback. For the last three kinds
  without a file name (they could also be a bug) the traceback is still written and its file named.
- ``130`` — interrupted (Ctrl-C): ``moc-sim <command>: interrupted``.
"""

from __future__ import annotations

import argparse
import datetime
import importlib
import os
import platform
import sys
import tempfile
import traceback
from pathlib import Path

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
    "moc-node": ("edl.cli.moc_node", "the MOC as a standalone process on a CAN transport"),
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


def _command_name(
    parser: argparse.ArgumentParser | None, args: argparse.Namespace | None, argv: list[str]
) -> str:
    """``moc-sim bank build``: the program and the sub-command words that were parsed."""
    if parser is None or args is None:
        word = next((a for a in argv if not a.startswith("-")), None)
        return f"moc-sim {word}" if word in _COMMAND_MODULES else "moc-sim"
    prog, p = "moc-sim", parser
    while True:
        action = next((a for a in p._actions if isinstance(a, argparse._SubParsersAction)), None)
        chosen = None if action is None else getattr(args, action.dest, None)
        if action is None or chosen not in action.choices:
            return prog
        p = action.choices[chosen]
        prog = p.prog


def _log_dir() -> Path:
    env = os.environ.get("MOC_SIM_CACHE")
    return (Path(env) if env else Path.home() / ".cache" / "moc-sim") / "logs"


def write_traceback(exc: BaseException, command: str, argv: list[str]) -> Path | None:
    """Write ``exc``'s traceback (with the command line and versions) to a new file; its path, or None when
    no folder could be written (the caller then prints the traceback)."""
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    name = f"{command.replace(' ', '-')}-{stamp}-{os.getpid()}.log"
    text = (
        f"command: {' '.join(['moc-sim', *argv])}\n"
        f"cwd: {os.getcwd()}\n"
        f"time: {datetime.datetime.now().isoformat(timespec='seconds')}\n"
        f"python: {sys.version.split()[0]} on {platform.platform()}\n\n"
        + "".join(traceback.format_exception(exc))
    )
    for folder in (_log_dir(), Path(tempfile.gettempdir()) / "moc-sim-logs"):
        try:
            folder.mkdir(parents=True, exist_ok=True)
            path = folder / name
            path.write_text(text, encoding="utf-8")
            return path
        except OSError:
            continue
    return None


def _expected_roots() -> tuple[type[BaseException], ...]:
    """The error roots whose messages are written for users (exit 2, no traceback).

    ``correlator`` and ``guidance`` are looked up, not imported (their packages import torch, CasADi): an
    exception can only be of a class whose module was loaded.
    """
    from edl.errors import MocSimError

    roots: list[type[BaseException]] = [MocSimError]
    for module, name in (("correlator.errors", "CorrelatorError"), ("guidance.errors", "GuidanceError")):
        root = getattr(sys.modules.get(module), name, None)
        if isinstance(root, type):
            roots.append(root)
    return tuple(roots)


def _message(exc: BaseException) -> str:
    text = str(exc).strip()
    return text or type(exc).__name__


def _os_message(exc: OSError) -> str | None:
    """``Permission denied: 'runs/x'``; None when the error names no file."""
    if exc.filename is None:
        return None
    what = exc.strerror or _message(exc)
    where = repr(os.fsdecode(exc.filename))
    if exc.filename2 is not None:
        where += f" -> {os.fsdecode(exc.filename2)!r}"
    return f"{what}: {where}"


def _report(exc: BaseException, command: str, argv: list[str]) -> int:
    """Print the one line for ``exc`` on stderr (and write its traceback where that helps); the exit code."""
    if isinstance(exc, KeyboardInterrupt):
        print(f"{command}: interrupted", file=sys.stderr)
        return 130
    if isinstance(exc, BrokenPipeError) and exc.filename is None:
        # stdout closed by the reader (``moc-sim ... | head``): stop quietly, as a shell tool does.
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        except (OSError, ValueError):
            pass
        return 141
    if os.environ.get("MOC_SIM_TRACEBACK"):
        traceback.print_exception(exc, file=sys.stderr)
    if isinstance(exc, _expected_roots()):
        print(f"{command}: error: {_message(exc)}", file=sys.stderr)
        return 2
    if isinstance(exc, OSError) and (msg := _os_message(exc)) is not None:
        print(f"{command}: error: {msg}", file=sys.stderr)
        return 2
    # other OSError / ValueError (UnicodeDecodeError included): bad input, but maybe a bug: keep the trace
    if isinstance(exc, OSError | ValueError):
        if isinstance(exc, UnicodeDecodeError):
            msg = f"input is not UTF-8 text (a binary file given as a text file?): {exc}"
        else:
            msg = _message(exc)
        path = write_traceback(exc, command, argv)
        where = f" (traceback in {path})" if path else ""
        print(f"{command}: error: {msg}{where}", file=sys.stderr)
        if path is None:
            traceback.print_exception(exc, file=sys.stderr)
        return 2
    path = write_traceback(exc, command, argv)
    summary = f"{type(exc).__name__}: {_message(exc).splitlines()[0]}"
    if path is None:
        print(
            f"{command}: internal error: {summary} (traceback below; no log folder was writable)",
            file=sys.stderr,
        )
        traceback.print_exception(exc, file=sys.stderr)
    else:
        print(f"{command}: internal error: {summary} (full traceback in {path})", file=sys.stderr)
    return 1


def main(argv: list[str] | None = None) -> int:
    """Run one ``moc-sim`` command; its exit code (see the module docstring for the codes and messages).

    Returns the code rather than raising :class:`SystemExit`, argparse's errors and ``--help`` included, so
    in-process callers (tests, ``benchmarks/``) see what the shell would.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    parser: argparse.ArgumentParser | None = None
    args: argparse.Namespace | None = None
    try:
        try:
            parser = build_parser(argv)
            args = parser.parse_args(argv)
        except SystemExit as exc:  # argparse: --help (0) or a bad option (2, its message already printed)
            return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
        func = getattr(args, "func", None)
        if func is None:
            parser.print_help()
            return 0 if args.command is None else 2
        return int(func(args) or 0)
    except SystemExit:
        raise
    except BaseException as exc:  # the one error boundary of the command line
        return _report(exc, _command_name(parser, args, argv), argv)


if __name__ == "__main__":
    sys.exit(main())
