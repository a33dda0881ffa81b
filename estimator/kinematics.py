"""Leg kinematics of the point-foot biped: foot position and velocity in the base (IMU) frame.

The chain constants (body offsets, body and joint frames, joint axes, foot sites) are read once
from the same MJCF the simulator uses (``mjx_envs/biped/assets/biped.xml``), so the filter's
kinematics is MuJoCo's kinematics by construction; ``tests/test_estimator_filter.py``
checks it against ``mj_kinematics``'s ``site_xpos`` to 1e-9 m in float64.

This module is the report's biped reference (its 3-hinge chains and the DH tables below). The
filter itself uses the generic :mod:`estimator.robot` description, which for the biped is this
chain bit for bit (``tests/test_estimator_robot.py``) and shares its component algebra.

Every function is written against an array namespace ``xp`` (``numpy`` or ``jax.numpy``), so the
JAX filter and the float64 NumPy reference (:mod:`estimator.numpy_ref`) share one derivation
but not one implementation path (the NumPy one never touches JAX).

Foot velocity is the analytic revolute-chain Jacobian, ``v = sum_j (a_j x (p - o_j)) qd_j``
with ``a_j`` the joint axis and ``o_j`` its anchor, both in the base frame; the test checks it
against ``jax.jacfwd`` of the position. No pinocchio.

The report's DH tables (Appendix B) are implemented in :func:`dh_foot_pos` for the
cross-check in :func:`dh_crosscheck`; they describe the real robot's URDF, not this MJCF, and
the measured disagreement is reported, not forced to zero (see ``notes/issue5.md``).
"""

from __future__ import annotations

import dataclasses
import functools

import mujoco
import numpy as np

from estimator import robot
from mjx_envs.biped import model as biped_model

N_LEGS = 2
N_JOINTS = 6


@dataclasses.dataclass(frozen=True)
class LegChain:
  """Constants of both legs' kinematic chains, expressed relative to the IMU site frame.

  Attributes (NumPy float64; L = 3 joints per leg):
    body_pos: (2, L, 3) body origin in its parent's frame (the first one in the IMU frame).
    body_rot: (2, L, 3, 3) body frame in its parent's frame (rotation matrix).
    jnt_pos: (2, L, 3) joint anchor in its body's frame.
    jnt_axis: (2, L, 3) unit joint axis in its body's frame.
    jnt_index: (2, L) index of each joint in ``q`` (the 6 joint coordinates, JOINTS order).
    site_pos: (2, 3) foot site (sphere centre) in the last body's frame.
  """

  body_pos: np.ndarray
  body_rot: np.ndarray
  jnt_pos: np.ndarray
  jnt_axis: np.ndarray
  jnt_index: np.ndarray
  site_pos: np.ndarray


def _quat_to_mat(q: np.ndarray) -> np.ndarray:
  m = np.zeros(9)
  mujoco.mju_quat2Mat(m, np.asarray(q, dtype=np.float64))
  return m.reshape(3, 3)


def chain_from_model(m: mujoco.MjModel, imu_site: str = "imu", feet: tuple[str, str] = biped_model.FEET) -> LegChain:
  """Walks from each foot site up to the floating base and records the chain constants.

  Raises ValueError naming the offending body when the chain is not three hinge joints
  between the floating base and the foot (the only structure the filter supports).
  """
  imu = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, imu_site)
  if imu < 0:
    raise ValueError(f"site {imu_site!r} not in the model; sites: {[m.site(i).name for i in range(m.nsite)]}")
  base = int(m.site_bodyid[imu])
  imu_rot = _quat_to_mat(m.site_quat[imu])
  imu_pos = np.array(m.site_pos[imu], dtype=np.float64)
  bp, br, jp, ja, ji, sp = [], [], [], [], [], []
  for foot in feet:
    s = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, foot)
    if s < 0:
      raise ValueError(f"foot site {foot!r} not in the model")
    bodies = []
    b = int(m.site_bodyid[s])
    while b != base:
      if b == 0:
        raise ValueError(f"foot site {foot!r} is not below the IMU's body {m.body(base).name!r}")
      bodies.append(b)
      b = int(m.body_parentid[b])
    bodies = bodies[::-1]
    if len(bodies) != 3:
      raise ValueError(
        f"foot {foot!r}: expected 3 bodies between the base and the foot, got {[m.body(i).name for i in bodies]}"
      )
    lp, lr, ljp, lja, lji = [], [], [], [], []
    for k, b in enumerate(bodies):
      if m.body_jntnum[b] != 1 or m.jnt_type[m.body_jntadr[b]] != mujoco.mjtJoint.mjJNT_HINGE:
        raise ValueError(f"body {m.body(b).name!r}: expected exactly one hinge joint")
      j = int(m.body_jntadr[b])
      pos = np.array(m.body_pos[b], dtype=np.float64)
      rot = _quat_to_mat(m.body_quat[b])
      if k == 0:  # express the first body in the IMU site frame
        pos = imu_rot.T @ (pos - imu_pos)
        rot = imu_rot.T @ rot
      lp.append(pos)
      lr.append(rot)
      ljp.append(np.array(m.jnt_pos[j], dtype=np.float64))
      axis = np.array(m.jnt_axis[j], dtype=np.float64)
      lja.append(axis / np.linalg.norm(axis))
      lji.append(int(m.jnt_qposadr[j]) - 7)  # qpos = [xyz, quat, q]
    site_rot = _quat_to_mat(m.site_quat[s])
    del site_rot  # only the site's position matters (a point foot)
    bp.append(lp)
    br.append(lr)
    jp.append(ljp)
    ja.append(lja)
    ji.append(lji)
    sp.append(np.array(m.site_pos[s], dtype=np.float64))
  return LegChain(np.array(bp), np.array(br), np.array(jp), np.array(ja), np.array(ji, dtype=np.int64), np.array(sp))


@functools.lru_cache(maxsize=1)
def default_chain() -> LegChain:
  """The chain of the project's biped MJCF (parsed once)."""
  return chain_from_model(biped_model.load_model())


# The component algebra (floats folded symbolically, arrays elementwise over the batch) lives in
# estimator.robot, shared with the generic description; the names below are this module's aliases.
_mul, _add, _neg, _mv, _mm = robot.mul, robot.add, robot.neg, robot.matvec, robot.matmul
_vadd, _vsub, _cross, _const = robot.vadd, robot.vsub, robot.cross, robot.const
_sincos, _axis_rot = robot.sincos, robot.axis_rot


def _leg_components(xp, chain: LegChain, q, leg: int):
  """Foot position, joint anchors and axes of one leg in the IMU frame, as components.

  q: (..., 6). Returns p_foot [3], anchors [3 joints][3], axes [3 joints][3].
  """
  rot = _const(np.eye(3))
  pos = [0.0, 0.0, 0.0]
  anchors, axes = [], []
  for k in range(3):
    pos = _vadd(pos, _mv(rot, _const(chain.body_pos[leg, k])))
    rot = _mm(rot, _const(chain.body_rot[leg, k]))
    jpos = _const(chain.jnt_pos[leg, k])
    anchor = _vadd(pos, _mv(rot, jpos))
    axes.append(_mv(rot, _const(chain.jnt_axis[leg, k])))
    rot = _mm(rot, _axis_rot(xp, chain.jnt_axis[leg, k], q[..., int(chain.jnt_index[leg, k])]))
    pos = _vsub(anchor, _mv(rot, jpos))  # rotate about the anchor
    anchors.append(anchor)
  p_foot = _vadd(pos, _mv(rot, _const(chain.site_pos[leg])))
  return p_foot, anchors, axes


_stack = robot.stack_components


def foot_pos_body(q, chain: LegChain | None = None, xp=None):
  """Foot sphere centres in the base/IMU frame. q: (..., 6) -> (..., 2, 3) (L, R), metres."""
  xp = xp or _namespace(q)
  chain = chain or default_chain()
  like = q[..., 0]
  return xp.stack([_stack(xp, _leg_components(xp, chain, q, leg)[0], like) for leg in range(N_LEGS)], axis=-2)


def foot_jacobian_body(q, chain: LegChain | None = None, xp=None):
  """d p_foot_body / d q: (..., 6) -> (..., 2, 3, 6); each leg's block is non-zero only in its
  own three columns. Column j is ``a_j x (p_foot - o_j)`` (revolute joint)."""
  xp = xp or _namespace(q)
  chain = chain or default_chain()
  like = q[..., 0]
  legs = []
  for leg in range(N_LEGS):
    p, anchors, axes = _leg_components(xp, chain, q, leg)
    full = [[0.0] * N_JOINTS for _ in range(3)]
    for k in range(3):
      col = _cross(axes[k], _vsub(p, anchors[k]))
      for i in range(3):
        full[i][int(chain.jnt_index[leg, k])] = col[i]
    legs.append(xp.stack([_stack(xp, row, like) for row in full], axis=-2))
  return xp.stack(legs, axis=-3)


def foot_pos_vel_components(xp, q, qd, chain: LegChain | None = None, omega: bool = False):
  """Like :func:`foot_pos_vel_body` on component lists: q, qd are 6 arrays each (JOINTS order);
  returns p[leg][3], v[leg][3] (floats or arrays) and, with ``omega``, the last link's angular
  velocity relative to the base, in the base frame, w[leg][3] (sum of axis_j qd_j)."""
  chain = chain or default_chain()
  qv = _Components(q)
  ps, vs, ws = [], [], []
  for leg in range(N_LEGS):
    p, anchors, axes = _leg_components(xp, chain, qv, leg)
    v = [0.0, 0.0, 0.0]
    w = [0.0, 0.0, 0.0]
    for k in range(3):
      col = _cross(axes[k], _vsub(p, anchors[k]))
      qdk = qd[int(chain.jnt_index[leg, k])]
      v = _vadd(v, [_mul(ci, qdk) for ci in col])
      w = _vadd(w, [_mul(ai, qdk) for ai in axes[k]])
    ps.append(p)
    vs.append(v)
    ws.append(w)
  return (ps, vs, ws) if omega else (ps, vs)


class _Components:
  """Lets ``q[..., j]`` read component j of a list (the chain code indexes q that way)."""

  def __init__(self, comps):
    self.comps = comps

  def __getitem__(self, idx):
    return self.comps[idx[-1]]


materialize = robot.materialize


def foot_pos_vel_body(q, qd, chain: LegChain | None = None, xp=None):
  """Foot positions and velocities in the base frame (the frame's own motion excluded).

  q, qd: (..., 6) rad, rad/s -> p_foot_body (..., 2, 3) m, v_foot_body (..., 2, 3) m/s with
  ``v_foot_body = J(q) qd`` (the report's ^B P and ^B V of eqs. (10)-(15)).
  """
  xp = xp or _namespace(q)
  like = q[..., 0]
  ps, vs = foot_pos_vel_components(
    xp, [q[..., j] for j in range(N_JOINTS)], [qd[..., j] for j in range(N_JOINTS)], chain
  )
  ps, vs = materialize(xp, (ps, vs))
  return (xp.stack([_stack(xp, p, like) for p in ps], axis=-2), xp.stack([_stack(xp, v, like) for v in vs], axis=-2))


def _namespace(x):
  if isinstance(x, np.ndarray):
    return np
  import jax.numpy as jnp

  return jnp


# ----------------------------------------------------------------------------------------------
# The report's DH tables (Appendix B), for the cross-check only.

_DH_ARGS = (
  np.arctan2(0.0095, 0.7976),
  np.arctan2(0.15, 0.25981),
  np.arctan2(0.15, 0.25981) + np.arctan2(0.15, 0.25566),
)


def dh_table(q3: np.ndarray, leg: int) -> list:
  """The report's DH_TABLE_L (leg 0) / DH_TABLE_R (leg 1) rows (a, alpha, d, theta), verbatim
  from Appendix B, for the three joint angles ``q3`` of that leg (abad, hip, knee)."""
  a = _DH_ARGS
  t1, t2, t3 = q3
  if leg == 0:
    return [
      (0.0, 0.0, 0.0, a[0]),
      (np.sqrt(0.25981**2 + 0.15**2), 0.0, 0.34, -a[0] + t1),
      (0.0, np.pi / 2, 0.0, t2 + a[1]),
      (np.sqrt(0.15**2 + 0.25981**2), np.pi, 0.0, t3 + a[2]),
      (np.sqrt(0.15**2 + 0.25566**2), 0.0, 0.0, 0.0),
    ]
  return [
    (0.0, 0.0, 0.0, -a[0]),
    (np.sqrt(0.25981**2 + 0.15**2), 0.0, 0.34, a[0] + t1),
    (0.0, np.pi / 2, 0.0, t2 - a[1]),
    (np.sqrt(0.15**2 + 0.25981**2), np.pi, 0.0, t3 - a[2]),
    (np.sqrt(0.15**2 + 0.25566**2), 0.0, 0.0, 0.0),
  ]


def dh_table_figure(q3: np.ndarray, leg: int) -> list:
  """The 4-row table of the report's Figure 11 (right leg, a_{i-1}, alpha_{i-1}, d_i, theta_i);
  its "alpha_1" offset is taken as the code's ``args[0]``. Used for both legs (the figure gives
  no left table)."""
  del leg
  t1, t2, t3 = q3
  return [
    (-np.hypot(0.074, 0.07976), 0.0, -0.073, t1 + _DH_ARGS[0]),
    (0.0, np.pi / 2, 0.0, t2),
    (np.hypot(0.15, 0.25981), np.pi, 0.0, t3),
    (np.hypot(0.15, 0.25566), 0.0, 0.0, 0.0),
  ]


def dh_transform(a: float, alpha: float, d: float, theta: float, modified: bool = True) -> np.ndarray:
  """One DH link transform (4x4). ``modified`` (Craig, the report's a_{i-1}, alpha_{i-1} header):
  RotX(alpha) TransX(a) RotZ(theta) TransZ(d); otherwise classic: RotZ(theta) TransZ(d)
  TransX(a) RotX(alpha)."""
  ca, sa, ct, st = np.cos(alpha), np.sin(alpha), np.cos(theta), np.sin(theta)
  if modified:
    return np.array(
      [[ct, -st, 0.0, a], [st * ca, ct * ca, -sa, -sa * d], [st * sa, ct * sa, ca, ca * d], [0.0, 0.0, 0.0, 1.0]]
    )
  return np.array(
    [[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st], [0.0, sa, ca, d], [0.0, 0.0, 0.0, 1.0]]
  )


def dh_foot_pos(q3: np.ndarray, leg: int, modified: bool = True, table=dh_table) -> np.ndarray:
  """Foot position (3,) in the DH base frame from the report's table for one leg."""
  t = np.eye(4)
  for row in table(q3, leg):
    t = t @ dh_transform(*row, modified=modified)
  return t[:3, 3]


def _kabsch(src: np.ndarray, dst: np.ndarray):
  """Best rigid transform (R, t) with dst ~ R src + t (least squares), and its residuals."""
  cs, cd = src.mean(0), dst.mean(0)
  u, _, vt = np.linalg.svd((src - cs).T @ (dst - cd))
  dfix = np.diag([1.0, 1.0, np.sign(np.linalg.det(vt.T @ u.T))])
  r = vt.T @ dfix @ u.T
  t = cd - r @ cs
  return r, t, np.linalg.norm(src @ r.T + t - dst, axis=1)


def dh_crosscheck(n: int = 500, seed: int = 0) -> dict:
  """Measures how far the report's DH legs are from this model's legs.

  For ``n`` random joint configurations inside the joint ranges it compares, per leg: the raw
  foot position (DH base frame vs IMU frame), the same after the best rigid alignment (Kabsch;
  what is left is a genuine geometric difference, not a choice of frame), and the hip-to-foot
  distance range. Returns a dict of metres (max and RMS), for both DH conventions.
  """
  m = biped_model.load_model()
  rng = np.random.default_rng(seed)
  lo, hi = m.jnt_range[1:, 0], m.jnt_range[1:, 1]
  q = rng.uniform(lo, hi, size=(n, N_JOINTS))
  ours = foot_pos_body(q)  # (n, 2, 3)
  chain = default_chain()
  out = {}
  for (tname, table), modified in [
    (("code", dh_table), True),
    (("code", dh_table), False),
    (("figure", dh_table_figure), True),
  ]:
    name = f"{tname}_{'modified' if modified else 'classic'}"
    for leg, side in enumerate("LR"):
      idx = chain.jnt_index[leg]
      dh = np.array([dh_foot_pos(q[i, idx], leg, modified, table) for i in range(n)])
      raw = np.linalg.norm(dh - ours[:, leg], axis=1)
      _, _, res = _kabsch(dh, ours[:, leg])
      out[f"{name}_{side}"] = {
        "raw_max_m": float(raw.max()),
        "raw_rms_m": float(np.sqrt(np.mean(raw**2))),
        "aligned_max_m": float(res.max()),
        "aligned_rms_m": float(np.sqrt(np.mean(res**2))),
        "dh_reach_m": [
          float(np.linalg.norm(dh - dh.mean(0), axis=1).min()),
          float(np.linalg.norm(dh - dh.mean(0), axis=1).max()),
        ],
      }
  # Link lengths as the two descriptions give them.
  out["link_lengths_m"] = {
    "thigh_mjcf": float(np.linalg.norm(chain.body_pos[0, 2])),
    "shank_mjcf": float(np.linalg.norm(chain.site_pos[0])),
    "thigh_dh": float(np.hypot(0.15, 0.25981)),
    "shank_dh": float(np.hypot(0.15, 0.25566)),
  }
  return out


if __name__ == "__main__":
  import json

  print(json.dumps(dh_crosscheck(), indent=1))
