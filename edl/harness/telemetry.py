"""Telemetry of a closed-loop run: recorded by the runner, streamed to HDF5 (h5py) in chunks during the run.

Layout (every time is integer ns on the simulation clock; SI units; frames as in ``edl.truth.world``):

``/truth``      ``t_ns``, ``r_BN_N`` (n, 3) m, ``v_BN_N`` (n, 3) m/s, ``q_BN`` (n, 4) scalar-first,
                ``omega_BN_B`` (n, 3) rad/s, ``altitude_m`` (above the terrain below), ``mach``, ``phase``
                (index into the ``phases`` attribute) - one row per nav tick
``/nav``        ``t_ns`` (estimate time), ``r_BN_N``, ``v_BN_N``, ``q_BN``, ``P_diag`` (n, 15) (error-state
                covariance diagonal: dr m^2, dv, dtheta rad^2, db_a, db_g) - same rows as /truth
``/commands``   guidance ticks: ``t_ns``, ``thrust_N`` (n, 3) N site frame, ``throttle``, ``t_go_ns``,
                ``source`` (index into the ``command_sources`` attribute), ``engines`` (n, 8) throttles
``/link_fixes`` every fix the GN&C adapter accepted from CAN: ``t_exposure_ns``, ``t_received_ns``,
                ``landmark``, ``dx_px``, ``dy_px``, ``psr``, ``valid``, ``seq``
``/nav_fixes``  per nav update call: ``t_exposure_ns``, ``accepted``, ``rejected``
``/moc_fixes``  every tracker fix of the MOC with its ground truth: ``t_ns``, ``landmark``, ``u_px``,
                ``v_px``, ``u_true_px``, ``v_true_px`` (the landmark's map position projected with the true
                camera pose of the frame), ``u_feature_px``, ``v_feature_px`` (the landmark's world
                position projected: where the feature the filter was trained on is; the same pixel
                unless the onboard map has a tie error, ``[map] tie_*``), ``psr``, ``state`` (index into
                ``track_states``), ``height_m`` (camera above the ground below), ``footprint_m`` (m per px
                at that height), ``error_m`` (pixel error against the map position x footprint)
``/moc_frames`` per MOC frame: ``t_ns``, ``scheduled``, ``fixes``, ``locked``, ``height_m``, ``inputs``
(input-SLM images the frame used: ``correlator.device.MocDevice.last_inputs``)
``/frames``     camera frames sent to the MOC: ``t_ns``, ``frame_id``, ``r_CN_N``, ``R_NC`` (n, 3, 3),
                ``thumb_index`` (-1 or the row in ``thumbnails``), ``thumbnails`` (m, 128, 128) uint8
``/events``     EDL events: ``name`` (bytes), ``t_ns``, ``altitude_m``, ``mach``
root attrs      ``scenario``, ``seed``, ``nav_sensors``, ``target_N``, ``scenario_json``, ``status`` and JSON
                counters (``nav_counters``, ``moc_counters``, ``gnc_stats``, ``faults``, ``guidance``,
                ``touchdown``, ``landmarks``: id and r_LN_N per link landmark index)

Streaming (a run that dies keeps what it flew): :meth:`TelemetryWriter.open` creates ``<name>.partial``
(removing a ``<name>`` or ``<name>.partial`` left by an earlier run into the same path, so a file at
``<name>`` is always the last run's) with the root attributes and ``status = "running"``. Rows are buffered in
memory and appended to resizable chunked datasets (``maxshape = (None, ...)``, chunks of
:data:`CHUNK_ROWS` rows; thumbnails one per chunk, gzip) every :data:`FLUSH_EVERY_NS` of simulated time
(on the state row that crosses each whole simulated second), each append followed by an HDF5 flush. HDF5 is
touched only inside these appends: between them the file on disk is the consistent state of the last flush.
:meth:`TelemetryWriter.write` appends the rest, writes the final attributes and ``status``, closes the file
and renames ``<name>.partial`` -> ``<name>`` (``os.replace``, atomic).

``status``: ``complete`` (touched down), ``stopped: <reason>`` (``stopped: max_sim_s`` / ``stopped:
duration_s``: the time limit came first), ``crashed: <ExceptionType>: <message>`` (the loop caught an
exception, wrote the rows recorded so far and the status, renamed the file to ``<name>`` and re-raised).
A process killed outright (kill -9, power loss) cannot write anything: it leaves ``<name>.partial`` whose
status still reads ``running``, with every row up to its last flush. :func:`read_telemetry` reads both (given
``<name>`` when only ``<name>.partial`` exists, it reads that) and exposes :attr:`Telemetry.status`.

Deterministic bytes: datasets are created with ``track_times=False`` in a fixed order (groups in sorted
order at each append, columns sorted), fixed chunk shapes, ``libver = ("earliest", "v110")``, groups with
time tracking off, no wall-clock value is stored, attributes in sorted order; appends happen at fixed
simulated times, so the same run gives the same file (``sha256`` returned by :meth:`TelemetryWriter.write`).
The layout is chunked (a chunk index per dataset, fixed-size chunks) where the files written in one go
before streaming were contiguous, and text columns are variable-length strings: the bytes differ from those
files, the content read back is the same (plus ``status``). :func:`read_telemetry` reads it back (text
columns as fixed-width ``S`` arrays, as before).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from edl.errors import MocSimError

THUMB_PX = 128
PHASES = (
    "entry",
    "parachute",
    "heatshield_off",
    "free_fall",
    "powered_descent",
    "touchdown",
    "prescribed",
    "end",
)
SOURCES = ("plan", "plan_fallback", "zem_zev", "touchdown", "terminal", "plan_recovery")
TRACK_STATES = ("acquire", "lock", "coast", "lost")
CHUNK_ROWS = 512
"""Rows per HDF5 chunk of every column (a fixed chunk shape: part of the deterministic bytes)."""
FLUSH_EVERY_NS = 1_000_000_000
"""Buffered rows are appended to the file every simulated second (on the state row crossing it)."""
STATUS_RUNNING = "running"
STATUS_COMPLETE = "complete"
LIBVER = ("earliest", "v110")


def thumbnail(img: np.ndarray, side: int = THUMB_PX) -> np.ndarray:
    """(H, W) float image in [0, 1] -> (side, side) uint8 by block mean (H, W multiples of side) or striding."""
    a = np.asarray(img, dtype=np.float32)
    h, w = a.shape
    if h % side == 0 and w % side == 0:
        a = a.reshape(side, h // side, side, w // side).mean(axis=(1, 3))
    else:
        a = a[:: max(1, h // side), :: max(1, w // side)][:side, :side]
    return np.clip(np.rint(a * 255.0), 0, 255).astype(np.uint8)


class TelemetryWriter:
    """Collects a run's telemetry rows (see the module docstring): after :meth:`open` they are streamed to
    ``<name>.partial``; :meth:`write` finishes the file (without :meth:`open` it writes everything at once).

    ``rows`` / ``thumbs`` hold the rows not yet appended to the file (all of them before :meth:`open`)."""

    def __init__(self, scenario, nav_sensors: str, target_N, *, flush_every_ns: int = FLUSH_EVERY_NS) -> None:
        self.attrs: dict[str, Any] = {
            "scenario": scenario.name,
            "seed": int(scenario.seed),
            "nav_sensors": nav_sensors,
            "target_N": [float(x) for x in target_N],
            "scenario_json": scenario.model_dump_json(),
            "phases": list(PHASES),
            "command_sources": list(SOURCES),
            "track_states": list(TRACK_STATES),
        }
        self.rows: dict[str, dict[str, list]] = {}
        self.thumbs: list[np.ndarray] = []
        self.landmarks: list[tuple[str, tuple]] = []
        self.status = STATUS_RUNNING
        self.path: Path | None = None
        """The final file name (``<name>``) once :meth:`open` was called."""
        self.flush_every_ns = int(flush_every_ns)
        self._next_flush_ns = self.flush_every_ns
        self._file = None
        self._n_thumbs = 0
        self._written: set[str] = set()  # root attributes already in the file
        self.chunks_written = 0
        self.landmark_world = None
        """Map position (M, 3) -> the landmark's world position (M, 3): the onboard map's tie undone (None:
        the map is registered exactly, the feature is at its map position). Set by the runner."""

    def _add(self, group: str, **cols) -> None:
        g = self.rows.setdefault(group, {})
        for k, v in cols.items():
            g.setdefault(k, []).append(v)

    # ------------------------------------------------------------------------------------ rows
    def state(self, t_ns: int, world, est, phase: str, throttles, cmd) -> None:
        self._add(
            "truth",
            t_ns=int(t_ns),
            r_BN_N=world.r_BN_N,
            v_BN_N=world.v_BN_N,
            q_BN=world.q_BN,
            omega_BN_B=world.omega_BN_B,
            altitude_m=world.altitude,
            mach=world.mach,
            phase=PHASES.index(phase),
        )
        self._add(
            "nav",
            t_ns=int(est.t_ns),
            r_BN_N=est.r_BN_N,
            v_BN_N=est.v_BN_N,
            q_BN=est.q_BN,
            P_diag=np.diag(est.P).copy(),
        )
        if self._file is not None and t_ns >= self._next_flush_ns:
            self.flush()
            self._next_flush_ns = (int(t_ns) // self.flush_every_ns + 1) * self.flush_every_ns

    def command(self, t_ns: int, cmd, engines) -> None:
        self._add(
            "commands",
            t_ns=int(t_ns),
            thrust_N=np.asarray(cmd.thrust_N, dtype=np.float64),
            throttle=float(cmd.throttle),
            t_go_ns=int(cmd.t_go_ns),
            source=SOURCES.index(cmd.source) if cmd.source in SOURCES else -1,
            engines=np.asarray(engines, dtype=np.float64),
        )

    def fix(self, m, used: bool) -> None:
        self._add(
            "link_fixes",
            t_exposure_ns=int(m.t_exposure_ns),
            t_received_ns=int(m.t_received_ns),
            landmark=int(m.landmark_id),
            dx_px=float(m.dx_px),
            dy_px=float(m.dy_px),
            psr=float(m.psr),
            valid=bool(used),
            seq=int(m.seq),
        )

    def fix_outcome(self, t_exposure_ns: int, result) -> None:
        self._add(
            "nav_fixes",
            t_exposure_ns=int(t_exposure_ns),
            accepted=int(result.accepted),
            rejected=len(result.rejected),
        )

    def frame(self, frame_id: int, t_ns: int, truth, img) -> None:
        idx = -1
        if img is not None:
            idx = self._n_thumbs
            self._n_thumbs += 1
            self.thumbs.append(thumbnail(img))
        self._add(
            "frames",
            t_ns=int(t_ns),
            frame_id=int(frame_id),
            r_CN_N=np.asarray(truth.r_CN_N, dtype=np.float64),
            R_NC=np.asarray(truth.R_NC, dtype=np.float64),
            thumb_index=idx,
        )

    def moc_frame(self, t_ns: int, result, scheduled: int, frames_truth: dict, inputs: int = 0) -> None:
        """One MOC frame's tracker result; fixes are scored against the frame's true camera pose."""
        truth = _truth_at(frames_truth, t_ns)
        h = float(truth.height_m) if truth is not None else float("nan")
        self._add(
            "moc_frames",
            t_ns=int(t_ns),
            scheduled=int(scheduled),
            fixes=len(result.fixes),
            locked=len(result.locked),
            height_m=h,
            inputs=int(inputs),
        )
        for f in result.fixes:
            if truth is not None:
                p = np.asarray(f.r_LN_N, dtype=np.float64)[None]
                uv = truth.project(p)[0]
                feat = uv if self.landmark_world is None else truth.project(self.landmark_world(p))[0]
                fp = float(truth.footprint_m)
            else:
                uv = feat = np.array([np.nan, np.nan])
                fp = float("nan")
            err_px = float(np.hypot(f.u - uv[0], f.v - uv[1]))
            self._add(
                "moc_fixes",
                t_ns=int(t_ns),
                landmark=str(f.landmark_id).encode(),
                u_px=float(f.u),
                v_px=float(f.v),
                u_true_px=float(uv[0]),
                v_true_px=float(uv[1]),
                u_feature_px=float(feat[0]),
                v_feature_px=float(feat[1]),
                psr=float(f.psr),
                state=TRACK_STATES.index(str(f.state.value)) if str(f.state.value) in TRACK_STATES else -1,
                height_m=h,
                footprint_m=fp,
                error_m=err_px * fp,
            )

    def event(self, ev) -> None:
        self._add(
            "events",
            name=ev.name.encode(),
            t_ns=int(ev.time_ns),
            altitude_m=float(ev.altitude_m),
            mach=float(ev.mach),
        )

    def finish(self, status: str = STATUS_COMPLETE, **blocks) -> None:
        """The run's ``status`` (module docstring) and run-level counters (JSON-safe dicts) stored as root
        attributes by :meth:`write`."""
        self.status = str(status)
        for k, v in blocks.items():
            self.attrs[k] = json.dumps(_jsonable(v), sort_keys=True)

    # ------------------------------------------------------------------------------------ file
    @staticmethod
    def partial_path(path: str | Path) -> Path:
        """``<name>.partial``: the file a run streams into until :meth:`write` renames it ``<name>``."""
        path = Path(path)
        return path.with_name(path.name + ".partial")

    @classmethod
    def remove(cls, path: str | Path) -> None:
        """Remove ``path`` and ``<path>.partial`` (an earlier run's telemetry at this path)."""
        for old in (cls.partial_path(path), Path(path)):
            old.unlink(missing_ok=True)

    def open(self, path: str | Path) -> Path:
        """Start streaming to ``<path>.partial`` (module docstring); returns that path. A file left at
        ``path`` or ``<path>.partial`` by an earlier run is removed first."""
        import h5py

        if self._file is not None:
            raise MocSimError(f"telemetry {self.path}: already open")
        path = Path(path)
        part = self.partial_path(path)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self.remove(path)
            self._file = h5py.File(part, "w", libver=LIBVER, track_order=False)
        except OSError as exc:
            raise MocSimError(f"telemetry {path}: cannot create {part.name} ({exc})") from exc
        self.path = path
        self._write_attrs()
        frames = _group(self._file, "frames")
        frames.create_dataset(
            "thumbnails",
            shape=(0, THUMB_PX, THUMB_PX),
            maxshape=(None, THUMB_PX, THUMB_PX),
            chunks=(1, THUMB_PX, THUMB_PX),
            dtype=np.uint8,
            track_times=False,
            compression="gzip",
            shuffle=False,
        )
        self._file.flush()
        return part

    def _write_attrs(self) -> None:
        """Root attributes not yet in the file (sorted), and ``status`` when it changed."""
        f = self._file
        for k in sorted(self.attrs):
            if k in self._written:
                continue
            v = self.attrs[k]
            f.attrs[k] = json.dumps(v) if isinstance(v, list | dict) else v
            self._written.add(k)
        if f.attrs.get("status") != self.status:
            f.attrs["status"] = self.status

    def flush(self) -> None:
        """Append the buffered rows to the open file (groups and columns sorted) and flush it to disk."""
        f = self._file
        if f is None:
            return
        for gname in sorted(self.rows):
            cols = self.rows[gname]
            if not cols:
                continue
            g = f[gname] if gname in f else _group(f, gname)
            for cname in sorted(cols):
                _append(g, cname, cols[cname])
        if self.thumbs:
            ds = f["frames"]["thumbnails"]
            n = ds.shape[0]
            ds.resize(n + len(self.thumbs), axis=0)
            ds[n:] = np.stack(self.thumbs)
        self.rows = {}
        self.thumbs = []
        f.flush()
        self.chunks_written += 1

    def write(self, path: str | Path) -> str:
        """Finish the HDF5 file: append the rest, write the final attributes and ``status`` (``complete``
        unless :meth:`finish` gave another), close it and rename ``<path>.partial`` -> ``path``
        (``os.replace``); returns its SHA-256 (hex). Without :meth:`open`, opens ``path`` first."""
        path = Path(path)
        if self._file is None:
            self.open(path)
        elif path != self.path:
            raise MocSimError(f"telemetry: streaming to {self.path}, asked to write {path}")
        if self.status == STATUS_RUNNING:
            self.status = STATUS_COMPLETE
        self.flush()
        self._write_attrs()
        self._file.close()
        self._file = None
        os.replace(self.partial_path(path), path)
        return file_sha256(path)

    def close(self) -> None:
        """Close the file without finishing it (it stays ``<name>.partial``, status as last written)."""
        if self._file is not None:
            with contextlib.suppress(Exception):
                self._file.close()
            self._file = None


def _append(g, name: str, values: list) -> None:
    """Append ``values`` (one column's rows) to dataset ``name`` of group ``g``, creating it resizable."""
    data = _column(values)
    if name not in g:
        dt = data.dtype
        if dt.kind == "S":
            import h5py

            dt = h5py.string_dtype("ascii")
        g.create_dataset(
            name,
            shape=(0, *data.shape[1:]),
            maxshape=(None, *data.shape[1:]),
            chunks=(CHUNK_ROWS, *data.shape[1:]),
            dtype=dt,
            track_times=False,
        )
    ds = g[name]
    n = ds.shape[0]
    ds.resize(n + len(data), axis=0)
    ds[n:] = data if data.dtype.kind != "S" else data.astype(object)


def _group(f, name: str):
    import h5py

    gcpl = h5py.h5p.create(h5py.h5p.GROUP_CREATE)
    gcpl.set_obj_track_times(False)
    gid = h5py.h5g.create(f.id, name.encode(), gcpl=gcpl)
    return h5py.Group(gid)


def _column(values: list) -> np.ndarray:
    first = values[0]
    if isinstance(first, bytes):
        return np.array(values, dtype=f"S{max(len(v) for v in values) or 1}")
    if isinstance(first, bool | np.bool_):
        return np.array(values, dtype=np.bool_)
    if isinstance(first, int | np.integer):
        return np.array(values, dtype=np.int64)
    return np.asarray(np.stack([np.asarray(v, dtype=np.float64) for v in values]), dtype=np.float64)


def _truth_at(frames_truth: dict, t_ns: int):
    return frames_truth.get(t_ns)


def _jsonable(v):
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.floating):
        return float(v)
    if hasattr(v, "value") and not isinstance(v, int | float | str):
        return str(v.value)
    return v


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


# ------------------------------------------------------------------------------------------------ reader
@dataclass
class Telemetry:
    """A telemetry file in memory: ``groups[name][column]`` numpy arrays, ``attrs`` (JSON decoded)."""

    path: Path
    attrs: dict[str, Any]
    groups: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)

    def __getitem__(self, name: str) -> dict[str, np.ndarray]:
        if name not in self.groups:
            raise MocSimError(f"telemetry {self.path}: no group {name!r} (groups: {sorted(self.groups)})")
        return self.groups[name]

    def has(self, name: str) -> bool:
        return name in self.groups and any(len(v) for v in self.groups[name].values())

    @property
    def status(self) -> str:
        """``complete``, ``stopped: ...``, ``crashed: ...`` or ``running`` (module docstring); files written
        before the status existed were written once at the end of a run that returned: ``complete``."""
        return str(self.attrs.get("status", STATUS_COMPLETE))

    @property
    def complete(self) -> bool:
        return self.status == STATUS_COMPLETE

    @property
    def partial(self) -> bool:
        """True for a ``<name>.partial`` file (the writing process never finished it)."""
        return self.path.name.endswith(".partial")


def read_telemetry(path: str | Path) -> Telemetry:
    """Read a file written by :class:`TelemetryWriter`, finished or ``.partial`` (MocSimError if it is not
    one); given ``<name>`` when only ``<name>.partial`` exists, reads that (its ``status`` says so)."""
    import h5py

    path = Path(path)
    if not path.is_file() and TelemetryWriter.partial_path(path).is_file():
        path = TelemetryWriter.partial_path(path)
    if not path.is_file():
        raise MocSimError(f"telemetry {path}: no such file (run `moc-sim run --out DIR` to make one)")
    try:
        with _open_read(h5py, path) as f:
            if "scenario" not in f.attrs:
                raise MocSimError(f"telemetry {path}: not a moc-sim telemetry file (no 'scenario' attribute)")
            attrs = {}
            for k, v in f.attrs.items():
                if isinstance(v, bytes):
                    v = v.decode()
                if isinstance(v, str) and v[:1] in "[{":
                    with contextlib.suppress(json.JSONDecodeError):
                        v = json.loads(v)
                attrs[k] = v
            groups = {g: {c: _read_column(f[g][c]) for c in f[g]} for g in f}
    except OSError as exc:
        raise MocSimError(f"telemetry {path}: unreadable HDF5 ({exc})") from exc
    return Telemetry(path, attrs, groups)


def _open_read(h5py, path: Path):
    """Open read-only without a file lock (a run still streaming into its .partial holds one); in the
    process that is writing it, HDF5 wants the writer's locking flag: then with the default."""
    try:
        return h5py.File(path, "r", locking=False)
    except OSError as exc:
        if "locking" not in str(exc):
            raise
        return h5py.File(path, "r")


def _read_column(ds) -> np.ndarray:
    """A dataset as a numpy array; variable-length text as a fixed-width ``S`` array."""
    a = ds[()]
    if a.dtype == object:
        vals = [v if isinstance(v, bytes) else str(v).encode() for v in a.tolist()]
        a = np.array(vals, dtype=f"S{max((len(v) for v in vals), default=1) or 1}")
    return a


__all__ = [
    "CHUNK_ROWS",
    "FLUSH_EVERY_NS",
    "PHASES",
    "SOURCES",
    "STATUS_COMPLETE",
    "STATUS_RUNNING",
    "Telemetry",
    "TelemetryWriter",
    "file_sha256",
    "read_telemetry",
    "thumbnail",
]
