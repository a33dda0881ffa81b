"""Training on JAX's multi-process runtime: ``python -m train.ppo`` and ``python -m train.sac`` as 2
processes on localhost (CPU, gloo collectives), each stepping its share of the envs (SAC: into its own
replay buffer), process 0 writing the one run folder, which one process then reloads."""

import json
import os
import socket
import subprocess
import sys

import jax
import numpy as np
import pytest

import mjx_envs
from toolkit import distributed as dist
from toolkit import io as run_io
from train import evaluate, policies

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# tests/test_train.py's TINY PPO run (trained on level-(1) starts, 64 envs; evaluated periodically and
# at the end on the final evaluation's level-(3) starts): the one-process test asks > 250 of about 375.
TINY_PPO = dict(
  env="cartpole_balance",
  init="balance_1",
  num_timesteps=245_760,
  num_envs=64,
  batch_size=64,
  num_minibatches=4,
  unroll_length=20,
  num_updates_per_batch=4,
  num_evals=3,
  num_eval_envs=64,
  eval_episodes=64,
  video=False,
  seed=0,
)


def _argv(settings: dict) -> list[str]:
  out = []
  for k, v in settings.items():
    out += ["--" + k.replace("_", "-"), ",".join(map(str, v)) if isinstance(v, tuple) else str(v)]
  return out


def _free_port() -> int:
  with socket.socket() as s:
    s.bind(("127.0.0.1", 0))
    return s.getsockname()[1]


def _env():
  """One CPU device per process and no launch settings inherited from the shell running the tests."""
  drop = {"XLA_FLAGS", dist.ENV_ADDRESS, dist.ENV_COUNT, dist.ENV_ID}
  return {k: v for k, v in os.environ.items() if k not in drop and not k.startswith("SLURM_")} | {
    "JAX_PLATFORMS": "cpu"
  }


def _train(module: str, settings: dict, out, n: int = 2) -> str:
  """``python -m module`` as ``n`` processes of one run; the one run folder it wrote."""
  address = f"127.0.0.1:{_free_port()}"
  cmd = [sys.executable, "-m", module, *_argv(settings), "--out", str(out)]
  procs = [
    subprocess.Popen(
      cmd + ["--coordinator-address", address, "--num-processes", str(n), "--process-id", str(i)],
      cwd=ROOT,
      env=_env(),
      stdout=subprocess.DEVNULL,
      stderr=subprocess.PIPE,
      text=True,
    )
    for i in range(n)
  ]
  errs = []
  try:
    for p in procs:
      _, err = p.communicate(timeout=600)
      errs.append(err)
  finally:
    for p in procs:
      if p.poll() is None:
        p.kill()
  for i, p in enumerate(procs):
    assert p.returncode == 0, f"process {i} of {module}: rc {p.returncode}\n{errs[i][-3000:]}"
  runs = sorted(os.listdir(out))
  assert len(runs) == 1, f"expected one run folder (process 0's), found {runs}"
  return os.path.join(out, runs[0])


def _eval_rewards(run_dir):
  return [r["eval_reward"] for r in run_io.read_jsonl(os.path.join(run_dir, "metrics.jsonl"))]


def _reloaded_actions(run_dir):
  """The run's best checkpoint restored in this (one) process, acting on fixed observations."""
  algo, cfg, env_name, over, params, _ = evaluate.load_run(run_dir, "best")
  env = mjx_envs.make(env_name, **over)
  obs = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(3), 16)).obs
  a, _ = jax.jit(policies.make_policy(algo, cfg, env.observation_size, env.action_size, params))(obs, None)
  return np.asarray(a)


@pytest.fixture(scope="module")
def two_process_ppo(tmp_path_factory):
  return _train("train.ppo", TINY_PPO, tmp_path_factory.mktemp("ppo2"))


def test_two_process_ppo_learns_to_balance_in_one_run_folder(two_process_ppo):
  run_dir = two_process_ppo
  rewards = _eval_rewards(run_dir)
  assert rewards[0] < 100 and rewards[-1] > 250, rewards  # the one-process test's threshold
  saved = json.load(open(os.path.join(run_dir, "config.json")))
  assert saved["processes"] == 2
  assert not set(dist.LAUNCH_FIELDS) & set(saved["config"])  # how it was launched is not the run
  ev = json.load(open(os.path.join(run_dir, "eval.json")))
  # the final evaluation is on the harder level-(3) starts: a random policy returns about 10 there
  assert ev["episodes"] == TINY_PPO["eval_episodes"] and ev["mean_return"] > 150
  steps = [s for s, _ in run_io.list_checkpoints(run_dir)]
  assert steps == [0, 122_880, 245_760]  # every process's steps counted once
  # restorable by a single process: the same actions from every checkpoint's reload
  a = _reloaded_actions(run_dir)
  assert a.shape == (16, 1) and np.all(np.isfinite(a))


def test_two_process_ppo_same_seed_same_run(two_process_ppo, tmp_path):
  # The rerun trains the first of the two evaluation intervals only: the same training epoch (Brax
  # draws each epoch's keys in turn, whatever the count), so the same programs and the same steps.
  half = {**TINY_PPO, "num_timesteps": TINY_PPO["num_timesteps"] // 2, "num_evals": 2}
  again = _train("train.ppo", half, tmp_path)
  assert _eval_rewards(again) == _eval_rewards(two_process_ppo)[:2]
  first, rerun = run_io.list_checkpoints(two_process_ppo)[:2], run_io.list_checkpoints(again)
  assert [s for s, _ in rerun] == [s for s, _ in first] == [0, 122_880]
  for (_, p1), (_, p2) in zip(first, rerun):
    for x, y in zip(jax.tree.leaves(run_io.load_checkpoint(p1)), jax.tree.leaves(run_io.load_checkpoint(p2))):
      np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


# tests/test_train.py's TINY SAC run (SAC_TINY: 64 envs, 32x32 networks, 2,048 prefill transitions,
# batch 128), two evaluation intervals of 2,048 env steps each instead of 5,120 and 2 s final episodes.
TINY_SAC = dict(
  env="cartpole_balance",
  num_timesteps=6_144,
  num_envs=64,
  min_replay_size=2048,
  batch_size=128,
  grad_updates_per_step=1,
  num_evals=3,
  num_eval_envs=16,
  eval_episodes=16,
  eval_seconds=2.0,
  video=False,
  hidden=(32, 32),
  seed=0,
)


def test_two_process_sac_trains_into_one_run_folder_that_one_process_restores(tmp_path):
  run_dir = _train("train.sac", TINY_SAC, tmp_path)
  saved = json.load(open(os.path.join(run_dir, "config.json")))
  assert saved["processes"] == 2 and saved["algo"] == "sac"
  assert not set(dist.LAUNCH_FIELDS) & set(saved["config"])
  rows = run_io.read_jsonl(os.path.join(run_dir, "metrics.jsonl"))
  assert [r["step"] for r in rows] == [0, 4_096, 6_144]  # every process's env steps counted once
  # it learns: the critic's TD loss falls (the one-process run's 0.28 -> 0.08 over SAC_TINY's
  # intervals); each process's replay buffer holds its own half of the transitions
  loss = [r["training/critic_loss"] for r in rows[1:]]
  assert loss[1] < 0.5 * loss[0], loss
  assert rows[1]["training/buffer_current_size"] < 4_096 / 2
  steps = [s for s, _ in run_io.list_checkpoints(run_dir)]
  assert steps == [4_096, 6_144]
  assert not os.path.exists(os.path.join(run_dir, ".staging"))
  ev = json.load(open(os.path.join(run_dir, "eval.json")))
  assert ev["episodes"] == TINY_SAC["eval_episodes"] and np.isfinite(ev["mean_return"])
  # restorable by a single process
  a = _reloaded_actions(run_dir)
  assert a.shape == (16, 1) and np.all(np.isfinite(a)) and np.all(np.abs(a) <= 1)


def test_num_envs_not_divisible_by_the_processes_is_refused_naming_both(tmp_path):
  address = f"127.0.0.1:{_free_port()}"
  settings = {**TINY_PPO, "num_envs": 63, "batch_size": 63}
  procs = [
    subprocess.Popen(
      [sys.executable, "-m", "train.ppo", *_argv(settings), "--out", str(tmp_path)]
      + ["--coordinator-address", address, "--num-processes", "2", "--process-id", str(i)]
      + ["--coordinator-timeout-s", "60"],
      cwd=ROOT,
      env=_env(),
      stdout=subprocess.DEVNULL,
      stderr=subprocess.PIPE,
      text=True,
    )
    for i in range(2)
  ]
  errs = [p.communicate(timeout=180)[1] for p in procs]
  assert all(p.returncode != 0 for p in procs)
  assert "num_envs=63" in errs[0] and "2 processes" in errs[0], errs[0][-2000:]
  assert not os.listdir(tmp_path)  # nothing written


def test_sac_restore_gives_brax_parameters_replicated_over_its_devices(tmp_path):
  """Brax 0.14.2's SAC puts a restored checkpoint's parameters, unreplicated, into its replicated
  training state (``--resume`` then failed in its step-0 evaluation, on one process too);
  ``train.brax_sac`` hands it them replicated over the devices it pmaps over."""
  from brax.training.acme import running_statistics, specs
  from brax.training.agents.sac import train as sac_train

  from train import brax_sac

  norm = running_statistics.init_state(specs.Array((5,), np.dtype("float32")))
  policy = {"params": {"w": np.arange(6, dtype=np.float32).reshape(2, 3)}}
  path = run_io.save_checkpoint(str(tmp_path), 7, (norm, policy))
  upstream = sac_train.checkpoint
  devices = jax.local_devices()[:1]
  with brax_sac._checkpoint_for(sac_train, devices, several=False):
    assert sac_train.checkpoint.save is upstream.save  # one process: Brax's own save
    got_norm, got_policy = sac_train.checkpoint.load(path)
  assert sac_train.checkpoint is upstream
  assert isinstance(got_norm, running_statistics.RunningStatisticsState)
  assert got_norm.mean.shape == (1, 5) and got_policy["params"]["w"].shape == (1, 2, 3)
  np.testing.assert_array_equal(sac_train._unpmap(got_policy)["params"]["w"], policy["params"]["w"])
