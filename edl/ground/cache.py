"""The pre-launch bank cache: a bank is planned once per content key and kept under
``<cache>/bank/<key>/`` (``$MOC_SIM_CACHE`` or ``~/.cache/moc-sim``)."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from pathlib import Path

from edl.config.scenario import Scenario
from edl.config.tables import scenario_with_overrides
from edl.errors import MocSimError


def cache_dir() -> Path:
    from edl.terrain import default_cache_dir

    return Path(default_cache_dir())


def bank_scenario(base: Scenario, overrides: Mapping | None) -> Scenario:
    """The scenario the pre-launch bank is planned for: ``base`` with only [bank]/[terrain]/[camera] overrides."""
    keep = {k: v for k, v in (overrides or {}).items() if k in ("bank", "terrain", "camera")}
    return scenario_with_overrides(base, keep) if keep else base


def _code_digest(path: Path) -> bytes:
    """SHA-256 of a module's code without its docstrings and comments (its AST): editing the prose of a
    planner module does not invalidate the cached banks, any change to what it computes does."""
    import ast

    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (
            isinstance(body, list)
            and body
            and isinstance(body[0], ast.Expr)
            and isinstance(body[0].value, ast.Constant)
            and isinstance(body[0].value.value, str)
        ):
            node.body = body[1:] or [ast.Pass()]
    return hashlib.sha256(ast.dump(tree).encode()).digest()


def bank_key(scenario: Scenario) -> str:
    """Content hash of everything the bank planner reads (nominal flight, terrain, camera, bank, seed).

    With the guided nominal (``[bank] nominal = "guided"``, a physics descent) that includes the
    ``[guidance]`` table and the closed loop's code (the nominal flies on the true state: ``[nav]`` is not
    read)."""
    from edl.config.bank import BankPlanConfig

    data = scenario.model_dump(mode="json")
    guided = (
        BankPlanConfig.from_dict(scenario.bank).nominal == "guided" and scenario.trajectory.mode == "dynamic"
    )
    for k in ("nav", "link", "sensor") if guided else ("nav", "guidance", "link", "sensor"):
        data.pop(k, None)
    data["scenario"].pop("description", None)
    data.pop("source", None)  # where it was read from, not what it says
    src = Path(__file__).resolve().parents[1]
    code = hashlib.sha256()
    names = [
        "ground/plan.py",
        "ground/pyrender_view.py",
        "terrain/scene.py",
        "truth/world.py",
        "truth/phases.py",
    ]
    if guided:
        names += ["harness/loop.py", "truth/camera.py", "truth/environment.py"]
    paths = [src / n for n in names]
    paths += [
        src.parent / "correlator" / n for n in ("bank.py", "otmach.py", "slm.py", "tuning.py", "warp.py")
    ]
    if guided:
        paths += [src.parent / "guidance" / n for n in ("law.py", "nav.py", "rotation.py")]
    for path in paths:
        code.update(_code_digest(path))
    blob = json.dumps({"scenario": data, "code": code.hexdigest()}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:32]


def _build_bank_child(scenario_json: str, out_dir: str) -> None:  # runs in a spawned process
    from edl.ground.plan import build_bank, terrain_levels

    sc = Scenario.model_validate_json(scenario_json)
    bank, _, _ = build_bank(sc, terrain_levels(sc))
    bank.save(out_dir)


def scenario_bank_dir(scenario: Scenario, *, cache: Path | None = None, progress: bool = False) -> Path:
    """The directory of the scenario's filter bank (``edl.ground.plan.build_bank``), planned on first use
    and cached by :func:`bank_key`."""
    import shutil
    import subprocess
    import sys

    root = (cache or cache_dir()) / "bank"
    key = bank_key(scenario)
    path = root / key
    if (path / "manifest.json").is_file():
        return path
    tmp = root / f".{key}.partial"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.parent.mkdir(parents=True, exist_ok=True)
    if progress:
        print(f"planning the filter bank for {scenario.name} (cached afterwards in {path})", file=sys.stderr)
    # a child interpreter (not multiprocessing: it would re-import an unguarded __main__), so the planner's
    # pyrender EGL context never meets the flight camera's
    code = "import sys; from edl.ground.cache import _build_bank_child; _build_bank_child(sys.stdin.read(), sys.argv[1])"
    proc = subprocess.run(
        [sys.executable, "-c", code, str(tmp)],
        input=scenario.model_dump_json(),
        text=True,
        capture_output=True,
    )
    if proc.returncode != 0 or not (tmp / "manifest.json").is_file():
        tail = "\n".join(proc.stderr.strip().splitlines()[-3:])
        raise MocSimError(
            f"bank planning for scenario {scenario.name!r} failed (exit code {proc.returncode}): {tail}"
        )
    shutil.rmtree(path, ignore_errors=True)
    tmp.rename(path)
    return path


def scenario_bank(scenario: Scenario, *, cache: Path | None = None, progress: bool = False):
    """The scenario's ``correlator.bank.FilterBank`` (:func:`scenario_bank_dir`, loaded)."""
    from correlator.bank import FilterBank

    return FilterBank.load(scenario_bank_dir(scenario, cache=cache, progress=progress))


__all__ = ["bank_key", "bank_scenario", "cache_dir", "scenario_bank", "scenario_bank_dir"]
