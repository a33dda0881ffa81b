"""Import MuJoCo MJX without its CPU noise (and with an offscreen GL backend chosen).

``mujoco.mjx`` prints "Failed to import warp" (and the same for
``mujoco_warp``) on every import where NVIDIA Warp is absent, i.e. on every
CPU machine. Warp is an optional GPU backend we never use, so the message is
noise; we swallow stdout for the duration of the import only.
"""

import contextlib
import ctypes.util
import io
import os

# Offscreen rendering: MuJoCo reads MUJOCO_GL when it is first imported, so
# pick OSMesa here (this module is imported before anything else imports
# mujoco) where its library is installed and no backend or display was asked for.
if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
  if ctypes.util.find_library("OSMesa"):
    os.environ["MUJOCO_GL"] = "osmesa"
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

with contextlib.redirect_stdout(io.StringIO()):
  from mujoco import mjx

__all__ = ["mjx"]
