"""The paper's own run (issue 18): seed-fast-descent, 55 km at 7 km/s with a 45 deg/s spin, its 8-filter
bank and the optical correlation model in the loop.

Fast regression: the first 4 s of the run (55 -> 33 km, 40 frames, half a turn of spin), the scenario as
shipped (``[link] moc_device = "optical"``: input SLM, pupil, filter-SLM leakage, misalignment, detector
noise and ADC) with its planned bank (``edl.ground.cache``: planned once, on disk). Bars, from the
telemetry against truth (the landmarks projected with the true camera pose):

- the bank is the paper's size: <= 8 filters for 55 km -> 20 m, and the device's worst frame fits its
  input-SLM budget (counted per frame);
- lock: every covered frame after the tracker's M-of-N start is locked on the site, each LOCK fix within
  3 px (no false lock);
- fix error (LOCK, px): median <= 0.5, p95 <= 2 (the issue's bars; the paper reports 1-3 px);
- navigation acquires from its 2 km prior on the first band's two landmarks (the prior is 3 km off) and
  ends the window within 60 m (the fixes are ~0.1 px of 57 m px; the attitude's 2 mrad at 55 km is 110 m,
  which the two landmarks' geometry resolves only gradually).

The whole run (62 s simulated, ~4-6 min here) is ``benchmarks/seed_run.py`` and the opt-in
``full_descent`` test below.
"""

from __future__ import annotations

import numpy as np
import pytest

from edl.config.bank import BankPlanConfig
from edl.config.scenario import load_scenario
from edl.ground.cache import scenario_bank
from edl.harness.report import tracking_summary, truth_position_at
from edl.harness.telemetry import read_telemetry
from edl.mission import run_scenario

WINDOW_S = 4.0


@pytest.fixture(scope="module")
def seed_case(gl, tmp_path_factory):
    sc = load_scenario("seed-fast-descent")
    bank = scenario_bank(sc)
    tel = tmp_path_factory.mktemp("seed_run") / "t.h5"
    s = run_scenario(sc, bank=bank, max_sim_s=WINDOW_S, telemetry=tel)
    return sc, bank, s, read_telemetry(tel)


def test_the_bank_is_the_papers_size_and_fits_the_input_slm(seed_case):
    sc, bank, _, tel = seed_case
    cfg = BankPlanConfig.from_dict(sc.bank)
    assert len(bank) <= 8
    lo = min(e.spec.band_m[0] for e in bank.entries)
    hi = max(e.spec.band_m[1] for e in bank.entries)
    assert lo <= cfg.min_altitude_m * 1.01 and hi >= 0.99 * 55_000.0  # 55 km -> 20 m
    assert all(e.spec.virtual for e in bank.entries)
    dev = tel.attrs["moc_device"]
    assert dev["input_demand"] <= dev["input_budget"]
    n_in = np.asarray(tel["moc_frames"]["inputs"])
    assert n_in.max() <= dev["input_budget"] and n_in.sum() == dev["inputs_run"]


def test_locks_on_the_site_through_the_spin_with_the_optical_device(seed_case):
    tel = seed_case[3]
    t = tracking_summary(tel)
    assert t["covered_frames"] >= 38
    assert t["handoff_gap_frames"] == 0, t["gaps"]
    start = sum(g["frames"] for g in t["gaps"] if g["start_gap"])
    assert start <= 3  # the tracker's M-of-N confirmation
    assert t["correct"] * t["covered_frames"] >= t["covered_frames"] - start
    assert t["median_px"] <= 0.5 and t["p95_px"] <= 2.0, t
    # the spin really is in the window: the true image rotation sweeps more than 150 deg
    R = np.asarray(tel["frames"]["R_NC"])
    yaw = np.unwrap(np.arctan2(R[:, 1, 0], R[:, 0, 0]))
    assert np.degrees(np.ptp(yaw)) > 150.0


def test_navigation_acquires_from_the_2_km_prior(seed_case):
    _, _, s, tel = seed_case
    c = s.consistency
    assert tel.attrs["counters"]["acquisitions"] >= 1 and s.fixes_used >= 20
    assert c["first_fix_height_m"] is not None and c["first_fix_height_m"] > 50_000.0
    nv = tel["nav"]
    err = np.linalg.norm(nv["r_BN_N"] - truth_position_at(tel["truth"], nv["t_ns"]), axis=1)
    assert err[0] > 2000.0  # the prior really was off
    assert err[-1] < 60.0, err[-1]


@pytest.mark.full_descent
@pytest.mark.parametrize("seed", [2004, 1, 2])
def test_the_whole_run_meets_the_papers_bars(gl, seed, tmp_path):
    """The issue's bars on the whole run (55 km -> 20 m), per seed: lock in >= 99 % of the covered frames
    and no hand-off gap; LOCK fix error per tracking band median <= 0.5 px and p95 <= 2 px; every Table 1
    row the run covers (50 km, 10 km, 1 km) with measured fixes; navigation within 1 m at 20 m. In-sample:
    the motion is prescribed, so every seed flies the profile the bank was planned on (the seeds change
    the sensor and detector noise)."""
    from edl.harness.report import table1_rows

    sc = load_scenario("seed-fast-descent")
    s = run_scenario(sc, seed=seed, bank=scenario_bank(sc), telemetry=tmp_path / "t.h5")
    tel = read_telemetry(tmp_path / "t.h5")
    t = tracking_summary(tel)
    assert t["locked"] >= 0.99 and t["handoff_gap_frames"] == 0, t["gaps"]
    for b in t["bands"]:
        assert b["median_px"] <= 0.5 and b["p95_px"] <= 2.0, b
    rows = {r["height_m"]: r for r in table1_rows(tel, sc.camera.fovy_deg, sc.camera.width)}
    for h in (50_000.0, 10_000.0, 1_000.0):
        assert rows[h]["fixes"] > 0 and rows[h]["median_error_px"] is not None
    assert s.nav_error_final_m <= 1.0, s
