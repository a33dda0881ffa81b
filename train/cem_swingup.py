"""Model-free double swing-up by episodic random search (CEM), handed to a PPO catcher.

``python -m train.cem_swingup --catcher-run RUN`` (``RUN``: a PPO
``double_cartpole_balance`` run that catches arriving poles, e.g.
``python -m train.ppo --env double_cartpole_balance --init catch_mix
--episode-seconds 30 --eval-init arrival --num-timesteps 8000000``).

The thrower is a time-indexed controller, found in two searches. Neither
fits, learns or differentiates a model of the dynamics: every candidate is
scored by the return of episodes played in the MJX task itself, which makes
this model-free (episodic) policy search in the sense of Deisenroth, Neumann
and Peters (2013, "A Survey on Policy Search for Robotics"), like random
search over linear policies (Mania et al. 2018, ARS) — here the cross-entropy
method (CEM).

1. **Nominal.** CEM over an open-loop force sequence of ``ff_seconds``
   (``ff_knots`` knots, linearly interpolated) from hanging at rest. An
   episode runs the sequence outside the hand-over region and the frozen
   catcher inside it (the throw-catch rule of ``train.throw_catch``), with
   the rail as an end rule at ``train_rail_limit_m``; score = control steps
   upright (tip > 0.95 × max) + small terms for the tip height (guidance
   before any catch succeeds). A search whose best candidate is upright
   less than ``ff_min_upright_s`` after ``ff_iterations`` starts again (at most
   ``ff_restarts``: CEM on this knife-edge score does not find a caught
   swing-up every time). The
   sequence's own episode, recorded, is the nominal ``S(t)``.
2. **Feedback.** ``u(t) = clip(U(t) + K(t) (s − S(t)))`` with the gains
   ``K(t)`` (1 × 6, piecewise linear over ``gain_knots`` knots) found by CEM
   on ``feedback_starts`` hanging starts per iteration, θ1 and θ2 each
   U(−n, n); n goes through ``noise_schedule`` (a curriculum on the start
   noise), each stage warm-started from the last.

Why (docs/double_swingup.md): PPO/SAC throwers (shaped rewards, reverse curricula, catcher in the loop)
held 0 % of hanging starts: the swing-up is a precise timed manoeuvre. The
open loop alone is a knife edge (from hanging at rest it is held; with
0.001 rad of start noise 5 %), so the feedback is what makes it robust, and a
time-varying linear feedback is a small enough search space for CEM.

The policy is an ordinary run-folder policy with state (a step counter,
``policy.step`` / ``init_carry``, as train.pilco's tracking controller), so
``train.evaluate`` and the hold test work on it unchanged. Written here,
not taken from a library: Brax's own ARS and ES search policies of the
observation (linear / MLP), which cannot express ``U(t) + K(t)(s − S(t))``
(the time index and the nominal), nor put the frozen catcher in the loop; an
ES library (evosax) would bring only the few-line update rule, while the
cost is the jitted, vmapped batch of episodes written here.
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time
import types
from typing import Any, ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import mjx_envs
from mjx_envs import geometry
from toolkit import io as run_io
from train import brax_ppo, common, handover, policies, rollout, run_config
from train import evaluate as ev

STATE_IDX = (0, 2, 4, 1, 3, 5)
"""(x, θ1, θ2, ẋ, θ̇1, θ̇2) from the double cart-pole's observation."""
GAIN_SCALE = (1.0, 3.0, 3.0, 0.3, 0.3, 0.3)
"""Search units of the gains per state entry (so one CEM std fits every entry)."""


@dataclasses.dataclass(frozen=True)
class CEMSwingupConfig(run_config.RunConfig):
  """Open-loop + time-varying feedback swing-up by CEM, PPO catcher. Every field is a CLI flag."""

  RETIRED: ClassVar[tuple[str, ...]] = ("resume", "episode_seconds")

  env: str = run_config.default("env", "double_cartpole_swingup", note="only the double cart-pole swing-up")
  seed: int = run_config.default("seed", 0, note="seeds the searches' NumPy generator")
  eval_episodes: int = run_config.default("eval_episodes", 100, note="hanging starts, also of the hold test")
  init: str | None = run_config.default(
    "init", "swingup_noise", note="saved with the run: train.evaluate's default starts"
  )

  catcher_run: str | None = dataclasses.field(
    default=None,
    metadata={"help": "PPO double_cartpole_balance run folder: the catcher inside the hand-over region (required)"},
  )
  catcher_policy_hidden: tuple[int, ...] | None = dataclasses.field(
    default=None, metadata={"help": "filled from catcher_run at the start (kept so the run folder is self-contained)"}
  )
  catcher_value_hidden: tuple[int, ...] | None = dataclasses.field(
    default=None, metadata={"help": "filled from catcher_run at the start"}
  )
  catcher_normalize: bool | None = dataclasses.field(
    default=None, metadata={"help": "filled from catcher_run at the start"}
  )
  handover_theta_rad: float = dataclasses.field(
    default=0.7, metadata={"help": "hand-over region: |θ1| below this, rad"}
  )
  handover_theta2_rad: float = dataclasses.field(
    default=1.0, metadata={"help": "hand-over region: |θ2| (relative) below this, rad"}
  )
  handover_omega_rad_s: float = dataclasses.field(
    default=3.0, metadata={"help": "hand-over region: |θ̇1| below this, rad/s"}
  )
  handover_omega2_rad_s: float = dataclasses.field(
    default=6.0, metadata={"help": "hand-over region: |θ̇2| below this, rad/s"}
  )
  handover_min_tip_m: float = dataclasses.field(
    default=1.08, metadata={"help": "hand-over region: tip at least this high, m (0.9 of the 1.2 m maximum)"}
  )
  train_rail_limit_m: float = dataclasses.field(
    default=0.95,
    metadata={"help": "search episodes end at |x| > this, m (evaluation keeps the task's ±1 m joint limit)"},
  )
  # --- 1. the open-loop nominal
  ff_seconds: float = dataclasses.field(
    default=4.0, metadata={"help": "length of the open-loop swing-up (and of the feedback), s"}
  )
  ff_knots: int = dataclasses.field(
    default=40, metadata={"help": "knots of the open-loop force sequence (linear interpolation)"}
  )
  ff_population: int = dataclasses.field(default=1024, metadata={"help": "CEM candidates per iteration (nominal)"})
  ff_elite: int = dataclasses.field(default=64, metadata={"help": "CEM elite size (nominal)"})
  ff_iterations: int = dataclasses.field(default=150, metadata={"help": "CEM iterations (nominal)"})
  ff_std: float = dataclasses.field(
    default=0.6, metadata={"help": "initial CEM std of the knots (action units, ±1 = ±500 N)"}
  )
  ff_episode_seconds: float = dataclasses.field(
    default=10.0, metadata={"help": "episode length that scores a nominal candidate, s"}
  )
  ff_min_upright_s: float = dataclasses.field(
    default=7.5,
    metadata={
      "help": "a nominal search whose best candidate is upright less than this in its episode after ff_iterations is "
      "run again, s (the earlier the catch, the less time start errors have to grow)"
    },
  )
  ff_restarts: int = dataclasses.field(
    default=6,
    metadata={
      "help": "nominal searches at most (each from scratch, on the same generator); the best nominal of all is kept"
    },
  )
  # --- 2. the feedback gains
  gain_knots: int = dataclasses.field(
    default=10, metadata={"help": "knots of the time-varying gains K(t) (linear interpolation)"}
  )
  feedback_population: int = dataclasses.field(default=512, metadata={"help": "CEM candidates per iteration (gains)"})
  feedback_elite: int = dataclasses.field(default=48, metadata={"help": "CEM elite size (gains)"})
  feedback_starts: int = dataclasses.field(
    default=16, metadata={"help": "hanging starts scoring every candidate, drawn anew each iteration"}
  )
  noise_schedule: tuple[float, ...] = dataclasses.field(
    default=(0.003, 0.01, 0.03, 0.1),
    metadata={"help": "start-noise curriculum: θ1, θ2 each U(-n, n) rad, one stage per value"},
  )
  feedback_iterations: tuple[int, ...] = dataclasses.field(
    default=(40, 40, 30, 60), metadata={"help": "CEM iterations per noise stage"}
  )
  feedback_std: tuple[float, ...] = dataclasses.field(
    default=(1.0, 0.5, 0.4, 0.4), metadata={"help": "CEM std at each stage's start (gain search units)"}
  )
  advance_after: int = dataclasses.field(
    default=5,
    metadata={
      "help": "a stage before the last ends early once the mean candidate holds every start this many iterations "
      "running"
    },
  )
  feedback_episode_seconds: float = dataclasses.field(
    default=8.0, metadata={"help": "episode length that scores a gain candidate, s (held = upright its last 2 s)"}
  )
  std_floor: float = dataclasses.field(default=0.05, metadata={"help": "lower bound of every CEM std"})
  smoothing: float = dataclasses.field(
    default=0.7, metadata={"help": "CEM update of the gains: new mean/std = s * elite's + (1 - s) * old"}
  )
  ff_smoothing: float = dataclasses.field(default=0.8, metadata={"help": "CEM update of the nominal, as smoothing"})
  # --- final evaluation (train.evaluate's protocol + the hold test)
  hold_seconds: float = dataclasses.field(
    default=20.0,
    metadata={"help": "hold test: upright for at least the last this-many s of (this + 10) s, never at the rail"},
  )

  def validate(self) -> CEMSwingupConfig:
    c = self
    if c.env != "double_cartpole_swingup":
      if c.env not in mjx_envs.names():
        raise ValueError(f"env={c.env!r}: unknown; valid names: {', '.join(mjx_envs.names())}")
      raise ValueError(f"env={c.env!r}: train.cem_swingup supports only 'double_cartpole_swingup'")
    c.validate_run()
    if not c.catcher_run:
      raise ValueError("catcher_run: required (a PPO double_cartpole_balance run folder)")
    for k in (
      "ff_knots",
      "ff_population",
      "ff_elite",
      "ff_iterations",
      "ff_restarts",
      "gain_knots",
      "feedback_population",
      "feedback_elite",
      "feedback_starts",
      "advance_after",
      "eval_episodes",
    ):
      v = getattr(c, k)
      if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
        raise ValueError(f"{k}={v!r}: expected an integer >= 1")
    for k in ("ff_knots", "gain_knots"):
      if getattr(c, k) < 2:
        raise ValueError(f"{k}={getattr(c, k)}: expected >= 2 (a line needs two knots)")
    for k, pop in (("ff_elite", "ff_population"), ("feedback_elite", "feedback_population")):
      if getattr(c, k) > getattr(c, pop):
        raise ValueError(f"{k}={getattr(c, k)}: expected <= {pop}={getattr(c, pop)}")
    for k in (
      "ff_seconds",
      "ff_std",
      "ff_episode_seconds",
      "ff_min_upright_s",
      "feedback_episode_seconds",
      "std_floor",
      "hold_seconds",
      "train_rail_limit_m",
      "handover_theta_rad",
      "handover_theta2_rad",
      "handover_omega_rad_s",
      "handover_omega2_rad_s",
      "handover_min_tip_m",
    ):
      v = getattr(c, k)
      if not (isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0):
        raise ValueError(f"{k}={v!r}: expected a number > 0")
    for k in ("smoothing", "ff_smoothing"):
      if not 0 < getattr(c, k) <= 1:
        raise ValueError(f"{k}={getattr(c, k)}: expected in (0, 1]")
    n = len(c.noise_schedule)
    if n < 1 or any(not v >= 0 for v in c.noise_schedule):
      raise ValueError(f"noise_schedule={c.noise_schedule}: expected one or more values >= 0, rad")
    for k in ("feedback_iterations", "feedback_std"):
      v = getattr(c, k)
      if len(v) != n:
        raise ValueError(f"{k}={v}: expected {n} values (one per noise_schedule stage)")
      if any(not x > 0 for x in v):
        raise ValueError(f"{k}={v}: expected values > 0")
    if any(int(x) != x for x in c.feedback_iterations):
      raise ValueError(f"feedback_iterations={c.feedback_iterations}: expected integers")
    if c.feedback_episode_seconds < 2.0 - 1e-9:
      raise ValueError(f"feedback_episode_seconds={c.feedback_episode_seconds}: expected >= 2 (held = its last 2 s)")
    return c


CONFIG_CLS = CEMSwingupConfig


def defaults_for(env: str) -> CEMSwingupConfig:
  return CEMSwingupConfig(env=env)


# ---- pure pieces ------------------------------------------------------------
def interp_knots(knots: jax.Array, n: int) -> jax.Array:
  """``(k, ...)`` knots at evenly spaced steps -> ``(n, ...)`` values at steps 0..n-1 (linear)."""
  k = knots.shape[0]
  pos = jnp.arange(n, dtype=jnp.float32) * ((k - 1) / max(n - 1, 1))
  i = jnp.clip(jnp.floor(pos).astype(jnp.int32), 0, k - 2)
  w = (pos - i).reshape((n,) + (1,) * (knots.ndim - 1))
  return (1.0 - w) * knots[i] + w * knots[i + 1]


def state_of(obs: jax.Array) -> jax.Array:
  """(x, θ1, θ2, ẋ, θ̇1, θ̇2) of a double cart-pole observation (angles wrapped)."""
  return jnp.stack([obs[..., i] for i in STATE_IDX], axis=-1)


def state_error(obs: jax.Array, ref: jax.Array) -> jax.Array:
  """``state_of(obs) - ref`` with both angle differences wrapped to (-π, π]."""
  e = state_of(obs) - ref
  wrap = geometry.wrap_angle
  return e.at[..., 1].set(wrap(e[..., 1])).at[..., 2].set(wrap(e[..., 2]))


def thrower_action(U: jax.Array, K: jax.Array, S: jax.Array, obs: jax.Array, t) -> jax.Array:
  """``clip(U[t] + K[t]·(s − S[t]), -1, 1)`` for t < len(U), else 0 (the manoeuvre is over)."""
  n = U.shape[0]
  tt = jnp.clip(t, 0, n - 1)
  u = jnp.clip(U[tt] + jnp.sum(K[tt] * state_error(obs, S[tt]), axis=-1), -1.0, 1.0)
  return jnp.where(t < n, u, 0.0)


def cem_update(
  mean: np.ndarray, std: np.ndarray, pop: np.ndarray, scores: np.ndarray, n_elite: int, smoothing: float, floor: float
) -> tuple[np.ndarray, np.ndarray]:
  """One CEM step: the ``n_elite`` best candidates' mean and std, blended with the old ones."""
  elite = pop[np.argsort(-scores, kind="stable")[:n_elite]]
  new_mean = smoothing * elite.mean(0) + (1.0 - smoothing) * mean
  new_std = np.maximum(smoothing * elite.std(0) + (1.0 - smoothing) * std, floor)
  return new_mean, new_std


class CEMParams(NamedTuple):
  """A CEM swing-up checkpoint: the thrower's nominal and gains (n knots' steps) and the frozen catcher's."""

  U: Any
  """Nominal actions ``(n,)``."""
  K: Any
  """Feedback gains ``(n, 6)``."""
  S: Any
  """Nominal states ``(n, 6)`` (x, θ1, θ2, ẋ, θ̇1, θ̇2)."""
  catcher_normalizer: Any
  catcher_policy: Any


def _catcher_cfg(cfg):
  return types.SimpleNamespace(
    policy_hidden=tuple(cfg.catcher_policy_hidden),
    value_hidden=tuple(cfg.catcher_value_hidden),
    normalize_observations=bool(cfg.catcher_normalize),
  )


def composite_action(cfg, catcher, U, K, S, obs, t, key):
  """The catcher inside the hand-over region, the time-indexed thrower outside."""
  a_c, _ = catcher(obs, key)
  use = handover.region(cfg)(obs)
  return jnp.where(use[..., None], a_c, thrower_action(U, K, S, obs, t)[..., None])


def make_policy(cfg, obs_size: int, act_size: int, params, deterministic: bool = True):
  """Run-folder policy with state: carry = control steps since the episode's start.

  ``params = (U (n,), K (n, 6), S (n, 6), catcher normaliser, catcher policy)``.
  Called plainly (no carry) it acts as after the manoeuvre (catcher or 0).
  """
  del deterministic  # the controller is deterministic; the catcher plays its mode
  p = CEMParams(*params)
  U, K, S = (jnp.asarray(x, jnp.float32) for x in (p.U, p.K, p.S))
  catcher = brax_ppo.policy_of(_catcher_cfg(cfg), obs_size, act_size, p.catcher_normalizer, p.catcher_policy, True)
  n = U.shape[0]

  def call(obs, key):
    return composite_action(cfg, catcher, U, K, S, obs, n, key), {}

  def step(obs, key, t):
    return composite_action(cfg, catcher, U, K, S, obs, t, key), {}, t + 1

  call.step = step
  call.init_carry = jnp.int32(0)
  return call


def restore_params(raw):
  """The 5-tuple from a checkpoint, the catcher's normaliser as a running-statistics state."""

  raw = list(raw) if isinstance(raw, (list, tuple)) else [raw[k] for k in sorted(raw, key=int)]
  raw[3] = policies.as_normalizer(raw[3])
  return tuple(raw)


# ---- the searches -------------------------------------------------------------
# Compiled search programs, shared by every Search of one structure: (tag, horizon, env key, hand-over
# region, n, catcher step structure) -> jitted program (other shapes, as gain_knots', are jit's own key).
# What varies between searches of one structure (the catcher's weights and normaliser, U, K, S, the
# candidates, the starts) is an argument, not an XLA constant: a second search (another seed, the same
# run's check) traces and compiles nothing, and the persistent cache serves the programs across processes.
_PROGRAMS: dict[Any, Any] = {}
# (env name, rail limit) -> (the search env (rail as end rule), its observation size), kept so programs
# and their env stay one (and the size, which the env derives by tracing a reset, is read once).
_ENVS: dict[Any, Any] = {}


def search_env(cfg: CEMSwingupConfig):
  """(the task with the rail as an end rule at ``train_rail_limit_m``, its observation size), one per such env."""
  k = (cfg.env, float(cfg.train_rail_limit_m))
  if k not in _ENVS:
    env = mjx_envs.make(cfg.env, end_at_rail=True, rail_limit_m=k[1])
    _ENVS[k] = (env, env.observation_size)
  return _ENVS[k]


def _episode(cfg, env, cstep, cargs, U, K, S, q0, n_steps: int):
  """:meth:`Search.episode` with the catcher's step ``cstep`` on its hoisted ``cargs = (consts, carry0)``."""
  s = env.reset_to(q0, jnp.zeros(3))
  key = jax.random.PRNGKey(0)
  L = env.geometry.max_tip_m

  def catcher(obs, key):
    return cstep(cargs[0], obs, key, cargs[1])[0], {}

  def body(c, t):
    s, alive = c
    a = composite_action(cfg, catcher, U, K, S, s.obs, t, key)
    s2 = env.step(s, a)
    alive2 = alive * (1.0 - s2.done)
    up = (s2.obs[10] > 0.95 * L).astype(jnp.float32) * alive2
    return (s2, alive2), (up, s2.obs[10], alive2, state_of(s.obs))

  _, out = jax.lax.scan(body, (s, jnp.float32(1.0)), jnp.arange(n_steps, dtype=jnp.int32))
  return out


class Search:
  """Batches of episodes of the task (rail as end rule) with the catcher in the loop.

  The catcher is any policy ``catcher(obs, key) -> (action, extras)`` (played without its carry,
  as :func:`make_policy` plays it); its arrays are hoisted (:func:`train.rollout.hoisted_step`) and
  passed to the programs as arguments, so :data:`_PROGRAMS` serves every Search of the same env,
  hand-over region, lengths and catcher structure.
  """

  def __init__(self, cfg: CEMSwingupConfig, catcher):
    self.cfg = cfg
    self.env, obs_size = search_env(cfg)
    self.n = int(round(cfg.ff_seconds / self.env.dt))
    self.L = self.env.geometry.max_tip_m
    cstep, consts, carry0 = rollout.hoisted_step(catcher, obs_size)
    self._cstep, self._cargs = cstep, (consts, carry0)
    self._key = (
      (cfg.env, float(cfg.train_rail_limit_m)),
      (handover.handover_limits(cfg), cfg.handover_min_tip_m),
      self.n,
      cstep.structure_key,
    )

  def episode(self, U, K, S, q0, n_steps: int):
    """(upright (T,), tip (T,), alive (T,), states (T, 6)) of one episode from (q0, rest)."""
    return _episode(self.cfg, self.env, self._cstep, self._cargs, U, K, S, q0, n_steps)

  def _program(self, tag: str, n_steps: int, fn):
    """``jax.jit(fn)``, ``fn(cargs, *arrays)``, built once per process for this structure (``fn`` closes over
    nothing but what :attr:`_key` names)."""
    k = (tag, n_steps) + self._key
    if k not in _PROGRAMS:
      _PROGRAMS[k] = jax.jit(fn)
    return _PROGRAMS[k]

  def nominal_scores(self, knots, q0):
    """Scores of open-loop candidates (P, k) from one start: upright steps + tip terms."""
    T = int(round(self.cfg.ff_episode_seconds / self.env.dt))
    cfg, env, cstep, n, L = self.cfg, self.env, self._cstep, self.n, self.L

    def one(cargs, kn, q0):
      z = jnp.zeros((n, 6))
      up, y, alive, _ = _episode(cfg, env, cstep, cargs, interp_knots(kn, n), z, z, q0, T)
      lift = (y + L) * alive
      return up.sum() + 0.01 * lift.sum() + 5.0 * lift.max() / (2 * L), up.sum()

    return self._program("ff", T, jax.vmap(one, in_axes=(None, 0, None)))(self._cargs, knots, q0)

  def record(self, U, q0):
    """States S(t), t < n, of the open loop's own episode (K = 0)."""
    cfg, env, cstep, n = self.cfg, self.env, self._cstep, self.n

    def rec(cargs, U, q0):
      z = jnp.zeros((n, 6))
      return _episode(cfg, env, cstep, cargs, U, z, z, q0, n)[3]

    return self._program("rec", n, rec)(self._cargs, U, q0)

  def feedback_scores(self, U, S, theta, q0s):
    """(score (P, B), held (P, B)) of gain candidates (P, gain_knots·6) on starts (B, 3)."""
    T = int(round(self.cfg.feedback_episode_seconds / self.env.dt))
    last = int(round(2.0 / self.env.dt))
    cfg, env, cstep, n, L = self.cfg, self.env, self._cstep, self.n, self.L

    def one(cargs, U, S, th, q0):
      K = interp_knots(th.reshape(th.shape[0] // 6, 6), n) * jnp.asarray(GAIN_SCALE, jnp.float32)
      up, y, alive, _ = _episode(cfg, env, cstep, cargs, U, K, S, q0, T)
      return up.sum() + 0.01 * ((y + L) * alive).sum(), (up[-last:] > 0).all()

    def batch(cargs, U, S, theta, q0s):
      # one vmap over the P x B (candidate, start) pairs: nested vmaps would batch the episode twice (tracing)
      P, B = theta.shape[0], q0s.shape[0]
      th, q = jnp.repeat(theta, B, axis=0), jnp.tile(q0s, (P, 1))
      score, held = jax.vmap(one, in_axes=(None, None, None, 0, 0))(cargs, U, S, th, q)
      return score.reshape(P, B), held.reshape(P, B)

    return self._program("fb", T, batch)(self._cargs, U, S, theta, q0s)


def hanging(q_noise: np.ndarray) -> np.ndarray:
  """qpos (B, 3) hanging at rest with offsets (B, 2) on θ1, θ2."""
  q = np.zeros((q_noise.shape[0], 3), np.float32)
  q[:, 1] = -np.pi
  q[:, 1:] += q_noise
  return q


def search(cfg: CEMSwingupConfig, catcher, log=lambda row: None) -> dict[str, Any]:
  """Both searches; returns U, K, S and the bookkeeping (env steps, walls)."""
  rng = np.random.default_rng(cfg.seed)
  sr = Search(cfg, catcher)
  n, dt = sr.n, sr.env.dt
  steps = 0
  t0 = time.perf_counter()
  q_rest = jnp.asarray(hanging(np.zeros((1, 2)))[0])
  # 1. the open-loop nominal from hanging at rest (restarted while none is held long enough)
  T_ff = int(round(cfg.ff_episode_seconds / dt))
  best, best_score, best_up = np.zeros(cfg.ff_knots), -np.inf, 0.0
  for restart in range(cfg.ff_restarts):
    mean, std = np.zeros(cfg.ff_knots), np.full(cfg.ff_knots, cfg.ff_std)
    r_best, r_score, r_up = mean.copy(), -np.inf, 0.0
    for it in range(cfg.ff_iterations):
      pop = np.clip(mean + std * rng.standard_normal((cfg.ff_population, cfg.ff_knots)), -1.0, 1.0)
      pop[0] = r_best
      sc, up = (np.asarray(v) for v in sr.nominal_scores(jnp.asarray(pop, jnp.float32), q_rest))
      steps += cfg.ff_population * T_ff
      mean, std = cem_update(mean, std, pop, sc, cfg.ff_elite, cfg.ff_smoothing, cfg.std_floor)
      i = int(np.argmax(sc))
      if sc[i] > r_score:
        r_best, r_score, r_up = pop[i].copy(), float(sc[i]), float(up[i] * dt)
      log(
        {
          "stage": "nominal",
          "restart": restart,
          "iteration": it,
          "env_steps": steps,
          "wall_s": time.perf_counter() - t0,
          "score": r_score,
          "best_upright_s": r_up,
        }
      )
    if r_score > best_score:
      best, best_score, best_up = r_best, r_score, r_up
    if best_up >= cfg.ff_min_upright_s:
      break
  n_restarts = restart + 1
  ff_wall = time.perf_counter() - t0
  U = interp_knots(jnp.asarray(best, jnp.float32), n)
  S = sr.record(U, q_rest)
  steps += n
  # 2. time-varying gains around it, on a curriculum of start noise
  D = cfg.gain_knots * 6
  theta = np.zeros(D)
  stages = []
  for si, (noise, iters, std0) in enumerate(zip(cfg.noise_schedule, cfg.feedback_iterations, cfg.feedback_std)):
    std = np.full(D, std0)
    streak, last_held = 0, 0.0
    T_fb = int(round(cfg.feedback_episode_seconds / dt))
    for it in range(int(iters)):
      q0s = hanging(rng.uniform(-noise, noise, (cfg.feedback_starts, 2)))
      pop = theta + std * rng.standard_normal((cfg.feedback_population, D))
      pop[0] = theta  # the current mean, scored on the same starts
      sc, held = (np.asarray(v) for v in sr.feedback_scores(U, S, jnp.asarray(pop, jnp.float32), jnp.asarray(q0s)))
      steps += cfg.feedback_population * cfg.feedback_starts * T_fb
      last_held = float(held[0].mean())
      theta, std = cem_update(theta, std, pop, sc.mean(1), cfg.feedback_elite, cfg.smoothing, cfg.std_floor)
      log(
        {
          "stage": f"feedback_{si}",
          "noise_rad": noise,
          "iteration": it,
          "env_steps": steps,
          "wall_s": time.perf_counter() - t0,
          "score": float(sc[0].mean()),
          "mean_candidate_held": last_held,
          "best_held": float(held.mean(1).max()),
        }
      )
      streak = streak + 1 if last_held == 1.0 else 0
      if si < len(cfg.noise_schedule) - 1 and streak >= cfg.advance_after:
        break
    stages.append({"noise_rad": noise, "iterations": it + 1, "mean_candidate_held": last_held})
  K = interp_knots(jnp.asarray(theta, jnp.float32).reshape(cfg.gain_knots, 6), n) * jnp.asarray(GAIN_SCALE)
  return {
    "U": np.asarray(U),
    "K": np.asarray(K),
    "S": np.asarray(S),
    "env_steps": steps,
    "nominal_wall_s": ff_wall,
    "search_wall_s": time.perf_counter() - t0,
    "nominal_score": best_score,
    "nominal_upright_s": best_up,
    "nominal_searches": n_restarts,
    "stages": stages,
  }


# ---- the impure shell -----------------------------------------------------------
def _with_catcher_fields(cfg: CEMSwingupConfig) -> CEMSwingupConfig:

  if not cfg.catcher_run:
    raise ValueError("catcher_run: required (a PPO double_cartpole_balance run folder)")
  try:
    algo, c_cfg, c_env, _, _, _ = ev.load_run(cfg.catcher_run, "best")
  except (FileNotFoundError, ValueError) as e:
    raise ValueError(f"catcher_run={cfg.catcher_run!r}: {e}") from None
  if algo != "ppo" or c_env != "double_cartpole_balance":
    raise ValueError(
      f"catcher_run={cfg.catcher_run!r}: a {algo} run of {c_env}; expected a PPO double_cartpole_balance run"
    )
  return dataclasses.replace(
    cfg,
    catcher_policy_hidden=tuple(c_cfg.policy_hidden),
    catcher_value_hidden=tuple(c_cfg.value_hidden),
    catcher_normalize=bool(c_cfg.normalize_observations),
  )


def train_cem_swingup(cfg: CEMSwingupConfig, quiet: bool = False):
  """Both searches, the run folder, train.evaluate's protocol and the hold test."""

  cfg = _with_catcher_fields(cfg.validate())
  _, _, _, _, c_params, c_step = ev.load_run(cfg.catcher_run, "best")
  run = common.Run.start("cem_swingup", cfg, quiet=quiet)
  c = brax_ppo.PPOParams(*c_params)
  # the task's observation size, read once per process (the env traces a reset for it)
  obs_size, act_size = search_env(cfg)[1], run.env.action_size
  catcher = brax_ppo.policy_of(_catcher_cfg(cfg), obs_size, act_size, c.normalizer, c.policy, True)
  t0 = time.perf_counter()

  def log(row):
    run_io.append_jsonl(
      run.metrics_path, {**row, "step": row["env_steps"], "eval_reward": row["score"], "eval_reward_std": 0.0}
    )
    if not quiet and (row["iteration"] % 10 == 0 or row["stage"] != "nominal"):
      extra = (
        f"search {row['restart'] + 1}, best upright {row['best_upright_s']:.1f} s"
        if row["stage"] == "nominal"
        else f"noise {row['noise_rad']:.3f} rad, mean candidate holds {100 * row['mean_candidate_held']:.0f} %"
      )
      print(f"[{row['wall_s']:6.0f} s] {row['stage']} it {row['iteration']}: {extra}", flush=True)

  out = search(cfg, catcher, log)
  params = CEMParams(out["U"], out["K"], out["S"], c.normalizer, c.policy)
  run_io.save_checkpoint(run.run_dir, int(out["env_steps"]), tuple(params))  # orbax keeps tuples as tuples
  policy = make_policy(cfg, obs_size, act_size, params)
  t_eval = time.perf_counter()
  e = ev.evaluate_with_hold(cfg, policy, seed=cfg.seed + 10_000)
  result = ev._public(e["res"])
  result.update(
    env=cfg.env,
    algo="cem_swingup",
    checkpoint_step=int(out["env_steps"]),
    checkpoint="last",
    last_step=int(out["env_steps"]),
    train_wall_s=out["search_wall_s"],
    compile_s=None,
    eval_wall_total_s=time.perf_counter() - t_eval,
    hold_test=e["hold"],
    env_steps=int(out["env_steps"]),
    nominal_wall_s=out["nominal_wall_s"],
    nominal_score=out["nominal_score"],
    nominal_upright_s=out["nominal_upright_s"],
    nominal_searches=out["nominal_searches"],
    stages=out["stages"],
    catcher={"run": cfg.catcher_run, "checkpoint_step": c_step},
    cpu_count=os.cpu_count(),
  )
  if cfg.video:
    result["videos"] = ev.write_videos(e["res"], run.run_dir)
  result["wall_s_total"] = time.perf_counter() - t0
  run_io.write_json(os.path.join(run.run_dir, "eval.json"), result)
  if not quiet:
    print(ev.format_result(result))
    h = result["hold_test"]
    print(
      f"hold test: {100 * h['success_rate']:.1f} % of {h['episodes']} held >= {h['hold_seconds']:.0f} s; "
      f"{out['env_steps']:,} env steps, search wall {out['search_wall_s']:.0f} s"
    )
    print(f"run folder: {run.run_dir}")
  return common.TrainResult(run.run_dir, result, params)


def main(argv=None) -> int:

  cfg = common.parse_cli(
    CEMSwingupConfig, defaults_for, argv, prog="python -m train.cem_swingup", description=__doc__.split("\n\n")[0]
  )
  try:
    train_cem_swingup(cfg)
  except ValueError as e:
    print(f"error: {e}", file=sys.stderr)
    return 2
  return 0


if __name__ == "__main__":
  sys.exit(main())
