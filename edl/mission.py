"""End to end, at the top of ``edl/``: the pre-launch bank from the ground segment's cache, then the flight
(or the Monte Carlo campaign) in the harness.

:func:`run_scenario` is what ``moc-sim run`` calls; :func:`run_campaign` what ``moc-sim campaign`` calls.
The bank is planned for the *nominal* scenario (the one given before ``overrides``, with only the
``[bank]``, ``[terrain]`` and ``[camera]`` overrides applied: a pre-launch bank does not know the
dispersions; ``edl.ground.cache.bank_scenario``).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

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


def run_campaign(scenario: Scenario | str | Path, runs: int, **kwargs) -> _campaign.CampaignResult:
    """``edl.harness.campaign.run_campaign`` with the nominal's pre-launch bank planned (or taken from the
    cache) once, before the runs, when the MOC flies and no ``run_fn`` / ``bank_dir`` is given."""
    sc = load_scenario(scenario) if isinstance(scenario, str | Path) else scenario
    moc = "moc" in kwargs.get("nav_sensors", "imu+alt+moc")
    if moc and kwargs.get("run_fn") is None and kwargs.get("bank_dir") is None:
        kwargs["bank_dir"] = scenario_bank_dir(
            bank_scenario(sc, None), progress=kwargs.get("progress", False)
        )
    return _campaign.run_campaign(sc, runs, **kwargs)


__all__ = ["run_campaign", "run_scenario"]
