"""The embedded scenarios (``*.toml``), shipped as package data: ``edl.config.scenario.SCENARIO_DIR``."""
