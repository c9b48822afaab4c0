"""Attitude control and engine allocation of the powered-descent lander (flight software).

The engines push along +z_B, so a commanded thrust vector T is flown by pointing z_B along T with a PD law
on the navigation estimate::

    tau = I (m / m0) (w_n^2 e - 2 zeta w_n omega),   e = R^T (z_B x T_hat)   (x, y; body frame)

(``I`` the lander's principal inertia at the wet mass ``m0``, scaled by the flight software's mass estimate
``m``; ``omega`` the gyro rate minus the estimated gyro bias; the engines give no yaw torque). The throttles
are the collective ``T . z_B`` split equally plus the differential part for tau (least squares over the
engine lever arms), divided by the engine's maximum thrust and clipped to [0, 1].
"""

from __future__ import annotations

import numpy as np

from guidance.errors import GuidanceInputError
from guidance.rotation import dcm_NB


class AttitudeControl:
    """PD attitude law + engine allocation (module docstring).

    Args:
        inertia_B: (3,) principal moments of the wet lander about its body axes, kg m^2.
        engine_pos_B: (E, 3) engine positions in the body frame, m (only x, y are used: roll/pitch torque).
        engine_max_thrust_N: one engine's maximum thrust, N.
        bandwidth_radps: natural frequency w_n, rad/s; damping: zeta.
    """

    def __init__(
        self,
        inertia_B,
        engine_pos_B,
        engine_max_thrust_N: float,
        *,
        bandwidth_radps: float,
        damping: float,
    ) -> None:
        pos = np.asarray(engine_pos_B, dtype=np.float64)
        if pos.ndim != 2 or pos.shape[1] != 3 or len(pos) < 3:
            raise GuidanceInputError(f"engine_pos_B: expected (E >= 3, 3) positions, got shape {pos.shape}")
        if not engine_max_thrust_N > 0 or not bandwidth_radps > 0 or not damping > 0:
            raise GuidanceInputError(
                "AttitudeControl: engine_max_thrust_N, bandwidth_radps and damping must be > 0 (got "
                f"{engine_max_thrust_N}, {bandwidth_radps}, {damping})"
            )
        self.inertia = np.asarray(inertia_B, dtype=np.float64)
        self.t_max_engine = float(engine_max_thrust_N)
        self.wn = float(bandwidth_radps)
        self.zeta = float(damping)
        self._ex, self._ey = pos[:, 0], pos[:, 1]
        self._sx, self._sy = float(self._ex @ self._ex), float(self._ey @ self._ey)

    @property
    def n_engines(self) -> int:
        return len(self._ex)

    def throttles(
        self,
        thrust_N: np.ndarray,
        q_BN: np.ndarray,
        omega_meas: np.ndarray,
        b_g: np.ndarray,
        mass_ratio: float,
    ) -> np.ndarray:
        """(E,) throttles in [0, 1] flying ``thrust_N`` (N frame) from the estimate (``q_BN``, gyro bias
        ``b_g``), the measured body rate ``omega_meas`` (rad/s) and ``mass_ratio`` = m / m0."""
        R = dcm_NB(q_BN)
        z_b = R[:, 2]
        n = float(np.linalg.norm(thrust_N))
        a_hat = thrust_N / n if n > 0 else np.array([0.0, 0.0, 1.0])
        thrust = max(0.0, float(thrust_N @ z_b))
        e_b = R.T @ np.cross(z_b, a_hat)
        om = omega_meas - b_g
        wn, zeta = self.wn, self.zeta
        tau = self.inertia * mass_ratio * (wn**2 * e_b - 2 * zeta * wn * om)
        f = thrust / len(self._ex) + tau[0] * self._ey / self._sy - tau[1] * self._ex / self._sx
        return np.clip(f / self.t_max_engine, 0.0, 1.0)
