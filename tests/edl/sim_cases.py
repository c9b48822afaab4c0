"""Shared closed-loop segment of the mars-edl scenario for the runner's tests and benchmark.

TERMINAL is the embedded scenario ``mars-edl-terminal`` (scenarios/mars-edl-terminal.toml: mars-edl from
2.6 km under a freshly deployed parachute to touchdown), the default of ``moc-sim run``. Tests, the benchmark
and the README's main job fly the same scenario, so they share one planned bank (cached by content hash).
"""

from edl.scenario import load_scenario

TERMINAL_NAME = "mars-edl-terminal"


def terminal_scenario():
    return load_scenario(TERMINAL_NAME)
