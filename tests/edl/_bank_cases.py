"""A tiny scenario shared by the bank-planning and descent tests.

The seed's prescribed descent without spin or coning (one rotation sector per band), over the small test
pyramid (three 128² levels, 512 m -> 32 m grid, texture 2 texels per cell), planned and flown only over the
segment 3900 -> 3000 m: one band of ratio 1.3 (the default band ratio), about 20 frames at 10 Hz.
"""

from __future__ import annotations

SMALL_TERRAIN = {
    "grid_size": 128,
    "texture_factor": 2,
    "n_levels": 3,
    "coarsest_spacing_m": 512.0,
    "backdrop_width_px": 128,
}
H_LO, H_HI = 3000.0, 3900.0

TOML = f"""
[scenario]
name = "tiny-bank"
seed = 7
[sim]
camera_rate_hz = 10.0
moc_rate_hz = 10.0
duration_s = 70.0
[trajectory]
mode = "prescribed"
start_altitude_m = 55000.0
end_altitude_m = 20.0
initial_descent_speed_mps = 7000.0
start_east_m = 2000.0
start_north_m = -1500.0
spin_rate_dps = 0.0
coning_deg = 0.0
coning_rate_dps = 0.0
[terrain]
grid_size = 128
texture_factor = 2
n_levels = 3
coarsest_spacing_m = 512.0
backdrop_width_px = 128
[bank]
min_altitude_m = {H_LO}
n_val = 4
"""
