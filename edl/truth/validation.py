"""The EDL world's flight against MSL's reconstructed EDL: timeline and attitude per phase (docs/world.md).

:func:`attitude_timeline` flies a scenario's truth loop (``edl.truth.phases``: World + EdlSequencer +
TruthDescentController, no camera, no MOC) and samples every ``sample_s`` the total angle of attack (the
lander's -z_B against its air-relative velocity), the transverse body rate |(omega_x, omega_y)|, the axial
(spin) rates of the lander and of the canopy. It returns the events (time, altitude, Mach, speed) and, per
phase, the maximum and 95th percentile of the angle and the rate, the rate oscillation's period (the
dominant frequency of omega_x, zero-mean, over the phase; nan under two cycles) and the mean spin. ``benchmarks/world_validation.py``
prints it as the table of docs/world.md; ``tests/edl/truth/test_aero.py`` asserts issue 21's bars on it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from edl.config.scenario import Scenario
from edl.truth.phases import EdlSequencer, Phase, TruthDescentController, advance
from edl.truth.world import World

PHASES = ("entry", "parachute", "heatshield_off", "free_fall", "powered_descent")


@dataclass
class PhaseStats:
    """Attitude statistics of one phase (deg, deg/s, s)."""

    duration_s: float
    aoa_max_deg: float
    aoa_p95_deg: float
    rate_max_dps: float
    rate_p95_dps: float
    rate_period_s: float
    spin_mean_dps: float
    canopy_spin_mean_dps: float


@dataclass
class Timeline:
    """Events (name -> (t_s, altitude_m, mach, speed_mps)) and per-phase :class:`PhaseStats`."""

    events: dict[str, tuple[float, float, float, float]] = field(default_factory=dict)
    phases: dict[str, PhaseStats] = field(default_factory=dict)
    samples: dict[str, np.ndarray] = field(default_factory=dict)
    """Per phase, rows (t_s, aoa_deg, rate_dps, spin_dps, omega_x_dps)."""


def _dominant_period(t: np.ndarray, x: np.ndarray) -> float:
    """Period of the strongest non-zero frequency of ``x`` (uniform samples ``t``), s; nan if too short."""
    if len(x) < 16:
        return math.nan
    dt = float(t[1] - t[0])
    spec = np.abs(np.fft.rfft((x - x.mean()) * np.hanning(len(x))))
    freqs = np.fft.rfftfreq(len(x), dt)
    k = 1 + int(np.argmax(spec[1:]))
    period = 1.0 / float(freqs[k])
    # fewer than two cycles in the window: the peak is the window's length, not an oscillation
    return period if period <= 0.5 * float(t[-1] - t[0]) else math.nan


def _canopy_spin_dps(world: World) -> float:
    if "parachute" not in world.aero or world.deploy_time_ns is None:
        return math.nan
    da = world.aero["parachute"][2]
    return math.degrees(float(world.data.qvel[da + 5]))


def attitude_timeline(
    scenario: Scenario, *, sample_s: float = 0.02, max_time_s: float | None = None
) -> Timeline:
    """Fly ``scenario`` on truth to touchdown (or ``max_time_s``) and summarise its attitude (module doc)."""
    world = World(scenario)
    seq = EdlSequencer(world, scenario.phases)
    ctrl = TruthDescentController(world, scenario.phases)
    sim = scenario.sim
    every = max(1, round(sample_s * 1e9 / sim.physics_step_ns))
    limit_s = max_time_s if max_time_s is not None else sim.duration_s
    rows: dict[str, list] = {p: [] for p in PHASES}
    while world.time_s < limit_s and not seq.done:
        advance(world, seq, ctrl, every)
        if seq.phase.value not in rows:
            continue
        w = world.omega_BN_B
        rows[seq.phase.value].append(
            (
                world.time_s,
                world.angle_of_attack_deg,
                math.degrees(math.hypot(float(w[0]), float(w[1]))),
                math.degrees(float(w[2])),
                math.degrees(float(w[0])),
                _canopy_spin_dps(world),
            )
        )
    out = Timeline()
    for ev in seq.events:
        out.events[ev.name] = (ev.time_s, ev.altitude_m, ev.mach, float(np.linalg.norm(ev.velocity_N)))
    if seq.phase is Phase.TOUCHDOWN and seq.touchdown_velocity_N is not None:
        t = out.events["touchdown"]
        out.events["touchdown"] = (t[0], t[1], t[2], float(np.linalg.norm(seq.touchdown_velocity_N)))
    for name, r in rows.items():
        if len(r) < 2:
            continue
        a = np.array(r)
        canopy = a[:, 5][np.isfinite(a[:, 5])]
        out.samples[name] = a[:, :5]
        out.phases[name] = PhaseStats(
            duration_s=float(a[-1, 0] - a[0, 0]),
            aoa_max_deg=float(a[:, 1].max()),
            aoa_p95_deg=float(np.percentile(a[:, 1], 95)),
            rate_max_dps=float(a[:, 2].max()),
            rate_p95_dps=float(np.percentile(a[:, 2], 95)),
            rate_period_s=_dominant_period(a[:, 0], a[:, 4]),
            spin_mean_dps=float(a[:, 3].mean()),
            canopy_spin_mean_dps=float(canopy.mean()) if len(canopy) else math.nan,
        )
    return out
