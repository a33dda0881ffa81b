"""Import MuJoCo MJX without its CPU noise.

``mujoco.mjx`` prints "Failed to import warp" (and the same for
``mujoco_warp``) on every import where NVIDIA Warp is absent, i.e. on every
CPU machine. Warp is an optional GPU backend we never use, so the message is
noise; we swallow stdout for the duration of the import only.
"""

import contextlib
import io

with contextlib.redirect_stdout(io.StringIO()):
  from mujoco import mjx  # noqa: F401  pylint: disable=g-import-not-at-top

__all__ = ["mjx"]
