"""Option types and checks shared by the ``moc-sim`` commands.

Each ``type=`` factory returns a function for ``argparse`` that parses one value and raises
:class:`argparse.ArgumentTypeError` naming the allowed range, so a bad value exits 2 with argparse's usual
one line (``moc-sim run: error: argument --max-sim-s: nan: expected a finite number > 0 and <= 1e+06``)
before anything runs. Checks that need more than the one value (a writable ``--out``, an altitude range)
raise :class:`OptionError`, which the error boundary in :func:`edl.cli.main` turns into exit 2.
"""

from __future__ import annotations

import argparse
import math
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

from edl.errors import MocSimError

SEED_MAX = 2**63  # seeds are numpy SeedSequence entropy; the scenario's [scenario].seed has the same range


class OptionError(MocSimError, ValueError):
    """A command-line option is invalid in a way one ``type=`` function cannot see (names the option)."""


def _fmt(v: float) -> str:
    return f"{v:g}"


def number(
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
) -> Callable[[str], float]:
    """A finite float in [lo, hi] (``lo_open``/``hi_open``: the bound itself excluded)."""
    parts = []
    if lo is not None:
        parts.append(f"{'>' if lo_open else '>='} {_fmt(lo)}")
    if hi is not None:
        parts.append(f"{'<' if hi_open else '<='} {_fmt(hi)}")
    expected = "expected a finite number" + (" " + " and ".join(parts) if parts else "")

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number; {expected}") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"{text}: {expected}")
        if lo is not None and (v <= lo if lo_open else v < lo):
            raise argparse.ArgumentTypeError(f"{text}: {expected}")
        if hi is not None and (v >= hi if hi_open else v > hi):
            raise argparse.ArgumentTypeError(f"{text}: {expected}")
        return v

    parse.__name__ = "number"  # argparse names the type in "invalid <name> value" messages
    return parse


def integer(lo: int | None = None, hi: int | None = None) -> Callable[[str], int]:
    """An integer in [lo, hi] (both inclusive)."""
    if lo is not None and hi is not None:
        expected = f"expected an integer from {lo} to {hi}"
    elif lo is not None:
        expected = f"expected an integer >= {lo}"
    elif hi is not None:
        expected = f"expected an integer <= {hi}"
    else:
        expected = "expected an integer"

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer; {expected}") from None
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise argparse.ArgumentTypeError(f"{text}: {expected}")
        return v

    parse.__name__ = "integer"
    return parse


def seed(text: str) -> int:
    """A random seed: an integer in [0, 2**63)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not an integer; expected a seed in [0, 2**63)"
        ) from None
    if not 0 <= v < SEED_MAX:
        raise argparse.ArgumentTypeError(f"{text}: expected a seed in [0, 2**63)")
    return v


def device(text: str) -> str:
    """A torch device name: ``cpu``, ``cuda`` or ``cuda:N``."""
    t = text.strip().lower()
    base, _, idx = t.partition(":")
    if base == "cpu" and not idx:
        return "cpu"
    if base == "cuda" and (not idx or idx.isdigit()):
        return t
    raise argparse.ArgumentTypeError(f"{text!r}: expected cpu, cuda or cuda:N")


# Shared ranges (one place, so every command states the same limits).
SIM_SECONDS = number(0.0, 1e6, lo_open=True)  # --max-sim-s, --duration: simulated seconds
NONNEGATIVE = number(0.0)
POSITIVE = number(0.0, lo_open=True)
PROBABILITY = number(0.0, 1.0)


def writable_dir(path: str | Path, option: str) -> Path:
    """Make sure ``path`` is (or can be made) a directory we can write into; create it. Before the work, not
    after it: a run must not fly three minutes and then fail to write its report.

    Raises:
        OptionError: names the option, the path and why (a file in the way, no permission, read-only disk).
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise OptionError(f"{option} {str(p)!r}: exists and is not a directory")
    for parent in p.parents:
        if parent.exists():
            if not parent.is_dir():
                raise OptionError(f"{option} {str(p)!r}: {str(parent)!r} is not a directory")
            break
    try:
        p.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".moc-sim-write-test-", dir=p)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise OptionError(f"{option} {str(p)!r}: cannot write there ({exc.strerror or exc})") from exc
    return p


def writable_file(path: str | Path, option: str) -> Path:
    """The folder of output file ``path`` is writable (created) and ``path`` is not a directory."""
    p = Path(path)
    if p.is_dir():
        raise OptionError(f"{option} {str(p)!r}: is a directory; give a file name")
    writable_dir(p.parent if str(p.parent) else Path("."), option)
    return p


def readable_file(path: str | Path, option: str) -> Path:
    """``path`` exists and is a regular file."""
    p = Path(path)
    if not p.exists():
        raise OptionError(f"{option} {str(p)!r}: no such file")
    if not p.is_file():
        raise OptionError(f"{option} {str(p)!r}: not a regular file")
    return p
