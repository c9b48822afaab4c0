"""Suite-wide test settings: headless OpenGL on the CPU for MuJoCo and pyrender (both on EGL: they share one
process only on the same platform, see docs), and a terrain cache private to the test session."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import pytest


@pytest.fixture(autouse=True, scope="session")
def _private_cache(tmp_path_factory):
    if "MOC_SIM_CACHE" not in os.environ:
        os.environ["MOC_SIM_CACHE"] = str(tmp_path_factory.mktemp("moc-sim-cache"))
    yield
