"""A tiny scenario shared by the bank-planning and descent tests.

The paper's prescribed descent without spin or coning (one rotation sector per band), over a small pyramid
(four 128² levels, 128 m -> 2 m grid, 4 texels per cell: the finest level is 254 m wide with 0.5 m texels),
planned and flown only over the segment 300 -> 231 m: one band of ratio 1.3 (the default band ratio),
about 20 frames at 10 Hz. There the 0.5 m texel is 1.6 px of the camera's 0.31 m/px ground sampling and the
footprint (161 m x 1.25 coverage) fits the finest level; the 4 x 4 texel test pyramid of the terrain tests
would be 4x coarser than the pixels at any altitude its finest level covers, a featureless blur.
"""

from __future__ import annotations

H_LO, H_HI = 231.0, 300.0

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
texture_factor = 4
n_levels = 4
coarsest_spacing_m = 128.0
backdrop_width_px = 128
[bank]
min_altitude_m = {H_LO}
n_val = 4
"""
