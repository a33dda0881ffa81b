"""Import MuJoCo MJX without its CPU noise (and with an offscreen GL backend chosen).

``mujoco.mjx`` prints "Failed to import warp" (and the same for
``mujoco_warp``) on every import where NVIDIA Warp is absent, i.e. on every
CPU machine. Warp is an optional GPU backend we never use, so the message is
noise; we swallow stdout for the duration of the import only.
"""

import contextlib
import io

import toolkit  # noqa: F401  (chooses the offscreen GL backend before mujoco is imported)

with contextlib.redirect_stdout(io.StringIO()):
  from mujoco import mjx

__all__ = ["mjx"]
