"""Scenario files: embedded scenarios load, bad input raises ScenarioError naming the field, seeds are stable."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from edl.config.scenario import (
    DEFAULT_SCENARIO,
    available_scenarios,
    load_scenario,
    parse_scenario,
    scenario_with_overrides,
    scenario_with_tables,
)
from edl.errors import ScenarioError

MINIMAL = '[scenario]\nname = "t"\nseed = 1\n'


def test_embedded_scenarios_load():
    names = available_scenarios()
    assert {"mars-edl", "seed-fast-descent"} <= set(names)
    assert DEFAULT_SCENARIO == "mars-edl"
    edl = load_scenario()
    assert edl.name == "mars-edl" and edl.trajectory.mode == "dynamic"
    seed = load_scenario("seed-fast-descent")
    # The paper's numbers (paper, Fig. 2 text): start ~55 km, ~7 km/s downward; camera 30 deg, 512 x 512.
    assert seed.trajectory.mode == "prescribed"
    assert seed.trajectory.start_altitude_m == 55_000.0
    assert seed.trajectory.initial_descent_speed_mps == 7000.0
    assert (seed.camera.fovy_deg, seed.camera.width, seed.camera.height) == (30.0, 512, 512)
    # MSL-class stack: entry 3300 kg with the parachute, DGB 21.5 m, Cd 0.6.
    assert edl.vehicle.entry_mass_kg + edl.parachute.mass_kg == pytest.approx(3300.0)
    assert (edl.parachute.diameter_m, edl.parachute.cd) == (21.5, 0.6)


def test_load_by_path_and_unknown_name(tmp_path):
    p = tmp_path / "x.toml"
    p.write_text(MINIMAL)
    assert load_scenario(p).name == "t"
    with pytest.raises(ScenarioError, match=r"no embedded scenario.*mars-edl"):
        load_scenario("no-such-scenario")


@pytest.mark.parametrize(
    ("text", "section", "key"),
    [
        ("[camera]\nfovy = 30\n", "[camera]", "fovy"),
        ("[wind]\nsigma_mps = 2\n", "[wind]", "sigma_mps"),
        ('[trajectory]\nmode = "prescribed"\nstart_altitude = 1\n', "[trajectory]", "start_altitude"),
        ("[phases.truth_descent]\ngain = 1\n", "[phases]", "truth_descent.gain"),
        ("[bogus]\na = 1\n", "[bogus]", ""),
    ],
)
def test_unknown_keys_are_named(text, section, key):
    with pytest.raises(ScenarioError) as err:
        parse_scenario(MINIMAL + text)
    msg = str(err.value)
    assert section in msg and "unknown" in msg
    assert f"'{key}'" in msg if key else True


def test_pass_through_tables_kept_as_dicts():
    # kept as given (model_dump() is the file's data), validated at load (tests/edl/config/test_tables.py)
    sc = parse_scenario(
        MINIMAL
        + "[sensor.detector]\nread_noise_e = 5.0\n[bank]\nn_val = 4\n"
        + "[nav]\ninitial_position_sigma_m = [1, 2, 3]\n"
    )
    assert sc.sensor == {"detector": {"read_noise_e": 5.0}}
    assert sc.bank == {"n_val": 4} and sc.nav == {"initial_position_sigma_m": [1, 2, 3]}


def test_rate_that_does_not_divide_the_step_is_refused():
    # 7 Hz: period 142857142.857 ns, not an integer, let alone a multiple of 2 ms.
    with pytest.raises(
        ScenarioError, match=r"camera_rate_hz = 7.0 Hz does not divide.*physics_step_ns = 2000000"
    ):
        parse_scenario(MINIMAL + "[sim]\nphysics_step_ns = 2000000\ncamera_rate_hz = 7.0\n")
    # 300 Hz at 2 ms: integer-free period 3333333.33 ns; 400 Hz: 2.5 ms = 1.25 steps.
    with pytest.raises(ScenarioError, match="nav_rate_hz"):
        parse_scenario(MINIMAL + "[sim]\nphysics_step_ns = 2000000\nnav_rate_hz = 400.0\n")
    # A rate faster than the physics rate is < 1 step per tick.
    with pytest.raises(ScenarioError, match="guidance_rate_hz"):
        parse_scenario(MINIMAL + "[sim]\nphysics_step_ns = 2000000\nguidance_rate_hz = 1000.0\n")
    ok = parse_scenario(MINIMAL + "[sim]\nphysics_step_ns = 2000000\ncamera_rate_hz = 20.0\n")
    assert ok.sim.steps_per_tick("camera_rate_hz") == 25  # 50 ms / 2 ms


def test_camera_that_the_offscreen_buffer_cannot_hold():
    with pytest.raises(
        ScenarioError, match=r"\[camera\].*width = 512 px does not fit.*offscreen_width = 256"
    ):
        parse_scenario(MINIMAL + "[camera]\nwidth = 512\noffscreen_width = 256\n")
    with pytest.raises(ScenarioError, match=r"\[camera\] width = 20000.*8192"):
        parse_scenario(MINIMAL + "[camera]\nwidth = 20000\n")


def test_bad_values_name_field_and_value():
    with pytest.raises(ScenarioError, match=r"\[parachute\] diameter_m = -3.0.*in \(0, 200\] m"):
        parse_scenario(MINIMAL + "[parachute]\ndiameter_m = -3.0\n")
    with pytest.raises(ScenarioError, match=r"\[wind\].*strictly increasing"):
        parse_scenario(
            MINIMAL + "[wind]\naltitudes_m = [0, 10, 5]\neast_mps = [0, 0, 0]\nnorth_mps = [0, 0, 0]\n"
        )
    with pytest.raises(ScenarioError, match=r"\[trajectory\].*end_altitude_m"):
        parse_scenario(
            MINIMAL + '[trajectory]\nmode = "prescribed"\nstart_altitude_m = 100\nend_altitude_m = 200\n'
        )
    with pytest.raises(ScenarioError, match=r"\[scenario\]: missing key 'seed'"):
        parse_scenario('[scenario]\nname = "t"\n')
    with pytest.raises(ScenarioError, match="not valid TOML"):
        parse_scenario("[scenario\n")


def test_component_rngs_depend_on_seed_and_name_only():
    a = parse_scenario(MINIMAL)
    b = parse_scenario(MINIMAL + "[sensor]\nthumbnail_every = 3\n")  # a different scenario body, same seed
    np.testing.assert_array_equal(a.rng("wind").standard_normal(8), b.rng("wind").standard_normal(8))
    assert not np.array_equal(a.rng("wind").standard_normal(8), a.rng("sensor").standard_normal(8))
    c = parse_scenario(MINIMAL.replace("seed = 1", "seed = 2"))
    assert not np.array_equal(a.rng("wind").standard_normal(8), c.rng("wind").standard_normal(8))
    # The documented derivation, computed independently: SeedSequence([seed, blake2b-64(name) little-endian]).
    digest = int.from_bytes(hashlib.blake2b(b"wind", digest_size=8).digest(), "little")
    ref = np.random.default_rng(np.random.SeedSequence([1, digest])).standard_normal(8)
    np.testing.assert_array_equal(a.rng("wind").standard_normal(8), ref)


def test_with_overrides_revalidates():
    sc = load_scenario("mars-edl")
    assert sc.with_overrides(sim={"duration_s": 5.0}).sim.duration_s == 5.0
    with pytest.raises(ScenarioError, match="camera_rate_hz"):
        sc.with_overrides(sim={"camera_rate_hz": 3.0})


def test_extends_lays_tables_over_the_base(tmp_path):
    # the embedded variant states only what differs from mars-edl
    from edl.config.scenario import load_scenario

    base = load_scenario("mars-edl")
    term = load_scenario("mars-edl-terminal")
    assert term.name == "mars-edl-terminal" and term.trajectory.altitude_m == 2600.0
    # the terminal segment overrides only the aerodynamic model of [vehicle] (drag_only, see its header)
    assert term.vehicle == base.vehicle.model_copy(update={"aero_model": "drag_only"})
    assert base.vehicle.aero_model == "tables" and term.sim == base.sim and term.seed == base.seed
    # a user variant of a variant, and a cycle refused with the chain named
    (tmp_path / "mine.toml").write_text(
        'extends = "mars-edl-terminal"\n[scenario]\nname = "mine"\nseed = 7\n'
    )
    mine = load_scenario(tmp_path / "mine.toml")
    assert mine.seed == 7 and mine.trajectory.altitude_m == 2600.0
    (tmp_path / "a.toml").write_text(f'extends = "{tmp_path / "b.toml"}"\n')
    (tmp_path / "b.toml").write_text(f'extends = "{tmp_path / "a.toml"}"\n')
    with pytest.raises(ScenarioError, match="cycle"):
        load_scenario(tmp_path / "a.toml")


def test_issue22_config_messages(tmp_path, monkeypatch):
    """Empty file, binary file, a string for a number, non-finite and absurd values: ScenarioError naming
    the key; a relative ``extends`` resolves against the extending file's folder, not the working directory."""
    empty = tmp_path / "empty.toml"
    empty.write_text("# nothing\n")
    with pytest.raises(ScenarioError, match="is empty"):
        load_scenario(empty)
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe\x00\x01")
    with pytest.raises(ScenarioError, match="not a text file"):
        load_scenario(binary)
    with pytest.raises(ScenarioError, match=r"\[bank\] min_altitude_m = 'low'"):
        parse_scenario(MINIMAL + '[bank]\nmin_altitude_m = "low"\n')
    for table, line in [("trajectory", "east_m = nan"), ("trajectory", "heading_deg = inf"),
                        ("guidance", "solve_period_s = inf"), ("nav", "initial_position_error_m = [nan, 0, 0]"),
                        ("wind", "east_mps = [nan, 1, 1, 1]"), ("terrain", "fbm_rms_dh_m = inf"),
                        ("trajectory", "altitude_m = 1e9"), ("sim", "physics_step_ns = 100_000_000")]:  # fmt: skip
        key = line.split(" =")[0]
        with pytest.raises(ScenarioError, match=rf"\[{table}\]\.? ?{key}.*(finite|in [\[(])"):
            parse_scenario(MINIMAL + f"[{table}]\n{line}\n")
    sub = tmp_path / "sub"
    sub.mkdir()
    (sub / "base.toml").write_text(MINIMAL + "[sim]\nduration_s = 123.0\n")
    (sub / "variant.toml").write_text('extends = "base.toml"\n[sim]\nnav_rate_hz = 25.0\n')
    monkeypatch.chdir(tmp_path)  # not the files' folder
    sc = load_scenario(sub / "variant.toml")
    assert sc.sim.duration_s == 123.0 and sc.sim.nav_rate_hz == 25.0
    (sub / "bad.toml").write_text('extends = "nope.toml"\n')
    with pytest.raises(ScenarioError, match=r"nope\.toml.*extending file's folder"):
        load_scenario(sub / "bad.toml")


def test_scenario_with_tables_replaces_a_whole_section():
    """An overlay keeps the dynamic trajectory's keys, which the prescribed mode refuses; replacing the
    section switches the mode (the map-quality benchmark's low window)."""
    prescribed = {"mode": "prescribed", "start_altitude_m": 150.0, "end_altitude_m": 20.0,
                  "initial_descent_speed_mps": 10.0}  # fmt: skip
    with pytest.raises(ScenarioError):
        scenario_with_overrides(load_scenario("mars-edl-terminal"), {"trajectory": prescribed})
    sc = scenario_with_tables("mars-edl-terminal", {"trajectory": prescribed})
    assert sc.trajectory.mode == "prescribed" and sc.trajectory.start_altitude_m == 150.0
    assert sc.tables.nav == load_scenario("mars-edl-terminal").tables.nav  # the rest as it was
    with pytest.raises(ScenarioError, match=r"unknown section\(s\) \['trajectroy'\]"):
        scenario_with_tables("mars-edl-terminal", {"trajectroy": prescribed})
