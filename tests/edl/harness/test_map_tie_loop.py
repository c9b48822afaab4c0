"""A tied onboard map and the optical device in the closed loop, in the default test command (issue 19,
items 3 and 5).

The onboard map's georeferencing is off by a tie of 3 m east: the terminal regression bank (planned on the
world) with every landmark moved to where a map with that tie has it (``p = q + d``: what a tie does to a
bank's geometry; the map's appearance differing too is ``test_map_in_loop.py``'s slow case, a bank planned
from an orbital product's texture), ``[map] kind = "orbital"`` with ``tie_east_m = 3`` (the truth, unknown
to the flight software, whose ``[nav] map_tie_sigma_m`` defaults to 3 m for an orbital map) and the MOC's
optical device (``[link] moc_device = "optical"``). The first 3 s are flown (the heat shield goes at 1 s,
the first fix at ~2.49 km), twice: with the map-tie states and without (``map_tie_sigma_m = 0``).

- The LOCK fixes carry the tie: their ground error against the world is 3 m (median within 0.6 m).
- Navigation cannot see the tie from the fixes (guidance.nav, "Map tie"): its estimate stays at 0 with the
  prior's 3 m, and the tie's variance adds to the position's east variance, ``σ_E² = σ_E,no-tie² + 3²``
  (within 5 %: the two runs gate the same fixes, so the rest of the covariance is the same), where the run
  without the states reports a position σ that does not contain the tie.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from correlator.bank import FilterBank
from edl.config.scenario import scenario_with_overrides
from edl.ground.cache import scenario_bank
from edl.harness.loop import fly
from edl.harness.report import tracking_summary
from edl.harness.telemetry import read_telemetry
from tests.edl.harness.sim_cases import terminal_scenario

SEED = 20260412
TIE_M = np.array([3.0, 0.0, 0.0])  # east, north, up


@pytest.fixture(scope="module")
def tied_bank():
    bank = scenario_bank(terminal_scenario())  # the regression tests' bank (cached on disk by content hash)
    entries = [
        replace(e, spec=replace(e.spec, r_LN_N=tuple(np.add(e.spec.r_LN_N, TIE_M)))) for e in bank.entries
    ]
    return FilterBank(entries, bank.ideal, bank.coded, creation=bank.creation)


def _fly(bank, tmp_path, name, nav):
    ov = {
        "link": {"moc_device": "optical"},
        "map": {"kind": "orbital", "tie_east_m": float(TIE_M[0])},
        "nav": nav,
    }
    sc = scenario_with_overrides(terminal_scenario(), ov)
    path = tmp_path / f"{name}.h5"
    s = fly(sc, bank=bank, seed=SEED, telemetry=path, max_sim_s=3.0)
    return s, read_telemetry(path)


@pytest.mark.gl
def test_a_map_tie_is_carried_by_the_fixes_and_kept_in_the_navigation_covariance(tied_bank, tmp_path):
    s, tel = _fly(tied_bank, tmp_path, "tie", {})
    s0, tel0 = _fly(tied_bank, tmp_path, "no_tie", {"map_tie_sigma_m": 0.0})
    fx = tel["moc_fixes"]
    err = np.asarray(fx["error_m"])[np.asarray(fx["state"]) == 1]
    print(s.format())
    assert err.size >= 20 and s.fixes_used >= 20
    assert np.median(err) == pytest.approx(TIE_M[0], abs=0.6)
    # the same fixes gated the same way in both runs (the covariances then differ by the tie alone)
    assert s.fixes_used == s0.fixes_used
    t = s.map_tie
    assert t is not None and s0.map_tie is None
    assert t["actual_m"] == [3.0, 0.0] and tel.attrs["map_tie"] == t
    np.testing.assert_allclose(t["sigma_m"], [3.0, 3.0], rtol=0.01)  # unobservable: the prior's
    assert np.all(np.abs(t["estimate_m"]) < 0.3)
    var_e = float(np.asarray(tel["nav"]["P_diag"])[-1][0])
    var_e0 = float(np.asarray(tel0["nav"]["P_diag"])[-1][0])
    print(f"east sigma: with tie states {var_e**0.5:.2f} m, without {var_e0**0.5:.2f} m, difference of variances "
          f"{var_e - var_e0:.2f} m^2 (tie^2 = 9)")  # fmt: skip
    assert var_e - var_e0 == pytest.approx(TIE_M[0] ** 2, rel=0.05)
    assert s.consistency["within_3sigma"][0] == 1.0  # east error within 3 sigma at every tick
    # the tracking report scores the correlator against the feature it was trained on (the tie undone:
    # its own error, a fraction of a pixel) and reports the map-position error (the tie) beside it
    tr = tracking_summary(tel)
    print(f"LOCK vs feature median {tr['median_px']:.2f} px, vs map {tr['map_tie']['median_m']:.2f} m")
    assert tr["median_px"] < 0.5
    assert tr["map_tie"]["median_m"] == pytest.approx(TIE_M[0], abs=0.6)
    fx = tel["moc_fixes"]
    gap_px = np.hypot(
        np.asarray(fx["u_true_px"]) - np.asarray(fx["u_feature_px"]),
        np.asarray(fx["v_true_px"]) - np.asarray(fx["v_feature_px"]),
    )  # a landmark's map pixel against its world pixel: the tie, seen from the camera (nadir within ~10 deg)
    gap_m = gap_px * np.asarray(fx["footprint_m"])
    assert np.median(gap_m[np.isfinite(gap_m)]) == pytest.approx(TIE_M[0], rel=0.1)
