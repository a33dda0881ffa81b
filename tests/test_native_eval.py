"""Native-MuJoCo evaluation and the perturbation table: the exported policy re-simulated in plain
MuJoCo agrees with the MJX evaluation, and every perturbation does the same in both backends.

The runs are tests/test_train.py's tiny PPO and SAC configs (TINY, SAC_TINY), so their training
and evaluation programs are the ones that module compiles (the persistent cache serves them); the
evaluations use those runs' own batch and horizon.
"""

import dataclasses
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.training.acme import running_statistics, specs
from test_train import SAC_TINY, TINY

import mjx_envs
from toolkit import cli
from toolkit import io as run_io
from train import evaluate, export, native_eval, policies, ppo, sac
from train import perturb as perturb_lib

# the tiny runs' final evaluation: cartpole_balance's default (level-3 starts, 15 s)
PPO_EPISODES, SAC_EPISODES = TINY["eval_episodes"], SAC_TINY["eval_episodes"]
TABLE_EPISODES, TABLE_SECONDS = 8, 2.0  # the table's batch and horizon in these tests


@pytest.fixture(scope="module")
def ppo_run(tmp_path_factory):
  out = tmp_path_factory.mktemp("runs")
  cfg = dataclasses.replace(ppo.defaults_for("cartpole_balance"), out=str(out), **TINY)
  return ppo.train_ppo(cfg, quiet=True).run_dir


@pytest.fixture(scope="module")
def sac_run(tmp_path_factory):
  """A SAC run folder of SAC_TINY's networks at their initial weights (the agreement does not
  need a trained policy; the PPO run gives the non-trivial success rate)."""
  run_dir = str(tmp_path_factory.mktemp("sac_run"))
  cfg = dataclasses.replace(sac.defaults_for("cartpole_balance"), **SAC_TINY)
  env = mjx_envs.make(cfg.env)
  nets = policies.sac_networks(cfg, env.observation_size, env.action_size)
  norm = running_statistics.init_state(specs.Array((env.observation_size,), np.dtype("float32")))
  params = (norm, nets.policy_network.init(jax.random.PRNGKey(0)), nets.q_network.init(jax.random.PRNGKey(1)))
  run_io.save_checkpoint(run_dir, 0, params)
  run_io.write_json(
    os.path.join(run_dir, "config.json"),
    {"algo": "sac", "config": cli.to_dict(cfg), "env": cfg.env, "env_overrides": {}},
  )
  return run_dir


def algo_of(run_dir):
  return json.load(open(os.path.join(run_dir, "config.json")))["algo"]


def _both_backends(run_dir, episodes):
  algo, cfg, env_name, over, params, _ = evaluate.load_run(run_dir, "best" if algo_of(run_dir) == "ppo" else "last")
  env = mjx_envs.make(env_name, **over)
  pol = policies.make_policy(algo, cfg, env.observation_size, env.action_size, params)
  mjx_res = evaluate.evaluate_policy(env_name, over, pol, episodes=episodes, init="balance_3", seconds=15.0, seed=3)
  exported, _ = evaluate.exported_policy(run_dir, "best" if algo == "ppo" else "last")
  nat = evaluate.evaluate_exported(env_name, over, exported, episodes=episodes, init="balance_3", seconds=15.0, seed=3)
  return mjx_res, nat


@pytest.mark.parametrize("which", ["ppo", "sac"])
def test_native_mujoco_agrees_with_mjx_on_the_same_starts(which, request):
  run_dir = request.getfixturevalue(f"{which}_run")
  mjx_res, nat = _both_backends(run_dir, PPO_EPISODES if which == "ppo" else SAC_EPISODES)
  m, n = mjx_res["_traj"], nat["_traj"]
  np.testing.assert_allclose(n["qpos0"], m["qpos0"], atol=1e-7)  # the same starts
  # one control step: float32 precision (MJX runs float32, native MuJoCo float64)
  np.testing.assert_allclose(n["action"][:, 0], m["action"][:, 0], atol=2e-5)
  np.testing.assert_allclose(n["qpos"][:, 0], m["qpos"][:, 0], rtol=1e-5, atol=1e-5)
  np.testing.assert_allclose(n["qvel"][:, 0], m["qvel"][:, 0], rtol=1e-5, atol=1e-4)
  assert abs(nat["success_rate"] - mjx_res["success_rate"]) <= 0.01
  assert abs(nat["mean_return"] - mjx_res["mean_return"]) <= 0.01 * abs(mjx_res["mean_return"])
  assert set(evaluate._public(nat)) == set(evaluate._public(mjx_res))  # the same eval.json fields
  if which == "ppo":
    assert 0.0 < mjx_res["success_rate"]  # a policy that balances some, not a trivial agreement


def test_eval_json_and_the_perturbation_table_of_both_backends(ppo_run):
  exported, path = evaluate.exported_policy(ppo_run, "best")
  export.save_onnx(os.path.join(ppo_run, "policy.onnx"), exported)  # run by onnxruntime beside the npz
  for backend, name in (("mjx", "eval.json"), ("mujoco", "eval_mujoco.json")):
    evaluate.evaluate_run(
      ppo_run, episodes=TABLE_EPISODES, seconds=TABLE_SECONDS, videos=False, backend=backend, perturb=()
    )
    saved = json.load(open(os.path.join(ppo_run, name)))
    assert saved["backend"] == backend and saved["episodes"] == TABLE_EPISODES
    assert set(saved["perturbations"]) == set(perturb_lib.ROWS)
    for row in saved["perturbations"].values():
      assert row["episodes"] == TABLE_EPISODES and 0.0 <= row["success_rate"] <= 1.0
    assert os.path.getsize(os.path.join(ppo_run, f"perturbations_{backend}.png")) > 1000
  assert saved["policy"] == os.path.basename(path)
  assert saved["onnx"]["success_rate"] == saved["success_rate"]
  text = evaluate.format_result(saved)
  assert "latency_2" in text and "mujoco" in text


def test_every_perturbation_acts_alike_in_mjx_and_native_mujoco(ppo_run):
  """The oracle of each perturbation's MJX implementation is native MuJoCo with the modified
  model (masses, damping, gain: ``perturbed_mj_model``; the queue and the push stepped by NumPy)."""
  algo, cfg, env_name, over, params, _ = evaluate.load_run(ppo_run, "best")
  table_over = {**over, **perturb_lib.table_overrides(mjx_envs.make(env_name, **over).config)}
  env = mjx_envs.make(env_name, **table_over)
  pol = policies.make_policy(algo, cfg, env.observation_size, env.action_size, params)
  exported, _ = evaluate.exported_policy(ppo_run, "best")
  plants = perturb_lib.rows(env, TABLE_EPISODES, TABLE_SECONDS, seed=0)
  n_steps = int(round(TABLE_SECONDS / env.dt))  # the table's program of the test above
  trajs = {}
  for name, p in plants.items():
    p = p.replace(obs_noise_scale=np.zeros_like(p.obs_noise_scale))  # NumPy and JAX draw other noise
    _, m = evaluate.rollout(
      env_name, table_over, pol, jax.random.PRNGKey(1), TABLE_EPISODES, n_steps, init="balance_1", perturbation=p
    )
    q0, v0, _ = evaluate.draw_starts(
      mjx_envs.make(env_name, **{**table_over, "init": "balance_1"}), jax.random.PRNGKey(1), TABLE_EPISODES
    )
    n = native_eval.episodes(env, export.numpy_policy(exported), q0, v0, n_steps, perturbation=p)
    # an episode is compared until 5 steps before it ends (near the end rule small differences grow)
    end = m["alive"].sum(axis=1)
    ok = np.arange(n_steps)[None] < end[:, None] - 5
    assert ok.sum() >= 5 * TABLE_EPISODES, name
    np.testing.assert_allclose(n["qpos"][ok], m["qpos"][ok], atol=2e-3, err_msg=name)
    trajs[name] = n["qpos"]
  for name in perturb_lib.ROWS:
    if name not in ("nominal", "obs_noise"):  # the noise row is nominal with the noise off
      assert np.abs(trajs[name] - trajs["nominal"]).max() > 1e-3, f"{name} changed nothing"


def test_gain_and_latency_against_hand_derived_plants():
  """Gain ×g with action a is the nominal plant with action g·a; latency L applies the action
  decided L steps earlier (0 before)."""
  env = mjx_envs.make("cartpole_balance", perturbed=True, max_latency_steps=2)
  nominal = jax.tree.map(np.asarray, env.nominal_perturbation())
  batch = lambda p: jax.tree.map(lambda v: np.asarray(v)[None], p)
  q0, v0 = np.array([[0.1, 0.05]]), np.array([[0.0, 0.2]])
  const = lambda a: lambda obs: np.full((obs.shape[0], 1), a)
  g = nominal.replace(gain_scale=np.float32(1.15))
  a = native_eval.episodes(env, const(0.5), q0, v0, 5, perturbation=batch(g))
  b = native_eval.episodes(env, const(0.575), q0, v0, 5, perturbation=batch(nominal))
  np.testing.assert_allclose(a["qpos"], b["qpos"], atol=1e-12)
  queue = np.zeros((2, 1))
  motors = []
  for t in range(4):
    m, queue = env.applied_action(np.array([float(t + 1)]), queue, 2)
    motors.append(float(m[0]))
  assert motors == [0.0, 0.0, 1.0, 2.0]
  assert list(queue[:, 0]) == [4.0, 3.0]  # newest first


def test_unknown_perturbation_lists_the_valid_ones(tmp_path, capsys):
  with pytest.raises(ValueError, match="latency_2") as e:
    perturb_lib.check_rows(["gravity_x2"])
  assert "gravity_x2" in str(e.value)
  with pytest.raises(SystemExit) as e:
    evaluate.main([str(tmp_path), "--perturb", "nominal,gravity_x2"])
  assert e.value.code == 2
  err = capsys.readouterr().err
  assert "gravity_x2" in err and "pole_mass_x0.8" in err


def test_an_export_of_another_observation_size_is_refused_naming_both_sizes():
  env = mjx_envs.make("double_cartpole_balance")  # 11 observations
  rng = np.random.default_rng(0)
  exported = {
    "activation": "relu",
    "output": "tanh_loc",
    "action_size": 1,
    "obs_mean": np.zeros(6),
    "obs_std": np.ones(6),
    "W0": rng.normal(size=(6, 2)),
    "b0": np.zeros(2),
  }
  with pytest.raises(ValueError, match=r"observation size 6.*observation size 11"):
    evaluate.evaluate_exported("double_cartpole_balance", {}, exported, episodes=2, seconds=0.5)
  assert env.observation_size == 11


def test_latency_observation_and_randomised_plants_in_the_env():
  """The queue's actions are observed newest first; reset draws each plant inside the ranges,
  another key another plant; the default env's state carries nothing of this."""
  assert jax.eval_shape(mjx_envs.make("cartpole_swingup").reset, jax.random.PRNGKey(0)).info == {}
  env = mjx_envs.make("cartpole_swingup_robust")
  c = env.config
  assert env.observation_size == (1 + c.observed_states) * env.sensed_size + c.observed_actions
  p = jax.jit(jax.vmap(lambda k: env.reset(k).info["perturbation"]))(jax.random.split(jax.random.PRNGKey(0), 512))
  assert np.all(p.mass_scale[:, 0] == 1.0)
  assert c.dr_mass_scale[0] - 1e-6 <= p.mass_scale[:, 1:].min() and p.mass_scale[:, 1:].max() <= c.dr_mass_scale[1]
  assert c.dr_damping_scale[0] - 1e-6 <= p.damping_scale.min() and p.damping_scale.max() <= c.dr_damping_scale[1]
  assert set(np.unique(p.latency_steps)) == {0, 1, 2}
  assert np.abs(p.push_force_n).max() <= c.dr_push_force_n and np.std(p.gain_scale) > 0.02
  obs = env.observation(np.array([0.1, 3.0]), np.array([0.0, 0.5]), np.array([[0.3], [-0.7]]))
  plain = mjx_envs.make("cartpole_swingup").observation(np.array([0.1, 3.0]), np.array([0.0, 0.5]))
  n = env.sensed_size
  np.testing.assert_allclose(obs[n : n + 2], [0.3, -0.7])
  np.testing.assert_allclose(obs[:n], plain)


def test_every_episode_draws_its_own_plant_under_brax_auto_reset():
  """Brax's auto-reset restores only the first state's data and obs; the plant is drawn again at
  each episode's first step, and held for the episode. The action-rate penalty sees the
  previous decision of the same episode (0 at its start)."""
  env = mjx_envs.make("cartpole_swingup_robust", episode_seconds=0.2, action_rate_cost=0.5)  # 5 control steps
  wrapped = mjx_envs.wrap_for_training(env)

  def run(keys, actions):
    s = wrapped.reset(keys)

    def body(s, a):
      s = wrapped.step(s, a)
      return s, (s.info["perturbation"].gain_scale, s.metrics["reward/action_rate"])

    return jax.lax.scan(body, s, actions)[1]

  signs = np.array([1.0, -1.0] * 6, np.float32)  # alternating full forces
  acts = np.broadcast_to(signs[:, None, None], (12, 2, 1))
  gains, rate = (np.asarray(v) for v in jax.jit(run)(jax.random.split(jax.random.PRNGKey(0), 2), acts))
  for ep in (gains[0:5], gains[5:10]):
    assert np.all(ep == ep[0])  # one plant per episode
  assert np.all(gains[0] != gains[5]) and np.all(gains[5] != gains[10])  # a new one per episode
  want = -0.5 * np.array([1.0, 4, 4, 4, 4] * 2 + [1.0, 4])  # (a_t - a_{t-1})^2, 0 before an episode's start
  np.testing.assert_allclose(rate[:, 0], want, rtol=1e-6)


def test_observed_states_are_the_past_readings_and_native_mujoco_builds_the_same_observation():
  """With ``observed_states`` the observation carries the sensed part of the last observations,
  newest first (a start repeats its own reading), in MJX and in native MuJoCo alike: one fixed
  policy acting on the whole observation (so a wrong past row changes the actions) gives the same
  trajectories in both backends, under latency, the damping ×2 plant and a push."""
  env = mjx_envs.make("cartpole_swingup", max_latency_steps=2, observed_actions=2, observed_states=2)
  nb = env.sensed_size
  assert nb == 6 and env.observation_size == nb + 2 + 2 * nb
  assert mjx_envs.make("cartpole_swingup").observation_size == 6  # off by default
  for bad in (-1, 1.5, True):
    with pytest.raises(ValueError, match="observed_states"):
      mjx_envs.make("cartpole_swingup", observed_states=bad)
  w = np.random.default_rng(0).normal(size=env.observation_size) * 0.3
  act_np = lambda obs: np.tanh(obs @ w)[:, None]
  B, T = 3, 25
  q0 = np.array([[0.0, 2.5], [0.2, -1.0], [-0.1, 0.3]])
  v0 = np.array([[0.5, 1.0], [0.0, -2.0], [0.3, 0.0]])
  plant = env.nominal_perturbation()
  p = jax.tree.map(lambda v: np.broadcast_to(np.asarray(v), (B, *np.shape(v))).copy(), plant)
  p = p.replace(
    damping_scale=np.full((B, 2), 2.0, np.float32),
    latency_steps=np.array([0, 1, 2], np.int32),
    push_force_n=np.array([0.0, 25.0, -25.0], np.float32),
    push_start_s=np.full(B, 0.4, np.float32),
    push_seconds=np.full(B, 0.1, np.float32),
  )

  def mjx_run(q, v, pp):
    s = env.reset_to(q, v, perturbation=pp)

    def body(s, _):
      a = jnp.tanh(s.obs @ jnp.asarray(w, jnp.float32))[None]
      s2 = env.step(s, a)
      return s2, (s.obs, s2.data.qpos, a)

    return jax.lax.scan(body, s, None, length=T)[1]

  obs, qpos, acts = (np.asarray(x) for x in jax.jit(jax.vmap(mjx_run))(q0, v0, p))
  # the past readings: at a start the start's own reading, later the previous observations' readings
  np.testing.assert_allclose(obs[:, 0, nb + 2 :], np.tile(obs[:, 0, :nb], 2), atol=1e-7)
  np.testing.assert_allclose(obs[:, 5, nb + 2 : 2 * nb + 2], obs[:, 4, :nb], atol=1e-7)
  np.testing.assert_allclose(obs[:, 5, 2 * nb + 2 :], obs[:, 3, :nb], atol=1e-7)
  nat = native_eval.episodes(env, act_np, q0, v0, T, perturbation=p)
  alive = nat["alive"] > 0  # native MuJoCo's episodes are frozen at their end (the rail)
  assert alive[:, :20].all()
  np.testing.assert_allclose(nat["action"][:, :, 0][alive], acts[:, :, 0][alive], atol=2e-3)
  np.testing.assert_allclose(nat["qpos"][alive], qpos[alive], atol=2e-3)
