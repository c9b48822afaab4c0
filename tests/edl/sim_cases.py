"""Shared closed-loop segments of the mars-edl scenario for the runner's tests.

TERMINAL: the mars-edl scenario from 2.6 km under a freshly deployed parachute (80 m/s, 80 deg down,
150 m west / 50 m north of the target): parachute deploy at t = 0, heat-shield separation 1 s later (the
camera and the altimeter start), backshell separation at 2 km (~7.5 s), powered descent from ~1.9 km
(~8.5 s) to touchdown (~55 s). Everything else (wind, vehicle, IMU errors, the 3 km initial navigation
error of [nav]) is the scenario's. The bank is planned for this segment down to 80 m.
"""

TERMINAL = {
    "trajectory": {
        "altitude_m": 2600.0,
        "east_m": -150.0,
        "north_m": 50.0,
        "speed_mps": 80.0,
        "flight_path_angle_deg": -80.0,
    },
    "phases": {"heatshield_delay_s": 1.0},
    "bank": {"min_altitude_m": 80.0},
}
