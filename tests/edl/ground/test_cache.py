"""edl.ground.cache: the pre-launch bank cache, keyed by the scenario and by the code the planner ran.

The planning child runs a stand-in planner (``MOC_SIM_BANK_PLANNER``, :func:`tiny_planner`: a one-filter
bank in well under a second) instead of the two-minute planner; everything else (the child, the lock, the
temporary directory, ``code.json``) is the cache's own.
"""

from __future__ import annotations

import fcntl
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from edl.config.scenario import load_scenario, scenario_with_overrides
from edl.errors import MocSimError
from edl.ground import cache as gc

ROOT = Path(__file__).resolve().parents[3]
PLANNER = "tests.edl.ground.test_cache:tiny_planner"
LOG_ENV = "TEST_CACHE_PLANNER_LOG"  # the stand-in planner appends a line per planning
SLEEP_ENV = "TEST_CACHE_PLANNER_SLEEP"
FAIL_ENV = "TEST_CACHE_PLANNER_FAIL"


def tiny_planner(scenario, progress=False):
    """A valid one-filter FilterBank (8x8 frame), after ``$TEST_CACHE_PLANNER_SLEEP`` s."""
    import torch

    from correlator.bank import BankEntry, FilterBank, FilterSpec

    if os.environ.get(FAIL_ENV):
        raise RuntimeError("tiny planner: failing as asked")
    bar = None
    if progress:
        from edl.harness.progress import StepBar

        bar = StepBar(f"bank {scenario.name}")
        bar.start(1)
    time.sleep(float(os.environ.get(SLEEP_ENV, "0")))
    with open(os.environ[LOG_ENV], "a") as f:
        f.write(f"{os.getpid()}\n")
    spec = FilterSpec("site", (0.0, 0.0, 0.0), (100.0, 200.0), ref_px=(4.0, 4.0))
    h = torch.ones(1, 8, 8, dtype=torch.complex64)
    if bar is not None:
        bar.advance()
        bar.close()
    return FilterBank([BankEntry(spec, 1.0, 1.0, 1.0)], h, h.clone())


@pytest.fixture
def planner(tmp_path, monkeypatch):
    """The stand-in planner for the children of this process and of the processes it starts; returns the
    file it logs its plannings to."""
    log = tmp_path / "planned.log"
    log.touch()
    monkeypatch.setenv(gc.PLANNER_ENV, PLANNER)
    monkeypatch.setenv(LOG_ENV, str(log))
    monkeypatch.setenv("PYTHONPATH", str(ROOT))  # the child imports this module as tests.edl.ground...
    return log


def _plannings(log: Path) -> int:
    return len(log.read_text().split())


def _scenario_dir(root: Path, sc) -> Path:
    return root / "bank" / gc.scenario_key(sc)


def _leftovers(sdir: Path) -> list[str]:
    return sorted(p.name for p in sdir.iterdir() if p.name.startswith(".") and p.name != ".lock")


ASK = (
    "import sys; from pathlib import Path; from edl.config.scenario import load_scenario; "
    "from edl.ground.cache import scenario_bank_dir; "
    "print(scenario_bank_dir(load_scenario('mars-edl'), cache=Path(sys.argv[1]), progress=True))"
)


def test_two_processes_planning_one_bank_plan_it_once_and_share_it(tmp_path, planner, monkeypatch):
    """Two processes ask for the same bank while the lock is held (as by a third, planning): both wait, one
    plans (once), the other reuses its entry; a dead planning's temporary directories are cleaned and none
    of theirs remains. The processes run outside the source tree (no cwd dependency)."""
    from correlator.bank import FilterBank

    monkeypatch.setenv(SLEEP_ENV, "1.0")
    root = tmp_path / "cache"
    sdir = _scenario_dir(root, load_scenario("mars-edl"))
    sdir.mkdir(parents=True)
    (sdir / ".tmp-dead").mkdir()  # a planning killed before its rename
    (sdir / ".tmp-dead" / "filters.safetensors").write_bytes(b"half")
    (sdir / ".partial").mkdir()
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    with open(sdir / ".lock", "a+") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        procs = [
            subprocess.Popen(
                [sys.executable, "-c", ASK, str(root)],
                cwd=elsewhere,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            for _ in range(2)
        ]
        for p in procs:  # both found no entry and wait for the lock
            line = p.stderr.readline()
            while line and "waiting for another process" not in line:
                line = p.stderr.readline()
            assert "waiting for another process planning the filter bank of mars-edl" in line
        fcntl.flock(lock, fcntl.LOCK_UN)
    outs = [p.communicate(timeout=120) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [o[1][-2000:] for o in outs]
    paths = {Path(o[0].strip().splitlines()[-1]) for o in outs}
    assert len(paths) == 1
    (path,) = paths
    assert path.parent == sdir and _plannings(planner) == 1
    assert sum("planning the filter bank of mars-edl" in o[1] for o in outs) == 1
    assert len(FilterBank.load(path)) == 1
    record = json.loads((path / gc.CODE_FILE).read_text())
    # the child's project modules: what ran it (the cache) and what the stand-in planner imported
    assert {"edl.ground.cache", "correlator.bank", "edl.harness.progress"} <= set(record["modules"])
    assert not any(m.startswith("tests") for m in record["modules"])
    assert path.name == gc.code_key(record) and gc.entry_is_current(path)
    assert _leftovers(sdir) == []
    # a third asks, without the stand-in planner: the entry is reused (no child runs)
    monkeypatch.delenv(gc.PLANNER_ENV)
    assert gc.scenario_bank_dir(load_scenario("mars-edl"), cache=root) == path


def test_a_changed_module_or_an_incomplete_entry_plans_again(tmp_path, planner):
    """An entry is reused only if every module it records has the same digest now; one that lacks its
    manifest or its code.json is not an entry."""
    root = tmp_path / "cache"
    sc = load_scenario("mars-edl")
    path = gc.scenario_bank_dir(sc, cache=root)
    assert _plannings(planner) == 1 and gc.scenario_bank_dir(sc, cache=root) == path
    code = path / gc.CODE_FILE
    text = code.read_text()
    good = json.loads(text)
    # a recorded module whose source is not what was planned with (its digest differs), one that is gone
    for bad in (
        {**good["modules"], "edl.errors": "0" * 64},
        {**good["modules"], "edl.gone": good["modules"]["edl.errors"]},
    ):
        code.write_text(json.dumps({**good, "modules": bad}))
        assert not gc.entry_is_current(path) and gc.current_entry(path.parent) is None
    code.write_text(text)
    assert gc.entry_is_current(path)
    # no code.json, no manifest: not an entry
    code.unlink()
    assert not gc.entry_is_current(path)
    code.write_text(text)
    (path / gc.MANIFEST).unlink()
    assert not gc.entry_is_current(path)
    # planned again (into the same entry, unless a module changed meanwhile), complete
    new = gc.scenario_bank_dir(sc, cache=root)
    assert _plannings(planner) == 2 and gc.entry_is_current(new) and new.parent == path.parent
    assert (new / gc.MANIFEST).is_file() and (new / gc.CODE_FILE).is_file()
    assert _leftovers(path.parent) == []


def test_a_failed_planning_says_why_and_leaves_nothing(tmp_path, planner, monkeypatch):
    monkeypatch.setenv(FAIL_ENV, "1")
    root = tmp_path / "cache"
    sc = load_scenario("mars-edl")
    with pytest.raises(
        MocSimError, match=r"(?s)bank planning for scenario .mars-edl. failed.*failing as asked"
    ):
        gc.scenario_bank_dir(sc, cache=root)
    sdir = _scenario_dir(root, sc)
    assert [p.name for p in sdir.iterdir()] == [".lock"]


def test_an_entry_follows_the_source_of_its_modules_not_their_prose(tmp_path, monkeypatch):
    """The digest is of the file import would load now (found without importing it): an edit of what a
    module computes invalidates the entries that recorded it, a docstring or comment edit does not."""
    import edl.ground.plan

    src = Path(edl.ground.plan.__file__).read_text()
    entry = tmp_path / "entry"
    entry.mkdir()
    (entry / gc.MANIFEST).write_text("{}")
    (entry / gc.CODE_FILE).write_text(json.dumps(gc.code_record(["edl.ground.plan", "edl.errors"])))
    assert gc.entry_is_current(entry)
    real = gc._find_spec

    def find_at(path):
        def find(name):
            if name != "edl.ground.plan":
                return real(name)
            import importlib.util

            return importlib.util.spec_from_file_location(name, path)

        return find

    prose = tmp_path / "prose.py"
    prose.write_text(
        src.replace("1. **Nominal trajectory**", "1. **The nominal**").replace("# candidate", "# a")
    )
    assert prose.read_text() != src
    monkeypatch.setattr(gc, "_find_spec", find_at(prose))
    assert gc.entry_is_current(entry)
    code = tmp_path / "code.py"
    code.write_text(
        src.replace("min_sep = 2.0 * cfg.patch_radius_px * p_c", "min_sep = 2.5 * cfg.patch_radius_px * p_c")
    )
    assert code.read_text() != src
    monkeypatch.setattr(gc, "_find_spec", find_at(code))
    assert not gc.entry_is_current(entry)


def test_scenario_key_follows_what_the_planner_reads_not_its_prose(tmp_path):
    """Docstrings and comments of a module do not change its digest, a changed expression does; with the
    guided nominal (default) the [guidance] table is part of the scenario key (the nominal flies the
    guidance law) and [nav] / [link] are not (the nominal flies on the true state, without the MOC); with
    ``nominal = "truth"`` neither table is."""
    import edl.ground.plan

    src = Path(edl.ground.plan.__file__).read_text()
    prose = tmp_path / "prose.py"
    prose.write_text(
        src.replace("1. **Nominal trajectory**", "1. **The nominal**").replace("# candidate", "# a")
    )
    code = tmp_path / "code.py"
    code.write_text(
        src.replace("min_sep = 2.0 * cfg.patch_radius_px * p_c", "min_sep = 2.5 * cfg.patch_radius_px * p_c")
    )
    ref = gc._code_digest(Path(edl.ground.plan.__file__))
    assert gc._code_digest(prose) == ref and gc._code_digest(code) != ref
    base = load_scenario("mars-edl")
    k0 = gc.scenario_key(base)
    assert gc.scenario_key(scenario_with_overrides(base, {"guidance": {"tilt_max_deg": 30.0}})) != k0
    assert gc.scenario_key(scenario_with_overrides(base, {"nav": {"altimeter_sigma_m": 2.0}})) == k0
    assert gc.scenario_key(scenario_with_overrides(base, {"link": {"psr_threshold": 9.0}})) == k0
    truth = scenario_with_overrides(base, {"bank": {"nominal": "truth"}})
    assert gc.scenario_key(truth) != k0
    assert gc.scenario_key(
        scenario_with_overrides(truth, {"guidance": {"tilt_max_deg": 30.0}})
    ) == gc.scenario_key(truth)


def test_the_mjcf_of_the_world_is_part_of_the_code():
    """A planning that built the MuJoCo world (guided nominal) records the models' MJCF files (MuJoCo's C
    parser reads them, out of Python's sight)."""
    record = gc.code_record(["edl.truth.world", "edl.errors"])
    assert "models/edl/scene.xml" in record["files"] and "models/vehicle/vehicle.xml" in record["files"]
    assert record["files"]["models/edl/scene.xml"] == gc.data_digest("models/edl/scene.xml")
    assert gc.code_record(["edl.errors"])["files"] == {}
