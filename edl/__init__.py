"""The world and the harness of moc-sim: scenario, terrain, MuJoCo world, camera, sensors, CAN link,
co-simulation, telemetry, reports, campaigns and the command line.

Rendering defaults: MuJoCo and pyrender render offscreen and must share one GL platform in a process. Unless
the user chose one, ``MUJOCO_GL`` defaults to ``egl`` (headless Mesa/llvmpipe on a CPU machine, or the GPU's
EGL) and ``PYOPENGL_PLATFORM`` to the same, set here before either library is imported. The interactive
viewer (``moc-sim view``) needs a display: run it with ``MUJOCO_GL=glfw`` (docs/world.md).
"""

import os as _os

_os.environ.setdefault("MUJOCO_GL", "egl")
if _os.environ["MUJOCO_GL"] in ("egl", "osmesa"):
    _os.environ.setdefault("PYOPENGL_PLATFORM", _os.environ["MUJOCO_GL"])
