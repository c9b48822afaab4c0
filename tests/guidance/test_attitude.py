"""guidance.attitude: the engine allocation delivers the commanded collective thrust and the PD torque."""

from __future__ import annotations

import math

import numpy as np
import pytest

from guidance.attitude import AttitudeControl
from guidance.errors import GuidanceInputError
from guidance.rotation import dcm_NB

# 8 engines on a 1.2 m ring (MSL-like descent stage layout), 3.1 kN each
ENGINES_B = np.array(
    [[1.2 * math.cos(a), 1.2 * math.sin(a), -0.5] for a in np.arange(8) * math.pi / 4 + math.pi / 8]
)
INERTIA_B = np.array([1500.0, 1500.0, 2200.0])


def test_allocation_gives_the_commanded_force_and_torque():
    """Throttles -> net force along z_B = T . z_B and the PD torque (independent lever-arm sums)."""
    ac = AttitudeControl(INERTIA_B, ENGINES_B, 3100.0, bandwidth_radps=2.0, damping=0.9)
    q = np.array([math.cos(0.05), math.sin(0.05), 0.0, 0.0])  # 5.7 deg about x
    thrust = np.array([300.0, -200.0, 9000.0])
    om = np.array([0.01, -0.02, 0.0])
    u = ac.throttles(thrust, q, om, np.zeros(3), 1.0)
    assert np.all((u > 0) & (u < 1))  # no saturation in this case, so the allocation must be exact
    f = u * 3100.0
    R = dcm_NB(q)
    assert f.sum() == pytest.approx(float(thrust @ R[:, 2]), rel=1e-12)
    tau = np.cross(ENGINES_B, np.outer(f, [0.0, 0.0, 1.0])).sum(axis=0)
    e_b = R.T @ np.cross(R[:, 2], thrust / np.linalg.norm(thrust))
    want = INERTIA_B * (2.0**2 * e_b - 2 * 0.9 * 2.0 * om)
    np.testing.assert_allclose(tau[:2], want[:2], rtol=1e-9, atol=1e-9)


def test_gyro_bias_and_mass_ratio_enter_the_torque():
    """The rate feedback uses omega - b_g; the torque scales with m / m0 (lighter lander, less inertia)."""
    ac = AttitudeControl(INERTIA_B, ENGINES_B, 3100.0, bandwidth_radps=2.0, damping=0.9)
    q = np.array([1.0, 0.0, 0.0, 0.0])
    thrust = np.array([0.0, 0.0, 9000.0])
    b = np.array([0.01, 0.0, 0.0])
    np.testing.assert_allclose(ac.throttles(thrust, q, b, b, 1.0), ac.throttles(thrust, q, 0 * b, 0 * b, 1.0))
    u1 = ac.throttles(thrust, q, np.array([0.02, 0.0, 0.0]), np.zeros(3), 1.0)
    u2 = ac.throttles(thrust, q, np.array([0.02, 0.0, 0.0]), np.zeros(3), 0.5)
    mean = 9000.0 / 8 / 3100.0
    np.testing.assert_allclose(u2 - mean, 0.5 * (u1 - mean), rtol=1e-9, atol=1e-12)


def test_bad_configuration_is_refused():
    with pytest.raises(GuidanceInputError, match="engine_pos_B"):
        AttitudeControl(INERTIA_B, ENGINES_B[:, :2], 3100.0, bandwidth_radps=2.0, damping=0.9)
    with pytest.raises(GuidanceInputError, match="must be > 0"):
        AttitudeControl(INERTIA_B, ENGINES_B, 0.0, bandwidth_radps=2.0, damping=0.9)
