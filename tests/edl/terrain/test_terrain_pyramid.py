"""Pyramid structure: nesting, level consistency, nothing outside the mask, determinism, API helpers."""

import numpy as np
import pytest

from edl.errors import TerrainError
from edl.terrain import TerrainParams, build_pyramid
from edl.terrain.pyramid import block_mean
from tests.edl.terrain._terrain_cases import SMALL


def _parent_window(parent, child, r):
    n = child.n
    off = n * (r - 1) // (2 * r)
    return parent.height_m[off : off + n // r, off : off + n // r], off


def test_levels_nest_and_are_centred(small_pyramid):
    r = small_pyramid.params.refinement
    for parent, child in zip(small_pyramid.levels[:-1], small_pyramid.levels[1:], strict=True):
        assert child.spacing_m * r == parent.spacing_m
        # the child's grid cells tile r×r inside parent cells: parent point = centre of the child block
        _, off = _parent_window(parent, child, r)
        px = parent.x0_m + off * parent.spacing_m
        cx = child.x0_m + (r - 1) / 2 * child.spacing_m
        assert px == pytest.approx(cx, abs=1e-9)
        assert child.x0_m == pytest.approx(-(child.n - 1) / 2 * child.spacing_m)


def test_level_consistency_block_average(small_pyramid):
    """A finer level block-averaged onto its parent reproduces it (no seams, no pops)."""
    r = small_pyramid.params.refinement
    for parent, child in zip(small_pyramid.levels[:-1], small_pyramid.levels[1:], strict=True):
        window, _ = _parent_window(parent, child, r)
        err = np.abs(block_mean(child.height_m.astype(np.float64), r) - window)
        # tolerance 1 mm: exact by construction (pull-up), up to float32 storage of heights <= 4 km
        # (ulp 0.24-0.49 mm) and the float32 mean of r² values
        assert err.max() < 1e-3, (parent.index, err.max())
        # textures too: the albedo of r×r child texels averages to the parent texel
        tf = child.texture_factor
        k0 = child.albedo.shape[0] * (r - 1) // (2 * r)
        mc = child.albedo.shape[0] // r
        a_err = np.abs(
            block_mean(child.albedo.astype(np.float64), r) - parent.albedo[k0 : k0 + mc, k0 : k0 + mc]
        )
        assert a_err.max() < 1e-6 * tf  # float32 round-off only
        # the baked shading is non-linear in slope: its block mean agrees on average to 0.01 in I/F
        # (< 7 % of the mean I/F ~0.15), the residual being the sub-parent-texel slopes the child resolves
        s_err = np.abs(
            block_mean(child.shaded.astype(np.float64), r) - parent.shaded[k0 : k0 + mc, k0 : k0 + mc]
        )
        assert s_err.mean() < 0.01, (parent.index, s_err.mean())


def test_consistency_across_the_mask_edge():
    """A narrow valley puts the walls and the mask edge inside level 1: consistency still holds."""
    pyr = build_pyramid(
        TerrainParams.from_dict({**SMALL, "valley_width_m": 8000.0, "mask_edge_m": 1500.0}), use_cache=False
    )
    parent, child = pyr.levels[0], pyr.levels[1]
    assert 0.05 < child.mask.mean() < 0.95  # the edge really is inside level 1
    window, _ = _parent_window(parent, child, 4)
    assert np.abs(block_mean(child.height_m.astype(np.float64), 4) - window).max() < 1e-3


def test_nothing_added_outside_the_mask(small_pyramid, base_only_pyramid):
    """Where the mask is 0 the terrain is the base DEM bit for bit; on the floor it is not."""
    outside_cells = 0
    for art, base in zip(small_pyramid.levels, base_only_pyramid.levels, strict=True):
        off = art.mask == 0.0
        np.testing.assert_array_equal(art.mask, base.mask)
        np.testing.assert_array_equal(art.height_m[off], base.height_m[off])
        tf = art.texture_factor
        off_tex = np.repeat(np.repeat(off, tf, 0), tf, 1)
        np.testing.assert_array_equal(art.albedo[off_tex], base.albedo[off_tex])
        outside_cells += int(off.sum())
        on = art.mask == 1.0
        # on the floor craters and fBm are really there: metres of relief difference
        assert np.std(art.height_m[on] - base.height_m[on]) > 0.5
    assert outside_cells > 1000  # the valley walls are in level 0


def test_same_seed_same_terrain_other_seed_other_terrain(small_params, small_pyramid):
    again = build_pyramid(small_params, use_cache=False)
    for a, b in zip(small_pyramid.levels, again.levels, strict=True):
        for name in ("height_m", "albedo", "shaded", "mask"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    other = build_pyramid(small_params.replace(seed=1), use_cache=False)
    assert not np.array_equal(other.levels[-1].height_m, small_pyramid.levels[-1].height_m)


def test_height_at_uses_the_finest_covering_level(small_pyramid):
    fine = small_pyramid.levels[-1]
    coarse = small_pyramid.levels[0]
    x = np.array([0.3 * fine.extent_m / 2, 0.9 * coarse.extent_m / 2])
    y = np.array([-0.2 * fine.extent_m / 2, 0.0])
    h = small_pyramid.height_at(x, y)
    assert h[0] == pytest.approx(float(fine.height_at(x[0], y[0])))
    assert h[1] == pytest.approx(float(coarse.height_at(x[1], y[1])))


def test_level_for_footprint(small_pyramid):
    texels = [lv.spacing_m / lv.texture_factor for lv in small_pyramid.levels]  # 256, 64, 16 m
    assert small_pyramid.level_for_footprint(300.0).index == 0
    assert small_pyramid.level_for_footprint(100.0).index == 1
    assert small_pyramid.level_for_footprint(texels[-1]).index == 2
    assert small_pyramid.level_for_footprint(1.0).index == 2  # finer than everything: the finest
    with pytest.raises(TerrainError, match="p_m"):
        small_pyramid.level_for_footprint(0.0)


def test_rocks_only_at_the_finest_levels():
    table = {**SMALL, "coarsest_spacing_m": 16.0, "rock_abundance_k": 0.15}  # texels 8, 2, 0.5 m
    pyr = build_pyramid(TerrainParams.from_dict(table), use_cache=False)
    assert len(pyr.rocks) > 50
    # rocks from 2 texels up to 4 m: none at level 0 (>= 16 m), born at levels 1-2
    assert set(np.unique(pyr.rocks["level"])) <= {1, 2}
    assert pyr.rocks["diameter_m"].max() < 4.0
