"""edl.harness.loop: overrides, rate checks, IMU model statistics, thrust allocation, summary."""

from __future__ import annotations

import math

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
