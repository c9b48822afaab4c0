"""Speed of the flight software: MPC guidance solves and navigation filter steps (CPU wall time).

Prints, in one process so the ratios share the machine's state:
- guidance (N = 30 and 40): NLP build time, the first cold solve, then an MPC descent at 1 Hz (perfect
  navigation, the state advanced along each plan): ms per warm-started solve (median, p90, max), Ipopt
  iterations, and the ratio against the first cold solve; plus cold solves of the same states for reference;
- navigation: µs per IMU propagation, per MOC frame of 6 fixes, per fix arriving 150 ms late (replay).

Usage: ``python benchmarks/bench_guidance.py [--quick]`` or ``python -m benchmarks.bench_guidance [--quick]``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from guidance.law import GuidanceConfig, PoweredDescentGuidance
from guidance.nav import ImuNoise, LandmarkFix, NavConfig, NavFilter, PinholeCamera

T_MAX = 6 * 3100.0 * np.cos(np.radians(27.0))


def bench_guidance(n_intervals: int) -> None:
    cfg = GuidanceConfig(
        m_wet_kg=1905.0, m_dry_kg=1505.0, thrust_min_N=0.3 * T_MAX, thrust_max_N=0.8 * T_MAX, isp_s=225.0,
        n_intervals=n_intervals,
    )  # fmt: skip
    t0 = time.perf_counter()
    law = PoweredDescentGuidance(cfg)
    build_ms = (time.perf_counter() - t0) * 1e3
    r, v, m = np.array([1500.0, 500.0, 2000.0]), np.array([-75.0, 0.0, -100.0]), 1905.0
    t_ns = 0
    states, warm_ms, iters = [], [], []
    first = None
    while True:
        plan = law.solve(t_ns, r, v, m, warm=True)
        law.plan = plan
        if first is None:
            first = plan.solve_time_s * 1e3
        else:
            warm_ms.append(plan.solve_time_s * 1e3)
            iters.append(plan.iterations)
        states.append((t_ns, r.copy(), v.copy(), m))
        if plan.tf_s <= cfg.freeze_tgo_s + 1.0:
            break
        t_ns += 1_000_000_000
        r, v = plan.state_at(t_ns, cfg.gravity_N)
        k = plan.interval_at(t_ns)
        tau = (t_ns - plan.t0_ns) * 1e-9 - k * plan.dt_s
        m = float(plan.m_kg[k] * np.exp(-plan.sigma[k] * tau / cfg.exhaust_velocity))
    cold_ms = []
    for t, rs, vs, ms in states[1:]:
        cold = PoweredDescentGuidance(cfg)
        cold_ms.append(cold.solve(t, rs, vs, ms, warm=False).solve_time_s * 1e3)
    med = statistics.median(warm_ms)
    p90 = float(np.percentile(warm_ms, 90))
    print(
        f"guidance N={n_intervals}: build {build_ms:.1f} ms; first cold solve {first:.1f} ms; "
        f"MPC {len(warm_ms)} warm solves median {med:.1f} ms (p90 {p90:.1f}, max {max(warm_ms):.1f}), "
        f"{statistics.median(iters):.0f} iterations median; ratio warm/first-cold {med / first:.2f}; "
        f"cold solves of the same states median {statistics.median(cold_ms):.1f} ms "
        f"(warm/cold {med / statistics.median(cold_ms):.2f})"
    )


def bench_nav(n_steps: int) -> None:
    f = 256.0 / np.tan(np.radians(15.0))
    R_BC = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])
    cam = PinholeCamera(f, f, 256.0, 256.0, 512, 512, R_BC, np.zeros(3))
    cfg = NavConfig(imu=ImuNoise(2e-3, 1e-4, 1e-4, 1e-6), camera=cam)
    P0 = np.diag([50.0] * 3 + [1.0] * 3 + [2e-3] * 3 + [5e-3] * 3 + [1e-5] * 3) ** 2
    nav = NavFilter(cfg, 0, [0, 0, 8000.0], [0, 0, -50.0], [1, 0, 0, 0], P0)
    dt_ns = 20_000_000
    f_B, w_B = np.array([0.0, 0.0, 3.711]), np.array([0.01, 0.0, 0.02])
    t0 = time.perf_counter()
    for k in range(1, n_steps + 1):
        nav.imu(k * dt_ns, f_B, w_B)
    per_imu = (time.perf_counter() - t0) / n_steps * 1e6
    est = nav.estimate()
    lms = [np.array([dx, dy, 0.0]) + est.r_BN_N * [1, 1, 0] for dx in (-200, 0, 200) for dy in (-150, 150)]
    fixes = []
    for L in lms:
        uv = cam.project(est.r_BN_N, np.eye(3), L)[0]
        fixes.append(LandmarkFix(uv, L, np.eye(2) * 0.25))
    reps = 50
    t0 = time.perf_counter()
    for _ in range(reps):
        nav.landmarks(nav.t_ns, fixes)
    per_frame = (time.perf_counter() - t0) / reps * 1e6
    t_ns = nav.t_ns
    late_times = []
    for _ in range(reps):
        for i in range(1, 9):
            nav.imu(t_ns + i * dt_ns, f_B, w_B)
        t_ns += 8 * dt_ns
        t0 = time.perf_counter()
        nav.landmarks(t_ns - 150_000_000, fixes)
        late_times.append(time.perf_counter() - t0)
    per_late = statistics.median(late_times) * 1e6
    print(
        f"navigation: IMU propagation {per_imu:.0f} µs/sample ({1e6 / per_imu:.0f} samples/s); "
        f"MOC frame of 6 fixes {per_frame:.0f} µs; fix 150 ms late at 50 Hz IMU {per_late:.0f} µs "
        f"({per_late / per_frame:.1f}x an on-time frame)"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="N = 30 only and fewer navigation steps")
    args = parser.parse_args()
    for n in (30,) if args.quick else (30, 40):
        bench_guidance(n)
    bench_nav(500 if args.quick else 3000)


if __name__ == "__main__":
    main()
