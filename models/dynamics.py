"""Learned dynamics: a Flax MLP ensemble f(s, a) -> s' (report §2.7.1, Fig. 9).

The report fits "a multi-layer perceptron [...] with layers of 128 and 64
neurons" to (state, action) -> next state (eq. (31) learned instead of
derived). Here, as in the report, by default: hidden layers (128, 64),
Adam at 1e-3, 2000 iterations. On top of the report:

* the net predicts the state *delta* s' - s, not s' (the delta of a 50 ms
  step is small and smooth; s' itself is dominated by s);
* inputs are normalised (mean / std of the features) and so are the
  targets (mean / std of the deltas);
* angle dimensions enter as (sin, cos) so the model is periodic in them
  (the state keeps the raw angle, its delta is predicted as a plain number);
* an ensemble of ``ensemble_size`` independently initialised members, each
  trained on its own minibatch stream (PETS, Chua et al. 2018), whose spread
  is an uncertainty estimate.

Everything is a pure function of arrays over a params pytree
``{"net": stacked member params (E, ...), "norm": Normaliser}``; ``fit`` is one
jitted ``lax.scan`` over iterations, ``vmap``ped over members.

Shapes: state ``s`` (n_state,), action ``a`` (n_act,); batches put leading
axes in front. ``E`` = ensemble size.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax


@dataclasses.dataclass(frozen=True)
class DynamicsConfig:
  """MLP dynamics model. Defaults are the report's (§2.7.1, Fig. 9) where it gives one."""

  hidden: tuple[int, ...] = (128, 64)
  """Hidden layer widths (report: 128 and 64)."""
  learning_rate: float = 1e-3
  """Adam learning rate (report: 1e-3)."""
  iterations: int = 2000
  """Gradient steps per fit (report: 2000)."""
  batch_size: int = 1024
  """Transitions per gradient step and member."""
  ensemble_size: int = 1
  """Members (1 = a single MLP as in the report; > 1 = PETS-style ensemble)."""
  angle_dims: tuple[int, ...] = ()
  """State indices that are angles (fed to the net as sin, cos)."""

  def validate(self) -> DynamicsConfig:
    if not (isinstance(self.hidden, tuple) and self.hidden and all(isinstance(h, int) and h >= 1 for h in self.hidden)):
      raise ValueError(f"hidden={self.hidden!r}: expected a non-empty tuple of ints >= 1")
    if not (isinstance(self.learning_rate, (int, float)) and self.learning_rate > 0):
      raise ValueError(f"learning_rate={self.learning_rate!r}: expected > 0")
    for k in ("iterations", "batch_size", "ensemble_size"):
      v = getattr(self, k)
      if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
        raise ValueError(f"{k}={v!r}: expected an integer >= 1")
    if len(set(self.angle_dims)) != len(self.angle_dims) or any(
      not isinstance(i, int) or i < 0 for i in self.angle_dims
    ):
      raise ValueError(f"angle_dims={self.angle_dims!r}: expected distinct state indices >= 0")
    return self


class Normaliser(NamedTuple):
  in_mean: jax.Array  # (n_features,)
  in_std: jax.Array  # (n_features,)
  out_mean: jax.Array  # (n_state,)
  out_std: jax.Array  # (n_state,)


class MLP(nn.Module):
  hidden: Sequence[int]
  out: int

  @nn.compact
  def __call__(self, x):
    for h in self.hidden:
      x = nn.swish(nn.Dense(h)(x))
    return nn.Dense(self.out)(x)


def features(s: jax.Array, a: jax.Array, angle_dims: Sequence[int]) -> jax.Array:
  """Net input: non-angle state dims, (sin, cos) of each angle dim, then the action.

  ``s`` (..., n_state), ``a`` (..., n_act) -> (..., n_state + len(angle_dims) + n_act).
  """
  n = s.shape[-1]
  ang = tuple(angle_dims)
  for i in ang:
    if i >= n:
      raise ValueError(f"angle_dims={ang}: index {i} is outside the state (size {n})")
  lin = [i for i in range(n) if i not in ang]
  parts = [s[..., lin]]
  if ang:
    th = s[..., list(ang)]
    parts += [jnp.sin(th), jnp.cos(th)]
  parts.append(a)
  return jnp.concatenate(parts, axis=-1)


def _net(cfg: DynamicsConfig, n_state: int) -> MLP:
  return MLP(tuple(cfg.hidden), n_state)


def init(cfg: DynamicsConfig, key: jax.Array, n_state: int, n_act: int) -> dict:
  """Fresh params (identity normaliser; :func:`fit` sets it from data)."""
  cfg = cfg.validate()
  nf = n_state + len(cfg.angle_dims) + n_act
  net = _net(cfg, n_state)
  keys = jax.random.split(key, cfg.ensemble_size)
  p = jax.vmap(lambda k: net.init(k, jnp.zeros((nf,), jnp.float32)))(keys)
  norm = Normaliser(jnp.zeros(nf), jnp.ones(nf), jnp.zeros(n_state), jnp.ones(n_state))
  return {"net": p, "norm": norm}


def normaliser_from_data(cfg: DynamicsConfig, s, a, s_next) -> Normaliser:
  f = features(s, a, cfg.angle_dims)
  d = s_next - s
  eps = 1e-6
  return Normaliser(f.mean(0), f.std(0) + eps, d.mean(0), d.std(0) + eps)


def _member_delta(cfg: DynamicsConfig, net_params, norm: Normaliser, s, a):
  f = (features(s, a, cfg.angle_dims) - norm.in_mean) / norm.in_std
  y = _net(cfg, s.shape[-1]).apply(net_params, f)
  return y * norm.out_std + norm.out_mean


def member(params: dict, i) -> dict:
  """Params of member ``i`` alone (ensemble axis removed)."""
  return {"net": jax.tree.map(lambda x: x[i], params["net"]), "norm": params["norm"]}


def predict_member(cfg: DynamicsConfig, params_i: dict, s: jax.Array, a: jax.Array) -> jax.Array:
  """s' of one member (params from :func:`member`); any leading batch axes."""
  return s + _member_delta(cfg, params_i["net"], params_i["norm"], s, a)


def predict_all(cfg: DynamicsConfig, params: dict, s: jax.Array, a: jax.Array) -> jax.Array:
  """s' of every member, shape (E, ..., n_state)."""
  d = jax.vmap(lambda p: _member_delta(cfg, p, params["norm"], s, a))(params["net"])
  return s + d


def predict(cfg: DynamicsConfig, params: dict, s: jax.Array, a: jax.Array) -> jax.Array:
  """Ensemble-mean s' (..., n_state)."""
  return predict_all(cfg, params, s, a).mean(0)


def fit(
  cfg: DynamicsConfig,
  key: jax.Array,
  s: jax.Array,
  a: jax.Array,
  s_next: jax.Array,
  params: dict | None = None,
  weights: jax.Array | None = None,
  iterations: int | None = None,
) -> tuple[dict, jax.Array]:
  """Fit (or continue fitting) the ensemble on transitions ``s (N, n)``, ``a (N, m)``, ``s_next (N, n)``.

  Minibatches are drawn with replacement, each member its own stream, with
  probabilities proportional to ``weights`` (N,) (default uniform) so that a
  few seconds of on-policy data can count as much as the large random set.
  The loss is the mean squared error of the normalised delta. A fresh fit
  (``params=None``) sets the normaliser from this data; a continued fit
  keeps the one it was given (the net's inputs mean the same thing).

  Returns (params, loss per iteration (iterations,) averaged over members).
  """
  cfg = cfg.validate()
  s, a, s_next = (jnp.asarray(v, jnp.float32) for v in (s, a, s_next))
  if not (s.ndim == 2 and a.ndim == 2 and s_next.shape == s.shape and a.shape[0] == s.shape[0]):
    raise ValueError(f"s {s.shape}, a {a.shape}, s_next {s_next.shape}: expected (N, n), (N, m), (N, n)")
  n_iter = cfg.iterations if iterations is None else int(iterations)
  k_init, k_fit = jax.random.split(key)
  if params is None:
    params = init(cfg, k_init, s.shape[1], a.shape[1])
    params = {"net": params["net"], "norm": normaliser_from_data(cfg, s, a, s_next)}
  N = s.shape[0]
  w = jnp.ones((N,), jnp.float32) if weights is None else jnp.asarray(weights, jnp.float32)
  if w.shape != (N,) or not bool(jnp.all(w >= 0)) or not float(w.sum()) > 0:
    raise ValueError(f"weights: expected ({N},) non-negative, not all zero")
  cdf = jnp.cumsum(w) / jnp.sum(w)
  return _fit_jit(cfg, n_iter, params, s, a, s_next, cdf, k_fit)


def _fit_impl(cfg, n_iter, params, s, a, s_next, cdf, key):
  norm = params["norm"]
  tx = optax.adam(cfg.learning_rate)
  E = cfg.ensemble_size
  target = (s_next - s - norm.out_mean) / norm.out_std

  def loss_fn(p, idx):
    pred = (_member_delta(cfg, p, norm, s[idx], a[idx]) - norm.out_mean) / norm.out_std
    return jnp.mean((pred - target[idx]) ** 2)

  def one_member(p, k):
    opt = tx.init(p)

    def body(carry, kk):
      p, opt = carry
      # inverse-CDF sampling: O(batch log N), not a (batch, N) Gumbel draw
      u = jax.random.uniform(kk, (cfg.batch_size,))
      idx = jnp.minimum(jnp.searchsorted(cdf, u), cdf.shape[0] - 1)
      l, g = jax.value_and_grad(loss_fn)(p, idx)
      upd, opt = tx.update(g, opt, p)
      return (optax.apply_updates(p, upd), opt), l

    (p, _), losses = jax.lax.scan(body, (p, opt), jax.random.split(k, n_iter))
    return p, losses

  net, losses = jax.vmap(one_member)(params["net"], jax.random.split(key, E))
  return {"net": net, "norm": norm}, losses.mean(0)


_fit_jit = jax.jit(_fit_impl, static_argnums=(0, 1))


# ---- model quality -------------------------------------------------------
def one_step_rmse(cfg: DynamicsConfig, params: dict, s, a, s_next) -> np.ndarray:
  """RMSE of the ensemble-mean s' per state dimension on held-out data, (n_state,)."""
  pred = jax.jit(lambda s, a: predict(cfg, params, s, a))(s, a)
  return np.sqrt(np.mean((np.asarray(pred) - np.asarray(s_next)) ** 2, axis=0))


def open_loop_errors(
  cfg: DynamicsConfig, params: dict, s0: jax.Array, actions: jax.Array, true_states: jax.Array
) -> np.ndarray:
  """Open-loop error growth: RMSE per step and state dim of the mean model fed only s0.

  ``s0`` (B, n), ``actions`` (B, T, m), ``true_states`` (B, T, n) (the states
  after each action). Returns (T, n): RMSE over the batch at every step.
  """

  @jax.jit
  def roll(s0, acts):
    def body(s, a):
      s2 = predict(cfg, params, s, a)
      return s2, s2

    return jax.vmap(lambda s, u: jax.lax.scan(body, s, u)[1])(s0, acts)

  pred = np.asarray(roll(jnp.asarray(s0), jnp.asarray(actions)))
  return np.sqrt(np.mean((pred - np.asarray(true_states)) ** 2, axis=0))
