"""The RTS smoother equals dense Gaussian conditioning on the filter's own linear model, and
beats the filter on noisy synthetic walks."""

import jax
import jax.numpy as jnp
import numpy as np

from estimator import filter as F
from estimator import numpy_ref as nr
from estimator import smoother as S


def test_smoother_equals_dense_gaussian_conditioning():
  params = F.cheetah_defaults(swing_scale=50.0, ramp_s=0.0)
  sim = nr.simulate_linear_gaussian(params, 1, 40, seed=4)
  one = {k: v[0] for k, v in sim["inputs"].items()}
  P0 = sim["P0"]
  with jax.enable_x64(True):
    p = params.astype(jnp.float64)
    inputs = F.Inputs(**jax.tree_util.tree_map(jnp.asarray, one))
    init = (jnp.asarray(sim["x0"].reshape(4, 3).T), jnp.asarray(np.stack([P0[c::3, c::3] for c in range(3)])))
    est = F.filter_trajectory(p, inputs, return_cov=True, init=init)
    sm = S.smooth_trajectory(p, inputs, est)
    x_s, x_f = np.asarray(sm.x), np.asarray(est.x)
  dense = nr.dense_posterior_mean(params, one, sim["x0"], P0)
  np.testing.assert_allclose(x_s, dense, rtol=0, atol=1e-8)
  np.testing.assert_allclose(x_f[-1], dense[-1], rtol=0, atol=1e-8)  # filter = smoother at T
  assert np.abs(x_f[:-1] - dense[:-1]).max() > 1e-6  # ... and not before


def test_smoother_reduces_velocity_error_on_a_linear_gaussian_model():
  params = F.cheetah_defaults(swing_scale=50.0, ramp_s=0.0)
  sim = nr.simulate_linear_gaussian(params, 32, 400, seed=5)
  inputs = F.Inputs(**jax.tree_util.tree_map(jnp.asarray, sim["inputs"]))
  with jax.enable_x64(True):
    p = params.astype(jnp.float64)
    inputs = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float64) if a.dtype.kind == "f" else a, inputs)
    P0 = sim["P0"]
    init = (jnp.asarray(sim["x0"].reshape(4, 3).T), jnp.asarray(np.stack([P0[c::3, c::3] for c in range(3)])))
    f = jax.vmap(lambda i: F.filter_trajectory(p, i, return_cov=True, init=init))
    est = jax.jit(f)(inputs)
    sm = jax.jit(jax.vmap(lambda i, e: S.smooth_trajectory(p, i, e)))(inputs, est)
    ef = np.asarray(est.x)[..., 3:6] - sim["truth"][..., 3:6]
    es = np.asarray(sm.x)[..., 3:6] - sim["truth"][..., 3:6]
  assert np.sqrt(np.mean(es**2)) < 0.8 * np.sqrt(np.mean(ef**2))


def test_run_smoother_on_a_padded_batch():
  b = nr.synthetic_batch(2, 1.0, seed=8, noise=nr.DEFAULT_NOISE, lengths=[1000, 600])
  est, sm = S.run_smoother(F.cheetah_defaults(), b)
  x = np.asarray(sm.x)
  assert np.all(np.isfinite(x))
  np.testing.assert_allclose(x[1, 599], np.asarray(est.x)[1, 599], atol=1e-6)  # end = filter
  np.testing.assert_array_equal(x[1, 600:], np.broadcast_to(x[1, 599], x[1, 600:].shape))
