"""Parameter tables shared by the terrain tests."""

# Three 128² levels refined by 4 (512 m -> 32 m grid, texture_factor 2): the same code paths as the
# default 512² pyramid at 1/16 of the work.
SMALL = {
    "grid_size": 128,
    "texture_factor": 2,
    "n_levels": 3,
    "coarsest_spacing_m": 512.0,
    "backdrop_width_px": 128,
}
# The same pyramid with every artificial component switched off (base DEM and mask only).
NO_ARTIFICIAL = {
    "fbm_rms_dh_m": 0.0,
    "crater_density_scale": 0.0,
    "rock_abundance_k": 0.0,
    "albedo_rms_da": 0.0,
}
