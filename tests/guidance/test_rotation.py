"""Quaternion helpers against scipy's independent implementation (scalar-last there, scalar-first here)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from guidance.rotation import dcm_BN, dcm_NB, quat_conj, quat_exp, quat_from_dcm_NB, quat_log, quat_mul, skew


@pytest.fixture
def rots():
    return Rotation.random(50, random_state=np.random.default_rng(3))


def to_sf(r: Rotation) -> np.ndarray:
    x, y, z, w = r.as_quat()
    return np.array([w, x, y, z])


def test_dcm_matches_scipy_active_rotation(rots):
    # scipy's as_matrix() is the active rotation = [NB] for q_BN (Schaub's [BN] is its transpose);
    # agreement to 1e-12 is float64 rounding of a handful of products.
    for r in rots:
        q = to_sf(r)
        np.testing.assert_allclose(dcm_NB(q), r.as_matrix(), atol=1e-12)
        np.testing.assert_allclose(dcm_BN(q), r.as_matrix().T, atol=1e-12)


def test_product_exp_log_roundtrip(rots):
    for a, b in zip(rots[:25], rots[25:], strict=True):
        np.testing.assert_allclose(dcm_NB(quat_mul(to_sf(a), to_sf(b))), (a * b).as_matrix(), atol=1e-12)
        phi = a.as_rotvec()
        np.testing.assert_allclose(dcm_NB(quat_exp(phi)), a.as_matrix(), atol=1e-12)
        np.testing.assert_allclose(quat_log(quat_exp(phi)), phi, atol=1e-10)
        q = to_sf(a)
        np.testing.assert_allclose(quat_from_dcm_NB(dcm_NB(q)), q if q[0] >= 0 else -q, atol=1e-12)
        np.testing.assert_allclose(quat_mul(q, quat_conj(q)), [1, 0, 0, 0], atol=1e-12)


def test_small_angle_and_skew():
    phi = np.array([1e-10, -2e-10, 3e-10])
    np.testing.assert_allclose(quat_exp(phi), [1, 5e-11, -1e-10, 1.5e-10], atol=1e-18)
    a, b = np.array([1.0, 2.0, 3.0]), np.array([-0.5, 4.0, 0.25])
    np.testing.assert_allclose(skew(a) @ b, np.cross(a, b), atol=1e-15)
