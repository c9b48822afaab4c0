"""Mars environment truth models: gravity, atmosphere, drag and wind.

All quantities SI. Altitudes ``h`` are heights above the site datum (z of the site frame N, metres);
the atmosphere adds the site's elevation above the reference areoid (``site_elevation_m``).

Atmosphere
    Isothermal exponential model ``rho(h) = rho0 * exp(-(h + h_site) / H)`` with ``H = 11.1 km`` and
    ``rho0 = 0.020 kg/m^3`` (Mars mean values, e.g. NASA Mars fact sheet / Seiff & Kirk 1977 fits). An
    isothermal atmosphere in hydrostatic equilibrium has ``H = R T / g``, so the temperature consistent with
    the scale height is ``T = g H / R`` (218 K for CO2, R = 188.9 J/(kg K)) and the speed of sound is
    ``a = sqrt(gamma R T) = sqrt(gamma g H)`` (230.6 m/s for gamma = 1.29); ``temperature_k`` may override T
    for the speed of sound only (it then no longer matches H; said in the docstring of
    :class:`Atmosphere`).

Drag
    ``F = -1/2 rho |v_rel| v_rel Cd A`` with the wind-relative velocity ``v_rel = v - w`` (no lift: the
    vehicle flies a ballistic descent, the MSL lift-up guided entry ends before parachute deploy).

Wind
    Mean profile: piecewise-linear east/north components against altitude (a table in the scenario), held
    constant outside the table. Turbulence: Dryden spectra (MIL-HDBK-1797 / MIL-F-8785C form) with Taylor's
    frozen-turbulence hypothesis, driven by white noise from a seeded generator:

    - vertical gust, along the (near-vertical) flight path: the Dryden *longitudinal* form, one pole,
      ``Phi_u(w) = sigma_u^2 (2 L_u / (pi V)) / (1 + (L_u w / V)^2)``, correlation ``exp(-xi / L_u)``;
    - horizontal gusts (east, north), transverse to the path: the Dryden *lateral/vertical* form, a double
      pole and a zero, ``Phi_v(w) = sigma_v^2 (L_v / (pi V)) (1 + 3 (L_v w / V)^2) / (1 + (L_v w / V)^2)^2``,
      correlation ``(1 - xi / (2 L_v)) exp(-xi / L_v)``.

    ``V`` is the vehicle's airspeed (floored at 1 m/s), so a fast vehicle crosses the gusts quickly. The
    filters are discretised exactly for piecewise-constant inputs (matrix exponential, Van Loan's method for
    the process noise) and the output is scaled so that its stationary standard deviation is exactly
    ``sigma``; the discrete matrices are cached on a 1 % grid of ``V dt / L``. The gust is evaluated at the
    vehicle and applied to every body of the stack (the ~50 m stack is much smaller than the length scales,
    hundreds of metres). The components are expressed in N (east, north, up), not in a flight-path frame:
    under the parachute and in powered descent the path is near vertical, so the longitudinal axis is taken
    as up and the two transverse axes as east and north. (Before parachute deploy the path is ~20 deg off the
    horizontal, where this assignment is only approximate.)
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_discrete_lyapunov

MARS_GRAVITY_MPS2 = 3.711
"""Mars mean surface gravity, m/s^2."""
CO2_GAS_CONSTANT = 188.92
"""Specific gas constant of CO2, J/(kg K) (8.31446 / 0.04401)."""
CO2_GAMMA = 1.29
"""Ratio of specific heats of CO2 at Mars temperatures (~1.29 at 200-250 K)."""


@dataclass(frozen=True)
class Atmosphere:
    """Isothermal exponential atmosphere (see module docstring).

    Args:
        rho0_kgpm3: density at the reference areoid, kg/m^3.
        scale_height_m: density scale height H, m.
        site_elevation_m: elevation of the site datum above the reference areoid, m.
        gravity_mps2: gravity used for the isothermal temperature T = g H / R.
        gas_constant: specific gas constant R, J/(kg K).
        gamma: ratio of specific heats.
        temperature_k: if given, the temperature used for the speed of sound instead of g H / R.
    """

    rho0_kgpm3: float = 0.020
    scale_height_m: float = 11_100.0
    site_elevation_m: float = 0.0
    gravity_mps2: float = MARS_GRAVITY_MPS2
    gas_constant: float = CO2_GAS_CONSTANT
    gamma: float = CO2_GAMMA
    temperature_k: float | None = None

    def __post_init__(self) -> None:
        for name in ("rho0_kgpm3", "scale_height_m", "gravity_mps2", "gas_constant", "gamma"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"Atmosphere.{name} = {value!r}: must be a finite number > 0")
        if self.temperature_k is not None and not (self.temperature_k > 0):
            raise ValueError(f"Atmosphere.temperature_k = {self.temperature_k!r}: must be > 0 K or None")

    @property
    def temperature(self) -> float:
        """Temperature, K (isothermal: g H / R unless overridden)."""
        if self.temperature_k is not None:
            return float(self.temperature_k)
        return self.gravity_mps2 * self.scale_height_m / self.gas_constant

    @property
    def speed_of_sound(self) -> float:
        """Speed of sound sqrt(gamma R T), m/s (the same at every altitude: isothermal)."""
        return math.sqrt(self.gamma * self.gas_constant * self.temperature)

    def density(self, h):
        """Density at altitude ``h`` above the site datum (m, scalar or array), kg/m^3."""
        return self.rho0_kgpm3 * np.exp(
            -(np.asarray(h, dtype=np.float64) + self.site_elevation_m) / self.scale_height_m
        )

    def density_scalar(self, h: float) -> float:
        """:meth:`density` for one float (no numpy overhead; used per physics step)."""
        return self.rho0_kgpm3 * math.exp(-(h + self.site_elevation_m) / self.scale_height_m)


def drag_force(rho: float, v_rel_N: np.ndarray, cd_area_m2: float) -> np.ndarray:
    """Drag force ``-1/2 rho |v_rel| v_rel CdA`` (N, in the frame of ``v_rel_N``)."""
    speed = float(np.linalg.norm(v_rel_N))
    return (-0.5 * rho * cd_area_m2 * speed) * np.asarray(v_rel_N, dtype=np.float64)


def terminal_speed(mass_kg: float, gravity_mps2: float, rho: float, cd_area_m2: float) -> float:
    """Steady descent speed where drag balances weight: sqrt(2 m g / (rho CdA)), m/s."""
    return math.sqrt(2.0 * mass_kg * gravity_mps2 / (rho * cd_area_m2))


@dataclass(frozen=True)
class MeanWindProfile:
    """Piecewise-linear mean wind against altitude (held constant beyond the table's ends).

    Args:
        altitudes_m: strictly increasing altitudes above the site datum, m.
        east_mps, north_mps: wind velocity components (towards east / north) at those altitudes, m/s.
    """

    altitudes_m: tuple[float, ...] = (0.0,)
    east_mps: tuple[float, ...] = (0.0,)
    north_mps: tuple[float, ...] = (0.0,)

    def __post_init__(self) -> None:
        n = len(self.altitudes_m)
        if n == 0 or len(self.east_mps) != n or len(self.north_mps) != n:
            raise ValueError(
                f"MeanWindProfile: altitudes_m, east_mps, north_mps need the same non-zero length "
                f"(got {n}, {len(self.east_mps)}, {len(self.north_mps)})"
            )
        if np.any(np.diff(self.altitudes_m) <= 0):
            raise ValueError(f"MeanWindProfile.altitudes_m = {self.altitudes_m}: must be strictly increasing")
        object.__setattr__(self, "_h", [float(x) for x in self.altitudes_m])

    def east_north(self, h: float) -> tuple[float, float]:
        """(east, north) mean wind at altitude ``h`` (m), m/s; pure-Python linear interpolation (per step)."""
        hs = self._h
        if h <= hs[0]:
            return float(self.east_mps[0]), float(self.north_mps[0])
        if h >= hs[-1]:
            return float(self.east_mps[-1]), float(self.north_mps[-1])
        k = bisect.bisect_right(hs, h)
        t = (h - hs[k - 1]) / (hs[k] - hs[k - 1])
        e0, e1 = self.east_mps[k - 1], self.east_mps[k]
        n0, n1 = self.north_mps[k - 1], self.north_mps[k]
        return e0 + t * (e1 - e0), n0 + t * (n1 - n0)

    def __call__(self, h: float) -> np.ndarray:
        """Mean wind (east, north, up = 0) at altitude ``h`` (m), m/s, shape (3,)."""
        e, n = self.east_north(h)
        return np.array([e, n, 0.0])


def _expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring with a degree-16 Taylor series (small dense matrices;
    relative error ~1e-15 for ||a / 2^s|| <= 0.5)."""
    norm = float(np.abs(a).sum(axis=1).max())
    s = max(0, math.ceil(math.log2(norm / 0.5))) if norm > 0.5 else 0
    x = a / 2.0**s
    out = np.eye(a.shape[0])
    term = np.eye(a.shape[0])
    for k in range(1, 17):
        term = term @ x / k
        out = out + term
    for _ in range(s):
        out = out @ out
    return out


class _GustFilter:
    """One Dryden gust component as a discrete linear filter with output std exactly ``sigma``.

    Continuous model in time constant tau = L / V (s is the Laplace variable):
    order 1: G(s) = 1 / (1 + tau s);  order 2: G(s) = (1 + sqrt(3) tau s) / (1 + tau s)^2.
    These are the Dryden longitudinal and lateral/vertical shaping filters up to gain; the gain is set from the
    discrete stationary variance (so the spectral normalisation convention cannot be got wrong).
    """

    _GRID = 0.01  # relative quantisation of V dt / L for the matrix cache (1 %)

    def __init__(self, order: int, sigma: float) -> None:
        if order not in (1, 2):
            raise ValueError(f"gust filter order {order}: must be 1 or 2")
        self.order = order
        self.sigma = float(sigma)
        self.x = np.zeros(order)
        self._cache: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def _continuous(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        # Time normalised by tau: A, B, C of G(s') with s' = tau s.
        if self.order == 1:
            return np.array([[-1.0]]), np.array([[1.0]]), np.array([1.0])
        # (1 + sqrt3 s) / (s^2 + 2 s + 1), controllable canonical form.
        return np.array([[0.0, 1.0], [-1.0, -2.0]]), np.array([[0.0], [1.0]]), np.array([1.0, math.sqrt(3.0)])

    def _matrices(self, dt_over_tau: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        key = round(math.log(dt_over_tau) / self._GRID)
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        h = math.exp(key * self._GRID)
        a, b, c = self._continuous()
        n = self.order
        # Van Loan: expm([[-A, B B^T], [0, A^T]] h) gives Phi and the discrete process noise Qd.
        m = np.zeros((2 * n, 2 * n))
        m[:n, :n] = -a
        m[:n, n:] = b @ b.T
        m[n:, n:] = a.T
        e = _expm(m * h)
        phi = e[n:, n:].T
        qd = phi @ e[:n, n:]
        qd = 0.5 * (qd + qd.T)
        p = solve_discrete_lyapunov(phi, qd)  # stationary state covariance
        gain = 1.0 / math.sqrt(float(c @ p @ c))
        lq = np.linalg.cholesky(qd + 1e-300 * np.eye(n)) if n > 1 else np.sqrt(qd)
        out = (phi, lq, gain * c)
        self._cache[key] = out
        return out

    def reset(self, rng: np.random.Generator) -> None:
        """Draw the state from its stationary distribution (so gusts are present from t = 0)."""
        self.x = np.zeros(self.order)
        phi, lq, _ = self._matrices(1.0)
        p = solve_discrete_lyapunov(phi, lq @ lq.T)
        self.x = np.linalg.cholesky(p + 1e-300 * np.eye(self.order)) @ rng.standard_normal(self.order)

    def step(self, dt_over_tau: float, noise: np.ndarray) -> float:
        """Advance by ``dt_over_tau`` (= V dt / L) with standard-normal ``noise`` (shape (order,))."""
        phi, lq, c = self._matrices(dt_over_tau)
        self.x = phi @ self.x + lq @ noise
        return self.sigma * float(c @ self.x)


class DrydenTurbulence:
    """Seeded Dryden gusts in N (east, north, up), m/s. See the module docstring for the model.

    Args:
        sigma_horizontal_mps: standard deviation of each horizontal (transverse) component, m/s.
        sigma_vertical_mps: standard deviation of the vertical (longitudinal) component, m/s.
        length_horizontal_m, length_vertical_m: Dryden length scales L_v (transverse), L_u (along path), m.
        rng: the component's generator (``scenario.rng("wind")``).
    """

    def __init__(
        self,
        sigma_horizontal_mps: float,
        sigma_vertical_mps: float,
        length_horizontal_m: float,
        length_vertical_m: float,
        rng: np.random.Generator,
    ) -> None:
        for name, value in (
            ("length_horizontal_m", length_horizontal_m),
            ("length_vertical_m", length_vertical_m),
        ):
            if not value > 0:
                raise ValueError(f"DrydenTurbulence.{name} = {value!r}: must be > 0")
        for name, value in (
            ("sigma_horizontal_mps", sigma_horizontal_mps),
            ("sigma_vertical_mps", sigma_vertical_mps),
        ):
            if not value >= 0:
                raise ValueError(f"DrydenTurbulence.{name} = {value!r}: must be >= 0")
        self.lengths = (float(length_horizontal_m), float(length_horizontal_m), float(length_vertical_m))
        self.filters = (
            _GustFilter(2, sigma_horizontal_mps),
            _GustFilter(2, sigma_horizontal_mps),
            _GustFilter(1, sigma_vertical_mps),
        )
        self.rng = rng
        for f in self.filters:
            f.reset(rng)
        self.value = np.array([f.sigma * float(f._matrices(1.0)[2] @ f.x) for f in self.filters])

    def step(self, dt_s: float, airspeed_mps: float) -> np.ndarray:
        """Advance by ``dt_s`` (s) at airspeed ``airspeed_mps`` (m/s); returns the gust (3,), m/s."""
        v = max(float(airspeed_mps), 1.0)
        noise = self.rng.standard_normal(5)
        fe, fn, fu = self.filters
        le, ln, lu = self.lengths
        self.value = np.array(
            [
                fe.step(v * dt_s / le, noise[0:2]),
                fn.step(v * dt_s / ln, noise[2:4]),
                fu.step(v * dt_s / lu, noise[4:5]),
            ]
        )
        return self.value


class WindField:
    """Mean profile plus optional Dryden turbulence; ``wind(h)`` is the current wind in N, m/s."""

    def __init__(self, mean: MeanWindProfile, turbulence: DrydenTurbulence | None = None) -> None:
        self.mean = mean
        self.turbulence = turbulence

    def step(self, dt_s: float, airspeed_mps: float) -> None:
        """Advance the turbulence state (no-op without turbulence)."""
        if self.turbulence is not None:
            self.turbulence.step(dt_s, airspeed_mps)

    def __call__(self, h: float) -> np.ndarray:
        w = self.mean(h)
        if self.turbulence is not None:
            w = w + self.turbulence.value
        return w
