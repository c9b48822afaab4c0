"""Truth models: the MuJoCo world, the Mars environment, the EDL phase sequencer, and the sensors'
truth side (IMU, radar altimeter, the flight camera and its image-degradation chain).

Truth is read only here, by telemetry and by the harness; flight software (``guidance/``, the GN&C side of
the link) sees measurements only. Imports: ``edl.terrain``, ``edl.config``, ``edl.errors``.
"""
