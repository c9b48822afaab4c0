"""Shared closed-loop segment of the mars-edl scenario for the runner's tests and benchmark.

TERMINAL is the embedded scenario ``mars-edl-terminal`` (scenarios/mars-edl-terminal.toml: mars-edl from
2.6 km under a freshly deployed parachute to touchdown). The fast closed-loop tests fly it and share one
planned bank (cached by content hash); ``moc-sim run`` defaults to the full ``mars-edl`` descent.
"""

from edl.config.scenario import load_scenario

TERMINAL_NAME = "mars-edl-terminal"


def terminal_scenario():
    return load_scenario(TERMINAL_NAME)
