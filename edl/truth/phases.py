"""EDL event sequencer and the truth-side descent controller.

:class:`EdlSequencer` watches the simulated state after every physics step and fires the events of an
MSL / Mars 2020-like descent (all thresholds from the scenario's ``[phases]`` section):

=================  ============================================================================  ===========
phase              ends when (event)                                                              MSL anchor
=================  ============================================================================  ===========
ENTRY              Mach <= deploy_mach and altitude <= deploy_max_altitude_m  -> parachute_deploy  ~10 km, M 1.7
PARACHUTE          >= heatshield_delay_s after deploy and Mach <= heatshield_max_mach -> heatshield   ~20 s later
HEATSHIELD_OFF     altitude <= backshell_altitude_m  -> backshell_separation                       ~2 km
FREE_FALL          powered_descent_delay_s after separation  -> powered_descent (engines on)         ~1 s
POWERED_DESCENT    a footpad touches the terrain  -> touchdown (engines off)
TOUCHDOWN          (final)
=================  ============================================================================  ===========

Mach is the wind-relative speed over the speed of sound; altitude is above the terrain under the lander
(truth). A prescribed (mocap) scenario has a single phase PRESCRIBED that ends (END) when its profile does.

:class:`TruthDescentController` flies powered descent on *truth* state. It stands in for the flight
software's guidance (``guidance/``, CasADi) so the world can be tested and viewed on its own; it is not a
navigation-in-the-loop controller. Law (SI):

- reference descent speed ``v_ref(h) = min(v_max, sqrt(v_td^2 + 2 a_ref max(h - h_c, 0)))`` with
  ``h`` the footpad height above ground, ``a_ref = 0.5 * (T_max / m - g)`` (half the available braking
  deceleration), ``h_c = 2 * v_td * time_constant_s / 8`` a short constant-speed final segment;
- commanded acceleration ``a = [k_h (u_e - v_e), k_h (u_n - v_n), g + k_v (-v_ref - v_u) + a_ff]`` with
  ``k_h = 0.3 / s`` (horizontal velocity loop) and the horizontal velocity reference ``u = (k_h / 4) e``
  capped at 5 m/s, ``e`` = the target ``[guidance] target_east_m / target_north_m`` minus the position
  (critically damped steering onto the target near it, a bounded drift towards it from far away; so the
  nominal trajectory the filter bank is planned on ends over the target, like the guided flight),
  ``k_v = velocity_gain_per_s``, feed-forward ``a_ff`` =
  the reference's own deceleration ``a_ref`` above ``h_c``; its direction is limited to 20 deg from vertical;
- thrust magnitude ``T = m (a . z_B)`` split equally over the 8 engines, plus a differential part for the
  attitude torque ``tau = I (w_n^2 e - 2 zeta w_n omega_B)`` (x, y only; e = z_B x a_hat in B), allocated by
  least squares on the engine lever arms; throttles clipped to [0, 1].
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

from edl.config.scenario import PhasesConfig
from edl.errors import WorldError
from edl.truth.world import FOOTPAD_DEPTH_M, N_ENGINES, World


class Phase(enum.Enum):
    ENTRY = "entry"
    PARACHUTE = "parachute"
    HEATSHIELD_OFF = "heatshield_off"
    FREE_FALL = "free_fall"
    POWERED_DESCENT = "powered_descent"
    TOUCHDOWN = "touchdown"
    PRESCRIBED = "prescribed"
    END = "end"


@dataclass(frozen=True)
class Event:
    """One EDL event with the truth state when it fired (SI; altitude above ground)."""

    name: str
    time_ns: int
    altitude_m: float
    mach: float
    velocity_N: tuple[float, float, float]

    @property
    def time_s(self) -> float:
        return self.time_ns * 1e-9


@dataclass
class EdlSequencer:
    """Fires the EDL events on the world's truth state (see module docstring)."""

    world: World
    config: PhasesConfig
    phase: Phase = field(init=False)
    events: list[Event] = field(default_factory=list, init=False)
    touchdown_velocity_N: np.ndarray | None = field(default=None, init=False)

    def __post_init__(self) -> None:
        self.phase = Phase.PRESCRIBED if self.world.prescribed is not None else Phase.ENTRY
        self._t_event_ns = 0
        if self.phase is Phase.ENTRY and self.world.deploy_time_ns is not None:
            self._fire(
                "parachute_deploy", Phase.PARACHUTE
            )  # [trajectory] canopy_open: under the canopy at t = 0

    def _fire(self, name: str, phase: Phase) -> Event:
        w = self.world
        ev = Event(name, w.time_ns, w.altitude, w.mach, tuple(float(x) for x in w.v_BN_N))
        self.events.append(ev)
        self.phase = phase
        self._t_event_ns = w.time_ns
        return ev

    def event(self, name: str) -> Event | None:
        return next((e for e in self.events if e.name == name), None)

    @property
    def done(self) -> bool:
        return self.phase in (Phase.TOUCHDOWN, Phase.END)

    def update(self) -> Event | None:
        """Check the triggers of the current phase; perform and return the event that fired, if any."""
        w, c = self.world, self.config
        p = self.phase
        if p is Phase.PRESCRIBED:
            if w.time_s >= w.prescribed.duration_s:
                return self._fire("end_of_profile", Phase.END)
            return None
        if p is Phase.ENTRY:
            if w.mach <= c.deploy_mach and w.altitude <= c.deploy_max_altitude_m:
                w.deploy_parachute()
                return self._fire("parachute_deploy", Phase.PARACHUTE)
        elif p is Phase.PARACHUTE:
            if (
                w.time_ns - self._t_event_ns
            ) * 1e-9 >= c.heatshield_delay_s and w.mach <= c.heatshield_max_mach:
                w.separate_heatshield()
                return self._fire("heatshield_separation", Phase.HEATSHIELD_OFF)
        elif p is Phase.HEATSHIELD_OFF:
            if w.altitude <= c.backshell_altitude_m:
                w.separate_backshell()
                return self._fire("backshell_separation", Phase.FREE_FALL)
        elif p is Phase.FREE_FALL:
            if (w.time_ns - self._t_event_ns) * 1e-9 >= c.powered_descent_delay_s:
                return self._fire("powered_descent", Phase.POWERED_DESCENT)
        elif p is Phase.POWERED_DESCENT and w.ground_contact():
            # Velocity at first contact (the step that produced the contact has not yet been decelerated
            # by it beyond one step's worth of contact force).
            self.touchdown_velocity_N = w.v_BN_N
            w.set_thrust(0.0)
            return self._fire("touchdown", Phase.TOUCHDOWN)
        return None


class TruthDescentController:
    """Powered-descent controller on truth state (see module docstring for the law)."""

    K_HORIZONTAL = 0.3
    MAX_STEER_MPS = 5.0
    MAX_TILT_RAD = math.radians(20.0)

    def __init__(self, world: World, config: PhasesConfig) -> None:
        self.world = world
        cfg = config.truth_descent
        self.cfg = cfg
        self.mass = world.mass_kg["vehicle"]
        t_max = N_ENGINES * world.scenario.vehicle.engine_max_thrust_n
        self.t_max_total = t_max
        g = world.gravity
        if t_max / self.mass <= g:
            raise WorldError(
                f"TruthDescentController: thrust-to-weight {t_max / (self.mass * g):.2f} <= 1 "
                f"([vehicle] engine_max_thrust_n x {N_ENGINES} vs lander_mass_kg); the lander cannot brake"
            )
        self.a_ref = 0.5 * (t_max / self.mass - g)
        self.h_c = 2.0 * cfg.touchdown_speed_mps * cfg.time_constant_s / 8.0
        pos = world.engine_pos_B
        self._x, self._y = pos[:, 0], pos[:, 1]
        self._sx, self._sy = float(self._x @ self._x), float(self._y @ self._y)
        self.inertia = world.lander_inertia_B
        gd = world.scenario.guidance or {}
        self.target_xy = np.array([float(gd.get("target_east_m", 0.0)), float(gd.get("target_north_m", 0.0))])

    def v_ref(self, h: float) -> float:
        """Reference descent speed (positive down) at footpad height h above ground, m/s."""
        c = self.cfg
        return min(
            c.max_descent_speed_mps,
            math.sqrt(c.touchdown_speed_mps**2 + 2 * self.a_ref * max(h - self.h_c, 0.0)),
        )

    def command(self) -> np.ndarray:
        """Throttles (8,) in [0, 1] for the current truth state."""
        w, c = self.world, self.cfg
        g = w.gravity
        h = w.altitude - FOOTPAD_DEPTH_M
        v = w.v_BN_N
        r = w.r_BN_N
        u_ref = 0.25 * self.K_HORIZONTAL * (self.target_xy - r[:2])
        n_u = float(np.hypot(u_ref[0], u_ref[1]))
        if n_u > self.MAX_STEER_MPS:
            u_ref *= self.MAX_STEER_MPS / n_u
        vref = self.v_ref(h)
        a_ff = self.a_ref if (h > self.h_c and vref < c.max_descent_speed_mps) else 0.0
        a = np.array(
            [
                self.K_HORIZONTAL * (u_ref[0] - v[0]),
                self.K_HORIZONTAL * (u_ref[1] - v[1]),
                g + c.velocity_gain_per_s * (-vref - v[2]) + a_ff,
            ]
        )
        a[2] = max(a[2], 0.1 * g)
        horiz = math.hypot(a[0], a[1])
        max_h = a[2] * math.tan(self.MAX_TILT_RAD)
        if horiz > max_h:
            a[:2] *= max_h / horiz
        r_nb = w.R_NB
        z_b = r_nb[:, 2]
        a_hat = a / np.linalg.norm(a)
        thrust = min(self.mass * float(a @ z_b), self.t_max_total)
        thrust = max(thrust, 0.0)
        e_b = r_nb.T @ np.cross(z_b, a_hat)
        wn, zeta = c.attitude_bandwidth_radps, c.attitude_damping
        om = w.omega_BN_B
        tau = self.inertia * (wn**2 * e_b - 2 * zeta * wn * om)
        f = thrust / N_ENGINES + tau[0] * self._y / self._sy - tau[1] * self._x / self._sx
        return np.clip(f / w.scenario.vehicle.engine_max_thrust_n, 0.0, 1.0)


@dataclass
class FlightLog:
    """Decimated truth time series of a flight (SI): t_s, altitude_m, r_N (k,3), v_N (k,3), mach, phase."""

    t_s: list[float] = field(default_factory=list)
    altitude_m: list[float] = field(default_factory=list)
    r_N: list[np.ndarray] = field(default_factory=list)
    v_N: list[np.ndarray] = field(default_factory=list)
    mach: list[float] = field(default_factory=list)
    phase: list[str] = field(default_factory=list)


def advance(
    world: World,
    sequencer: EdlSequencer,
    controller: TruthDescentController | None,
    n_steps: int,
) -> int:
    """Take up to ``n_steps`` physics steps (fewer if the sequencer finishes); returns the steps taken.

    The controller, if given, commands the engines on every guidance tick (``[sim] guidance_rate_hz``,
    aligned to the integer-ns clock) during POWERED_DESCENT.
    """
    sim = world.scenario.sim
    every = sim.steps_per_tick("guidance_rate_hz")
    for i in range(n_steps):
        if sequencer.done:
            return i
        if (
            controller is not None
            and sequencer.phase is Phase.POWERED_DESCENT
            and (world.time_ns // sim.physics_step_ns) % every == 0
        ):
            world.set_thrust(controller.command())
        world.step()
        sequencer.update()
    return n_steps


def fly(
    world: World,
    sequencer: EdlSequencer,
    controller: TruthDescentController | None = None,
    *,
    max_time_s: float | None = None,
    log_every_s: float = 0.5,
) -> FlightLog:
    """Run the world until the sequencer is done (touchdown / end of profile) or ``max_time_s`` (default
    ``[sim] duration_s``), with :func:`advance`. Returns a log decimated to ``log_every_s``."""
    sim = world.scenario.sim
    limit_ns = round((max_time_s if max_time_s is not None else sim.duration_s) * 1e9)
    chunk = max(1, round(log_every_s * 1e9 / sim.physics_step_ns))
    log = FlightLog()
    while world.time_ns < limit_ns and not sequencer.done:
        n = min(chunk, -(-(limit_ns - world.time_ns) // sim.physics_step_ns))
        advance(world, sequencer, controller, n)
        log.t_s.append(world.time_s)
        log.altitude_m.append(world.altitude)
        log.r_N.append(world.r_BN_N)
        log.v_N.append(world.v_BN_N)
        log.mach.append(world.mach if world.prescribed is None else math.nan)
        log.phase.append(sequencer.phase.value)
    return log
