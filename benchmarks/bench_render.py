"""Render benchmark (numbers, not a test): ms per 512x512 camera frame, MuJoCo render (RGB + depth) plus the
sensor chain, at 55 km, 10 km, 1 km and 50 m over the analytic calibration pyramid (8 levels, 65x65
hfields, 2048^2 textures; two hfields drawn per frame). Target: <= 50 ms per frame.

Baseline in the same process: ``mujoco.Renderer`` used as documented for RGB + depth (two render passes,
one per buffer) on the same scene, pose and drawn geoms; the camera renderer does one pass and reads both
buffers at once.

Sensor chain: haze, spin blur (``--spin-rate`` rad/s about the boresight, ``--exposure`` s), jitter,
pillbox defocus, window specks, detector; also timed without spin blur (its cost grows with the arc
length at the image corner, one resampling per ``arc_step_px``).

Run: MUJOCO_GL=egl .venv/bin/python benchmarks/bench_render.py [--frames 15] [--threads N]
"""

from __future__ import annotations

import argparse
import statistics
import time

import mujoco
import numpy as np
import torch

from edl.terrain.scene import Backdrop, calibration_levels, camera_rig_xml, terrain_mjcf
from edl.truth.camera import CameraRenderer, terrain_height
from edl.truth.sensor import (
    DefocusConfig,
    DetectorConfig,
    HazeConfig,
    JitterConfig,
    SensorConfig,
    SensorModel,
    SpeckConfig,
    SpinBlurConfig,
)

ALTITUDES_M = (55e3, 10e3, 1e3, 50.0)


def _median_ms(fn, n: int) -> float:
    fn()  # warm-up (texture upload, shader compile, FFT plans)
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(out)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=15)
    ap.add_argument(
        "--threads",
        type=int,
        default=torch.get_num_threads(),
        help="torch threads for the sensor chain (default: torch's, all cores; the loop renders one frame at a time)",
    )
    ap.add_argument("--spin-rate", type=float, default=2 * np.pi, help="rad/s (default 1 rev/s)")
    ap.add_argument("--exposure", type=float, default=1e-3, help="s")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    t0 = time.perf_counter()
    levels = calibration_levels()
    scene = terrain_mjcf(levels, backdrop=Backdrop())
    model = mujoco.MjModel.from_xml_string(camera_rig_xml(scene), assets=scene.assets)
    data = mujoco.MjData(model)
    cam = CameraRenderer(model, scene, "nav_cam")
    base = mujoco.Renderer(model, 512, 512)
    print(f"scene build + compile: {time.perf_counter() - t0:.1f} s ({len(levels)} levels)")

    cfg = SensorConfig(
        exposure_s=args.exposure,
        f_px=cam.intrinsics.f_px,
        haze=HazeConfig(optical_depth=0.2),
        spin=SpinBlurConfig(),
        jitter=JitterConfig(),
        defocus=DefocusConfig(radius_px=1.0),
        specks=SpeckConfig(),
        detector=DetectorConfig(),
    )
    gen = torch.Generator().manual_seed(0)
    sensor = SensorModel(cfg, 512, 512, generator=gen)
    arc = args.spin_rate * args.exposure * np.hypot(256, 256)
    print(
        f"spin {args.spin_rate:.2f} rad/s x {args.exposure * 1e3:.1f} ms: corner arc {arc:.1f} px; "
        f"torch threads {args.threads}; median of {args.frames} frames"
    )
    print(
        f"{'altitude':>9} {'level':>5} {'baseline':>9} {'render':>8} {'ratio':>6} {'sensor':>8} "
        f"{'no-spin':>8} {'total':>8}  target 50 ms"
    )
    worst = 0.0
    for alt in ALTITUDES_M:
        data.mocap_pos[0] = [0.0, 0.0, terrain_height(levels, 0, 0) + alt]
        mujoco.mj_forward(model, data)
        frame = cam.render(data)

        # the baseline's clip planes come from model.vis.map (fractions of model.stat.extent): give it the
        # camera renderer's planes, or MuJoCo's defaults clip the ground away and it renders nothing
        ext = model.stat.extent
        model.vis.map.znear, model.vis.map.zfar = frame.truth.znear_m / ext, frame.truth.zfar_m / ext

        def baseline(level=frame.truth.level):
            cam.show_level(level)  # same geoms drawn
            base.update_scene(data, camera="nav_cam")
            base.disable_depth_rendering()
            base.render()
            base.enable_depth_rendering()
            base.render()

        t_base = _median_ms(baseline, args.frames)
        t_render = _median_ms(lambda: cam.render(data), args.frames)
        x = torch.from_numpy(frame.gray)[None, None]
        t_sensor = _median_ms(
            lambda x=x: sensor.apply(x, generator=gen, spin_rate_rad_s=args.spin_rate), args.frames
        )
        t_nospin = _median_ms(lambda x=x: sensor.apply(x, generator=gen, spin_rate_rad_s=0.0), args.frames)

        def full():
            f = cam.render(data)
            sensor.apply(torch.from_numpy(f.gray)[None, None], generator=gen, spin_rate_rad_s=args.spin_rate)

        t_total = _median_ms(full, args.frames)
        worst = max(worst, t_total)
        print(
            f"{alt:9.0f} {frame.truth.level:5d} {t_base:7.1f}ms {t_render:6.1f}ms {t_base / t_render:5.1f}x "
            f"{t_sensor:6.1f}ms {t_nospin:6.1f}ms {t_total:6.1f}ms  {'ok' if t_total <= 50 else 'OVER'}"
        )
    print(f"worst total {worst:.1f} ms per frame ({'meets' if worst <= 50 else 'misses'} the 50 ms target)")
    cam.close()
    base.close()


if __name__ == "__main__":
    main()
