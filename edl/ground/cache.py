"""The pre-launch bank cache: a bank is planned once per scenario and planner code, and kept.

Layout, under ``<cache>/bank/`` (``$MOC_SIM_CACHE`` or ``~/.cache/moc-sim``)::

    <scenario key>/              scenario_key(): what the planner reads of the scenario
        .lock                    flock'ed while a process plans this scenario
        <code key>/              one entry per planner code: the bank (manifest.json, filters.safetensors)
            code.json            + the code it was planned with: module -> digest, data file -> digest
        .tmp-<random>/           a planning in progress (renamed to <code key>/ when complete)

The code is known only after planning: the planning child records every project module (top-level
packages :data:`PROJECT_PACKAGES`) in its ``sys.modules`` once the bank is made, with the digest of its
source (:func:`_code_digest`: docstrings and comments do not count), and the data files it read (the
MJCF of the guided nominal's world). An entry is reused while every recorded digest still matches the
file the import system would load now (found with :func:`importlib.util.find_spec`, nothing imported);
so editing any module the planner ran (``edl/truth/sensor.py``, ``correlator/views.py``, ...) plans a new
bank, and several checkouts sharing one cache keep one entry each.

Planning runs in a child interpreter with an exclusive lock on the scenario key: a second process asking
for the same bank waits, then reuses the first's entry. The child writes into a temporary directory of its
own that is renamed into place when complete, so an entry is all there or absent; one lacking its manifest
or ``code.json`` is never reused (it is planned again and replaced). The child dies with the process that
started it (``PR_SET_PDEATHSIG`` on Linux, and a watch of its parent pid); the temporary directories a
dead planning leaves are removed by the next one, under the lock.

An entry is used only if its bank passes :func:`load_entry`: every check of ``FilterBank.load``
(checksums, so a truncated or altered file; shapes; filters finite, not all zero, not absurdly large), a
frame size equal to the scenario's ``[camera]`` width x height, and the camera recorded at planning equal to
``[camera]``. An entry that fails is reported on stderr (what is wrong, and that it is being re-planned),
planned again under the lock, and replaced atomically once the new bank is complete (renamed aside, the new
one renamed in): a corrupt cache repairs itself on the next run; nobody deletes anything by hand.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import sys
from collections.abc import Mapping
from pathlib import Path

from edl.config.scenario import Scenario, scenario_with_overrides
from edl.errors import MocSimError

PROJECT_PACKAGES = ("edl", "correlator", "guidance", "models")
"""Top-level packages whose modules make up the planner's code (the key of a cache entry)."""
CODE_FILE = "code.json"
MANIFEST = "manifest.json"
CODE_FORMAT = 1
PLANNER_ENV = "MOC_SIM_BANK_PLANNER"
"""Testing hook: ``module:function`` called as ``function(scenario, progress=bool)`` -> FilterBank in the
planning child instead of the planner (the cache's tests plan a one-filter bank in a second)."""
MJCF_READERS = ("edl.truth.world",)
"""Modules that load MJCF from ``models/`` through MuJoCo's C parser (which Python's audit hook does not
see): when one ran, every file of the ``models`` package is part of the code."""
_SOURCE_SUFFIXES = (".py", ".pyc", ".pyi")


def cache_dir() -> Path:
    from edl.terrain import default_cache_dir

    return Path(default_cache_dir())


def bank_scenario(base: Scenario, overrides: Mapping | None) -> Scenario:
    """The scenario the pre-launch bank is planned for: ``base`` with only [bank]/[terrain]/[camera]/[map]
    overrides."""
    keep = {k: v for k, v in (overrides or {}).items() if k in ("bank", "terrain", "camera", "map")}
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


def scenario_key(scenario: Scenario) -> str:
    """Content hash of what the bank planner reads of the scenario (nominal flight, terrain, camera, bank,
    seed); the planner's code is the second level of the cache (the module docstring).

    With the guided nominal (``[bank] nominal = "guided"``, a physics descent) that includes the
    ``[guidance]`` table (the nominal flies on the true state: ``[nav]`` is not read)."""
    from edl.config.bank import BankPlanConfig

    data = scenario.model_dump(mode="json")
    guided = (
        BankPlanConfig.from_dict(scenario.bank).nominal == "guided" and scenario.trajectory.mode == "dynamic"
    )
    for k in ("nav", "link", "sensor") if guided else ("nav", "guidance", "link", "sensor"):
        data.pop(k, None)
    data["scenario"].pop("description", None)
    data.pop("source", None)  # where it was read from, not what it says
    blob = json.dumps({"scenario": data, "layout": CODE_FORMAT}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:32]


# ------------------------------------------------------------------------------------------ code digests
_DIGESTS: dict[tuple[str, int, int], str] = {}


def _file_digest(path: Path, known: Mapping | None = None) -> str | None:
    """Hex digest of a file (a Python source: :func:`_code_digest`; else its bytes), memoized on
    (path, mtime, size), here and in ``known`` (``code.json``'s ``stat``: path -> [mtime_ns, size,
    digest]); None if it is not there."""
    try:
        st = path.stat()
    except OSError:
        return None
    memo = (str(path), st.st_mtime_ns, st.st_size)
    seen = (known or {}).get(str(path))
    if isinstance(seen, list) and len(seen) == 3 and tuple(seen[:2]) == memo[1:]:
        return seen[2]
    if memo not in _DIGESTS:
        if path.suffix == ".py":
            try:
                _DIGESTS[memo] = _code_digest(path).hex()
            except (SyntaxError, ValueError, UnicodeDecodeError):
                _DIGESTS[memo] = hashlib.sha256(path.read_bytes()).hexdigest()
        else:
            _DIGESTS[memo] = hashlib.sha256(path.read_bytes()).hexdigest()
    return _DIGESTS[memo]


def _find_spec(name: str):
    """The spec import would use for module ``name`` now, without importing it or its parent packages
    (the top-level package through :func:`importlib.util.find_spec`, each submodule on its parent's
    directories the way the path finder looks, namespace packages included)."""
    import importlib.machinery as m
    import importlib.util

    loaders = [
        (m.ExtensionFileLoader, m.EXTENSION_SUFFIXES),
        (m.SourceFileLoader, m.SOURCE_SUFFIXES),
        (m.SourcelessFileLoader, m.BYTECODE_SUFFIXES),
    ]
    parts = name.split(".")
    try:
        spec = importlib.util.find_spec(parts[0])
    except (ImportError, ValueError):
        return None
    for i in range(1, len(parts)):
        if spec is None or spec.submodule_search_locations is None:
            return None
        full, portions, found = ".".join(parts[: i + 1]), [], None
        for loc in list(spec.submodule_search_locations):
            s = m.FileFinder(loc, *loaders).find_spec(full)
            if s is not None and s.loader is not None:
                found = s
                break
            if s is not None:
                portions += list(s.submodule_search_locations or [])
        if found is None and portions:
            found = m.ModuleSpec(full, None, is_package=True)
            found.submodule_search_locations = portions
        spec = found
    return spec


def module_digest(name: str, known: Mapping | None = None) -> str | None:
    """Digest of the module ``name`` as it would be imported now (``"namespace"`` for a namespace
    package); None if there is no such module. ``known``: as :func:`_file_digest`'s."""
    spec = _find_spec(name)
    if spec is None:
        return None
    if spec.origin is None or not spec.has_location:
        return "namespace" if spec.submodule_search_locations is not None else None
    return _file_digest(Path(spec.origin), known)


def _package_roots(top: str) -> list[Path]:
    spec = _find_spec(top)
    if spec is None or spec.submodule_search_locations is None:
        return []
    return [Path(p).resolve() for p in spec.submodule_search_locations]


def data_digest(ref: str, known: Mapping | None = None) -> str | None:
    """Digest of data file ``ref`` (``"<top-level package>/<path in it>"``, e.g. ``models/edl/scene.xml``)."""
    path = _locate("f", ref)
    return None if path is None else _file_digest(path, known)


def _data_ref(path: Path, roots: Mapping[str, list[Path]]) -> str | None:
    """``"<top>/<rel>"`` for a non-Python file under a project package, else None."""
    if path.suffix in _SOURCE_SUFFIXES or "__pycache__" in path.parts:
        return None
    for top, dirs in roots.items():
        for d in dirs:
            if path.is_relative_to(d) and path.is_file():
                return f"{top}/{path.relative_to(d).as_posix()}"
    return None


def code_record(modules, opened=(), *, since_ns: int | None = None) -> dict:
    """The ``code.json`` of a bank planned by a process that loaded ``modules`` and opened the files
    ``opened``: each project module's and project data file's digest. A file modified after ``since_ns``
    (while planning) records ``"modified while planning"``: the entry serves the run that planned it, and is
    not reused."""
    roots = {top: _package_roots(top) for top in PROJECT_PACKAGES}
    mods = sorted({m for m in modules if m.split(".")[0] in PROJECT_PACKAGES})
    files: set[str] = set()
    for p in opened:
        try:
            ref = _data_ref(Path(p).resolve(), roots)
        except (OSError, ValueError, TypeError):
            continue
        if ref:
            files.add(ref)
    if any(m in mods for m in MJCF_READERS):
        for d in roots.get("models", []):
            for f in d.rglob("*"):
                ref = _data_ref(f, roots) if f.is_file() else None
                if ref:
                    files.add(ref)

    def digest(kind: str, name: str) -> str | None:
        d = module_digest(name) if kind == "m" else data_digest(name)
        if since_ns is not None and d not in (None, "namespace"):
            path = _locate(kind, name)
            if path is not None and path.stat().st_mtime_ns > since_ns:
                return "modified while planning"
        return d

    record = {
        "format": CODE_FORMAT,
        "modules": {m: digest("m", m) for m in mods},
        "files": {f: digest("f", f) for f in sorted(files)},
    }
    stat = {}
    for kind, names in (("m", record["modules"]), ("f", record["files"])):
        for name, d in names.items():
            path = _locate(kind, name)
            if path is not None and d not in (None, "namespace", "modified while planning"):
                st = path.stat()
                stat[str(path)] = [st.st_mtime_ns, st.st_size, d]
    record["stat"] = stat  # a fast path for the check, not part of the key (other checkouts share it)
    return record


def _locate(kind: str, name: str) -> Path | None:
    if kind == "m":
        spec = _find_spec(name)
        return Path(spec.origin) if spec is not None and spec.origin and spec.has_location else None
    top, _, rel = name.partition("/")
    return next((r / rel for r in _package_roots(top) if (r / rel).is_file()), None)


def code_key(record: Mapping) -> str:
    """The name of a cache entry: hash of its ``code.json`` digests (not of where the files were)."""
    keep = {k: record.get(k) for k in ("format", "modules", "files")}
    blob = json.dumps(keep, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def entry_is_current(entry: Path) -> bool:
    """A complete entry (bank manifest and ``code.json``) whose every recorded module and data file has
    the same digest now."""
    try:
        if not (entry / MANIFEST).is_file():
            return False
        record = json.loads((entry / CODE_FILE).read_text())
        if record.get("format") != CODE_FORMAT or not record.get("modules"):
            return False
        known = record.get("stat") if isinstance(record.get("stat"), Mapping) else None
        return all(module_digest(m, known) == d for m, d in record["modules"].items()) and all(
            data_digest(f, known) == d for f, d in record.get("files", {}).items()
        )
    except (OSError, ValueError, AttributeError, TypeError):
        return False


def current_entry(scenario_dir: Path, exclude=()) -> Path | None:
    """The newest entry of ``scenario_dir`` planned with the code there is now, if any (not one of the
    names in ``exclude``)."""
    if not scenario_dir.is_dir():
        return None

    def newest_first(p: Path) -> int:
        try:
            return -p.stat().st_mtime_ns
        except OSError:
            return 0

    entries = sorted(
        (p for p in scenario_dir.iterdir() if not p.name.startswith(".") and p.name not in exclude),
        key=newest_first,
    )
    return next((p for p in entries if p.is_dir() and entry_is_current(p)), None)


# ------------------------------------------------------------------------------------------- planning
def _plan(sc: Scenario, progress: bool):
    planner = os.environ.get(PLANNER_ENV)
    if planner:
        import importlib

        mod, _, fn = planner.partition(":")
        return getattr(importlib.import_module(mod), fn)(sc, progress=progress)
    import time

    from edl.ground.plan import build_bank, plan_bank, terrain_levels

    bar = None
    if progress:
        from edl.harness.progress import StepBar

        bar = StepBar(f"bank {sc.name}")
        bar.note("terrain")
    try:
        t0 = time.perf_counter()
        levels = terrain_levels(sc)
        if bar is not None:
            bar.note("nominal trajectory, bands, landmarks")
        plan = plan_bank(sc, levels)
        if bar is not None:
            bar.write(
                f"bank {sc.name}: {plan.n_filters} filters in {len(plan.bands)} bands planned in "
                f"{time.perf_counter() - t0:.0f} s",
                file=sys.stderr,
            )
            bar.start(plan.n_filters)
        bank, _, _ = build_bank(sc, levels, plan=plan, bar=bar)
    finally:
        if bar is not None:
            bar.close()
    return bank


CAMERA_FIELDS = ("fovy_deg", "width", "height", "mount_tilt_deg")
"""The ``[camera]`` fields a bank is planned for, recorded in ``code.json`` and checked on reuse."""


def _camera_record(sc: Scenario) -> dict:
    cam = sc.camera.model_dump(mode="json")
    return {k: cam[k] for k in CAMERA_FIELDS}


def _die_with_parent(parent_pid: int) -> None:
    """In the planning child: end when the process that started it ends (killed included), so a planning
    never runs on orphaned. Linux: ``prctl(PR_SET_PDEATHSIG, SIGKILL)``; everywhere: a daemon thread that
    polls the parent pid (the fallback, and the cover of the race before prctl)."""
    import signal
    import threading
    import time

    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG = 1
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent_pid:  # the parent died before this process could ask
        os._exit(3)

    def watch() -> None:
        while True:
            time.sleep(0.5)
            if os.getppid() != parent_pid:
                os._exit(3)

    threading.Thread(target=watch, name="moc-sim-parent-watch", daemon=True).start()


def _build_bank_child(
    scenario_json: str, out_dir: str, progress: bool = False, since_ns: int = 0, parent_pid: int = 0
) -> None:
    """Runs in the planning child: plan the bank into ``out_dir``, then write its ``code.json``."""
    if parent_pid:
        _die_with_parent(parent_pid)
    opened: list = []

    def audit(event, args):
        if event == "open" and isinstance(args[0], str | os.PathLike):
            opened.append(args[0])

    sys.addaudithook(audit)
    sc = Scenario.model_validate_json(scenario_json)
    bank = _plan(sc, progress)
    bank.save(out_dir)
    record = code_record(list(sys.modules), list(opened), since_ns=since_ns or None)
    record["camera"] = _camera_record(sc)
    tmp = Path(out_dir) / f".{CODE_FILE}.tmp"
    tmp.write_text(json.dumps(record, indent=1, sort_keys=True) + "\n")
    os.replace(tmp, Path(out_dir) / CODE_FILE)


def _child_command(out_dir: Path, progress: bool, since_ns: int) -> list[str]:
    # -P: nothing from the working directory; the directory the parent's edl came from goes last on the
    # path, so an installed moc-sim is used as installed and a bare checkout works from anywhere
    root = str(Path(__file__).resolve().parents[2])
    code = (
        f"import sys; sys.path.append({root!r}); from edl.ground.cache import _build_bank_child; "
        "_build_bank_child(sys.stdin.read(), sys.argv[1], sys.argv[2] == '1', int(sys.argv[3]), "
        "int(sys.argv[4]))"
    )
    return [
        sys.executable, "-P", "-c", code, str(out_dir), "1" if progress else "0", str(since_ns), str(os.getpid())
    ]  # fmt: skip


def _run_child(scenario: Scenario, tmp: Path, progress: bool) -> None:
    import subprocess
    import time

    since = time.time_ns()
    # a child interpreter (not multiprocessing: it would re-import an unguarded __main__), so the planner's
    # pyrender EGL context never meets the flight camera's; with progress its stderr (the bar) is the user's.
    # It dies with this process (_die_with_parent); an exception here (Ctrl-C) kills it (subprocess.run).
    proc = subprocess.run(
        _child_command(tmp, progress, since),
        input=scenario.model_dump_json(),
        text=True,
        stdout=subprocess.DEVNULL if progress else subprocess.PIPE,
        stderr=None if progress else subprocess.PIPE,
    )
    if proc.returncode != 0 or not (tmp / MANIFEST).is_file() or not (tmp / CODE_FILE).is_file():
        tail = (
            "see its output above"
            if progress
            else "\n".join((proc.stderr or "").strip().splitlines()[-3:]) or "no output"
        )
        raise MocSimError(
            f"bank planning for scenario {scenario.name!r} failed (exit code {proc.returncode}): {tail}"
        )


# ------------------------------------------------------------------------------------------- validation
class _Unusable(Exception):
    """A complete, current entry whose bank cannot serve the scenario (the message says why)."""


def load_entry(entry: Path, scenario: Scenario):
    """The ``FilterBank`` of cache entry ``entry``, checked for ``scenario``: every check of
    ``FilterBank.load`` (checksums, truncation, shapes, finite/non-zero/bounded filters), its frame size
    against the scenario's ``[camera] width/height``, and the camera recorded at planning (``code.json``)
    against ``[camera]`` (:data:`CAMERA_FIELDS`). Raises ``_Unusable`` with the reason."""
    from correlator.bank import REBUILD_HINT, FilterBank
    from correlator.errors import CorrelatorError

    try:
        bank = FilterBank.load(entry)
    except (CorrelatorError, OSError, ValueError, TypeError, KeyError) as exc:  # BankFileError, mostly
        why = str(exc).replace(f"; {REBUILD_HINT}", "").replace(REBUILD_HINT, "")
        raise _Unusable(why or type(exc).__name__) from exc
    cam = scenario.camera
    if tuple(bank.frame_shape) != (cam.height, cam.width):
        h, w = bank.frame_shape
        raise _Unusable(
            f"bank {entry}: built for {w} x {h} px frames, the scenario's [camera] is {cam.width} x "
            f"{cam.height} px"
        )
    try:
        planned = json.loads((entry / CODE_FILE).read_text()).get("camera")
    except (OSError, ValueError, AttributeError) as exc:
        raise _Unusable(f"bank {entry}: unreadable {CODE_FILE} ({exc})") from exc
    if planned is not None:
        now = _camera_record(scenario)
        diff = [k for k in CAMERA_FIELDS if not isinstance(planned, Mapping) or planned.get(k) != now[k]]
        if diff:
            got = {k: planned.get(k) for k in diff} if isinstance(planned, Mapping) else planned
            raise _Unusable(
                f"bank {entry}: planned for camera {got}, the scenario's [camera] has "
                f"{ {k: now[k] for k in diff} }"
            )
    return bank


def _discard(path: Path, sdir: Path) -> None:
    """Remove an entry atomically (renamed out of the way first, then deleted)."""
    import shutil
    import tempfile

    if not path.exists():
        return
    trash = Path(tempfile.mkdtemp(prefix=".trash-", dir=sdir))
    os.rename(path, trash / "entry")
    shutil.rmtree(trash, ignore_errors=True)


def _install(tmp: Path, path: Path, sdir: Path) -> None:
    """Put the planned ``tmp`` at ``path``, replacing what is there: the old one is renamed aside, the new
    one renamed in (each a single rename), then the old one deleted."""
    import shutil
    import tempfile

    if not path.exists():
        os.rename(tmp, path)
        return
    trash = Path(tempfile.mkdtemp(prefix=".trash-", dir=sdir))
    os.rename(path, trash / "entry")
    os.rename(tmp, path)
    shutil.rmtree(trash, ignore_errors=True)


def _usable_entry(sdir: Path, scenario: Scenario, bad: dict[Path, str] | None = None):
    """(path, bank) of the newest current entry of ``sdir`` that passes :func:`load_entry`, or (None,
    None). Without ``bad`` the search stops at an unusable entry; with it (under the lock) each unusable
    one is recorded there with the reason and the next current one tried."""
    skip: set[str] = set()
    while True:
        found = current_entry(sdir, exclude=skip)
        if found is None:
            return None, None
        try:
            return found, load_entry(found, scenario)
        except _Unusable as exc:
            if bad is None:
                return None, None
            bad[found] = str(exc)
            skip.add(found.name)


def _scenario_bank_entry(scenario: Scenario, cache: Path | None, progress: bool):
    import fcntl
    import shutil
    import tempfile

    sdir = (cache or cache_dir()) / "bank" / scenario_key(scenario)
    found, bank = _usable_entry(sdir, scenario)  # no lock: a usable entry is never modified
    if found is not None:
        return found, bank
    sdir.mkdir(parents=True, exist_ok=True)
    with open(sdir / ".lock", "a+") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            if progress:
                print(
                    f"waiting for another process planning the filter bank of {scenario.name}",
                    file=sys.stderr,
                )
            fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            bad: dict[Path, str] = {}
            found, bank = _usable_entry(sdir, scenario, bad)  # planned while this process waited?
            if found is not None:
                return found, bank
            for entry, why in bad.items():  # reported here, under the lock: what is there stays there
                print(
                    f"moc-sim: the cached filter bank of {scenario.name} at {entry} is unusable ({why}); "
                    "re-planning it now (the new bank replaces it when complete)",
                    file=sys.stderr,
                )
            for p in sdir.iterdir():  # a planning that died: nobody else holds the lock
                if p.name.startswith((".tmp-", ".partial", ".trash-")) and p.is_dir():
                    shutil.rmtree(p, ignore_errors=True)
            if progress:
                print(
                    f"planning the filter bank of {scenario.name} (cached afterwards in {sdir})",
                    file=sys.stderr,
                )
            tmp = Path(tempfile.mkdtemp(prefix=".tmp-", dir=sdir))
            try:
                _run_child(scenario, tmp, progress)
                try:
                    bank = load_entry(tmp, scenario)
                except _Unusable as exc:  # the planner's own bank: planning again would make the same
                    raise MocSimError(
                        f"bank planning for scenario {scenario.name!r} made a bank that fails its checks: "
                        f"{exc}"
                    ) from exc
                path = sdir / code_key(json.loads((tmp / CODE_FILE).read_text()))
                reused = None
                if path not in bad and entry_is_current(path):  # the code changed, while this planned,
                    with contextlib.suppress(_Unusable):  # to one planned before
                        reused = load_entry(path, scenario)
                if reused is None:  # an incomplete or unusable entry of this code is replaced
                    _install(tmp, path, sdir)
                else:
                    bank = reused
            finally:
                shutil.rmtree(tmp, ignore_errors=True)
            for entry in bad:  # _install replaced the entry at path; discard the rest
                if entry != path:
                    _discard(entry, sdir)
            return path, bank
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def scenario_bank_dir(scenario: Scenario, *, cache: Path | None = None, progress: bool = False) -> Path:
    """The directory of the scenario's filter bank (``edl.ground.plan.build_bank``), planned on first use
    and cached by scenario and planner code (the module docstring).

    A cached entry is used only if its bank passes :func:`load_entry` (checksums, filter values, frame
    size and camera); an entry that does not is reported on stderr (what is wrong, and that it is being
    re-planned) and re-planned under the lock, the new entry replacing it: nobody deletes anything by hand."""
    return _scenario_bank_entry(scenario, cache, progress)[0]


def scenario_bank(scenario: Scenario, *, cache: Path | None = None, progress: bool = False):
    """The scenario's ``correlator.bank.FilterBank`` (:func:`scenario_bank_dir`, loaded and checked)."""
    return _scenario_bank_entry(scenario, cache, progress)[1]


__all__ = [
    "PROJECT_PACKAGES",
    "bank_scenario",
    "cache_dir",
    "code_key",
    "code_record",
    "current_entry",
    "entry_is_current",
    "load_entry",
    "module_digest",
    "scenario_bank",
    "scenario_bank_dir",
    "scenario_key",
]
