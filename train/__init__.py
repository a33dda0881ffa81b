"""Training entry points: ``python -m train.ppo``, ``train.sac``, ``train.evaluate``.

Importing this package picks an offscreen GL backend for MuJoCo's renderer
before anything imports ``mujoco``: OSMesa where its library is installed and
no other backend was asked for. Without it, runs skip videos and say how to
enable them (see :func:`train.video.render_available`).
"""

import ctypes.util
import os

if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
  if ctypes.util.find_library("OSMesa"):
    os.environ["MUJOCO_GL"] = "osmesa"
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

import warnings

# imageio-ffmpeg starts ffmpeg with a fork/exec; JAX's warning about forking
# a multithreaded process does not apply to an exec'd child.
warnings.filterwarnings("ignore", message=r".*os\.fork\(\) was called.*")
warnings.filterwarnings("ignore", message=r".*JAXopt is no longer maintained.*")
# brax 0.14.2 calls jax.device_put_replicated (deprecated in jax 0.9, removed
# in 0.10; the stack is pinned for that reason).
warnings.filterwarnings("ignore", message=r".*device_put_replicated is deprecated.*")
