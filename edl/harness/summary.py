"""The outcome of one closed-loop run (:class:`RunSummary`)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

LOCK_MIN_HEIGHT_M = 20.0
"""The lowest camera height over the ground at which MOC frames count as covered, m (the banks' lowest
altitude, ``[bank] min_altitude_m``'s default)."""


def covered_frames(scheduled, height_m, min_height_m: float = LOCK_MIN_HEIGHT_M) -> np.ndarray:
    """Which MOC frames are *covered* (bool per frame, in time order): every frame from the first one with a
    scheduled filter (the first visibility of a planned landmark) while the camera is at least
    ``min_height_m`` above the ground. "MOC lock" everywhere (run summary, ``tracking.md``, docs) is the
    fraction of covered frames with a fix in LOCK."""
    sched = np.asarray(scheduled)
    h = np.asarray(height_m, dtype=np.float64)
    first = int(np.argmax(sched > 0)) if (sched > 0).any() else len(sched)
    return (np.arange(len(sched)) >= first) & (h >= min_height_m)


@dataclass(frozen=True)
class RunSummary:
    """Outcome of one run (SI). ``to_dict()`` is JSON-safe (NaN -> None).

    landing_error_m: horizontal distance touchdown -> target (or final position -> target if not landed).
    touchdown_speed_mps: vertical speed at first footpad contact (NaN if not landed).
    fuel_kg: propellant of the thrust produced (module docstring). lock_fraction: the MOC lock, covered
    frames (:func:`covered_frames`) with a fix in LOCK / covered frames (0 without the MOC);
    covered_frames: their number.
    fixes_received: MOC fixes accepted by the link adapter; fixes_used: accepted by the nav filter;
    fixes_rejected: received - used (not valid in the MOC's judgement, gated, stale or outside the image).
    nav_error_final_m: |estimate - truth| position at the end. sim_s: simulated seconds; wall_s: wall time.
    consistency: ``edl.harness.consistency.ConsistencyResult.to_dict()`` (NEES and normalised errors after
    acquisition, first acquisition height, nav error at 1 km / 100 m / powered descent); None if not taken
    (a truth-navigation run). guided: False for a prescribed profile (guidance off; "landing error" is then
    the final position's horizontal distance to the target, not a guidance result).
    transport: where the MOC ran and the link it used (``[link] interface``, channel, port, ``moc``; a node
    process's video link: frames, bytes, transfer time p50 / p99 / max in ms on the host's wall clock, and
    the lock-step waits), None for the in-process virtual bus. Wall-clock figures: not in the telemetry.
    map_tie: with map-tie states in the navigation (``[nav] map_tie_sigma_m``; an orbital map), its final
    estimate and 1-σ (``estimate_m``, ``sigma_m`` east/north, ``rotation_deg``, ``rotation_sigma_deg``) beside
    the map's actual tie (``actual_m``, ``actual_rotation_deg``: ``[map]``, unknown to the flight software);
    None otherwise. Also the telemetry's ``map_tie`` root attribute.
    """

    scenario: str
    seed: int
    nav_sensors: str
    landed: bool
    landing_error_m: float
    touchdown_speed_mps: float
    fuel_kg: float
    lock_fraction: float
    fixes_received: int
    fixes_used: int
    fixes_rejected: int
    nav_error_final_m: float
    sim_s: float
    wall_s: float
    telemetry_sha256: str | None
    covered_frames: int = 0
    consistency: dict | None = None
    guided: bool = True
    transport: dict | None = None
    map_tie: dict | None = None

    def to_dict(self) -> dict:
        out = asdict(self)
        for k, v in out.items():
            if isinstance(v, float) and not math.isfinite(v):
                out[k] = None
        return out

    def format(self) -> str:
        """Human-readable summary lines."""
        if not self.guided:
            land = (
                f"prescribed motion, guidance off (final position {self.landing_error_m:.1f} m from the target "
                "by the profile, not by guidance)"
            )
        elif self.landed:
            land = f"landed {self.landing_error_m:.2f} m from the target, touchdown {self.touchdown_speed_mps:.2f} m/s"
        else:
            land = f"NOT landed (final position {self.landing_error_m:.1f} m from the target)"
        lines = [
            f"{self.scenario} seed {self.seed} sensors {self.nav_sensors}: {land}",
            f"  fuel {self.fuel_kg:.1f} kg, MOC lock {100 * self.lock_fraction:.1f} % of {self.covered_frames} "
            f"covered frames, fixes "
            f"received {self.fixes_received}, used {self.fixes_used}, rejected {self.fixes_rejected}",
            f"  final nav error {self.nav_error_final_m:.2f} m; {self.sim_s:.1f} s simulated in "
            f"{self.wall_s:.1f} s wall ({self.sim_s / max(self.wall_s, 1e-9):.2f}x real time)",
        ]
        c = self.consistency
        if c:
            lines.append("  " + format_consistency(c, moc="moc" in self.nav_sensors))
        if self.map_tie:
            lines.append("  " + format_map_tie(self.map_tie))
        if self.transport:
            lines.append("  " + format_transport(self.transport))
        return "\n".join(lines)


def format_map_tie(t: dict) -> str:
    """One line on :attr:`RunSummary.map_tie`."""
    (e, n), (se, sn), (ae, an) = t["estimate_m"], t["sigma_m"], t["actual_m"]
    line = (
        f"map tie: nav estimate ({e:+.2f}, {n:+.2f}) m +- ({se:.2f}, {sn:.2f}) m east/north, the map's actual "
        f"tie ({ae:+.2f}, {an:+.2f}) m"
    )
    if t.get("rotation_sigma_deg"):
        line += (
            f"; rotation {t['rotation_deg']:+.4f} +- {t['rotation_sigma_deg']:.4f} deg, actual "
            f"{t['actual_rotation_deg']:+.4f} deg"
        )
    return line + " (the fixes alone cannot see it: it stays in the position sigma)"


def format_transport(t: dict) -> str:
    """One line on :attr:`RunSummary.transport`."""
    where = {
        "inprocess": "in process",
        "spawn": "in a spawned moc-node",
        "external": "in an external moc-node",
    }
    head = f"MOC {where.get(t.get('moc'), t.get('moc'))} over {t.get('interface')} {t.get('channel')}:{t.get('port')}"
    v = t.get("video")
    if v:
        head += (
            f"; video link {v['frames_received']} frames, {v['bytes_received'] / 1e6:.1f} MB, transfer "
            f"p50 {v['transfer_ms_p50']:.2f} / p99 {v['transfer_ms_p99']:.2f} / max {v['transfer_ms_max']:.2f} ms"
        )
    if t.get("frames_dropped"):
        head += f"; {t['frames_dropped']} frames dropped by the node (overwritten before processing)"
    p = t.get("pacing")
    if p and p.get("steps"):
        head += (
            f"\n  real time x{t.get('realtime_factor', 1.0):g}: {p['deadline_misses']} of {p['steps']} link ticks "
            f"late by more than {p['deadline_ms']:.1f} ms (lateness p50 {p['lateness_ms_p50']:.1f} / p99 "
            f"{p['lateness_ms_p99']:.1f} / max {p['lateness_ms_max']:.1f} ms)"
        )
    lat = t.get("latency")
    if lat and lat.get("fixes"):
        bins = lat["histogram_bins_ms"]
        hist = ", ".join(
            f"{lo:g}-{'' if hi is None else f'{hi:g}'}: {n}"
            for lo, hi, n in zip(bins[:-1], bins[1:], lat["histogram"], strict=True)
            if n
        )
        head += (
            f"\n  exposure -> fix use latency over {lat['fixes']} fixes: p50 {lat['p50_ms']:.1f} / p90 "
            f"{lat['p90_ms']:.1f} / p99 {lat['p99_ms']:.1f} / max {lat['max_ms']:.1f} ms (simulated); "
            f"histogram ms {hist}; {t.get('fixes_stale', 0)} fixes arrived older than [link] max_fix_age_ms"
        )
    w = t.get("wire")
    if w:
        head += f"; CAN {w['sent']} frames sent, {w['received']} received, own loop-back dropped {w['own_dropped']}"
    return head


def _m(x) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{x:.1f} m"


def format_consistency(c: dict, moc: bool = True) -> str:
    """One line on a ``ConsistencyResult.to_dict()``: the first acquisition (MOC runs), the errors on the way
    down and the NEES after acquisition."""
    if not moc:
        acq = "no MOC"
    elif c.get("first_fix_height_m") is None:
        acq = "no landmark fix accepted"
    else:
        acq = f"first fix at {c['first_fix_height_m']:.0f} m"

    head = (
        f"nav: {acq}; error at powered descent {_m(c.get('nav_error_pdi_m'))}, 1 km {_m(c.get('nav_error_1km_m'))}, "
        f"100 m {_m(c.get('nav_error_100m_m'))}"
    )
    if not c.get("samples"):
        return head + "; no consistency window"
    w3 = "/".join(f"{100 * x:.1f}" for x in c["within_3sigma"])
    return (
        f"{head}; NEES in 95 % bounds {100 * c['nees_in_bounds']:.1f} % (above {100 * c['nees_above']:.1f} %, "
        f"median {c['nees_median']:.2f} vs 2.37), |e/σ| <= 3 E/N/U {w3} % of {c['samples']} ticks"
    )
