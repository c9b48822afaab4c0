"""``moc-sim view``: the non-interactive session headless, and the real passive viewer under Xvfb."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from skimage.transform import downscale_local_mean

from edl.cli import main as cli_main
from edl.config.scenario import load_scenario
from edl.errors import RenderError
from edl.harness.viewer import STATE_RGB, ViewerSession, thumbnail
from edl.terrain.scene import calibration_levels

ROOT = Path(__file__).resolve().parents[3]


def test_thumbnail_is_the_box_mean():
    rgb = np.random.default_rng(0).integers(0, 256, (512, 512, 3), dtype=np.uint8)
    ref = np.rint(downscale_local_mean(rgb.astype(np.float64), (2, 2, 1)))  # independent implementation
    np.testing.assert_array_equal(thumbnail(rgb, 256), ref.astype(np.uint8))
    with pytest.raises(RenderError, match="not a multiple of 300"):
        thumbnail(rgb, 300)


def test_session_ticks_on_the_camera_clock_without_camera():
    sc = load_scenario("mars-edl")
    s = ViewerSession(sc, "flat", camera=False)
    for _ in range(30):
        assert s.tick()
    # 30 camera ticks at 10 Hz on the integer-ns clock: exactly 3 s.
    assert s.world.time_ns == 30 * 100_000_000
    labels, values = s.status()
    assert "phase" in labels and "entry" in values
    assert f"{s.world.altitude:10.1f} m" in values
    assert s.overlay_image() is None


@pytest.mark.gl
def test_session_renders_the_camera_every_tick():
    sc = load_scenario("seed-fast-descent")
    s = ViewerSession(sc, calibration_levels(n_levels=4, n=33, texture_factor=4))
    try:
        first = s.last_rgb.copy()
        for _ in range(5):
            s.tick()
        assert s.frames == 6  # the initial frame + one per tick
        img = s.overlay_image()
        assert img.shape == (256, 256, 3) and img.dtype == np.uint8
        # The vehicle spins at 45 deg/s: after 0.5 s the view has rotated by 22.5 deg and changed.
        assert np.abs(s.last_rgb.astype(int) - first.astype(int)).mean() > 5.0
        assert "prescribed" in s.status()[1]
    finally:
        s.close()


GREEN = np.array(STATE_RGB["lock"])


def _marker_pixels(rgb: np.ndarray) -> int:
    """Pixels of the LOCK marker colour (the terrain is grey: R = G = B)."""
    return int(np.all(rgb[:, :, :3] == GREEN, axis=2).sum())


@pytest.mark.gl
def test_cli_view_flies_the_closed_loop_over_the_scenario_terrain_with_the_moc(capsys, tmp_path):
    """``moc-sim view mars-edl-terminal --frames N``: the closed loop of ``moc-sim run`` (guidance off until
    powered descent, navigation, the MOC over the CAN link, its bank from the cache) on the scenario's own
    terrain; the overlay shows the tracked landmarks (LOCK boxes) and the status the navigation error."""
    rc = cli_main(["view", "mars-edl-terminal", "--frames", "25", "--save-overlay", str(tmp_path)])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "phase heatshield_off" in out
    locked = int(out.split("MOC: ")[1].split(" locked")[0])
    assert locked >= 2  # two landmarks locked 1.5 s after the heat shield went (measured 3)
    nav_err = float(out.split("nav error: ")[1].split(" m")[0])
    assert nav_err < 30.0  # from the 3 km prior: the fixes pulled it in (measured 3.8 m)
    pngs = sorted(tmp_path.glob("overlay_*.png"))
    assert len(pngs) >= 10
    from PIL import Image

    assert _marker_pixels(np.asarray(Image.open(pngs[-1]))) > 100  # the LOCK boxes are drawn


def test_cli_view_headless(capsys):
    rc = cli_main(["view", "seed-fast-descent", "--terrain", "flat", "--no-camera", "--frames", "4"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "view seed-fast-descent: t = 0.40 s" in out and "phase prescribed" in out
    assert cli_main(["view", "no-such-scenario", "--frames", "1"]) == 2


@pytest.fixture
def xvfb_env():
    """A virtual X server for the test (skipped without Xvfb), and the environment the viewer runs in there."""
    xvfb = shutil.which("Xvfb")
    if xvfb is None:
        pytest.skip("Xvfb not installed (Debian package xvfb)")
    display = f":{90 + os.getpid() % 200}"
    proc = subprocess.Popen(
        [xvfb, display, "-screen", "0", "1280x1024x24", "-nolisten", "tcp"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        time.sleep(1.0)
        if proc.poll() is not None:
            pytest.skip(f"Xvfb could not start on {display}")
        env = {**os.environ, "DISPLAY": display, "MUJOCO_GL": "glfw"}
        env.pop("PYOPENGL_PLATFORM", None)
        yield env
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def _view(env, *args, timeout=120):
    return subprocess.run(
        [sys.executable, "-m", "edl.cli", "view", *args], cwd=ROOT, env=env, capture_output=True, text=True,
        timeout=timeout,
    )  # fmt: skip


@pytest.mark.gl
def test_interactive_viewer_under_xvfb(xvfb_env):
    run = _view(xvfb_env, "seed-fast-descent", "--terrain", "flat", "--max-ticks", "8", "--realtime", "0")
    assert run.returncode == 0, run.stderr[-2000:]
    # 8 ticks synced with the window, camera rendered for each (plus the initial frame).
    assert "ticks 8, camera frames 9" in run.stdout


@pytest.mark.gl
def test_the_viewer_window_under_xvfb_shows_the_closed_loop_overlay(xvfb_env, tmp_path):
    """The interactive window on the closed loop (mars-edl-terminal, the MOC in the loop) under Xvfb, grabbed
    after 20 ticks: the overlay's LOCK boxes are on the screen (docs/hil.md shows such a screenshot)."""
    from PIL import Image

    shot = tmp_path / "window.png"
    args = ("mars-edl-terminal", "--max-ticks", "20", "--realtime", "0", "--screenshot", str(shot))
    run = _view(xvfb_env, *args, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    assert "ticks 20" in run.stdout
    assert _marker_pixels(np.asarray(Image.open(shot).convert("RGB"))) > 20
