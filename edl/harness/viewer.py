"""``moc-sim view [scenario]``: MuJoCo's interactive viewer on a running scenario, with the camera image.

Three parts:

- :class:`LoopViewerSession` (the default of ``moc-sim view``): the closed loop of ``moc-sim run`` over the
  scenario's own terrain pyramid (guidance, navigation, the MOC over the CAN link: in process or a
  ``moc-node``), its overlay the MOC's camera frame with the tracked landmarks, their PSR and fix residuals,
  and the navigation estimate beside the truth.
- :class:`ViewerSession` (``--terrain calibration|flat``, a quick look with no bank) (non-interactive, testable headless): the scenario's :class:`edl.truth.world.World`,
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


STATE_RGB = {"lock": (40, 230, 60), "acquire": (250, 220, 40), "coast": (255, 140, 0), "lost": (230, 40, 40)}
"""Marker colour of a landmark's track state on the camera overlay."""
RESIDUAL_GAIN = 10.0
"""The overlay draws a fix's residual (fix minus the true pixel) magnified this many times."""


class LoopViewerSession:
    """The closed loop (``edl.harness.loop.Simulation``: truth world, camera, sensor chain, the MOC over the
    CAN link, navigation, guidance) stepped one camera tick at a time, with the overlay a user watching a
    descent expects: the MOC's camera frame with the tracked landmarks (a box per fix, coloured by track
    state, its PSR, and the residual to the landmark's true pixel drawn x :data:`RESIDUAL_GAIN`) and the
    status text (phase, altitude, speed, the navigation estimate beside the truth, its error and σ, the
    MOC's locks and fixes).

    Args:
        scenario: the scenario (flown over its own terrain pyramid).
        bank: the MOC's ``correlator.bank.FilterBank`` (required with the MOC; ``moc-sim view`` plans or
            loads the scenario's).
        nav_sensors: as :class:`edl.harness.loop.Simulation`.
        thumbnail_px: side of the overlay image; must divide the camera's width and height.
        overrides: laid over the scenario (``[link] moc = "spawn"`` etc.).
    """

    def __init__(self, scenario: Scenario, bank=None, *, nav_sensors: str = "imu+alt+moc",
                 thumbnail_px: int = THUMBNAIL_PX, overrides=None) -> None:  # fmt: skip
        from edl.config.scenario import scenario_with_overrides
        from edl.harness.loop import Simulation

        sc = scenario_with_overrides(scenario, overrides)
        cam = sc.camera
        if cam.width % thumbnail_px or cam.height % thumbnail_px:
            raise RenderError(
                f"LoopViewerSession: thumbnail_px = {thumbnail_px} must divide the camera size {cam.width}x{cam.height}"
            )
        self.scenario = sc
        self.thumbnail_px = int(thumbnail_px)
        self.sim = Simulation(sc, nav_sensors=nav_sensors, bank=bank, record_frames=False)
        self.world = self.sim.world
        self.sequencer = self.sim.seq
        self.steps_per_tick = sc.sim.steps_per_tick("camera_rate_hz")
        self.frames = 0
        self.summary = None
        self.sim.start()

    @property
    def done(self) -> bool:
        return not self.sim.running

    def tick(self) -> bool:
        """Advance one camera tick of the closed loop; False when the run is over."""
        for _ in range(self.steps_per_tick):
            if not self.sim.step():
                break
        if self.sim.last_frame is not None:
            self.frames += 1
        return not self.done

    def _last_result(self):
        """The MOC's last tracker result and the truth of its frame, or (None, None)."""
        proc = self.sim.processor
        results = getattr(proc, "results", None)
        if not results:
            return None, None
        t, res, _ = results[-1]
        return res, self.sim.state.frames_truth.get(int(t))

    def overlay_full(self) -> np.ndarray | None:
        """(H, W, 3) uint8: the MOC's last frame (1st-99th percentile stretch) with the landmark markers, or
        None before the first frame (the heat shield still on)."""
        from PIL import Image, ImageDraw

        if self.sim.last_frame is None:
            return None
        img = np.asarray(self.sim.last_frame[1], dtype=np.float32)
        lo, hi = np.percentile(img, (1.0, 99.0))
        g = np.clip((img - lo) / max(hi - lo, 1e-12) * 255.0, 0, 255).astype(np.uint8)
        pic = Image.fromarray(np.repeat(g[:, :, None], 3, axis=2))
        draw = ImageDraw.Draw(pic)
        res, truth = self._last_result()
        for f in () if res is None else res.fixes:
            col = STATE_RGB.get(str(f.state.value), (255, 255, 255))
            u, v = float(f.u), float(f.v)
            draw.rectangle((u - 12, v - 12, u + 12, v + 12), outline=col, width=2)
            draw.text((u + 14, v - 12), f"{f.landmark_id} {f.psr:.0f}", fill=col)
            if truth is not None:
                ut, vt = truth.project(np.asarray(f.r_LN_N, dtype=np.float64)[None])[0]
                if np.all(np.isfinite((ut, vt))):
                    draw.line(
                        (ut, vt, ut + RESIDUAL_GAIN * (u - ut), vt + RESIDUAL_GAIN * (v - vt)),
                        fill=(255, 0, 255),
                        width=2,
                    )
                    draw.ellipse((ut - 2, vt - 2, ut + 2, vt + 2), fill=(255, 0, 255))
        return np.asarray(pic)

    def overlay_image(self) -> np.ndarray | None:
        """The overlay decimated to (thumbnail_px, thumbnail_px, 3) uint8, or None before the first frame."""
        full = self.overlay_full()
        return None if full is None else thumbnail(full, self.thumbnail_px)

    def status(self) -> tuple[str, str]:
        """(labels, values) columns of the status overlay."""
        w, sim = self.world, self.sim
        est = sim.nav.estimate()
        err = np.asarray(est.r_BN_N) - w.r_BN_N
        sig = np.sqrt(np.maximum(np.diag(est.P)[0:3], 0.0))
        res, truth = self._last_result()
        locks = 0 if res is None else len(res.locked)
        resid = []
        if res is not None and truth is not None:
            for f in res.fixes:
                ut, vt = truth.project(np.asarray(f.r_LN_N, dtype=np.float64)[None])[0]
                resid.append(float(np.hypot(f.u - ut, f.v - vt)))
        last = self.sequencer.events[-1].name if self.sequencer.events else "-"
        labels = ["scenario", "time", "phase", "altitude AGL", "speed", "truth E/N/U", "nav E/N/U",
                  "nav error", "nav 1-sigma", "MOC", "fixes used", "events"]  # fmt: skip
        values = [
            self.scenario.name,
            f"{w.time_s:8.2f} s",
            self.sequencer.phase.value,
            f"{w.altitude:10.1f} m",
            f"{np.linalg.norm(w.v_BN_N):8.1f} m/s",
            "/".join(f"{x:.1f}" for x in w.r_BN_N) + " m",
            "/".join(f"{x:.1f}" for x in est.r_BN_N) + " m",
            f"{np.linalg.norm(err):.2f} m (" + "/".join(f"{x:+.2f}" for x in err) + ")",
            "/".join(f"{x:.2f}" for x in sig) + " m",
            "-"
            if res is None
            else f"{locks} locked, {len(res.fixes)} fixes, residual max "
            + (f"{max(resid):.2f} px" if resid else "-"),
            f"{int(sim.nav.counters.get('landmark_accepted', 0))}",
            f"{len(self.sequencer.events)} (last: {last})",
        ]
        return "\n".join(labels), "\n".join(values)

    def close(self):
        """End the run (:meth:`edl.harness.loop.Simulation.finish`: the MOC, buses and renderer released);
        the run's summary is kept in :attr:`summary`."""
        if self.summary is None:
            self.summary = self.sim.finish()
        return self.summary


def run_viewer(session, *, realtime: float = 1.0, max_ticks: int | None = None, screenshot=None) -> int:
    """Open ``mujoco.viewer.launch_passive`` on the session and run it; returns the number of synced ticks.

    ``realtime``: simulated seconds per wall second (0 = as fast as possible). Stops when the viewer window
    closes, the scenario ends, or after ``max_ticks`` ticks. ``screenshot``: a PNG path; the X display
    (``$DISPLAY``) is grabbed there after the last tick, window and overlay drawn (Pillow's XCB grab).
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
        if screenshot is not None:
            import os

            from PIL import ImageGrab

            time.sleep(1.0)  # the viewer thread draws the last sync
            ImageGrab.grab(xdisplay=os.environ.get("DISPLAY")).save(screenshot)
    # launch_passive runs the window in a daemon thread and Handle.close() only requests its exit: wait for
    # it, or the interpreter can finalise while that thread still tears down its GL context (SIGSEGV at
    # exit after a complete run: seen once under load in CI, exit code -11).
    for t in set(threading.enumerate()) - before:
        t.join(timeout=10.0)
    return synced
