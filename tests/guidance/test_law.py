"""Powered-descent guidance: analytic optimum, constraints, closed-loop landings, MPC, fallbacks, inputs."""

from __future__ import annotations

import numpy as np
import pytest
from guidance_truth import fly_point_mass
from scipy.optimize import fsolve

from guidance.errors import GuidanceInputError, GuidanceSolveError
from guidance.law import (
    GuidanceConfig,
    PoweredDescentGuidance,
    attitude_for_thrust,
    zem_zev_acceleration,
)
from guidance.rotation import dcm_NB

# Açıkmeşe & Ploen (2007) example vehicle: 6 engines x 3.1 kN canted 27 deg, throttle 0.3..0.8.
T_MAX_ENGINES = 6 * 3100.0 * np.cos(np.radians(27.0))
VEHICLE = dict(m_wet_kg=1905.0, m_dry_kg=1505.0, thrust_min_N=0.3 * T_MAX_ENGINES, thrust_max_N=0.8 * T_MAX_ENGINES,
               isp_s=225.0)  # fmt: skip
# the law's defaults before they became the flown ones (edl.config.settings.GuidanceSettings): passed explicitly
LAW = dict(tilt_max_deg=45.0, terminal_height_m=0.0, plan_thrust_fraction=1.0)
VE = 225.0 * 9.80665


def _config(**kw) -> GuidanceConfig:
    return GuidanceConfig(**{**VEHICLE, **LAW, **kw})


G = 3.711


def thrust_arc(h, v, m, T, t):
    """Closed-form vertical flight under constant thrust T with mass depletion (rocket equation + gravity).

    v(t) = v0 - g t + ve ln(m0/m(t)),  h(t) = h0 + v0 t - g t^2/2 + ve (t - m(t)/mdot ln(m0/m(t)))."""
    mdot = T / VE
    mt = m - mdot * t
    lr = np.log(m / mt)
    return h + v * t - 0.5 * G * t * t + VE * (t - mt / mdot * lr), v - G * t + VE * lr, mt


def test_vertical_descent_matches_the_bang_bang_optimum():
    """1-D fuel-optimal soft landing with throttle bounds is min-thrust coast then max-thrust burn (Meditch
    1964). The switch and burn times solve h(tf) = 0, v(tf) = 0 in closed form; the NLP must reproduce them.
    Tolerances: the NLP holds the thrust per interval (one interval straddles the switch) and imposes the
    lower bound at each interval's end mass; at N = 40 that costs < 0.2 % fuel and < 0.3 % time of flight."""
    h0, v0, m0 = 1500.0, -60.0, 1905.0
    lo, hi = VEHICLE["thrust_min_N"], VEHICLE["thrust_max_N"]

    def residual(x):
        h1, v1, m1 = thrust_arc(h0, v0, m0, lo, x[0])
        h2, v2, _ = thrust_arc(h1, v1, m1, hi, x[1])
        return [h2, v2]

    ts, tb = fsolve(residual, [10.0, 20.0], xtol=1e-12)
    fuel = (lo * ts + hi * tb) / VE
    law = PoweredDescentGuidance(_config(n_intervals=40))
    plan = law.solve(0, (0, 0, h0), (0, 0, v0), m0, warm=False)
    print(f"analytic: coast {ts:.3f} s, burn {tb:.3f} s, fuel {fuel:.3f} kg; "
          f"NLP: tf {plan.tf_s:.3f} s, fuel {plan.fuel_kg:.3f} kg")  # fmt: skip
    assert plan.tf_s == pytest.approx(ts + tb, rel=3e-3)
    assert plan.fuel_kg == pytest.approx(fuel, rel=2e-3)
    assert plan.fuel_kg >= fuel * (1 - 1e-4)  # no discretisation can beat the continuous optimum
    # at a bound = within 1e-4: the interior-point barrier keeps iterates ~1e-5 inside active bounds.
    # The lower bound binds at each interval's end mass, the upper at its start mass.
    T = np.linalg.norm(plan.thrust_N, axis=1)
    at_min = np.isclose(np.linalg.norm(plan.u_N, axis=1) * plan.m_kg[1:], lo, rtol=1e-4)
    at_max = np.isclose(T, hi, rtol=1e-4)
    assert np.sum(~(at_min | at_max)) <= 1  # only the interval containing the switch is in between
    k_switch = np.argmax(at_max)
    assert np.all(at_min[:k_switch - 1]) and np.all(at_max[k_switch:])  # fmt: skip
    assert k_switch * plan.dt_s == pytest.approx(ts, abs=plan.dt_s)
    np.testing.assert_allclose(plan.thrust_N[:, :2], 0.0, atol=1e-3)  # vertical throughout


@pytest.fixture(scope="module")
def constrained():
    """A divert where the glide slope (25 deg), the tilt limit (45 deg) and both throttle bounds bind."""
    law = PoweredDescentGuidance(_config(glide_slope_deg=25.0, tilt_max_deg=45.0))
    r0, v0 = np.array([1500.0, 600.0, 1000.0]), np.array([20.0, -10.0, -30.0])
    return law, law.solve(0, r0, v0, 1905.0, warm=False), r0, v0


def test_solution_satisfies_constraints(constrained):
    law, plan, _, _ = constrained
    c = law.config
    T = np.linalg.norm(plan.thrust_N, axis=1)
    # thrust bounds hold at both ends of every interval (m decreases within it): 1e-6 relative = Ipopt tol
    T_end = np.linalg.norm(plan.u_N, axis=1) * plan.m_kg[1:]
    assert np.all(c.thrust_max_N * (1 + 1e-6) >= T) and np.all(T_end >= c.thrust_min_N * (1 - 1e-6))
    # lossless convexification: the slack is tight, |u| = sigma (the paper's theorem; Ipopt tol)
    np.testing.assert_allclose(np.linalg.norm(plan.u_N, axis=1), plan.sigma, rtol=1e-6)
    tilt = np.degrees(np.arccos(plan.u_N[:, 2] / np.linalg.norm(plan.u_N, axis=1)))
    assert tilt.max() <= 45.0 + 1e-4
    d = plan.r_N - law.target_N
    elev = np.degrees(np.arctan2(d[1:-1, 2], np.hypot(d[1:-1, 0], d[1:-1, 1])))
    assert elev.min() >= 25.0 - 1e-4
    assert np.sum(tilt > 45.0 - 1e-3) >= 3 and np.sum(elev < 25.0 + 1e-3) >= 1  # they do bind
    # both throttle bounds bind somewhere (1e-4: interior-point iterates stay ~1e-5 inside active bounds)
    assert (
        np.isclose(T, c.thrust_max_N, rtol=1e-4).any() and np.isclose(T_end, c.thrust_min_N, rtol=1e-4).any()
    )
    np.testing.assert_allclose(plan.r_N[-1], law.target_N, atol=1e-6)
    np.testing.assert_allclose(plan.v_N[-1], 0.0, atol=1e-6)
    assert plan.m_kg[-1] >= c.m_dry_kg
    # the plan's dynamics, independently: each interval re-flown from its node by RK4 on the continuous
    # model r' = v, v' = T/m + g, m' = -|T| / ve with the held thrust acceleration (T = u_k m(t)). RK4 at
    # 20 sub-steps is exact to ~1e-9 here; 1e-6 m, m/s and relative mass is the Ipopt tolerance scaled.
    g = law.config.gravity_N

    def rhs(y, u):
        T = u * y[6]
        return np.concatenate([y[3:6], T / y[6] + g, [-np.linalg.norm(T) / VE]])

    for k in range(len(plan.u_N)):
        y = np.concatenate([plan.r_N[k], plan.v_N[k], [plan.m_kg[k]]])
        h = plan.dt_s / 20
        for _ in range(20):
            k1 = rhs(y, plan.u_N[k])
            k2 = rhs(y + 0.5 * h * k1, plan.u_N[k])
            k3 = rhs(y + 0.5 * h * k2, plan.u_N[k])
            k4 = rhs(y + h * k3, plan.u_N[k])
            y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        np.testing.assert_allclose(y[0:3], plan.r_N[k + 1], atol=1e-6)
        np.testing.assert_allclose(y[3:6], plan.v_N[k + 1], atol=1e-6)
        np.testing.assert_allclose(y[6], plan.m_kg[k + 1], rtol=1e-6)


def test_constraints_change_the_solution(constrained):
    # Without the glide slope / tilt limits the same divert dips below 25 deg and tilts beyond 45 deg:
    # the constraints above are active, not vacuous.
    _, plan, r0, v0 = constrained
    free = PoweredDescentGuidance(_config(glide_slope_deg=0.0, tilt_max_deg=90.0))
    p = free.solve(0, r0, v0, 1905.0, warm=False)
    d = p.r_N[1:-1]
    assert np.degrees(np.arctan2(d[:, 2], np.hypot(d[:, 0], d[:, 1]))).min() < 24.0
    assert np.degrees(np.arccos(p.u_N[:, 2] / np.linalg.norm(p.u_N, axis=1))).max() > 46.0
    assert p.fuel_kg < plan.fuel_kg  # relaxing constraints cannot cost fuel


def test_mpc_lands_on_target_on_a_point_mass():
    # Perfect navigation, no disturbance: RK4 truth at 50 Hz with the commanded thrust. Residuals come
    # only from the 20 ms command sampling versus the plan's interval boundaries; the bar is 1 m / 0.1 m/s.
    law = PoweredDescentGuidance(_config())
    t, r, v, m, cmds = fly_point_mass(law, (1500.0, 500.0, 2000.0), (-75.0, 0.0, -100.0), 1905.0)
    print(f"landed after {t / 1e9:.2f} s: |dr| {np.linalg.norm(r):.2e} m, |dv| {np.linalg.norm(v):.2e} m/s, "
          f"fuel {1905 - m:.1f} kg, {law.solve_count} solves")  # fmt: skip
    assert np.linalg.norm(r) <= 1.0 and np.linalg.norm(v) <= 0.1
    assert cmds[-1].source == "touchdown" and law.fallback_count == 0
    assert law.solve_count >= 25  # re-solved at 1 Hz until the 3 s freeze
    # every command within the throttle and tilt bounds, attitude aligned with the thrust
    for cmd in cmds[::25]:
        n = np.linalg.norm(cmd.thrust_N)
        assert VEHICLE["thrust_min_N"] * (1 - 1e-9) <= n <= VEHICLE["thrust_max_N"] * (1 + 1e-9)
        assert cmd.throttle == pytest.approx(n / VEHICLE["thrust_max_N"])
        np.testing.assert_allclose(dcm_NB(cmd.q_BN_desired) @ [0, 0, 1.0], cmd.thrust_N / n, atol=1e-12)


def test_mpc_with_disturbances_lands_within_bounds():
    # Unmodelled acceleration (0.05 m/s^2 bias + 0.02 m/s^2 white gusts at 50 Hz), a +1 % thrust gain error
    # and an initial state off the nominal. The plan-tracking feedback and 1 Hz re-solves must still meet
    # the brief's 1 m / 0.1 m/s bar; open-loop over the 3 s freeze alone the same disturbance leaves
    # ~0.3 m/s (checked below by disabling the feedback).
    def run(floor_s):
        rng = np.random.default_rng(42)
        law = PoweredDescentGuidance(_config(tracking_tgo_floor_s=floor_s))
        out = fly_point_mass(
            law, (1400.0, 650.0, 2100.0), (-70.0, 8.0, -95.0), 1905.0, thrust_error=0.01,
            disturbance=lambda t: np.array([0.05, -0.03, 0.02]) + 0.02 * rng.standard_normal(3),
        )  # fmt: skip
        return law, out

    law, (_, r, v, _, _) = run(1.0)
    print(f"disturbed landing: |dr| {np.linalg.norm(r):.3f} m, |dv| {np.linalg.norm(v):.3f} m/s")
    assert np.linalg.norm(r) <= 1.0 and np.linalg.norm(v) <= 0.1
    assert law.fallback_count == 0
    _, (_, _, v_ol, _, _) = run(0.0)
    assert np.linalg.norm(v_ol) > 2 * np.linalg.norm(v)


def test_plan_thrust_margin_is_left_to_the_tracking_loop():
    # The plan's upper thrust bound is plan_thrust_fraction x the maximum; the commands (plan + tracking
    # feedback) may use the rest. With engines 2 % weak (an unmodelled shortfall) the 90 % plan still lands
    # within the brief's 1 m / 0.1 m/s, its plans never exceed 90 %, and the feedback commands above 90 %.
    law = PoweredDescentGuidance(_config(plan_thrust_fraction=0.9))
    plans = []
    solve = law.solve

    def spy(*a, **k):
        p = solve(*a, **k)
        plans.append(p)
        return p

    law.solve = spy
    _, r, v, _, cmds = fly_point_mass(
        law, (1500.0, 500.0, 2000.0), (-75.0, 0.0, -100.0), 1905.0, thrust_error=-0.02
    )
    t_max = VEHICLE["thrust_max_N"]
    plan_max = max(float(np.max(np.linalg.norm(p.thrust_N, axis=1))) for p in plans)
    cmd_max = max(float(np.linalg.norm(c.thrust_N)) for c in cmds)
    print(
        f"2 % weak engines, 90 % plan: |dr| {np.linalg.norm(r):.3f} m, |dv| {np.linalg.norm(v):.3f} m/s, "
        f"plan max {plan_max / t_max:.3f}, command max {cmd_max / t_max:.3f} of the maximum; "
        f"{len(plans)} plans, {law.fallback_count} failed minimum-fuel solves {law.fallback_reasons}"
    )
    assert np.linalg.norm(r) <= 1.0 and np.linalg.norm(v) <= 0.1
    assert plan_max <= 0.9 * t_max * (1 + 1e-4)  # the bound holds at each interval's start mass
    assert 0.91 * t_max < cmd_max <= t_max * (1 + 1e-9)


def test_recovery_comes_to_rest_as_near_the_target_as_the_propellant_allows():
    # A 15 km divert from 1.5 km is beyond 400 kg of propellant: the minimum-fuel problem fails and the
    # minimum-landing-error recovery (Blackmore et al. 2010) ends at rest at the gate height, short of the
    # target. Independent checks: (1) it spends the propellant down to the dry mass (a reachable boundary
    # point uses it all), (2) the minimum-fuel problem aimed at that end point is feasible, with the same
    # fuel to 0.5 %, and (3) closed loop, the MPC flies the recovery plans and stops there, at rest.
    law = PoweredDescentGuidance(_config())
    r0, v0 = (15000.0, 0.0, 1500.0), (-20.0, 0.0, -60.0)
    with pytest.raises(GuidanceSolveError):
        law.solve(0, r0, v0, 1905.0, warm=False)
    rec = law.solve(0, r0, v0, 1905.0, warm=False, problem="landing_error")
    end = rec.r_N[-1]
    print(
        f"recovery: ends {end.round(1).tolist()} m, {np.linalg.norm(end[:2]):.0f} m short, fuel {rec.fuel_kg:.1f} kg, "
        f"tf {rec.tf_s:.1f} s"
    )
    assert 1000.0 < np.linalg.norm(end[:2]) < 15000.0
    assert abs(end[2]) < 1e-6 and np.allclose(rec.v_N[-1], 0.0, atol=1e-6)
    assert rec.m_kg[-1] == pytest.approx(VEHICLE["m_dry_kg"], abs=0.5)
    shifted = PoweredDescentGuidance(_config(), target_N=end)
    to_end = shifted.solve(0, r0, v0, 1905.0, warm=False)
    assert to_end.fuel_kg == pytest.approx(rec.fuel_kg, rel=5e-3)
    mpc = PoweredDescentGuidance(_config())
    _, r, v, _m, cmds = fly_point_mass(mpc, r0, v0, 1905.0)
    print(
        f"closed loop: stops at {r.round(1).tolist()}, |v| {np.linalg.norm(v):.3f} m/s, {mpc.recovery_count} recovery plans"
    )
    assert mpc.recovery_count > 0 and "plan_recovery" in {c.source for c in cmds}
    assert np.linalg.norm(v) <= 0.1 and abs(r[2]) <= 1.0
    assert np.linalg.norm(r[:2] - end[:2]) <= 0.05 * np.linalg.norm(end[:2])
    with pytest.raises(GuidanceInputError, match="problem"):
        law.solve(0, r0, v0, 1905.0, problem="fastest")


def test_zem_zev_profile_lands_open_loop():
    # The energy-optimal profile is linear in time between a0 and af; integrated (RK4, exact for a
    # polynomial of degree 2) it must null position and velocity at t_go to rounding.
    r, v = np.array([800.0, -300.0, 1200.0]), np.array([-30.0, 10.0, -60.0])
    g = np.array([0, 0, -G])
    t_go = 40.0
    a0, af = zem_zev_acceleration(r, v, g, t_go)
    n = 400
    h = t_go / n

    def acc(t):
        return a0 + (af - a0) * t / t_go + g

    for k in range(n):
        t = k * h
        k1v, k2v, k4v = acc(t), acc(t + h / 2), acc(t + h)
        r = r + h * v + h * h / 6 * (k1v + 2 * k2v)
        v = v + h / 6 * (k1v + 4 * k2v + k4v)
    np.testing.assert_allclose(r, 0.0, atol=1e-8)
    np.testing.assert_allclose(v, 0.0, atol=1e-10)


def test_fallback_without_a_plan_is_counted_and_flies_zem_zev():
    # tf_max = 10 s cannot stop 100 m/s from 2 km (needs > 30 s): Ipopt reports infeasibility.
    law = PoweredDescentGuidance(_config(tf_max_s=10.0))
    with pytest.raises(GuidanceSolveError) as info:
        law.solve(0, (1500.0, 500.0, 2000.0), (-75.0, 0.0, -100.0), 1905.0)
    assert info.value.status != "Solve_Succeeded"
    # no recovery either: stopping at all needs more than 10 s
    cmd = law.step(0, (1500.0, 500.0, 2000.0), (-75.0, 0.0, -100.0), 1905.0)
    assert cmd.source == "zem_zev" and law.fallback_count == 2 and law.plan is None
    assert law.recovery_count == 0
    assert sum(law.fallback_reasons.values()) == 2
    assert sum(v for k, v in law.fallback_reasons.items() if k.startswith("recovery:")) == 1
    n = np.linalg.norm(cmd.thrust_N)
    assert VEHICLE["thrust_min_N"] - 1e-9 <= n <= VEHICLE["thrust_max_N"] + 1e-9
    # the next step within the period does not retry; the one after the period does (and is counted)
    law.step(500_000_000, (1490.0, 500.0, 1950.0), (-75.0, 0.0, -100.0), 1900.0)
    assert law.fallback_count == 2
    law.step(1_000_000_000, (1480.0, 500.0, 1900.0), (-75.0, 0.0, -100.0), 1895.0)
    assert law.fallback_count == 4


def test_fallback_to_previous_plan_on_iteration_limit():
    law = PoweredDescentGuidance(_config())
    first = law.step(0, (1500.0, 500.0, 2000.0), (-75.0, 0.0, -100.0), 1905.0)
    assert first.source == "plan" and law.solve_count == 1
    plan = law.plan
    # cripple the solver (one iteration cannot converge) to force a failed re-solve at t = 1 s
    crippled = PoweredDescentGuidance(_config(ipopt_max_iter=1))
    law._problems = crippled._problems  # same problem shapes, iteration limit 1 (both problems)
    r1, v1 = plan.state_at(1_000_000_000, law.config.gravity_N)
    assert plan.dt_s > 1.0  # t = 1 s lies in interval 0, where m(t) = m0 exp(-sigma_0 t / ve)
    m1 = float(plan.m_kg[0] * np.exp(-plan.sigma[0] * 1.0 / VE))
    cmd = law.step(1_000_000_000, r1, v1, m1)
    assert cmd.source == "plan_fallback"
    assert law.fallback_reasons == {
        "Maximum_Iterations_Exceeded": 1,
        "recovery:Maximum_Iterations_Exceeded": 1,
    }
    assert law.plan is plan  # the previous plan keeps flying
    k = plan.interval_at(1_000_000_000)
    # on the planned state the tracking correction is zero: the command is the plan's acceleration
    np.testing.assert_allclose(cmd.thrust_N, plan.u_N[k] * m1, rtol=1e-9)


def test_attitude_for_thrust():
    for t in ([0, 0, 5.0], [1.0, 2.0, 3.0], [-3.0, 0.5, 0.2]):
        q = attitude_for_thrust(np.array(t))
        np.testing.assert_allclose(dcm_NB(q) @ [0, 0, 1.0], np.array(t) / np.linalg.norm(t), atol=1e-12)


def test_bad_config_and_inputs():
    with pytest.raises(GuidanceInputError, match="m_dry_kg"):
        _config(**{"m_dry_kg": 2000.0})
    with pytest.raises(GuidanceInputError, match="thrust_min_N"):
        _config(**{"thrust_min_N": 20000.0})
    with pytest.raises(GuidanceInputError, match="tilt_max_deg"):
        _config(tilt_max_deg=0.0)
    with pytest.raises(GuidanceInputError, match="gravity_N"):
        _config(gravity_N=(0.1, 0.0, -3.7))
    with pytest.raises(GuidanceInputError, match="n_intervals"):
        _config(n_intervals=2)
    law = PoweredDescentGuidance(_config())
    with pytest.raises(GuidanceInputError, match="m_kg"):
        law.step(0, (0, 0, 100.0), (0, 0, 0.0), 2500.0)
    with pytest.raises(GuidanceInputError, match="r_BN_N must be finite"):
        law.step(0, (0, np.inf, 100.0), (0, 0, 0.0), 1900.0)
    with pytest.raises(GuidanceInputError, match="t_ns must be an integer"):
        law.step(0.0, (0, 0, 100.0), (0, 0, 0.0), 1900.0)
    with pytest.raises(GuidanceSolveError, match="no propellant"):
        law.solve(0, (0, 0, 100.0), (0, 0, 0.0), 1505.0)


def _fly_biased(law, r0, v0, m0, alt_bias_m, dt=0.02, t_max=200.0):
    """Point mass (semi-implicit Euler at 50 Hz) whose navigation altitude is off by ``alt_bias_m``; flies
    until the truth reaches the ground (z = 0). Returns the vertical speed at contact, m/s."""
    r, v, m = np.array(r0, float), np.array(v0, float), float(m0)
    g = np.array([0.0, 0.0, -G])
    for k in range(int(t_max / dt)):
        cmd = law.step(round(k * dt * 1e9), r + np.array([0.0, 0.0, alt_bias_m]), v, m)
        v = v + (cmd.thrust_N / m + g) * dt
        r = r + v * dt
        m -= np.linalg.norm(cmd.thrust_N) / VE * dt
        if r[2] <= 0.0:
            return -v[2], cmd.source
    return float("nan"), "no contact"


@pytest.mark.parametrize("bias", [-8.0, 8.0])
def test_terminal_descent_makes_touchdown_speed_independent_of_altitude_error(bias):
    # With a 20 m terminal gate the vehicle meets the ground at the terminal rate (0.75 m/s) whatever the
    # navigation's altitude error below 20 m; 0.1 m/s covers the velocity loop's settling (k = 1/s over
    # >= 12 s of terminal descent) and the 50 Hz integration.
    law = PoweredDescentGuidance(_config(terminal_height_m=20.0, terminal_rate_mps=0.75))
    vz, source = _fly_biased(law, (300.0, 100.0, 600.0), (-10.0, 0.0, -40.0), 1905.0, bias)
    assert source == "terminal"
    assert vz == pytest.approx(0.75, abs=0.1)
    # without the terminal phase the same +8 m error (navigation thinks it is higher than it is) crashes:
    # the plan ends 8 m below the ground, at speed
    if bias > 0:
        hard = PoweredDescentGuidance(_config())
        vz_hard, _ = _fly_biased(hard, (300.0, 100.0, 600.0), (-10.0, 0.0, -40.0), 1905.0, bias)
        assert vz_hard > 2.0


def test_terminal_config_validated():
    with pytest.raises(GuidanceInputError, match="plan_thrust_fraction"):
        _config(plan_thrust_fraction=0.3)  # 0.3 x max is below the 0.375 x max minimum
    with pytest.raises(GuidanceInputError, match="plan_thrust_fraction"):
        _config(plan_thrust_fraction=1.2)
    with pytest.raises(GuidanceInputError, match="terminal_rate_mps"):
        _config(terminal_height_m=20.0, terminal_rate_mps=0.0)
    law = PoweredDescentGuidance(_config(terminal_height_m=20.0), target_N=(5.0, 0.0, 1.0))
    np.testing.assert_allclose(law.target_N, [5.0, 0.0, 21.0])  # aim point = terminal gate
    np.testing.assert_allclose(law.landing_target_N, [5.0, 0.0, 1.0])
