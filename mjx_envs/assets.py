"""The cart-pole MJCF files and the native MuJoCo model exactly as the envs simulate it.

Imports nothing else of ``mjx_envs`` (the start banks simulate the model here without building an env).
"""

from __future__ import annotations

import os

import mujoco

from mjx_envs.geometry import PoleGeometry

ASSETS = os.path.join(os.path.dirname(__file__), "assets")

# model name -> (asset file, family)
MODELS = {
  "cartpole": ("cartpole.xml", "single"),
  "double_cartpole": ("double_cartpole.xml", "double"),
  "cartpole_dmc": ("cartpole_dmc.xml", "dmc"),
}


def model_path(model: str) -> str:
  """Path of the MJCF file of ``model`` (a key of :data:`MODELS`)."""
  if model not in MODELS:
    raise ValueError(f"model={model!r}: expected one of {sorted(MODELS)}")
  return os.path.join(ASSETS, MODELS[model][0])


def pole_geometry(model: str) -> PoleGeometry:
  """The links of ``model`` as its MJCF defines them (trims do not change them)."""
  return PoleGeometry.from_model(mujoco.MjModel.from_xml_path(model_path(model)))


def load_model(
  model: str,
  physics_dt_s: float,
  end_at_rail: bool,
  solver_iterations: int = 1,
  ls_iterations: int = 1,
) -> mujoco.MjModel:
  """The native MuJoCo model of ``model`` with the envs' trims applied.

  Contacts are off (nothing collides). With ``end_at_rail`` the episode ends before the slider's
  joint limit could push back, so the whole constraint stage is off; otherwise the limit is one
  scalar constraint, solved by CG with the given iterations and no warm start.
  """
  m = mujoco.MjModel.from_xml_path(model_path(model))
  m.opt.timestep = physics_dt_s
  # Sparse mass matrix in MJX. Same physics: native MuJoCo always factors M sparsely (this flag
  # only picks the constraint-Jacobian layout there), and MJX's sparse path is the same L'DL
  # factorisation, unrolled into scalar ops instead of a batched LAPACK Cholesky (+ cho_solve)
  # per step, twice with Euler's implicit damping. It is faster for every task (the figures,
  # dense against sparse and against native MuJoCo, are in BENCHMARKS.md, from
  # bench/env_throughput.py). Tried on top, no measurable gain (so not applied): disabling Euler
  # damping (also not negligible here: max ||dt M^-1 D|| = 2e-2 single, 5e-3 double; 9e-6 DMC),
  # clampctrl (the env clips already), filterparent, midphase, refsafe, sensor, frictionloss,
  # equality; Newton instead of CG is slower.
  m.opt.jacobian = int(mujoco.mjtJacobian.mjJAC_SPARSE)
  dis = mujoco.mjtDisableBit
  m.opt.disableflags |= int(dis.mjDSBL_CONTACT)
  if end_at_rail:
    m.opt.disableflags |= int(dis.mjDSBL_CONSTRAINT)
  else:
    m.opt.solver = int(mujoco.mjtSolver.mjSOL_CG)
    m.opt.iterations = solver_iterations
    m.opt.ls_iterations = ls_iterations
    m.opt.disableflags |= int(dis.mjDSBL_WARMSTART)
  return m
