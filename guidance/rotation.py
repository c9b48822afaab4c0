"""Quaternion and rotation helpers shared by the navigation filter and the guidance law.

Conventions (stated once, used everywhere in ``guidance``):

- Quaternions are **scalar-first** ``q = (q0, q1, q2, q3)``, Hamilton product, unit norm.
- ``q_BN`` is the attitude of the body frame B relative to the site frame N. Its direction cosine matrix
  ``[BN] = dcm_BN(q_BN)`` maps N components to B components (``v_B = [BN] v_N``), as in Schaub & Junkins,
  *Analytical Mechanics of Space Systems*, eq. (3.93) (Euler parameters); ``dcm_NB = [BN]^T`` maps B to N.
- Kinematics with the body rate ``omega_BN_B``: ``dq/dt = 0.5 * q ⊗ (0, omega_BN_B)``.
- A small body-frame rotation error ``dtheta`` composes on the right: ``q_true = q_hat ⊗ exp(dtheta)``,
  so ``dcm_NB(q_true) ≈ dcm_NB(q_hat) (I + [dtheta×])``.
"""

from __future__ import annotations

import numpy as np


def skew(w: np.ndarray) -> np.ndarray:
    """Cross-product matrix ``[w×]`` of a 3-vector (``skew(a) @ b == cross(a, b)``)."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def quat_mul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product ``p ⊗ q`` of two scalar-first quaternions."""
    p0, p1, p2, p3 = p
    q0, q1, q2, q3 = q
    return np.array(
        [
            p0 * q0 - p1 * q1 - p2 * q2 - p3 * q3,
            p0 * q1 + p1 * q0 + p2 * q3 - p3 * q2,
            p0 * q2 - p1 * q3 + p2 * q0 + p3 * q1,
            p0 * q3 + p1 * q2 - p2 * q1 + p3 * q0,
        ]
    )


def quat_exp(phi: np.ndarray) -> np.ndarray:
    """Unit quaternion of the rotation vector ``phi`` (axis * angle, rad), scalar-first."""
    angle = float(np.linalg.norm(phi))
    if angle < 1e-8:
        # second-order series of (cos(a/2), sin(a/2)/a * phi): exact to float64 rounding below 1e-8 rad
        q = np.array([1.0 - angle * angle / 8.0, 0.5 * phi[0], 0.5 * phi[1], 0.5 * phi[2]])
    else:
        s = np.sin(0.5 * angle) / angle
        q = np.array([np.cos(0.5 * angle), s * phi[0], s * phi[1], s * phi[2]])
    return q / np.linalg.norm(q)


def quat_log(q: np.ndarray) -> np.ndarray:
    """Rotation vector (rad) of a unit scalar-first quaternion (shortest rotation, angle in [0, pi])."""
    q = q if q[0] >= 0.0 else -q
    s = float(np.linalg.norm(q[1:]))
    if s < 1e-12:
        return 2.0 * q[1:]
    return 2.0 * np.arctan2(s, q[0]) / s * q[1:]


def quat_conj(q: np.ndarray) -> np.ndarray:
    """Conjugate (inverse of a unit quaternion), scalar-first."""
    return np.array([q[0], -q[1], -q[2], -q[3]])


def dcm_NB(q_BN: np.ndarray) -> np.ndarray:
    """DCM ``[NB]`` (B components -> N components) of the scalar-first attitude ``q_BN``."""
    q0, q1, q2, q3 = q_BN
    return np.array(
        [
            [1 - 2 * (q2 * q2 + q3 * q3), 2 * (q1 * q2 - q0 * q3), 2 * (q1 * q3 + q0 * q2)],
            [2 * (q1 * q2 + q0 * q3), 1 - 2 * (q1 * q1 + q3 * q3), 2 * (q2 * q3 - q0 * q1)],
            [2 * (q1 * q3 - q0 * q2), 2 * (q2 * q3 + q0 * q1), 1 - 2 * (q1 * q1 + q2 * q2)],
        ]
    )


def dcm_BN(q_BN: np.ndarray) -> np.ndarray:
    """DCM ``[BN]`` (N components -> B components) of the scalar-first attitude ``q_BN``."""
    return dcm_NB(q_BN).T


def quat_from_dcm_NB(R_NB: np.ndarray) -> np.ndarray:
    """Scalar-first ``q_BN`` of a proper rotation matrix ``[NB]`` (Shepperd's method, stable for all angles)."""
    m = np.asarray(R_NB, dtype=float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    cands = np.array([tr, m[0, 0], m[1, 1], m[2, 2]])
    i = int(np.argmax(cands))
    if i == 0:
        q0 = 0.5 * np.sqrt(1.0 + tr)
        q = np.array(
            [
                q0,
                (m[2, 1] - m[1, 2]) / (4 * q0),
                (m[0, 2] - m[2, 0]) / (4 * q0),
                (m[1, 0] - m[0, 1]) / (4 * q0),
            ]
        )
    elif i == 1:
        q1 = 0.5 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = np.array(
            [
                (m[2, 1] - m[1, 2]) / (4 * q1),
                q1,
                (m[0, 1] + m[1, 0]) / (4 * q1),
                (m[0, 2] + m[2, 0]) / (4 * q1),
            ]
        )
    elif i == 2:
        q2 = 0.5 * np.sqrt(1.0 - m[0, 0] + m[1, 1] - m[2, 2])
        q = np.array(
            [
                (m[0, 2] - m[2, 0]) / (4 * q2),
                (m[0, 1] + m[1, 0]) / (4 * q2),
                q2,
                (m[1, 2] + m[2, 1]) / (4 * q2),
            ]
        )
    else:
        q3 = 0.5 * np.sqrt(1.0 - m[0, 0] - m[1, 1] + m[2, 2])
        q = np.array(
            [
                (m[1, 0] - m[0, 1]) / (4 * q3),
                (m[0, 2] + m[2, 0]) / (4 * q3),
                (m[1, 2] + m[2, 1]) / (4 * q3),
                q3,
            ]
        )
    q = q if q[0] >= 0 else -q
    return q / np.linalg.norm(q)
