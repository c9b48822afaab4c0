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


# ---------------------------------------------------------------------------------------------- closed loop
@dataclass(frozen=True)
class LandingCase:
    """One closed-loop landing: parachute descent (navigation only), then powered descent to the site origin.

    Truth: point mass (3-DOF translation) with a slowly swaying attitude that carries the IMU and a nadir
    camera; under the parachute the non-gravitational acceleration relaxes the velocity to ``v_chute``
    (1/``tau_chute_s``) plus gusts; after ``t_ignite_s`` it is thrust/mass plus ``disturbance_mps2``.
    Navigation starts with the error ``nav_error_m`` (truth minus estimate) and covariance ``nav_sigma``.
    """

    name: str
    seed: int
    r0: tuple[float, float, float] = (-200.0, 400.0, 6000.0)
    v_chute: tuple[float, float, float] = (20.0, -8.0, -65.0)
    tau_chute_s: float = 5.0
    gust_mps2: float = 0.05
    t_ignite_s: float = 60.0
    nav_error_m: tuple[float, float, float] = (2400.0, -1800.0, 0.0)  # 3 km
    nav_sigma_pos_m: tuple[float, float, float] = (2000.0, 2000.0, 300.0)
    disturbance_mps2: tuple[float, float, float] = (0.03, -0.02, 0.0)
    fix_sigma_px: float = 0.5
    fix_rate_hz: float = 2.0
    fix_latency_ns: int = 150_000_000
    fix_outage_s: tuple[float, float] | None = None
    altimeter_rate_hz: float = 10.0


@dataclass
class LandingResult:
    horizontal_error_m: float
    vertical_error_m: float
    touchdown_speed_mps: float
    fuel_kg: float
    fixes_used: int
    fixes_rejected: int
    nav_error_at_ignition_m: float
    fallbacks: int


def fly_closed_loop(case: LandingCase, sensors: str, law, *, imu=None, cam=None) -> LandingResult:
    """Fly ``case`` with navigation fed by ``sensors``: "imu", "imu+alt" or "imu+alt+moc".

    The guidance ``law`` (:class:`guidance.law.PoweredDescentGuidance`) is driven from the navigation
    estimate predicted to each 50 Hz tick, and its thrust acts on the truth. The flight software's mass
    estimate equals the truth (perfect actuator; the mass follows the commanded thrust).
    """
    from guidance.nav import NavConfig, NavFilter, RadarAltimeter

    rng = np.random.default_rng(case.seed)
    imu = imu or ImuNoise(2e-3, 1e-4, 1e-4, 1e-6)
    cam = cam or nadir_camera(30.0)
    alt = RadarAltimeter([0.0, 0.0, -1.0], 1.0)
    use_alt, use_moc = "alt" in sensors, "moc" in sensors
    cfg = NavConfig(imu=imu, camera=cam if use_moc else None, altimeter=alt if use_alt else None)
    lm = landmark_grid(9000.0, 400.0)
    dt_ns = 20_000_000
    dt = dt_ns * 1e-9
    r, v = np.array(case.r0, float), np.array(case.v_chute, float)
    q = np.array([1.0, 0.0, 0.0, 0.0])
    m = m_est = law.config.m_wet_kg
    ba, bg = rng.standard_normal(3) * 5e-3, rng.standard_normal(3) * 1e-5
    sig0 = np.array(
        [*case.nav_sigma_pos_m, 5.0, 5.0, 5.0, 2e-3, 2e-3, 2e-3, 5e-3, 5e-3, 5e-3, 1e-5, 1e-5, 1e-5]
    )
    e_v = rng.standard_normal(3) * 1.0
    nav = NavFilter(cfg, 0, r - np.array(case.nav_error_m), v - e_v, q, np.diag(sig0**2))
    k_fix = round(1.0 / case.fix_rate_hz / dt)
    k_alt = round(1.0 / case.altimeter_rate_hz / dt)
    pending: list[tuple[int, int, list]] = []
    nav_err_ign = float("nan")
    t_ns, k = 0, 0
    while True:
        t = t_ns * 1e-9
        w_B = np.array([0.05 * np.sin(0.8 * t), 0.04 * np.cos(0.7 * t), 0.02])
        if t < case.t_ignite_s:
            a_ng = np.array([0.0, 0.0, 3.711]) + (np.array(case.v_chute) - v) / case.tau_chute_s
            a_ng = a_ng + rng.standard_normal(3) * case.gust_mps2
            thrust = np.zeros(3)
        else:
            est = nav.estimate(t_ns)
            if np.isnan(nav_err_ign):
                nav_err_ign = float(np.linalg.norm(r - est.r_BN_N))
            cmd = law.step(t_ns, est.r_BN_N, est.v_BN_N, m_est)
            if cmd.source == "touchdown":
                break
            thrust = cmd.thrust_N
            a_ng = thrust / m + np.array(case.disturbance_mps2)
        # IMU sample at t_ns (held over the coming step), then truth over the step
        R = dcm_NB(q)
        f_B = R.T @ a_ng
        nav.imu(t_ns, f_B + ba + rng.standard_normal(3) * imu.accel_noise_density / np.sqrt(dt),
                w_B + bg + rng.standard_normal(3) * imu.gyro_noise_density / np.sqrt(dt))  # fmt: skip
        if use_alt and k % k_alt == 0 and k and r[2] > 5.0:  # altimeter dead band below 5 m
            d = R @ alt.beam_B
            nav.altimeter(t_ns, -r[2] / d[2] + rng.standard_normal() * alt.sigma_m)
        outage = case.fix_outage_s is not None and case.fix_outage_s[0] <= t < case.fix_outage_s[1]
        if use_moc and k % k_fix == 0 and k and not outage and r[2] > 50.0:
            sig = case.fix_sigma_px * (1.0 + rng.random())  # per-fix covariance varies (PSR-like)
            fixes = landmark_fixes(rng, cam, r, q, lm, sig, max_fixes=6)
            pending.append((t_ns, t_ns + case.fix_latency_ns, fixes))
        for item in [p for p in pending if p[1] <= t_ns]:
            nav.landmarks(item[0], item[2])
            pending.remove(item)
        # truth step: the specific force is held in the body frame over the step (the engine holds the
        # commanded acceleration: thrust ∝ m over 20 ms), mass falls as m' = -m |T/m| / ve
        h = dt / 4
        dq_half, dq = quat_exp(0.5 * h * w_B), quat_exp(h * w_B)
        for _ in range(4):
            a = dcm_NB(quat_mul(q, dq_half)) @ f_B + G_N
            r = r + v * h + 0.5 * a * h * h
            v = v + a * h
            q = quat_mul(q, dq)
        m *= np.exp(-np.linalg.norm(thrust) / m * dt / (law.config.isp_s * 9.80665))
        m_est = m  # flight-software mass from the commanded thrust (perfect actuator)
        t_ns += dt_ns
        k += 1
        if t > case.t_ignite_s + law.config.tf_max_s:
            raise RuntimeError(f"{case.name}: no touchdown within tf_max after ignition")
    c = nav.counters
    return LandingResult(
        horizontal_error_m=float(np.hypot(r[0], r[1])),
        vertical_error_m=float(r[2]),
        touchdown_speed_mps=float(np.linalg.norm(v)),
        fuel_kg=float(law.config.m_wet_kg - m),
        fixes_used=c["landmark_accepted"],
        fixes_rejected=sum(c[key] for key in c if key.startswith("landmark_rejected")),
        nav_error_at_ignition_m=nav_err_ign,
        fallbacks=law.fallback_count,
    )
