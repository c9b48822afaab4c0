"""Correlator throughput at 512²: ideal path, full optical model and a plain scipy.fft loop, same process.

    .venv/bin/python benchmarks/correlator.py [--device cuda] [--json] [--ks 1 8 64 1024]

Same as ``moc-sim bench correlator``. See :mod:`correlator.bench` for what each column measures.
"""

import os
import sys

if __name__ == "__main__":
    # Run as a path, Python puts benchmarks/ first on sys.path, where this file (correlator.py) would
    # shadow the correlator package: drop that entry before importing the project.
    _here = os.path.dirname(os.path.abspath(__file__))
    sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _here]
    from edl.cli.bench import main

    raise SystemExit(main(["correlator"]))
