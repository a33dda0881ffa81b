"""Training shell: a tiny PPO run really learns; checkpoints, resume, config, CLI errors."""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time

import jax
import numpy as np
import pytest

from toolkit import cli
from toolkit import io as run_io
from train import evaluate, policies, ppo, sac

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# Small enough to compile and train within the test budget, big enough to learn.
TINY = dict(
  env="cartpole_balance",
  num_timesteps=245_760,
  num_envs=64,
  batch_size=64,
  num_minibatches=4,
  unroll_length=20,
  num_updates_per_batch=4,
  num_evals=3,
  # the periodic evaluation's batch = the final evaluation's episodes: one rollout program for both
  num_eval_envs=64,
  eval_episodes=64,
  video=False,
  init="balance_1",
  seed=0,
)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
  out = tmp_path_factory.mktemp("runs")
  cfg = dataclasses.replace(ppo.defaults_for("cartpole_balance"), out=str(out), **TINY)
  return cfg, ppo.train_ppo(cfg, quiet=True)


def test_short_ppo_run_learns_to_balance(tiny_run):
  _cfg, res = tiny_run
  rows = run_io.read_jsonl(os.path.join(res.run_dir, "metrics.jsonl"))
  first, last = rows[0]["eval_reward"], rows[-1]["eval_reward"]
  # A random policy keeps level-(1) starts up for ~1 s (reward ≈ 20); the
  # 15 s maximum is ≈ 375. The threshold needs a policy that balances.
  assert first < 100
  assert last > 250, f"eval reward {first:.1f} -> {last:.1f}"
  assert res.eval["mean_return"] > 250


def test_run_folder_is_complete(tiny_run):
  cfg, res = tiny_run
  files = set(os.listdir(res.run_dir))
  assert {"config.json", "metrics.jsonl", "reward_curve.png", "eval.json", "checkpoints"} <= files
  ev = json.load(open(os.path.join(res.run_dir, "eval.json")))
  for k in ("success_rate", "episodes", "mean_return", "median_time_to_upright_s", "action_jitter"):
    assert k in ev
  assert ev["episodes"] == 64
  assert ev["early_stop"] is None  # no stop rule in TINY: it trained num_timesteps
  steps = [s for s, _ in run_io.list_checkpoints(res.run_dir)]
  rows = run_io.read_jsonl(os.path.join(res.run_dir, "metrics.jsonl"))
  assert steps == [r["step"] for r in rows] and len(steps) == cfg.num_evals
  for r in rows:  # the periodic evaluation is the final evaluation's protocol, on its own starts
    assert r["eval/episodes"] == cfg.num_eval_envs and 0.0 <= r["eval/success_rate"] <= 1.0
    assert r["eval_reward"] == r["eval/episode_reward"] and "early_stop" not in r
  assert not [n for n in os.listdir(os.path.join(res.run_dir, "checkpoints")) if n.startswith(".")]


def test_periodic_and_final_evaluations_are_one_compiled_program(tiny_run):
  """Every periodic evaluation (the weights on the trainer's device) and the final one (restored
  from the checkpoint) ran one compiled rollout."""
  import mjx_envs
  from train import rollout

  cfg, res = tiny_run
  env = mjx_envs.make(cfg.env, init=cfg.init)
  pol = policies.make_policy("ppo", cfg, env.observation_size, env.action_size, res.params)
  key = rollout.hoisted_step(pol, env.observation_size)[0].structure_key
  progs = [prog for k, (_, prog) in rollout._PROGRAMS.items() if k[1] == key]
  assert len(progs) == 1 and progs[0].run._cache_size() == 1


def test_config_json_reloads_to_equal_config(tiny_run):
  cfg, res = tiny_run
  saved = json.load(open(os.path.join(res.run_dir, "config.json")))
  assert saved["algo"] == "ppo"
  assert cli.from_dict(ppo.PPOConfig, saved["config"]) == cfg
  assert saved["env_config"]["init"] == "balance_1"


def test_checkpoint_reloads_to_identical_actions(tiny_run):
  cfg, res = tiny_run
  # the final evaluation scored (and returned) the best checkpoint
  algo, cfg2, env_name, over, params, _step = evaluate.load_run(res.run_dir, res.eval["checkpoint_step"])
  import mjx_envs

  env = mjx_envs.make(env_name, **over)
  p_mem = policies.make_policy("ppo", cfg, env.observation_size, 1, res.params)
  p_disk = policies.make_policy(algo, cfg2, env.observation_size, 1, params)
  obs = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(5), 64)).obs  # jitted: one compile
  a1, _ = jax.jit(p_mem)(obs, jax.random.PRNGKey(0))
  a2, _ = jax.jit(p_disk)(obs, jax.random.PRNGKey(0))
  np.testing.assert_array_equal(np.asarray(a1), np.asarray(a2))
  assert np.asarray(a1).std() > 0  # the policy depends on the state


def test_resume_keeps_the_step_counter(tiny_run, tmp_path):
  import shutil

  cfg, res = tiny_run
  run_dir = str(tmp_path / "run")
  shutil.copytree(res.run_dir, run_dir)
  # Pretend the run was killed after its second evaluation.
  ckpts = run_io.list_checkpoints(run_dir)
  keep_step = ckpts[1][0]
  shutil.rmtree(ckpts[-1][1])
  rows = run_io.read_jsonl(os.path.join(run_dir, "metrics.jsonl"))
  with open(os.path.join(run_dir, "metrics.jsonl"), "w") as f:
    for r in rows[:2]:
      f.write(json.dumps(r) + "\n")
    f.write('{"step": 9')  # a line cut by the kill
  # The command line's training settings give way to the run's saved ones (another network here:
  # restoring the checkpoint into it would fail).
  resumed = dataclasses.replace(cfg, resume=run_dir, out="ignored", policy_hidden=(8,), learning_rate=1.0)
  r2 = ppo.train_ppo(resumed, quiet=True)
  assert json.load(open(os.path.join(run_dir, "config.json")))["config"]["policy_hidden"] == list(cfg.policy_hidden)
  steps = [r["step"] for r in run_io.read_jsonl(os.path.join(run_dir, "metrics.jsonl"))]
  assert steps[:2] == [0, keep_step]
  assert steps == sorted(steps) and steps[-1] >= cfg.num_timesteps
  assert run_io.latest_checkpoint(run_dir)[0] == steps[-1]
  assert r2.eval["last_step"] == steps[-1]
  best = max(run_io.read_jsonl(os.path.join(run_dir, "metrics.jsonl")), key=lambda r: (r["eval_reward"], r["step"]))
  assert r2.eval["checkpoint_step"] == best["step"]


def test_stop_rule_ends_training_at_the_first_evaluation_that_meets_it(tiny_run, tmp_path):
  """Same seed, same run: with a stop rule the fixture's run is cut at the first periodic evaluation
  whose success reaches the rule, and the run folder says why."""
  cfg, res = tiny_run
  rows = run_io.read_jsonl(os.path.join(res.run_dir, "metrics.jsonl"))
  rate = rows[1]["eval/success_rate"]
  assert rows[0]["eval/success_rate"] < rate  # the untrained policy does not meet the rule
  stopped = ppo.train_ppo(dataclasses.replace(cfg, out=str(tmp_path), stop_success_rate=rate), quiet=True)
  rows2 = run_io.read_jsonl(os.path.join(stopped.run_dir, "metrics.jsonl"))
  assert [r["step"] for r in rows2] == [r["step"] for r in rows[:2]]
  assert [r["eval_reward"] for r in rows2] == [r["eval_reward"] for r in rows[:2]]  # the same run, cut
  assert rows2[-1]["early_stop"] == 1.0
  assert [s for s, _ in run_io.list_checkpoints(stopped.run_dir)] == [r["step"] for r in rows2]
  saved = json.load(open(os.path.join(stopped.run_dir, "eval.json")))
  stop = saved["early_stop"]
  assert stop["step"] == rows[1]["step"] and stop["success_rate"] == rate and stop["stop_success_rate"] == rate
  assert stop["num_timesteps"] == cfg.num_timesteps and "success" in stop["reason"]
  assert saved["last_step"] == rows[1]["step"] and saved["checkpoint_step"] in (0, rows[1]["step"])


def test_batched_evaluation_equals_each_test_run_alone(tiny_run):
  """The final evaluation's one program (tests stacked, run in batches of the periodic evaluation,
  longer tests as consecutive chunks, tests on the same starts simulated once) scores every test as
  its own rollout does."""
  cfg, res = tiny_run
  import mjx_envs

  env = mjx_envs.make(cfg.env, init=cfg.init)
  policy = policies.make_policy("ppo", cfg, env.observation_size, env.action_size, res.params)
  over = {"init": cfg.init}
  tests = {
    "long": evaluate.Test("balance_3", 30.0, 7, 40),
    "short": evaluate.Test("balance_3", 15.0, 7, 40),  # the first half of "long"
    "other": evaluate.Test("balance_1", 30.0, 8, 40),
  }
  # batches of 64 episodes x 15 s (the run's periodic and final evaluation program): 80 rows, padded to 128
  got = evaluate.evaluate_tests(cfg.env, over, policy, tests, batch=cfg.num_eval_envs, chunk_test="short")
  alone = {
    k: evaluate.evaluate_policy(cfg.env, over, policy, episodes=40, init=t.init, seconds=t.seconds, seed=t.seed)
    for k, t in tests.items()
    if k != "short"
  }
  half = int(round(15.0 / env.dt))
  ref = alone["long"]
  short = {k: v if k == "qpos0" else v[:, :half] for k, v in ref["_traj"].items()}
  alone["short"] = {**evaluate.score(cfg.env, ref["_env"], short), "_traj": short}
  for k in tests:
    a, b = got[k], alone[k]
    np.testing.assert_array_equal(a["_success"], b["_success"])
    np.testing.assert_allclose(a["_returns"], b["_returns"], rtol=1e-5)
    np.testing.assert_array_equal(a["_traj"]["qpos0"], b["_traj"]["qpos0"])  # the same starts
    assert a["_traj"]["qpos"].shape == b["_traj"]["qpos"].shape
    np.testing.assert_allclose(a["_traj"]["qpos"], b["_traj"]["qpos"], atol=1e-4)
    for f in ("success_rate", "episodes", "seconds", "rail_rate", "terminated_rate"):
      assert a[f] == b[f], (k, f)
  assert got["long"]["seconds"] == 30.0 and got["short"]["seconds"] == 15.0
  assert 0.0 < got["long"]["success_rate"]  # a policy that balances some: not a trivial agreement


def _tiny_argv(**over):
  """TINY as CLI flags: the CLI runs compile the fixture's programs (the persistent cache serves them)."""
  argv = []
  for k, v in {**TINY, **over}.items():
    argv += ["--" + k.replace("_", "-"), ",".join(map(str, v)) if isinstance(v, tuple) else str(v)]
  return argv


# One of TINY's evaluation intervals, in env steps (Brax PPO runs whole epochs of
# batch_size * num_minibatches * unroll_length steps).
TINY_INTERVAL = TINY["num_timesteps"] // (TINY["num_evals"] - 1)


def test_sigkill_loses_at_most_one_interval_and_no_half_checkpoint(tmp_path):
  out = tmp_path / "runs"
  # TINY's epoch (same shapes, same steps per evaluation), ten evaluation intervals long.
  cmd = [sys.executable, "-m", "train.ppo", "--out", str(out)]
  cmd += _tiny_argv(num_timesteps=10 * TINY_INTERVAL, num_evals=11)
  proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
  try:
    deadline = time.time() + 400
    run_dir = None
    while time.time() < deadline:
      runs = list(out.glob("*")) if out.exists() else []
      if runs and len(run_io.list_checkpoints(str(runs[0]))) >= 3:
        run_dir = str(runs[0])
        break
      time.sleep(0.2)
    assert run_dir, "no checkpoints appeared"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
  finally:
    if proc.poll() is None:
      proc.kill()
  ckpts = run_io.list_checkpoints(run_dir)
  for _step, path in ckpts:  # every checkpoint in place is whole
    policies.restore_params(run_io.load_checkpoint(path))
  rows = run_io.read_jsonl(os.path.join(run_dir, "metrics.jsonl"))
  assert rows and ckpts[-1][0] >= rows[-1]["step"] - TINY_INTERVAL  # at most one interval lost


@pytest.mark.parametrize(
  "argv, field",
  [
    (["--num-envs", "0"], "num_envs"),
    (["--discounting", "1.5"], "discounting"),
    (["--env", "cartpole_swingup_v9"], "cartpole_balance"),  # lists the valid names
    (["--init", "nowhere"], "init"),
    (["--batch-size", "100", "--num-envs", "256"], "multiple of num_envs"),
    (["--num-timesteps", "ten"], "num-timesteps"),
    (["--stop-success-rate", "1.5"], "stop_success_rate"),
    (["--env", "cartpole_swingup_dmc", "--stop-success-rate", "0.9"], "no success rule"),
  ],
)
def test_bad_cli_values_fail_fast_with_the_field(argv, field, capsys):
  t = time.perf_counter()
  with pytest.raises(SystemExit) as e:
    ppo.main(argv)
  assert e.value.code == 2
  assert field in capsys.readouterr().err
  assert time.perf_counter() - t < 5  # before any compile


def test_help_lists_every_field_with_its_meaning(capsys):
  with pytest.raises(SystemExit):
    ppo.main(["--env", "cartpole_swingup", "--help"])
  text = capsys.readouterr().out
  for f in dataclasses.fields(ppo.PPOConfig):
    assert "--" + f.name.replace("_", "-") in text
  assert "3000000" in text  # the env's tuned default (train/defaults.py) is what --help shows
  with pytest.raises(SystemExit):
    sac.main(["--help"])
  text = capsys.readouterr().out
  for f in dataclasses.fields(sac.SACConfig):
    assert "--" + f.name.replace("_", "-") in text


def test_atomic_json_leaves_no_half_file(tmp_path):
  p = tmp_path / "x.json"
  run_io.write_json(str(p), {"a": 1})
  with pytest.raises(TypeError):
    run_io.write_json(str(p), {"a": object()})
  assert json.load(open(p)) == {"a": 1}
  assert os.listdir(tmp_path) == ["x.json"]
  q = tmp_path / "x.npy"
  run_io.write_npy(str(q), np.arange(3.0))
  with pytest.raises(ValueError):
    run_io.write_npy(str(q), np.array([{"a": 1}], dtype=object))  # object arrays are refused
  np.testing.assert_array_equal(np.load(q), [0.0, 1.0, 2.0])
  assert sorted(os.listdir(tmp_path)) == ["x.json", "x.npy"]


def test_same_command_runs_on_two_devices(tmp_path):
  """Brax pmaps over every local device; two forced CPU devices stand in for two GPUs."""
  env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
  code = (
    "import jax, json, sys; assert jax.local_device_count() == 2, jax.devices();"
    "from train import ppo; sys.exit(ppo.main(sys.argv[1:]))"
  )
  cmd = [
    sys.executable,
    "-c",
    code,
    "--env",
    "cartpole_balance",
    "--out",
    str(tmp_path),
    "--num-timesteps",
    "81920",
    "--num-envs",
    "64",
    "--batch-size",
    "64",
    "--num-minibatches",
    "4",
    "--unroll-length",
    "20",
    "--num-updates-per-batch",
    "2",
    "--num-evals",
    "2",
    "--num-eval-envs",
    "16",
    "--eval-episodes",
    "16",
    "--video",
    "false",
  ]
  p = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
  assert p.returncode == 0, p.stderr[-3000:]
  (run_dir,) = list(tmp_path.glob("cartpole_balance-ppo-*"))
  ev = json.load(open(run_dir / "eval.json"))
  assert ev["checkpoint_step"] >= 81920
  assert "success" in p.stdout and str(run_dir) in p.stdout


SAC_TINY = dict(
  num_timesteps=12_288,
  num_envs=64,
  min_replay_size=2048,
  batch_size=128,
  grad_updates_per_step=1,
  num_evals=3,
  num_eval_envs=16,
  eval_episodes=16,
  video=False,
  hidden=(32, 32),
)


def test_sac_run_from_the_default_relative_out_writes_a_complete_folder(tmp_path, monkeypatch, capsys):
  """As a user types it: from a project root, with the default relative ``--out runs``.

  Brax's SAC hands its staging folder to orbax, which refuses relative paths."""
  monkeypatch.chdir(tmp_path)
  argv = ["--env", "cartpole_balance"]
  for k, v in SAC_TINY.items():
    argv += ["--" + k.replace("_", "-"), ",".join(map(str, v)) if isinstance(v, tuple) else str(v)]
  assert sac.main(argv) == 0
  (run_dir,) = (tmp_path / "runs").glob("cartpole_balance-sac-*")
  run_dir = str(run_dir)
  assert run_dir in capsys.readouterr().out
  steps = [s for s, _ in run_io.list_checkpoints(run_dir)]
  assert len(steps) == 2 and steps[-1] >= 12_288 - 2048
  assert not os.path.exists(os.path.join(run_dir, ".staging"))
  algo, cfg2, *_, _params, step = evaluate.load_run(run_dir)
  cfg = dataclasses.replace(sac.defaults_for("cartpole_balance"), **SAC_TINY)
  assert algo == "sac" and cfg2 == cfg and cfg2.out == "runs" and step == steps[-1]
  assert json.load(open(os.path.join(run_dir, "eval.json")))["episodes"] == 16
  _assert_export_matches(run_dir, "last")


def test_dmc_evaluation_reports_the_return_not_a_success_rate(tmp_path):
  """The report's success rule does not cover DMC's swing-up: eval.json and the summary say so."""
  from brax.training.acme import running_statistics, specs

  import mjx_envs

  env = mjx_envs.make("cartpole_swingup_dmc")
  cfg = dataclasses.replace(ppo.defaults_for("cartpole_swingup_dmc"), policy_hidden=(4,), value_hidden=(4,))
  nets = policies.ppo_networks(cfg, env.observation_size, env.action_size)
  k1, k2 = jax.random.split(jax.random.PRNGKey(0))
  norm = running_statistics.init_state(specs.Array((env.observation_size,), np.dtype("float32")))
  params = (norm, nets.policy_network.init(k1), nets.value_network.init(k2))
  run_dir = str(tmp_path / "run")
  run_io.save_checkpoint(run_dir, 0, params)
  run_io.write_json(
    os.path.join(run_dir, "config.json"),
    {"algo": "ppo", "config": cli.to_dict(cfg), "env": cfg.env, "env_overrides": {}},
  )
  res = evaluate.evaluate_run(run_dir, episodes=4, seconds=1.0, videos=False, checkpoint="last")
  saved = json.load(open(os.path.join(run_dir, "eval.json")))
  assert saved["success_rate"] is None and res["success_rate"] is None
  assert saved["median_time_to_upright_s"] is None and np.isfinite(saved["mean_return"])
  text = evaluate.format_result(res)
  assert "success" not in text.replace("no success rule", "") and "mean return" in text


def _assert_export_matches(run_dir, which):
  """The NumPy export gives the JAX policy's deterministic action to 1e-5."""
  import mjx_envs
  from train import export

  algo, cfg, env_name, over, params, _ = evaluate.load_run(run_dir, which)
  env = mjx_envs.make(env_name, **over)
  pol = policies.make_policy(algo, cfg, env.observation_size, env.action_size, params)
  obs = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(3), 256)).obs  # jitted: one compile
  obs = obs * np.linspace(0.5, 3.0, 256)[:, None]  # also off the training distribution
  a_jax = np.asarray(jax.jit(pol)(obs, jax.random.PRNGKey(0))[0])
  path = export.export_run(run_dir, checkpoint=which)
  a_np = export.numpy_policy(export.load(path))(np.asarray(obs))
  assert a_np.shape == a_jax.shape and np.abs(a_jax).max() > 0.05
  np.testing.assert_allclose(a_np, a_jax, atol=1e-5)
  # the ONNX model written from the same arrays, run by onnxruntime
  import onnxruntime as ort

  onnx_path = os.path.join(run_dir, "policy.onnx")
  export.save_onnx(onnx_path, export.load(path))
  sess = ort.InferenceSession(onnx_path, providers=["CPUExecutionProvider"])
  a_onnx = sess.run(["action"], {"obs": np.asarray(obs, np.float32)})[0]
  assert a_onnx.shape == a_jax.shape
  np.testing.assert_allclose(a_onnx, a_jax, atol=1e-5)


def test_numpy_export_gives_the_same_actions(tiny_run):
  _, res = tiny_run
  _assert_export_matches(res.run_dir, str(res.eval["checkpoint_step"]))


def test_best_checkpoint_skips_evaluations_with_nan_episodes(tmp_path):
  """A NaN-ended episode scores 0 and would beat any real policy on a negative reward."""
  for step in (100, 200, 300):
    run_io.save_checkpoint(str(tmp_path), step, {"w": np.full(2, float(step))})
  rows = [
    {"step": 100, "eval_reward": -900.0, "eval/episode_end/nan": 0.0},
    {"step": 200, "eval_reward": 0.0, "eval/episode_end/nan": 1.0},
    {"step": 300, "eval_reward": -500.0, "eval/episode_end/nan": 0.0},
  ]
  for r in rows:
    run_io.append_jsonl(os.path.join(tmp_path, "metrics.jsonl"), r)
  assert evaluate.pick_checkpoint(str(tmp_path), "best")[0] == 300


def test_checkpoint_loads_from_a_relative_path(tmp_path, monkeypatch):
  """train.reproduce's default runs_dir is relative; orbax alone refuses relative paths."""
  run_io.save_checkpoint(str(tmp_path / "run"), 7, {"w": np.arange(3.0)})
  monkeypatch.chdir(tmp_path)
  _, path = evaluate.pick_checkpoint("run", "last")
  assert not os.path.isabs(path)
  np.testing.assert_array_equal(run_io.load_checkpoint(path)["w"], np.arange(3.0))


def test_action_repeat_policy_holds_each_decision_like_brax_training():
  """``with_action_repeat`` in train.evaluate's rollout = a hand-written loop that decides
  on the observation after every ``k`` steps and sums the rewards in between (what
  Brax's EpisodeWrapper does for ``action_repeat``)."""
  import jax.numpy as jnp

  import mjx_envs

  env = mjx_envs.make("cartpole_swingup_dmc")
  w = jnp.linspace(-1.0, 1.0, env.observation_size)
  inner = lambda obs, key: (jnp.tanh(obs @ w + 0.3)[..., None], {})
  assert policies.with_action_repeat(inner, 1, 1) is inner
  k, decisions = 4, 12
  pol = policies.with_action_repeat(inner, k, 1)
  q0, v0 = jnp.array([0.1, 3.0]), jnp.array([0.0, 0.5])
  out = evaluate._rollout_fn(env, pol, k * decisions)(q0[None], v0[None], jax.random.split(jax.random.PRNGKey(0), 1))
  acts = np.asarray(out["action"][0, :, 0]).reshape(decisions, k)
  rews = np.asarray(out["reward"][0]).reshape(decisions, k).sum(axis=1)
  step = jax.jit(env.step)
  s = env.reset_to(q0, v0)
  for d in range(decisions):
    a = inner(s.obs, None)[0]
    r = 0.0
    for _ in range(k):
      s = step(s, a)
      r += float(s.reward)
    np.testing.assert_allclose(acts[d], float(a[0]), atol=1e-6)  # held for k steps
    np.testing.assert_allclose(rews[d], r, rtol=1e-5, atol=1e-5)
  assert len(set(np.round(acts[:, 0], 6))) > 3  # the decisions do change


def test_sac_action_repeat_is_checked_and_exported(capsys):
  with pytest.raises(SystemExit):
    sac.main(["--action-repeat", "0"])
  assert "action_repeat" in capsys.readouterr().err
  from train import export

  cfg = dataclasses.replace(sac.defaults_for("cartpole_swingup_dmc"), hidden=(8,))
  assert cfg.action_repeat == 4  # the DMC default (train/defaults.py, BENCHMARKS.md)
  from brax.training.agents.sac import networks as sac_nets

  import mjx_envs

  env = mjx_envs.make("cartpole_swingup_dmc")
  nets = policies.sac_networks(cfg, env.observation_size, env.action_size)
  pol_params = nets.policy_network.init(jax.random.PRNGKey(0))
  from brax.training.acme import running_statistics, specs

  norm = running_statistics.init_state(specs.Array((env.observation_size,), np.dtype("float32")))
  del sac_nets
  assert export.export_params("sac", cfg, (norm, pol_params))["action_repeat"] == 4
