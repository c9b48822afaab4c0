"""End to end, at the top of ``edl/``: the pre-launch bank from the ground segment's cache, then the flight
(or the Monte Carlo campaign) in the harness.

:func:`run_scenario` is what ``moc-sim run`` calls; :func:`run_campaign` what ``moc-sim campaign`` calls.
The bank is planned for the *nominal* scenario (the one given before ``overrides``, with only the
``[bank]``, ``[terrain]`` and ``[camera]`` overrides applied: a pre-launch bank does not know one run's
draws; ``edl.ground.cache.bank_scenario``); a campaign's bank covers the landing ellipse of its delivery
dispersion (:func:`campaign_bank_scenario`), as a mission's pre-launch bank covers its ellipse.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from edl.config.bank import BANK_COVERS
from edl.config.scenario import Scenario, load_scenario
from edl.errors import ScenarioError
from edl.ground.cache import bank_scenario, scenario_bank, scenario_bank_dir
from edl.harness import campaign as _campaign
from edl.harness.loop import NAV_SENSORS, fly
from edl.harness.summary import RunSummary


def run_scenario(
    scenario: Scenario | str,
    *,
    overrides: Mapping | None = None,
    nav_sensors: str = "imu+alt+moc",
    progress: bool = False,
    bank=None,
    **fly_options,
) -> RunSummary:
    """Fly ``scenario`` (a Scenario, a name or a .toml path) closed loop: :func:`edl.harness.loop.fly`, whose
    other keyword arguments (``seed``, ``telemetry``, ``report_dir``, ``max_sim_s``) pass through.

    ``bank``: a ``correlator.bank.FilterBank`` to fly instead of the scenario's planned one (tests,
    studies); with the MOC and no bank, the nominal's bank comes from the cache (planned on first use,
    with a progress bar when ``progress``).
    """
    if nav_sensors not in NAV_SENSORS:
        raise ScenarioError(f"nav_sensors = {nav_sensors!r}: expected one of {list(NAV_SENSORS)}")
    base = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    if "moc" in nav_sensors and bank is None:
        bank = scenario_bank(bank_scenario(base, overrides), progress=progress)
    return fly(
        base, bank=bank, overrides=overrides, nav_sensors=nav_sensors, progress=progress, **fly_options
    )


ELLIPSE_MAX_LANDMARKS_PER_BAND = 32
"""``[bank] max_landmarks_per_band`` of a campaign's ellipse bank (unless the scenario sets more): the
greedy cover of the ellipse's flights takes as many landmarks as keep two in view from every one of them."""

ELLIPSE_MAX_FILTERS = 1024
"""``[bank] max_filters`` of a campaign's ellipse bank (unless the scenario sets more)."""


def campaign_bank_scenario(scenario: Scenario, dispersions, cover: str = "ellipse") -> Scenario:
    """The scenario a campaign's one pre-launch bank is planned for.

    ``cover = "ellipse"`` (default): the campaign's delivery dispersion is the landing ellipse the bank
    covers (``[bank] ellipse_sigma_m`` = ``dispersions.along_track_m, cross_track_m``, unless the scenario
    sets its own ellipse; ``edl.ground.plan``, item 1), with room for the landmarks that takes
    (:data:`ELLIPSE_MAX_LANDMARKS_PER_BAND`, :data:`ELLIPSE_MAX_FILTERS`). ``"nominal"``: the nominal
    flight's bank (the one ``moc-sim run`` flies), for comparison. A zero delivery dispersion plans the
    nominal's bank either way."""
    from edl.config.bank import BankPlanConfig
    from edl.config.scenario import scenario_with_overrides

    if cover not in BANK_COVERS:
        raise ScenarioError(f"bank cover = {cover!r}: expected one of {list(BANK_COVERS)}")
    base = bank_scenario(scenario, None)
    cfg = BankPlanConfig.from_dict(base.bank)
    sigma = (float(dispersions.along_track_m), float(dispersions.cross_track_m))
    if cover == "nominal" or any(cfg.ellipse_sigma_m) or not any(sigma):
        return base
    return scenario_with_overrides(
        base,
        {
            "bank": {
                "ellipse_sigma_m": list(sigma),
                "max_landmarks_per_band": max(cfg.max_landmarks_per_band, ELLIPSE_MAX_LANDMARKS_PER_BAND),
                "max_filters": max(cfg.max_filters, ELLIPSE_MAX_FILTERS),
            }
        },
    )


def run_campaign(
    scenario: Scenario | str | Path, runs: int, *, bank_cover: str = "ellipse", **kwargs
) -> _campaign.CampaignResult:
    """``edl.harness.campaign.run_campaign`` with the one pre-launch bank planned (or taken from the cache)
    before the runs, when the MOC flies and no ``run_fn`` / ``bank_dir`` is given: over the campaign's
    landing ellipse (``bank_cover = "ellipse"``, default) or the nominal flight alone
    (:func:`campaign_bank_scenario`)."""
    sc = load_scenario(scenario) if isinstance(scenario, str | Path) else scenario
    moc = "moc" in kwargs.get("nav_sensors", "imu+alt+moc")
    if moc and kwargs.get("run_fn") is None and kwargs.get("bank_dir") is None:
        disp = kwargs.get("dispersions") or _campaign.Dispersions()
        kwargs["bank_dir"] = scenario_bank_dir(
            campaign_bank_scenario(sc, disp, bank_cover), progress=kwargs.get("progress", False)
        )
    return _campaign.run_campaign(sc, runs, **kwargs)


__all__ = ["BANK_COVERS", "campaign_bank_scenario", "run_campaign", "run_scenario"]
