"""Offscreen videos of trajectories (MuJoCo renderer; OSMesa on a CPU machine)."""

from __future__ import annotations

import os

import numpy as np

HOW_TO_ENABLE = (
  "videos need an offscreen OpenGL: install OSMesa "
  "(`apt-get install libosmesa6`) and run with MUJOCO_GL=osmesa "
  "(or MUJOCO_GL=egl on a GPU machine)"
)


def render_available() -> str | None:
  """None if rendering works here, else the reason and how to enable it."""
  if not os.environ.get("MUJOCO_GL") and not os.environ.get("DISPLAY"):
    return "no MUJOCO_GL backend found; " + HOW_TO_ENABLE
  try:
    import mujoco

    m = mujoco.MjModel.from_xml_string("<mujoco><worldbody/></mujoco>")
    r = mujoco.Renderer(m, 16, 16)
    r.close()
  except Exception as e:
    return f"MuJoCo renderer unavailable ({type(e).__name__}: {e}); " + HOW_TO_ENABLE
  return None


def render_qpos(
  mj_model,
  qpos: np.ndarray,
  dt_s: float,
  path: str,
  width: int = 320,
  height: int = 240,
  fps: int = 25,
  camera: str = "side",
) -> str:
  """Render a (T, nq) qpos trajectory to ``path`` (.mp4, or .gif as fallback).

  Frames are taken every ``round(1/(fps*dt))`` control steps. Written to a
  temp name and renamed, so a half video never appears. Returns the path
  written (the extension may change to .gif when no ffmpeg is available).
  """
  import imageio.v2 as imageio
  import mujoco

  stride = max(1, int(round(1.0 / (fps * dt_s))))
  fps_out = max(1, int(round(1.0 / (stride * dt_s))))
  data = mujoco.MjData(mj_model)
  frames = []
  with mujoco.Renderer(mj_model, height, width) as r:
    for q in qpos[::stride]:
      data.qpos[:] = q
      mujoco.mj_forward(mj_model, data)
      r.update_scene(data, camera=camera)
      frames.append(r.render().copy())
  base, ext = os.path.splitext(path)
  try:
    import imageio_ffmpeg  # noqa: F401

    ext = ".mp4"
  except ImportError:
    ext = ".gif"
  out = base + ext
  tmp = base + ".tmp" + ext
  if ext == ".mp4":
    imageio.mimwrite(tmp, frames, fps=fps_out, macro_block_size=8)
  else:
    imageio.mimwrite(tmp, frames, duration=1.0 / fps_out, loop=0)
  os.replace(tmp, out)
  return out
