"""Perfect navigation for the planned nominal flight (:class:`TruthNavigation`)."""

from __future__ import annotations

import numpy as np

from edl.errors import MocSimError


class TruthNavigation:
    """Perfect navigation, for the planned nominal flight (``Simulation(truth_nav=True)``,
    ``edl.ground.plan``): the calls the closed loop makes on ``guidance.nav.NavFilter``, with the estimate
    the world's true state (zero biases and covariance); sensor updates are ignored. The bank is planned on
    the flight guidance would fly with perfect knowledge: any navigation drift in the nominal itself would
    move the low bands' footprints off the target (an IMU + altimeter nominal with ideal sensors ends
    ~44 m off on mars-edl after 130 s of horizontal dead reckoning)."""

    def __init__(self, world, counters) -> None:
        self.world = world
        self.counters = counters

    @property
    def t_ns(self) -> int:
        return int(self.world.time_ns)

    def imu(self, t_ns, f_meas, omega_meas) -> None:
        pass

    def altimeter(self, t_ns, rho) -> None:
        pass

    def landmarks(self, t_ns, fixes):
        raise MocSimError("TruthNavigation: landmark fixes are not used by the truth-state nominal")

    def estimate(self, t_ns: int | None = None):
        from guidance.nav import NavEstimate

        w = self.world
        z = np.zeros(3)
        return NavEstimate(int(w.time_ns), w.r_BN_N, w.v_BN_N, w.q_BN, z, z.copy(), np.zeros((15, 15)))
