"""Native MuJoCo physics for a batch of biped episodes, stepped one physics step at a time.

The recorder's ``mujoco`` backend closes its loop (controller and sensor model, jitted JAX, the
same functions the MJX backend runs) around :class:`NativeBatch`: one ``mujoco.rollout`` call per
physics step over the whole batch, on a persistent thread pool, each episode on its own
``MjModel`` copy (its floor friction). ``mujoco.rollout`` takes open-loop controls and has no
control callback, so a closed loop is one call per control period; the solver's warm start,
which a rollout call does not hand back, is rebuilt from the velocity change
(``qacc = (qvel' − qvel) / dt`` for the Euler integrator without implicit damping), so stepping
call by call gives what one continuous ``mj_step`` loop gives (to ~1e-12).

A rollout returns the state and the sensors, not the frames of bodies and sites;
:func:`site_positions` computes the sites' world positions from ``qpos`` in JAX (the forward
kinematics of a free base and hinge joints, read from the ``MjModel``).
"""

from __future__ import annotations

import copy
import os
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jp
import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from toolkit import rotations


class Frame(NamedTuple):
  """What :func:`mjx_envs.biped.sensors.readout` reads of one step (the fields of an ``mjx.Data``
  it uses): the state at t_k, the sensors computed from it and the sites' world positions."""

  qpos: jax.Array  # (nq,)
  qvel: jax.Array  # (nv,)
  sensordata: jax.Array  # (nsensordata,)
  site_xpos: jax.Array  # (nsite, 3)


def site_positions(m: mujoco.MjModel) -> Callable[[jax.Array], jax.Array]:
  """``qpos (nq,) -> site_xpos (nsite, 3)`` (world frame; JAX, jit/vmap-able).

  For models whose bodies carry at most one joint each, a hinge or (on a body of the world) a
  free joint, as the biped's; raises ValueError naming the body otherwise. Equals ``mj_kinematics``'
  ``site_xpos`` to the float precision of ``qpos``.
  """
  free, hinge = int(mujoco.mjtJoint.mjJNT_FREE), int(mujoco.mjtJoint.mjJNT_HINGE)
  joints: list[int | None] = [None] * m.nbody
  for b in range(1, m.nbody):
    n, j0 = int(m.body_jntnum[b]), int(m.body_jntadr[b])
    kind = int(m.jnt_type[j0]) if n == 1 else None
    if n > 1 or (n == 1 and kind not in (free, hinge)) or (kind == free and int(m.body_parentid[b]) != 0):
      name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b)
      raise ValueError(f"site_positions: body {name!r} has joints other than one hinge or one free joint on the world")
    joints[b] = j0 if n == 1 else None
  parent = [int(p) for p in m.body_parentid]
  body_pos = np.asarray(m.body_pos, np.float64)
  body_rot = rotations.quat_to_mat_np(m.body_quat)
  jnt_pos = np.asarray(m.jnt_pos, np.float64)
  jnt_axis = np.asarray(m.jnt_axis, np.float64)
  qadr = [int(a) for a in m.jnt_qposadr]
  qpos0 = np.asarray(m.qpos0, np.float32)
  site_body = [int(b) for b in m.site_bodyid]
  site_pos = np.asarray(m.site_pos, np.float64)

  # Scalar components throughout (vectors as 3, rotations as 3x3 nested lists): under vmap every
  # operation is elementwise over the batch, which XLA:CPU fuses (written with vmapped 3x3 matrix
  # products the same kinematics ran several times slower).
  def mv(r, v):
    return [r[i][0] * v[0] + r[i][1] * v[1] + r[i][2] * v[2] for i in range(3)]

  def mm(a, b):
    return [[a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j] for j in range(3)] for i in range(3)]

  def add(u, v):
    return [u[i] + v[i] for i in range(3)]

  def hinge(axis, ang):
    """Rotation by ``ang`` about the unit ``axis`` (Rodrigues)."""
    c, s = jp.cos(ang), jp.sin(ang)
    x, y, z = (float(v) for v in axis)
    k = [[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]]
    kk = [[sum(k[i][n] * k[n][j] for n in range(3)) for j in range(3)] for i in range(3)]
    return [[(1.0 if i == j else 0.0) + s * k[i][j] + (1.0 - c) * kk[i][j] for j in range(3)] for i in range(3)]

  def const(v):
    return [float(x) for x in v]

  def fk(qpos: jax.Array) -> jax.Array:
    eye = [[1.0 if i == j else 0.0 for j in range(3)] for i in range(3)]
    xpos, xmat = [[0.0, 0.0, 0.0]], [eye]  # the world
    for b in range(1, m.nbody):
      p, j = parent[b], joints[b]
      if j is not None and int(m.jnt_type[j]) == free:
        a = qadr[j]
        q = qpos[a + 3 : a + 7]
        q = q / jp.sqrt(jp.sum(q * q))
        xpos.append([qpos[a], qpos[a + 1], qpos[a + 2]])
        xmat.append(rotations.quat_to_mat_components(q[0], q[1], q[2], q[3]))
        continue
      pos = add(xpos[p], mv(xmat[p], const(body_pos[b])))
      rot = mm(xmat[p], [const(r) for r in body_rot[b]])
      if j is not None:
        anchor = add(pos, mv(rot, const(jnt_pos[j])))
        rot = mm(rot, hinge(jnt_axis[j], qpos[qadr[j]] - qpos0[qadr[j]]))
        pos = [anchor[i] - d for i, d in enumerate(mv(rot, const(jnt_pos[j])))]
      xpos.append(pos)
      xmat.append(rot)
    sites = [add(xpos[b], mv(xmat[b], const(site_pos[i]))) for i, b in enumerate(site_body)]
    return jp.stack([jp.stack([jp.asarray(c, qpos.dtype) for c in p]) for p in sites])

  return fk


def default_threads() -> int:
  """The cores this process may run on."""
  try:
    return len(os.sched_getaffinity(0))
  except AttributeError:  # not on Linux
    return os.cpu_count() or 1


class NativeBatch:
  """``B`` episodes of one model, each on its own ``MjModel`` copy, stepped by ``mujoco.rollout``.

  ``friction`` (B,): each episode's sliding friction (every geom, as
  :func:`mjx_envs.biped.model.load_model` sets it). ``threads``: rollout threads (0 = every core).
  The state lives here as float64: :attr:`qpos` (B, nq), :attr:`qvel` (B, nv); :meth:`step`
  advances every episode by one physics step and returns the sensors MuJoCo computed from the
  state before the step (the timing convention of the dataset).
  """

  CONTROL_SPEC = int(mujoco.mjtState.mjSTATE_CTRL) | int(mujoco.mjtState.mjSTATE_XFRC_APPLIED)

  def __init__(self, m: mujoco.MjModel, friction: np.ndarray, threads: int = 0):
    friction = np.asarray(friction, np.float64).reshape(-1)
    if threads < 0:
      raise ValueError(f"threads={threads}: expected >= 0 (0 = every core)")
    if m.opt.integrator != mujoco.mjtIntegrator.mjINT_EULER or not (
      m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_EULERDAMP
    ):
      raise ValueError(
        "NativeBatch: the warm start is rebuilt from the velocity change, which needs the Euler "
        "integrator with implicit damping disabled (<flag eulerdamp='disable'/>)"
      )
    self.n = friction.shape[0]
    self.threads = threads or default_threads()
    self.dt = float(m.opt.timestep)
    self.nq, self.nv, self.nu, self.nbody = m.nq, m.nv, m.nu, m.nbody
    self.models = []
    for f in friction:
      mi = copy.copy(m)
      mi.geom_friction[:, 0] = f
      self.models.append(mi)
    self.datas = [mujoco.MjData(m) for _ in range(self.threads)]
    self._pool = mj_rollout.Rollout(nthread=self.threads if self.threads > 1 else 0)
    nstate = mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    # mjSTATE_FULLPHYSICS is [time, qpos, qvel, (act, history, plugin, plastic)], in bit order.
    self._x = np.zeros((self.n, nstate))
    self._x_next = np.zeros((self.n, 1, nstate))
    self._sens = np.zeros((self.n, 1, m.nsensordata))
    self._warm = np.zeros((self.n, self.nv))
    self._control = np.zeros((self.n, 1, mujoco.mj_stateSize(m, self.CONTROL_SPEC)))
    self._qpos = slice(1, 1 + self.nq)
    self._qvel = slice(1 + self.nq, 1 + self.nq + self.nv)

  def close(self) -> None:
    """Stop the thread pool."""
    self._pool.close()

  def set_state(self, qpos: np.ndarray, qvel: np.ndarray) -> None:
    """Every episode's state (B, nq), (B, nv), at time 0, with a cold solver warm start."""
    self._x[:] = 0.0
    self._x[:, self._qpos] = qpos
    self._x[:, self._qvel] = qvel
    self._warm[:] = 0.0

  @property
  def qpos(self) -> np.ndarray:
    return self._x[:, self._qpos]

  @property
  def qvel(self) -> np.ndarray:
    return self._x[:, self._qvel]

  def step(self, ctrl: np.ndarray, xfrc_body: int | None = None, xfrc: np.ndarray | None = None) -> np.ndarray:
    """One physics step of every episode under ``ctrl`` (B, nu) and, optionally, the external
    force and torque ``xfrc`` (B, 6) or force (B, 3) on body ``xfrc_body`` (world frame).
    Returns the sensor data (B, nsensordata) of the state before the step."""
    c = self._control[:, 0]
    c[:, : self.nu] = ctrl
    if xfrc is not None:
      a = self.nu + 6 * xfrc_body
      c[:, a : a + xfrc.shape[1]] = xfrc
    self._pool.rollout(
      self.models,
      self.datas,
      self._x,
      self._control,
      control_spec=self.CONTROL_SPEC,
      skip_checks=True,
      nstep=1,
      initial_warmstart=self._warm,
      state=self._x_next,
      sensordata=self._sens,
    )
    x1 = self._x_next[:, 0]
    np.subtract(x1[:, self._qvel], self._x[:, self._qvel], out=self._warm)
    self._warm /= self.dt
    self._x[:] = x1
    return self._sens[:, 0]
