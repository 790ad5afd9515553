"""Set-up gives headless MuJoCo rendering without the user setting MUJOCO_GL."""

import os
import subprocess
import sys

import numpy as np
import pytest

pytestmark = pytest.mark.render

SCENE = """
<mujoco>
  <worldbody>
    <light pos="0 0 3"/>
    <geom type="plane" size="1 1 0.1" rgba="0.2 0.6 0.9 1"/>
    <geom type="box" pos="0 0 0.2" size="0.1 0.1 0.1" rgba="1 0.2 0.2 1"/>
    <camera name="top" pos="0 0 1.5"/>
  </worldbody>
</mujoco>
"""

RENDER = f"""
import numpy as np, hrp_pipeline, mujoco, os
model = mujoco.MjModel.from_xml_string('''{SCENE}''')
data = mujoco.MjData(model)
mujoco.mj_forward(model, data)
with mujoco.Renderer(model, 48, 64) as renderer:
    renderer.update_scene(data, camera="top")
    np.save(os.environ["OUT"], renderer.render())
print(os.environ["MUJOCO_GL"])
"""


def test_importing_the_package_picks_a_headless_backend_and_mujoco_renders(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    env["OUT"] = str(tmp_path / "frame.npy")
    result = subprocess.run([sys.executable, "-c", RENDER], env=env, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() in ("egl", "osmesa")
    frame = np.load(tmp_path / "frame.npy")
    assert frame.shape == (48, 64, 3)
    assert frame.std() > 5, "rendered frame is blank"
    centre, corner = frame[24, 32], frame[2, 2]
    assert centre[0] > centre[2] and corner[2] > corner[0], "expected the red box on the blue floor"


KEPT_RENDERERS = """
import atexit, hrp_pipeline
from hrp_pipeline.worlds.sim_play import scene_for
from hrp_pipeline.sim.metaworld_env import make_env

kept = []
# Registered before any renderer exists, so it runs after the pipeline's own exit handler.
atexit.register(lambda: print("open at exit:", sum(r._gl_context is not None for r in kept)))
kept.append(scene_for("drawer-open-v3", (32, 32)).renderer)  # cached for the process, never closed
env = make_env("drawer-open-v3", seed=0, image_size=32)  # left open by its user
env.reset(seed=0)
kept.append(env._renderer)
print("open before exit:", sum(r._gl_context is not None for r in kept))
"""


def test_renderers_left_open_are_closed_before_egl_goes_at_exit():
    # Left to garbage collection at shutdown, they are freed after MuJoCo's EGL display has
    # gone, which prints "Exception ignored in Renderer.__del__ ... EGLError" (the test log's
    # noise before this). The pipeline closes them in an exit handler first.
    result = subprocess.run([sys.executable, "-c", KEPT_RENDERERS], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert "open before exit: 2" in result.stdout and "open at exit: 0" in result.stdout, result.stdout
    assert "Exception ignored" not in result.stderr, result.stderr
