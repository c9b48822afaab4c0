"""The command line's error boundary (``edl.cli.main``): every expected failure exits 2 with one line
``moc-sim <command>: error: <message>`` and no traceback; an unexpected exception exits 1 with one line
``moc-sim <command>: internal error: <Type>: <message> (full traceback in <file>)`` and the file holds the
traceback; Ctrl-C exits 130. Options are checked at the boundary, before anything runs."""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

import pytest

from correlator.errors import BankFileError
from edl.cli import main
from edl.errors import WorldError
from guidance.errors import GuidanceInputError

ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    """Logs and caches of these tests under tmp_path."""
    monkeypatch.setenv("MOC_SIM_CACHE", str(tmp_path / "cache"))
    monkeypatch.delenv("MOC_SIM_TRACEBACK", raising=False)


def _error_lines(err: str) -> list[str]:
    return [line for line in err.splitlines() if line.startswith("moc-sim") and ": error: " in line]


def _assert_one_error(rc: int, err: str, *needles: str) -> str:
    assert rc == 2, err
    assert "Traceback" not in err, err
    lines = _error_lines(err)
    assert len(lines) == 1, err
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


@pytest.fixture
def a_file(tmp_path) -> Path:
    p = tmp_path / "a-file"
    p.write_text("not a folder\n")
    return p


# (argv, substrings of the one error line). "{file}" is replaced by a regular file's path.
OPTION_CASES = [
    (["run", "--max-sim-s", "nan"], ["moc-sim run: error:", "--max-sim-s", "> 0"]),
    (["run", "--max-sim-s", "inf"], ["--max-sim-s", "finite"]),
    (["run", "--max-sim-s", "0"], ["--max-sim-s", "> 0"]),
    (["run", "--max-sim-s", "-1"], ["--max-sim-s", "> 0"]),
    (["run", "--max-sim-s", "soon"], ["--max-sim-s", "not a number"]),
    (["run", "--seed", "-1"], ["--seed", "[0, 2**63)"]),
    (["run", "--seed", str(2**63)], ["--seed", "[0, 2**63)"]),
    (["run", "--out", "{file}/x"], ["--out", "is not a directory"]),
    (["run", "--out", "{file}"], ["--out", "not a directory"]),
    (["run", "no-such-scenario"], ["no embedded scenario of that name"]),
    (["campaign", "mars-edl", "--runs", "0"], ["moc-sim campaign: error:", "--runs", ">= 1"]),
    (["campaign", "mars-edl", "--runs", "1", "--workers", "0"], ["--workers"]),
    (["campaign", "mars-edl", "--runs", "1", "--scale", "nan"], ["--scale", "finite"]),
    (["campaign", "mars-edl", "--runs", "1", "--max-sim-s", "inf"], ["--max-sim-s"]),
    (["campaign", "mars-edl", "--runs", "1", "--out", "{file}"], ["--out", "not a directory"]),
    (["link", "demo", "--drop", "2"], ["moc-sim link demo: error:", "--drop", "<= 1"]),
    (["link", "demo", "--seconds", "0"], ["--seconds"]),
    (["link", "demo", "--latency-ms", "nan"], ["--latency-ms"]),
    (["link", "demo", "--log", "trace.txt"], ["--log", ".asc or .blf"]),
    (["terrain", "build", "--scenario", "no-such-scenario"], ["moc-sim terrain build: error:", "no-such"]),
    (["terrain", "build", "--params", "{file}.missing.toml"], ["--params", "no such file"]),
    (["terrain", "build", "--set", "grid_size"], ["--set", "KEY=VALUE"]),
    (["view", "--duration", "nan"], ["moc-sim view: error:", "--duration"]),
    (["view", "--realtime", "-1"], ["--realtime", ">= 0"]),
    (["view", "--frames", "-3"], ["--frames", ">= 1"]),
    (["bench", "correlator", "--size", "0"], ["moc-sim bench correlator: error:", "--size", "16"]),
    (["bench", "correlator", "--ks", "0"], ["--ks", "1"]),
    (["bench", "correlator", "--min-time", "nan"], ["--min-time"]),
    (["bench", "correlator", "--device", "tpu"], ["--device", "cpu, cuda"]),
    (["demo", "correlator", "--size", "0"], ["moc-sim demo correlator: error:", "--size"]),
    (["demo", "correlator", "--out", "{file}"], ["--out", "not a directory"]),
    (["bank", "build", "mars-edl", "--min-altitude", "500", "--max-altitude", "100"], ["--min-altitude"]),
    (["bank", "build", "mars-edl", "--max-altitude", "-5"], ["--max-altitude", ">= 0"]),
    (["bank", "show", "{file}.no-bank"], ["moc-sim bank show: error: refused:"]),
    (["moc-node", "--bank", "{file}.no-bank"], ["moc-sim moc-node: error:", "no-bank"]),
    (["moc-node", "--bank", "{file}", "--frames", "udp://1.2.3.4:5"], ["--frames", "expected tcp://HOST:PORT"]),
    (["moc-node", "--bank", "{file}", "--port", "70000"], ["moc-sim moc-node: error:", "--port"]),
    (["run", "--moc", "external"], ["moc-sim run: error:", "needs the node's video link address"]),
    (["run", "--moc", "spawn", "--interface", "virtual"], ["virtual bus cannot reach", "udp_multicast"]),
    (["run", "--realtime", "0"], ["moc-sim run: error:", "--realtime"]),
]


@pytest.mark.parametrize(("argv", "needles"), OPTION_CASES, ids=[" ".join(a) for a, _ in OPTION_CASES])
def test_bad_input_exits_2_with_one_line(argv, needles, a_file, capsys):
    argv = [a.replace("{file}", str(a_file)) for a in argv]
    rc = main(argv)
    _assert_one_error(rc, capsys.readouterr().err, *needles)


def test_link_errors_are_one_line_not_a_traceback(capsys):
    # the interface cannot be opened here (no such socketcan device): the LinkError text, exit 2
    rc = main(["link", "demo", "--interface", "socketcan", "--channel", "no-such-can", "--seconds", "0.1"])
    _assert_one_error(rc, capsys.readouterr().err, "moc-sim link demo: error:", "no-such-can")


def test_out_is_checked_before_flying(a_file, monkeypatch, capsys):
    import edl.mission

    def fly(*args, **kwargs):  # pragma: no cover - must not be reached
        raise AssertionError("flew before checking --out")

    monkeypatch.setattr(edl.mission, "run_scenario", fly)
    rc = main(["run", "seed-fast-descent", "--out", str(a_file / "report"), "--no-progress"])
    _assert_one_error(rc, capsys.readouterr().err, "--out")


def _injected(exc: BaseException):
    def boom(*args, **kwargs):
        raise exc

    return boom


def test_unexpected_exception_one_line_and_the_traceback_file(tmp_path, monkeypatch, capsys):
    import correlator.bench

    monkeypatch.setattr(correlator.bench, "run", _injected(RuntimeError("injected failure\nsecond line")))
    rc = main(["bench", "correlator", "--ks", "1", "--size", "16"])
    err = capsys.readouterr().err
    assert rc == 1
    assert "Traceback" not in err
    (line,) = err.strip().splitlines()
    prefix = "moc-sim bench correlator: internal error: RuntimeError: injected failure (full traceback in "
    assert line.startswith(prefix) and line.endswith(")"), line
    path = Path(line[len(prefix) : -1])
    assert path.parent == tmp_path / "cache" / "logs"
    text = path.read_text()
    assert "command: moc-sim bench correlator --ks 1 --size 16" in text
    assert "Traceback (most recent call last)" in text and "in boom" in text
    assert "RuntimeError: injected failure\nsecond line" in text


def test_traceback_goes_to_the_temp_folder_when_the_cache_is_not_writable(tmp_path, monkeypatch, capsys):
    import correlator.bench

    blocker = tmp_path / "not-a-folder"
    blocker.write_text("")
    monkeypatch.setenv("MOC_SIM_CACHE", str(blocker))
    monkeypatch.setattr(correlator.bench, "run", _injected(RuntimeError("injected")))
    assert main(["bench", "correlator", "--ks", "1", "--size", "16"]) == 1
    line = capsys.readouterr().err.strip()
    path = Path(line.rsplit("(full traceback in ", 1)[1][:-1])
    try:
        assert path.is_file() and "RuntimeError: injected" in path.read_text()
    finally:
        path.unlink()


@pytest.mark.parametrize(
    ("exc", "needles"),
    [
        (WorldError("MuJoCo: bad state"), ["error: MuJoCo: bad state"]),
        (GuidanceInputError("target = nan"), ["error: target = nan"]),
        (BankFileError("bad bank"), ["error: bad bank"]),
        (PermissionError(13, "Permission denied", "/x/report"), ["Permission denied: '/x/report'"]),
        (
            FileNotFoundError(2, "No such file or directory", "dem.tif"),
            ["No such file or directory: 'dem.tif'"],
        ),
    ],
    ids=["MocSimError", "GuidanceError", "CorrelatorError", "PermissionError", "FileNotFoundError"],
)
def test_expected_errors_raised_while_running(exc, needles, monkeypatch, tmp_path, capsys):
    import correlator.bench

    monkeypatch.setattr(correlator.bench, "run", _injected(exc))
    rc = main(["bench", "correlator", "--ks", "1", "--size", "16"])
    _assert_one_error(rc, capsys.readouterr().err, "moc-sim bench correlator: error:", *needles)
    assert not (tmp_path / "cache" / "logs").exists()  # nothing to debug: no traceback file


def test_a_plain_value_error_is_exit_2_with_its_traceback_kept(monkeypatch, tmp_path, capsys):
    # bad input most likely, but it could be a bug: one line, and the traceback file named in it
    import correlator.bench

    monkeypatch.setattr(correlator.bench, "run", _injected(ValueError("operands could not be broadcast")))
    rc = main(["bench", "correlator", "--ks", "1", "--size", "16"])
    line = _assert_one_error(rc, capsys.readouterr().err, "operands could not be broadcast", "(traceback in ")
    path = Path(line.rsplit("(traceback in ", 1)[1][:-1])
    assert path.parent == tmp_path / "cache" / "logs" and "ValueError" in path.read_text()


def test_ctrl_c_exits_130(monkeypatch, capsys):
    import correlator.bench

    monkeypatch.setattr(correlator.bench, "run", _injected(KeyboardInterrupt()))
    assert main(["bench", "correlator", "--ks", "1", "--size", "16"]) == 130
    assert capsys.readouterr().err.strip() == "moc-sim bench correlator: interrupted"


def _ns(**kw) -> argparse.Namespace:
    return argparse.Namespace(**{"scenario": None, "params": None, "set": None, **kw})


def test_terrain_scenario_resolves_embedded_names_and_extends(tmp_path):
    from edl.cli.terrain import _load_params

    # mars-edl-terminal extends mars-edl, whose [terrain] sets n_levels = 5
    assert _load_params(_ns(scenario="mars-edl-terminal")).n_levels == 5
    child = tmp_path / "child.toml"
    child.write_text('extends = "mars-edl"\n[terrain]\ngrid_size = 256\n')
    for ns in (_ns(scenario=str(child)), _ns(params=str(child)), _ns(scenario=str(child), set=["seed=7"])):
        p = _load_params(ns)
        assert (p.n_levels, p.grid_size) == (5, 256)
    assert _load_params(_ns(scenario=str(child), set=["seed=7"])).seed == 7
    # a terrain-only parameter file still works
    flat = tmp_path / "terrain.toml"
    flat.write_text("grid_size = 128\n")
    assert _load_params(_ns(params=str(flat))).grid_size == 128


def test_run_default_scenario_is_the_configs():
    from edl.cli import run
    from edl.config.scenario import DEFAULT_SCENARIO

    assert run.DEFAULT_SCENARIO == DEFAULT_SCENARIO


def _subprocess(*args: str, code: str | None = None, tmp_path: Path) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-c", code, *args] if code else [sys.executable, "-m", "edl.cli", *args]
    env = {**os.environ, "MOC_SIM_CACHE": str(tmp_path / "cache")}
    env.pop("MOC_SIM_TRACEBACK", None)
    return subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env, timeout=120)


def test_real_exit_codes_through_python_m(tmp_path):
    r = _subprocess("run", "--max-sim-s", "nan", tmp_path=tmp_path)
    _assert_one_error(r.returncode, r.stderr, "moc-sim run: error: argument --max-sim-s: nan")
    r = _subprocess("terrain", "build", "--params", str(tmp_path / "missing.toml"), tmp_path=tmp_path)
    _assert_one_error(r.returncode, r.stderr, "moc-sim terrain build: error: --params", "no such file")


def test_real_exit_code_of_an_internal_error(tmp_path):
    # terrain: a command whose imports are light (no torch), so the subprocess starts fast
    code = (
        "import sys, edl.cli.terrain\n"
        "def boom(*a, **k): raise RuntimeError('injected')\n"
        "edl.cli.terrain._load_params = boom\n"
        "from edl.cli import main\n"
        "sys.exit(main(sys.argv[1:]))\n"
    )
    r = _subprocess("terrain", "build", code=code, tmp_path=tmp_path)
    assert r.returncode == 1, r.stderr
    assert "Traceback" not in r.stderr
    (line,) = r.stderr.strip().splitlines()
    assert line.startswith(
        "moc-sim terrain build: internal error: RuntimeError: injected (full traceback in "
    )
    logs = list((tmp_path / "cache" / "logs").glob("*.log"))
    assert len(logs) == 1 and str(logs[0]) in line
    assert "Traceback (most recent call last)" in logs[0].read_text()
    assert "RuntimeError: injected" in logs[0].read_text()
