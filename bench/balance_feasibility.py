"""Can ANY controller save every ``cartpole_balance`` level-(3) start?

``python bench/balance_feasibility.py --episodes 200 --seed 0``

The training issue asks for 100 % success on 200 Table 3 level (3) starts
(x U(-0.6,0.6), θ U(-0.3,0.3), ẋ U(-1.8,1.8), θ̇ U(-1.8,1.8)) held 15 s, an
episode ending when |θ| > 0.6 rad or |x| > 1.0 m (checked after every 40 ms
control step), with at most ±300 N on the cart. This script asks, per start,
whether a violation-free 15 s trajectory exists at all, with three searches:

1. **Linear LP (global for the linearised model).** The discrete-time (40 ms,
   zero-order hold) linearisation about upright, an LP in the actions
   a_0..a_{N-1} ∈ [-1, 1] and the states, maximising the margin
   m = min_t min(1 - |x_t|, 0.6 - |θ_t|) over N control steps (no terminal
   constraint, so m < 0 means that even surviving N steps is impossible for
   the linear model, whatever the controller). Solved exactly by HiGHS.
2. **Nonlinear oracle (local, many restarts).** The exact nonlinear model of
   ``env.step`` (re-implemented here: 4 substeps of MuJoCo's semi-implicit
   Euler with implicit joint damping, checked against ``env.step`` to float32
   round-off), the control law a_t = tanh(u_t - K s_t) for the first ``--ff-s``
   seconds (u_t free feed-forward, K a discrete LQR gain) and a_t = tanh(-K s_t)
   afterwards, u optimised by Adam on a soft-min of the margin over
   ``--opt-s`` seconds, vmapped over all starts x restarts (zero, random, LP
   and pure open-loop initialisations). The best restart per start is then
   **replayed in the real env** (``env.step``, 15 s) with the same control
   law: a start counts as saved only if that replay never terminates.
3. **Bang-bang search (structured, global over its family).** For the starts
   still failing: every sequence of up to three full-force arcs
   (+1/-1/+1 or -1/+1/-1, each arc 0..``--bb-max`` steps) followed by the
   saturated LQR, on the nonlinear model; best margin kept.

A start none of these saves is reported with the best margin any of them
found (negative: by how much the best trajectory still crosses a limit).

``--run RUN_DIR`` puts a trained policy beside the oracle, on the starts of
that run's final evaluation: per start index, saved by the oracle / by the
policy, and the feasible starts the policy loses (docs/balance_ceiling.md);
``--oracle-cache PATH.json`` keeps the oracle's verdicts between calls.

Starts are drawn exactly as ``train.evaluate.evaluate_policy`` draws them
(``rollout``: key = PRNGKey(seed), k_start = split(key)[0], one start per
split(k_start, episodes)). ``train.common.Run.finish`` evaluates with
seed = cfg.seed + 10000 (10000 for the default seed 0); ``--seed 0`` also
runs seed 10000 unless ``--only-seed`` is given.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import optax
import scipy.linalg
import scipy.optimize
import scipy.sparse as sp

import mjx_envs
from toolkit import io as run_io
from train import evaluate as ev
from train import policies, run_config

ENV = "cartpole_balance"


# ---------------------------------------------------------------- starts
def draw_starts(env, seed: int, episodes: int) -> np.ndarray:
  """(episodes, 4) starts (x, θ, ẋ, θ̇): train.evaluate's own draw for this seed."""
  q0, v0, _ = ev.draw_starts(env, jax.random.PRNGKey(seed), episodes)
  return np.concatenate([q0, v0], axis=1)


# ---------------------------------------------------------------- model
class Model:
  """The nonlinear cart-pole of ``env.step``, in float32 JAX.

  M(θ) q̈ = τ - c(q, q̇) - D q̇ with M = [[m_c+m_p, m_p l cosθ], [m_p l cosθ, J]],
  c = [-m_p l θ̇² sinθ, -m_p g l sinθ]; MuJoCo's Euler integrator treats the
  joint damping implicitly: q̈ = (M + h D)^-1 (τ - c - D q̇), q̇ += h q̈,
  q += h q̇. Masses, inertia and damping are read from the env's MjModel.
  """

  def __init__(self, env):
    m = env.mj_model
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)  # θ = 0
    M = np.zeros((2, 2))
    mujoco.mj_fullM(m, d, M)
    self.m_tot, self.mpl, self.J = float(M[0, 0]), float(M[0, 1]), float(M[1, 1])
    self.g = float(-m.opt.gravity[2])
    self.damp = np.asarray(m.dof_damping, np.float64)
    self.h = float(m.opt.timestep)
    self.n_sub = env.config.n_substeps
    lo, hi = env.ctrl_range
    self.f_max = float(m.actuator_gear[0, 0]) * (hi - lo) / 2  # N per unit action
    self.x_lim = env.config.rail_limit_m
    self.th_lim = env.config.angle_limit_rad

  def step(self, s, a):
    """One control step (n_substeps physics steps), s = (x, θ, ẋ, θ̇), a ∈ [-1, 1]."""
    h, d0, d1 = self.h, self.damp[0], self.damp[1]
    F = self.f_max * jnp.clip(a, -1.0, 1.0)

    def sub(s, _):
      x, th, xd, thd = s[0], s[1], s[2], s[3]
      c, sn = jnp.cos(th), jnp.sin(th)
      m00 = self.m_tot + h * d0
      m01 = self.mpl * c
      m11 = self.J + h * d1
      r0 = F + self.mpl * thd * thd * sn - d0 * xd
      r1 = self.mpl * self.g * sn - d1 * thd
      det = m00 * m11 - m01 * m01
      xdd = (m11 * r0 - m01 * r1) / det
      thdd = (m00 * r1 - m01 * r0) / det
      xd = xd + h * xdd
      thd = thd + h * thdd
      return jnp.stack([x + h * xd, th + h * thd, xd, thd]), None

    s, _ = jax.lax.scan(sub, s, None, length=self.n_sub)
    return s


def check_model(env, model, starts, n_steps=25, seed=1):
  """Max |model - env.step| over n_steps random-action steps from the starts."""
  n = starts.shape[0]
  acts = np.asarray(jax.random.uniform(jax.random.PRNGKey(seed), (n, n_steps), minval=-1.2, maxval=1.2))

  def one(s0, a_seq):
    st = env.reset_to(s0[:2], s0[2:])

    def body(carry, a):
      st, s = carry
      st = env.step(st, a[None])
      s = model.step(s, a)
      ref = jnp.concatenate([st.data.qpos, st.data.qvel])
      return (st, s), jnp.abs(ref - s)

    _, err = jax.lax.scan(body, (st, jnp.asarray(s0, jnp.float32)), a_seq)
    return err

  err = jax.jit(jax.vmap(one))(jnp.asarray(starts), jnp.asarray(acts))
  return np.asarray(err).max(axis=(0, 1))


# ---------------------------------------------------------------- LQR
def linearise(model):
  f = lambda s, a: model.step(s, a)
  z = jnp.zeros(4, jnp.float32)
  with jax.default_matmul_precision("highest"):
    A = np.asarray(jax.jacfwd(f, 0)(z, jnp.float32(0.0)), np.float64)
    B = np.asarray(jax.jacfwd(f, 1)(z, jnp.float32(0.0)), np.float64)[:, None]
  return A, B


def dlqr(A, B, Q, R):
  P = scipy.linalg.solve_discrete_are(A, B, Q, R)
  K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
  return K[0]


# ---------------------------------------------------------------- linear LP
def lp_margins(A, B, starts, n_steps, x_lim, th_lim):
  """Per start: max over a ∈ [-1,1]^N of min_t min(x_lim-|x_t|, th_lim-|θ_t|) (linear model)."""
  N, nx = n_steps, 4
  # variables: s_1..s_N (4N), a_0..a_{N-1} (N), m (1)
  n_s, n_a = nx * N, N
  nv = n_s + n_a + 1
  rows, cols, vals = [], [], []
  # equalities: s_{t+1} - A s_t - B a_t = 0 (t=0: s_1 - B a_0 = A s_0)
  for t in range(N):
    for i in range(nx):
      r = t * nx + i
      rows.append(r)
      cols.append(t * nx + i)
      vals.append(1.0)
      if t > 0:
        for j in range(nx):
          if A[i, j] != 0:
            rows.append(r)
            cols.append((t - 1) * nx + j)
            vals.append(-A[i, j])
      rows.append(r)
      cols.append(n_s + t)
      vals.append(-B[i, 0])
  A_eq = sp.csr_matrix((vals, (rows, cols)), shape=(n_s, nv))
  # inequalities: ±x_t + m <= x_lim, ±θ_t + m <= th_lim
  rows, cols, vals, b_ub = [], [], [], []
  r = 0
  for t in range(N):
    for i, lim in ((0, x_lim), (1, th_lim)):
      for sgn in (1.0, -1.0):
        rows += [r, r]
        cols += [t * nx + i, nv - 1]
        vals += [sgn, 1.0]
        b_ub.append(lim)
        r += 1
  A_ub = sp.csr_matrix((vals, (rows, cols)), shape=(r, nv))
  b_ub = np.asarray(b_ub)
  c = np.zeros(nv)
  c[-1] = -1.0
  bounds = [(None, None)] * n_s + [(-1.0, 1.0)] * n_a + [(None, None)]
  out_m, out_a = [], []
  for s0 in starts:
    b_eq = np.zeros(n_s)
    b_eq[:nx] = A @ s0
    res = scipy.optimize.linprog(c, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=b_eq, bounds=bounds, method="highs")
    if res.status != 0:
      out_m.append(np.nan)
      out_a.append(np.zeros(N))
    else:
      out_m.append(res.x[-1])
      out_a.append(res.x[n_s : n_s + n_a])
  return np.asarray(out_m), np.asarray(out_a)


# ---------------------------------------------------------------- nonlinear oracle
def margins_of(model, traj):
  """(..., T) per-step margin min(x_lim - |x|, th_lim - |θ|)."""
  return jnp.minimum(model.x_lim - jnp.abs(traj[..., 0]), model.th_lim - jnp.abs(traj[..., 1]))


def make_rollout(model, K, n_ff, n_total):
  K = jnp.asarray(K, jnp.float32)

  def rollout(s0, u, kscale):
    """States after each step (n_total, 4) and actions, law tanh(u_t - kscale*K s) then tanh(-K s)."""
    u_full = jnp.concatenate([u, jnp.zeros(n_total - n_ff, u.dtype)])
    ff_on = jnp.arange(n_total) < n_ff

    def body(s, xs):
      ut, on = xs
      fb = -jnp.dot(K, s)
      a = jnp.tanh(jnp.where(on, ut + kscale * fb, fb))
      s2 = model.step(s, a)
      return s2, (s2, a)

    _, (traj, acts) = jax.lax.scan(body, s0, (u_full, ff_on))
    return traj, acts

  return rollout


def optimise(model, K, starts, inits, kscales, n_ff, n_opt, iters, lr, tau0, tau1):
  """Adam on -softmin(margin) for every (start, restart); returns u (B, R, n_ff)."""
  rollout = make_rollout(model, K, n_ff, n_opt)

  def loss(u, s0, ks, tau):
    traj, _ = rollout(s0, u, ks)
    m = margins_of(model, traj)
    soft = -tau * jax.nn.logsumexp(-m / tau)
    # tiny regulariser: settle near the origin (ties between equally safe plans)
    reg = 1e-4 * jnp.mean(traj[:, 0] ** 2 + traj[:, 1] ** 2 + 0.1 * traj[:, 2] ** 2 + 0.1 * traj[:, 3] ** 2)
    return -soft + reg

  vg = jax.vmap(jax.vmap(jax.value_and_grad(loss), (0, None, 0, None)), (0, 0, None, None))
  opt = optax.adam(lr)

  @jax.jit
  def run(u0, s0, ks):
    st = opt.init(u0)

    def body(carry, i):
      u, st = carry
      frac = i / max(iters - 1, 1)
      tau = tau0 * (tau1 / tau0) ** frac
      _, g = vg(u, s0, ks, tau)
      upd, st = opt.update(g, st, u)
      return (optax.apply_updates(u, upd), st), None

    (u, _), _ = jax.lax.scan(body, (u0, st), jnp.arange(iters))
    return u

  return run(jnp.asarray(inits, jnp.float32), jnp.asarray(starts, jnp.float32), jnp.asarray(kscales, jnp.float32))


def replay_env(env, K, starts, u, kscale, n_ff, n_steps):
  """Real ``env.step`` replay of the law for n_steps control steps.

  Returns per start: survived (never ``done``), the min margin over the whole
  replay (not frozen at the end, so it says by how much a limit is crossed),
  whether the rail rule fired, max |x| and max |θ|.
  """
  K = jnp.asarray(K, jnp.float32)

  def one(s0, u_i, ks):
    st = env.reset_to(s0[:2], s0[2:])
    u_full = jnp.concatenate([u_i, jnp.zeros(n_steps - n_ff, u_i.dtype)])
    on = jnp.arange(n_steps) < n_ff

    def body(st, xs):
      ut, o = xs
      s = jnp.concatenate([st.data.qpos, st.data.qvel])
      fb = -jnp.dot(K, s)
      a = jnp.tanh(jnp.where(o, ut + ks * fb, fb))
      st2 = env.step(st, a[None])
      return st2, (st2.data.qpos, st2.done, st2.metrics["end/rail"])

    _, (q, done, rail) = jax.lax.scan(body, st, (u_full, on))
    return q, done, rail

  q, done, rail = jax.jit(jax.vmap(one))(
    jnp.asarray(starts, jnp.float32), jnp.asarray(u, jnp.float32), jnp.asarray(kscale, jnp.float32)
  )
  q, done, rail = np.asarray(q), np.asarray(done), np.asarray(rail)
  th = np.abs(np.arctan2(np.sin(q[..., 1]), np.cos(q[..., 1])))
  m = np.minimum(env.config.rail_limit_m - np.abs(q[..., 0]), env.config.angle_limit_rad - th)
  return dict(ok=done.max(1) == 0, m=m.min(1), rail=rail.max(1) > 0, xmax=np.abs(q[..., 0]).max(1), thmax=th.max(1))


def bang_bang(model, K, starts, n_max, n_total, stride):
  """Best margin over 1-3 full-force arcs (lengths 0..n_max, step stride) then tanh(-K s)."""
  K = jnp.asarray(K, jnp.float32)
  ks = np.arange(0, n_max + 1, stride)
  grid = np.array(
    [(sg, a, b, c) for sg in (1.0, -1.0) for a in ks for b in ks for c in ks if not (b == 0 and c > 0)], np.float32
  )

  def one(s0, g):
    sg, n1, n2, n3 = g[0], g[1], g[2], g[3]

    def body(s, t):
      fb = jnp.tanh(-jnp.dot(K, s))
      a = jnp.where(t < n1, sg, jnp.where(t < n1 + n2, -sg, jnp.where(t < n1 + n2 + n3, sg, fb)))
      s2 = model.step(s, a)
      return s2, s2

    _, traj = jax.lax.scan(body, s0, jnp.arange(n_total, dtype=jnp.float32))
    return margins_of(model, traj).min()

  f = jax.jit(jax.vmap(lambda s0: jax.vmap(lambda g: one(s0, g))(jnp.asarray(grid))))
  best = []
  for s0 in starts:  # one start at a time keeps memory small
    m = np.asarray(f(jnp.asarray(s0[None], jnp.float32)))[0]
    best.append((m.max(), grid[m.argmax()]))
  return best, len(grid)


# ---------------------------------------------------------------- main
def oracle_round(env, model, K, starts, inits, kss, n_ff, n_opt, n_ep, a, tau1=0.002, iters=None):
  """Optimise every (start, restart), keep each start's best on the model, replay it in the env."""
  n = len(starts)
  U0 = np.stack(inits, 1).astype(np.float32)
  KS = np.asarray(kss, np.float32)
  U = np.asarray(optimise(model, K, starts, U0, KS, n_ff, n_opt, iters or a.iters, a.lr, 0.02, tau1))
  roll = make_rollout(model, K, n_ff, n_ep)
  tr, _ = jax.jit(jax.vmap(jax.vmap(roll, (None, 0, 0)), (0, 0, None)))(
    jnp.asarray(starts, jnp.float32), jnp.asarray(U), jnp.asarray(KS)
  )
  mm = np.asarray(margins_of(model, tr).min(axis=-1))  # (n, R), whole episode
  best = mm.argmax(axis=1)
  rep = replay_env(env, K, starts, U[np.arange(n), best], KS[best], n_ff, n_ep)
  return mm, rep


def analyse(env, model, K, A, B, seed, a):
  t0 = time.perf_counter()
  starts = draw_starts(env, seed, a.episodes)
  n = len(starts)
  dt = env.dt
  n_ff, n_opt, n_ep = int(round(a.ff_s / dt)), int(round(a.opt_s / dt)), env.episode_length
  print(
    f"\n=== seed {seed}: {n} starts of {env.config.init}, episode {n_ep} steps "
    f"({n_ep * dt:.1f} s); oracle feed-forward {n_ff} steps, cost horizon {n_opt} steps ==="
  )

  # 0. saturated LQR alone, in the real env: every start it saves is savable.
  lqr = replay_env(env, K, starts, np.zeros((n, n_ff), np.float32), np.ones(n, np.float32), n_ff, n_ep)
  print(
    f"saturated LQR tanh(-K s) alone (real env, 15 s): {lqr['ok'].sum()}/{n} "
    f"({(~lqr['ok'] & lqr['rail']).sum()} of its failures at the rail)"
  )

  # 1. linear LP on every start (global optimum of the linearised model).
  t1 = time.perf_counter()
  n_lp = int(round(a.lp_s / dt))
  lp_m, lp_a = lp_margins(A, B, starts.astype(np.float64), n_lp, model.x_lim, model.th_lim)
  print(
    f"linear LP ({n_lp} steps): margin >= 0 for {np.sum(lp_m >= 0)}/{n}; among the LQR's "
    f"failures {np.sum(lp_m[~lqr['ok']] >= 0)}/{np.sum(~lqr['ok'])}  [{time.perf_counter() - t1:.1f} s]"
  )

  # 2. nonlinear oracle on the starts the LQR does not save.
  hard = np.where(a.oracle_all | ~lqr["ok"])[0]
  sh = starts[hard]
  nh = len(hard)
  rng = np.random.default_rng(seed)
  # LP plan: open loop (u = artanh a_LP) and around its linear state path (u = artanh a + K s_lin)
  a_lp = lp_a[hard][:, :n_ff]
  s_lin, s = [], sh.astype(np.float64)
  for t in range(n_ff):
    s_lin.append(s)
    s = s @ A.T + a_lp[:, t : t + 1] * B[:, 0]
  s_lin = np.stack(s_lin, 1)
  art = np.arctanh(np.clip(a_lp, -0.995, 0.995))
  inits = [np.zeros((nh, n_ff)), art, art + s_lin @ K, np.zeros((nh, n_ff))]
  kss = [1.0, 0.0, 1.0, 0.3]
  for r in range(a.random_restarts):
    inits.append(rng.normal(0, 1.5, (nh, n_ff)))
    kss.append([1.0, 0.0][r % 2])
  t1 = time.perf_counter()
  mm, rep = oracle_round(env, model, K, sh, inits, kss, n_ff, n_opt, n_ep, a)
  print(
    f"oracle round 1 on {nh} starts: {len(kss)} restarts x {a.iters} Adam steps "
    f"[{time.perf_counter() - t1:.1f} s]; model margin >= 0 for {np.sum(mm.max(1) >= 0)}/{nh} "
    f"(per restart: {', '.join(str(int(v)) for v in (mm >= 0).sum(0))}); "
    f"replayed in the real env (15 s): {rep['ok'].sum()}/{nh} never terminate"
  )
  best_m = np.maximum(mm.max(1), rep["m"])
  best = {k: rep[k].copy() for k in rep}
  saved_h = rep["ok"].copy()

  # 3. bang-bang search, then a second oracle round seeded by it, on what is left.
  left = np.where(~saved_h)[0]
  bb_m = np.full(nh, np.nan)
  if len(left):
    t1 = time.perf_counter()
    res, n_grid = bang_bang(model, K, sh[left], a.bb_max, n_opt, a.bb_stride)
    plans = np.stack([r[1] for r in res])
    bb_m[left] = [r[0] for r in res]
    ok_bb = replay_bb(env, K, sh[left], plans, n_ep)
    saved_h[left] |= ok_bb
    print(
      f"bang-bang search ({n_grid} arc sequences each) on {len(left)} starts "
      f"[{time.perf_counter() - t1:.1f} s]: margin >= 0 for {np.sum(bb_m[left] >= 0)}, "
      f"replay ok {ok_bb.sum()}"
    )
    best_m[left] = np.maximum(best_m[left], bb_m[left])
    left2 = left[~ok_bb]
    if len(left2):
      # open-loop bang-bang plan as a start (u = ±3 on the arcs, the LQR after), plus new restarts
      t = np.arange(n_ff)[None]
      pl = plans[~ok_bb]
      sg, n1, n2, n3 = (pl[:, i : i + 1] for i in range(4))
      a_bb = np.where(t < n1, sg, np.where(t < n1 + n2, -sg, np.where(t < n1 + n2 + n3, sg, 0.0)))
      on = t < n1 + n2 + n3
      m2 = len(left2)
      inits = [3.0 * a_bb, 3.0 * a_bb]
      kss = [0.0, 1.0]
      for r in range(a.random_restarts + 2):
        inits.append(rng.normal(0, 3.0 if r % 2 else 0.5, (m2, n_ff)))
        kss.append([0.0, 1.0, 0.5][r % 3])
      del on
      t1 = time.perf_counter()
      # sharper soft-min at the end (bias <= tau ln(2 n_opt) ~ 3e-3) and longer runs
      mm2, rep2 = oracle_round(
        env, model, K, sh[left2], inits, kss, n_ff, n_opt, n_ep, a, tau1=0.0005, iters=int(1.5 * a.iters)
      )
      print(
        f"oracle round 2 on {m2} starts ({len(kss)} restarts, from the bang-bang plans and new "
        f"random ones, 1.5x the steps, sharper soft-min) [{time.perf_counter() - t1:.1f} s]: model margin >= 0 for "
        f"{np.sum(mm2.max(1) >= 0)}, replay ok {rep2['ok'].sum()}"
      )
      saved_h[left2] |= rep2["ok"]
      b2 = np.maximum(mm2.max(1), rep2["m"])
      better = b2 > best_m[left2]
      for k in best:
        best[k][left2[better]] = rep2[k][better]
      best_m[left2] = np.maximum(best_m[left2], b2)

  saved = lqr["ok"].copy()
  saved[hard] |= saved_h
  print(
    "\nstarts the saturated LQR does not save (m = best min margin over the episode, "
    "min(1 - |x|, 0.6 - |θ|), negative = crosses a limit by that much):"
  )
  print(
    f"{'#':>4} {'x':>6} {'θ':>6} {'ẋ':>6} {'θ̇':>6} | {'LQR m':>6} {'LP m':>6} {'bb m':>6} "
    f"{'best m':>6} {'max|x|':>6} {'max|θ|':>6} | verdict"
  )
  for j, i in enumerate(hard):
    if lqr["ok"][i] and not a.all_rows:
      continue
    x, th, xd, thd = starts[i]
    bbm = f"{bb_m[j]:6.3f}" if np.isfinite(bb_m[j]) else f"{'':>6}"
    verdict = (
      "saved"
      if saved[i]
      else ("NOT saved (rail)" if best["xmax"][j] - 1 >= best["thmax"][j] - 0.6 else "NOT saved (angle)")
    )
    print(
      f"{i:4d} {x:6.3f} {th:6.3f} {xd:6.3f} {thd:6.3f} | {max(lqr['m'][i], -9.999):6.3f} {lp_m[i]:6.3f} {bbm} "
      f"{best_m[j]:6.3f} {best['xmax'][j]:6.3f} {best['thmax'][j]:6.3f} | {verdict}"
    )
  k = int((~saved).sum())
  worst = sorted(round(float(best_m[j]), 3) for j, i in enumerate(hard) if not saved[i])
  print(
    f"\nseed {seed}: savable {saved.sum()}/{n} (saturated LQR alone {lqr['ok'].sum()}/{n}, "
    f"oracle adds {int(saved.sum() - lqr['ok'].sum())}); not saved by any search: {k}"
    + (f", their best margins {worst}" if k else "")
    + f"; linear LP infeasible for {int(np.sum(lp_m < 0))}; wall {time.perf_counter() - t0:.0f} s"
  )
  margin = np.asarray(lqr["m"], np.float64).copy()
  margin[hard] = np.maximum(margin[hard], best_m)
  return dict(
    seed=seed,
    n=n,
    saved=int(saved.sum()),
    lqr=int(lqr["ok"].sum()),
    lp_infeasible=int(np.sum(lp_m < 0)),
    worst=worst,
    saved_mask=saved.tolist(),
    lqr_mask=np.asarray(lqr["ok"]).tolist(),
    margin=margin.tolist(),
    starts=starts.tolist(),
  )


def replay_bb(env, K, starts, plans, n_steps):
  K = jnp.asarray(K, jnp.float32)

  def one(s0, g):
    st = env.reset_to(s0[:2], s0[2:])
    sg, n1, n2, n3 = g[0], g[1], g[2], g[3]

    def body(carry, t):
      st, alive = carry
      s = jnp.concatenate([st.data.qpos, st.data.qvel])
      fb = jnp.tanh(-jnp.dot(K, s))
      a = jnp.where(t < n1, sg, jnp.where(t < n1 + n2, -sg, jnp.where(t < n1 + n2 + n3, sg, fb)))
      st2 = env.step(st, a[None])
      return (st2, alive * (1.0 - st2.done)), None

    (_, alive), _ = jax.lax.scan(body, (st, jnp.float32(1.0)), jnp.arange(n_steps, dtype=jnp.float32))
    return alive

  return (
    np.asarray(jax.jit(jax.vmap(one))(jnp.asarray(starts, jnp.float32), jnp.asarray(np.stack(plans), jnp.float32))) > 0
  )


# ---------------------------------------------------------------- a policy against the oracle
# The search options that change the oracle's verdicts: a cached result is reused only if they match.
ORACLE_OPTIONS = ("ff_s", "opt_s", "lp_s", "iters", "lr", "random_restarts", "bb_max", "bb_stride", "oracle_all")
# train.common.Run.finish scores a run on the starts of seed cfg.seed + 10 000.
FINAL_EVAL_SEED_OFFSET = 10_000


def oracle_key(a, seed: int) -> dict:
  return {"seed": int(seed), "episodes": int(a.episodes), **{k: getattr(a, k) for k in ORACLE_OPTIONS}}


def cached_oracle(env, model, K, A, B, seed, a) -> dict:
  """:func:`analyse` for ``seed``, read from ``--oracle-cache`` when it holds this seed's result under
  the same options, else computed (and written there)."""
  key = oracle_key(a, seed)
  entries = []
  if a.oracle_cache and os.path.exists(a.oracle_cache):
    with open(a.oracle_cache) as f:
      entries = json.load(f)["entries"]
    for e in entries:
      if e["key"] == key:
        print(f"\noracle for seed {seed}: read from {a.oracle_cache}")
        return e["result"]
  res = analyse(env, model, K, A, B, seed, a)
  if a.oracle_cache:
    run_io.write_json(
      a.oracle_cache, {"entries": [e for e in entries if e["key"] != key] + [{"key": key, "result": res}]}
    )
  return res


def policy_outcome(run_dir: str, checkpoint: str, seed: int, episodes: int) -> dict:
  """Per start of the run's final-evaluation protocol (``train.evaluate``, in MJX, the deterministic
  policy): saved (never terminated in 15 s), the end step, and whether it ended at the rail."""
  algo, cfg, env_name, overrides, params, step = ev.load_run(run_dir, checkpoint)
  if env_name != ENV:
    raise ValueError(f"{run_dir}: env={env_name!r}; the feasibility oracle is for {ENV}")
  init, secs = ev.EVAL_DEFAULTS[ENV]
  if getattr(cfg, "eval_init", None) not in (None, init):
    raise ValueError(f"{run_dir}: eval_init={cfg.eval_init!r}; the oracle's starts are {init!r}")
  env = mjx_envs.make(env_name, **run_config.env_overrides(cfg))
  policy = policies.make_policy(algo, cfg, env.observation_size, env.action_size, params)
  res = ev.evaluate_policy(env_name, overrides, policy, episodes=episodes, init=init, seconds=secs, seed=seed)
  tr = res["_traj"]
  done = tr["done"] > 0
  end = np.where(done.any(1), done.argmax(1), -1)
  x_end = tr["qpos"][np.arange(len(end)), np.maximum(end, 0), 0]
  return dict(
    algo=algo,
    step=step,
    saved=np.asarray(res["_success"], bool),
    end_step=end,
    rail=(end >= 0) & (np.abs(x_end) > env.config.rail_limit_m),
    qpos0=np.asarray(tr["qpos0"]),
    dt=env.dt,
  )


def compare(oracle: dict, pol: dict, run_dir: str) -> dict:
  """Print the oracle's saved set beside the policy's; returns the counts and the lost starts."""
  o = np.asarray(oracle["saved_mask"], bool)
  lqr = np.asarray(oracle["lqr_mask"], bool)
  m = np.asarray(oracle["margin"])
  st = np.asarray(oracle["starts"])
  p = pol["saved"]
  n = len(o)
  if not np.allclose(pol["qpos0"], st[:, :2], atol=1e-6):
    raise RuntimeError("the policy's evaluation starts differ from the oracle's: the start draws disagree")
  print(
    f"\n=== {run_dir} ({pol['algo']}, checkpoint {pol['step']:,}) against the oracle, seed {oracle['seed']} ===\n"
    "per start index: # both save it, o the oracle saves it and the policy loses it, "
    "p the policy saves what no search saved, . neither"
  )
  sym = np.where(o & p, "#", np.where(o, "o", np.where(p, "p", ".")))
  for i0 in range(0, n, 50):
    row = " ".join("".join(sym[j : j + 10]) for j in range(i0, min(i0 + 50, n), 10))
    print(f"  {i0:3d}-{min(i0 + 50, n) - 1:3d}  {row}")
  lost = np.where(o & ~p)[0]
  extra = np.where(p & ~o)[0]
  target = int(o.sum()) - 2
  print(
    f"oracle saves {o.sum()}/{n} (saturated LQR {lqr.sum()}), policy {p.sum()}/{n}; "
    f"target oracle - 2 = {target}: {'MET' if p.sum() >= target else 'not met'}; "
    f"of the oracle's saved set the policy loses {len(lost)}"
    + (f", of them {int(lqr[lost].sum())} the saturated LQR saves" if len(lost) else "")
    + (f"; the policy saves {len(extra)} no search saved: {extra.tolist()}" if len(extra) else "")
  )
  if len(lost):
    print(
      f"\nfeasible starts the policy loses:\n{'#':>4} {'x':>6} {'θ':>6} {'ẋ':>6} {'θ̇':>6} | LQR | oracle m | policy end"
    )
    for i in lost:
      x, th, xd, thd = st[i]
      end = f"{pol['end_step'][i] * pol['dt']:5.2f} s, {'rail' if pol['rail'][i] else 'angle'}"
      print(f"{i:4d} {x:6.3f} {th:6.3f} {xd:6.3f} {thd:6.3f} | {'yes' if lqr[i] else ' no'} | {m[i]:8.3f} | {end}")
  return dict(oracle=int(o.sum()), policy=int(p.sum()), lost=lost.tolist(), extra=extra.tolist())


def main(argv=None):
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--episodes", type=int, default=200)
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--only-seed", action="store_true", help="do not also run seed + 10000 (the final training eval)")
  p.add_argument("--ff-s", type=float, default=2.4, help="feed-forward horizon, s")
  p.add_argument("--opt-s", type=float, default=5.0, help="cost horizon of the oracle, s")
  p.add_argument("--lp-s", type=float, default=5.0, help="horizon of the linear LP, s")
  p.add_argument("--iters", type=int, default=400)
  p.add_argument("--lr", type=float, default=0.05)
  p.add_argument("--random-restarts", type=int, default=4)
  p.add_argument("--bb-max", type=int, default=30, help="longest full-force arc, control steps")
  p.add_argument("--bb-stride", type=int, default=1)
  p.add_argument("--all-rows", action="store_true", help="print every start, not only the hard ones")
  p.add_argument(
    "--oracle-all", action="store_true", help="run the oracle on every start, not only those the saturated LQR loses"
  )
  p.add_argument(
    "--run",
    metavar="RUN_DIR",
    help="compare this cartpole_balance run folder's policy with the oracle on the starts of its final "
    "evaluation (seed cfg.seed + 10000; overrides --seed): per start, oracle saved / policy saved, and "
    "the feasible starts the policy loses",
  )
  p.add_argument("--checkpoint", default="best", help="with --run: 'best', 'last' or a step (train.evaluate's)")
  p.add_argument(
    "--oracle-cache",
    metavar="PATH.json",
    help="read the oracle's per-start result from this file when it was made for the same seed and "
    "options, else compute it and write it there",
  )
  a = p.parse_args(argv)
  if a.episodes < 1:
    p.error(f"--episodes {a.episodes}: expected >= 1")

  env = mjx_envs.make(ENV)
  model = Model(env)
  print(
    f"{ENV}: init {env.config.init}, |θ| > {model.th_lim} rad or |x| > {model.x_lim} m ends, "
    f"force ±{model.f_max:.0f} N, control step {env.dt * 1000:.0f} ms"
  )
  err = check_model(env, model, draw_starts(env, a.seed, a.episodes))
  print(f"model vs env.step, max |error| over 1 s of random actions (x, θ, ẋ, θ̇): {', '.join(f'{e:.1e}' for e in err)}")
  A, B = linearise(model)
  K = dlqr(A, B, np.diag([10.0, 50.0, 1.0, 1.0]), np.array([[1.0]]))
  print(
    f"discrete LQR gain (action units per state unit): {np.round(K, 3).tolist()}; "
    f"open-loop eigenvalues |λ| {np.round(np.abs(np.linalg.eigvals(A)), 3).tolist()}"
  )
  if a.run:
    cfg_path = os.path.join(a.run, "config.json")
    if not os.path.exists(cfg_path):
      p.error(f"--run {a.run!r}: not a run folder (no config.json)")
    with open(cfg_path) as f:
      seed = int(json.load(f)["config"]["seed"]) + FINAL_EVAL_SEED_OFFSET
    pol = policy_outcome(a.run, a.checkpoint, seed, a.episodes)
    oracle = cached_oracle(env, model, K, A, B, seed, a)
    compare(oracle, pol, a.run)
    return 0
  seeds = [a.seed] if a.only_seed else [a.seed, a.seed + FINAL_EVAL_SEED_OFFSET]
  out = [cached_oracle(env, model, K, A, B, s, a) for s in seeds]
  print("\nsummary:")
  for r in out:
    print(
      f"  seed {r['seed']}: {r['saved']}/{r['n']} starts savable ({100 * r['saved'] / r['n']:.1f} %), "
      f"saturated LQR {r['lqr']}/{r['n']}, linear-LP-infeasible {r['lp_infeasible']}"
    )
  return 0


if __name__ == "__main__":
  sys.exit(main())
