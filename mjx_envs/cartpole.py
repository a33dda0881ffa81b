"""Single, double and DMC cart-poles as pure MJX environments.

One class, :class:`CartPole`, serves all five registered tasks; what differs
between them lives in their :class:`CartPoleConfig` (see
``mjx_envs.registry`` for the per-task defaults and why they were chosen).

Physics: the MJCF in ``assets/`` (written for this project, geometry after
Gymnasium / DMC) is stepped by ``mjx.step`` ``n_substeps`` times per control
step inside a ``lax.scan``; ``dt = physics_dt_s * n_substeps``.

Trimming for speed (the figures: BENCHMARKS.md, from ``bench/env_throughput.py``): contacts are off
in every model (nothing collides). When the episode ends at the rail
(``end_at_rail``), the slider's joint limit can never act before the episode
is over, so the whole constraint stage is switched off; otherwise the limit
is one scalar constraint and the solver runs CG with ``solver_iterations``
iterations and no warm start.

Time limit: ``step`` never ends an episode on time. The limit is
``episode_length`` control steps, applied by the time-limit wrapper
(``brax.envs.training.wrap(env, episode_length=env.episode_length)``, as
``mjx_envs.wrap_for_training`` does) so that learners can tell a time-out
(truncation, bootstrapped) from a termination.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco

from mjx_envs import assets
from mjx_envs import geometry as geo
from mjx_envs import initial_states as inits
from mjx_envs import rewards as rw
from mjx_envs._mjx import mjx
from mjx_envs.assets import ASSETS, MODELS
from mjx_envs.base import MjxEnv, State

__all__ = ["ASSETS", "MAX_SPEED", "MODELS", "CartPole", "CartPoleConfig", "load_mj_model"]
_REWARDS = rw.BY_FAMILY
_INITS = inits.BY_FAMILY
_N_JOINTS = {"single": 2, "double": 3, "dmc": 2}


@dataclasses.dataclass(frozen=True)
class CartPoleConfig:
  """Configuration of one cart-pole task. Units are in the field names."""

  model: str = "cartpole"
  """MJCF asset: 'cartpole' (single), 'double_cartpole' or 'cartpole_dmc'."""
  reward: str = "balance"
  """Reward by name (Table 2 rows; 'dmc_smooth' for the DMC model)."""
  init: str = "balance_3"
  """Initial-state distribution by name (Table 3, Table 1, §2.4.3)."""
  physics_dt_s: float = 0.01
  """Physics (MuJoCo) time step, seconds."""
  n_substeps: int = 4
  """Physics steps per control step (control period = physics_dt_s * n_substeps)."""
  episode_seconds: float = 15.0
  """Time limit, seconds (applied by the time-limit wrapper, see module doc)."""
  angle_limit_rad: float | None = None
  """Balance end rule: episode ends when |θ1| (wrapped) exceeds this; None = no rule."""
  min_tip_height_m: float | None = None
  """Double balance end rule (Table 2): ends when the tip height y drops below; None = off."""
  tip_rule_after_s: float | None = None
  """Apply the ``min_tip_height_m`` rule only once this much episode time has passed, s
  (None: from the start). A swing-up trained with it must be up by then and stay up."""
  end_at_rail: bool = True
  """End the episode when |x| > rail_limit_m (else the slider's joint limit stops the cart)."""
  rail_limit_m: float = 1.0
  """Cart position at which the rail end rule fires, metres."""
  solver_iterations: int = 1
  """Constraint solver iterations (only used when the joint limit is simulated)."""
  ls_iterations: int = 1
  """Solver line-search iterations (only used when the joint limit is simulated)."""
  observe_angles: bool = True
  """Put the wrapped angles θ_i themselves in the observation (besides sin/cos).
  False = sin/cos only, as DeepMind Control's cart-pole observes: a start hanging
  at θ = π sits on the wrap, where θ flips between +π and −π."""

  def family(self) -> str:
    return MODELS[self.model][1]

  def init_spec(self) -> inits.InitSpec:
    """The start distribution ``init`` names (KeyError if unknown; ValueError for a bad file)."""
    fam = self.family()
    return inits.lookup(_INITS[fam], self.init, 2 * _N_JOINTS[fam])

  def validate(self) -> CartPoleConfig:
    """Raise ValueError naming the field for any value out of range."""
    if self.model not in MODELS:
      raise ValueError(f"model={self.model!r}: expected one of {sorted(MODELS)}")
    fam = self.family()
    if self.reward not in _REWARDS[fam]:
      raise ValueError(
        f"reward={self.reward!r} is not a reward of model {self.model!r}; valid: {sorted(_REWARDS[fam])}"
      )
    try:
      spec = self.init_spec()
    except KeyError:
      raise ValueError(
        f"init={self.init!r} is not an initial state of model {self.model!r}; "
        f"valid: {sorted(_INITS[fam])} or {inits.FILE_PREFIX}PATH.npy"
      ) from None
    for name in ("physics_dt_s", "episode_seconds", "rail_limit_m"):
      v = getattr(self, name)
      if not (isinstance(v, (int, float)) and v > 0):
        raise ValueError(f"{name}={v!r}: expected a number > 0")
    if self.physics_dt_s > 0.05:
      raise ValueError(
        f"physics_dt_s={self.physics_dt_s}: expected <= 0.05 s (larger steps are unstable for these pendulums)"
      )
    for name in ("n_substeps", "solver_iterations", "ls_iterations"):
      v = getattr(self, name)
      if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
        raise ValueError(f"{name}={v!r}: expected an integer >= 1")
    if self.angle_limit_rad is not None:
      if not self.angle_limit_rad > 0:
        raise ValueError(f"angle_limit_rad={self.angle_limit_rad}: expected > 0 or None")
      reach = abs(spec.center[1]) + spec.max_abs_theta1()
      if reach >= self.angle_limit_rad:
        raise ValueError(
          f"angle_limit_rad={self.angle_limit_rad} does not contain the starts of "
          f"init={self.init!r} (|θ1| up to {reach:.3f} rad): expected a limit "
          f"> {reach:.3f}, or None to switch the angle rule off"
        )
    if self.min_tip_height_m is not None and fam != "double":
      raise ValueError("min_tip_height_m: only the double cart-pole has a tip height rule")
    if self.tip_rule_after_s is not None:
      if self.min_tip_height_m is None:
        raise ValueError("tip_rule_after_s: given without min_tip_height_m (the rule it delays)")
      if not (isinstance(self.tip_rule_after_s, (int, float)) and 0 <= self.tip_rule_after_s < self.episode_seconds):
        raise ValueError(
          f"tip_rule_after_s={self.tip_rule_after_s!r}: expected a number in "
          f"[0, episode_seconds={self.episode_seconds})"
        )
    for name in ("end_at_rail", "observe_angles"):
      if not isinstance(getattr(self, name), bool):
        raise ValueError(f"{name}={getattr(self, name)!r}: expected True or False")
    return self


def load_mj_model(config: CartPoleConfig) -> mujoco.MjModel:
  """The native MuJoCo model exactly as the env simulates it (trims applied, see ``assets.load_model``)."""
  return assets.load_model(
    config.model,
    physics_dt_s=config.physics_dt_s,
    end_at_rail=config.end_at_rail,
    solver_iterations=config.solver_iterations,
    ls_iterations=config.ls_iterations,
  )


# m/s or rad/s: a faster state is a diverged integration (ends the episode as end/nan).
MAX_SPEED = 1e3


class CartPole(MjxEnv):
  """Cart-pole (single or double) on a rail, one horizontal force on the cart.

  Action: shape ``(1,)`` in [-1, 1] (clipped), mapped linearly onto the
  motor's ctrl range: ±3 (×100 gear = ±300 N) single, ±1 (×500 = ±500 N)
  double, ±1 (×10 = ±10 N) DMC.

  Observation (angles wrapped to (-π, π], 0 = upright):
    single: ``[x, ẋ, θ, θ̇, sin θ, cos θ]``; DMC: ``[x, ẋ, θ̇, sin θ, cos θ]``
    (``observe_angles=False``, DeepMind Control's own observation);
    double: ``[x, ẋ, θ1, θ̇1, θ2, θ̇2, sin θ1, cos θ1, sin θ2, cos θ2, y]``
    with θ2 relative to link 1 and y the tip height above the hinge.
  """

  def __init__(self, config: CartPoleConfig):
    self.config = config.validate()
    self.family = config.family()
    self.mj_model = load_mj_model(config)
    self.mjx_model = mjx.put_model(self.mj_model)
    self._data0 = mjx.make_data(self.mjx_model)
    self._reward_fn = _REWARDS[self.family][config.reward]
    self._init = config.init_spec()
    self.n_joints = self.mj_model.nq
    lo, hi = self.mj_model.actuator_ctrlrange[0]
    self._ctrl_mid, self._ctrl_half = float(lo + hi) / 2, float(hi - lo) / 2
    self.geometry = geo.PoleGeometry.from_model(self.mj_model)
    """The links as the MJCF defines them (lengths, mass, inertia, gravity, hinge height)."""
    self._goal_tip = rw.GOAL_TIP_HEIGHT_M.get((self.family, config.reward))

  # ---- the env's parts, public: starts, rewards, geometry ---------------
  @property
  def start_distribution(self) -> inits.InitSpec:
    """The initial-state distribution the config's ``init`` names (``reset`` draws from it)."""
    return self._init

  def sample_start(self, key: jax.Array) -> jax.Array:
    """One start ``(x, θ1[, θ2], ẋ, θ̇1[, θ̇2])``, shape ``(2 * n_joints,)`` float32, as ``reset`` draws it."""
    return self._init.sample(key)

  def reward_terms(self, s: rw.PoleState) -> rw.Terms:
    """The config's reward terms of a :class:`~mjx_envs.rewards.PoleState` (see :meth:`pole_state`)."""
    return self._reward_fn(s)

  def reward_of(self, s: rw.PoleState) -> jax.Array:
    """The config's reward of a :class:`~mjx_envs.rewards.PoleState`: its terms combined."""
    return rw.combine(self.config.reward, self._reward_fn(s))

  # ---- sizes and rates -------------------------------------------------
  @property
  def action_size(self) -> int:
    return 1

  @property
  def dt(self) -> float:
    """Control period, seconds."""
    return self.config.physics_dt_s * self.config.n_substeps

  @property
  def episode_length(self) -> int:
    """Time limit in control steps."""
    return int(round(self.config.episode_seconds / self.dt))

  @property
  def ctrl_range(self) -> tuple[float, float]:
    """Motor ctrl range the action [-1, 1] maps onto (times the gear = N)."""
    return (self._ctrl_mid - self._ctrl_half, self._ctrl_mid + self._ctrl_half)

  # ---- pure core -------------------------------------------------------
  @property
  def hinge_height_m(self) -> float:
    """Height of the cart's hinge above the world origin, metres (the tip height's zero)."""
    return self.geometry.hinge_height_m

  def tip_height(self, qpos: jax.Array) -> jax.Array:
    """Height of the pole tip above the cart's hinge, metres (y of Table 2), from ``qpos (..., nq)``."""
    return geo.tip_height(qpos, self.geometry)

  def pole_state(self, qpos, qvel, ctrl) -> rw.PoleState:
    """What a reward sees of ``qpos (nq,)``, ``qvel (nq,)`` and the normalised action ``ctrl (1,)``."""
    zero = jnp.zeros_like(qpos[0])
    double = self.family == "double"
    return rw.PoleState(
      x=qpos[0],
      x_dot=qvel[0],
      theta1=geo.wrap_angle(qpos[1]),
      theta1_dot=qvel[1],
      theta2=geo.wrap_angle(qpos[2]) if double else zero,
      theta2_dot=qvel[2] if double else zero,
      tip_height_m=self.tip_height(qpos),
      ctrl=ctrl,
    )

  def _obs(self, qpos, qvel) -> jax.Array:
    th = geo.wrap_angle(qpos[1:])
    parts = [qpos[:1], qvel[:1]]
    for i in range(th.shape[0]):
      if self.config.observe_angles:
        parts.append(th[i : i + 1])
      parts.append(qvel[1 + i : 2 + i])
    parts += [jnp.stack([jnp.sin(t), jnp.cos(t)]) for t in th]
    if self.family == "double":
      parts.append(self.tip_height(qpos)[None])
    return jnp.concatenate(parts)

  def _ends(self, s: rw.PoleState, time_s) -> dict[str, jax.Array]:
    c = self.config
    f = lambda b: b.astype(jnp.float32)
    ends = {}
    if c.end_at_rail:
      ends["end/rail"] = f(jnp.abs(s.x) > c.rail_limit_m)
    if c.angle_limit_rad is not None:
      ends["end/angle"] = f(jnp.abs(s.theta1) > c.angle_limit_rad)
    if c.min_tip_height_m is not None:
      low = s.tip_height_m < c.min_tip_height_m
      if c.tip_rule_after_s is not None:
        # Episode time = physics time since the reset (reset_to starts at 0; Brax's
        # auto-reset restores the first state, time included).
        low = low & (time_s >= c.tip_rule_after_s - 1e-6)
      ends["end/tip_height"] = f(low)
    if self._goal_tip is not None:
      ends["end/goal"] = f(s.tip_height_m > self._goal_tip)
    return ends

  def _evaluate(self, qpos, qvel, ctrl, nan, time_s):
    s = self.pole_state(qpos, qvel, ctrl)
    terms = self.reward_terms(s)
    reward = rw.combine(self.config.reward, terms)
    ends = self._ends(s, time_s)
    metrics = {f"reward/{k}": v for k, v in terms.items()}
    metrics.update(ends)
    metrics["end/nan"] = nan.astype(jnp.float32)
    done = jnp.max(jnp.stack(list(ends.values()) + [metrics["end/nan"]]))
    return reward, done, metrics

  def reset(self, rng: jax.Array) -> State:
    """A start drawn from the config's initial-state distribution."""
    x0 = self.sample_start(rng)
    n = self.n_joints
    return self.reset_to(x0[:n], x0[n:])

  def reset_to(self, qpos: jax.Array, qvel: jax.Array) -> State:
    """A start at a given state: qpos = (x, θ1[, θ2]), qvel likewise (SI units)."""
    qpos = jnp.asarray(qpos, jnp.float32)
    qvel = jnp.asarray(qvel, jnp.float32)
    if qpos.shape != (self.n_joints,) or qvel.shape != (self.n_joints,):
      raise ValueError(f"qpos {qpos.shape} / qvel {qvel.shape}: expected ({self.n_joints},) each")
    data = self._data0.replace(qpos=qpos, qvel=qvel)
    data = mjx.forward(self.mjx_model, data)
    ctrl = jnp.zeros((1,), jnp.float32)
    reward, done, metrics = self._evaluate(data.qpos, data.qvel, ctrl, jnp.bool_(False), data.time)
    del reward, done  # a start is not a transition
    zero = jnp.zeros((), jnp.float32)
    return State(data, self._obs(data.qpos, data.qvel), zero, zero, metrics, {})

  def step(self, state: State, action: jax.Array) -> State:
    action = jnp.asarray(action)
    if action.shape != (self.action_size,):
      raise ValueError(
        f"action has shape {action.shape}; expected ({self.action_size},) per env (vmap the env for a batch)"
      )
    bad_action = ~jnp.all(jnp.isfinite(action))
    a = jnp.where(bad_action, 0.0, jnp.clip(action, -1.0, 1.0))
    data = state.data.replace(ctrl=self._ctrl_mid + self._ctrl_half * a)

    def substep(d, _):
      return mjx.step(self.mjx_model, d), None

    data, _ = jax.lax.scan(substep, data, None, length=self.config.n_substeps)
    # A diverged integration counts as NaN before it overflows: bang-bang forces
    # pump the double pendulum to 85-110 rad/s, where the 10 ms Euler step is
    # unstable (native MuJoCo too: "huge value in QACC") and the next control
    # step reaches |x| ~ 1e4 and then 1e22 while still finite, which poisons
    # observation normalisers. No physical motion of these models comes near
    # MAX_SPEED.
    bad_phys = ~(
      jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel)) & jnp.all(jnp.abs(data.qvel) < MAX_SPEED)
    )
    nan = bad_action | bad_phys
    # Keep the state finite: fall back to the last good qpos/qvel. The
    # episode ends here (flagged end/nan); the auto-reset replaces it.
    safe = lambda v: jnp.nan_to_num(v, nan=0.0, posinf=0.0, neginf=0.0)
    qpos = jnp.where(nan, safe(state.data.qpos), data.qpos)
    qvel = jnp.where(nan, safe(state.data.qvel), data.qvel)
    data = data.replace(qpos=qpos, qvel=qvel)
    reward, done, metrics = self._evaluate(qpos, qvel, a, nan, data.time)
    reward = jnp.where(nan, 0.0, reward)
    # Keep keys that wrappers put into metrics (Brax's EvalWrapper adds one).
    metrics = {**state.metrics, **metrics}
    return state.replace(data=data, obs=self._obs(qpos, qvel), reward=reward, done=done, metrics=metrics)
