"""Quaternion and rotation helpers, one home for the whole project (imports nothing of ours).

Convention: unit quaternions ``wxyz`` (scalar first, MuJoCo's), ``q`` maps body to world
(``v_world = R(q) v_body``), Hamilton product. The JAX functions take any leading shape; the
``*_np`` twins are float64 NumPy (for oracles that must never touch JAX).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def _mat_entries(w, x, y, z):
  return [
    1 - 2 * (y * y + z * z),
    2 * (x * y - w * z),
    2 * (x * z + w * y),
    2 * (x * y + w * z),
    1 - 2 * (x * x + z * z),
    2 * (y * z - w * x),
    2 * (x * z - w * y),
    2 * (y * z + w * x),
    1 - 2 * (x * x + y * y),
  ]


def quat_to_mat_components(w, x, y, z) -> list:
  """The rotation matrix of a unit quaternion given as four components (floats or arrays of
  any common shape), as a 3x3 nested list: the form for code that keeps vectors as component
  lists (elementwise over a batch, no (..., 3, 3) arrays)."""
  e = _mat_entries(w, x, y, z)
  return [e[0:3], e[3:6], e[6:9]]


def quat_to_mat(q, normalize: bool = False):
  """(..., 4) wxyz unit quaternion (world<-body) -> (..., 3, 3) rotation matrix; ``normalize``
  divides by the norm first (for a quaternion that has drifted off the unit sphere)."""
  if normalize:
    q = q / jnp.sqrt(jnp.sum(q * q, axis=-1, keepdims=True))
  r = _mat_entries(q[..., 0], q[..., 1], q[..., 2], q[..., 3])
  return jnp.stack(r, axis=-1).reshape(q.shape[:-1] + (3, 3))


def quat_to_mat_np(q: np.ndarray) -> np.ndarray:
  """NumPy float64 :func:`quat_to_mat` of the normalised quaternion."""
  q = np.asarray(q, np.float64)
  q = q / np.linalg.norm(q, axis=-1, keepdims=True)
  w, x, y, z = np.moveaxis(q, -1, 0)
  return np.stack(_mat_entries(w, x, y, z), axis=-1).reshape(q.shape[:-1] + (3, 3))


def mat_to_quat_np(R: np.ndarray) -> np.ndarray:
  """(..., 3, 3) -> (..., 4) wxyz with w >= 0 (Shepperd's method, NumPy float64)."""
  R = np.asarray(R, np.float64)
  flat = R.reshape(-1, 3, 3)
  out = np.zeros((flat.shape[0], 4))
  for n, m in enumerate(flat):
    tr = np.trace(m)
    if tr > 0:
      s = 2.0 * np.sqrt(1.0 + tr)
      out[n] = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    else:
      i = int(np.argmax(np.diag(m)))
      j, k = (i + 1) % 3, (i + 2) % 3
      s = 2.0 * np.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
      qv = np.zeros(4)
      qv[0] = (m[k, j] - m[j, k]) / s
      qv[1 + i] = 0.25 * s
      qv[1 + j] = (m[j, i] + m[i, j]) / s
      qv[1 + k] = (m[k, i] + m[i, k]) / s
      out[n] = qv
  out *= np.where(out[:, :1] < 0, -1.0, 1.0)
  return out.reshape(R.shape[:-2] + (4,))


def mat_to_quat(R):
  """(..., 3, 3) -> (..., 4) wxyz with w >= 0, in JAX: :func:`mat_to_quat_np`'s Shepperd method with
  its four branches (largest of w, x, y, z) selected elementwise."""
  m00, m01, m02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
  m10, m11, m12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
  m20, m21, m22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
  tr = m00 + m11 + m22
  safe = lambda a: jnp.sqrt(jnp.maximum(a, 1e-12))
  s0 = 2 * safe(1 + tr)
  s1 = 2 * safe(1 + m00 - m11 - m22)
  s2 = 2 * safe(1 - m00 + m11 - m22)
  s3 = 2 * safe(1 - m00 - m11 + m22)
  cands = [
    jnp.stack([0.25 * s0, (m21 - m12) / s0, (m02 - m20) / s0, (m10 - m01) / s0], -1),
    jnp.stack([(m21 - m12) / s1, 0.25 * s1, (m01 + m10) / s1, (m02 + m20) / s1], -1),
    jnp.stack([(m02 - m20) / s2, (m01 + m10) / s2, 0.25 * s2, (m12 + m21) / s2], -1),
    jnp.stack([(m10 - m01) / s3, (m02 + m20) / s3, (m12 + m21) / s3, 0.25 * s3], -1),
  ]
  diag_max = jnp.argmax(jnp.stack([m00, m11, m22], -1), -1) + 1
  pick = jnp.where(tr > 0, 0, diag_max)
  q = cands[0]
  for k in (1, 2, 3):
    q = jnp.where((pick == k)[..., None], cands[k], q)
  return q * jnp.where(q[..., :1] < 0, -1.0, 1.0)


def _mul_entries(a, b):
  aw, ax, ay, az = a
  bw, bx, by, bz = b
  return [
    aw * bw - ax * bx - ay * by - az * bz,
    aw * bx + ax * bw + ay * bz - az * by,
    aw * by - ax * bz + ay * bw + az * bx,
    aw * bz + ax * by - ay * bx + az * bw,
  ]


def quat_mul(a, b):
  """Hamilton product a * b, (..., 4) wxyz each."""
  return jnp.stack(_mul_entries(jnp.moveaxis(a, -1, 0), jnp.moveaxis(b, -1, 0)), axis=-1)


def quat_mul_np(a: np.ndarray, b: np.ndarray) -> np.ndarray:
  """NumPy :func:`quat_mul`."""
  return np.stack(_mul_entries(np.moveaxis(a, -1, 0), np.moveaxis(b, -1, 0)), axis=-1)


def quat_conj(q):
  """Conjugate (the inverse of a unit quaternion), (..., 4)."""
  return q * jnp.asarray([1.0, -1.0, -1.0, -1.0], q.dtype)


def quat_conj_np(q: np.ndarray) -> np.ndarray:
  return np.asarray(q) * np.array([1.0, -1.0, -1.0, -1.0])


def quat_from_rotvec(r):
  """Rotation vector (..., 3) (axis times angle, rad) -> (..., 4) wxyz; exact, smooth at 0."""
  th2 = jnp.sum(r * r, axis=-1)
  th = jnp.sqrt(jnp.where(th2 > 0, th2, 1.0))
  small = th2 < 1e-12
  half_sinc = jnp.where(small, 0.5 - th2 / 48.0, jnp.sin(0.5 * th) / th)  # sin(th/2)/th
  w = jnp.where(small, 1.0 - th2 / 8.0, jnp.cos(0.5 * th))
  return jnp.concatenate([w[..., None], half_sinc[..., None] * r], axis=-1)


def quat_from_rotvec_np(r: np.ndarray) -> np.ndarray:
  """NumPy :func:`quat_from_rotvec`."""
  r = np.asarray(r, np.float64)
  th2 = np.sum(r * r, axis=-1)
  th = np.sqrt(np.where(th2 > 0, th2, 1.0))
  small = th2 < 1e-12
  half_sinc = np.where(small, 0.5 - th2 / 48.0, np.sin(0.5 * th) / th)
  w = np.where(small, 1.0 - th2 / 8.0, np.cos(0.5 * th))
  return np.concatenate([w[..., None], half_sinc[..., None] * r], axis=-1)


def _rpy_entries(xp, q):
  w, x, y, z = (q[..., i] for i in range(4))
  roll = xp.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
  pitch = xp.arcsin(xp.clip(2 * (w * y - z * x), -1.0, 1.0))
  yaw = xp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
  return roll, pitch, yaw


def quat_to_rpy(q):
  """(..., 4) wxyz -> (..., 3) roll, pitch, yaw (rad; ZYX Tait-Bryan: R = Rz(yaw) Ry(pitch) Rx(roll))."""
  return jnp.stack(_rpy_entries(jnp, q), axis=-1)


def quat_to_rpy_np(q: np.ndarray) -> np.ndarray:
  """NumPy :func:`quat_to_rpy`."""
  return np.stack(_rpy_entries(np, np.asarray(q, np.float64)), axis=-1)


def rpy_to_quat_np(rpy: np.ndarray) -> np.ndarray:
  """(..., 3) roll, pitch, yaw (ZYX) -> (..., 4) wxyz, NumPy."""
  r, p, y = (0.5 * np.asarray(rpy, np.float64)[..., i] for i in range(3))
  cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
  return np.stack(
    [
      cr * cp * cy + sr * sp * sy,
      sr * cp * cy - cr * sp * sy,
      cr * sp * cy + sr * cp * sy,
      cr * cp * sy - sr * sp * cy,
    ],
    axis=-1,
  )


def wrap_angle(theta):
  """Angle(s) to (-π, π] through atan2(sin θ, cos θ) (the report's §2.4.5); NumPy in, NumPy out; JAX in, JAX out."""
  xp = jnp if isinstance(theta, jax.Array) else np
  return xp.arctan2(xp.sin(theta), xp.cos(theta))
