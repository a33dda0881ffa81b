"""Trajectory optimisation and time-varying LQR through any step function.

Pure JAX pieces, used by :mod:`train.pilco` on the learned dynamics model
(and on the true MJX step for the upper bound):

* :func:`optimise_actions` — an open-loop action sequence from one start,
  ``u_t = u_max · tanh(z_t)``, Adam on ``z`` through the rollout (shooting,
  backpropagation through time). ``vmap`` it over restarts.
* :func:`bias_along` — the model's error along a real trajectory, a
  time-indexed correction that makes the model exact there (Abbeel et al. 2006).
* :func:`linearise_along` / :func:`tvlqr` — Jacobians ``A_t, B_t`` of the
  step along a nominal (``jax.jacobian``) and the backward Riccati recursion
  of the finite-horizon discrete LQR, ``u_t = u*_t - K_t (s_t - s*_t)``.
* :func:`nearest_index` / :func:`tracking_action` — the tracking controller:
  the nominal step is the one whose state is nearest (weighted, angles
  wrapped) to the current state, either over the whole nominal (*time-free*,
  a function of the observation alone) or only within a window of steps
  around the time since the start (``t``, ``window``; the controller then
  counts its steps). The time-free lookup can jump between far-apart steps
  that are about equally near, and its action chatters there; measured on
  the double swing-up, that drove the cart into the rail (train.pilco).

Shapes: state ``(n,)``, action ``(m,)``, nominal states ``S (T+1, n)``,
actions ``U (T, m)``, gains ``K (T, m, n)``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import optax


def rollout(step_fn: Callable, s0: jax.Array, U: jax.Array, bias: jax.Array | None = None) -> jax.Array:
  """States ``(T+1, n)`` of ``step_fn(s, a) -> s'`` from ``s0`` under actions ``U (T, m)``.

  ``bias (T, n)``: a time-indexed correction, ``s_{t+1} = step_fn(s_t, u_t) + bias[t]``
  (Abbeel, Quigley & Ng 2006, "Using inaccurate models in reinforcement
  learning": with ``bias[t] = s^real_{t+1} - f(s^real_t, u^real_t)`` the model
  reproduces the last real trajectory exactly, and only its derivatives are used).
  """
  if bias is None:
    bias = jnp.zeros(U.shape[:1] + s0.shape, s0.dtype)

  def body(s, ab):
    a, b = ab
    s2 = step_fn(s, a) + b
    return s2, s2

  _, S = jax.lax.scan(body, s0, (U, bias))
  return jnp.concatenate([s0[None], S])


def bias_along(step_fn: Callable, S: jax.Array, U: jax.Array) -> jax.Array:
  """``bias[t] = S[t+1] - step_fn(S[t], U[t])`` (T, n): the model's error along a real trajectory."""
  T = U.shape[0]
  return S[1 : T + 1] - jax.vmap(step_fn)(S[:T], U)


def trajectory_cost(
  step_fn: Callable,
  stage_cost: Callable,
  final_cost: Callable,
  s0: jax.Array,
  U: jax.Array,
  bias: jax.Array | None = None,
) -> jax.Array:
  """``Σ_t stage_cost(t, s_{t+1}, u_t) + final_cost(s_T)`` of the rollout from ``s0``."""
  S = rollout(step_fn, s0, U, bias)
  T = U.shape[0]
  c = jax.vmap(stage_cost)(jnp.arange(T), S[1:], U)
  return c.sum() + final_cost(S[-1])


def optimise_actions(
  step_fn: Callable,
  stage_cost: Callable,
  final_cost: Callable,
  s0: jax.Array,
  U0: jax.Array,
  iterations: int,
  lr: float = 0.05,
  u_max: float = 1.0,
  grad_clip: float = 10.0,
  lr_final_fraction: float = 1.0,
  bias: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array]:
  """Adam on the squashed action sequence; returns (U (T, m), cost per iteration).

  The learning rate decays from ``lr`` to ``lr · lr_final_fraction`` (cosine).
  ``U0`` is the warm start (|U0| < u_max; clipped to 0.999 u_max). The
  returned sequence is the best one seen (the cost of a shooting problem
  through chaotic dynamics is not monotone under Adam).
  """
  z0 = jnp.arctanh(jnp.clip(U0 / u_max, -0.999, 0.999))
  sched = optax.cosine_decay_schedule(lr, max(1, iterations), alpha=lr_final_fraction)
  tx = optax.chain(optax.clip_by_global_norm(grad_clip), optax.adam(sched))

  def loss(z):
    return trajectory_cost(step_fn, stage_cost, final_cost, s0, u_max * jnp.tanh(z), bias)

  def body(carry, _):
    z, opt, best_z, best_l = carry
    l, g = jax.value_and_grad(loss)(z)
    g = jnp.nan_to_num(g)
    better = l < best_l
    best_z = jnp.where(better, z, best_z)
    best_l = jnp.where(better, l, best_l)
    upd, opt = tx.update(g, opt, z)
    return (optax.apply_updates(z, upd), opt, best_z, best_l), l

  init = (z0, tx.init(z0), z0, jnp.asarray(jnp.inf, jnp.float32))
  (z, _, best_z, best_l), losses = jax.lax.scan(body, init, None, length=iterations)
  l_last = loss(z)
  best_z = jnp.where(l_last < best_l, z, best_z)
  return u_max * jnp.tanh(best_z), losses


def linearise_along(step_fn: Callable, S: jax.Array, U: jax.Array) -> tuple[jax.Array, jax.Array]:
  """``A_t = ∂s'/∂s``, ``B_t = ∂s'/∂a`` at ``(S[t], U[t])``: (T, n, n), (T, n, m)."""
  return jax.vmap(jax.jacobian(step_fn, argnums=(0, 1)))(S[: U.shape[0]], U)


def tvlqr(A: jax.Array, B: jax.Array, Q: jax.Array, R: jax.Array, P_final: jax.Array) -> tuple[jax.Array, jax.Array]:
  """Finite-horizon discrete LQR (backward Riccati): gains K (T, m, n), cost-to-go P (T+1, n, n).

  Minimises ``Σ_t e_t'Q e_t + v_t'R v_t + e_T'P_final e_T`` for
  ``e_{t+1} = A_t e_t + B_t v_t``; optimal ``v_t = -K_t e_t``.
  """

  def body(P, AB):
    At, Bt = AB
    S = R + Bt.T @ P @ Bt
    K = jnp.linalg.solve(S, Bt.T @ P @ At)
    Acl = At - Bt @ K
    Pn = Q + K.T @ R @ K + Acl.T @ P @ Acl
    Pn = 0.5 * (Pn + Pn.T)
    return Pn, (K, Pn)

  _, (K, P) = jax.lax.scan(body, P_final, (A, B), reverse=True)
  return K, jnp.concatenate([P, P_final[None]])


def state_error(s: jax.Array, ref: jax.Array, angle_dims: Sequence[int]) -> jax.Array:
  """``s - ref`` with the angle dimensions wrapped to (-π, π]."""
  e = s - ref
  idx = jnp.asarray(tuple(angle_dims), jnp.int32)
  if len(tuple(angle_dims)):
    ea = e[..., idx]
    e = e.at[..., idx].set(jnp.arctan2(jnp.sin(ea), jnp.cos(ea)))
  return e


def nearest_index(
  S: jax.Array, s: jax.Array, weights: jax.Array, angle_dims: Sequence[int]
) -> tuple[jax.Array, jax.Array]:
  """(index, weighted squared distance) of the state in ``S (N, n)`` nearest to ``s``."""
  e = state_error(s[None], S, angle_dims)
  d = jnp.sum(weights * e**2, axis=-1)
  k = jnp.argmin(d)
  return k, d[k]


def window_mask(phase: jax.Array, t: jax.Array, window: int) -> jax.Array:
  """Rows whose nominal step ``phase`` (N,) is within ``window`` steps of ``t``.

  ``t`` past the last step of the nominals opens every row (the time-free
  lookup), so a swing-up that failed can re-enter the nominal where it is.
  """
  last = jnp.max(phase)
  c = jnp.minimum(t, last)
  return (jnp.abs(phase - c) <= window) | (t > last)


def tracking_action(
  S: jax.Array,
  U: jax.Array,
  K: jax.Array,
  s: jax.Array,
  weights: jax.Array,
  angle_dims: Sequence[int],
  temperature: float = 0.0,
  phase: jax.Array | None = None,
  t: jax.Array | None = None,
  window: int = -1,
) -> jax.Array:
  """TVLQR around the nearest nominal step: ``U[k] - K[k] (s - S[k])`` (T = U.shape[0] rows).

  With ``t`` (control steps since the start), ``phase`` (T,) (each row's step
  within its nominal; rows of several nominals may be stacked) and
  ``window`` >= 0, only rows with ``|phase - t| <= window`` are searched
  (:func:`window_mask`); otherwise all rows (time-free).

  ``temperature`` > 0 blends the searched rows' TVLQR actions with weights
  ``softmax(-(d_k - d_min) / temperature)`` (d: the weighted squared distance)
  instead of taking the nearest one alone; 0 is the hard nearest step. The hard
  switch chatters between far-apart steps (or nominals) where two are about
  equally near, which drove the cart into the rail in the failures measured.
  """
  T = U.shape[0]
  e = state_error(s[None], S[:T], angle_dims)  # (T, n)
  d = jnp.sum(weights * e**2, axis=-1)
  if window >= 0 and t is not None:
    if phase is None:
      raise ValueError("tracking_action: a window needs each row's phase")
    d = jnp.where(window_mask(phase, t, window), d, jnp.inf)
  if not temperature:
    k = jnp.argmin(d)
    return U[k] - K[k] @ e[k]
  w = jax.nn.softmax(-(d - jnp.min(d)) / temperature)
  u = U - jnp.einsum("tan,tn->ta", K, e)  # (T, a)
  return w @ u
