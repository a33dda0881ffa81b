"""Trajectory optimisation and TVLQR (models.trajopt) against closed-form oracles."""

import jax.numpy as jnp
import numpy as np
import pytest

from models import trajopt as to
from train import pilco

# a discretised double integrator (dt = 0.1): position, velocity; one force
A = np.array([[1.0, 0.1], [0.0, 1.0]], np.float32)
B = np.array([[0.005], [0.1]], np.float32)


def lin_step(s, a):
  return jnp.asarray(A) @ s + jnp.asarray(B) @ a


def test_rollout_and_linearisation_of_a_linear_system():
  U = jnp.linspace(-1, 1, 7)[:, None]
  s0 = jnp.array([0.3, -0.2])
  S = to.rollout(lin_step, s0, U)
  s, ref = np.asarray(s0), [np.asarray(s0)]
  for u in np.asarray(U):
    s = A @ s + B @ u
    ref.append(s)
  np.testing.assert_allclose(S, np.stack(ref), atol=1e-5)
  At, Bt = to.linearise_along(lin_step, S, U)
  assert At.shape == (7, 2, 2) and Bt.shape == (7, 2, 1)
  np.testing.assert_allclose(At, np.broadcast_to(A, (7, 2, 2)), atol=1e-6)
  np.testing.assert_allclose(Bt, np.broadcast_to(B, (7, 2, 1)), atol=1e-6)


def test_tvlqr_converges_to_the_infinite_horizon_lqr():
  # with constant (A, B) and the DARE solution as terminal cost, the
  # backward recursion stays at the fixed point; from P_T = 0 it converges
  # to it far from the end (oracle: scipy's DARE via pilco.lqr)
  K_inf, P_inf = pilco.lqr(A, B, (1.0, 0.5), 2.0)
  T = 200
  At = jnp.broadcast_to(jnp.asarray(A), (T, 2, 2))
  Bt = jnp.broadcast_to(jnp.asarray(B), (T, 2, 1))
  Q, R = jnp.diag(jnp.array([1.0, 0.5])), 2.0 * jnp.eye(1)
  K, P = to.tvlqr(At, Bt, Q, R, jnp.asarray(P_inf))
  np.testing.assert_allclose(K[0], K_inf, rtol=1e-3)
  np.testing.assert_allclose(P[0], P_inf, rtol=1e-3)
  K0, P0 = to.tvlqr(At, Bt, Q, R, jnp.zeros((2, 2)))
  assert P0.shape == (T + 1, 2, 2) and float(jnp.abs(P0[-1]).max()) == 0.0
  np.testing.assert_allclose(K0[0], K_inf, rtol=1e-3)
  # a finite-horizon oracle: the cost-to-go from e0 equals the simulated cost of the gains
  e, cost = jnp.array([1.0, -0.5]), 0.0
  for t in range(T):
    v = -K0[t] @ e
    cost += e @ Q @ e + v @ R @ v
    e = jnp.asarray(A) @ e + jnp.asarray(B) @ v
  np.testing.assert_allclose(float(cost), float(jnp.array([1.0, -0.5]) @ P0[0] @ jnp.array([1.0, -0.5])), rtol=1e-3)


def test_optimise_actions_finds_the_least_squares_optimum():
  # linear dynamics + quadratic cost: the optimal sequence solves a linear
  # least-squares problem (oracle); the actions stay well inside u_max
  T, s0 = 12, jnp.array([1.0, 0.0])
  r = 0.1

  def stage(t, s, a):
    return jnp.sum(s**2) + r * jnp.sum(a**2)

  U, losses = to.optimise_actions(
    lin_step, stage, lambda s: 10.0 * jnp.sum(s**2), s0, jnp.zeros((T, 1)), iterations=3000, lr=0.02, u_max=20.0
  )
  # s_{t+1} = A^{t+1} s0 + sum_j A^{t-j} B u_j ; stack as s = F s0 + G u
  F = np.stack([np.linalg.matrix_power(A, t + 1) for t in range(T)])
  G = np.zeros((T, 2, T))
  for t in range(T):
    for j in range(t + 1):
      G[t, :, j] = (np.linalg.matrix_power(A, t - j) @ B)[:, 0]
  w = np.ones(T)
  w[-1] = 11.0  # the final state is also in the stage cost
  Gs = np.concatenate([np.sqrt(w[t]) * G[t] for t in range(T)])
  fs = np.concatenate([np.sqrt(w[t]) * F[t] @ np.asarray(s0) for t in range(T)])
  lhs = np.concatenate([Gs, np.sqrt(r) * np.eye(T)])
  rhs = np.concatenate([-fs, np.zeros(T)])
  u_star = np.linalg.lstsq(lhs, rhs, rcond=None)[0]
  assert np.abs(u_star).max() < 5.0
  np.testing.assert_allclose(np.asarray(U[:, 0]), u_star, atol=2e-3 * np.abs(u_star).max())
  assert float(losses[-1]) < float(losses[0])


def test_tracking_action_is_time_free_and_angle_periodic():
  T = 5
  S = jnp.stack([jnp.array([0.1 * t, -np.pi + 0.5 * t, 0.2 * t, 0.0, 1.0, -1.0]) for t in range(T + 1)])
  U = jnp.arange(T, dtype=jnp.float32)[:, None]
  K = jnp.broadcast_to(jnp.array([[1.0, 2.0, 3.0, 0.1, 0.2, 0.3]]), (T, 1, 6))
  w = jnp.ones(6)
  for k in range(T):
    # on the nominal: the nominal action of that step
    np.testing.assert_allclose(to.tracking_action(S, U, K, S[k], w, (1, 2)), U[k], atol=1e-6)
    # a full turn in either angle changes nothing
    s2 = S[k] + jnp.array([0.0, 2 * np.pi, -2 * np.pi, 0, 0, 0])
    np.testing.assert_allclose(to.tracking_action(S, U, K, s2, w, (1, 2)), U[k], atol=1e-4)
  # off the nominal: U[k] - K e with e the wrapped error to the nearest step
  s = S[2] + jnp.array([0.01, 0.02, -0.01, 0.0, 0.05, 0.0])
  k, d = to.nearest_index(S[:T], s, w, (1, 2))
  assert int(k) == 2 and float(d) > 0
  np.testing.assert_allclose(to.tracking_action(S, U, K, s, w, (1, 2)), U[2] - K[2] @ (s - S[2]), atol=1e-5)


def test_windowed_lookup_tracks_the_step_near_the_time_since_the_start():
  # a nominal that passes the same state at steps 1 and 7: time-free, the lookup takes
  # either; with the time, the one within the window (hand-derived below)
  T = 10
  S = jnp.stack([jnp.array([0.1 * t, 0.0, 0.0, 0.0, 0.0, 0.0]) for t in range(T + 1)])
  S = S.at[7].set(S[1])
  U = jnp.arange(T, dtype=jnp.float32)[:, None]
  K = jnp.zeros((T, 1, 6))
  w, phase = jnp.ones(6), jnp.arange(T, dtype=jnp.int32)
  s = S[1]
  assert float(to.tracking_action(S, U, K, s, w, (1, 2))[0]) in (1.0, 7.0)
  for t, want in ((0, 1.0), (2, 1.0), (6, 7.0), (8, 7.0)):
    got = to.tracking_action(S, U, K, s, w, (1, 2), phase=phase, t=jnp.int32(t), window=2)
    assert float(got[0]) == want, (t, got)
  # outside any window of the state: the nearest row inside the window (t = 4: rows 2..6)
  got = to.tracking_action(S, U, K, s, w, (1, 2), phase=phase, t=jnp.int32(4), window=2)
  assert float(got[0]) == 2.0
  # past the nominal's last step every row is open again (time-free)
  np.testing.assert_array_equal(to.window_mask(phase, jnp.int32(T), 2), np.ones(T, bool))
  np.testing.assert_array_equal(to.window_mask(phase, jnp.int32(T - 1), 2), np.arange(T) >= T - 3)
  # stacked nominals: each row's own phase is compared with t
  ph2 = jnp.concatenate([jnp.arange(5), jnp.arange(5)]).astype(jnp.int32)
  np.testing.assert_array_equal(to.window_mask(ph2, jnp.int32(0), 1), np.array([1, 1, 0, 0, 0] * 2, bool))
  # the blend over the window only: at T -> 0 it is the hard windowed step
  got = to.tracking_action(S, U, K, s, w, (1, 2), 1e-4, phase=phase, t=jnp.int32(8), window=2)
  np.testing.assert_allclose(got, [7.0], atol=1e-4)
  with pytest.raises(ValueError, match="phase"):
    to.tracking_action(S, U, K, s, w, (1, 2), t=jnp.int32(0), window=2)


def test_bias_correction_reproduces_the_real_trajectory():
  # an inaccurate model (wrong B, no damping) corrected along a trajectory of
  # the "real" system reproduces that trajectory exactly under the same actions
  # (Abbeel et al. 2006); other actions give the model's own response plus the bias
  A_real = np.array([[1.0, 0.1], [-0.05, 0.97]], np.float32)
  real = lambda s, a: jnp.asarray(A_real) @ s + jnp.asarray(B) @ a + 0.01 * jnp.sin(s)
  model = lambda s, a: lin_step(s, 0.8 * a)
  U = 0.5 * jnp.cos(jnp.arange(15, dtype=jnp.float32))[:, None]
  s0 = jnp.array([0.2, 0.1])
  S_real = to.rollout(real, s0, U)
  bias = to.bias_along(model, S_real, U)
  assert bias.shape == (15, 2) and float(jnp.abs(bias).max()) > 1e-3
  np.testing.assert_allclose(to.rollout(model, s0, U, bias), S_real, atol=1e-5)
  # with no correction the model is off
  assert float(jnp.abs(to.rollout(model, s0, U) - S_real).max()) > 1e-2
  # linear model: a change dU moves the corrected rollout exactly as the model says
  dU = 0.1 * jnp.ones_like(U)
  np.testing.assert_allclose(
    to.rollout(model, s0, U + dU, bias) - S_real, to.rollout(model, jnp.zeros(2), dU), atol=1e-5
  )


def test_tracking_blend_limits():
  # temperature -> 0 is the hard nearest step; a huge temperature the plain average
  rng = np.random.default_rng(0)
  T, n = 7, 6
  S = jnp.asarray(rng.normal(size=(T + 1, n)), jnp.float32)
  U = jnp.asarray(rng.normal(size=(T, 1)), jnp.float32)
  K = jnp.asarray(rng.normal(size=(T, 1, n)), jnp.float32)
  s = S[3] + 0.01
  w = jnp.ones(n)
  hard = to.tracking_action(S, U, K, s, w, (1, 2))
  np.testing.assert_allclose(to.tracking_action(S, U, K, s, w, (1, 2), 1e-4), hard, atol=1e-5)
  e = np.asarray(to.state_error(s[None], S[:T], (1, 2)))
  mean = np.mean(np.asarray(U)[:, 0] - np.einsum("tn,tn->t", np.asarray(K)[:, 0], e))
  np.testing.assert_allclose(to.tracking_action(S, U, K, s, w, (1, 2), 1e6)[0], mean, rtol=1e-4)
