"""estimator.robot: leg kinematics from MJCF/URDF equals MuJoCo's own frames (float64, 1e-9).

The oracle is MuJoCo itself: ``mj_kinematics`` for the frame poses and ``mj_jac`` at the foot
point for the velocity and the Jacobian, all expressed in the base frame, with the base at rest
(a free base's qvel = 0) so that the world velocity of the foot is its velocity relative to the
base. The JAX path runs under ``jax.enable_x64`` (scoped: other tests keep float32).
"""

import os

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from estimator import kinematics, robot
from mjx_envs.biped import model as biped_model

GO1_URDF = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "realdata", "go1", "go1.urdf")
GO1_FEET = ("FR_foot", "FL_foot", "RR_foot", "RL_foot")
QUAD = os.path.join(os.path.dirname(robot.__file__), "assets", "quadruped_test.xml")
QUAD_FEET = ("FL_foot", "FR_foot", "RL_foot", "RR_foot")


def _frame_world(m, d, name):
  """World position (3,) and rotation (3, 3) of a site or body."""
  s = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, name)
  if s >= 0:
    return d.site_xpos[s].copy(), d.site_xmat[s].reshape(3, 3).copy(), int(m.site_bodyid[s])
  b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
  return d.xpos[b].copy(), d.xmat[b].reshape(3, 3).copy(), b


def _mujoco_feet(m, rb, q, qd):
  """MuJoCo's feet in the base frame: p (N, 3), v (N, 3), J (N, 3, n_joints)."""
  d = mujoco.MjData(m)
  d.qpos[:] = m.qpos0
  d.qvel[:] = 0.0
  jid = [m.joint(n).id for n in rb.joint_names]
  for i, j in enumerate(jid):
    d.qpos[m.jnt_qposadr[j]] = q[i]
    d.qvel[m.jnt_dofadr[j]] = qd[i]
  mujoco.mj_kinematics(m, d)
  mujoco.mj_comPos(m, d)
  pb, Rb, _ = _frame_world(m, d, rb.base_frame)
  cols = [int(m.jnt_dofadr[j]) for j in jid]
  P, V, J = [], [], []
  for f in rb.foot_names:
    pf, _, body = _frame_world(m, d, f)
    jacp = np.zeros((3, m.nv))
    mujoco.mj_jac(m, d, jacp, None, pf, body)
    P.append(Rb.T @ (pf - pb))
    V.append(Rb.T @ (jacp @ d.qvel))
    J.append(Rb.T @ jacp[:, cols])
  return np.array(P), np.array(V), np.array(J)


def _random_configs(m, rb, n, seed):
  rng = np.random.default_rng(seed)
  q = np.zeros((n, rb.n_joints))
  for i, name in enumerate(rb.joint_names):
    j = m.joint(name).id
    lo, hi = m.jnt_range[j] if m.jnt_limited[j] else (-np.pi, np.pi)
    q[:, i] = rng.uniform(lo, hi, n)
  return q, rng.normal(0.0, 3.0, (n, rb.n_joints))


def _check_against_mujoco(m, rb, n=16, seed=0):
  q, qd = _random_configs(m, rb, n, seed)
  ref = [_mujoco_feet(m, rb, q[i], qd[i]) for i in range(n)]
  P, V, J = (np.stack([r[k] for r in ref]) for k in range(3))
  # NumPy path
  p_np, v_np = robot.foot_pos_vel_body(q, qd, rb)
  np.testing.assert_allclose(p_np, P, rtol=0, atol=1e-9)
  np.testing.assert_allclose(v_np, V, rtol=0, atol=1e-9)
  np.testing.assert_allclose(robot.foot_jacobian_body(q, rb), J, rtol=0, atol=1e-9)
  # JAX path, batched and jitted, in float64
  with jax.enable_x64(True):
    f = jax.jit(lambda q, qd: (*robot.foot_pos_vel_body(q, qd, rb), robot.foot_jacobian_body(q, rb)))
    p_j, v_j, J_j = f(jnp.asarray(q, jnp.float64), jnp.asarray(qd, jnp.float64))
    assert p_j.dtype == jnp.float64
    np.testing.assert_allclose(np.asarray(p_j), P, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.asarray(v_j), V, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.asarray(J_j), J, rtol=0, atol=1e-9)
  # the feet really move with q (a test that cannot fail is a defect)
  assert np.ptp(P[:, :, 2]) > 0.05


def test_biped_equals_mujoco():
  m = biped_model.load_model()
  rb = robot.biped()
  assert rb.n_feet == 2 and rb.joint_names == biped_model.JOINTS
  _check_against_mujoco(m, rb)


def test_biped_description_equals_the_reports_reference_chain():
  """The generic description of the biped is the filter's kinematics.py chain, bit for bit."""
  rng = np.random.default_rng(3)
  q, qd = rng.uniform(-1.0, 1.0, (2, 64, 6))
  p_k, v_k = kinematics.foot_pos_vel_body(q, qd)
  p_r, v_r = robot.foot_pos_vel_body(q, qd, robot.biped())
  np.testing.assert_array_equal(p_k, p_r)
  np.testing.assert_array_equal(v_k, v_r)
  f = jax.jit(lambda q, qd: (kinematics.foot_pos_vel_body(q, qd), robot.foot_pos_vel_body(q, qd, robot.biped())))
  (pk, vk), (pr, vr) = f(jnp.asarray(q, jnp.float32), jnp.asarray(qd, jnp.float32))
  np.testing.assert_array_equal(np.asarray(pk), np.asarray(pr))
  np.testing.assert_array_equal(np.asarray(vk), np.asarray(vr))


def test_quadruped_of_other_axis_conventions_equals_mujoco():
  m = mujoco.MjModel.from_xml_path(QUAD)
  rb = robot.from_file(QUAD, "imu", QUAD_FEET)
  assert rb.n_feet == 4 and rb.n_joints == 13  # RR has a telescopic slide shank
  assert [sum(len(li.joints) for li in leg) for leg in rb.legs] == [3, 3, 3, 4]
  _check_against_mujoco(m, rb, seed=1)


def test_go1_urdf_with_missing_meshes_and_fixed_foot_links_equals_mujoco():
  if not os.path.exists(GO1_URDF):
    pytest.skip(f"Go1 log not on this machine ({GO1_URDF} absent)")
  with open(GO1_URDF, encoding="utf-8") as f:
    text = f.read()
  assert "package://" in text  # meshes that are not here
  for base in ("trunk", "imu_link"):  # imu_link: a fixed child of trunk, the legs' common body
    rb = robot.from_xml(text, base, GO1_FEET)
    assert rb.n_joints == 12
    _check_against_mujoco(robot.load_model(text), rb, seed=2)


def test_from_meta_reads_the_dataset_fields_and_defaults_to_the_biped():
  assert robot.from_meta({}) == robot.biped()
  with open(QUAD, encoding="utf-8") as f:
    text = f.read()
  joints = robot.from_file(QUAD, "imu", QUAD_FEET).joint_names[::-1]  # any order of q's columns
  rb = robot.from_meta(
    {
      "model_xml": text,
      "model_format": "mjcf",
      "base_frame": "imu",
      "foot_names": list(QUAD_FEET),
      "joint_names": joints,
    }
  )
  assert rb.joint_names == joints
  as_bytes = {"model_xml": text.encode(), "base_frame": b"imu", "foot_names": [f.encode() for f in QUAD_FEET]}
  assert robot.from_meta({**as_bytes, "model_format": b"mjcf"}) == robot.from_file(QUAD, "imu", QUAD_FEET)
  _check_against_mujoco(mujoco.MjModel.from_xml_path(QUAD), rb, n=4, seed=4)
  hash(rb)  # a jit static argument


def test_bad_descriptions_name_the_field():
  with open(QUAD, encoding="utf-8") as f:
    text = f.read()
  with pytest.raises(ValueError, match="'nose'"):
    robot.from_xml(text, "imu", ("FL_foot", "nose"))
  with pytest.raises(ValueError, match="base_frame"):
    robot.from_meta({"model_xml": text, "foot_names": ["FL_foot"]})
  with pytest.raises(ValueError, match="RR_telescope"):
    robot.from_xml(
      text, "imu", QUAD_FEET, joint_names=[n for n in robot.default_joint_names(robot.load_model(text))][:12]
    )
  with pytest.raises(ValueError, match="has a joint"):  # a base frame below a leg joint
    robot.from_xml(text, "FL_thigh", QUAD_FEET)
  with pytest.raises(ValueError, match="columns"):
    robot.foot_pos_body(np.zeros((3, 5)), robot.biped())
