"""Truth models for the guidance tests (the tests' "world"; independent of the filter's integrator).

- :func:`simulate_imu_truth`: rigid body with piecewise-constant true specific force and body rate over each
  IMU interval, integrated with 4 midpoint sub-steps (exact rotation increments) (the filter uses one mid-interval step), IMU samples
  with white noise and random-walk biases drawn from a seeded generator.
- :func:`landmark_fixes`: true pixel of map landmarks through the same pinhole geometry, plus pixel noise.
- :func:`fly_point_mass`: 3-DOF point mass with mass depletion under commanded thrust (RK4), for the law.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from guidance.nav import ImuNoise, LandmarkFix, PinholeCamera
from guidance.rotation import dcm_NB, quat_exp, quat_mul

G_N = np.array([0.0, 0.0, -3.711])


@dataclass
class ImuTruth:
    t_ns: np.ndarray  # (K,) sample times
    r: np.ndarray  # (K, 3) true position at each sample time
    v: np.ndarray
    q: np.ndarray  # (K, 4) scalar-first q_BN
    ba: np.ndarray
    bg: np.ndarray
    f_meas: np.ndarray  # (K, 3) IMU specific force held over [t_k, t_k+1)
    w_meas: np.ndarray


def simulate_imu_truth(
    rng: np.random.Generator,
    *,
    duration_s: float,
    imu_dt_ns: int,
    r0: np.ndarray,
    v0: np.ndarray,
    q0: np.ndarray,
    accel_N: Callable[[float], np.ndarray],
    omega_B: Callable[[float], np.ndarray],
    imu: ImuNoise,
    ba0: np.ndarray,
    bg0: np.ndarray,
    substeps: int = 4,
    noise: bool = True,
) -> ImuTruth:
    """Truth trajectory with the non-gravitational acceleration ``accel_N(t)`` (m/s^2, site frame, sampled at
    the start of each interval and held in the body frame) and body rate ``omega_B(t)`` (rad/s)."""
    K = round(duration_s * 1e9 / imu_dt_ns) + 1
    dt = imu_dt_ns * 1e-9
    out = {k: np.zeros((K, 3)) for k in ("r", "v", "ba", "bg", "f", "w")}
    qs = np.zeros((K, 4))
    r, v, q = np.array(r0, float), np.array(v0, float), np.array(q0, float)
    ba, bg = np.array(ba0, float), np.array(bg0, float)
    sd_a = imu.accel_noise_density / np.sqrt(dt)
    sd_g = imu.gyro_noise_density / np.sqrt(dt)
    for k in range(K):
        t = k * dt
        f_B = dcm_NB(q).T @ accel_N(t)
        w_B = np.asarray(omega_B(t), float)
        out["r"][k], out["v"][k], qs[k], out["ba"][k], out["bg"][k] = r, v, q, ba, bg
        na = rng.standard_normal(3) * sd_a if noise else 0.0
        ng = rng.standard_normal(3) * sd_g if noise else 0.0
        out["f"][k] = f_B + ba + na
        out["w"][k] = w_B + bg + ng
        h = dt / substeps
        dq_half, dq = quat_exp(0.5 * h * w_B), quat_exp(h * w_B)  # constant rate: exact increments
        for _ in range(substeps):
            a = dcm_NB(quat_mul(q, dq_half)) @ f_B + G_N
            r = r + v * h + 0.5 * a * h * h
            v = v + a * h
            q = quat_mul(q, dq)
        if noise:
            ba = ba + rng.standard_normal(3) * imu.accel_bias_rw * np.sqrt(dt)
            bg = bg + rng.standard_normal(3) * imu.gyro_bias_rw * np.sqrt(dt)
    t_ns = np.arange(K, dtype=np.int64) * imu_dt_ns
    return ImuTruth(t_ns, out["r"], out["v"], qs, out["ba"], out["bg"], out["f"], out["w"])


def landmark_fixes(
    rng: np.random.Generator,
    cam: PinholeCamera,
    r_BN_N: np.ndarray,
    q_BN: np.ndarray,
    landmarks_N: np.ndarray,
    sigma_px: float,
    *,
    max_fixes: int = 8,
) -> list[LandmarkFix]:
    """Noisy pixel fixes of the map landmarks that fall inside the image (first ``max_fixes`` by distance
    from the image centre). The true projection is computed here from first principles."""
    R_NB = dcm_NB(q_BN)
    p_C = ((landmarks_N - r_BN_N) @ R_NB - cam.r_CB_B) @ cam.R_BC  # rows: R_BC^T (R_NB^T d - r_CB)
    z = p_C[:, 2]
    front = z > cam.min_depth_m
    zs = np.where(front, z, 1.0)
    uv = np.stack([cam.fx * p_C[:, 0] / zs + cam.cx, cam.fy * p_C[:, 1] / zs + cam.cy], axis=1)
    ok = front & (uv[:, 0] >= 0) & (uv[:, 0] <= cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] <= cam.height)
    idx = np.flatnonzero(ok)
    idx = idx[np.argsort(np.hypot(uv[idx, 0] - cam.cx, uv[idx, 1] - cam.cy), kind="stable")][:max_fixes]
    return [
        LandmarkFix(
            uv[i] + rng.standard_normal(2) * sigma_px, landmarks_N[i], np.eye(2) * sigma_px**2, int(i)
        )
        for i in idx
    ]


def nadir_camera(fov_deg: float = 30.0, size: int = 512) -> PinholeCamera:
    """A camera looking along body -z (down when level), image u along body +x, v along body -y."""
    f = 0.5 * size / np.tan(np.radians(0.5 * fov_deg))
    R_BC = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])  # columns: camera axes in B
    return PinholeCamera(f, f, size / 2, size / 2, size, size, R_BC, np.array([0.0, 0.1, -0.5]))


def landmark_grid(half_width_m: float, spacing_m: float) -> np.ndarray:
    """Flat-ground (z = 0) landmark map on a square grid centred on the site (m)."""
    xs = np.arange(-half_width_m, half_width_m + 1e-9, spacing_m)
    X, Y = np.meshgrid(xs, xs)
    return np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], axis=1)


def point_mass_rk4(r, v, m, thrust_N, dt, isp_s, g_N=G_N, disturbance=None):
    """One RK4 step of r' = v, v' = T/m + g + d, m' = -|T| / (Isp g0) with constant thrust T (N)."""
    mdot = -np.linalg.norm(thrust_N) / (isp_s * 9.80665)
    disturbance = np.zeros(3) if disturbance is None else disturbance

    def f(y):
        return np.concatenate([y[3:6], thrust_N / y[6] + g_N + disturbance, [mdot]])

    y = np.concatenate([r, v, [m]])
    k1 = f(y)
    k2 = f(y + 0.5 * dt * k1)
    k3 = f(y + 0.5 * dt * k2)
    k4 = f(y + dt * k3)
    y = y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return y[0:3], y[3:6], float(y[6])


def fly_point_mass(law, r0, v0, m0, *, dt_ns=20_000_000, t_max_s=200.0, disturbance=None, thrust_error=0.0):
    """Fly the guidance law closed-loop on the point mass (perfect navigation) until the planned touchdown.

    ``disturbance(t, rng)`` (m/s^2) adds an unmodelled acceleration; ``thrust_error`` scales the realised
    thrust (actuator gain error). Returns (t_ns, r, v, m, commands).
    """
    r, v, m = np.array(r0, float), np.array(v0, float), float(m0)
    t = 0
    cmds = []
    while t < t_max_s * 1e9:
        cmd = law.step(t, r, v, m)
        cmds.append(cmd)
        if cmd.source == "touchdown":
            break
        h_ns = min(dt_ns, cmd.t_go_ns)
        d = np.zeros(3) if disturbance is None else disturbance(t * 1e-9)
        r, v, m = point_mass_rk4(r, v, m, cmd.thrust_N * (1.0 + thrust_error), h_ns * 1e-9, law.config.isp_s,
                                 disturbance=d)  # fmt: skip
        t += h_ns
    return t, r, v, m, cmds
