"""edl.harness.loop: overrides, rate checks, IMU model statistics, thrust allocation, summary."""

from __future__ import annotations

import math

import numpy as np
import pytest

from edl.config.scenario import load_scenario, scenario_with_overrides
from edl.errors import ScenarioError
from edl.harness.loop import Simulation, steps_per
from edl.harness.summary import RunSummary


def test_overrides_deep_merge_and_revalidate():
    sc = scenario_with_overrides(
        "mars-edl", {"wind": {"sigma_horizontal_mps": 3.0}, "nav": {"altimeter_sigma_m": 2.0}}
    )
    base = load_scenario("mars-edl")
    assert sc.wind.sigma_horizontal_mps == 3.0
    # the other keys of the merged section are kept (deep merge, not replacement)
    assert sc.wind.east_mps == base.wind.east_mps
    assert sc.nav["altimeter_sigma_m"] == 2.0


@pytest.mark.parametrize(
    "overrides, word",
    [
        ({"nav": {"altimeter_sigmaa_m": 2.0}}, "altimeter_sigmaa_m"),
        ({"winds": {}}, "winds"),
        ({"wind": {"sigma_horizontal_mps": -1.0}}, "sigma_horizontal_mps"),
        ({"guidance": {"tilt_max_deg": 120.0}}, "tilt_max_deg"),
        ({"link": {"faults": {"drop_rat": 0.1}}}, "drop_rat"),
    ],
)
def test_overrides_refuse_unknown_or_bad_keys(overrides, word):
    with pytest.raises(ScenarioError, match=word):
        scenario_with_overrides("mars-edl", overrides)


def test_rates_must_divide_the_physics_step():
    assert steps_per(50.0, 2_000_000, "x") == 10
    with pytest.raises(ScenarioError, match=r"\[nav\] altimeter_rate_hz = 3.0 Hz"):
        steps_per(3.0, 2_000_000, "[nav] altimeter_rate_hz")
    # refused before anything is built: 7 Hz is 71.4 physics steps of 2 ms
    sc = scenario_with_overrides("mars-edl", {"nav": {"altimeter_rate_hz": 7.0}})
    with pytest.raises(ScenarioError, match=r"altimeter_rate_hz = 7\.0 Hz"):
        Simulation(sc, nav_sensors="imu+alt")
    sc = scenario_with_overrides("mars-edl", {"link": {"rate_hz": 300.0}})
    with pytest.raises(ScenarioError, match=r"rate_hz = 300\.0 Hz"):
        Simulation(sc, nav_sensors="imu")


@pytest.fixture(scope="module")
def sim_imu():
    sim = Simulation(load_scenario("mars-edl"), nav_sensors="imu")
    yield sim
    sim.close()


def test_imu_noise_matches_the_density(sim_imu):
    """White noise of an n-step mean: sigma = density / sqrt(n dt) (velocity random walk definition)."""
    sim = sim_imu
    nc = sim.nav_cfg
    rng_state = sim.imu_rng.bit_generator.state
    b_a, b_g = sim.b_a.copy(), sim.b_g.copy()
    n = 10  # one 50 Hz nav tick of 2 ms steps
    f = np.array([sim._imu_sample(np.zeros(3), np.zeros(3), n)[0] - sim.b_a for _ in range(4000)])
    sim.imu_rng.bit_generator.state = rng_state
    sim.b_a, sim.b_g = b_a, b_g
    dt = n * sim.dt_ns * 1e-9
    expect = nc.accel_noise_density / math.sqrt(dt)
    # 4000 samples x 3 axes: the sample std is within 3 % of the truth (std error 1/sqrt(2N) = 0.65 %)
    assert np.std(f) == pytest.approx(expect, rel=0.03)


def test_allocation_gives_the_commanded_force_and_torque(sim_imu):
    """Throttles -> net force along z_B = T . z_B and the PD torque (independent lever-arm sums)."""
    from guidance.nav import NavEstimate

    sim = sim_imu
    q = np.array([math.cos(0.05), math.sin(0.05), 0.0, 0.0])  # 5.7 deg about x
    est = NavEstimate(0, np.zeros(3), np.zeros(3), q, np.zeros(3), np.zeros(3), np.eye(15))
    thrust = np.array([300.0, -200.0, 9000.0])
    u = sim._attitude_throttles(thrust, est, np.array([0.01, -0.02, 0.0]))
    assert np.all((u > 0) & (u < 1))  # no saturation in this case, so the allocation must be exact
    f = u * sim.t_max_engine
    from guidance.rotation import dcm_NB

    R = dcm_NB(q)
    assert f.sum() == pytest.approx(float(thrust @ R[:, 2]), rel=1e-12)
    pos = sim.world.engine_pos_B
    tau = np.cross(pos, np.outer(f, [0.0, 0.0, 1.0])).sum(axis=0)
    g = sim.gd_cfg
    e_b = R.T @ np.cross(R[:, 2], thrust / np.linalg.norm(thrust))
    wn, z = g.attitude_bandwidth_radps, g.attitude_damping
    want = sim.inertia * (wn**2 * e_b - 2 * z * wn * np.array([0.01, -0.02, 0.0]))
    np.testing.assert_allclose(tau[:2], want[:2], rtol=1e-9, atol=1e-9)


def test_summary_to_dict_is_json_safe():
    import json

    s = RunSummary("x", 1, "imu", False, 12.0, math.nan, 1.0, 0.0, 0, 0, 0, 3.0, 1.0, 0.5, None)
    d = s.to_dict()
    assert d["touchdown_speed_mps"] is None
    json.dumps(d)
    assert "NOT landed" in s.format()


def test_run_command_prints_the_summary_and_writes_the_report(tmp_path, capsys):
    from edl.cli import main

    rc = main(
        ["run", "mars-edl", "--sensors", "imu", "--max-sim-s", "2", "--out", str(tmp_path), "--no-progress"]
    )
    assert rc == 0
    out = capsys.readouterr().out
    assert "mars-edl seed 20260412 sensors imu" in out and "NOT landed" in out  # 2 s of an 11.5 km entry
    assert (tmp_path / "summary.json").is_file() and (tmp_path / "altitude.png").is_file()
