"""The controller of the model-based swing-up and what it is optimised with: the state <-> observation map,
the TVLQR tracking of a nominal optimised through the learned model with an LQR hand-over, the costs, the
trajectory optimisation and the true MJX dynamics it is compared with."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mjx_envs import geometry
from models import dynamics as dyn
from models import trajopt as to
from train.pilco.config import ANGLE_DIMS, N_STATE, PILCOConfig


# ---- state <-> observation ----------------------------------------------
@dataclasses.dataclass(frozen=True)
class _LinkGeometry(geometry.PoleGeometry):
  """The env's :class:`~mjx_envs.geometry.PoleGeometry`, with the links' short names ``l1``, ``l2``
  that notebooks read."""

  @property
  def l1(self) -> float:
    return self.l1_m

  @property
  def l2(self) -> float:
    return self.l2_m


def Geometry(env) -> geometry.PoleGeometry:
  """The env's link geometry (from its MJCF), for the tip and the cost."""
  return _LinkGeometry(**dataclasses.asdict(env.geometry))


wrap = geometry.wrap_angle


def obs_from_state(geom: Geometry, s: jax.Array) -> jax.Array:
  """The env's observation (CartPole._obs, double) of state ``s`` (6,) -> (11,)."""
  x, t1, t2, xd, t1d, t2d = (s[i] for i in range(6))
  w1, w2 = wrap(t1), wrap(t2)
  y = geometry.tip_height(s[:3], geom)
  return jnp.stack([x, xd, w1, t1d, w2, t2d, jnp.sin(w1), jnp.cos(w1), jnp.sin(w2), jnp.cos(w2), y])


def state_from_obs(obs: jax.Array) -> jax.Array:
  """(x, θ1, θ2, ẋ, θ̇1, θ̇2) with wrapped angles from an observation (11,)."""
  return jnp.stack([obs[0], obs[2], obs[4], obs[1], obs[3], obs[5]])


# ---- the controller ------------------------------------------------------
TRACK_KEYS = ("S", "U", "Kt", "K", "P")


def controller_params(params: dict) -> dict:
  """The controller's own arrays of a params/checkpoint dict: :data:`TRACK_KEYS`, and ``phase``
  (each nominal row's step; checkpoints before the windowed lookup lack it and track time-free).

  Raises ValueError for a checkpoint of the removed MLP policy search (``"swing"``, no ``"U"``).
  """
  if "U" not in params:
    raise ValueError(
      f"checkpoint keys {sorted(params)}: expected the tracking controller's {list(TRACK_KEYS)}; a 'swing' "
      "entry is the MLP policy search (controller='policy'), which held no hanging start and was removed "
      "(docs/pilco_model_based.md)"
    )
  keys = TRACK_KEYS + (("phase",) if "phase" in params else ())
  return {k: params[k] for k in keys}


def uses_time(cfg: PILCOConfig, params: dict) -> bool:
  """The controller needs the control steps since the start (windowed tracking lookup)."""
  return "phase" in params and cfg.track_window >= 0


def act(cfg: PILCOConfig, params: dict, obs: jax.Array, t: jax.Array | None = None) -> jax.Array:
  """Action in [-1, 1], shape (1,): the LQR inside its basin (``e' P e < lqr_switch``); outside it
  TVLQR tracking of the nearest nominal step (``params`` "S", "U", "Kt":
  :func:`models.trajopt.tracking_action`), searched within ±``track_window`` steps of ``t``
  (control steps since the start) when given, else over the whole nominal."""
  e = state_from_obs(obs)
  u_lqr = jnp.clip(-params["K"] @ e, -1.0, 1.0)
  near = e @ params["P"] @ e < cfg.lqr_switch
  w = 1.0 / jnp.asarray(cfg.track_scale, jnp.float32) ** 2
  timed = t is not None and uses_time(cfg, params)
  u_far = jnp.clip(
    to.tracking_action(
      params["S"],
      params["U"],
      params["Kt"],
      e,
      w,
      ANGLE_DIMS,
      cfg.track_temperature,
      phase=params.get("phase"),
      t=t if timed else None,
      window=cfg.track_window if timed else -1,
    ),
    -1.0,
    1.0,
  )
  return jnp.where(near, u_lqr, u_far)


def make_policy(cfg, obs_size: int, act_size: int, params, deterministic: bool = True):
  """``policy(obs, key) -> (action, {})`` for :mod:`train.evaluate`.

  The windowed tracking controller counts its control steps: the policy then
  also has ``init_carry`` (step 0) and ``step(obs, key, carry) -> (action,
  {}, carry)``, which train.evaluate's rollouts use (a policy with state, as
  in :func:`train.evaluate.policy_step`); called as ``policy(obs, key)``
  alone it tracks time-free.
  """
  del deterministic  # the controller is deterministic
  if obs_size != 11 or act_size != 1:
    raise ValueError(f"obs_size={obs_size}, act_size={act_size}: expected the double cart-pole's 11 and 1")
  pol = controller_params(restore_params(params))

  def policy(obs, key):
    del key
    return act(cfg, pol, obs), {}

  if uses_time(cfg, pol):

    def step(obs, key, t):
      del key
      return act(cfg, pol, obs, t), {}, t + 1

    policy.init_carry = jnp.int32(0)
    policy.step = step
  return policy


def restore_params(raw: Any) -> dict:
  """Checkpoint pytree -> params with jnp arrays (orbax gives NumPy arrays)."""
  return jax.tree.map(jnp.asarray, dict(raw))


# ---- compiled programs, shared by equal runs -------------------------------
PROGRAMS: dict[Any, Any] = {}
"""The programs :func:`cached_program` has built in this process, by key."""


def cached_program(key: Any, build: Callable[[], Any]) -> Any:
  """``build()``'s jitted program(s), built once per ``key`` in this process.

  A key names what the program closes over: the env (:func:`env_key`), the
  :meth:`PILCOConfig.program_config` and the Python ints/floats it was built with; the arrays
  that vary between calls are its arguments, and jit itself keys their shapes. So a second run
  whose settings differ only in :attr:`PILCOConfig.LOOP_ONLY` fields (seed, stop rule,
  evaluation, ...) neither traces nor compiles them again.
  """
  if key not in PROGRAMS:
    PROGRAMS[key] = build()
  return PROGRAMS[key]


def env_key(env) -> Any:
  """What an env's step is a function of: its class and (frozen) config."""
  return type(env), env.config


# ---- LQR -----------------------------------------------------------------
def lqr(A: np.ndarray, B: np.ndarray, q, r: float) -> tuple[np.ndarray, np.ndarray]:
  """Discrete-time LQR: (K (1, n), P (n, n)) with u = -K e."""
  import scipy.linalg

  Q = np.diag(np.asarray(q, np.float64))
  R = np.array([[float(r)]])
  A, B = np.asarray(A, np.float64), np.asarray(B, np.float64)
  P = scipy.linalg.solve_discrete_are(A, B, Q, R)
  K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
  return K.astype(np.float32), P.astype(np.float32)


def _jacobians_at_upright(step_fn: Callable, n_state: int) -> tuple[jax.Array, jax.Array]:
  s0, a0 = jnp.zeros((n_state,), jnp.float32), jnp.zeros((1,), jnp.float32)
  return jax.jacobian(step_fn, argnums=(0, 1))(s0, a0)


def linearise(step_fn: Callable, n_state: int = N_STATE) -> tuple[np.ndarray, np.ndarray]:
  """(A, B) = Jacobians of ``step_fn(s, a)`` at upright rest, s = 0, a = 0."""
  A, B = _jacobians_at_upright(step_fn, n_state)
  return np.asarray(A), np.asarray(B)


def mjx_linearisation(env) -> tuple[np.ndarray, np.ndarray]:
  """:func:`linearise` of the env's MJX step (:func:`mjx_step_fn`), compiled once per env config.

  Op by op, the Jacobian of an MJX step took over a minute the first time; compiled, it
  agrees with that to float rounding (1e-7)."""
  fn = cached_program(
    ("mjx_linearisation", env_key(env)), lambda: jax.jit(lambda: _jacobians_at_upright(mjx_step_fn(env), N_STATE))
  )
  A, B = fn()
  return np.asarray(A), np.asarray(B)


# ---- true dynamics (MJX) -------------------------------------------------
def mjx_step_fn(env) -> Callable:
  """s (6,), a (1,) -> s' (6,): one env control step of the real (MJX) system."""

  def f(s, a):
    st = env.step(env.reset_to(s[:3], s[3:]), a)
    return jnp.concatenate([st.data.qpos, st.data.qvel])

  return f


def random_states(cfg: PILCOConfig, key: jax.Array, n: int) -> tuple[jax.Array, jax.Array]:
  """n random states (uniform box, angles over a full turn) and actions U(-1, 1)."""
  hi = jnp.array([cfg.random_x_m, math.pi, math.pi, cfg.random_xdot, cfg.random_th1dot, cfg.random_th2dot], jnp.float32)
  k1, k2 = jax.random.split(key)
  s = jax.random.uniform(k1, (n, N_STATE), jnp.float32, -1.0, 1.0) * hi
  a = jax.random.uniform(k2, (n, 1), jnp.float32, -1.0, 1.0)
  return s, a


def mjx_step_batch(env) -> Callable:
  """Jitted ``(s (B, 6), a (B, 1)) -> s' (B, 6)``: :func:`mjx_step_fn` vmapped, one program per env config."""
  return cached_program(("mjx_step_batch", env_key(env)), lambda: jax.jit(jax.vmap(mjx_step_fn(env))))


def random_transitions(cfg: PILCOConfig, env, key: jax.Array, n: int):
  """(s, a, s') for n random (state, action) pairs, labelled by one vmapped MJX step."""
  s, a = random_states(cfg, key, n)
  return s, a, mjx_step_batch(env)(s, a)


def rollout_real(env, cfg: PILCOConfig, params: dict, s0: jax.Array, n_steps: int):
  """Run the controller on the real env from states ``s0`` (B, 6) for n_steps.

  Returns states (B, n_steps + 1, 6) and actions (B, n_steps, 1).
  """
  pcfg = cfg.program_config()
  fn = cached_program(("rollout_real", env_key(env), pcfg, n_steps), lambda: _make_rollout_real(env, pcfg, n_steps))
  return fn(controller_params(params), s0)


def _make_rollout_real(env, cfg: PILCOConfig, n_steps: int) -> Callable:
  geom = Geometry(env)

  def one(pol, s):
    st = env.reset_to(s[:3], s[3:])

    def body(st, t):
      a = act(cfg, pol, obs_from_state(geom, jnp.concatenate([st.data.qpos, st.data.qvel])), t)
      st = env.step(st, a)
      return st, (jnp.concatenate([st.data.qpos, st.data.qvel]), a)

    _, (S, A) = jax.lax.scan(body, st, jnp.arange(n_steps, dtype=jnp.int32))
    return jnp.concatenate([s[None], S]), A

  return jax.jit(jax.vmap(one, in_axes=(None, 0)))


def hanging_starts(key: jax.Array, n: int, noise_rad: float) -> jax.Array:
  """n hanging, still starts, θ1 = -π + U(-r, r), θ2 = U(-r, r) (as swingup_noise)."""
  u = jax.random.uniform(key, (n, 2), jnp.float32, -1.0, 1.0) * noise_rad
  z = jnp.zeros((n,), jnp.float32)
  return jnp.stack([z, -math.pi + u[:, 0], u[:, 1], z, z, z], axis=1)


# ---- cost ----------------------------------------------------------------
def cost_saturating(cfg: PILCOConfig, geom: Geometry, s, a):
  """PILCO's saturating cost 1 - exp(-d²/2σ²), d = tip distance from upright (cart frame)."""
  t1, t12 = s[1], s[1] + s[2]
  dx = geom.l1_m * jnp.sin(t1) + geom.l2_m * jnp.sin(t12)
  dy = geom.max_tip_m - geometry.tip_height(s[:3], geom)
  return 1.0 - jnp.exp(-(dx**2 + dy**2) / (2.0 * cfg.cost_width_m**2))


def cost_table2_row6(cfg: PILCOConfig, geom: Geometry, s, a):
  """Table 2 row 6 as a cost: θ1² + (θ1+θ2)², angles wrapped (the env's swingup_2 reward, negated)."""
  del cfg, geom, a
  return wrap(s[1]) ** 2 + wrap(s[1] + s[2]) ** 2


COSTS = {"saturating": cost_saturating, "table2_row6": cost_table2_row6}


def step_cost(cfg: PILCOConfig, geom: Geometry, s, a):
  c = COSTS[cfg.cost](cfg, geom, s, a)
  over = jnp.maximum(jnp.abs(s[0]) - cfg.rail_soft_m, 0.0)
  rail = cfg.cost_rail * (1.0 - jnp.exp(-100.0 * over**2))
  # speeds beyond the random data's range: the model is extrapolating there
  v_max = jnp.array([cfg.random_xdot, cfg.random_th1dot, cfg.random_th2dot])
  fast = jnp.sum(jnp.maximum(jnp.abs(s[3:]) / v_max - 1.0, 0.0) ** 2)
  return c + cfg.cost_x * s[0] ** 2 + cfg.cost_action * jnp.sum(a**2) + rail + fast


def state_limits(cfg: PILCOConfig) -> jax.Array:
  """Box the model's rollouts stay in: x within the rail stop (1 m, as the
  real joint limit), velocities within 1.5 × the random data's range (the
  model knows nothing beyond; without the box a search through the model
  exploits its extrapolation)."""
  return jnp.array(
    [1.0, jnp.inf, jnp.inf, 1.5 * cfg.random_xdot, 1.5 * cfg.random_th1dot, 1.5 * cfg.random_th2dot], jnp.float32
  )


def clip_state(s: jax.Array, lim: jax.Array) -> jax.Array:
  return jnp.clip(s, -lim, lim)


# ---- trajectory optimisation through a model -----------------------------
def traj_costs(cfg: PILCOConfig, T: int, P: jax.Array) -> tuple[Callable, Callable]:
  """(stage(t, s, a), final(s)) of the swing-up trajectory optimisation.

  Stage: ``((t+1)/T)² [(1 - cos θ1) + (1 - cos(θ1+θ2))]`` (the tip's height
  deficit, smooth, rising weight: the poles may hang early, must be up late)
  + ``cost_x`` x² + a stiff quadratic wall beyond ``rail_soft_m`` +
  ``cost_action`` a² + a penalty on speeds outside the random set's range
  (the model is extrapolating there). Final: ``traj_terminal_weight · e'Pe``
  (P the LQR's Riccati matrix: the nominal must end inside the balancer's
  basin) + 20 × the height deficit.
  """
  v_max = jnp.array([cfg.random_xdot, cfg.random_th1dot, cfg.random_th2dot], jnp.float32)

  def up(s):
    return (1.0 - jnp.cos(s[1])) + (1.0 - jnp.cos(s[1] + s[2]))

  def stage(t, s, a):
    w = ((t + 1.0) / T) ** 2
    over = jnp.maximum(jnp.abs(s[0]) - cfg.rail_soft_m, 0.0)
    fast = jnp.sum(jnp.maximum(jnp.abs(s[3:]) / v_max - 1.0, 0.0) ** 2)
    return w * up(s) + cfg.cost_x * s[0] ** 2 + 100.0 * over**2 + cfg.cost_action * jnp.sum(a**2) + 10.0 * fast

  def final(s):
    e = to.state_error(s, jnp.zeros_like(s), ANGLE_DIMS)
    return cfg.traj_terminal_weight * (e @ P @ e) + 20.0 * up(s)

  return stage, final


def sine_warm_starts(key: jax.Array, n: int, T: int, u_max: float, dt: float) -> jax.Array:
  """n energy-pumping warm starts (n, T, 1): a sin(ωt + φ), ω ∈ [3, 7] rad/s, a ∈ [0.1, 0.5] u_max."""
  k1, k2, k3 = jax.random.split(key, 3)
  t = jnp.arange(T) * dt
  om = jax.random.uniform(k1, (n, 1), minval=3.0, maxval=7.0)
  ph = jax.random.uniform(k2, (n, 1), minval=0.0, maxval=2 * math.pi)
  amp = jax.random.uniform(k3, (n, 1), minval=0.1, maxval=0.5) * u_max
  return (amp * jnp.sin(om * t + ph))[..., None]


def model_step(cfg: PILCOConfig, model: dict, clip: bool = True) -> Callable:
  """s, a -> s' of the learned model (ensemble mean), boxed to :func:`state_limits`."""
  dcfg = cfg.dynamics_config()
  lim = state_limits(cfg)
  if clip:
    return lambda s, a: clip_state(dyn.predict(dcfg, model, s, a), lim)
  return lambda s, a: dyn.predict(dcfg, model, s, a)


def make_traj_search(cfg: PILCOConfig, step_of: Callable, T: int, iterations: int, lr: float):
  """Jitted ``(model, s0, U0 (R, T, 1), P, bias (T, 6)) -> (U, S (R, T+1, 6), cost (R,))``: vmapped restarts."""

  def search(model, s0, U0, P, bias):
    f = step_of(model)
    stage, final = traj_costs(cfg, T, P)
    U, _ = jax.vmap(
      lambda u: to.optimise_actions(
        f, stage, final, s0, u, iterations, lr, cfg.traj_max_action, lr_final_fraction=0.05, bias=bias
      )
    )(U0)
    c = jax.vmap(lambda u: to.trajectory_cost(f, stage, final, s0, u, bias))(U)
    S = jax.vmap(lambda u: to.rollout(f, s0, u, bias))(U)
    return U, S, c

  return jax.jit(search)


def tracking_params(
  cfg: PILCOConfig, step_fn: Callable, S: jax.Array, U: jax.Array, K: jax.Array, P: jax.Array
) -> dict:
  """The tracking controller's params: TVLQR along the nominal (``step_fn``'s
  Jacobians, terminal cost P) plus ``track_tail_steps`` of upright rest with the LQR gain."""
  A, B = jax.jit(lambda S, U: to.linearise_along(step_fn, S, U))(S, U)
  Kt, _ = to.tvlqr(A, B, jnp.diag(jnp.asarray(cfg.lqr_q, jnp.float32)), cfg.lqr_r * jnp.eye(1, dtype=jnp.float32), P)
  return with_upright_tail(S, U, Kt, K, P, cfg.track_tail_steps)


def with_upright_tail(S, U, Kt, K, P, n: int) -> dict:
  """Tracking params: the nominal plus ``n`` upright-rest rows (u = 0, LQR gain K), and each
  row's step (``phase``) for the windowed lookup."""
  return {
    "S": jnp.concatenate([S, jnp.zeros((n, N_STATE), S.dtype)]),
    "U": jnp.concatenate([U, jnp.zeros((n, 1), U.dtype)]),
    "Kt": jnp.concatenate([Kt, jnp.broadcast_to(K, (n,) + K.shape)]),
    "K": K,
    "P": P,
    "phase": jnp.arange(U.shape[0] + n, dtype=jnp.int32),
  }


def library_starts(noise_rad: float) -> jax.Array:
  """The 8 hanging starts around hanging rest: θ1, θ2 offsets in {-r, 0, r}², centre excluded."""
  off = [(a, b) for a in (-1.0, 0.0, 1.0) for b in (-1.0, 0.0, 1.0) if (a, b) != (0.0, 0.0)]
  o = jnp.asarray(off, jnp.float32) * noise_rad
  z = jnp.zeros((len(off),), jnp.float32)
  return jnp.stack([z, -math.pi + o[:, 0], o[:, 1], z, z, z], axis=1)


def library_params(main: dict, others: Sequence[tuple[jax.Array, jax.Array, jax.Array]], tail: int) -> dict:
  """Tracking params over several nominals: the main one (``main`` from
  :func:`tracking_params`, with its tail) and ``others`` [(S (T+1, 6), U (T, 1), Kt (T, 1, 6))].

  Rows of every nominal's steps are concatenated (the nearest-state index
  searches them all); the main nominal's final state and the upright tail stay last.
  """
  del tail
  S = [o[0][: o[1].shape[0]] for o in others] + [main["S"]]
  U = [o[1] for o in others] + [main["U"]]
  K = [o[2] for o in others] + [main["Kt"]]
  ph = [jnp.arange(o[1].shape[0], dtype=jnp.int32) for o in others] + [main["phase"]]
  return {
    **main,
    "S": jnp.concatenate(S),
    "U": jnp.concatenate(U),
    "Kt": jnp.concatenate(K),
    "phase": jnp.concatenate(ph),
  }


def verification_starts(noise_rad: float) -> jax.Array:
  """The 8 starts a controller is re-tested from (``verify_starts='box'``): the
  corners of the ±r square in (θ1 offset, θ2 offset), then its edge midpoints.

  Measured: the starts a 60-93 % controller fails cluster in one part of the
  square, toward its edge, so four random starts often miss them (a 93 %
  controller passes 8 random ones 56 % of the time); the corners and edges
  are the hanging starts furthest from the nominal's.
  """
  off = [(1, 1), (-1, -1), (1, -1), (-1, 1), (1, 0), (-1, 0), (0, 1), (0, -1)]
  o = jnp.asarray(off, jnp.float32) * noise_rad
  z = jnp.zeros((len(off),), jnp.float32)
  return jnp.stack([z, -math.pi + o[:, 0], o[:, 1], z, z, z], axis=1)


def hanging_rest() -> jax.Array:
  """The nominal's start: hanging still, θ1 = -π."""
  return jnp.array([0.0, -math.pi, 0.0, 0.0, 0.0, 0.0], jnp.float32)
