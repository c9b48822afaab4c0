"""The command line: help, the correlator demo (short), the benchmark's JSON, bad commands."""

import json
import subprocess
import sys

import pytest

from edl.cli import main


def test_help_lists_commands(capsys):
    assert main([]) == 0
    out = capsys.readouterr().out
    for cmd in ("demo", "bench", "terrain", "link", "run"):
        assert cmd in out


def test_demo_correlator_small(tmp_path, capsys):
    # A 128-px run of the README demo: it must locate the held-out landmark within the 2 px.
    assert main(["demo", "correlator", "--size", "128", "--out", str(tmp_path)]) == 0
    s = json.loads((tmp_path / "correlator_demo.json").read_text())
    assert (tmp_path / "correlator_demo.png").stat().st_size > 20_000
    assert s["ideal"]["error_px"] <= 2.0 and s["optical_8bit"]["error_px"] <= 2.0
    assert "figure:" in capsys.readouterr().out


def test_bench_correlator_json_small():
    # The benchmark's machinery on a tiny case (speed itself is measured by benchmarks/, not asserted here).
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "edl.cli",
            "bench",
            "correlator",
            "--json",
            "--ks",
            "2",
            "--size",
            "64",
            "--min-time",
            "0.05",
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    data = json.loads(r.stdout)
    row = data["rows"][0]
    assert row["K"] == 2 and row["ideal_per_s"] > 0 and row["optics_per_s"] > 0 and row["baseline_per_s"] > 0
    assert row["ideal_vs_baseline"] == pytest.approx(row["ideal_per_s"] / row["baseline_per_s"])


def test_unknown_command_is_an_error():
    assert main(["no-such-command"]) == 2
