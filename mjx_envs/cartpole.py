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

import copy
import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from mjx_envs import assets
from mjx_envs import geometry as geo
from mjx_envs import initial_states as inits
from mjx_envs import rewards as rw
from mjx_envs._mjx import mjx
from mjx_envs.assets import ASSETS, MODELS
from mjx_envs.base import MjxEnv, State

__all__ = ["ASSETS", "MAX_SPEED", "MODELS", "CartPole", "CartPoleConfig", "Perturbation", "load_mj_model"]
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
  max_latency_steps: int = 0
  """Length of the action queue in the state, control steps: the longest action latency an
  episode can have (0: no queue, every action is applied in the step it is decided)."""
  action_latency_steps: int = 0
  """Action latency of the nominal plant, control steps (<= max_latency_steps): the motor applies
  the action decided this many control steps earlier (nothing, 0 N, before the first ones)."""
  observed_actions: int = 0
  """Append the last this many decided actions, newest first, to the observation
  (<= max_latency_steps): with latency, the actions still queued are part of the state."""
  observed_states: int = 0
  """Append the sensed part of the last this many observations (the state as the sensor saw it,
  noise included; no actions), newest first, after the actions: how the velocities change from
  one control step to the next under the actions taken shows the plant (damping, masses, gain,
  latency), which one observation does not. A start has no past: its rows repeat the start's
  own reading. The observation carries them, so Brax's auto-reset restores them with the first
  observation. 0: off."""
  obs_noise_std: tuple[float, ...] | None = None
  """Sensor noise: σ per state channel ``(x, θ1[, θ2], ẋ, θ̇1[, θ̇2])`` (m, rad, m/s, rad/s),
  Gaussian, drawn at every control step and added to the state the observation is made of
  (the reward and end rules see the true state). None: no noise."""
  action_rate_cost: float = 0.0
  """Reward penalty ``action_rate_cost · |a_t - a_{t-1}|²`` on successive decided actions (in
  [-1, 1]; the first step's predecessor is 0), logged as ``reward/action_rate``: a policy that
  chatters between full forces is no use on a motor. 0: off."""
  perturbed: bool = False
  """Simulate the per-episode :class:`Perturbation` in ``State.info`` even without a dr_* field
  (an evaluator sets the plant of each episode through ``reset_to``). Implied by every field
  above it and every dr_* field; off with all of them: the nominal program, no info."""
  dr_mass_scale: tuple[float, float] | None = None
  """Domain randomisation: per episode, each body's mass and inertia (cart, each link) times a
  factor drawn log-uniform in this range. None: the MJCF's."""
  dr_damping_scale: tuple[float, float] | None = None
  """Domain randomisation: per episode, each joint's damping times a factor drawn log-uniform in
  this range. None: the MJCF's."""
  dr_gain_scale: tuple[float, float] | None = None
  """Domain randomisation: per episode, the motor's gain (N per unit ctrl) times a factor drawn
  log-uniform in this range. None: the MJCF's."""
  dr_latency: bool = False
  """Domain randomisation: per episode, the action latency drawn uniform in {0, ..., max_latency_steps}."""
  dr_push_force_n: float | None = None
  """Domain randomisation: per episode, one horizontal push on link 1's centre of mass, force
  uniform in ±this, N, for ``DR_PUSH_SECONDS`` at a uniform time of the episode. None: no push."""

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
    for name in ("end_at_rail", "observe_angles", "perturbed", "dr_latency"):
      if not isinstance(getattr(self, name), bool):
        raise ValueError(f"{name}={getattr(self, name)!r}: expected True or False")
    self._validate_perturbations(fam)
    return self

  def _validate_perturbations(self, fam: str) -> None:
    for name in ("observed_states", "max_latency_steps", "action_latency_steps", "observed_actions"):
      v = getattr(self, name)
      if not (isinstance(v, int) and not isinstance(v, bool) and v >= 0):
        raise ValueError(f"{name}={v!r}: expected an integer >= 0")
      if name in ("action_latency_steps", "observed_actions") and v > self.max_latency_steps:
        raise ValueError(f"{name}={v}: expected <= max_latency_steps={self.max_latency_steps} (the queue's length)")
    if self.dr_latency and self.max_latency_steps == 0:
      raise ValueError("dr_latency: needs max_latency_steps >= 1 (the longest latency drawn)")
    if self.obs_noise_std is not None:
      n = 2 * _N_JOINTS[fam]
      v = tuple(self.obs_noise_std)
      if len(v) != n or any(not (isinstance(x, (int, float)) and x >= 0) for x in v):
        raise ValueError(f"obs_noise_std={self.obs_noise_std!r}: expected {n} numbers >= 0 (one per state channel)")
    for name in ("dr_mass_scale", "dr_damping_scale", "dr_gain_scale"):
      v = getattr(self, name)
      if v is None:
        continue
      if not (len(v) == 2 and all(isinstance(x, (int, float)) for x in v) and 0 < v[0] <= v[1]):
        raise ValueError(f"{name}={v!r}: expected (low, high) with 0 < low <= high")
    if not (isinstance(self.action_rate_cost, (int, float)) and self.action_rate_cost >= 0):
      raise ValueError(f"action_rate_cost={self.action_rate_cost!r}: expected a number >= 0")
    if self.dr_push_force_n is not None and not (
      isinstance(self.dr_push_force_n, (int, float)) and self.dr_push_force_n >= 0
    ):
      raise ValueError(f"dr_push_force_n={self.dr_push_force_n!r}: expected a number >= 0 or None")

  def randomised(self) -> bool:
    """Whether any dr_* field draws a plant per episode."""
    dr = (self.dr_mass_scale, self.dr_damping_scale, self.dr_gain_scale, self.dr_push_force_n)
    return self.dr_latency or any(v is not None for v in dr)

  def has_perturbations(self) -> bool:
    """Whether the state carries a :class:`Perturbation` (see ``perturbed``)."""
    return (
      self.perturbed
      or self.randomised()
      or self.max_latency_steps > 0
      or self.observed_states > 0
      or self.obs_noise_std is not None
      or self.action_rate_cost > 0
    )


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
# Duration of the push ``dr_push_force_n`` draws, seconds.
DR_PUSH_SECONDS = 0.1


@struct.dataclass
class Perturbation:
  """One episode's plant, relative to the MJCF: what ``reset`` draws (dr_* fields) or
  ``reset_to`` is given, held in ``State.info["perturbation"]`` for the episode.

  Shapes are per episode (a batch adds a leading axis). ``nbody`` counts MuJoCo's world body
  (index 0, never scaled), ``nv`` the joints.
  """

  mass_scale: jax.Array
  """``(nbody,)`` factors on each body's mass and inertia (a density change: the shape stays)."""
  damping_scale: jax.Array
  """``(nv,)`` factors on each joint's damping."""
  gain_scale: jax.Array
  """``()`` factor on the motor's gain (force per unit ctrl; the ctrl range stays)."""
  latency_steps: jax.Array
  """``()`` int32: the motor applies the action decided this many control steps earlier."""
  obs_noise_scale: jax.Array
  """``()`` factor on the config's ``obs_noise_std`` (0: no noise)."""
  push_force_n: jax.Array
  """``()`` horizontal force on link 1's centre of mass, N (world x; 0: no push)."""
  push_start_s: jax.Array
  """``()`` episode time the push starts, s: it acts over every control step starting in
  ``[push_start_s, push_start_s + push_seconds)``."""
  push_seconds: jax.Array
  """``()`` duration of the push, s."""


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
    # This process's first device: MJX's default, jax.devices()[0], belongs to process 0 when
    # several processes share a run (JAX's multi-process runtime), and is not addressable here.
    device = jax.local_devices()[0]
    self.mjx_model = mjx.put_model(self.mj_model, device=device)
    self._data0 = mjx.make_data(self.mjx_model, device=device)
    self._reward_fn = _REWARDS[self.family][config.reward]
    self._init = config.init_spec()
    self.n_joints = self.mj_model.nq
    lo, hi = self.mj_model.actuator_ctrlrange[0]
    self._ctrl_mid, self._ctrl_half = float(lo + hi) / 2, float(hi - lo) / 2
    self.geometry = geo.PoleGeometry.from_model(self.mj_model)
    """The links as the MJCF defines them (lengths, mass, inertia, gravity, hinge height)."""
    self._goal_tip = rw.GOAL_TIP_HEIGHT_M.get((self.family, config.reward))
    self.perturbable = config.has_perturbations()
    """Whether the state carries a :class:`Perturbation` (``CartPoleConfig.perturbed``)."""
    self.push_body = int(self.mj_model.jnt_bodyid[1])
    """MuJoCo body id of link 1, where a push acts."""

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

  # ---- perturbations: one home for what each one changes, in MJX and in native MuJoCo ----
  def nominal_perturbation(self) -> Perturbation:
    """The MJCF's plant with the config's nominal latency and its sensor noise (if any), no push."""
    m = self.mj_model
    f = lambda v: jnp.asarray(v, jnp.float32)
    return Perturbation(
      mass_scale=jnp.ones((m.nbody,), jnp.float32),
      damping_scale=jnp.ones((m.nv,), jnp.float32),
      gain_scale=f(1.0),
      latency_steps=jnp.int32(self.config.action_latency_steps),
      obs_noise_scale=f(1.0),
      push_force_n=f(0.0),
      push_start_s=f(0.0),
      push_seconds=f(0.0),
    )

  def draw_perturbation(self, key: jax.Array) -> Perturbation:
    """One episode's plant as the dr_* fields draw it (the nominal one where a field is None).

    Every draw comes from one vector of uniforms (one random-bits call: drawn at every step, see
    ``reset_to``, so its cost is in the training loop)."""
    c, p = self.config, self.nominal_perturbation()
    nb, nv = p.mass_scale.shape[0], p.damping_scale.shape[0]
    u = jax.random.uniform(key, (nb - 1 + nv + 4,), jnp.float32)
    um, ud, ug, ul, uf, ut = jnp.split(u, np.cumsum([nb - 1, nv, 1, 1, 1]))

    def log_uniform(v, lo_hi):
      lo, hi = (float(x) for x in lo_hi)
      return jnp.exp(np.log(lo) + (np.log(hi) - np.log(lo)) * v)

    rep = {}
    if c.dr_mass_scale is not None:
      rep["mass_scale"] = jnp.concatenate([jnp.ones((1,)), log_uniform(um, c.dr_mass_scale)])
    if c.dr_damping_scale is not None:
      rep["damping_scale"] = log_uniform(ud, c.dr_damping_scale)
    if c.dr_gain_scale is not None:
      rep["gain_scale"] = log_uniform(ug[0], c.dr_gain_scale)
    if c.dr_latency:
      k = c.max_latency_steps + 1
      rep["latency_steps"] = jnp.minimum(jnp.floor(ul[0] * k), k - 1).astype(jnp.int32)
    if c.dr_push_force_n is not None:
      f = float(c.dr_push_force_n)
      rep["push_force_n"] = f * (2.0 * uf[0] - 1.0)
      rep["push_start_s"] = (c.episode_seconds - DR_PUSH_SECONDS) * ut[0]
      rep["push_seconds"] = jnp.float32(DR_PUSH_SECONDS)
    return p.replace(**rep)

  def perturbed_model(self, p: Perturbation):
    """The MJX model of the plant ``p`` (traced: one program for every plant)."""
    m = self.mjx_model
    return m.replace(
      body_mass=m.body_mass * p.mass_scale,
      body_inertia=m.body_inertia * p.mass_scale[:, None],
      dof_damping=m.dof_damping * p.damping_scale,
      actuator_gainprm=m.actuator_gainprm.at[:, 0].multiply(p.gain_scale),
    )

  def perturbed_mj_model(self, p: Perturbation) -> mujoco.MjModel:
    """A native MuJoCo copy of the model with the plant ``p`` (NumPy fields of one episode)."""
    m = copy.copy(self.mj_model)  # a full copy (mj_copyModel)
    scale = np.asarray(p.mass_scale, np.float64)
    m.body_mass[:] = m.body_mass * scale
    m.body_inertia[:] = m.body_inertia * scale[:, None]
    m.dof_damping[:] = m.dof_damping * np.asarray(p.damping_scale, np.float64)
    m.actuator_gainprm[:, 0] = m.actuator_gainprm[:, 0] * float(p.gain_scale)
    mujoco.mj_setConst(m, mujoco.MjData(m))  # subtree masses and the other derived constants
    return m

  def push_force(self, p: Perturbation, time_s):
    """The push's force on link 1 during the physics step starting at episode time ``time_s``, N
    (on over the physics steps that start in ``[push_start_s, push_start_s + push_seconds)``)."""
    xp = np if isinstance(time_s, (float, np.floating, np.ndarray)) else jnp
    half = 0.5 * self.config.physics_dt_s  # float32 time drifts; steps are this far apart
    on = (time_s >= p.push_start_s - half) & (time_s < p.push_start_s + p.push_seconds - half)
    return xp.where(on, p.push_force_n, 0.0)

  def applied_action(self, action, queue, latency_steps):
    """``(motor action, queue after)`` of the decided ``action (act,)`` and the queue ``(K, act)``
    (newest first): the motor applies the action decided ``latency_steps`` steps ago."""
    xp = np if isinstance(action, np.ndarray) else jnp
    hist = xp.concatenate([action[None], queue], axis=0)
    return hist[latency_steps], hist[: queue.shape[0]]

  def sensed(self, qpos, qvel):
    """The sensed part of the observation of one state ``qpos, qvel (nq,)`` (NumPy or JAX): the
    class doc's vector, without the actions and past readings that ``observation`` appends."""
    xp = np if isinstance(qpos, np.ndarray) else jnp
    th = geo.wrap_angle(qpos[1:])
    parts = [qpos[:1], qvel[:1]]
    for i in range(th.shape[0]):
      if self.config.observe_angles:
        parts.append(th[i : i + 1])
      parts.append(qvel[1 + i : 2 + i])
    parts += [xp.stack([xp.sin(t), xp.cos(t)]) for t in th]
    if self.family == "double":
      parts.append(self.tip_height(qpos)[None])
    return xp.concatenate(parts)

  @property
  def sensed_size(self) -> int:
    """Length of :meth:`sensed` (the observation without actions and past readings)."""
    nq = self.n_joints
    return int(self.sensed(np.zeros(nq), np.zeros(nq)).shape[0])

  def observation(self, qpos, qvel, queue=None, history=None):
    """The observation of one state ``qpos, qvel (nq,)`` (NumPy or JAX): :meth:`sensed`, then with
    ``observed_actions`` the newest that many actions of ``queue (K, act)``, then with
    ``observed_states`` the past readings ``history (observed_states, sensed_size)``, newest first
    (None: a start, every row the start's own reading; later ones: :meth:`history_after`)."""
    xp = np if isinstance(qpos, np.ndarray) else jnp
    base = self.sensed(qpos, qvel)
    parts = [base]
    n = self.config.observed_actions
    if n:
      parts.append(queue[:n].reshape(-1).astype(base.dtype))
    h = self.config.observed_states
    if h:
      if history is None:
        history = xp.broadcast_to(base[None], (h, base.shape[0]))
      parts.append(history.reshape(-1).astype(base.dtype))
    return xp.concatenate(parts)

  def history_after(self, obs):
    """The past readings ``(observed_states, sensed_size)`` of the observation after ``obs
    (observation_size,)`` (NumPy or JAX): ``obs``'s sensed part, then its own past readings but the
    oldest."""
    xp = np if isinstance(obs, np.ndarray) else jnp
    h, nb = self.config.observed_states, self.sensed_size
    past = obs[nb + self.config.observed_actions :].reshape(h, nb)
    return xp.concatenate([obs[None, :nb], past[:-1]], axis=0)

  def transition(self, qpos, qvel, ctrl, time_s):
    """``(reward, done)`` of arriving at ``qpos, qvel`` with the motor action ``ctrl (act,)`` at
    episode time ``time_s`` (as ``step`` scores it; jittable)."""
    reward, done, _ = self._evaluate(qpos, qvel, ctrl, jnp.bool_(False), time_s)
    return reward, done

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
    return self.observation(qpos, qvel)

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
    """A start drawn from the config's initial-state distribution (and, with dr_* fields, a plant)."""
    n = self.n_joints
    if not self.perturbable:
      x0 = self.sample_start(rng)
      return self.reset_to(x0[:n], x0[n:])
    k_start, k_plant = jax.random.split(rng)
    x0 = self.sample_start(k_start)
    return self.reset_to(x0[:n], x0[n:], key=k_plant, redraw=True)

  def reset_to(
    self, qpos: jax.Array, qvel: jax.Array, perturbation: Perturbation | None = None, key=None, redraw: bool = False
  ) -> State:
    """A start at a given state: qpos = (x, θ1[, θ2]), qvel likewise (SI units).

    Where the env is :attr:`perturbable`, the episode runs the plant ``perturbation`` (default:
    :meth:`nominal_perturbation`) with sensor noise from ``key`` (default: key 0). ``redraw``
    (what ``reset`` passes, with ``perturbation`` None): the plant is drawn from the dr_* fields,
    and again at the first step of every later episode, since Brax's auto-reset restores only the
    first state's ``data`` and ``obs`` (the first episode's draw is the same at both).
    """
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
    if not self.perturbable:
      return State(data, self._obs(data.qpos, data.qvel), zero, zero, metrics, {})
    if self.config.action_rate_cost:
      metrics["reward/action_rate"] = zero
    key = jax.random.PRNGKey(0) if key is None else key
    k_episode, k_rng, k_noise = jax.random.split(key, 3)
    if perturbation is None:
      drawn = redraw and self.config.randomised()
      perturbation = self.draw_perturbation(k_episode) if drawn else self.nominal_perturbation()
    info = {
      "perturbation": perturbation,
      "action_queue": jnp.zeros((self.config.max_latency_steps, self.action_size), jnp.float32),
      "last_action": jnp.zeros((self.action_size,), jnp.float32),
      "rng": k_rng,
      "episode_key": k_episode,
      "redraw": jnp.bool_(redraw),
    }
    obs = self._noisy_obs(data.qpos, data.qvel, info["action_queue"], info["perturbation"], k_noise)
    return State(data, obs, zero, zero, metrics, info)

  def _noisy_obs(self, qpos, qvel, queue, p: Perturbation, key, history=None):
    std = self.config.obs_noise_std
    if std is not None:
      n = self.n_joints
      e = jnp.asarray(std, jnp.float32) * p.obs_noise_scale * jax.random.normal(key, (2 * n,), jnp.float32)
      qpos, qvel = qpos + e[:n], qvel + e[n:]
    return self.observation(qpos, qvel, queue, history)

  def step(self, state: State, action: jax.Array) -> State:
    action = jnp.asarray(action)
    if action.shape != (self.action_size,):
      raise ValueError(
        f"action has shape {action.shape}; expected ({self.action_size},) per env (vmap the env for a batch)"
      )
    bad_action = ~jnp.all(jnp.isfinite(action))
    a = jnp.where(bad_action, 0.0, jnp.clip(action, -1.0, 1.0))
    if self.perturbable:
      return self._step_perturbed(state, a, bad_action)
    data = state.data.replace(ctrl=self._ctrl_mid + self._ctrl_half * a)
    data = self._physics(self.mjx_model, data)
    return self._finish(state, data, a, bad_action, lambda q, v: self._obs(q, v), {})

  def _step_perturbed(self, state: State, a, bad_action) -> State:
    info = state.info
    p, queue = info["perturbation"], info["action_queue"]
    rng, k_next, k_noise = jax.random.split(info["rng"], 3)
    first = state.data.time == 0.0  # an episode's first step (reset_to and Brax's auto-reset start at 0)
    episode_key = info["episode_key"]
    if self.config.randomised():
      fresh = first & info["redraw"]
      p = jax.tree.map(lambda new, old: jnp.where(fresh, new, old), self.draw_perturbation(episode_key), p)
      episode_key = jnp.where(fresh, k_next, episode_key)
    queue = jnp.where(first, 0.0, queue)
    motor = a
    if self.config.max_latency_steps:
      motor, queue = self.applied_action(a, queue, p.latency_steps)
    data = state.data.replace(ctrl=self._ctrl_mid + self._ctrl_half * motor)
    data = self._physics(self.perturbed_model(p), data, p)
    new_info = {
      **info,
      "perturbation": p,
      "action_queue": queue,
      "last_action": a,
      "rng": rng,
      "episode_key": episode_key,
    }
    # The past readings ride in the observation (Brax's auto-reset restores the first one's).
    history = self.history_after(state.obs) if self.config.observed_states else None
    obs_fn = lambda q, v: self._noisy_obs(q, v, queue, p, k_noise, history)
    out = self._finish(state, data, motor, bad_action, obs_fn, new_info)
    if not self.config.action_rate_cost:
      return out
    prev = jnp.where(first, 0.0, info["last_action"])
    penalty = -self.config.action_rate_cost * jnp.sum((a - prev) ** 2)
    penalty = jnp.where(out.metrics["end/nan"] > 0, 0.0, penalty)
    metrics = {**out.metrics, "reward/action_rate": penalty}
    return out.replace(reward=out.reward + penalty, metrics=metrics)

  def _physics(self, model, data, p: Perturbation | None = None):
    def substep(d, _):
      if p is not None:
        xfrc = jnp.zeros_like(d.xfrc_applied).at[self.push_body, 0].set(self.push_force(p, d.time))
        d = d.replace(xfrc_applied=xfrc)
      return mjx.step(model, d), None

    data, _ = jax.lax.scan(substep, data, None, length=self.config.n_substeps)
    return data

  def _finish(self, state: State, data, a, bad_action, obs_fn, info) -> State:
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
    out = state.replace(data=data, obs=obs_fn(qpos, qvel), reward=reward, done=done, metrics=metrics)
    return out.replace(info=info) if info else out
