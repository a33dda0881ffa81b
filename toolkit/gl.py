"""The one choice of MuJoCo's offscreen OpenGL backend.

MuJoCo reads ``MUJOCO_GL`` when it is first imported, so the choice is made by importing
:mod:`toolkit` before anything imports ``mujoco`` (``mjx_envs`` does so first). OSMesa is
picked where its library is installed and neither a backend nor a display was asked for;
without it, runs skip videos and say how to enable them (:func:`toolkit.video.render_available`).
"""

import ctypes.util
import os


def choose_offscreen_backend() -> str | None:
  """Set ``MUJOCO_GL=osmesa`` where OSMesa exists and nothing else was chosen; return the backend."""
  if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    if ctypes.util.find_library("OSMesa"):
      os.environ["MUJOCO_GL"] = "osmesa"
      os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
  return os.environ.get("MUJOCO_GL")
