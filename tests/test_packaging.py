"""The installed package carries its data: a wheel holds the scenarios, the DBC and the MJCF models, and
``moc-sim run`` works from a fresh virtual environment that has only that wheel (no source tree beside it).

Offline: the wheel is built with the project venv's setuptools (``--no-build-isolation``) from a copy of the
sources; the fresh venv sees the project venv's site-packages through a ``.pth`` line, so the dependencies
import, but not the editable moc-sim (a ``.pth`` line adds a directory; the ``.pth`` files inside it, the
editable finder's included, are not processed). The test checks that ``edl`` resolves to the wheel.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SOURCES = ["pyproject.toml", "README.md", "correlator", "edl", "guidance", "models", "scenarios"]

pytestmark = pytest.mark.slow


def _run(cmd, *, cwd, env=None, timeout=300):
    res = subprocess.run(
        [str(c) for c in cmd], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout
    )
    assert res.returncode == 0, f"{cmd} -> {res.returncode}\n{res.stdout[-4000:]}\n{res.stderr[-4000:]}"
    return res


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """A wheel built from a copy of the sources (the build writes build/ and egg-info into its tree)."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")
    for name in SOURCES:
        p = ROOT / name
        if p.is_dir():
            shutil.copytree(p, src / name, ignore=ignore)
        else:
            src.mkdir(exist_ok=True)
            shutil.copy2(p, src / name)
    dist = tmp / "dist"
    _run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "--no-index",
            src,
            "-w",
            dist,
        ],
        cwd=tmp,
    )
    (whl,) = dist.glob("moc_sim-*.whl")
    return whl


def test_wheel_contains_the_package_data(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    scenarios = {Path(n).name for n in names if n.startswith("scenarios/") and n.endswith(".toml")}
    assert scenarios == {p.name for p in (ROOT / "scenarios").glob("*.toml")}
    assert "edl/avionics/moc.dbc" in names
    models = {n for n in names if n.startswith("models/") and n.endswith(".xml")}
    assert models == {p.relative_to(ROOT).as_posix() for p in (ROOT / "models").rglob("*.xml")}
    assert models  # the MJCF files exist at all


def test_cli_runs_from_a_fresh_venv_with_only_the_wheel(wheel, tmp_path):
    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", venv], cwd=tmp_path)
    py = venv / "bin" / "python"
    site = Path(
        _run(
            [py, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"], cwd=tmp_path
        ).stdout.strip()
    )
    # dependencies (and pip itself) from the project venv, appended after the fresh venv's own site-packages
    (site / "_moc_sim_test_deps.pth").write_text(sysconfig.get_path("purelib") + "\n")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    # --ignore-installed: pip sees the editable moc-sim's metadata through the .pth and must not touch it
    _run(
        [py, "-m", "pip", "install", "--no-deps", "--no-index", "--ignore-installed", "-q", wheel],
        cwd=tmp_path,
        env=env,
    )
    work = tmp_path / "elsewhere"
    work.mkdir()
    where = _run(
        [
            py,
            "-c",
            "import edl, scenarios, models; print(edl.__file__); print(scenarios.__file__); "
            "print(models.__file__)",
        ],
        cwd=work,
        env=env,
    ).stdout.split()
    for f in where:
        assert Path(f).resolve().is_relative_to(site.resolve()), f"{f} is not the installed wheel's"
        assert not Path(f).resolve().is_relative_to(ROOT), f
    out = tmp_path / "out"
    res = _run(
        [
            venv / "bin" / "moc-sim",
            "run",
            "mars-edl-terminal",
            "--max-sim-s",
            "5",
            "--sensors",
            "imu+alt",
            "--no-progress",
            "--out",
            out,
        ],
        cwd=work,
        env=env,
    )
    assert f"report: {out}" in res.stdout, res.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary  # a non-empty RunSummary
    assert (out / "summary.txt").is_file()
