"""Attitude from gyro + accelerometer when a log has no orientation stream: Mahony's filter.

The explicit complementary filter of Mahony, Hamel & Pflimlin ("Nonlinear complementary
filters on the special orthogonal group", IEEE TAC 2008, eqs. (32)-(33)) with gyro-bias
estimation, on the wxyz world<-body quaternion of :mod:`toolkit.rotations`:

    v_hat = R(q)^T e_z                             (gravity's "up" as the estimate sees it, body)
    e     = w_acc * (a / |a|) x v_hat              (the accelerometer's tilt correction)
    w     = gyro - b + k_p e                       (corrected body rate, rad/s)
    q    <- q (x) exp(w dt / 2),  normalised        (exact integration of a constant rate)
    b    <- b - k_i e dt                           (bias, the integral term)

At rest the accelerometer measures the specific force ``R^T (0, 0, g)``, i.e. "up" in the body
frame, so ``e`` vanishes when the estimate's up agrees with it; a walking robot's accelerations
corrupt that reference, so the correction is weighted by ``w_acc = clip(1 - ||a| - g| /
acc_gate_mps2, 0, 1)`` (0: trust nothing while the specific force is far from 1 g). Roll,
pitch and the horizontal gyro biases are observable; yaw and the bias about the vertical are
not (no magnetometer): yaw drifts with the residual vertical gyro bias, and the initial heading
is a choice (``init_quat``, or 0 with roll/pitch from the first accelerometer sample).

Jittable and batched: :func:`estimate_attitude` is ``jit(vmap(lax.scan))`` over a padded
(B, T) batch with a mask (padding holds the state); :func:`fill_orientation` gives a Batch whose
``imu_quat`` is the estimate, so the KF (:mod:`estimator.filter`) runs on logs without an
orientation stream. ``tests/test_estimator_attitude.py`` checks it against a float64 NumPy loop
(:func:`estimator.numpy_ref.attitude_reference`) and hand-derived cases.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from toolkit import rotations

GRAVITY_MPS2 = 9.81


@flax.struct.dataclass
class AttitudeParams:
  """Gains of the Mahony filter (a pytree: differentiable leaves)."""

  k_p: jax.Array  # 1/s, proportional gain on the accelerometer's tilt error (bandwidth of the tilt fusion)
  k_i: jax.Array  # 1/s^2, integral gain (gyro-bias estimation; 0: no bias estimate)
  acc_gate_mps2: jax.Array  # |(|a| - g)| at which the accelerometer's weight reaches 0, m/s^2 (<= 0: always 1)
  gravity_mps2: jax.Array  # g, m/s^2

  def astype(self, dtype) -> AttitudeParams:
    return jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype), self)


def default_params(**overrides) -> AttitudeParams:
  """k_p = 0.2 /s: the tilt follows the accelerometer below ~0.03 Hz, far below a gait's step
  frequency (1-3 Hz), whose accelerations tilt the specific force by up to ~10 degrees; k_i =
  k_p^2 / 4 = 0.01 /s^2 makes the small-angle error dynamics s^2 + k_p s + k_i critically damped
  (double pole at -k_p / 2: bias learnt over ~10 s); accelerometer trusted within 3 m/s^2 of 1 g.
  ``bench/attitude_accuracy.py`` compares these with a faster correction on the simulated biped."""
  kw = dict(k_p=0.2, k_i=0.01, acc_gate_mps2=3.0, gravity_mps2=GRAVITY_MPS2)
  kw.update(overrides)
  return AttitudeParams(**{k: np.float32(v) for k, v in kw.items()})


class AttitudeEstimate(NamedTuple):
  """quat: (..., T, 4) wxyz world<-body; gyro_bias: (..., T, 3) rad/s, body frame."""

  quat: jax.Array
  gyro_bias: jax.Array


def tilt_quat(acc):
  """The level-yaw orientation (..., 4) whose "up" is the specific force ``acc`` (..., 3): roll
  and pitch of the accelerometer at rest, yaw 0."""
  ax, ay, az = acc[..., 0], acc[..., 1], acc[..., 2]
  roll = jnp.arctan2(ay, az)
  pitch = jnp.arctan2(-ax, jnp.sqrt(ay * ay + az * az))
  cr, sr, cp, sp = jnp.cos(0.5 * roll), jnp.sin(0.5 * roll), jnp.cos(0.5 * pitch), jnp.sin(0.5 * pitch)
  return jnp.stack([cr * cp, sr * cp, cr * sp, -sr * sp], axis=-1)  # Ry(pitch) Rx(roll)


def mahony_step(params: AttitudeParams, carry, inp):
  """One step for one trajectory. carry: (q (4,), b (3,)); inp: (gyro (3,), acc (3,), valid (),
  dt ()). Returns the new carry and (q, b) after the step."""
  q, b = carry
  gyro, acc, valid, dt = inp
  R = rotations.quat_to_mat(q)
  v_hat = R[2, :]  # R^T e_z
  a_norm = jnp.sqrt(jnp.sum(acc * acc))
  a_dir = acc / jnp.maximum(a_norm, 1e-9)
  gate = params.acc_gate_mps2
  w_acc = jnp.where(
    gate > 0, jnp.clip(1.0 - jnp.abs(a_norm - params.gravity_mps2) / jnp.maximum(gate, 1e-9), 0.0, 1.0), 1.0
  )
  e = w_acc * jnp.cross(a_dir, v_hat)
  w = gyro - b + params.k_p * e
  q_new = rotations.quat_mul(q, rotations.quat_from_rotvec(w * dt))
  q_new = q_new / jnp.sqrt(jnp.sum(q_new * q_new))
  b_new = b - params.k_i * e * dt
  q_new = jnp.where(valid, q_new, q)
  b_new = jnp.where(valid, b_new, b)
  return (q_new, b_new), (q_new, b_new)


def initial_tilt(acc, mask, n_init: int):
  """:func:`tilt_quat` of the mean specific force over the first ``n_init`` valid samples of one
  trajectory (acc (T, 3), mask (T,)): over whole strides a walking robot's accelerations average
  out and gravity remains (a single sample of a moving robot is off by up to ~10 degrees)."""
  n = max(1, min(int(n_init), acc.shape[0]))
  w = mask[:n].astype(acc.dtype)
  w = jnp.where(jnp.sum(w) > 0, w, jnp.zeros_like(w).at[0].set(1.0))
  return tilt_quat(jnp.sum(acc[:n] * w[:, None], axis=0) / jnp.sum(w))


def attitude_trajectory(
  params: AttitudeParams, gyro, acc, mask, dt_s: float, init_quat=None, init_bias=None, n_init: int = 1
):
  """The filter over one trajectory: gyro, acc (T, 3) (rad/s; m/s^2 specific force, body frame),
  mask (T,) bool. ``init_quat`` (4,): default :func:`initial_tilt` over ``n_init`` samples (yaw 0);
  ``init_bias`` (3,): default 0. Returns :class:`AttitudeEstimate` (T, ...)."""
  dtype = gyro.dtype
  q0 = initial_tilt(acc, mask, n_init) if init_quat is None else jnp.asarray(init_quat, dtype)
  b0 = jnp.zeros(3, dtype) if init_bias is None else jnp.asarray(init_bias, dtype)
  dt = jnp.full(mask.shape, dt_s, dtype)
  _, (q, b) = jax.lax.scan(functools.partial(mahony_step, params), (q0, b0), (gyro, acc, mask, dt))
  return AttitudeEstimate(quat=q, gyro_bias=b)


@functools.partial(jax.jit, static_argnames=("dt_s", "dtype", "has_init", "n_init"))
def _run(params, gyro, acc, mask, init_quat, dt_s, dtype, has_init, n_init):
  p = params.astype(dtype)
  gyro, acc = jnp.asarray(gyro, dtype), jnp.asarray(acc, dtype)
  if has_init:
    f = lambda g, a, m, q0: attitude_trajectory(p, g, a, m, dt_s, q0)
    return jax.vmap(f)(gyro, acc, mask, jnp.asarray(init_quat, dtype))
  return jax.vmap(lambda g, a, m: attitude_trajectory(p, g, a, m, dt_s, n_init=n_init))(gyro, acc, mask)


def estimate_attitude(
  params: AttitudeParams | None,
  gyro,
  acc,
  mask,
  dt_s: float,
  init_quat=None,
  dtype=jnp.float32,
  init_window_s: float = 0.0,
) -> AttitudeEstimate:
  """Attitude of a padded batch, ``jit(vmap(lax.scan))``.

  Args:
    params: gains (default :func:`default_params`).
    gyro: (B, T, 3) body rates, rad/s.
    acc: (B, T, 3) specific force, body frame, m/s^2.
    mask: (B, T) bool, False on padding (the estimate is held).
    dt_s: sample period, s.
    init_quat: (B, 4) wxyz initial orientations (e.g. a known heading), or None: yaw 0, roll and
      pitch from the mean specific force over the first ``init_window_s`` (at least one sample;
      offline replay may look ahead that far: the rest of the estimate is causal).
    dtype: float32, or float64 inside ``with jax.enable_x64(True):``.
    init_window_s: see ``init_quat``, s (0: the first sample).

  Returns:
    :class:`AttitudeEstimate` with quat (B, T, 4) and gyro_bias (B, T, 3).
  """
  params = params or default_params()
  dtype = jnp.dtype(dtype)
  if dtype == jnp.float64 and not jax.config.jax_enable_x64:
    raise ValueError("estimate_attitude(dtype=float64) needs `with jax.enable_x64(True):`")
  for name, a in (("gyro", gyro), ("acc", acc)):
    if np.ndim(a) != 3 or np.shape(a)[-1] != 3:
      raise ValueError(f"{name} has shape {np.shape(a)}; expected (B, T, 3)")
  if np.shape(mask) != np.shape(gyro)[:2]:
    raise ValueError(f"mask has shape {np.shape(mask)}; expected (B, T) = {np.shape(gyro)[:2]}")
  has_init = init_quat is not None
  q0 = init_quat if has_init else np.zeros((np.shape(gyro)[0], 4))
  n_init = max(1, int(round(init_window_s / dt_s)))
  return _run(params, gyro, acc, jnp.asarray(mask, bool), q0, float(dt_s), dtype, has_init, n_init)


def fill_orientation(
  batch, params: AttitudeParams | None = None, init_quat=None, dt_s: float | None = None, init_window_s: float = 1.0
):
  """A copy of ``batch`` (an :class:`estimator.data.Batch`) whose ``imu_quat`` is estimated from
  its gyro and accelerometer (the stream it carried, if any, is replaced), with
  ``meta['orientation_source'] = 'mahony'``. ``dt_s``: default ``meta['dt_s']``. Offline replay:
  the initial tilt from the mean specific force over the first ``init_window_s`` (see
  :func:`estimate_attitude`)."""
  meta = dict(getattr(batch, "meta", None) or {})
  dt = float(dt_s if dt_s is not None else meta.get("dt_s", meta.get("dt", 1e-3)))
  est = estimate_attitude(params, batch.gyro, batch.acc, batch.mask, dt, init_quat, init_window_s=init_window_s)
  meta["orientation_source"] = "mahony"
  quat = np.asarray(est.quat).astype(np.asarray(batch.gyro).dtype)
  return batch._replace(imu_quat=quat, meta=meta)
