"""Train a policy with DQN over discretised forces: ``python -m train.dqn --env cartpole_balance``.

The report (§2.3.1) applied DQN to the cart-pole by discretising the
continuous force and saw the control "exhibit noticeable oscillations"
while stabilising; this is that setting, made measurable: the action
[-1, 1] is cut into ``num_bins`` evenly spaced values (``num_bins`` odd
keeps 0 N among them), a Q network outputs one value per bin, and the
greedy policy plays the bin of highest Q (``bench/algorithms.py`` reports
the resulting action jitter beside the continuous-action algorithms).

Learning: double DQN targets (``double``; online argmax, target evaluation)
``r + γ (1 - done) Q'(s', argmax_a Q(s', a))``, Huber loss, a target network
copied every ``target_update_period`` gradient steps, ε-greedy exploration
decaying linearly from ``epsilon_start`` to ``epsilon_end`` over the first
``epsilon_decay_fraction`` of ``num_timesteps``; uniform-random prefill.

Brax has no DQN, so it is written here on Brax's pieces; the replay loop,
run folder and evaluation are shared with :mod:`train.ddpg`
(:mod:`train._offpolicy`, which says why).

Checkpoint: ``(normaliser, q)``. Resume restores both (target = restored
Q); the optimiser state, replay buffer and ε schedule position (taken from
the env-step counter, which is kept) restart or continue accordingly.
"""

from __future__ import annotations

import dataclasses
import sys

from train import _offpolicy as op
from train import common
from train import defaults as per_env


@dataclasses.dataclass(frozen=True)
class DQNConfig(op.OffPolicyConfig):
  """DQN run. Every field is a CLI flag (``--num-bins`` ...)."""

  num_bins: int = dataclasses.field(
    default=11,
    metadata={"help": "discrete force values, evenly spaced over the action range [-1, 1] (>= 2; odd keeps 0)"},
  )
  double: bool = dataclasses.field(
    default=True, metadata={"help": "double-DQN target (online network picks, target network evaluates)"}
  )
  target_update_period: int = dataclasses.field(
    default=500, metadata={"help": "gradient steps between copies of the online Q into the target Q"}
  )
  epsilon_start: float = dataclasses.field(
    default=1.0, metadata={"help": "ε-greedy exploration rate at the start, [0, 1]"}
  )
  epsilon_end: float = dataclasses.field(default=0.05, metadata={"help": "ε after the decay, [0, 1]"})
  epsilon_decay_fraction: float = dataclasses.field(
    default=0.3, metadata={"help": "share of num_timesteps over which ε decays linearly, (0, 1]"}
  )
  max_grad_norm: float = dataclasses.field(default=10.0, metadata={"help": "global gradient-norm clip (> 0)"})

  def validate(self) -> DQNConfig:
    self.validate_offpolicy()
    c = self
    if not (isinstance(c.num_bins, int) and c.num_bins >= 2):
      raise ValueError(f"num_bins={c.num_bins!r}: expected an integer >= 2")
    if not (isinstance(c.target_update_period, int) and c.target_update_period >= 1):
      raise ValueError(f"target_update_period={c.target_update_period!r}: expected an integer >= 1")
    for k in ("epsilon_start", "epsilon_end"):
      if not 0 <= getattr(c, k) <= 1:
        raise ValueError(f"{k}={getattr(c, k)}: expected in [0, 1]")
    if not 0 < c.epsilon_decay_fraction <= 1:
      raise ValueError(f"epsilon_decay_fraction={c.epsilon_decay_fraction}: expected in (0, 1]")
    if not c.max_grad_norm > 0:
      raise ValueError(f"max_grad_norm={c.max_grad_norm}: expected > 0")
    return self


CONFIG_CLS = DQNConfig


def defaults_for(env: str) -> DQNConfig:
  return dataclasses.replace(DQNConfig(env=env), **getattr(per_env, "DQN", {}).get(env, {}))


def bins(num_bins: int):
  """The discrete actions, shape ``(num_bins,)``, evenly spaced over [-1, 1]."""
  import jax.numpy as jnp

  return jnp.linspace(-1.0, 1.0, num_bins)


def make_policy(cfg, obs_size: int, act_size: int, params, deterministic: bool = True):
  """Greedy ``policy(obs, key) -> (force bin of max Q, {})`` (deterministic either way)."""
  del obs_size, deterministic
  import jax.numpy as jnp

  if act_size != 1:
    raise ValueError(f"DQN discretises one force; the env has action_size={act_size}")
  net = op.mlp(cfg.hidden, cfg.num_bins)
  norm_fn = op.normalize_fn(cfg)
  values = bins(cfg.num_bins)
  norm, q_params = params[0], params[1]

  def policy(obs, key):
    del key
    idx = jnp.argmax(net.apply(q_params, norm_fn(obs, norm)), axis=-1)
    return values[idx][..., None], {}

  return policy


def epsilon(cfg, env_step):
  """ε-greedy rate at ``env_step`` (linear decay, then flat)."""
  import jax.numpy as jnp

  frac = jnp.clip(env_step / (cfg.epsilon_decay_fraction * cfg.num_timesteps), 0.0, 1.0)
  return cfg.epsilon_start + frac * (cfg.epsilon_end - cfg.epsilon_start)


def make_agent(cfg) -> op.Agent:
  import jax
  import jax.numpy as jnp
  import optax

  norm_fn = op.normalize_fn(cfg)
  net = op.mlp(cfg.hidden, cfg.num_bins)
  values = bins(cfg.num_bins)
  tx = optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), optax.adam(cfg.learning_rate))
  state = {}

  def init(key, obs_size, act_size):
    if act_size != 1:
      raise ValueError(f"DQN discretises one force; the env has action_size={act_size}")
    state["act_size"] = act_size
    p = net.init(key, jnp.zeros((1, obs_size)))
    return dict(q=p, q_t=p, opt=tx.init(p), n=jnp.int32(0))

  def explore(lrn, norm, obs, key, env_step, uniform):
    k1, k2 = jax.random.split(key)
    rand = jax.random.randint(k1, (obs.shape[0],), 0, cfg.num_bins)
    if uniform:
      idx = rand
    else:
      greedy = jnp.argmax(net.apply(lrn["q"], norm_fn(obs, norm)), axis=-1)
      eps = epsilon(cfg, env_step)
      idx = jnp.where(jax.random.uniform(k2, (obs.shape[0],)) < eps, rand, greedy)
    # the env gets the force; the buffer keeps the bin index (as a float)
    return values[idx][:, None], idx.astype(jnp.float32)[:, None]

  def update(lrn, norm, b, key):
    del key
    o, o2 = norm_fn(b.observation, norm), norm_fn(b.next_observation, norm)
    idx = b.action[:, 0].astype(jnp.int32)
    q2_t = net.apply(lrn["q_t"], o2)
    if cfg.double:
      a2 = jnp.argmax(net.apply(lrn["q"], o2), axis=-1)
    else:
      a2 = jnp.argmax(q2_t, axis=-1)
    q2 = jnp.take_along_axis(q2_t, a2[:, None], axis=-1)[:, 0]
    y = jax.lax.stop_gradient(cfg.reward_scaling * b.reward + cfg.discounting * b.discount * q2)
    keep = 1.0 - b.extras["truncation"]

    def loss(p):
      qa = jnp.take_along_axis(net.apply(p, o), idx[:, None], axis=-1)[:, 0]
      return jnp.sum(optax.huber_loss(qa, y) * keep) / jnp.maximum(jnp.sum(keep), 1.0)

    l, g = jax.value_and_grad(loss)(lrn["q"])
    u, opt_state = tx.update(g, lrn["opt"], lrn["q"])
    p = optax.apply_updates(lrn["q"], u)
    n = lrn["n"] + 1
    copy = (n % cfg.target_update_period) == 0
    q_t = jax.tree.map(lambda t, o_: jnp.where(copy, o_, t), lrn["q_t"], p)
    return dict(q=p, q_t=q_t, opt=opt_state, n=n), {"q_loss": l}

  def export(lrn, norm):
    return (norm, lrn["q"])

  def load(lrn, params):
    return {**lrn, "q": params[1], "q_t": params[1]}

  def policy(params, deterministic):
    return make_policy(cfg, None, state["act_size"], params, deterministic)

  return op.Agent(init, explore, update, export, load, policy)


def train_dqn(cfg: DQNConfig, quiet: bool = False):
  """Run DQN per ``cfg``; returns a TrainResult (run_dir, eval, params)."""
  return op.train("dqn", cfg, make_agent, quiet=quiet)


def main(argv=None) -> int:
  cfg = common.parse_cli(
    DQNConfig, defaults_for, argv, prog="python -m train.dqn", description=__doc__.split("\n\n")[0]
  )
  train_dqn(cfg)
  return 0


if __name__ == "__main__":
  sys.exit(main())
