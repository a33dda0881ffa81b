"""train.cem_swingup: the time-indexed thrower by hand, the CEM step, search == evaluated policy, a tiny run."""

import dataclasses
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_envs import geometry
from toolkit import io as run_io
from train import cem_swingup as cs
from train import evaluate, policies, ppo


def _obs(x=0.0, th1=0.0, th2=0.0, xd=0.0, w1=0.0, w2=0.0, tip=1.2):
  return jnp.array([x, xd, th1, w1, th2, w2, np.sin(th1), np.cos(th1), np.sin(th2), np.cos(th2), tip], jnp.float32)


def test_interp_knots_is_numpys_linear_interpolation():
  knots = np.random.default_rng(0).normal(size=(5, 3)).astype(np.float32)
  got = np.asarray(cs.interp_knots(jnp.asarray(knots), 17))
  t = np.linspace(0, 4, 17)
  want = np.stack([np.interp(t, np.arange(5), knots[:, j]) for j in range(3)], axis=1)
  np.testing.assert_allclose(got, want, atol=1e-6)
  np.testing.assert_allclose(got[[0, -1]], knots[[0, -1]], atol=1e-6)  # the ends are the end knots


def test_thrower_action_by_hand():
  n = 3
  U = jnp.array([0.1, -0.2, 0.3])
  K = jnp.zeros((n, 6)).at[1].set(jnp.array([0.0, 2.0, 0.0, 0.5, 0.0, 0.0]))  # θ1 and ẋ at t = 1
  S = jnp.zeros((n, 6)).at[1, 1].set(-np.pi + 0.1)  # nominal θ1 just past the wrap
  obs = _obs(th1=np.pi - 0.1, xd=0.4)
  # t = 1: e_θ1 = (π - 0.1) - (-π + 0.1) wrapped = -0.2 (not 2π - 0.2); e_ẋ = 0.4
  np.testing.assert_allclose(cs.thrower_action(U, K, S, obs, 1), -0.2 + 2.0 * -0.2 + 0.5 * 0.4, atol=1e-5)
  np.testing.assert_allclose(cs.thrower_action(U, K, S, obs, 0), 0.1, atol=1e-6)  # K[0] = 0
  assert float(cs.thrower_action(U, K * 100, S, obs, 1)) == -1.0  # clipped to the force limit
  assert float(cs.thrower_action(U, K, S, obs, 3)) == 0.0  # after the manoeuvre: nothing
  # the state read from the observation: (x, θ1, θ2, ẋ, θ̇1, θ̇2)
  np.testing.assert_allclose(cs.state_of(_obs(1, 2, 3, 4, 5, 6)), [1, 2, 3, 4, 5, 6], rtol=1e-6)


def test_cem_update_finds_a_quadratic_optimum():
  rng = np.random.default_rng(1)
  c = np.array([0.3, -0.7, 1.1, 0.0, -0.2])
  mean, std = np.zeros(5), np.ones(5)
  for _ in range(60):
    pop = mean + std * rng.standard_normal((64, 5))
    mean, std = cs.cem_update(mean, std, pop, -((pop - c) ** 2).sum(1), 8, 0.7, 1e-3)
  np.testing.assert_allclose(mean, c, atol=1e-2)
  # by hand: elite = the 2 best of 3; smoothing 1 gives their mean and std exactly
  pop = np.array([[0.0], [1.0], [3.0]])
  m, s = cs.cem_update(np.zeros(1), np.ones(1), pop, np.array([1.0, 2.0, -5.0]), 2, 1.0, 0.0)
  np.testing.assert_allclose([m[0], s[0]], [0.5, 0.5])
  m, s = cs.cem_update(np.zeros(1), np.ones(1), pop, np.array([1.0, 2.0, -5.0]), 2, 0.5, 0.9)
  np.testing.assert_allclose([m[0], s[0]], [0.25, 0.9])  # blended; the floor wins


@pytest.fixture(scope="module")
def catcher_run(tmp_path_factory):
  """A PPO double-balance run folder with untrained 8-wide nets (what load_run needs), built once."""
  from brax.training.acme import running_statistics, specs

  cfg = dataclasses.replace(ppo.defaults_for("double_cartpole_balance"), policy_hidden=(8,), value_hidden=(8,))
  nets = policies.ppo_networks(cfg, 11, 1)
  k1, k2 = jax.random.split(jax.random.PRNGKey(0))
  norm = running_statistics.init_state(specs.Array((11,), jnp.float32))
  run = tmp_path_factory.mktemp("catcher")
  from toolkit import cli

  run_io.write_json(
    str(run / "config.json"),
    {"algo": "ppo", "config": cli.to_dict(cfg), "env": "double_cartpole_balance", "env_overrides": {}},
  )
  run_io.save_checkpoint(str(run), 0, (norm, nets.policy_network.init(k1), nets.value_network.init(k2)))
  return str(run)


TINY = dict(
  ff_seconds=0.5,
  ff_knots=4,
  ff_population=8,
  ff_elite=2,
  ff_iterations=2,
  ff_restarts=2,
  ff_episode_seconds=1.0,
  gain_knots=2,
  feedback_population=6,
  feedback_elite=2,
  feedback_starts=2,
  noise_schedule=(0.01, 0.1),
  feedback_iterations=(2, 1),
  feedback_std=(1.0, 0.4),
  feedback_episode_seconds=2.0,
  eval_episodes=3,
  hold_seconds=1.0,
  # the hold test's episodes are hold_seconds + 10 s long: evaluating as long shares their program
  eval_seconds=11.0,
  video=False,
)


def test_policy_replays_the_search_episode_and_the_catcher_acts_in_its_region(catcher_run):
  cfg = cs._with_catcher_fields(
    dataclasses.replace(cs.defaults_for("double_cartpole_swingup"), catcher_run=catcher_run, **TINY)
  )
  _, _, _, _, cp, _ = evaluate.load_run(cfg.catcher_run, "best")
  n = 10  # the tiny run's manoeuvre (ff_seconds / dt): this policy has the tiny run's structure
  rng = np.random.default_rng(0)
  U = jnp.asarray(rng.uniform(-0.05, 0.05, n), jnp.float32)  # the cart stays clear of the rail
  K = jnp.asarray(rng.normal(size=(n, 6)) * 0.1, jnp.float32)
  S = jnp.asarray(rng.normal(size=(n, 6)) * 0.05, jnp.float32).at[:, 1].add(-np.pi)  # about hanging
  params = (U, K, S, cp[0], cp[1])
  pol = cs.make_policy(cfg, 11, 1, params)
  assert int(pol.init_carry) == 0
  catcher = policies.make_policy("ppo", cs._catcher_cfg(cfg), 11, 1, cp)
  # inside the region the catcher's action, outside the thrower's (at step t)
  inside, outside = _obs(th1=0.1, tip=1.19), _obs(th1=-3.0, tip=-1.1)
  a_in, _, t1 = pol.step(inside, None, jnp.int32(4))
  np.testing.assert_allclose(a_in, catcher(inside[None], None)[0][0], atol=1e-6)
  assert int(t1) == 5
  a_out, _, _ = pol.step(outside, None, jnp.int32(4))
  np.testing.assert_allclose(a_out, [cs.thrower_action(U, K, S, outside, 4)], atol=1e-6)
  # train.evaluate's rollout of the policy (the task as registered) = the search's episode, past the
  # manoeuvre's n steps. The rollout is as long and as many episodes as the tiny run's evaluation, so
  # the next test's evaluation reuses this compiled program (train.rollout: one per policy structure).
  sr = cs.Search(cfg, catcher)
  assert sr.n == n
  n_eval = int(round(TINY["eval_seconds"] / sr.env.dt))
  _, r = evaluate.rollout(
    "double_cartpole_swingup",
    {},
    pol,
    jax.random.PRNGKey(1),
    TINY["eval_episodes"],
    n_eval,
    init="swingup_noise",  # hanging, still, θ1, θ2 each U(-0.1, 0.1)
  )
  T = 14
  episode = jax.jit(lambda q0: sr.episode(U, K, S, q0, T))  # one start a call: traced once, not batched
  _up, y, alive, states = (np.stack(v) for v in zip(*(episode(q0) for q0 in r["qpos0"])))
  q = r["qpos"][:, :T]
  assert alive.all() and np.abs(q[..., 0]).max() < 0.9
  d = states[:, 1:, :3] - q[:, :-1]
  np.testing.assert_allclose(geometry.wrap_angle(d), 0.0, atol=1e-4)  # angles wrapped in obs
  np.testing.assert_allclose(y, 0.6 * np.cos(q[..., 1]) + 0.6 * np.cos(q[..., 1] + q[..., 2]), atol=1e-4)


def test_tiny_run_folder_evaluates_like_any_run(tmp_path, catcher_run):
  cfg = dataclasses.replace(
    cs.defaults_for("double_cartpole_swingup"), out=str(tmp_path / "runs"), catcher_run=catcher_run, **TINY
  )
  res = cs.train_cem_swingup(cfg, quiet=True)
  e = json.load(open(os.path.join(res.run_dir, "eval.json")))
  assert e["algo"] == "cem_swingup" and e["hold_test"]["episodes"] == 3
  assert [s["noise_rad"] for s in e["stages"]] == [0.01, 0.1]
  # no 1-s nominal episode is upright 7.5 s (ff_min_upright_s), so both nominal searches run: 2 x 2 x 8
  # episodes of 20 steps, the recorded nominal (10), 2 + 1 iterations x 6
  # candidates x 2 starts x 40 steps
  assert e["nominal_searches"] == 2
  assert e["env_steps"] == 4 * 8 * 20 + 10 + 3 * 6 * 2 * 40
  rows = run_io.read_jsonl(os.path.join(res.run_dir, "metrics.jsonl"))
  assert [r["stage"] for r in rows] == ["nominal"] * 4 + ["feedback_0"] * 2 + ["feedback_1"]
  assert [r["restart"] for r in rows[:4]] == [0, 0, 1, 1]
  algo, cfg2, _env_name, _over, params, _ = evaluate.load_run(res.run_dir)
  assert algo == "cem_swingup" and cfg2 == res_cfg(res)
  assert params[0].shape == (10,) and params[1].shape == (10, 6) and params[2].shape == (10, 6)
  again = evaluate.evaluate_run(res.run_dir, episodes=3, seconds=11.0, seed=10_000, videos=False, out_name="eval2.json")
  assert again["mean_return"] == pytest.approx(e["mean_return"], rel=1e-5)  # same starts, same actions
  # same seed, same search (CPU)
  from train import brax_ppo

  catcher = brax_ppo.policy_of(cs._catcher_cfg(cfg2), 11, 1, params[3], params[4], True)
  traced = lambda: (len(cs._PROGRAMS), sum(f._cache_size() for f in cs._PROGRAMS.values()))
  before = traced()
  out = cs.search(cfg2, catcher)
  np.testing.assert_array_equal(out["U"], np.asarray(params[0]))
  np.testing.assert_array_equal(out["K"], np.asarray(params[1]))
  assert out["env_steps"] == e["env_steps"]
  # the search programs are shared by catcher structure (that search traced none), the weights are each
  # search's own: from upright (the catcher acts from the first step) another catcher scores otherwise
  other = brax_ppo.policy_of(cs._catcher_cfg(cfg2), 11, 1, params[3], jax.tree.map(lambda w: 2 * w, params[4]), True)
  knots, upright = jnp.zeros((TINY["ff_population"], TINY["ff_knots"])), jnp.zeros(3)
  mine = np.asarray(cs.Search(cfg2, catcher).nominal_scores(knots, upright)[0])
  theirs = np.asarray(cs.Search(cfg2, other).nominal_scores(knots, upright)[0])
  assert traced() == before and not np.array_equal(mine, theirs)


def res_cfg(res):
  with open(os.path.join(res.run_dir, "config.json")) as f:
    from toolkit import cli

    return cli.from_dict(cs.CEMSwingupConfig, json.load(f)["config"])


@pytest.mark.parametrize(
  "over, field",
  [
    (dict(catcher_run=None), "catcher_run"),
    (dict(env="double_cartpole_balance"), "env"),
    (dict(ff_elite=2000), "ff_elite"),
    (dict(noise_schedule=(0.01, 0.1), feedback_iterations=(3,), feedback_std=(1.0, 1.0)), "feedback_iterations"),
    (dict(noise_schedule=(-0.1,), feedback_iterations=(3,), feedback_std=(1.0,)), "noise_schedule"),
    (dict(gain_knots=1), "gain_knots"),
    (dict(smoothing=0.0), "smoothing"),
    (dict(feedback_episode_seconds=1.0), "feedback_episode_seconds"),
  ],
)
def test_config_errors_name_the_field(over, field):
  base = dataclasses.replace(cs.defaults_for("double_cartpole_swingup"), catcher_run="somewhere")
  with pytest.raises(ValueError, match=field):
    dataclasses.replace(base, **over).validate()


def test_catcher_run_must_be_a_ppo_double_balance_run(tmp_path):
  with pytest.raises(ValueError, match=r"catcher_run.*no config.json"):
    cs._with_catcher_fields(
      dataclasses.replace(cs.defaults_for("double_cartpole_swingup"), catcher_run=str(tmp_path / "nope"))
    )
  with pytest.raises(SystemExit) as e:
    cs.main(["--ff-elite", "0"])
  assert e.value.code == 2
