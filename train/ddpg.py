"""Train a policy with DDPG: ``python -m train.ddpg --env cartpole_swingup``.

Deep Deterministic Policy Gradient (Lillicrap et al. 2016), one of the
report's algorithms (§2.3.1; it used DDPG for the throw / swing-up phase):
a deterministic actor ``μ(s) = tanh(MLP(s))``, a critic ``Q(s, a)``, both
with Polyak-averaged target networks; the critic regresses on
``r + γ (1 - done) Q'(s', μ'(s'))`` and the actor climbs ``Q(s, μ(s))``.
Exploration: Gaussian noise of ``exploration_std`` on the action, clipped to
[-1, 1]; the replay buffer is prefilled with uniform random actions.

Brax has no DDPG, so it is written here on Brax's pieces (replay buffer,
normaliser, MLP, evaluator); the replay loop, run folder and evaluation are
shared with :mod:`train.dqn` (:mod:`train._offpolicy`, which says why).

Checkpoint: ``(normaliser, actor, critic)``; the deterministic policy is the
actor. Resume restores all three (targets = restored networks); optimiser
states and the replay buffer restart.
"""

from __future__ import annotations

import dataclasses
import sys

from train import _offpolicy as op
from train import common
from train import defaults as per_env


@dataclasses.dataclass(frozen=True)
class DDPGConfig(op.OffPolicyConfig):
  """DDPG run. Every field is a CLI flag (``--exploration-std`` ...)."""

  tau: float = dataclasses.field(
    default=0.005, metadata={"help": "target-network Polyak rate per gradient step (0, 1]"}
  )
  exploration_std: float = dataclasses.field(
    default=0.2, metadata={"help": "std of the Gaussian action noise while collecting, in action units ([-1, 1])"}
  )
  actor_learning_rate: float = dataclasses.field(
    default=3e-4, metadata={"help": "Adam learning rate of the actor (learning_rate is the critic's)"}
  )
  max_grad_norm: float = dataclasses.field(
    default=10.0, metadata={"help": "global gradient-norm clip of both networks (> 0)"}
  )

  def validate(self) -> DDPGConfig:
    self.validate_offpolicy()
    if not 0 < self.tau <= 1:
      raise ValueError(f"tau={self.tau}: expected in (0, 1]")
    if not self.exploration_std >= 0:
      raise ValueError(f"exploration_std={self.exploration_std}: expected >= 0")
    if not self.actor_learning_rate > 0:
      raise ValueError(f"actor_learning_rate={self.actor_learning_rate}: expected > 0")
    if not self.max_grad_norm > 0:
      raise ValueError(f"max_grad_norm={self.max_grad_norm}: expected > 0")
    return self


CONFIG_CLS = DDPGConfig


def defaults_for(env: str) -> DDPGConfig:
  return dataclasses.replace(DDPGConfig(env=env), **getattr(per_env, "DDPG", {}).get(env, {}))


def _nets(cfg, act_size: int):
  return op.mlp(cfg.hidden, act_size), op.mlp(cfg.hidden, 1)


def make_policy(cfg, obs_size: int, act_size: int, params, deterministic: bool = True):
  """``policy(obs, key) -> (μ(obs), {})``; DDPG's policy is deterministic either way."""
  del obs_size, deterministic
  import jax.numpy as jnp

  actor, _ = _nets(cfg, act_size)
  norm_fn = op.normalize_fn(cfg)
  norm, actor_params = params[0], params[1]

  def policy(obs, key):
    del key
    return jnp.tanh(actor.apply(actor_params, norm_fn(obs, norm))), {}

  return policy


def make_agent(cfg) -> op.Agent:
  import jax
  import jax.numpy as jnp
  import optax

  norm_fn = op.normalize_fn(cfg)
  state = {}

  def opt(lr):
    return optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), optax.adam(lr))

  a_opt, q_opt = opt(cfg.actor_learning_rate), opt(cfg.learning_rate)

  def init(key, obs_size, act_size):
    actor, critic = _nets(cfg, act_size)
    state.update(actor=actor, critic=critic, act_size=act_size)
    ka, kq = jax.random.split(key)
    ap = actor.init(ka, jnp.zeros((1, obs_size)))
    qp = critic.init(kq, jnp.zeros((1, obs_size + act_size)))
    return dict(actor=ap, critic=qp, actor_t=ap, critic_t=qp, actor_opt=a_opt.init(ap), critic_opt=q_opt.init(qp))

  def mu(ap, o):
    return jnp.tanh(state["actor"].apply(ap, o))

  def q(qp, o, a):
    return state["critic"].apply(qp, jnp.concatenate([o, a], axis=-1))[..., 0]

  def explore(lrn, norm, obs, key, env_step, uniform):
    del env_step
    if uniform:
      a = jax.random.uniform(key, (obs.shape[0], state["act_size"]), minval=-1.0, maxval=1.0)
    else:
      a = mu(lrn["actor"], norm_fn(obs, norm))
      a = jnp.clip(a + cfg.exploration_std * jax.random.normal(key, a.shape), -1.0, 1.0)
    return a, a

  def update(lrn, norm, b, key):
    del key
    o, o2 = norm_fn(b.observation, norm), norm_fn(b.next_observation, norm)
    y = cfg.reward_scaling * b.reward + cfg.discounting * b.discount * q(lrn["critic_t"], o2, mu(lrn["actor_t"], o2))
    y = jax.lax.stop_gradient(y)
    keep = 1.0 - b.extras["truncation"]

    def critic_loss(qp):
      err = (q(qp, o, b.action) - y) * keep
      return 0.5 * jnp.mean(err**2)

    def actor_loss(ap):
      return -jnp.mean(q(lrn["critic"], o, mu(ap, o)))

    lq, gq = jax.value_and_grad(critic_loss)(lrn["critic"])
    uq, q_state = q_opt.update(gq, lrn["critic_opt"], lrn["critic"])
    qp = optax.apply_updates(lrn["critic"], uq)
    la, ga = jax.value_and_grad(actor_loss)(lrn["actor"])
    ua, a_state = a_opt.update(ga, lrn["actor_opt"], lrn["actor"])
    ap = optax.apply_updates(lrn["actor"], ua)
    new = dict(
      actor=ap,
      critic=qp,
      actor_opt=a_state,
      critic_opt=q_state,
      actor_t=op.polyak(lrn["actor_t"], ap, cfg.tau),
      critic_t=op.polyak(lrn["critic_t"], qp, cfg.tau),
    )
    return new, {"critic_loss": lq, "actor_loss": la}

  def export(lrn, norm):
    return (norm, lrn["actor"], lrn["critic"])

  def load(lrn, params):
    return {**lrn, "actor": params[1], "critic": params[2], "actor_t": params[1], "critic_t": params[2]}

  def policy(params, deterministic):
    return make_policy(cfg, None, state["act_size"], params, deterministic)

  return op.Agent(init, explore, update, export, load, policy)


def train_ddpg(cfg: DDPGConfig, quiet: bool = False):
  """Run DDPG per ``cfg``; returns a TrainResult (run_dir, eval, params)."""
  return op.train("ddpg", cfg, make_agent, quiet=quiet)


def main(argv=None) -> int:
  cfg = common.parse_cli(
    DDPGConfig, defaults_for, argv, prog="python -m train.ddpg", description=__doc__.split("\n\n")[0]
  )
  train_ddpg(cfg)
  return 0


if __name__ == "__main__":
  sys.exit(main())
