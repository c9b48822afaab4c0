"""Cast shadows against geometry, the parent-seeded horizon, photometry; and the CLI end to end."""

import math

import numpy as np
import pytest

from edl.cli import main
from edl.terrain.craters import TexelGrid
from edl.terrain.shading import ShadowContext, cast_shadows, shade
from tests.edl.terrain._terrain_cases import SMALL


def _shadow_length(lit, grid, az, start=3.0):
    ux, uy = math.sin(math.radians(az)), math.cos(math.radians(az))
    for d in np.arange(start, grid.size_m / 2, 0.25):
        j = int((-ux * d - grid.x_edge_m) / grid.texel_m)
        i = int((-uy * d - grid.y_edge_m) / grid.texel_m)
        if lit[i, j] > 0.5:
            return d
    return np.inf


@pytest.mark.parametrize("az", [0.0, 63.0, 135.0, 250.0, 300.0])
@pytest.mark.parametrize("el", [20.0, 45.0])
def test_pillar_shadow_length_is_h_over_tan_e(az, el):
    grid = TexelGrid(256, 1.0, -128.0, -128.0)
    h = np.zeros((256, 256), np.float32)
    h[126:130, 126:130] = 20.0  # a 4 m x 4 m, 20 m tall pillar at the origin
    lit, _ = cast_shadows(grid, h, az, el)
    # shadow from the pillar's far side (<= 2 sqrt 2 m from the centre) to H / tan E beyond it; the
    # measured end lies within that band plus one texel of resampling
    want = 20.0 / math.tan(math.radians(el))
    got = _shadow_length(lit, grid, az)
    assert want + 2.0 - 1.5 <= got <= want + 2.0 * math.sqrt(2) + 1.5
    assert lit.mean() > 0.9  # the rest of the plane is lit


def test_parent_horizon_casts_distant_shadows_into_a_child():
    """A wall outside the child grid shades the child through the parent's horizon surface."""
    parent = TexelGrid(128, 8.0, -512.0, -512.0)
    hp = np.zeros((128, 128), np.float32)
    hp[:, 100:104] = 100.0  # a north-south wall 300 m east of the origin, 100 m tall
    _, horizon = cast_shadows(parent, hp, 90.0, 30.0)  # sun in the east
    child = TexelGrid(128, 2.0, -128.0, -128.0)  # entirely west of the wall (x < 128 m)
    hc = np.zeros((128, 128), np.float32)
    lit_alone, _ = cast_shadows(child, hc, 90.0, 30.0)
    lit, _ = cast_shadows(child, hc, 90.0, 30.0, ShadowContext(parent, horizon))
    assert lit_alone.min() == 1.0  # the child alone cannot know the wall
    # the wall (x in [288, 320) m) shadows up to 100/tan30 = 173 m west of its foot: x > 115 m only,
    # so the child (x < 128 m) is in shadow in its easternmost ~6 texels and lit elsewhere
    xs = child.centres()
    assert lit[:, xs > 121].max() < 0.5
    assert lit[:, xs < 105].min() == 1.0


def test_flat_ground_photometry():
    # Lunar-Lambert on flat ground, nadir view: I/F = A [L 2 μ0/(μ0+1) + (1-L) μ0] + A · ambient
    a, el, limb, amb = 0.25, 30.0, 0.5, 0.1
    out = shade(np.zeros((8, 8)), 1.0, np.full((8, 8), a), np.ones((8, 8)), 0.0, el, limb, amb)
    mu0 = math.sin(math.radians(el))
    want = a * (limb * 2 * mu0 / (mu0 + 1) + (1 - limb) * mu0) + a * amb
    np.testing.assert_allclose(out, want, rtol=1e-6)
    # in cast shadow only the skylight remains
    dark = shade(np.zeros((8, 8)), 1.0, np.full((8, 8), a), np.zeros((8, 8)), 0.0, el, limb, amb)
    np.testing.assert_allclose(dark, a * amb, rtol=1e-6)


def _small_args():
    out = []
    for k, v in SMALL.items():
        out += ["--set", f"{k}={v}"]
    return out


def test_cli_build_and_preview(tmp_path, capsys):
    args = [*_small_args(), "--cache-dir", str(tmp_path / "cache")]
    assert main(["terrain", "build", *args, "--export", str(tmp_path / "tif")]) == 0
    text = capsys.readouterr().out
    assert "built" in text and "level0.tif" in text
    assert (tmp_path / "tif" / "level2_texture.tif").is_file()
    assert main(["terrain", "preview", *args, "--out", str(tmp_path / "p.png")]) == 0
    assert "(cache)" not in capsys.readouterr().out  # preview prints only the file
    from PIL import Image

    img = np.asarray(Image.open(tmp_path / "p.png").convert("L"), dtype=float)
    assert img.shape[0] > 300 and img.std() > 10  # a real picture, not a blank canvas


def test_cli_reports_bad_parameters(tmp_path, capsys):
    toml = tmp_path / "s.toml"
    toml.write_text("[terrain]\ngrid_sise = 128\n")
    assert main(["terrain", "build", "--params", str(toml), "--no-cache"]) == 2
    assert "grid_sise" in capsys.readouterr().err
