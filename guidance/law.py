"""Powered-descent divert guidance: fuel-optimal 3-DOF landing in the spirit of G-FOLD, solved as MPC.

Problem (Açıkmeşe & Ploen 2007, *Convex programming approach to powered descent guidance for Mars
landing*, JGCD 30(5); Blackmore, Açıkmeşe & Scharf 2010 for the pointing constraint). Point mass in the
site frame N (flat Mars, uniform gravity ``g``), thrust ``T`` (N), mass ``m`` (kg):

    r' = v,   v' = T/m + g,   m' = -|T| / (Isp g0)
    minimise  m(0) - m(tf)                       (fuel)
    subject to  rho1 <= |T| <= rho2              (throttle bounds: the non-convex lower bound)
                n·T >= |T| cos(theta_max)        (thrust pointing/tilt, n = site up)
                (r - r_t)_z >= tan(gamma) |(r - r_t)_xy|   (glide slope, gamma above the target horizon)
                r(tf) = r_t,  v(tf) = 0,  m(tf) >= m_dry,  tf in [tf_min, tf_max] (free final time)

Lossless convexification variables: ``u = T/m`` (m/s^2), ``sigma >= |u|`` (the slack the paper proves tight
at the optimum), ``z = ln m`` so that ``z' = -sigma / (Isp g0)``. ``u`` and ``sigma`` are held constant on
each of ``N`` intervals of length ``tf/N``; with a constant ``u`` the position/velocity transition is exact,
and with a constant ``sigma`` the log-mass falls linearly (exact). Thrust bounds are imposed at both ends
of each interval (``rho1 e^-z_{k+1} <= sigma_k <= rho2 e^-z_k``), so the thrust ``m(t) sigma_k`` stays in
bounds throughout. The final time is a decision variable, so the problem is a (small, smooth) NLP solved
with Ipopt. Variables are scaled (length ``L``, acceleration ``|g|``, time ``sqrt(L/|g|)``) as the stack
notes require. The symbolic problem and ``nlpsol`` are built once in ``__init__``; each MPC step only calls
the solver, warm-started from the previous plan shifted to the current time.

MPC (:meth:`PoweredDescentGuidance.step`): re-solve from the navigation estimate every
``solve_period_ns`` until the time-to-go drops below ``freeze_tgo_s`` (then the last plan is flown to
touchdown; re-solving a vanishing horizon is ill-conditioned). Between solves the command is the plan's
acceleration times the current mass, plus a plan-tracking correction: the ZEM/ZEV law applied to the
deviation from the planned state, ``-6 dr / tau^2 - 4 dv / tau`` with ``tau = max(t_go, tracking floor)``
(zero right after a solve, it nulls disturbances accrued since, and in the frozen terminal phase). A failed solve (:class:`GuidanceSolveError`, Ipopt status checked and
the solution's constraint residual verified) is counted by reason and falls back to the previous plan
shifted to the current time, or, if none, to the closed-form ZEM/ZEV law (Guo, Hawkins & Wie 2013,
*Applications of generalized zero-effort-miss/zero-effort-velocity feedback guidance algorithm*, JGCD 36(3)):
``a = 6 ZEM / t_go^2 - 2 ZEV / t_go`` with ``ZEM = r_t - (r + v t_go + g t_go^2 / 2)``,
``ZEV = -(v + g t_go)``, and ``t_go`` the shortest time whose open-loop profile stays under 80 % of the
maximum thrust; the command is then clipped to the thrust and tilt bounds.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from guidance._checks import as_time_ns, as_vector, in_range, positive, readonly
from guidance.errors import GuidanceInputError, GuidanceSolveError
from guidance.nav import MARS_GRAVITY_N
from guidance.rotation import quat_exp

STANDARD_GRAVITY = 9.80665
"""g0 for the specific impulse (m/s^2)."""

_NS = 1e-9
_OK_STATUS = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


@dataclass(frozen=True, eq=False)
class GuidanceConfig:
    """Powered-descent guidance configuration (SI units; validated once).

    m_wet_kg / m_dry_kg: initial (maximum) and dry mass (kg), ``0 < m_dry < m_wet``.
    thrust_min_N / thrust_max_N: throttle bounds rho1 < rho2 on the net thrust magnitude (N), rho1 > 0.
    isp_s: specific impulse (s); g0 = 9.80665 m/s^2.
    gravity_N: gravity in the site frame (m/s^2), default ``(0, 0, -3.711)``.
    glide_slope_deg: minimum elevation of the vehicle above the target's horizon, in [0, 89] deg.
    tilt_max_deg: maximum angle between thrust and the site vertical, in (0, 90] deg.
    n_intervals: number of constant-acceleration intervals N (>= 5).
    tf_min_s / tf_max_s: bounds on the free time of flight (s).
    solve_period_ns: MPC re-solve period (ns). freeze_tgo_s: stop re-solving below this time-to-go (s).
    length_scale_m: length unit of the scaled problem (m).
    tracking_tgo_floor_s: floor on the time-to-go in the plan-tracking feedback gains (s); 0 disables the
    feedback (pure open-loop plan between solves).
    ipopt_max_iter / ipopt_tol: Ipopt iteration limit and tolerance. constraint_tol: accepted residual of the
    returned solution in scaled units (checked independently of Ipopt's status).
    terminal_height_m: height above the target of the powered-descent aim point (m; default 20); 0 aims at
    the target itself and hovers after the planned touchdown. When > 0 the fuel-optimal plan ends at rest
    ``terminal_height_m`` above the target and a **terminal descent** follows (as MSL's last ~20 m): a
    velocity-hold law ``a = −g + k (v_ref − v)`` with ``v_ref = (0, 0, −terminal_rate_mps)`` down to contact
    (``source="terminal"``). The touchdown speed then no longer depends on the navigation's altitude error
    (as long as that error is below the terminal height): the vehicle meets the ground at the terminal rate.
    terminal_rate_mps: terminal descent rate (m/s, > 0). terminal_gain_per_s: velocity-loop gain k (1/s).
    plan_thrust_fraction: the plan's upper thrust bound is ``plan_thrust_fraction * thrust_max_N`` (in (0, 1],
    and above ``thrust_min_N``); the commands (plan + tracking feedback, fallbacks, terminal descent) are
    clipped to the full ``thrust_max_N``. A fuel-optimal plan ends on a braking arc at its upper bound
    (bang-bang); planning at the engines' full thrust leaves the tracking loop nothing to correct with, and
    any deviation (winds, navigation corrections) makes every later re-solve infeasible.
    terminal_reserve_factor: the plans keep ``terminal_propellant_kg`` = this factor x the propellant of a
    hover lasting the terminal descent (``terminal_height_m / terminal_rate_mps`` s at ``m_wet_kg``); a
    fuel-optimal plan otherwise spends the tanks down to ``m_dry_kg`` at the gate and the engines flame out in
    the terminal descent.
    plan_tilt_margin_deg: the plan's tilt cone is ``tilt_max_deg - plan_tilt_margin_deg`` (>= 0, leaving a
    cone > 0); the commands are clipped to ``tilt_max_deg``. Same reason: a divert brakes on the cone's edge.
    """

    m_wet_kg: float
    m_dry_kg: float
    thrust_min_N: float
    thrust_max_N: float
    isp_s: float
    gravity_N: np.ndarray = field(default_factory=lambda: np.array(MARS_GRAVITY_N))
    glide_slope_deg: float = 5.0
    tilt_max_deg: float = 40.0
    n_intervals: int = 30
    tf_min_s: float = 1.0
    tf_max_s: float = 150.0
    solve_period_ns: int = 1_000_000_000
    freeze_tgo_s: float = 3.0
    length_scale_m: float = 1000.0
    tracking_tgo_floor_s: float = 1.0
    ipopt_max_iter: int = 300
    ipopt_tol: float = 1e-8
    constraint_tol: float = 1e-6
    terminal_height_m: float = 20.0
    terminal_rate_mps: float = 0.75
    terminal_gain_per_s: float = 1.0
    plan_thrust_fraction: float = 0.9
    plan_tilt_margin_deg: float = 0.0
    terminal_reserve_factor: float = 1.25

    def __post_init__(self) -> None:
        for name in ("m_wet_kg", "m_dry_kg", "thrust_min_N", "thrust_max_N", "isp_s", "length_scale_m"):
            object.__setattr__(self, name, positive(f"GuidanceConfig.{name}", getattr(self, name)))
        if self.m_dry_kg >= self.m_wet_kg:
            raise GuidanceInputError(
                f"GuidanceConfig.m_dry_kg ({self.m_dry_kg}) must be < m_wet_kg ({self.m_wet_kg})"
            )
        if self.thrust_min_N >= self.thrust_max_N:
            raise GuidanceInputError(
                f"GuidanceConfig.thrust_min_N ({self.thrust_min_N}) must be < thrust_max_N ({self.thrust_max_N})"
            )
        g = as_vector("GuidanceConfig.gravity_N", self.gravity_N, 3)
        if not (g[2] < 0 and np.linalg.norm(g[:2]) < 1e-9 * abs(g[2])):
            raise GuidanceInputError(
                f"GuidanceConfig.gravity_N must point straight down the site z axis, got {g.tolist()}"
            )
        object.__setattr__(self, "gravity_N", readonly(g))
        object.__setattr__(
            self,
            "glide_slope_deg",
            in_range("GuidanceConfig.glide_slope_deg", self.glide_slope_deg, 0.0, 89.0),
        )
        object.__setattr__(
            self,
            "tilt_max_deg",
            in_range("GuidanceConfig.tilt_max_deg", self.tilt_max_deg, 0.0, 90.0, lo_open=True),
        )
        if (
            isinstance(self.n_intervals, bool)
            or not isinstance(self.n_intervals, int)
            or not 5 <= self.n_intervals <= 400
        ):
            raise GuidanceInputError(
                f"GuidanceConfig.n_intervals must be an int in [5, 400], got {self.n_intervals!r}"
            )
        object.__setattr__(self, "tf_min_s", positive("GuidanceConfig.tf_min_s", self.tf_min_s))
        object.__setattr__(self, "tf_max_s", positive("GuidanceConfig.tf_max_s", self.tf_max_s))
        if self.tf_min_s >= self.tf_max_s:
            raise GuidanceInputError(
                f"GuidanceConfig.tf_min_s ({self.tf_min_s}) must be < tf_max_s ({self.tf_max_s})"
            )
        object.__setattr__(
            self,
            "terminal_height_m",
            positive("GuidanceConfig.terminal_height_m", self.terminal_height_m, allow_zero=True),
        )
        object.__setattr__(
            self, "terminal_rate_mps", positive("GuidanceConfig.terminal_rate_mps", self.terminal_rate_mps)
        )
        object.__setattr__(
            self,
            "terminal_gain_per_s",
            positive("GuidanceConfig.terminal_gain_per_s", self.terminal_gain_per_s),
        )
        object.__setattr__(
            self,
            "plan_thrust_fraction",
            in_range(
                "GuidanceConfig.plan_thrust_fraction", self.plan_thrust_fraction, 0.0, 1.0, lo_open=True
            ),
        )
        if self.plan_thrust_fraction * self.thrust_max_N <= self.thrust_min_N:
            raise GuidanceInputError(
                f"GuidanceConfig.plan_thrust_fraction ({self.plan_thrust_fraction}) x thrust_max_N "
                f"({self.thrust_max_N}) must exceed thrust_min_N ({self.thrust_min_N})"
            )
        object.__setattr__(
            self,
            "plan_tilt_margin_deg",
            in_range(
                "GuidanceConfig.plan_tilt_margin_deg",
                self.plan_tilt_margin_deg,
                0.0,
                self.tilt_max_deg,
                hi_open=True,
            ),
        )
        object.__setattr__(
            self,
            "terminal_reserve_factor",
            positive("GuidanceConfig.terminal_reserve_factor", self.terminal_reserve_factor, allow_zero=True),
        )
        if self.m_dry_kg + self.terminal_propellant_kg >= self.m_wet_kg:
            raise GuidanceInputError(
                f"GuidanceConfig: the terminal-descent reserve ({self.terminal_propellant_kg:.1f} kg for "
                f"{self.terminal_height_m} m at {self.terminal_rate_mps} m/s) leaves no propellant for the "
                f"powered descent (m_wet_kg - m_dry_kg = {self.m_wet_kg - self.m_dry_kg} kg)"
            )
        p = as_time_ns("GuidanceConfig.solve_period_ns", self.solve_period_ns)
        if p <= 0:
            raise GuidanceInputError(f"GuidanceConfig.solve_period_ns must be > 0, got {p}")
        object.__setattr__(self, "solve_period_ns", p)
        object.__setattr__(
            self, "freeze_tgo_s", positive("GuidanceConfig.freeze_tgo_s", self.freeze_tgo_s, allow_zero=True)
        )
        if (
            isinstance(self.ipopt_max_iter, bool)
            or not isinstance(self.ipopt_max_iter, int)
            or self.ipopt_max_iter < 1
        ):
            raise GuidanceInputError(
                f"GuidanceConfig.ipopt_max_iter must be an int >= 1, got {self.ipopt_max_iter!r}"
            )
        object.__setattr__(self, "ipopt_tol", positive("GuidanceConfig.ipopt_tol", self.ipopt_tol))
        object.__setattr__(
            self, "constraint_tol", positive("GuidanceConfig.constraint_tol", self.constraint_tol)
        )

    @property
    def exhaust_velocity(self) -> float:
        """Isp g0 (m/s)."""
        return self.isp_s * STANDARD_GRAVITY

    @property
    def terminal_propellant_kg(self) -> float:
        """Propellant the plans leave for the terminal descent (kg); 0 without one."""
        if self.terminal_height_m <= 0:
            return 0.0
        t_s = self.terminal_height_m / self.terminal_rate_mps
        g = float(-self.gravity_N[2])
        return self.terminal_reserve_factor * t_s * self.m_wet_kg * g / self.exhaust_velocity


@dataclass(frozen=True, eq=False)
class PoweredDescentPlan:
    """One solved trajectory. Node k is at ``t0_ns + k dt_s`` (k = 0..N); interval k holds ``u[k]``.

    r_N, v_N: node positions (m) and velocities (m/s) in the site frame, shape (N+1, 3).
    m_kg: node masses (N+1,). u_N: thrust acceleration per interval (m/s^2), (N, 3). sigma: |u| bound (N,).
    thrust_N: thrust at the start of each interval (N), (N, 3). solve_time_s: wall time of the solve.
    """

    t0_ns: int
    dt_s: float
    r_N: np.ndarray
    v_N: np.ndarray
    m_kg: np.ndarray
    u_N: np.ndarray
    sigma: np.ndarray
    thrust_N: np.ndarray
    iterations: int
    status: str
    solve_time_s: float

    @property
    def tf_s(self) -> float:
        """Time of flight of the plan from its start (s)."""
        return self.dt_s * len(self.u_N)

    @property
    def t_end_ns(self) -> int:
        """Planned touchdown time (ns)."""
        return self.t0_ns + round(self.tf_s * 1e9)

    @property
    def fuel_kg(self) -> float:
        """Planned propellant use (kg)."""
        return float(self.m_kg[0] - self.m_kg[-1])

    def state_at(self, t_ns: int, gravity_N: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Planned position (m) and velocity (m/s) at ``t_ns`` (exact under the held acceleration)."""
        k = self.interval_at(t_ns)
        tau = (t_ns - self.t0_ns) * _NS - k * self.dt_s
        a = self.u_N[k] + gravity_N
        return self.r_N[k] + self.v_N[k] * tau + 0.5 * a * tau * tau, self.v_N[k] + a * tau

    def interval_at(self, t_ns: int) -> int:
        """Index of the interval containing ``t_ns`` (clamped to [0, N-1])."""
        k = math.floor((t_ns - self.t0_ns) * _NS / self.dt_s)
        return min(max(k, 0), len(self.u_N) - 1)


@dataclass(frozen=True, eq=False)
class GuidanceCommand:
    """Guidance output at ``t_ns``.

    thrust_N: commanded thrust vector in the site frame (N). throttle: ``|thrust| / thrust_max_N``.
    q_BN_desired: desired attitude, scalar-first: the minimum rotation taking the body +z axis (thrust axis)
    from the site vertical onto the thrust direction (no yaw). t_go_ns: time to planned touchdown (ns).
    source: "plan" (fresh or between solves), "plan_recovery" (the minimum-landing-error plan, solved when
    the minimum-fuel problem failed), "plan_fallback" (previous plan after both solves failed),
    "zem_zev" (closed-form fallback), "touchdown" (past the planned touchdown: hover thrust) or "terminal"
    (past it, with ``terminal_height_m`` > 0: the terminal-descent velocity hold).
    """

    t_ns: int
    thrust_N: np.ndarray
    throttle: float
    q_BN_desired: np.ndarray
    t_go_ns: int
    source: str


def attitude_for_thrust(thrust_N: np.ndarray) -> np.ndarray:
    """Scalar-first ``q_BN`` whose body +z axis points along ``thrust_N`` (minimum rotation from site +z)."""
    n = float(np.linalg.norm(thrust_N))
    if n == 0.0:
        return np.array([1.0, 0.0, 0.0, 0.0])
    t = thrust_N / n
    axis = np.cross([0.0, 0.0, 1.0], t)
    s = float(np.linalg.norm(axis))
    angle = math.atan2(s, float(t[2]))
    if s < 1e-12:
        return np.array([1.0, 0.0, 0.0, 0.0]) if t[2] > 0 else np.array([0.0, 1.0, 0.0, 0.0])
    return quat_exp(axis / s * angle)


def zem_zev_acceleration(
    r_rel: np.ndarray, v: np.ndarray, g: np.ndarray, t_go: float
) -> tuple[np.ndarray, np.ndarray]:
    """Energy-optimal ZEM/ZEV thrust acceleration at the start and at the end of the remaining flight (m/s^2).

    ``r_rel = r - r_target`` (m), ``v`` (m/s), ``g`` gravity (m/s^2), ``t_go`` (s). The unconstrained
    profile is linear in time between the two values (Guo, Hawkins & Wie 2013).
    """
    zem = -(r_rel + v * t_go + 0.5 * g * t_go * t_go)
    zev = -(v + g * t_go)
    a0 = 6.0 * zem / t_go**2 - 2.0 * zev / t_go
    af = -6.0 * zem / t_go**2 + 4.0 * zev / t_go
    return a0, af


class PoweredDescentGuidance:
    """Fuel-optimal powered-descent guidance solved as MPC (see the module docstring).

    Args:
        config: :class:`GuidanceConfig`.
        target_N: landing target in the site frame (m), default the site origin.
    """

    def __init__(self, config: GuidanceConfig, target_N: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
        if not isinstance(config, GuidanceConfig):
            raise GuidanceInputError(f"config must be a GuidanceConfig, got {type(config).__name__}")
        self.config = config
        self.landing_target_N = as_vector("target_N", target_N, 3)
        # the fuel-optimal problem aims at the terminal-descent gate above the landing target
        self.target_N = readonly(self.landing_target_N + np.array([0.0, 0.0, config.terminal_height_m]))
        c = config
        self._N = c.n_intervals
        self._g = float(-c.gravity_N[2])
        self._L = c.length_scale_m
        self._A = self._g
        self._T = math.sqrt(self._L / self._A)
        self._V = self._L / self._T
        # the plans end with the terminal-descent reserve still in the tanks
        self._z_min = math.log((c.m_dry_kg + c.terminal_propellant_kg) / c.m_wet_kg)
        self._build_nlp()
        self.plan: PoweredDescentPlan | None = None
        self.solve_count = 0
        self.solve_times_s: list[float] = []
        self.fallback_count = 0
        self.fallback_reasons: dict[str, int] = {}
        self._next_solve_ns: int | None = None
        self._plan_source = "plan"
        self.recovery_count = 0
        self._zem_t_end_ns: int | None = None

    # -------------------------------------------------------------------------------- NLP (built once)
    def _build_nlp(self) -> None:
        """Build both NLPs once: the minimum-fuel landing and the minimum-landing-error recovery.

        Recovery (Blackmore, Açıkmeşe & Scharf 2010, *Minimum-landing-error powered-descent guidance for Mars
        landing using convex optimization*, JGCD 33(4)): the same dynamics and constraints with the final
        horizontal position free; minimise its distance to the target squared (plus 1e-3 x the fuel, which
        only breaks ties), glide slope measured from the final point. It is solved when the minimum-fuel
        problem fails (the target out of reach: propellant, thrust, time), so the vehicle still comes to
        rest at the gate height, as near the target as it can.
        """
        c, N = self.config, self._N
        rho1 = c.thrust_min_N / (c.m_wet_kg * self._A)
        rho2 = c.plan_thrust_fraction * c.thrust_max_N / (c.m_wet_kg * self._A)
        alpha = self._A * self._T / c.exhaust_velocity  # dz/dtau = -alpha sigma (scaled)
        cos_tilt = math.cos(math.radians(c.tilt_max_deg - c.plan_tilt_margin_deg))
        tan_gs = math.tan(math.radians(c.glide_slope_deg))
        gs = np.array([0.0, 0.0, -1.0])  # gravity in acceleration units
        r = ca.SX.sym("r", 3, N + 1)
        v = ca.SX.sym("v", 3, N + 1)
        z = ca.SX.sym("z", 1, N + 1)
        u = ca.SX.sym("u", 3, N)
        s = ca.SX.sym("s", 1, N)
        tf = ca.SX.sym("tf")
        dt = tf / N
        eq, ineq = [], []
        for k in range(N):
            a = u[:, k] + gs
            eq += [r[:, k + 1] - (r[:, k] + v[:, k] * dt + 0.5 * a * dt * dt)]
            eq += [v[:, k + 1] - (v[:, k] + a * dt)]
            eq += [z[k + 1] - (z[k] - alpha * s[k] * dt)]
            ineq += [s[k] ** 2 - ca.sumsqr(u[:, k])]  # sigma >= |u| (sigma >= 0 by bounds)
            ineq += [s[k] - rho1 * ca.exp(-z[k + 1])]  # lower thrust bound at the interval's end
            ineq += [rho2 * ca.exp(-z[k]) - s[k]]  # upper thrust bound at the interval's start
            ineq += [u[2, k] - s[k] * cos_tilt]  # pointing
        gs_fuel, gs_err = [], []
        for k in range(1, N):  # glide slope; the initial node is given, the final node is the landing point
            gs_fuel += [r[2, k] - tan_gs * ca.sqrt(r[0, k] ** 2 + r[1, k] ** 2 + 1e-10)]
            dx, dy = r[0, k] - r[0, N], r[1, k] - r[1, N]
            gs_err += [r[2, k] - r[2, N] - tan_gs * ca.sqrt(dx**2 + dy**2 + 1e-10)]
        g_eq = ca.vertcat(*eq)
        x = ca.vertcat(ca.vec(r), ca.vec(v), ca.vec(z), ca.vec(u), ca.vec(s), tf)
        self._nx = x.shape[0]
        # index helpers into x (column-major vec)
        o = 0
        self._ix_r = np.arange(o, o + 3 * (N + 1)).reshape(N + 1, 3)
        o += 3 * (N + 1)
        self._ix_v = np.arange(o, o + 3 * (N + 1)).reshape(N + 1, 3)
        o += 3 * (N + 1)
        self._ix_z = np.arange(o, o + N + 1)
        o += N + 1
        self._ix_u = np.arange(o, o + 3 * N).reshape(N, 3)
        o += 3 * N
        self._ix_s = np.arange(o, o + N)
        o += N
        self._ix_tf = o
        opts = {
            "expand": True,
            "print_time": False,
            "ipopt": {
                "print_level": 0,
                "sb": "yes",
                "max_iter": c.ipopt_max_iter,
                "tol": c.ipopt_tol,
                "mu_strategy": "adaptive",
            },
        }
        lbx = np.full(self._nx, -np.inf)
        ubx = np.full(self._nx, np.inf)
        lbx[self._ix_z] = self._z_min
        ubx[self._ix_z] = 0.0
        umax = rho2 * math.exp(-self._z_min)
        lbx[self._ix_u.ravel()] = -umax
        ubx[self._ix_u.ravel()] = umax
        lbx[self._ix_s] = 0.0
        ubx[self._ix_s] = umax
        lbx[self._ix_tf] = c.tf_min_s / self._T
        ubx[self._ix_tf] = c.tf_max_s / self._T
        lbx[self._ix_r[N, 2]] = ubx[self._ix_r[N, 2]] = 0.0  # at the gate height
        lbx[self._ix_v[N]] = ubx[self._ix_v[N]] = 0.0  # at rest
        self._problems = {}
        for name, f, gsl in (
            ("fuel", -z[N], gs_fuel),
            ("landing_error", r[0, N] ** 2 + r[1, N] ** 2 - 1e-3 * z[N], gs_err),
        ):
            g_in = ca.vertcat(*ineq, *gsl)
            n_in = g_in.shape[0]
            solver = ca.nlpsol(f"pdg_{name}", "ipopt", {"x": x, "f": f, "g": ca.vertcat(g_eq, g_in)}, opts)
            lbg = np.zeros(g_eq.shape[0] + n_in)
            ubg = np.concatenate([np.zeros(g_eq.shape[0]), np.full(n_in, np.inf)])
            lo, hi = lbx.copy(), ubx.copy()
            if name == "fuel":
                lo[self._ix_r[N]] = hi[self._ix_r[N]] = 0.0  # on the target
            self._problems[name] = (solver, lo, hi, lbg, ubg)
        self._rho = (rho1, rho2)

    # -------------------------------------------------------------------------------- guesses
    def _zem_zev_tgo(self, r_rel: np.ndarray, v: np.ndarray, m: float) -> float:
        """Shortest t_go (0.25 s grid) whose ZEM/ZEV profile stays under 80 % of the maximum acceleration."""
        c = self.config
        a_max = 0.8 * c.plan_thrust_fraction * c.thrust_max_N / m
        for t_go in np.arange(max(c.tf_min_s, 0.25), c.tf_max_s + 1e-9, 0.25):
            a0, af = zem_zev_acceleration(r_rel, v, c.gravity_N, float(t_go))
            if max(np.linalg.norm(a0), np.linalg.norm(af)) <= a_max:
                return float(t_go)
        return float(c.tf_max_s)

    def _cold_guess(self, r_rel: np.ndarray, v: np.ndarray, m: float) -> np.ndarray:
        """A dynamically consistent initial guess: the ZEM/ZEV trajectory sampled on the N intervals."""
        c, N = self.config, self._N
        tf = self._zem_zev_tgo(r_rel, v, m)
        a0, af = zem_zev_acceleration(r_rel, v, c.gravity_N, tf)
        dt = tf / N
        x = np.zeros(self._nx)
        rk, vk, zk = r_rel.copy(), v.copy(), math.log(m / c.m_wet_kg)
        for k in range(N):
            ak = a0 + (af - a0) * (k + 0.5) / N
            x[self._ix_r[k]] = rk / self._L
            x[self._ix_v[k]] = vk / self._V
            x[self._ix_z[k]] = zk
            x[self._ix_u[k]] = ak / self._A
            sk = float(np.linalg.norm(ak)) / self._A
            x[self._ix_s[k]] = sk
            a = ak + c.gravity_N
            rk = rk + vk * dt + 0.5 * a * dt * dt
            vk = vk + a * dt
            zk = max(zk - sk * self._A * dt / c.exhaust_velocity, self._z_min)
        x[self._ix_r[N]] = 0.0
        x[self._ix_v[N]] = 0.0
        x[self._ix_z[N]] = zk
        x[self._ix_tf] = tf / self._T
        return x

    def _shifted_guess(
        self, plan: PoweredDescentPlan, t_ns: int, r_rel: np.ndarray, v: np.ndarray, m: float
    ) -> np.ndarray:
        """The previous plan resampled on N intervals over its remaining time, starting from the new state."""
        c, N = self.config, self._N
        elapsed = (t_ns - plan.t0_ns) * _NS
        tf_new = max(plan.tf_s - elapsed, c.tf_min_s)
        t_nodes_old = np.arange(N + 1) * plan.dt_s
        t_new = elapsed + np.arange(N + 1) * tf_new / N
        x = np.zeros(self._nx)
        r_old = plan.r_N - self.target_N
        for i in range(3):
            x[self._ix_r[:, i]] = np.interp(t_new, t_nodes_old, r_old[:, i]) / self._L
            x[self._ix_v[:, i]] = np.interp(t_new, t_nodes_old, plan.v_N[:, i]) / self._V
        x[self._ix_z] = np.log(np.interp(t_new, t_nodes_old, plan.m_kg) / c.m_wet_kg)
        k_old = np.clip(np.floor((t_new[:-1] + 1e-12) / plan.dt_s).astype(int), 0, N - 1)
        x[self._ix_u.ravel()] = (plan.u_N[k_old] / self._A).ravel()
        x[self._ix_s] = plan.sigma[k_old] / self._A
        x[self._ix_r[0]] = r_rel / self._L
        x[self._ix_v[0]] = v / self._V
        x[self._ix_z[0]] = math.log(m / c.m_wet_kg)
        x[self._ix_r[N]] = 0.0
        x[self._ix_v[N]] = 0.0
        x[self._ix_tf] = tf_new / self._T
        return x

    # -------------------------------------------------------------------------------- solve
    def _check_state(self, t_ns: int, r_BN_N: Sequence[float], v_BN_N: Sequence[float], m_kg: float):
        t = as_time_ns("t_ns", t_ns)
        r = as_vector("r_BN_N", r_BN_N, 3)
        v = as_vector("v_BN_N", v_BN_N, 3)
        m = positive("m_kg", m_kg)
        if m > self.config.m_wet_kg * (1 + 1e-9):
            raise GuidanceInputError(f"m_kg ({m}) exceeds GuidanceConfig.m_wet_kg ({self.config.m_wet_kg})")
        return t, r, v, min(m, self.config.m_wet_kg)

    def solve(
        self,
        t_ns: int,
        r_BN_N: Sequence[float],
        v_BN_N: Sequence[float],
        m_kg: float,
        *,
        warm: bool = True,
        problem: str = "fuel",
    ) -> PoweredDescentPlan:
        """Solve the landing from the given state (site frame, SI). Raises GuidanceSolveError.

        ``problem``: ``"fuel"`` (minimum fuel, on the target) or ``"landing_error"`` (the recovery: rest at
        the gate height as near the target as reachable; see :meth:`_build_nlp`).
        ``warm`` starts from the current plan shifted to ``t_ns`` when one exists (else a ZEM/ZEV guess).
        Does not change the MPC's current plan (see :meth:`step`).
        """
        if problem not in self._problems:
            raise GuidanceInputError(f"problem = {problem!r}: expected one of {sorted(self._problems)}")
        solver, lbx0, ubx0, lbg, ubg = self._problems[problem]
        t, r, v, m = self._check_state(t_ns, r_BN_N, v_BN_N, m_kg)
        c, N = self.config, self._N
        r_rel = r - self.target_N
        if m <= c.m_dry_kg + c.terminal_propellant_kg:
            raise GuidanceSolveError(
                f"no propellant left for a plan: m_kg={m} <= m_dry_kg + terminal reserve = "
                f"{c.m_dry_kg} + {c.terminal_propellant_kg:.1f}",
                "no_propellant",
            )
        if warm and self.plan is not None and t < self.plan.t_end_ns:
            x0 = self._shifted_guess(self.plan, t, r_rel, v, m)
        else:
            x0 = self._cold_guess(r_rel, v, m)
        lbx, ubx = lbx0.copy(), ubx0.copy()
        z0 = math.log(m / c.m_wet_kg)
        lbx[self._ix_r[0]] = ubx[self._ix_r[0]] = r_rel / self._L
        lbx[self._ix_v[0]] = ubx[self._ix_v[0]] = v / self._V
        lbx[self._ix_z[0]] = ubx[self._ix_z[0]] = z0
        x0 = np.clip(x0, lbx, ubx)
        t_start = time.perf_counter()
        try:
            sol = solver(x0=x0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        except RuntimeError as exc:  # casadi raises on NaN/inf evaluation errors
            raise GuidanceSolveError(
                f"Ipopt raised for r={r.tolist()}, v={v.tolist()}, m={m}: {exc}", "solver_exception"
            ) from exc
        wall = time.perf_counter() - t_start
        stats = solver.stats()
        status = str(stats.get("return_status", "unknown"))
        iters = int(stats.get("iter_count", -1))
        xs = np.asarray(sol["x"]).ravel()
        gs = np.asarray(sol["g"]).ravel()
        viol = max(
            float(np.max(np.maximum(lbg - gs, 0.0) + np.maximum(gs - ubg, 0.0))),
            float(np.max(np.maximum(lbx - xs, 0.0) + np.maximum(xs - ubx, 0.0))),
        )
        if status not in _OK_STATUS or not np.all(np.isfinite(xs)) or viol > c.constraint_tol:
            raise GuidanceSolveError(
                f"powered-descent NLP failed: Ipopt status {status!r} after {iters} iterations, "
                f"max constraint violation {viol:.3g} (scaled); state r={np.round(r, 3).tolist()} m, "
                f"v={np.round(v, 3).tolist()} m/s, m={m:.3f} kg",
                status if status not in _OK_STATUS else "constraint_violation",
            )
        self.solve_count += 1
        self.solve_times_s.append(wall)
        tf = float(xs[self._ix_tf]) * self._T
        mk = c.m_wet_kg * np.exp(xs[self._ix_z])
        u = xs[self._ix_u] * self._A
        return PoweredDescentPlan(
            t0_ns=t,
            dt_s=tf / N,
            r_N=readonly(xs[self._ix_r] * self._L + self.target_N),
            v_N=readonly(xs[self._ix_v] * self._V),
            m_kg=readonly(mk),
            u_N=readonly(u),
            sigma=readonly(xs[self._ix_s] * self._A),
            thrust_N=readonly(u * mk[:-1, None]),
            iterations=iters,
            status=status,
            solve_time_s=wall,
        )

    # -------------------------------------------------------------------------------- MPC step
    def _count_fallback(self, reason: str) -> None:
        self.fallback_count += 1
        self.fallback_reasons[reason] = self.fallback_reasons.get(reason, 0) + 1

    def _clip(self, thrust: np.ndarray) -> np.ndarray:
        """Clip a thrust vector to the tilt cone and the throttle bounds (N)."""
        c = self.config
        n = float(np.linalg.norm(thrust))
        if n == 0.0:
            thrust, n = np.array([0.0, 0.0, c.thrust_min_N]), c.thrust_min_N
        d = thrust / n
        tilt = math.radians(c.tilt_max_deg)
        if math.acos(max(-1.0, min(1.0, float(d[2])))) > tilt:
            h = float(np.hypot(d[0], d[1]))
            if h < 1e-12:  # straight down: no azimuth to keep, the closest admissible direction is up
                d = np.array([0.0, 0.0, 1.0])
            else:  # onto the cone's edge, keeping the azimuth
                d = np.array([d[0] / h * math.sin(tilt), d[1] / h * math.sin(tilt), math.cos(tilt)])
        return d * min(max(n, c.thrust_min_N), c.thrust_max_N)

    def _command(self, t: int, thrust: np.ndarray, t_go_ns: int, source: str) -> GuidanceCommand:
        thrust = self._clip(thrust)
        return GuidanceCommand(
            t_ns=t,
            thrust_N=readonly(thrust),
            throttle=float(np.linalg.norm(thrust) / self.config.thrust_max_N),
            q_BN_desired=readonly(attitude_for_thrust(thrust)),
            t_go_ns=int(t_go_ns),
            source=source,
        )

    def _after_plan(self, t: int, v: np.ndarray, m: float) -> GuidanceCommand:
        """Past the plan's end: terminal descent (velocity hold) if configured, else hover thrust."""
        c = self.config
        if c.terminal_height_m <= 0:
            return self._command(t, -m * c.gravity_N, 0, "touchdown")
        v_ref = np.array([0.0, 0.0, -c.terminal_rate_mps])
        a = -c.gravity_N + c.terminal_gain_per_s * (v_ref - v)
        return self._command(t, m * a, 0, "terminal")

    def step(
        self, t_ns: int, r_BN_N: Sequence[float], v_BN_N: Sequence[float], m_kg: float
    ) -> GuidanceCommand:
        """MPC step from the navigation estimate: re-solve when due, then the command for ``t_ns``.

        ``r_BN_N`` (m), ``v_BN_N`` (m/s) in the site frame, ``m_kg`` the current mass estimate. Never raises
        :class:`GuidanceSolveError`: a failed minimum-fuel solve is counted in ``fallback_count`` /
        ``fallback_reasons`` and the minimum-landing-error recovery is solved (``source="plan_recovery"``,
        counted in ``recovery_count``); if that fails too (counted as ``"recovery:<status>"``) the previous
        plan keeps flying (``source="plan_fallback"``); without any plan the closed-form
        ZEM/ZEV law flies (``"zem_zev"``) and a solve is retried every period. Past the planned touchdown
        the command is the hover thrust (``"touchdown"``).
        """
        t, r, v, m = self._check_state(t_ns, r_BN_N, v_BN_N, m_kg)
        c = self.config
        plan = self.plan
        due = self._next_solve_ns is None or t >= self._next_solve_ns
        if plan is not None and (plan.t_end_ns - t) * _NS <= c.freeze_tgo_s:
            due = False  # terminal phase (or landed): fly the last plan
        if self._zem_t_end_ns is not None and t >= self._zem_t_end_ns:
            due = False  # the ZEM/ZEV fallback has reached its touchdown time
        if due:
            self._next_solve_ns = t + c.solve_period_ns
            try:
                self.plan = plan = self.solve(t, r, v, m, warm=True)
                self._plan_source = "plan"
                self._zem_t_end_ns = None
            except GuidanceSolveError as exc:
                self._count_fallback(exc.status)
                try:  # the target is out of reach: come to rest at the gate height as near it as possible
                    self.plan = plan = self.solve(t, r, v, m, warm=True, problem="landing_error")
                    self._plan_source = "plan_recovery"
                    self.recovery_count += 1
                    self._zem_t_end_ns = None
                except GuidanceSolveError as exc2:
                    self._count_fallback(f"recovery:{exc2.status}")
                    self._plan_source = "plan_fallback"
        if plan is not None:
            if t >= plan.t_end_ns:
                return self._after_plan(t, v, m)
            source = self._plan_source
            a = plan.u_N[plan.interval_at(t)].copy()
            if c.tracking_tgo_floor_s > 0.0:
                r_p, v_p = plan.state_at(t, c.gravity_N)
                tau = max((plan.t_end_ns - t) * _NS, c.tracking_tgo_floor_s)
                a += -6.0 * (r - r_p) / tau**2 - 4.0 * (v - v_p) / tau
            return self._command(t, m * a, plan.t_end_ns - t, source)
        # no plan has ever been solved: closed-form ZEM/ZEV with a consistent time-to-go
        r_rel = r - self.target_N
        if self._zem_t_end_ns is None:
            self._zem_t_end_ns = t + round(self._zem_zev_tgo(r_rel, v, m) * 1e9)
        if t >= self._zem_t_end_ns:
            return self._after_plan(t, v, m)
        t_go = (self._zem_t_end_ns - t) * _NS
        a0, _ = zem_zev_acceleration(r_rel, v, c.gravity_N, t_go)
        return self._command(t, m * a0, self._zem_t_end_ns - t, "zem_zev")
