"""The closed loop with the onboard map ≠ the world and the optical device on (issue 19, item 5).

A bank for the first band of mars-edl-terminal (2.5 → 1.8 km) is planned from an orbital map product
(``[map] kind = "orbital"``: 0.25 m ground sampling, the default PSF and noise, and an orthorectification
tie error of 3 m east), the MOC correlates through the optical model (``[link] moc_device = "optical"``),
and the first 3 s are flown (the heat shield goes at 1 s). The flight camera sees the world, so every
landmark the MOC reports is where the map has it, 3 m from where the world has it: the LOCK fixes' error
against the truth, in metres on the ground (telemetry ``moc_fixes/error_m``), is the tie error (median
within 0.6 m), and a common offset, not scatter (90 % within 1 m of it). With the map = the world the
same fixes' error is the fix noise alone (0.19 m median at this height: 0.08 px x 2.1-2.6 m/px, the camera's
ground sampling 2 h tan(15 deg) / 512 at 2.0-2.5 km; benchmarks/bench_map_quality.py, docs/map_quality.md).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from edl.config.scenario import load_scenario, scenario_with_overrides
from edl.harness.loop import fly
from edl.harness.telemetry import read_telemetry

SEED = 20260412
TIE_EAST_M = 3.0


def _bank(sc):
    from edl.ground.plan import build_bank, plan_bank, terrain_levels

    levels = terrain_levels(sc)
    plan = plan_bank(sc, levels, altitude_range_m=(1800.0, math.inf))
    bank, _, _ = build_bank(sc, levels, plan=plan)
    return bank


def _lock_fix_errors_m(path) -> np.ndarray:
    """Ground error (m) of each LOCK fix: its pixel against the landmark's true pixel in that frame, times
    the frame's ground sampling (telemetry ``moc_fixes/error_m``)."""
    fx = read_telemetry(path)["moc_fixes"]
    return np.asarray(fx["error_m"])[np.asarray(fx["state"]) == 1]


@pytest.mark.gl
@pytest.mark.slow
def test_a_map_tie_error_appears_as_that_offset_in_the_fixes_with_the_optical_device(tmp_path):
    base = load_scenario("mars-edl-terminal")
    ov = {
        "link": {"moc_device": "optical"},
        "map": {"kind": "orbital", "gsd_m": 0.25, "tie_east_m": TIE_EAST_M},
    }
    sc = scenario_with_overrides(base, ov)
    s = fly(sc, bank=_bank(sc), seed=SEED, telemetry=tmp_path / "orbital.h5", max_sim_s=3.0)
    assert s.fixes_received > 10
    err = _lock_fix_errors_m(tmp_path / "orbital.h5")
    print(f"LOCK fixes {err.size}: error median {np.median(err):.2f} m, p10 {np.percentile(err, 10):.2f}, "
          f"p90 {np.percentile(err, 90):.2f} m")  # fmt: skip
    assert err.size >= 10
    assert np.median(err) == pytest.approx(TIE_EAST_M, abs=0.6)  # the tie error, whole
    # a common offset, not scatter: 90 % of the fixes within 1 m of it (the map = world case's fix noise at
    # this height is 0.19 m median, 0.08 px x 2.1-2.6 m/px: docs/map_quality.md)
    assert np.percentile(np.abs(err - np.median(err)), 90) < 1.0
