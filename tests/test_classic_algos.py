"""DQN, A2C and DDPG: losses against hand-derived oracles, tiny runs that learn,
run folders that train.evaluate reloads to identical actions, same seed same run, CLI errors."""

import dataclasses
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mjx_envs
from toolkit import io as run_io
from train import _offpolicy as op
from train import a2c, ddpg, dqn, evaluate, policies

# reward ≈ 4), the 15 s maximum is ≈ 375.
TINY_OFF = dict(
  env="cartpole_balance",
  init="balance_1",
  num_envs=32,
  min_replay_size=1024,
  num_evals=3,
  num_eval_envs=32,
  eval_episodes=32,
  video=False,
  hidden=(64, 64),
  seed=0,
)


# ---- pure pieces ---------------------------------------------------------------
def test_a2c_gradient_is_the_policy_gradient():
  """A2C as Brax's PPO loss at ratio 1: its gradient equals ∇[-mean(Â log π) + ½ c_v mean((V̂ - V)^2)],

  V̂ the GAE(λ) return, Â = r + γ V̂' - V (Brax's advantage estimator), both by hand."""
  from brax.training import types
  from brax.training.acme import running_statistics, specs
  from brax.training.agents.ppo import losses as ppo_losses
  from brax.training.agents.ppo import networks as ppo_nets

  obs_size, B, T, gamma, lam, cv = 4, 3, 5, 0.9, 0.8, 0.5
  nets = ppo_nets.make_ppo_networks(obs_size, 1, policy_hidden_layer_sizes=(8,), value_hidden_layer_sizes=(8,))
  k = jax.random.split(jax.random.PRNGKey(0), 8)
  norm = running_statistics.init_state(specs.Array((obs_size,), jnp.float32))
  params = ppo_losses.PPONetworkParams(policy=nets.policy_network.init(k[0]), value=nets.value_network.init(k[1]))
  obs = jax.random.normal(k[2], (B, T, obs_size))
  nxt = jax.random.normal(k[3], (B, T, obs_size))
  logits = nets.policy_network.apply(norm, params.policy, obs)
  raw = nets.parametric_action_distribution.sample_no_postprocessing(logits, k[4])
  logp_b = nets.parametric_action_distribution.log_prob(logits, raw)
  reward = jax.random.normal(k[5], (B, T))
  discount = (jax.random.uniform(k[6], (B, T)) > 0.2).astype(jnp.float32)
  data = types.Transition(
    observation=obs,
    action=jnp.tanh(raw),
    reward=reward,
    discount=discount,
    next_observation=nxt,
    extras={
      "policy_extras": {"raw_action": raw, "log_prob": logp_b, "distribution_params": logits},
      "state_extras": {"truncation": jnp.zeros((B, T))},
    },
  )

  def brax_loss(p):
    return ppo_losses.compute_ppo_loss(
      p,
      norm,
      data,
      k[7],
      nets,
      entropy_cost=0.0,
      discounting=gamma,
      gae_lambda=lam,
      clipping_epsilon=1e9,
      normalize_advantage=False,
      vf_coefficient=cv,
    )[0]

  def a2c_loss(p):
    # GAE by its definition, a plain backward loop (no truncation in this data).
    v = nets.value_network.apply(norm, p.value, obs)  # (B, T)
    v_boot = nets.value_network.apply(norm, p.value, nxt[:, -1])
    vsg, bsg = jax.lax.stop_gradient(v), jax.lax.stop_gradient(v_boot)
    adv, acc = [None] * T, jnp.zeros(B)
    for t in reversed(range(T)):
      v_next = bsg if t == T - 1 else vsg[:, t + 1]
      delta = reward[:, t] + gamma * discount[:, t] * v_next - vsg[:, t]
      acc = delta + gamma * lam * discount[:, t] * acc
      adv[t] = acc
    gae = jnp.stack(adv, axis=1)
    vs = vsg + gae  # the GAE(λ) return, the value target
    # Brax's advantage (and so A2C's here): one-step TD on the λ-return.
    vs_next = jnp.concatenate([vs[:, 1:], bsg[:, None]], axis=1)
    adv = reward + gamma * discount * vs_next - vsg
    logp = nets.parametric_action_distribution.log_prob(nets.policy_network.apply(norm, p.policy, obs), raw)
    return -jnp.mean(adv * logp) + 0.5 * cv * jnp.mean((vs - v) ** 2)

  g1, g2 = jax.grad(brax_loss)(params), jax.grad(a2c_loss)(params)
  for a, b in zip(jax.tree.leaves(g1), jax.tree.leaves(g2)):
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=2e-4, atol=1e-6)
  assert max(float(jnp.abs(x).max()) for x in jax.tree.leaves(g1)) > 1e-3  # not vacuous


def test_dqn_bins_and_epsilon_schedule():
  np.testing.assert_allclose(np.asarray(dqn.bins(5)), [-1.0, -0.5, 0.0, 0.5, 1.0])
  cfg = dqn.DQNConfig(num_timesteps=1000, epsilon_start=1.0, epsilon_end=0.1, epsilon_decay_fraction=0.5)
  np.testing.assert_allclose([float(dqn.epsilon(cfg, s)) for s in (0, 250, 500, 900)], [1.0, 0.55, 0.1, 0.1], rtol=1e-6)


def test_dqn_target_is_double_q_with_terminal_and_truncation_masks():
  """One update on hand-made transitions: the TD target by hand, terminations and time-outs."""
  from brax.training import types
  from brax.training.acme import running_statistics, specs

  cfg = dqn.DQNConfig(
    num_bins=3,
    hidden=(4,),
    normalize_observations=False,
    discounting=0.5,
    reward_scaling=2.0,
    learning_rate=1e-9,
    target_update_period=10**6,
  )
  agent = dqn.make_agent(cfg)
  lrn = agent.init(jax.random.PRNGKey(1), 2, 1)
  lrn["q_t"] = jax.tree.map(lambda x: x * 0.5, lrn["q"])  # distinct target network
  norm = running_statistics.init_state(specs.Array((2,), jnp.float32))
  net = op.mlp(cfg.hidden, 3)
  o = jnp.array([[0.1, -0.2], [0.3, 0.4], [-0.5, 0.6]])
  o2 = jnp.array([[1.0, 0.0], [0.0, 1.0], [0.5, 0.5]])
  b = types.Transition(
    observation=o,
    action=jnp.array([[0.0], [2.0], [1.0]]),
    reward=jnp.array([1.0, -1.0, 0.5]),
    discount=jnp.array([1.0, 0.0, 1.0]),
    next_observation=o2,
    extras={"truncation": jnp.array([0.0, 0.0, 1.0])},
  )
  q, q2_on, q2_t = (
    np.asarray(net.apply(lrn["q"], o)),
    np.asarray(net.apply(lrn["q"], o2)),
    np.asarray(net.apply(lrn["q_t"], o2)),
  )
  a_star = q2_on.argmax(axis=1)
  y = 2.0 * np.array([1.0, -1.0, 0.5]) + 0.5 * np.array([1.0, 0.0, 1.0]) * q2_t[np.arange(3), a_star]
  err = q[np.arange(3), [0, 2, 1]] - y
  huber = np.where(np.abs(err) <= 1, 0.5 * err**2, np.abs(err) - 0.5)
  expected = (huber[0] + huber[1]) / 2  # the time-out (row 2) is masked out
  _, m = agent.update(lrn, norm, b, jax.random.PRNGKey(0))
  np.testing.assert_allclose(float(m["q_loss"]), expected, rtol=1e-5)


def test_ddpg_critic_target_by_hand():
  from brax.training import types
  from brax.training.acme import running_statistics, specs

  cfg = ddpg.DDPGConfig(hidden=(4,), normalize_observations=False, discounting=0.9, reward_scaling=1.0)
  agent = ddpg.make_agent(cfg)
  lrn = agent.init(jax.random.PRNGKey(2), 3, 1)
  norm = running_statistics.init_state(specs.Array((3,), jnp.float32))
  actor, critic = op.mlp(cfg.hidden, 1), op.mlp(cfg.hidden, 1)
  o = jax.random.normal(jax.random.PRNGKey(3), (4, 3))
  o2 = jax.random.normal(jax.random.PRNGKey(4), (4, 3))
  a = jnp.array([[0.5], [-0.5], [0.0], [1.0]])
  b = types.Transition(
    observation=o,
    action=a,
    reward=jnp.array([1.0, 2.0, 3.0, 4.0]),
    discount=jnp.array([1.0, 1.0, 0.0, 1.0]),
    next_observation=o2,
    extras={"truncation": jnp.zeros(4)},
  )
  mu2 = np.tanh(np.asarray(actor.apply(lrn["actor_t"], o2)))
  q2 = np.asarray(critic.apply(lrn["critic_t"], np.concatenate([np.asarray(o2), mu2], 1)))[:, 0]
  y = np.array([1.0, 2.0, 3.0, 4.0]) + 0.9 * np.array([1.0, 1.0, 0.0, 1.0]) * q2
  q = np.asarray(critic.apply(lrn["critic"], np.concatenate([np.asarray(o), np.asarray(a)], 1)))[:, 0]
  _, m = agent.update(lrn, norm, b, jax.random.PRNGKey(0))
  np.testing.assert_allclose(float(m["critic_loss"]), 0.5 * np.mean((q - y) ** 2), rtol=1e-5)


def test_iteration_plan_covers_the_budget():
  pre, per = op.iteration_plan(10_000, 3, 64, 1000)
  assert pre == 16 and per == 71  # 16*64 prefill, 2 intervals of 71 iterations
  assert pre * 64 + 2 * per * 64 >= 10_000


@pytest.mark.parametrize(
  "argv,field",
  [
    (["--num-bins", "1"], "num_bins"),
    (["--epsilon-end", "2"], "epsilon_end"),
    (["--min-replay-size", "999999999"], "min_replay_size"),
    (["--hidden", "0"], "hidden"),
  ],
)
def test_bad_dqn_values_fail_fast_with_the_field(argv, field, capsys):
  with pytest.raises(SystemExit):
    dqn.main(["--env", "cartpole_balance"] + argv)
  assert field in capsys.readouterr().err


@pytest.mark.parametrize(
  "mod,argv,field",
  [
    (ddpg, ["--tau", "0"], "tau"),
    (ddpg, ["--exploration-std", "-1"], "exploration_std"),
    (a2c, ["--gae-lambda", "2"], "gae_lambda"),
    (a2c, ["--unroll-length", "0"], "unroll_length"),
  ],
)
def test_bad_ddpg_a2c_values_fail_fast_with_the_field(mod, argv, field, capsys):
  with pytest.raises(SystemExit):
    mod.main(["--env", "cartpole_balance"] + argv)
  assert field in capsys.readouterr().err


# ---- tiny runs -------------------------------------------------------------------
def _reload_same_actions(res, algo):
  algo2, cfg2, env_name, over, params, _ = evaluate.load_run(res.run_dir, res.eval["checkpoint_step"])
  assert algo2 == algo
  env = mjx_envs.make(env_name, **over)
  obs = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(5), 64)).obs  # jitted: one compile
  p_mem = policies.make_policy(algo, cfg2, env.observation_size, 1, res.params)
  p_disk = policies.make_policy(algo, cfg2, env.observation_size, 1, params)
  a1, _ = jax.jit(p_mem)(obs, jax.random.PRNGKey(0))
  a2, _ = jax.jit(p_disk)(obs, jax.random.PRNGKey(0))
  np.testing.assert_array_equal(np.asarray(a1), np.asarray(a2))
  assert a1.shape == (64, 1)
  return np.asarray(a1)


def _folder_complete(res, cfg):
  files = set(os.listdir(res.run_dir))
  assert {"config.json", "metrics.jsonl", "reward_curve.png", "eval.json", "checkpoints"} <= files
  rows = run_io.read_jsonl(os.path.join(res.run_dir, "metrics.jsonl"))
  steps = [s for s, _ in run_io.list_checkpoints(res.run_dir)]
  assert steps == [r["step"] for r in rows] and len(steps) == cfg.num_evals
  assert rows[-1]["step"] >= cfg.num_timesteps
  ev = json.load(open(os.path.join(res.run_dir, "eval.json")))
  assert ev["episodes"] == cfg.eval_episodes and "action_jitter" in ev
  return rows


def test_ddpg_learns_to_balance_and_reloads(tmp_path):
  cfg = dataclasses.replace(ddpg.defaults_for("cartpole_balance"), out=str(tmp_path), num_timesteps=32_768, **TINY_OFF)
  res = ddpg.train_ddpg(cfg, quiet=True)
  rows = _folder_complete(res, cfg)
  assert rows[0]["eval_reward"] < 50
  assert max(r["eval_reward"] for r in rows) > 250, [r["eval_reward"] for r in rows]
  _reload_same_actions(res, "ddpg")


def test_dqn_run_plays_only_bins_and_same_seed_gives_same_run(tmp_path):
  cfg = dataclasses.replace(
    dqn.defaults_for("cartpole_balance"), out=str(tmp_path), num_timesteps=4096, num_bins=5, **TINY_OFF
  )
  r1 = dqn.train_dqn(cfg, quiet=True)
  _folder_complete(r1, cfg)
  a = _reload_same_actions(r1, "dqn")
  assert set(np.round(a.ravel(), 6)) <= {-1.0, -0.5, 0.0, 0.5, 1.0}
  r2 = dqn.train_dqn(cfg, quiet=True)
  m1 = [r["eval_reward"] for r in run_io.read_jsonl(os.path.join(r1.run_dir, "metrics.jsonl"))]
  m2 = [r["eval_reward"] for r in run_io.read_jsonl(os.path.join(r2.run_dir, "metrics.jsonl"))]
  assert m1 == m2
  for x, y in zip(jax.tree.leaves(r1.params), jax.tree.leaves(r2.params)):
    np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_a2c_run_folder_and_reload(tmp_path):
  cfg = dataclasses.replace(
    a2c.defaults_for("cartpole_balance"),
    out=str(tmp_path),
    env="cartpole_balance",
    init="balance_1",
    num_timesteps=40_960,
    num_envs=64,
    unroll_length=8,
    num_evals=3,
    num_eval_envs=32,
    eval_episodes=32,
    video=False,
  )
  res = a2c.train_a2c(cfg, quiet=True)
  _folder_complete(res, cfg)
  _reload_same_actions(res, "a2c")
  saved = json.load(open(os.path.join(res.run_dir, "config.json")))
  assert saved["algo"] == "a2c"
