"""Correlator throughput at 512²: ideal path, full optical model and a plain scipy.fft loop, same process.

    .venv/bin/python benchmarks/bench_correlator.py [--device cuda] [--json] [--ks 1 8 64 1024]

Same as ``moc-sim bench correlator``. See :mod:`correlator.bench` for what each column measures.
"""

if __name__ == "__main__":
    from edl.cli.bench import main

    raise SystemExit(main(["correlator"]))
