"""Leg kinematics of any legged robot from its MJCF or URDF: feet in the base frame, batched in JAX.

A :class:`Robot` is built from a compiled ``mujoco.MjModel`` (so from any file MuJoCo can load,
URDF included), the name of the base (IMU) frame and the names of the N contact frames. A frame
is a site or a body. For each foot it records the chain of bodies from the base down to the
foot, and for each body its fixed transform in its parent (``body_pos``, ``body_quat``) and its
joints (``jnt_pos``, ``jnt_axis``, ``qpos0``), exactly as MuJoCo's ``mj_kinematics`` composes
them: a hinge rotates the body about its anchor, a slide translates it along its axis. Any
number of legs and any number of hinge/slide joints per leg (ball and free joints inside a leg
are refused with the body's name).

URDF: MuJoCo fuses links behind fixed joints into their parents by default, which would erase
foot frames such as the Go1's ``FR_foot``; :func:`load_model` compiles URDF with
``fusestatic="false"`` and drops mesh geoms first, so that ``package://`` meshes that are not on
this machine do not stop it (meshes carry no kinematics).

Every function is written against an array namespace ``xp`` (``numpy`` or ``jax.numpy``) on
lists of components (each a Python float or an array): the chain's constant zeros and ones drop
out symbolically and every operation is elementwise over the batch, which XLA runs as a few
fused loops (the same chain as (..., 3, 3) matrix products was ~10x slower on CPU). The robot is
a frozen, hashable dataclass of tuples, so it can be a static argument of ``jax.jit``.

Foot velocity is the revolute/prismatic chain Jacobian, ``v = sum_j c_j qd_j`` with
``c_j = a_j x (p - o_j)`` for a hinge (axis ``a_j``, anchor ``o_j``, both in the base frame)
and ``c_j = a_j`` for a slide. ``tests/test_estimator_robot.py`` checks position, velocity and
Jacobian against MuJoCo's own ``mj_kinematics`` / ``mj_jac`` to 1e-9 in float64.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import xml.etree.ElementTree as ET
from collections.abc import Sequence

import mujoco
import numpy as np

from mjx_envs.biped import model as biped_model

# ---- component algebra (floats stay symbolic, arrays are elementwise over the batch) ------------


def _is(a, v) -> bool:
  return isinstance(a, float) and a == v


def mul(a, b):
  """a * b with 0 and 1 constants folded."""
  if _is(a, 0.0) or _is(b, 0.0):
    return 0.0
  if _is(a, 1.0):
    return b
  if _is(b, 1.0):
    return a
  return a * b


def add(*terms):
  """Sum of terms with 0 constants dropped."""
  out = 0.0
  for t in terms:
    if _is(t, 0.0):
      continue
    out = t if _is(out, 0.0) else out + t
  return out


def neg(a):
  return 0.0 if _is(a, 0.0) else -a


def matvec(M, v):
  """3x3 components @ 3 components."""
  return [add(*[mul(M[i][j], v[j]) for j in range(3)]) for i in range(3)]


def matmul(M, N):
  return [[add(*[mul(M[i][k], N[k][j]) for k in range(3)]) for j in range(3)] for i in range(3)]


def vadd(a, b):
  return [add(x, y) for x, y in zip(a, b)]


def vsub(a, b):
  return [add(x, neg(y)) for x, y in zip(a, b)]


def cross(a, b):
  """a x b on 3-component lists."""
  return [
    add(mul(a[1], b[2]), neg(mul(a[2], b[1]))),
    add(mul(a[2], b[0]), neg(mul(a[0], b[2]))),
    add(mul(a[0], b[1]), neg(mul(a[1], b[0]))),
  ]


def const(a):
  """A NumPy/tuple constant as nested Python floats (vector or 3x3)."""
  a = np.asarray(a, np.float64)
  return [float(x) for x in a] if a.ndim == 1 else [[float(x) for x in r] for r in a]


def sincos(xp, a):
  """sin, cos; in float32 JAX a polynomial (Taylor to degree 17/18 after reduction to [-pi, pi],
  error < 2e-7 for |a| <= pi, ~10x faster than XLA CPU's sin/cos, which dominated the measurement
  model)."""
  if xp is np or a.dtype != np.float32:
    return xp.sin(a), xp.cos(a)
  a = a - (2 * np.pi) * xp.round(a * (1 / (2 * np.pi)))
  x2 = a * a
  s = 1.0 / 355687428096000.0  # 1/17!
  for n in (15, 13, 11, 9, 7, 5, 3):
    s = s * (-x2) + 1.0 / float(np.prod(np.arange(1, n + 1)))
  s = (s * (-x2) + 1.0) * a
  c = 1.0 / 6402373705728000.0  # 1/18!, Horner in -x^2
  for n in (16, 14, 12, 10, 8, 6, 4, 2):
    c = c * (-x2) + 1.0 / float(np.prod(np.arange(1, n + 1)))
  c = c * (-x2) + 1.0
  return s, c


def axis_rot(xp, axis, angle):
  """Rodrigues: rotation by ``angle`` (...) about the unit ``axis`` (3,), as 3x3 components."""
  s, c = sincos(xp, angle)
  a = [float(x) for x in axis]
  k = [[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]]
  coord = [i for i in range(3) if abs(a[i]) == 1.0]
  if coord:  # a coordinate axis: the exact rotation, its ones and zeros kept symbolic
    i = coord[0]
    out = [
      [(1.0 if r == cc else 0.0) if (r == i or cc == i) else (c if r == cc else 0.0) for cc in range(3)]
      for r in range(3)
    ]
    for r in range(3):
      for cc in range(3):
        if k[r][cc] != 0.0:
          out[r][cc] = s if k[r][cc] > 0 else -s
    return out
  one_c = 1.0 - c
  return [[add(c if r == cc else 0.0, mul(k[r][cc], s), mul(a[r] * a[cc], one_c)) for cc in range(3)] for r in range(3)]


def stack_components(xp, comps, like):
  """Components (floats or arrays shaped like ``like``) -> array (..., n)."""
  return xp.stack([xp.broadcast_to(xp.asarray(c, like.dtype), like.shape) for c in comps], axis=-1)


def materialize(xp, comps):
  """An optimisation barrier on the array components (JAX only): XLA otherwise fuses a long
  elementwise chain into every stacked output and evaluates it once per output component."""
  if xp is np:
    return comps
  import jax  # optional for NumPy-only users of this module

  return jax.lax.optimization_barrier(comps)


# ---- the description --------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Joint:
  """One 1-dof joint of a chain body, in that body's frame.

  kind: "hinge" (rad) or "slide" (m). pos: (3,) anchor, m. axis: (3,) unit axis.
  index: column of this joint in ``q``. qpos0: the model's reference value (``q - qpos0`` moves it).
  """

  kind: str
  pos: tuple
  axis: tuple
  index: int
  qpos0: float


@dataclasses.dataclass(frozen=True)
class Link:
  """One body of a leg chain: its origin ``pos`` (3,) and frame ``rot`` (3x3, row-major tuples)
  in its parent's frame (the first link of a leg: in the base frame), then its joints in order."""

  pos: tuple
  rot: tuple
  joints: tuple


@dataclasses.dataclass(frozen=True)
class Robot:
  """Kinematic description of N legs relative to the base (IMU) frame; hashable (a jit static).

  Attributes:
    name: label (the model's name).
    base_frame: the site or body the estimates are expressed in (the IMU frame).
    foot_names: (N,) contact frames (site or body names); the foot point is the frame's origin.
    joint_names: (n_joints,) the order of the columns of ``q`` / ``qd``.
    legs: (N,) chains of :class:`Link` from the base down to the foot.
    foot_pos: (N,) foot point (3,) in the last link's frame (in the base frame for a leg without
      links).
  """

  name: str
  base_frame: str
  foot_names: tuple
  joint_names: tuple
  legs: tuple
  foot_pos: tuple

  @property
  def n_feet(self) -> int:
    return len(self.foot_names)

  @property
  def n_joints(self) -> int:
    return len(self.joint_names)


def _tup(a) -> tuple:
  a = np.asarray(a, np.float64)
  return tuple(float(x) for x in a) if a.ndim == 1 else tuple(tuple(float(x) for x in r) for r in a)


def _quat_mat(q) -> np.ndarray:
  m = np.zeros(9)
  mujoco.mju_quat2Mat(m, np.asarray(q, dtype=np.float64))
  return m.reshape(3, 3)


def _frame(m: mujoco.MjModel, name: str, what: str):
  """(body id, pos (3,), rot (3, 3)) of a site or body frame, in its body's frame."""
  s = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, name)
  if s >= 0:
    return int(m.site_bodyid[s]), np.array(m.site_pos[s], np.float64), _quat_mat(m.site_quat[s])
  b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
  if b >= 0:
    return b, np.zeros(3), np.eye(3)
  sites = [m.site(i).name for i in range(m.nsite)]
  bodies = [m.body(i).name for i in range(m.nbody)]
  raise ValueError(f"{what} {name!r} is neither a site nor a body of the model; sites: {sites}; bodies: {bodies}")


def _ancestors(m: mujoco.MjModel, b: int) -> list[int]:
  """b, its parent, ..., world (0)."""
  out = [b]
  while b != 0:
    b = int(m.body_parentid[b])
    out.append(b)
  return out


_KINDS = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))


def default_joint_names(m: mujoco.MjModel) -> tuple:
  """The model's hinge and slide joints in model order (the free/ball joints skipped)."""
  return tuple(m.joint(j).name for j in range(m.njnt) if int(m.jnt_type[j]) in _KINDS)


def from_model(
  m: mujoco.MjModel,
  base_frame: str,
  foot_names: Sequence[str],
  joint_names: Sequence[str] | None = None,
  name: str | None = None,
) -> Robot:
  """The legs of a compiled model relative to ``base_frame``.

  Args:
    m: the compiled model.
    base_frame: site or body name of the base (IMU) frame.
    foot_names: the N contact frames (site or body names).
    joint_names: the order of ``q``'s columns (default: the hinge/slide joints in model order);
      every joint on a leg chain must be named in it.
    name: label (default: the model's name).

  Raises:
    ValueError: naming the frame, body or joint at fault (unknown frame, a foot not below the
      base's chain, a joint on the base's side, a ball/free joint in a leg, a leg joint missing
      from ``joint_names``).
  """
  joint_names = tuple(default_joint_names(m) if joint_names is None else joint_names)
  for jn in joint_names:
    if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, jn) < 0:
      raise ValueError(f"joint {jn!r} (joint_names) not in the model; joints: {list(default_joint_names(m))}")
  col = {jn: i for i, jn in enumerate(joint_names)}
  foot_names = tuple(foot_names)
  if not foot_names:
    raise ValueError("foot_names is empty: name at least one contact frame")
  base_body, base_pos, base_rot = _frame(m, base_frame, "base frame")
  feet = [_frame(m, f, "foot frame") for f in foot_names]
  # The root: the deepest body that is an ancestor of the base and of every foot.
  common = _ancestors(m, base_body)
  for fb, _, _ in feet:
    anc = set(_ancestors(m, fb))
    common = [b for b in common if b in anc]
  root = common[0]
  # The base frame in the root's frame: the path root -> base must be rigid.
  for b in _ancestors(m, base_body):
    if b == root:
      break
    if m.body_jntnum[b]:
      raise ValueError(
        f"base frame {base_frame!r}: body {m.body(b).name!r} between it and the legs' common body "
        f"{m.body(root).name!r} has a joint, so the base moves relative to the legs"
      )
    base_pos = np.array(m.body_pos[b], np.float64) + _quat_mat(m.body_quat[b]) @ base_pos
    base_rot = _quat_mat(m.body_quat[b]) @ base_rot
  legs, foot_pos = [], []
  for fname, (fb, fpos, _) in zip(foot_names, feet):
    bodies = []
    for b in _ancestors(m, fb):
      if b == root:
        break
      bodies.append(b)
    bodies = bodies[::-1]
    links = []
    for k, b in enumerate(bodies):
      pos = np.array(m.body_pos[b], np.float64)
      rot = _quat_mat(m.body_quat[b])
      if k == 0:  # the first body in the base frame
        pos = base_rot.T @ (pos - base_pos)
        rot = base_rot.T @ rot
      joints = []
      for j in range(int(m.body_jntadr[b]), int(m.body_jntadr[b]) + int(m.body_jntnum[b])):
        typ = int(m.jnt_type[j])
        if typ not in _KINDS:
          raise ValueError(f"foot {fname!r}: body {m.body(b).name!r} has a ball or free joint; legs take hinge/slide")
        jn = m.joint(j).name
        if jn not in col:
          raise ValueError(f"foot {fname!r}: joint {jn!r} on its chain is not in joint_names {list(joint_names)}")
        axis = np.array(m.jnt_axis[j], np.float64)
        kind = "hinge" if typ == int(mujoco.mjtJoint.mjJNT_HINGE) else "slide"
        joints.append(
          Joint(kind, _tup(m.jnt_pos[j]), _tup(axis / np.linalg.norm(axis)), col[jn], float(m.qpos0[m.jnt_qposadr[j]]))
        )
      links.append(Link(_tup(pos), _tup(rot), tuple(joints)))
    if not bodies:  # the foot on the root body itself: a fixed point in the base frame
      fpos = base_rot.T @ (fpos - base_pos)
    legs.append(tuple(links))
    foot_pos.append(_tup(fpos))
  label = name if name is not None else bytes(m.names).split(b"\0")[0].decode()
  return Robot(label, base_frame, foot_names, joint_names, tuple(legs), tuple(foot_pos))


def _strip_meshes(root: ET.Element, model_format: str) -> None:
  """Removes what references mesh files (no kinematics in them) from a parsed robot file."""
  if model_format == "urdf":
    for link in root.iter("link"):
      for tag in ("visual", "collision"):
        for el in list(link.findall(tag)):
          if el.find("geometry/mesh") is not None:
            link.remove(el)
    return
  for parent in root.iter():
    for el in list(parent):
      if el.tag in ("mesh", "hfield", "texture", "skin") and parent.tag == "asset":
        parent.remove(el)
      elif el.tag == "geom" and (el.get("mesh") is not None or el.get("type") in ("mesh", "hfield", "sdf")):
        parent.remove(el)
      elif el.tag == "material" and parent.tag == "asset" and el.get("texture") is not None:
        el.attrib.pop("texture")


def _guess_format(text: str) -> str:
  root = ET.fromstring(text)
  if root.tag == "robot":
    return "urdf"
  if root.tag == "mujoco":
    return "mjcf"
  raise ValueError(f"robot file root element <{root.tag}>: expected <robot> (URDF) or <mujoco> (MJCF)")


def load_model(text: str, model_format: str | None = None) -> mujoco.MjModel:
  """Compiles a robot file's text for kinematics: mesh references dropped, URDF with
  ``fusestatic="false"`` so that frames behind fixed joints (feet, IMU) stay bodies.

  Args:
    text: the MJCF or URDF text.
    model_format: "mjcf" or "urdf" (default: from the root element).
  """
  fmt = (model_format or _guess_format(text)).lower()
  if fmt not in ("mjcf", "urdf"):
    raise ValueError(f"model_format={model_format!r}: expected 'mjcf' or 'urdf'")
  root = ET.fromstring(text)
  _strip_meshes(root, fmt)
  if fmt == "urdf":
    for old in root.findall("mujoco"):
      root.remove(old)
    mj = ET.SubElement(root, "mujoco")
    ET.SubElement(mj, "compiler", fusestatic="false", discardvisual="true")
  return mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))


def from_xml(
  text: str,
  base_frame: str,
  foot_names: Sequence[str],
  joint_names: Sequence[str] | None = None,
  model_format: str | None = None,
) -> Robot:
  """:func:`from_model` of a robot file's text (MJCF or URDF, see :func:`load_model`)."""
  return from_model(load_model(text, model_format), base_frame, foot_names, joint_names)


def from_file(
  path: str,
  base_frame: str,
  foot_names: Sequence[str],
  joint_names: Sequence[str] | None = None,
  model_format: str | None = None,
) -> Robot:
  """:func:`from_xml` of a file; the format from the extension (``.urdf``) or the root element."""
  with open(path, encoding="utf-8") as f:
    text = f.read()
  if model_format is None and os.path.splitext(path)[1].lower() == ".urdf":
    model_format = "urdf"
  return from_xml(text, base_frame, foot_names, joint_names, model_format)


def from_meta(meta: dict | None) -> Robot:
  """The robot of a dataset's ``meta``: ``model_xml`` (the robot file's text), ``model_format``
  ("mjcf"/"urdf", default from the text), ``base_frame``, ``foot_names`` and ``joint_names``
  (default: the model's order). Without ``model_xml`` (the recorder's biped logs): :func:`biped`.

  Raises:
    ValueError: a field missing (named) or the frames/joints not in the file.
  """
  meta = meta or {}
  text = meta.get("model_xml")
  if text is None or (isinstance(text, str) and not text.strip()):
    return biped()
  if isinstance(text, bytes):
    text = text.decode("utf-8")
  for k in ("base_frame", "foot_names"):
    if meta.get(k) is None:
      raise ValueError(f"dataset meta has model_xml but no {k!r}: name the robot's base frame and contact frames")
  s = lambda x: x.decode() if isinstance(x, bytes) else str(x)  # HDF5 attributes may come back as bytes
  names = lambda v: None if v is None else tuple(s(x) for x in v)
  fmt = meta.get("model_format")
  return _cached_from_xml(
    text,
    s(meta["base_frame"]),
    names(meta["foot_names"]),
    names(meta.get("joint_names")),
    None if fmt is None else s(fmt),
  )


@functools.lru_cache(maxsize=16)
def _cached_from_xml(text, base_frame, foot_names, joint_names, model_format) -> Robot:
  return from_xml(text, base_frame, foot_names, joint_names, model_format)


@functools.lru_cache(maxsize=1)
def biped() -> Robot:
  """The project's biped (``mjx_envs/biped/assets/biped.xml``): IMU site, feet L, R."""
  return from_model(biped_model.load_model(), "imu", biped_model.FEET, biped_model.JOINTS, name="biped")


# ---- kinematics -------------------------------------------------------------------------------


def leg_components(xp, robot: Robot, q, leg: int):
  """Foot position and each joint's anchor and axis of one leg in the base frame, as components.

  q: the ``n_joints`` joint coordinates as a list of components (floats or arrays (...)).
  Returns p_foot [3], and per joint of the leg (chain order): kinds, anchors [3], axes [3],
  columns in q.
  """
  rot = const(np.eye(3))
  pos = [0.0, 0.0, 0.0]
  kinds, anchors, axes, cols = [], [], [], []
  for link in robot.legs[leg]:
    pos = vadd(pos, matvec(rot, const(link.pos)))
    rot = matmul(rot, const(link.rot))
    for jt in link.joints:
      jpos = const(jt.pos)
      anchor = vadd(pos, matvec(rot, jpos))
      axis = matvec(rot, const(jt.axis))
      qj = q[jt.index] if jt.qpos0 == 0.0 else q[jt.index] - jt.qpos0
      if jt.kind == "hinge":
        rot = matmul(rot, axis_rot(xp, jt.axis, qj))
        pos = vsub(anchor, matvec(rot, jpos))  # rotate about the anchor
      else:
        pos = vadd(pos, [mul(a, qj) for a in axis])
      kinds.append(jt.kind)
      anchors.append(anchor)
      axes.append(axis)
      cols.append(jt.index)
  p_foot = vadd(pos, matvec(rot, const(robot.foot_pos[leg])))
  return p_foot, kinds, anchors, axes, cols


def jacobian_columns(p_foot, kinds, anchors, axes):
  """d p_foot / d q_j per joint of a leg: ``a x (p - o)`` (hinge) or ``a`` (slide)."""
  return [cross(a, vsub(p_foot, o)) if k == "hinge" else a for k, o, a in zip(kinds, anchors, axes)]


def foot_pos_vel_components(xp, q, qd, robot: Robot | None = None, omega: bool = False):
  """Feet positions and velocities in the base frame on component lists.

  Args:
    xp: ``numpy`` or ``jax.numpy``.
    q, qd: ``n_joints`` components each (rad or m, rad/s or m/s), ``robot.joint_names`` order.
    robot: default :func:`biped`.
    omega: also return each foot link's angular velocity relative to the base, in the base frame
      (sum of hinge ``axis_j qd_j``).

  Returns:
    p[leg][3] (m), v[leg][3] (m/s) and, with ``omega``, w[leg][3] (rad/s).
  """
  robot = robot or biped()
  ps, vs, ws = [], [], []
  for leg in range(robot.n_feet):
    p, kinds, anchors, axes, cols = leg_components(xp, robot, q, leg)
    v = [0.0, 0.0, 0.0]
    w = [0.0, 0.0, 0.0]
    for k, c, a, j in zip(kinds, jacobian_columns(p, kinds, anchors, axes), axes, cols):
      v = vadd(v, [mul(ci, qd[j]) for ci in c])
      if k == "hinge":
        w = vadd(w, [mul(ai, qd[j]) for ai in a])
    ps.append(p)
    vs.append(v)
    ws.append(w)
  return (ps, vs, ws) if omega else (ps, vs)


def _namespace(x):
  if isinstance(x, np.ndarray):
    return np
  import jax.numpy as jnp  # optional for NumPy-only users of this module

  return jnp


def _split(a, n: int, what: str):
  if a.shape[-1] != n:
    raise ValueError(f"{what} has {a.shape[-1]} columns; the robot has {n} joints")
  return [a[..., j] for j in range(n)]


def foot_pos_body(q, robot: Robot | None = None, xp=None):
  """Foot points in the base frame. q: (..., n_joints) -> p_foot_body (..., N, 3), m."""
  xp = xp or _namespace(q)
  robot = robot or biped()
  qs = _split(q, robot.n_joints, "q")
  like = q[..., 0]
  feet = [stack_components(xp, leg_components(xp, robot, qs, leg)[0], like) for leg in range(robot.n_feet)]
  return xp.stack(feet, axis=-2)


def foot_pos_vel_body(q, qd, robot: Robot | None = None, xp=None):
  """Foot points and their velocities in the base frame (the base's own motion excluded).

  q, qd: (..., n_joints) -> p_foot_body (..., N, 3) m, v_foot_body (..., N, 3) m/s, with
  ``v_foot_body = J(q) qd`` (the report's ^B P and ^B V of eqs. (10)-(15)).
  """
  xp = xp or _namespace(q)
  robot = robot or biped()
  like = q[..., 0]
  ps, vs = foot_pos_vel_components(xp, _split(q, robot.n_joints, "q"), _split(qd, robot.n_joints, "qd"), robot)
  ps, vs = materialize(xp, (ps, vs))
  return (
    xp.stack([stack_components(xp, p, like) for p in ps], axis=-2),
    xp.stack([stack_components(xp, v, like) for v in vs], axis=-2),
  )


def foot_jacobian_body(q, robot: Robot | None = None, xp=None):
  """d p_foot_body / d q: (..., n_joints) -> (..., N, 3, n_joints); each foot's block is non-zero
  only in the columns of its own chain's joints."""
  xp = xp or _namespace(q)
  robot = robot or biped()
  qs = _split(q, robot.n_joints, "q")
  like = q[..., 0]
  legs = []
  for leg in range(robot.n_feet):
    p, kinds, anchors, axes, cols = leg_components(xp, robot, qs, leg)
    full = [[0.0] * robot.n_joints for _ in range(3)]
    for c, j in zip(jacobian_columns(p, kinds, anchors, axes), cols):
      for i in range(3):
        full[i][j] = add(full[i][j], c[i])
    legs.append(xp.stack([stack_components(xp, row, like) for row in full], axis=-2))
  return xp.stack(legs, axis=-3)
