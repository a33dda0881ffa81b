"""The replay-buffer training loop shared by :mod:`train.dqn` and :mod:`train.ddpg`.

Why written here and not taken from a library: Brax ships PPO, SAC, APG,
ARS, ES and BC but no DQN or DDPG; rlax / flashbax are not installed and
would bring only the losses or the buffer, which Brax already has
(``replay_buffers.UniformSamplingQueue``, ``acting.Evaluator``,
``running_statistics``, ``networks.MLP``). So the two algorithms are written
on those pieces and on the same vmapped env (``mjx_envs.wrap_for_training``),
run folder and evaluation (:class:`train.common.Run`) as PPO / SAC.

Structure (brax / purejaxrl style): the impure outer loop (periodic
evaluation, checkpoint, progress) lives in :func:`train`; between two
evaluations a single jitted ``lax.scan`` runs ``iters`` iterations of
"step every env once, insert the batch into the replay buffer, draw
``grad_updates_per_step`` batches, update". An algorithm is an
:class:`Agent`: pure functions of its ``learner`` pytree (networks, target
networks, optimiser states, counters).

Time-outs are not terminations: the time-limit wrapper marks them
``truncation``; their transitions are masked out of the TD loss (as Brax's
SAC does), terminations bootstrap with 0.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any, NamedTuple

import mjx_envs
from train import common, run_config


@dataclasses.dataclass(frozen=True)
class OffPolicyConfig(run_config.ReplayConfig):
  """Fields shared by the replay-buffer algorithms of this loop. Every field is a CLI flag."""

  resume: str | None = run_config.default("resume", None, note="networks restored; optimiser and replay buffer restart")
  min_replay_size: int = run_config.default("min_replay_size", 8192, note="with random actions")
  max_replay_size: int | None = run_config.default(
    "max_replay_size", None, note="None: num_timesteps, at most 1,000,000"
  )

  def validate_offpolicy(self) -> None:
    self.validate_replay()
    c = self
    if c.max_replay_size is not None and not c.max_replay_size >= max(c.batch_size, c.min_replay_size, c.num_envs):
      raise ValueError(
        f"max_replay_size={c.max_replay_size}: expected >= batch_size, min_replay_size "
        f"and num_envs ({max(c.batch_size, c.min_replay_size, c.num_envs)})"
      )

  def replay_capacity(self) -> int:
    if self.max_replay_size is not None:
      return int(self.max_replay_size)
    return int(max(min(self.num_timesteps, 1_000_000), self.batch_size, self.min_replay_size, self.num_envs))


class Agent(NamedTuple):
  """One replay-buffer algorithm as pure functions (all jittable).

  ``init(key, obs_size, act_size) -> learner``;
  ``explore(learner, norm, obs (B, O), key, env_step, uniform) -> (env action (B, A),
  stored action (B, A))``, ``uniform`` (a Python bool) for the random prefill;
  ``update(learner, norm, batch (Transition, leading dim batch_size), key) -> (learner, metrics)``;
  ``export(learner, norm) -> params`` (the checkpointed tuple, normaliser first);
  ``load(learner, params) -> learner`` (resume: networks and targets from params);
  ``policy(params, deterministic) -> policy(obs, key) -> (action, extras)``.
  """

  init: Callable
  explore: Callable
  update: Callable
  export: Callable
  load: Callable
  policy: Callable


def normalize_fn(cfg):
  from brax.training.acme import running_statistics

  if cfg.normalize_observations:
    return running_statistics.normalize
  return lambda obs, norm: obs


def mlp(hidden, out: int):
  from brax.training import networks
  from flax import linen

  return networks.MLP(layer_sizes=list(hidden) + [out], activation=linen.relu)


def polyak(target, online, tau: float):
  import jax

  return jax.tree.map(lambda t, o: (1.0 - tau) * t + tau * o, target, online)


def iteration_plan(steps_left: int, num_evals: int, num_envs: int, prefill: int) -> tuple[int, int]:
  """(prefill iterations, training iterations per evaluation interval).

  Env steps come in whole iterations of ``num_envs``; the prefill is counted
  as env steps (as in Brax's SAC) and the rest is split evenly over the
  ``num_evals - 1`` intervals, rounded up.
  """
  pre_iters = math.ceil(prefill / num_envs) if prefill else 0
  rest = max(0, steps_left - pre_iters * num_envs)
  per = max(1, math.ceil(rest / num_envs / max(1, num_evals - 1)))
  return pre_iters, per


def train(algo: str, cfg, make_agent: Callable[[Any], Agent], quiet: bool = False):
  """Run the agent ``make_agent(config)`` per ``cfg`` in a :class:`common.Run` folder; returns its
  TrainResult. The agent is built from the run's config, which for ``--resume`` is the saved one."""
  import jax
  import jax.numpy as jnp
  from brax.training import acting, replay_buffers, types
  from brax.training.acme import running_statistics, specs

  run = common.Run.start(algo, cfg, quiet=quiet)
  cfg = run.cfg  # a resumed run's saved config
  agent = make_agent(cfg)
  env = run.env
  obs_size, act_size = env.observation_size, env.action_size
  tenv = mjx_envs.wrap_for_training(env)
  steps_left, num_evals = run.remaining()
  prefill = 0 if run.start_step else cfg.min_replay_size
  if run.start_step:  # the replay buffer is not checkpointed: refill it
    prefill = min(cfg.min_replay_size, max(0, steps_left - cfg.num_envs))
  pre_iters, iters = iteration_plan(steps_left, num_evals, cfg.num_envs, prefill)

  key = jax.random.PRNGKey(run.train_seed())
  k_init, k_env, k_eval, k_buf, key = jax.random.split(key, 5)
  norm = running_statistics.init_state(specs.Array((obs_size,), jnp.float32))
  learner = agent.init(k_init, obs_size, act_size)
  if run.restore is not None:
    norm = run.restore[0]
    learner = agent.load(learner, run.restore)

  dummy = types.Transition(
    observation=jnp.zeros((obs_size,)),
    action=jnp.zeros((act_size,)),
    reward=0.0,
    discount=0.0,
    next_observation=jnp.zeros((obs_size,)),
    extras={"truncation": 0.0},
  )
  buffer = replay_buffers.UniformSamplingQueue(
    max_replay_size=cfg.replay_capacity(),
    dummy_data_sample=dummy,
    sample_batch_size=cfg.batch_size * cfg.grad_updates_per_step,
  )
  buf = buffer.init(k_buf)
  env_state = jax.jit(tenv.reset)(jax.random.split(k_env, cfg.num_envs))

  def collect(norm, learner, env_state, buf, key, env_step, random: bool):
    obs = env_state.obs
    a_env, a_store = agent.explore(learner, norm, obs, key, env_step, random)
    nstate = tenv.step(env_state, a_env)
    tr = types.Transition(
      observation=obs,
      action=a_store,
      reward=nstate.reward,
      discount=1.0 - nstate.done,
      next_observation=nstate.obs,
      extras={"truncation": nstate.info["truncation"]},
    )
    if cfg.normalize_observations:
      norm = running_statistics.update(norm, obs)
    return norm, nstate, buffer.insert(buf, tr)

  def prefill_scan(carry):
    def body(c, _):
      norm, learner, env_state, buf, key, env_step = c
      key, k = jax.random.split(key)
      norm, env_state, buf = collect(norm, learner, env_state, buf, k, env_step, True)
      return (norm, learner, env_state, buf, key, env_step + cfg.num_envs), None

    return jax.lax.scan(body, carry, None, length=pre_iters)[0]

  def chunk_scan(carry):
    def body(c, _):
      norm, learner, env_state, buf, key, env_step = c
      key, k_act, k_upd = jax.random.split(key, 3)
      norm, env_state, buf = collect(norm, learner, env_state, buf, k_act, env_step, False)
      buf, batch = buffer.sample(buf)
      batch = jax.tree.map(lambda x: x.reshape((cfg.grad_updates_per_step, cfg.batch_size) + x.shape[1:]), batch)

      def upd(lk, b):
        lrn, kk = lk
        kk, k1 = jax.random.split(kk)
        lrn, m = agent.update(lrn, norm, b, k1)
        return (lrn, kk), m

      (learner, _), ms = jax.lax.scan(upd, (learner, k_upd), batch)
      ms = jax.tree.map(jnp.mean, ms)
      return (norm, learner, env_state, buf, key, env_step + cfg.num_envs), ms

    carry, ms = jax.lax.scan(body, carry, None, length=iters)
    return carry, jax.tree.map(jnp.mean, ms)

  prefill_fn = jax.jit(prefill_scan, donate_argnums=(0,))
  chunk_fn = jax.jit(chunk_scan, donate_argnums=(0,))

  eval_env = mjx_envs.wrap_for_training(env)
  evaluator = acting.Evaluator(
    eval_env,
    lambda p: agent.policy(p, True),
    num_eval_envs=cfg.num_eval_envs,
    episode_length=env.episode_length,
    action_repeat=1,
    key=k_eval,
  )

  def report(step, params, train_metrics):
    metrics = evaluator.run_evaluation(params, train_metrics)
    run.checkpoint(step, None, params)
    run.progress(step, metrics)

  step = 0
  params = agent.export(learner, norm)
  report(step, params, {})
  carry = (norm, learner, env_state, buf, key, jnp.int32(run.start_step))
  # Targets start as the online networks (same buffers): give every leaf its
  # own buffer so that the carry can be donated.
  carry = jax.tree.map(lambda x: jnp.array(x, copy=True), carry)
  if pre_iters:
    carry = prefill_fn(carry)
    step += pre_iters * cfg.num_envs
  for _ in range(num_evals - 1):
    carry, ms = chunk_fn(carry)
    step += iters * cfg.num_envs
    params = agent.export(carry[1], carry[0])
    report(step, params, {f"training/{k}": v for k, v in ms.items()})
    bad = sorted(k for k, v in ms.items() if not bool(jnp.isfinite(v)))
    if bad:
      # A NaN policy ends every eval episode at once with reward 0, which can
      # outscore a real (negative-reward) policy: stop rather than pick it.
      raise FloatingPointError(
        f"{algo} diverged before step {run.start_step + step:,}: non-finite {', '.join(bad)} "
        f"(run folder {run.run_dir}); lower --learning-rate or --reward-scaling"
      )
  return run.finish(params)
