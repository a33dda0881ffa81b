"""Rauch-Tung-Striebel smoother over the filter's output, for offline replay (beyond the report).

Uses the filter's per-axis structure: each world axis is an independent (2+N)-state
linear-Gaussian chain (see :mod:`estimator.filter`), so the backward pass works on (3, S, S)
covariances, S = 2 + N:

    P_pred = A P_k A^T + Q_{k+1},  G = P_k A^T P_pred^{-1},
    x_s,k = x_k + G (x_s,k+1 - A x_k - B u_{k+1}),  P_s,k = P_k + G (P_s,k+1 - P_pred) G^T.

A, B, Q are those of the step that led to k+1 (eqs. (9), (26)); on padding or a skipped
prediction A = I, Q = 0, so G = I and the smoothed state passes through unchanged. Float64 is
advisable (the swing feet's variances span many decades); ``run_smoother`` uses the dtype given.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from estimator import filter as F


class Smoothed(NamedTuple):
  """x: (..., T, 6 + 3N) smoothed means (eq. (2) order); P_axes: (..., T, 3, 2 + N, 2 + N)."""

  x: jax.Array
  P_axes: jax.Array


def _to_axes(x):
  """(..., 3S) -> (..., 3, S) per-axis layout."""
  return jnp.swapaxes(x.reshape(x.shape[:-1] + (x.shape[-1] // 3, 3)), -1, -2)


def smooth_trajectory(params: F.FilterParams, inputs: F.Inputs, est: F.Estimates) -> Smoothed:
  """RTS backward pass for one trajectory (no batch axis); ``est`` needs ``P_axes``."""
  if est.P_axes is None:
    raise ValueError("smooth_trajectory needs the filter's covariances: run_filter(..., return_cov=True)")
  x_f = _to_axes(est.x)  # (T, 3, S)
  P_f = est.P_axes  # (T, 3, S, S)
  n_feet = x_f.shape[-1] - 2
  q_foot, _ = F.foot_noise(params, n_feet)
  dtype = x_f.dtype
  one = jnp.ones((), dtype)
  dt = jnp.where(inputs.predict & inputs.valid, inputs.dt_s, 0.0).astype(dtype)  # (T,)
  gate = one + (one - inputs.trust) * params.swing_scale  # (T, N)

  def back(carry, k_inputs):
    xs_next, Ps_next = carry
    x_k, P_k, dt1, gate1, u1, uf1 = k_inputs  # dt, gate, u, u_foot of step k+1
    A = jnp.eye(2 + n_feet, dtype=dtype).at[0, 1].set(dt1)
    q = dt1 * jnp.stack([params.q_pos * one, params.q_vel * one] + [q_foot[f] * gate1[f] for f in range(n_feet)])
    P_pred = jnp.einsum("ab,cbd,ed->cae", A, P_k, A) + jnp.diag(q)[None]
    x_pred = jnp.einsum("ab,cb->ca", A, x_k)
    x_pred = x_pred.at[:, 0].add(0.5 * dt1 * dt1 * u1).at[:, 1].add(dt1 * u1)
    x_pred = x_pred.at[:, 2:].add(dt1 * jnp.swapaxes(uf1, 0, 1))
    # G^T = P_pred^{-1} A P_k (P_pred symmetric positive definite)
    AP = jnp.einsum("ab,cbd->cad", A, P_k)
    Gt = jnp.linalg.solve(P_pred, AP)
    G = jnp.swapaxes(Gt, -1, -2)
    xs = x_k + jnp.einsum("cab,cb->ca", G, xs_next - x_pred)
    Ps = P_k + jnp.einsum("cab,cbd,ced->cae", G, Ps_next - P_pred, G)
    Ps = 0.5 * (Ps + jnp.swapaxes(Ps, -1, -2))
    return (xs, Ps), (xs, Ps)

  xs_last, Ps_last = x_f[-1], P_f[-1]
  u_foot = jnp.zeros_like(inputs.z_pos) if inputs.u_foot is None else inputs.u_foot
  seq = (x_f[:-1], P_f[:-1], dt[1:], gate[1:], inputs.u_world[1:], u_foot[1:])
  _, (xs, Ps) = jax.lax.scan(back, (xs_last, Ps_last), seq, reverse=True)
  xs = jnp.concatenate([xs, xs_last[None]], 0)
  Ps = jnp.concatenate([Ps, Ps_last[None]], 0)
  return Smoothed(x=F.axes_to_state(xs), P_axes=Ps)


@functools.partial(jax.jit, static_argnames=("meta_dt", "dtype", "robot"))
def _run(params, arrays, meta_dt, dtype, robot):
  p = params.astype(dtype)
  inputs = F.make_inputs(p, F.SensorBatch(**arrays, meta={"dt_s": meta_dt}), dtype, robot=robot)
  est = F.filter_inputs(p, inputs, return_cov=True)
  sm = jax.vmap(functools.partial(smooth_trajectory, p))(inputs, est)
  return est, sm


def run_smoother(params: F.FilterParams, batch, dtype=jnp.float32, robot=None):
  """Filter and RTS-smooth a padded Batch: returns (Estimates with P_axes, Smoothed).
  ``robot``: default the batch's (:func:`estimator.filter.batch_robot`)."""
  dtype = jnp.dtype(dtype)
  if dtype == jnp.float64 and not jax.config.jax_enable_x64:
    raise ValueError("run_smoother(dtype=float64) needs `with jax.enable_x64(True):`")
  F.check_orientation(batch)
  return _run(params, F.sensor_arrays(batch), F.batch_dt(batch), dtype, robot or F.batch_robot(batch))
