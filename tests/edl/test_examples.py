"""Every example runs (its --quick path) and produces what it says."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _run(script: str, out: Path) -> str:
    env = {**os.environ, "MUJOCO_GL": "egl", "PYOPENGL_PLATFORM": "egl", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [sys.executable, str(ROOT / "examples" / script), "--quick", "--out", str(out)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc.stdout


def test_run_mars_edl_quick(tmp_path):
    out = _run("run_mars_edl.py", tmp_path / "r")
    # 10 s of the segment: still under the parachute / in free fall, so not landed
    assert "NOT landed" in out
    for f in ("telemetry.h5", "trajectory.png", "nav_error.png", "table1.md", "summary.json"):
        assert (tmp_path / "r" / f).is_file(), f


def test_compare_sensors_quick(tmp_path):
    out = _run("compare_sensors.py", tmp_path / "c")
    assert "| imu |" in out and "| imu+alt |" in out
    assert (tmp_path / "c" / "landing_error.png").is_file()


@pytest.mark.parametrize("script", ["run_mars_edl.py", "compare_sensors.py"])
def test_examples_have_a_quick_path(script):
    assert "--quick" in (ROOT / "examples" / script).read_text()
