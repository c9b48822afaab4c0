"""The harness: the co-simulation loop (``loop``), telemetry, reports, Monte Carlo campaigns and the
interactive viewer. It takes a filter bank and never plans one (that is ``edl.ground``). Imports:
``edl.avionics``, ``edl.truth``, ``edl.terrain``, ``edl.config``."""
