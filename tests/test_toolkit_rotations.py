"""toolkit.rotations against SciPy's Rotation (the oracle), JAX twins against the NumPy ones."""

import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial.transform import Rotation

from toolkit import rotations as r


def _random_quats(n, seed):
  q = np.random.default_rng(seed).normal(size=(n, 4))
  q /= np.linalg.norm(q, axis=-1, keepdims=True)
  return q


def _scipy(q_wxyz):
  return Rotation.from_quat(np.asarray(q_wxyz)[..., [1, 2, 3, 0]])


def test_matrices_products_rotvecs_and_angles_equal_scipy():
  q, p = _random_quats(64, 0), _random_quats(64, 1)
  R = _scipy(q).as_matrix()
  np.testing.assert_allclose(r.quat_to_mat_np(3.0 * q), R, atol=1e-12)  # renormalised
  comps = r.quat_to_mat_components(*np.moveaxis(q, -1, 0))
  np.testing.assert_allclose(np.moveaxis(np.array(comps), (0, 1), (-2, -1)), R, atol=1e-12)
  qm = r.mat_to_quat_np(R)
  np.testing.assert_allclose(np.abs(np.sum(qm * q, -1)), 1.0, atol=1e-12)  # same rotation (q ~ -q)
  assert np.all(qm[:, 0] >= 0)
  prod = r.quat_mul_np(q, p)
  np.testing.assert_allclose(r.quat_to_mat_np(prod), (_scipy(q) * _scipy(p)).as_matrix(), atol=1e-12)
  np.testing.assert_allclose(r.quat_mul_np(q, r.quat_conj_np(q)), np.tile([1.0, 0, 0, 0], (64, 1)), atol=1e-12)
  rv = np.random.default_rng(2).normal(size=(64, 3))
  rv[0] = 0.0
  rv[1] = 1e-8
  np.testing.assert_allclose(
    r.quat_to_mat_np(r.quat_from_rotvec_np(rv)), Rotation.from_rotvec(rv).as_matrix(), atol=1e-12
  )
  rpy = r.quat_to_rpy_np(q)
  np.testing.assert_allclose(rpy, _scipy(q).as_euler("ZYX")[:, ::-1], atol=1e-9)  # ZYX: yaw, pitch, roll
  np.testing.assert_allclose(r.quat_to_mat_np(r.rpy_to_quat_np(rpy)), R, atol=1e-9)
  np.testing.assert_allclose(r.wrap_angle(np.array([np.pi + 0.1, -np.pi - 0.1, 0.3])), [-np.pi + 0.1, np.pi - 0.1, 0.3])


def test_jax_twins_equal_the_numpy_ones():
  q, p = _random_quats(16, 3), _random_quats(16, 4)
  rv = np.random.default_rng(5).normal(size=(16, 3))
  with jax.enable_x64(True):
    j = lambda a: jnp.asarray(a, jnp.float64)
    np.testing.assert_allclose(np.asarray(r.quat_to_mat(j(q))), r.quat_to_mat_np(q), atol=1e-14)
    np.testing.assert_allclose(np.asarray(r.quat_to_mat(j(2 * q), normalize=True)), r.quat_to_mat_np(q), atol=1e-14)
    np.testing.assert_allclose(np.asarray(r.quat_mul(j(q), j(p))), r.quat_mul_np(q, p), atol=1e-14)
    np.testing.assert_allclose(np.asarray(r.quat_conj(j(q))), r.quat_conj_np(q), atol=0)
    np.testing.assert_allclose(np.asarray(r.quat_from_rotvec(j(rv))), r.quat_from_rotvec_np(rv), atol=1e-14)
    np.testing.assert_allclose(np.asarray(r.quat_to_rpy(j(q))), r.quat_to_rpy_np(q), atol=1e-12)
    # every Shepperd branch: identity-near, and half-turns about x, y, z (trace <= 0)
    Rs = np.concatenate([r.quat_to_mat_np(q), r.quat_to_mat_np(np.eye(4)), r.quat_to_mat_np(np.eye(4) + 0.05)])
    np.testing.assert_allclose(np.asarray(r.mat_to_quat(j(Rs))), r.mat_to_quat_np(Rs), atol=1e-12)
    # differentiable at the zero rotation (the integrator's constant-rate step starts there)
    g = jax.grad(lambda v: r.quat_from_rotvec(v)[1])(jnp.zeros(3, jnp.float64))
    np.testing.assert_allclose(np.asarray(g), [0.5, 0.0, 0.0], atol=1e-12)
