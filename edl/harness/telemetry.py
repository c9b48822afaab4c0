"""Telemetry of a closed-loop run: recorded in memory by the runner, written once to HDF5 (h5py).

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
                camera pose of the frame), ``psr``, ``state`` (index into ``track_states``),
                ``height_m`` (camera above the ground below), ``footprint_m`` (m per px at that height),
                ``error_m`` (pixel error x footprint)
``/moc_frames`` per MOC frame: ``t_ns``, ``scheduled``, ``fixes``, ``locked``, ``height_m``
``/frames``     camera frames sent to the MOC: ``t_ns``, ``frame_id``, ``r_CN_N``, ``R_NC`` (n, 3, 3),
                ``thumb_index`` (-1 or the row in ``thumbnails``), ``thumbnails`` (m, 128, 128) uint8
``/events``     EDL events: ``name`` (bytes), ``t_ns``, ``altitude_m``, ``mach``
root attrs      ``scenario``, ``seed``, ``nav_sensors``, ``target_N``, ``scenario_json`` and JSON counters
                (``nav_counters``, ``moc_counters``, ``gnc_stats``, ``faults``, ``guidance``, ``touchdown``,
                ``landmarks``: id and r_LN_N per link landmark index)

Deterministic bytes: datasets are created with ``track_times=False`` in a fixed order, groups with time
tracking off, no wall-clock value is stored, attributes in sorted order; the same run gives the same
file (``sha256`` returned by :meth:`TelemetryWriter.write`). :func:`read_telemetry` reads it back.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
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
    """Collects a run's telemetry rows (see the module docstring); :meth:`write` makes the HDF5 file."""

    def __init__(self, scenario, nav_sensors: str, target_N) -> None:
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
            idx = len(self.thumbs)
            self.thumbs.append(thumbnail(img))
        self._add(
            "frames",
            t_ns=int(t_ns),
            frame_id=int(frame_id),
            r_CN_N=np.asarray(truth.r_CN_N, dtype=np.float64),
            R_NC=np.asarray(truth.R_NC, dtype=np.float64),
            thumb_index=idx,
        )

    def moc_frame(self, t_ns: int, result, scheduled: int, frames_truth: dict) -> None:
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
        )
        for f in result.fixes:
            if truth is not None:
                uv = truth.project(np.asarray(f.r_LN_N, dtype=np.float64)[None])[0]
                fp = float(truth.footprint_m)
            else:
                uv, fp = np.array([np.nan, np.nan]), float("nan")
            err_px = float(np.hypot(f.u - uv[0], f.v - uv[1]))
            self._add(
                "moc_fixes",
                t_ns=int(t_ns),
                landmark=str(f.landmark_id).encode(),
                u_px=float(f.u),
                v_px=float(f.v),
                u_true_px=float(uv[0]),
                v_true_px=float(uv[1]),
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

    def finish(self, **blocks) -> None:
        """Run-level counters (JSON-safe dicts) stored as root attributes."""
        for k, v in blocks.items():
            self.attrs[k] = json.dumps(_jsonable(v), sort_keys=True)

    # ------------------------------------------------------------------------------------ file
    def write(self, path: str | Path) -> str:
        """Write the HDF5 file (replacing ``path``); returns its SHA-256 (hex)."""
        import h5py

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.exists():
            path.unlink()
        with h5py.File(path, "w", libver=("earliest", "v110"), track_order=False) as f:
            for k in sorted(self.attrs):
                v = self.attrs[k]
                f.attrs[k] = json.dumps(v) if isinstance(v, list | dict) else v
            for gname in sorted(set(self.rows) | {"frames"}):
                g = _group(f, gname)
                cols = self.rows.get(gname, {})
                for cname in sorted(cols):
                    data = _column(cols[cname])
                    g.create_dataset(cname, data=data, track_times=False)
                if gname == "frames":
                    th = (
                        np.stack(self.thumbs)
                        if self.thumbs
                        else np.zeros((0, THUMB_PX, THUMB_PX), dtype=np.uint8)
                    )
                    g.create_dataset(
                        "thumbnails",
                        data=th,
                        track_times=False,
                        compression="gzip" if len(th) else None,
                        shuffle=False,
                    )
        return file_sha256(path)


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


def read_telemetry(path: str | Path) -> Telemetry:
    """Read a file written by :class:`TelemetryWriter` (MocSimError if it is not one)."""
    import h5py

    path = Path(path)
    if not path.is_file():
        raise MocSimError(f"telemetry {path}: no such file (run `moc-sim run --out DIR` to make one)")
    try:
        with h5py.File(path, "r") as f:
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
            groups = {g: {c: f[g][c][()] for c in f[g]} for g in f}
    except OSError as exc:
        raise MocSimError(f"telemetry {path}: unreadable HDF5 ({exc})") from exc
    return Telemetry(path, attrs, groups)


__all__ = ["PHASES", "SOURCES", "Telemetry", "TelemetryWriter", "file_sha256", "read_telemetry", "thumbnail"]
