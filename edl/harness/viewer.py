"""``moc-sim view [scenario]``: MuJoCo's interactive viewer on a running scenario, with the camera image.

Two parts:

- :class:`ViewerSession` (non-interactive, testable headless): the scenario's :class:`edl.truth.world.World`,
  the EDL sequencer, the truth-side descent controller, and the navigation camera rendered once per camera
  tick (``[sim] camera_rate_hz``) with ``edl.truth.camera.CameraRenderer`` (terrain LOD) over the terrain. It
  produces the overlay: a thumbnail of the camera image and the status text (time, phase, altitude,
  speed, Mach, events).
- :func:`run_viewer`: ``mujoco.viewer.launch_passive`` on the session's model and data; each loop
  iteration advances one camera tick under the viewer lock, overlays the thumbnail
  (``Handle.set_images``) and the text (``Handle.set_texts``), syncs, and paces to ``realtime``.

Terrain: ``--terrain calibration`` (default) uses ``edl.terrain.scene.calibration_levels`` (the analytic
calibration pyramid); ``--terrain flat`` a flat plane (camera image from a plain ``mujoco.Renderer``).
``--frames N`` runs the session without a window for N camera ticks and prints a summary (CI, no display).

The interactive viewer needs a display: on a headless machine run it under a virtual X server
(``Xvfb :99 &``, ``DISPLAY=:99 MUJOCO_GL=glfw``), see docs/stack.md.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np

from edl.config.scenario import Scenario
from edl.errors import RenderError
from edl.truth.phases import EdlSequencer, TruthDescentController, advance
from edl.truth.world import World

THUMBNAIL_PX = 256
"""Side of the camera thumbnail overlaid on the viewer, px (the 512 px frame decimated by 2)."""


def thumbnail(rgb: np.ndarray, side: int = THUMBNAIL_PX) -> np.ndarray:
    """Box-filter an (H, W, 3) uint8 image down to (side, side, 3) (H, W multiples of ``side``)."""
    h, w, c = rgb.shape
    if h % side or w % side:
        raise RenderError(f"thumbnail: image {w}x{h} is not a multiple of {side} px; pick a divisor")
    fy, fx = h // side, w // side
    out = rgb.reshape(side, fy, side, fx, c).astype(np.float32).mean(axis=(1, 3))
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


class ViewerSession:
    """A scenario running tick by tick with its camera image and status text (no window needed).

    Args:
        scenario: the scenario.
        terrain: ``"calibration"``, ``"flat"``, or a TerrainLevel list / TerrainScene (edl.truth.world.World).
        camera: render the navigation camera every camera tick.
        thumbnail_px: side of the overlay thumbnail; must divide the camera's width and height.
    """

    def __init__(
        self,
        scenario: Scenario,
        terrain="calibration",
        *,
        camera: bool = True,
        thumbnail_px: int = THUMBNAIL_PX,
    ) -> None:
        if terrain == "calibration":
            from edl.terrain.scene import calibration_levels

            terrain = calibration_levels()
        elif terrain == "flat":
            terrain = None
        self.scenario = scenario
        self.world = World(scenario, terrain)
        self.sequencer = EdlSequencer(self.world, scenario.phases)
        self.controller = (
            None if self.world.prescribed is not None else TruthDescentController(self.world, scenario.phases)
        )
        self.steps_per_tick = scenario.sim.steps_per_tick("camera_rate_hz")
        self.thumbnail_px = int(thumbnail_px)
        cam = scenario.camera
        if cam.width % self.thumbnail_px or cam.height % self.thumbnail_px:
            raise RenderError(
                f"ViewerSession: thumbnail_px = {thumbnail_px} must divide the camera size {cam.width}x{cam.height}"
            )
        self.frames = 0
        self.last_rgb: np.ndarray | None = None
        self._renderer = None
        if camera:
            self.world.check_render_size(cam.width, cam.height)
            if self.world.terrain_scene is not None:
                from edl.truth.camera import CameraRenderer

                self._renderer = CameraRenderer(
                    self.world.model, self.world.terrain_scene, World.CAMERA, depth=False
                )
                self._render = lambda: self._renderer.render(self.world.data).rgb
            else:
                import mujoco

                self._renderer = mujoco.Renderer(self.world.model, height=cam.height, width=cam.width)

                def _plain() -> np.ndarray:
                    self._renderer.update_scene(self.world.data, camera=World.CAMERA)
                    return self._renderer.render()

                self._render = _plain
            self.last_rgb = self._render()
            self.frames = 1

    @property
    def done(self) -> bool:
        return self.sequencer.done or self.world.time_s >= self.scenario.sim.duration_s

    def tick(self) -> bool:
        """Advance one camera tick (physics, events, controller) and render the camera; False when done."""
        if self.done:
            return False
        advance(self.world, self.sequencer, self.controller, self.steps_per_tick)
        if self._renderer is not None:
            self.last_rgb = self._render()
            self.frames += 1
        return not self.done

    def overlay_image(self) -> np.ndarray | None:
        """(thumbnail_px, thumbnail_px, 3) uint8 camera thumbnail, or None without a camera."""
        return None if self.last_rgb is None else thumbnail(self.last_rgb, self.thumbnail_px)

    def status(self) -> tuple[str, str]:
        """(labels, values) columns of the status overlay."""
        w = self.world
        v = w.v_BN_N
        labels = ["scenario", "time", "phase", "altitude AGL", "speed", "vertical", "Mach", "radar", "events"]
        last = self.sequencer.events[-1].name if self.sequencer.events else "-"
        radar = w.radar_altitude()
        values = [
            self.scenario.name,
            f"{w.time_s:8.2f} s",
            self.sequencer.phase.value,
            f"{w.altitude:10.1f} m",
            f"{np.linalg.norm(v):8.1f} m/s",
            f"{v[2]:8.1f} m/s",
            "-" if w.prescribed is not None else f"{w.mach:6.3f}",
            "-" if math.isnan(radar) else f"{radar:10.1f} m",
            f"{len(self.sequencer.events)} (last: {last})",
        ]
        return "\n".join(labels), "\n".join(values)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def run_viewer(session: ViewerSession, *, realtime: float = 1.0, max_ticks: int | None = None) -> int:
    """Open ``mujoco.viewer.launch_passive`` on the session and run it; returns the number of synced ticks.

    ``realtime``: simulated seconds per wall second (0 = as fast as possible). Stops when the viewer window
    closes, the scenario ends, or after ``max_ticks`` ticks.
    """
    import mujoco
    import mujoco.viewer

    w = session.world
    tick_s = session.steps_per_tick * session.scenario.sim.physics_step_s
    synced = 0
    before = set(threading.enumerate())
    with mujoco.viewer.launch_passive(w.model, w.data) as handle:
        # Follow the lander from a distance that keeps the parachute in view.
        handle.cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
        handle.cam.trackbodyid = w.vehicle_id
        handle.cam.distance = 120.0
        t0 = time.perf_counter()
        while handle.is_running() and (max_ticks is None or synced < max_ticks):
            with handle.lock():
                running = session.tick()
                img = session.overlay_image()
                left, right = session.status()
            # Overlays outside the lock: Handle.set_images / set_texts take the simulation lock themselves
            # (calling them under handle.lock() deadlocks).
            if img is not None:
                handle.set_images((mujoco.MjrRect(0, 0, img.shape[1], img.shape[0]), img))
            handle.set_texts((None, mujoco.mjtGridPos.mjGRID_TOPLEFT, left, right))
            handle.sync()
            synced += 1
            if not running:
                break
            if realtime > 0:
                lag = synced * tick_s / realtime - (time.perf_counter() - t0)
                if lag > 0:
                    time.sleep(lag)
    # launch_passive runs the window in a daemon thread and Handle.close() only requests its exit: wait for
    # it, or the interpreter can finalise while that thread still tears down its GL context (SIGSEGV at
    # exit after a complete run: seen once under load in CI, exit code -11).
    for t in set(threading.enumerate()) - before:
        t.join(timeout=10.0)
    return synced
