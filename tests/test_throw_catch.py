"""Throw-catch: the hand-over rule, the composite policy, a tiny run end to end."""

import dataclasses
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mjx_envs
from toolkit import io as run_io
from train import arrivals, evaluate, policies, rollout, throw_catch


def test_handover_rule_single_and_double_by_hand():
  # single: [x, ẋ, θ, θ̇, sin θ, cos θ]
  obs = jnp.array(
    [
      [0.9, 2.0, 0.1, 1.0, 0, 1],  # inside
      [0.0, 0.0, 0.35, 0.0, 0, 1],  # angle too large
      [0.0, 0.0, -0.1, -2.0, 0, 1],  # too fast
      [0.0, 0.0, 3.0, 0.0, 0, 1],
    ]
  )  # hanging
  np.testing.assert_array_equal(np.asarray(throw_catch.in_catch_region(obs, 0.3, 1.8)), [True, False, False, False])
  # double: [x, ẋ, θ1, θ̇1, θ2, θ̇2, sin θ1, cos θ1, sin θ2, cos θ2, y]
  base = np.zeros(11, np.float32)
  rows = []
  for i, v in [(None, 0), (4, 0.25), (5, 1.6), (3, -1.6), (2, 0.19)]:
    r = base.copy()
    if i is not None:
      r[i] = v
    rows.append(r)
  rows_tip = np.array(rows)
  rows_tip[:, 10] = [1.19, 1.19, 1.19, 1.19, 1.0]
  np.testing.assert_array_equal(
    np.asarray(throw_catch.in_catch_region(jnp.asarray(rows_tip), 0.2, 1.5, 1.05)), [True, False, False, False, False]
  )  # last: inside the box, tip too low
  np.testing.assert_array_equal(
    np.asarray(throw_catch.in_catch_region(jnp.asarray(rows_tip), 9.0, 99.0, 1.05)), [True, True, True, True, False]
  )  # a wide box: the tip rule alone
  with pytest.raises(ValueError, match="min_tip_m"):
    throw_catch.in_catch_region(obs, 0.3, 1.8, 1.0)
  # per-link limits (link 1, link 2): row 1 has θ2 = 0.25, row 2 θ̇2 = 1.6, row 3 θ̇1 = -1.6
  np.testing.assert_array_equal(
    np.asarray(throw_catch.in_catch_region(jnp.asarray(rows), (0.2, 0.3), (1.5, 2.0))), [True, True, True, False, True]
  )
  with pytest.raises(ValueError, match="one per link"):
    throw_catch.in_catch_region(obs, (0.2, 0.3), 1.5)
  cfg = throw_catch.ThrowCatchConfig(env="double_cartpole_swingup", handover_omega2_rad_s=2.0)
  assert throw_catch.handover_limits(cfg) == ((0.3, 0.3), (1.8, 2.0))
  assert throw_catch.handover_limits(throw_catch.ThrowCatchConfig()) == (0.3, 1.8)
  np.testing.assert_array_equal(
    np.asarray(throw_catch.in_catch_region(jnp.asarray(rows), 0.2, 1.5)), [True, False, False, False, True]
  )


def test_composite_plays_catcher_inside_and_thrower_outside():
  from brax.training.acme import running_statistics, specs
  from brax.training.agents.ppo import networks as ppo_nets

  cfg = throw_catch.ThrowCatchConfig(policy_hidden=(8,), value_hidden=(8,))
  nets = ppo_nets.make_ppo_networks(
    6,
    1,
    preprocess_observations_fn=running_statistics.normalize,
    policy_hidden_layer_sizes=(8,),
    value_hidden_layer_sizes=(8,),
  )
  norm = running_statistics.init_state(specs.Array((6,), jnp.float32))
  k = jax.random.split(jax.random.PRNGKey(0), 3)
  pt, pc, pv = nets.policy_network.init(k[0]), nets.policy_network.init(k[1]), nets.value_network.init(k[2])
  params = (norm, pt, pv, norm, pc)
  pol = throw_catch.make_policy(cfg, 6, 1, params)
  thrower = ppo_nets.make_inference_fn(nets)((norm, pt), deterministic=True)
  catcher = ppo_nets.make_inference_fn(nets)((norm, pc), deterministic=True)
  obs = jnp.array([[0.0, 0.0, 0.1, 0.5, 0.1, 1.0], [0.0, 0.0, 2.0, 0.5, 0.9, -0.4]])
  a, extras = jax.jit(pol)(obs, jax.random.PRNGKey(1))
  np.testing.assert_array_equal(np.asarray(extras["catcher"]), [True, False])
  np.testing.assert_array_equal(np.asarray(a[0]), np.asarray(catcher(obs, None)[0][0]))
  np.testing.assert_array_equal(np.asarray(a[1]), np.asarray(thrower(obs, None)[0][1]))
  assert float(a[0, 0]) != float(a[1, 0])


@pytest.mark.parametrize(
  "argv,field",
  [
    (["--env", "cartpole_balance"], "env"),
    (["--catcher-curriculum", "balance_1,nope"], "catcher_curriculum"),
    (["--handover-theta-rad", "0"], "handover_theta_rad"),
    (["--hold-min-s", "99"], "hold_min_s"),
    (["--handover-min-tip-m", "1.0"], "handover_min_tip_m"),  # single pole: no tip height
    (["--env", "double_cartpole_swingup", "--handover-min-tip-m", "1.3"], "handover_min_tip_m"),
    (["--handover-omega2-rad-s", "2.0"], "handover_omega2_rad_s"),  # single pole: no link 2
  ],
)
def test_bad_values_fail_fast_with_the_field(argv, field, capsys):
  with pytest.raises(SystemExit):
    throw_catch.main(argv)
  assert field in capsys.readouterr().err


def test_curriculum_trains_levels_in_order_each_warm_started(tmp_path, monkeypatch):
  """train_catcher calls PPO once per level, on that level's starts, from the previous level's params."""
  from brax.training.agents.ppo import train as ppo

  calls = []

  def fake_train(environment, num_timesteps, restore_params, progress_fn, **kw):
    calls.append((environment.config.init, num_timesteps, restore_params))
    progress_fn(0, {"eval/episode_reward": 1.0})
    progress_fn(num_timesteps, {"eval/episode_reward": 2.0})
    return None, ("norm", f"policy@{environment.config.init}", "value"), {}

  monkeypatch.setattr(ppo, "train", fake_train)
  cfg = throw_catch.ThrowCatchConfig(catcher_curriculum="balance_1, balance_2,balance_3", catcher_steps_per_level=1000)
  params, steps, _ = throw_catch.train_catcher(cfg, str(tmp_path))
  assert [c[0] for c in calls] == ["balance_1", "balance_2", "balance_3"]
  assert [c[2] for c in calls] == [None, ("norm", "policy@balance_1", "value"), ("norm", "policy@balance_2", "value")]
  assert params[1] == "policy@balance_3" and steps == 3000
  rows = run_io.read_jsonl(os.path.join(tmp_path, "catcher_metrics.jsonl"))
  assert [(r["level"], r["step"]) for r in rows] == [
    ("balance_1", 0),
    ("balance_1", 1000),
    ("balance_2", 1000),
    ("balance_2", 2000),
    ("balance_3", 2000),
    ("balance_3", 3000),
  ]
  # the double pole's curriculum runs on the double balance task
  calls.clear()
  throw_catch.train_catcher(throw_catch.defaults_for("double_cartpole_swingup"), str(tmp_path))
  assert [c[0] for c in calls] == ["balance", "catcher"]


def test_tiny_throw_catch_run_folder_evaluates_like_any_run(tmp_path):
  # One curriculum level (each level is a PPO compile; the order and
  # warm start are tested above without compiling).
  cfg = dataclasses.replace(
    throw_catch.defaults_for("cartpole_swingup"),
    out=str(tmp_path),
    catcher_curriculum="balance_1",
    catcher_steps_per_level=20_480,
    num_timesteps=40_960,
    num_envs=64,
    batch_size=64,
    num_minibatches=4,
    num_updates_per_batch=2,
    num_evals=2,
    num_eval_envs=16,
    eval_episodes=16,
    # the hold test and the re-evaluation below have the final evaluation's batch and horizon, so the
    # three share one compiled rollout (train.rollout.episodes_fn)
    hold_episodes=16,
    hold_seconds=10.0,
    hold_min_s=5.0,
    video=False,
  )
  res = throw_catch.train_throw_catch(cfg, quiet=True)
  files = set(os.listdir(res.run_dir))
  assert {
    "config.json",
    "metrics.jsonl",
    "eval.json",
    "catcher_metrics.jsonl",
    "catcher_eval.json",
    "checkpoints",
  } <= files
  levels = {r["level"] for r in run_io.read_jsonl(os.path.join(res.run_dir, "catcher_metrics.jsonl"))}
  assert levels == {"balance_1"}
  ev = json.load(open(os.path.join(res.run_dir, "eval.json")))
  assert ev["algo"] == "throw_catch" and ev["hold_test"]["episodes"] == 16
  assert ev["catcher"]["curriculum"] == ["balance_1"]
  # train.evaluate reloads the composite from the checkpoint to identical actions
  algo, cfg2, env_name, over, params, _ = evaluate.load_run(res.run_dir, res.eval["checkpoint_step"])
  assert algo == "throw_catch" and len(params) == 5
  env = mjx_envs.make(env_name, **over)
  obs = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(3), 32)).obs  # jitted: one compile
  a1, _ = jax.jit(policies.make_policy(algo, cfg2, env.observation_size, 1, res.params))(obs, None)
  a2, _ = jax.jit(policies.make_policy(algo, cfg2, env.observation_size, 1, params))(obs, None)
  np.testing.assert_array_equal(np.asarray(a1), np.asarray(a2))
  out = evaluate.evaluate_run(res.run_dir, episodes=16, seconds=10.0, videos=False, out_name="eval2.json")
  assert out["episodes"] == 16 and 0.0 <= out["success_rate"] <= 1.0


# ---- hold scoring, thrower alone, training env ---------------------------------


def _fake_traj(q, done=None):
  q = np.asarray(q, np.float32)
  B, T = q.shape[:2]
  return {
    "qpos": q,
    "alive": np.ones((B, T), np.float32),
    "done": np.zeros((B, T), np.float32) if done is None else np.asarray(done, np.float32),
  }


def test_score_hold_by_hand_double():
  env = mjx_envs.make("double_cartpole_swingup")  # dt 0.05 s, joint limit at ±1 m
  T, hold_s = 60, 2.0  # 3 s episodes, the last 2 s (40 steps) must be upright
  up = np.zeros((T, 3), np.float32)
  hang = np.tile(np.array([0.0, -np.pi, 0.0], np.float32), (T, 1))
  late = hang.copy()
  late[T - 40 :] = 0.0  # upright exactly the last 40 steps
  too_late = hang.copy()
  too_late[T - 39 :] = 0.0  # one step short
  rail = up.copy()
  rail[5, 0] = 0.995  # upright, but within 1 cm of the stop
  bent = up.copy()
  bent[:, 2] = 0.5  # tip 0.6 + 0.6 cos 0.5 = 1.127 < 1.14
  near = up.copy()
  near[:, 1] = 0.25
  near[:, 2] = -0.25  # tip 0.6 cos .25 + 0.6 = 1.181 > 1.14
  ended = up.copy()
  done = np.zeros((7, T))
  done[6, 10] = 1.0
  ok, held, railed = rollout.score_hold(env, _fake_traj([up, late, too_late, rail, bent, near, ended], done), hold_s)
  np.testing.assert_array_equal(ok, [True, True, False, False, False, True, False])
  np.testing.assert_array_equal(held, [True, True, False, True, False, True, True])
  np.testing.assert_array_equal(railed, [False, False, False, True, False, False, False])
  with pytest.raises(ValueError, match="hold_min_s"):
    rollout.score_hold(env, _fake_traj([up]), 3.5)


def test_no_catcher_policy_is_the_thrower_alone():
  from brax.training.acme import running_statistics, specs
  from brax.training.agents.ppo import networks as ppo_nets

  cfg = throw_catch.ThrowCatchConfig(policy_hidden=(8,), value_hidden=(8,), catcher_curriculum="none")
  assert not cfg.has_catcher() and cfg.levels() == ()
  nets = ppo_nets.make_ppo_networks(
    6,
    1,
    preprocess_observations_fn=running_statistics.normalize,
    policy_hidden_layer_sizes=(8,),
    value_hidden_layer_sizes=(8,),
  )
  norm = running_statistics.init_state(specs.Array((6,), jnp.float32))
  k = jax.random.split(jax.random.PRNGKey(0), 3)
  pt, pc, pv = nets.policy_network.init(k[0]), nets.policy_network.init(k[1]), nets.value_network.init(k[2])
  pol = throw_catch.make_policy(cfg, 6, 1, (norm, pt, pv, norm, pc))
  thrower = ppo_nets.make_inference_fn(nets)((norm, pt), deterministic=True)
  # the first row lies inside the default hand-over region: still the thrower's action
  obs = jnp.array([[0.0, 0.0, 0.1, 0.5, 0.1, 1.0], [0.0, 0.0, 2.0, 0.5, 0.9, -0.4]])
  a, extras = jax.jit(pol)(obs, None)
  np.testing.assert_array_equal(np.asarray(a), np.asarray(thrower(obs, None)[0]))
  np.testing.assert_array_equal(np.asarray(extras["catcher"]), [False, False])


def test_training_env_ends_at_the_rail_only_when_asked():
  base = dataclasses.replace(throw_catch.defaults_for("double_cartpole_swingup"), catcher_curriculum="none")
  assert throw_catch.training_env(base).config.end_at_rail is False
  cfg = dataclasses.replace(
    base, train_rail_limit_m=0.9, init="swingup_mix", reward="swingup_smooth", episode_seconds=20.0
  ).validate()
  env = throw_catch.training_env(cfg)
  c = env.config
  assert (c.end_at_rail, c.rail_limit_m, c.init, c.reward, env.episode_length) == (
    True,
    0.9,
    "swingup_mix",
    "swingup_smooth",
    400,
  )
  # the end rule fires past 0.9 m (state set by hand, no step compiled)
  s = env.reset_to(jnp.array([0.91, 0.0, 0.0]), jnp.zeros(3))
  assert float(s.metrics["end/rail"]) == 1.0


@pytest.mark.parametrize(
  "argv,field",
  [
    (["--env", "double_cartpole_swingup", "--train-rail-limit-m", "1.5"], "train_rail_limit_m"),
    (["--env", "double_cartpole_swingup", "--catcher-curriculum", " , "], "catcher_curriculum"),
  ],
)
def test_new_flags_fail_fast_with_the_field(argv, field, capsys):
  with pytest.raises(SystemExit):
    throw_catch.main(argv)
  assert field in capsys.readouterr().err


def test_hold_test_cli_errors_name_the_flag(tmp_path, capsys):
  with pytest.raises(SystemExit):
    throw_catch.main(["hold-test", str(tmp_path), "--seconds", "10", "--hold-min-s", "20"])
  assert "--hold-min-s" in capsys.readouterr().err


def test_thrower_init_run_must_be_a_matching_ppo_run(tmp_path):
  run = tmp_path / "bal"
  run.mkdir()
  (run / "config.json").write_text(
    json.dumps(
      {"algo": "ppo", "config": {"policy_hidden": [64, 64], "value_hidden": [64, 64], "normalize_observations": True}}
    )
  )
  base = dataclasses.replace(
    throw_catch.defaults_for("double_cartpole_swingup"),
    catcher_curriculum="none",
    policy_hidden=(64, 64),
    value_hidden=(64, 64),
  )
  dataclasses.replace(base, thrower_init_run=str(run)).validate()
  with pytest.raises(ValueError, match="policy_hidden"):
    dataclasses.replace(base, thrower_init_run=str(run), policy_hidden=(128, 128)).validate()
  with pytest.raises(ValueError, match=r"thrower_init_run.*no config.json"):
    dataclasses.replace(base, thrower_init_run=str(tmp_path / "nope")).validate()
  # the same checks for a ready-made catcher, which needs a catcher (not 'none')
  with_catcher = dataclasses.replace(base, catcher_curriculum="balance")
  dataclasses.replace(with_catcher, catcher_run=str(run)).validate()
  with pytest.raises(ValueError, match=r"catcher_run.*value_hidden"):
    dataclasses.replace(with_catcher, catcher_run=str(run), value_hidden=(32,)).validate()
  with pytest.raises(ValueError, match=r"catcher_run.*'none'"):
    dataclasses.replace(base, catcher_run=str(run)).validate()
  (run / "config.json").write_text(json.dumps({"algo": "sac", "config": {}}))
  with pytest.raises(ValueError, match="a sac run; expected a ppo or throw_catch run"):
    dataclasses.replace(base, thrower_init_run=str(run)).validate()


def test_arrival_states_are_the_upward_tip_crossings_by_hand():
  # 2 episodes, 4 steps; tip = 0.6 cos θ1 + 0.6 cos(θ1 + θ2); θ2 = 0 so tip = 1.2 cos θ1
  GEOM = mjx_envs.make("double_cartpole_swingup").geometry
  assert (GEOM.l1_m, GEOM.l2_m) == pytest.approx((0.6, 0.6))
  th = np.array(
    [
      [2.0, 0.6, 0.2, 0.5],  # crosses 1.08 (θ1 < 0.451) at step 2 only, down at 3
      [0.3, 0.2, 0.1, 0.6],
    ]
  )  # starts above: no upward crossing
  q = np.zeros((2, 4, 3), np.float32)
  q[..., 1] = th
  q[0, :, 0] = [0.0, 0.1, 0.2, 0.3]
  v = np.arange(2 * 4 * 3, dtype=np.float32).reshape(2, 4, 3)
  alive = np.ones((2, 4), np.float32)
  s = arrivals.arrival_states(q, v, alive, GEOM, 1.08, 0.8)
  np.testing.assert_allclose(s, [[0.2, 0.2, 0.0, *v[0, 2]]], rtol=1e-6)
  assert arrivals.arrival_states(q, v, alive, GEOM, 1.08, 0.15).shape == (0, 6)  # x = 0.2 > 0.15
  alive[0, 2:] = 0
  assert arrivals.arrival_states(q, v, alive, GEOM, 1.08, 0.8).shape == (0, 6)  # after the end


@pytest.mark.parametrize(
  "argv,msg",
  [
    (["RUN", "--out", "bank.txt"], "expected a .npy path"),
    (["RUN", "--out", "b.npy", "--min-tip-m", "1.3"], "--min-tip-m"),
    (["RUN", "--out", "b.npy", "--episodes", "0"], "--episodes"),
  ],
)
def test_arrivals_cli_checks_before_loading(argv, msg, capsys):
  with pytest.raises(SystemExit):
    throw_catch.main(["arrivals", *argv])
  assert msg in capsys.readouterr().err
