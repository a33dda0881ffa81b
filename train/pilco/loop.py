"""The model-based loop: collect a trial on the real system -> refit the model -> improve the controller."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mjx_envs import geometry
from models import dynamics as dyn
from models import trajopt as to
from train.pilco.config import N_STATE, PILCOConfig
from train.pilco.controller import (
  Geometry,
  cached_program,
  clip_state,
  env_key,
  hanging_rest,
  hanging_starts,
  library_params,
  library_starts,
  linearise,
  lqr,
  make_traj_search,
  mjx_linearisation,
  mjx_step_fn,
  model_step,
  random_transitions,
  rollout_real,
  sine_warm_starts,
  state_limits,
  step_cost,
  traj_costs,
  verification_starts,
  with_upright_tail,
)


# ---- the loop ------------------------------------------------------------
def upright_at_end(geom: Geometry, S: np.ndarray, dt: float, seconds: float = 1.0) -> np.ndarray:
  """(B,) trial ended upright: tip > 0.95 max for its last ``seconds`` and never at the rail."""
  tip = geometry.tip_height(S[..., :3], geom)
  n = max(1, int(round(seconds / dt)))
  up = (tip[:, -n:] > 0.95 * geom.max_tip_m).all(axis=1)
  return up & (np.abs(S[..., 0]) < 0.99).all(axis=1)


class Loop:
  """PILCO's collect → fit → improve loop; pure pieces above, bookkeeping here.

  The jitted programs (trajectory search, its cost, the tracking gains, the library) are built once
  per process for each :meth:`PILCOConfig.program_config`, env config and shape
  (:func:`~train.pilco.controller.cached_program`): every array that varies between calls (the
  model, P, starts, warm starts, bias) is an argument, so equal runs reuse them.
  """

  def __init__(self, cfg: PILCOConfig, env, log: Callable[[str], None] = lambda s: None):
    self.cfg, self.env, self.log = cfg, env, log
    self.geom = Geometry(env)
    self.dcfg = cfg.dynamics_config()
    self.trial_steps = max(1, int(round(cfg.trial_seconds / env.dt)))
    self.lqr_K = self.lqr_P = None

  def _program(self, name: str, *key, build: Callable[[PILCOConfig], Any]):
    pcfg = self.cfg.program_config()
    return cached_program((name, env_key(self.env), pcfg, *key), lambda: build(pcfg))

  def _step_of(self, pcfg: PILCOConfig, true_dynamics: bool) -> Callable:
    """model -> (s, a -> s'): the learned model's boxed step, or MJX's (same box)."""
    if true_dynamics:
      lim, f = state_limits(pcfg), mjx_step_fn(self.env)
      return lambda m: lambda s, a: clip_state(f(s, a), lim)
    return lambda m: model_step(pcfg, m)

  def set_lqr(self, model: dict | None, source: str) -> None:
    if source == "mjx":
      A, B = mjx_linearisation(self.env)
    else:
      A, B = linearise(lambda s, a: dyn.predict(self.dcfg, model, s, a))
    K, P = lqr(A, B, self.cfg.lqr_q, self.cfg.lqr_r)
    self.lqr_K, self.lqr_P = jnp.asarray(K), jnp.asarray(P)

  @property
  def traj_steps(self) -> int:
    return max(1, int(round(self.cfg.traj_seconds / self.env.dt)))

  def traj_search(
    self,
    model,
    key,
    n_iter: int,
    U_prev=None,
    true_dynamics: bool = False,
    s0=None,
    bias=None,
    warm=None,
    lr: float | None = None,
  ):
    """Trajectory optimisation through the model (or MJX), vmapped restarts.

    From ``s0`` (default hanging rest), on the model plus ``bias`` (T, 6)
    (default none). Restarts: random sine sequences; with ``U_prev`` half
    of them start near it; with ``warm`` (T, 1) all start near it (the
    first exactly at it): the bias-corrected re-optimisation, whose bias is
    only meaningful near the trajectory it was measured on.
    Returns (best U (T, 1), its S (T+1, 6), its cost, all costs (R,)).
    """
    cfg = self.cfg
    T = self.traj_steps
    lr = cfg.traj_lr if lr is None else lr
    search = self._program(
      "traj",
      T,
      n_iter,
      true_dynamics,
      lr,
      build=lambda pcfg: make_traj_search(pcfg, self._step_of(pcfg, true_dynamics), T, n_iter, lr),
    )
    k1, k2 = jax.random.split(key)
    R = cfg.traj_restarts
    U0 = sine_warm_starts(k1, R, T, cfg.traj_max_action, self.env.dt)
    if warm is not None:
      sig = jnp.linspace(0.0, 0.1 * cfg.traj_max_action, R)[:, None, None]
      U0 = jnp.asarray(warm)[None] + sig * jax.random.normal(k2, (R, T, 1))
    elif U_prev is not None:
      h = max(1, R // 2)
      U0 = U0.at[:h].set(U_prev[None] + 0.02 * jax.random.normal(k2, (h, T, 1)))
      U0 = U0.at[0].set(U_prev)
    s0 = hanging_rest() if s0 is None else jnp.asarray(s0, jnp.float32)
    bias = jnp.zeros((T, N_STATE), jnp.float32) if bias is None else jnp.asarray(bias, jnp.float32)
    U, S, c = search(model, s0, U0, self.lqr_P, bias)
    c = jnp.where(jnp.isfinite(c), c, jnp.inf)
    b = int(jnp.argmin(c))
    return U[b], S[b], float(c[b]), np.asarray(c)

  def traj_cost(self, model, U, s0=None, bias=None) -> float:
    """Cost of the action sequence U on the model (+ bias) from ``s0`` (default hanging rest)."""
    T = U.shape[0]

    def build(pcfg):
      def f(m, U, P, s0, bias):
        stage, final = traj_costs(pcfg, T, P)
        return to.trajectory_cost(model_step(pcfg, m), stage, final, s0, U, bias)

      return jax.jit(f)

    cost = self._program("traj_cost", T, build=build)
    s0 = hanging_rest() if s0 is None else jnp.asarray(s0, jnp.float32)
    bias = jnp.zeros((T, N_STATE), jnp.float32) if bias is None else jnp.asarray(bias, jnp.float32)
    return float(cost(model, jnp.asarray(U, jnp.float32), self.lqr_P, s0, bias))

  def trial_bias(self, model, S: np.ndarray, A: np.ndarray, U_prev) -> tuple[jax.Array, jax.Array]:
    """(bias (T, 6), actions (T, 1)) of a real trial for the bias-corrected re-optimisation.

    A trial shorter than the nominal is padded: zero bias, the last nominal's actions.
    """
    T = self.traj_steps
    n = min(T, A.shape[0])
    acts = jnp.asarray(U_prev, jnp.float32).at[:n].set(jnp.asarray(A[:n], jnp.float32))
    acts = jnp.clip(acts, -0.999 * self.cfg.traj_max_action, 0.999 * self.cfg.traj_max_action)
    b = to.bias_along(model_step(self.cfg, model, clip=False), jnp.asarray(S[: n + 1]), acts[:n])
    return jnp.zeros((T, N_STATE), jnp.float32).at[:n].set(b), acts

  def tracking(self, model, S, U, key=None, true_dynamics: bool = False) -> dict:
    """TVLQR tracking params along (S, U), linearised on the model (``true_dynamics``: on MJX).

    With ``track_library`` (and a ``key``), nominals from :func:`library_starts`
    are optimised too (warm start U, ``traj_reopt_iterations``) and added.
    """
    cfg = self.cfg
    true_dynamics = true_dynamics or model is None
    T = self.traj_steps

    def build(pcfg):
      Q = jnp.diag(jnp.asarray(pcfg.lqr_q, jnp.float32))
      Rm = pcfg.lqr_r * jnp.eye(1, dtype=jnp.float32)
      step_of = self._step_of(pcfg, true_dynamics)
      if true_dynamics:
        f_true = mjx_step_fn(self.env)
        lin_of = lambda m: f_true
      else:
        lin_of = lambda m: model_step(pcfg, m, clip=False)
      n_it, lr = pcfg.traj_reopt_iterations, pcfg.traj_reopt_lr

      def gains(model, S, U, P):
        A, B = to.linearise_along(lin_of(model), S, U)
        return to.tvlqr(A, B, Q, Rm, P)[0]

      # Through MJX the 8 library searches run one after another (lax.map): vmapped, their
      # backward passes held > 4 GB at once (measured peak RSS 4.02 GB); through the model,
      # vmapped (small).
      over = jax.lax.map if true_dynamics else (lambda f, xs: jax.vmap(f)(xs))

      def lib(model, starts, U, P):
        f = step_of(model)
        stage, final = traj_costs(pcfg, T, P)
        Us = over(
          lambda s0: to.optimise_actions(
            f, stage, final, s0, U, n_it, lr, pcfg.traj_max_action, lr_final_fraction=0.05
          )[0],
          starts,
        )
        Ss = jax.vmap(lambda s0, u: to.rollout(f, s0, u))(starts, Us)
        Ks = jax.vmap(lambda S, U: gains(model, S, U, P))(Ss, Us)
        return Us, Ss, Ks

      return jax.jit(gains), jax.jit(lib)

    gains_fn, lib_fn = self._program("tracking", T, true_dynamics, build=build)
    Kt = gains_fn(model, S, U, self.lqr_P)
    n = cfg.track_tail_steps
    main = with_upright_tail(S, U, Kt, self.lqr_K, self.lqr_P, n)
    if not (cfg.track_library and key is not None and cfg.traj_reopt_iterations > 0):
      return main
    Us, Ss, Ks = lib_fn(model, library_starts(cfg.start_noise_rad), U, self.lqr_P)
    return library_params(main, [(Ss[i], Us[i], Ks[i]) for i in range(Us.shape[0])], n)

  def trial_of(self, params: dict, key, start: jax.Array | None = None):
    """One real trial of the controller from a hanging start (random, or ``start`` (6,)):
    (S (T+1, 6), A (T, 1))."""
    s0 = hanging_starts(key, 1, self.cfg.start_noise_rad) if start is None else start[None]
    S, A = rollout_real(self.env, self.cfg, params, s0, self.trial_steps)
    return np.asarray(S[0]), np.asarray(A[0])

  def real_cost(self, S: np.ndarray, A: np.ndarray) -> float:
    c = jax.vmap(lambda s, a: step_cost(self.cfg, self.geom, s, a))(jnp.asarray(S[1:]), jnp.asarray(A))
    return float(c.mean())


def _dataset(rand, trials, trial_weight: float):
  """Concatenate the random set and the trials; weights give the trials ``trial_weight`` of each batch."""
  S, A, S2 = rand
  n0 = S.shape[0]
  if not trials:
    return S, A, S2, None
  tS = np.concatenate([t[0][:-1] for t in trials])
  tA = np.concatenate([t[1] for t in trials])
  tS2 = np.concatenate([t[0][1:] for t in trials])
  n1 = tS.shape[0]
  w = np.concatenate([np.full(n0, (1 - trial_weight) / n0), np.full(n1, trial_weight / n1)])
  return (
    jnp.concatenate([S, jnp.asarray(tS)]),
    jnp.concatenate([A, jnp.asarray(tA)]),
    jnp.concatenate([S2, jnp.asarray(tS2)]),
    jnp.asarray(w, jnp.float32),
  )


def run_loop(
  cfg: PILCOConfig,
  env,
  key: jax.Array,
  log: Callable[[str], None] = lambda s: None,
  on_iteration: Callable[[dict], None] | None = None,
) -> dict[str, Any]:
  """The whole model-based loop. Returns a dict with the final model, controller and history.

  History rows: iteration, interaction_s (real seconds beyond the random set,
  cumulative), the nominal's model cost before (the warm start) / after the
  trajectory optimisation (NaN when the controller was kept), the trial's real
  cost, return (env reward) and whether it ended upright.
  """
  cfg = cfg.validate()
  t0 = time.perf_counter()
  lp = Loop(cfg, env, log)
  # the third key is unused (it seeded the MLP policy search); four keep each seed's streams
  k_data, k_fit, _, k_loop = jax.random.split(key, 4)
  rand = random_transitions(cfg, env, k_data, cfg.random_samples)
  # 5 % of the random set is held out to measure the model (never trained on)
  n_hold = max(1, cfg.random_samples // 20)
  held = tuple(v[:n_hold] for v in rand)
  train_set = tuple(v[n_hold:] for v in rand) if cfg.random_samples > n_hold else rand
  gen_s = time.perf_counter() - t0
  log(f"random set: {cfg.random_samples:,} MJX-labelled transitions in {gen_s:.1f} s")
  model, fit_losses = dyn.fit(lp.dcfg, k_fit, *train_set)
  fit_s = time.perf_counter() - t0 - gen_s
  log(f"model fit: {cfg.model_iterations} iterations in {fit_s:.1f} s, loss {float(fit_losses[-1]):.4f}")
  lp.set_lqr(model, cfg.lqr_model)
  trials, history = [], []
  interaction_s, streak = 0.0, 0
  U_nom, ctrl = None, None
  best = (0, None)  # (longest upright streak, its controller): returned if the budget runs out
  for it in range(cfg.iterations):
    k_loop, k_s, k_t, k_f, k_e = jax.random.split(k_loop, 5)
    t_it = time.perf_counter()
    frozen = cfg.freeze_on_success and streak > 0
    if frozen:
      # the last trial ended upright: test the same controller from a new start
      before = after = float("nan")
    else:
      # optimise the swing-up through the model (warm start: the last nominal)
      if U_nom is None:
        before = float("nan")
        U_nom, S_nom, after, _ = lp.traj_search(model, k_s, cfg.traj_iterations)
      elif cfg.traj_bias_correction:
        # the refit model, corrected to reproduce the last real trial exactly
        S_tr, A_tr = trials[-1]
        bias, warm = lp.trial_bias(model, S_tr, A_tr, U_nom)
        before = lp.traj_cost(model, warm, S_tr[0], bias)
        U_nom, S_nom, after, _ = lp.traj_search(
          model, k_s, cfg.traj_reopt_iterations, s0=S_tr[0], bias=bias, warm=warm, lr=cfg.traj_reopt_lr
        )
      else:
        before = lp.traj_cost(model, U_nom)
        U_nom, S_nom, after, _ = lp.traj_search(
          model, k_s, cfg.traj_reopt_iterations, U_prev=U_nom, lr=cfg.traj_reopt_lr
        )
      ctrl = lp.tracking(model, S_nom, U_nom, key=k_e)
    search_s = time.perf_counter() - t_it
    if interaction_s + cfg.trial_seconds > cfg.max_interaction_s + 1e-9:
      log(f"iteration {it}: interaction budget {cfg.max_interaction_s} s reached")
      break
    start = None
    if frozen and cfg.verify_starts == "box":  # re-test: the streak's next corner / edge
      start = verification_starts(cfg.start_noise_rad)[(streak - 1) % 8]
    S, A = lp.trial_of(ctrl, k_t, start)
    trials.append((S, A))
    interaction_s += lp.trial_steps * env.dt
    up = bool(upright_at_end(lp.geom, S[None], env.dt)[0])
    streak = streak + 1 if up else 0
    if streak and streak >= best[0]:
      best = (streak, ctrl)
    ret = float(jax.vmap(lambda s: _env_reward(env, s))(jnp.asarray(S[1:])).sum())
    row = dict(
      iteration=it,
      interaction_s=interaction_s,
      model_cost_before=before,
      model_cost_after=after,
      trial_cost=lp.real_cost(S, A),
      trial_return=ret,
      trial_upright_at_end=up,
      wall_s=time.perf_counter() - t0,
      search_s=search_s,
      max_tip_m=float(np.max(geometry.tip_height(S[:, :3], lp.geom))),
    )
    history.append(row)
    what = "same controller" if frozen else f"model cost {before:.3f} -> {after:.3f}"
    log(
      f"iteration {it}: {what}, trial cost {row['trial_cost']:.3f}, "
      f"max tip {row['max_tip_m']:.2f} m, upright at end: {up}, interaction {interaction_s:.1f} s, "
      f"wall {row['wall_s']:.0f} s"
    )
    if on_iteration is not None:
      on_iteration(row)
    if streak >= cfg.stop_after_successes:
      log(
        f"stopping: {streak} consecutive trials ended upright" + (" (one controller)" if cfg.freeze_on_success else "")
      )
      break
    if it < cfg.iterations - 1 and cfg.model_refit_iterations:
      S_all, A_all, S2_all, w = _dataset(train_set, trials, cfg.trial_weight)
      model, _ = dyn.fit(
        lp.dcfg, k_f, S_all, A_all, S2_all, params=model, weights=w, iterations=cfg.model_refit_iterations
      )
      if cfg.lqr_model == "learned":
        lp.set_lqr(model, "learned")
  if streak < cfg.stop_after_successes and best[1] is not None and best[1] is not ctrl:
    # no streak completed: hand over the controller with the longest streak of
    # upright trials, not the last one (it may just have failed, or be untried)
    log(
      f"no {cfg.stop_after_successes} upright trials in a row; returning the controller "
      f"of the longest streak ({best[0]})"
    )
    ctrl = best[1]
  return dict(
    model=model,
    params=ctrl,
    history=history,
    interaction_s=interaction_s,
    trials=trials,
    held_out=held,
    loop=lp,
    fit_losses=np.asarray(fit_losses),
    random_gen_s=gen_s,
    first_fit_s=fit_s,
    wall_s=time.perf_counter() - t0,
  )


def _env_reward(env, s):
  """The env's own reward (Table 2 row 6 by default) at state s."""
  return env.reward_of(env.pole_state(s[:3], s[3:], jnp.zeros((1,))))
