"""Every scenario table is validated at load: an unknown key or a wrong type fails naming the table, the key
(and the known keys); each knob has one default; the one merge path."""

from __future__ import annotations

import dataclasses

import pytest

from correlator.tracker import TrackerConfig
from edl.config.scenario import (
    available_scenarios,
    load_scenario,
    merge_tables,
    parse_scenario,
    scenario_with_overrides,
)
from edl.config.settings import GuidanceSettings, NavSettings, settings_of
from edl.errors import ScenarioError
from guidance.law import GuidanceConfig

# (table, a known key of it, a value of the wrong type for that key)
TABLES = [
    ("scenario", "seed", '"oops"'),
    ("sim", "duration_s", '"oops"'),
    ("vehicle", "lander_mass_kg", '"oops"'),
    ("parachute", "cd", '"oops"'),
    ("environment", "gravity_mps2", '"oops"'),
    ("wind", "turbulence", '"oops"'),
    ("phases", "deploy_mach", '"oops"'),
    ("trajectory", "altitude_m", '"oops"'),
    ("camera", "width", '"oops"'),
    ("sensor", "thumbnail_every", '"oops"'),
    ("terrain", "seed", '"oops"'),
    ("bank", "band_ratio", '"oops"'),
    ("link", "psr_threshold", '"oops"'),
    ("guidance", "tilt_max_deg", '"oops"'),
    ("nav", "gyro_noise_density", '"oops"'),
    ("link.faults", "drop_rate", '"oops"'),
    ("sensor.detector", "bits", '"oops"'),
]


def _variant(table: str, line: str) -> str:
    return f'extends = "mars-edl"\n[{table}]\n{line}\n'


@pytest.mark.parametrize("table, key, _bad", TABLES, ids=[t[0] for t in TABLES])
def test_unknown_key_names_table_key_and_known_keys(table, key, _bad):
    with pytest.raises(ScenarioError) as info:
        parse_scenario(_variant(table, "no_such_knob = 1"), source="t.toml")
    msg = str(info.value)
    assert msg.startswith("scenario t.toml:"), msg
    assert f"[{table}]" in msg and "no_such_knob" in msg, msg
    assert "known keys" in msg and key in msg, msg


@pytest.mark.parametrize("table, key, bad", TABLES, ids=[t[0] for t in TABLES])
def test_wrong_type_names_table_and_key(table, key, bad):
    with pytest.raises(ScenarioError) as info:
        parse_scenario(_variant(table, f"{key} = {bad}"), source="t.toml")
    msg = str(info.value)
    assert f"[{table}]" in msg and key in msg and "oops" in msg, msg


def test_every_effect_sub_table_is_checked():
    for name in ("haze", "spin", "jitter", "defocus", "specks", "detector"):
        with pytest.raises(ScenarioError, match=rf"\[sensor\.{name}\] unknown key 'bogus'"):
            parse_scenario(_variant(f"sensor.{name}", "bogus = 1"))
    with pytest.raises(ScenarioError, match=r"\[sensor\.haze\].*veil"):
        parse_scenario(_variant("sensor.haze", "veil = 2.0"))  # out of range: the config's own check


def test_link_fault_ranges_checked_at_load():
    with pytest.raises(ScenarioError, match=r"\[link\.faults\].*drop_rate"):
        parse_scenario(_variant("link.faults", "drop_rate = 1.5"))


def test_embedded_scenarios_load_with_typed_tables():
    names = available_scenarios()
    assert {"mars-edl", "mars-edl-terminal", "seed-fast-descent"} <= set(names)
    for name in names:
        sc = load_scenario(name)
        st = settings_of(sc)
        assert set(st) == {"nav", "guidance", "link", "sensor"}
        assert st["nav"] is sc.tables.nav and sc.tables.bank is not None and sc.tables.terrain is not None
        assert isinstance(sc.nav, dict) and isinstance(sc.bank, dict)  # the raw tables, as given


def test_model_dump_keeps_the_raw_tables():
    sc = parse_scenario(_variant("nav", "altimeter_sigma_m = 2.0"))
    assert sc.model_dump()["nav"] == {"altimeter_sigma_m": 2.0}  # not the typed defaults
    assert sc.tables.nav.altimeter_sigma_m == 2.0


def test_one_default_per_knob():
    gc = {
        f.name: f.default for f in dataclasses.fields(GuidanceConfig) if f.default is not dataclasses.MISSING
    }
    gs = GuidanceSettings()
    shared = set(GuidanceSettings.model_fields) & set(gc)
    assert {"tilt_max_deg", "terminal_height_m", "plan_thrust_fraction"} <= shared
    for name in shared:
        assert getattr(gs, name) == gc[name], name
    assert gs.solve_period_s * 1e9 == gc["solve_period_ns"]
    assert NavSettings().psr_sigma_c_px == TrackerConfig().psr_sigma_c


def test_merge_tables_merges_tables_and_replaces_arrays():
    base = {"a": {"x": 1, "y": [1, 2]}, "b": [1], "c": 1}
    over = {"a": {"y": [3]}, "b": [2, 3], "d": {"z": [0]}}
    out = merge_tables(base, over)
    assert out == {"a": {"x": 1, "y": [3]}, "b": [2, 3], "c": 1, "d": {"z": [0]}}
    out["a"]["y"].append(9)
    out["d"]["z"].append(9)
    assert over == {"a": {"y": [3]}, "b": [2, 3], "d": {"z": [0]}} and base["a"]["y"] == [1, 2]


def test_with_overrides_and_scenario_with_overrides_agree():
    sc = load_scenario("mars-edl")
    over = {"link": {"faults": {"drop_rate": 0.1}}, "phases": {"truth_descent": {"time_constant_s": 9.0}}}
    a = sc.with_overrides(**over)
    b = scenario_with_overrides(sc, over)
    assert a.model_dump() == b.model_dump()
    assert a.phases.truth_descent.max_descent_speed_mps == sc.phases.truth_descent.max_descent_speed_mps
    assert a.tables.faults.drop_rate == 0.1
    with pytest.raises(ScenarioError, match=r"\[nav\] unknown key 'gyro_nose_density'"):
        sc.with_overrides(nav={"gyro_nose_density": 1e-4})
