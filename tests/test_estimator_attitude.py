"""estimator.attitude (Mahony's filter with gyro bias) against a float64 NumPy loop and by hand."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from estimator import attitude as A
from estimator import filter as F
from estimator import numpy_ref as nr
from toolkit import rotations

G = 9.81
DT = 1e-3


def _static_acc(rpy, T):
  """Specific force at rest, body frame: R^T (0, 0, g)."""
  R = rotations.quat_to_mat_np(rotations.rpy_to_quat_np(np.asarray(rpy)))
  return np.broadcast_to(R.T @ np.array([0.0, 0.0, G]), (T, 3)).copy()


def test_jax_equals_the_float64_numpy_loop_on_a_padded_batch():
  rng = np.random.default_rng(0)
  B, T = 3, 400
  gyro = rng.normal(0, 0.5, (B, T, 3))
  acc = np.array([0.0, 0.0, G]) + rng.normal(0, 2.0, (B, T, 3))  # |a| - g spans the gate
  mask = np.arange(T)[None] < np.array([[400], [250], [333]])
  p = A.default_params(k_p=2.0, k_i=0.1)
  init = rotations.rpy_to_quat_np(np.array([[0.1, -0.2, 0.3], [0.0, 0.0, 0.0], [-0.3, 0.1, 2.0]]))
  with jax.enable_x64(True):
    for q0, win in ((None, 0.0), (None, 0.05), (init, 0.0)):
      est = A.estimate_attitude(p, gyro, acc, mask, DT, init_quat=q0, dtype=jnp.float64, init_window_s=win)
      q, b = np.asarray(est.quat), np.asarray(est.gyro_bias)
      for i in range(B):
        qi = None if q0 is None else q0[i]
        q_ref, b_ref = nr.attitude_reference(p, gyro[i], acc[i], mask[i], DT, qi, n_init=max(1, round(win / DT)))
        np.testing.assert_allclose(q[i], q_ref, rtol=0, atol=1e-9)
        np.testing.assert_allclose(b[i], b_ref, rtol=0, atol=1e-9)
  # padding holds the state, and the bias really moved (the integral term is live)
  np.testing.assert_array_equal(q[1, 250:], np.broadcast_to(q[1, 249], q[1, 250:].shape))
  assert np.abs(b[0, -1]).max() > 1e-3


def test_constant_rate_about_the_vertical_is_integrated_exactly():
  """Level, turning at w about z: q(t) = (cos(w t / 2), 0, 0, sin(w t / 2)); the accelerometer's
  up agrees with the estimate for all t, so no correction enters."""
  T, w = 2000, 0.7
  gyro = np.broadcast_to([0.0, 0.0, w], (1, T, 3))
  acc = _static_acc([0.0, 0.0, 0.0], T)[None]
  with jax.enable_x64(True):
    q = np.asarray(A.estimate_attitude(None, gyro, acc, np.ones((1, T), bool), DT, dtype=jnp.float64).quat[0])
  t = (np.arange(T) + 1) * DT
  want = np.stack([np.cos(w * t / 2), 0 * t, 0 * t, np.sin(w * t / 2)], -1)
  np.testing.assert_allclose(q, want, rtol=0, atol=1e-9)


def test_static_tilt_converges_to_the_accelerometers_roll_and_pitch():
  """Started level while tilted (roll 0.3, pitch -0.2): the tilt error decays at ~k_p."""
  T = 12000
  acc = _static_acc([0.3, -0.2, 0.0], T)[None]
  p = A.default_params(k_p=1.0, k_i=0.0)
  level = np.array([[1.0, 0, 0, 0]])
  with jax.enable_x64(True):  # float32 resolves a 1e-3 s step of a 1e-5 rad error no more
    q = np.asarray(
      A.estimate_attitude(p, np.zeros((1, T, 3)), acc, np.ones((1, T), bool), DT, level, jnp.float64).quat[0]
    )
  rpy = rotations.quat_to_rpy_np(q)
  assert np.abs(rpy[1000, :2] - [0.3, -0.2]).max() > 0.05  # not there after 1 s ...
  np.testing.assert_allclose(rpy[-1, :2], [0.3, -0.2], atol=1e-5)  # ... there after 12 s (0.36 e^-12 rad)
  tilt = lambda k: np.linalg.norm(rpy[k, :2] - [0.3, -0.2])
  assert 0.3 < tilt(4000) / tilt(3000) < 0.4  # small-angle decay: e^(-k_p * 1 s) = 0.37
  # without an init the first accelerometer sample gives the tilt at once
  q0 = np.asarray(A.estimate_attitude(p, np.zeros((1, 10, 3)), acc[:, :10], np.ones((1, 10), bool), DT).quat[0])
  np.testing.assert_allclose(rotations.quat_to_rpy_np(q0[0])[:2], [0.3, -0.2], atol=1e-5)


def test_horizontal_gyro_bias_is_estimated():
  """At rest, level, with a constant gyro bias: the integral term learns its x, y components and
  the attitude stays level (the bias about the vertical is unobservable without a heading). With
  k_i = k_p^2 / 4 the small-angle error dynamics s^2 + k_p s + k_i are critically damped (double
  pole at -k_p / 2 = -0.5 /s): after 40 s the bias error is ~ |b| (1 + 20) e^-20 < 1e-9."""
  T = 40000
  bias = np.array([0.02, -0.015, 0.0])
  gyro = np.broadcast_to(bias, (1, T, 3))
  acc = _static_acc([0.0, 0.0, 0.0], T)[None]
  ones = np.ones((1, T), bool)
  with jax.enable_x64(True):
    est = A.estimate_attitude(A.default_params(k_p=1.0, k_i=0.25), gyro, acc, ones, DT, dtype=jnp.float64)
    b_hat, q_end = np.asarray(est.gyro_bias[0]), np.asarray(est.quat[0, -1])
    est0 = A.estimate_attitude(A.default_params(k_p=1.0, k_i=0.0), gyro, acc, ones, DT, dtype=jnp.float64)
    q0_end = np.asarray(est0.quat[0, -1])
  np.testing.assert_allclose(b_hat[-1, :2], bias[:2], atol=1e-6)
  assert np.abs(b_hat[5000, :2] - bias[:2]).max() > 1e-3  # not learnt after 5 s
  assert np.abs(rotations.quat_to_rpy_np(q_end)[:2]).max() < 1e-6
  # without the integral term a bias leaves a standing tilt error of |b| / k_p
  np.testing.assert_allclose(
    np.abs(rotations.quat_to_rpy_np(q0_end)[:2]), [0.02, 0.015], rtol=1e-3
  )  # roll from b_x, pitch from b_y


def test_fill_orientation_replaces_the_stream_and_bad_shapes_are_named():
  b = nr.synthetic_batch(2, 0.5, seed=1)
  filled = A.fill_orientation(b)
  assert filled.imu_quat.shape == b.imu_quat.shape and filled.meta["orientation_source"] == "mahony"
  assert not np.array_equal(filled.imu_quat, b.imu_quat)
  # on a noise-free walk the tilt is within a degree of the truth
  err = rotations.quat_to_rpy_np(filled.imu_quat) - rotations.quat_to_rpy_np(b.true_quat)
  assert np.abs(err[..., :2]).max() < np.deg2rad(1.0)
  # a log without an orientation stream is refused by the KF until one is estimated
  bare = b._replace(imu_quat=np.full_like(b.imu_quat, np.nan), meta={**b.meta, "has_orientation": False})
  with pytest.raises(ValueError, match="fill_orientation"):
    F.run_filter(F.cheetah_defaults(), bare)
  est = F.run_filter(F.cheetah_defaults(), A.fill_orientation(bare))
  assert np.all(np.isfinite(np.asarray(est.x)))
  with pytest.raises(ValueError, match="gyro"):
    A.estimate_attitude(None, np.zeros((4, 3)), np.zeros((4, 3)), np.ones(4, bool), DT)
