"""The runner's scenario tables ``[nav]``, ``[guidance]``, ``[link]``, ``[sensor]`` typed (schemas in
:mod:`edl.config.settings`, validated at load), and the one path that lays overrides on a scenario
(:func:`scenario_with_overrides`, with the one merge in :mod:`edl.config.scenario`)."""

from __future__ import annotations

from typing import Any

from edl.config.scenario import Scenario, scenario_with_overrides
from edl.config.settings import (
    SENSOR_EFFECTS,
    GuidanceSettings,
    LinkSettings,
    NavSettings,
    SensorSettings,
    Tables,
    validate_tables,
)


def settings_of(scenario: Scenario) -> dict[str, Any]:
    """The runner's typed tables ``{"nav", "guidance", "link", "sensor"}`` (validated at load)."""
    t = scenario.tables
    return {"nav": t.nav, "guidance": t.guidance, "link": t.link, "sensor": t.sensor}


__all__ = [
    "SENSOR_EFFECTS",
    "GuidanceSettings",
    "LinkSettings",
    "NavSettings",
    "SensorSettings",
    "Tables",
    "scenario_with_overrides",
    "settings_of",
    "validate_tables",
]
