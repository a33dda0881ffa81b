"""Balance at its ceiling: the curriculum entry point, the action scale, the policy against the oracle."""

import dataclasses
import importlib.util
import json
import os

import jax
import numpy as np
import pytest

import mjx_envs
from toolkit import io as run_io
from train import action_scale as scale_lib
from train import common, curriculum, ppo

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _bench():
  path = os.path.join(REPO, "bench", "balance_feasibility.py")
  spec = importlib.util.spec_from_file_location("balance_feasibility", path)
  mod = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(mod)
  return mod


def test_curriculum_trains_levels_in_order_each_warm_started(tmp_path, monkeypatch):
  """Levels (1) -> (3) in order, each from the previous level's params; the last in the run shell,
  its steps counted after the earlier levels'; the run folder says algo curriculum, init balance_3."""
  from brax.training.agents.ppo import train as brax_train

  calls = []

  def fake_train(environment, num_timesteps, restore_params, progress_fn, seed, **kw):
    calls.append((environment.config.init, num_timesteps, restore_params, seed))
    progress_fn(0, {"training/x": 1.0})
    progress_fn(num_timesteps, {"training/x": 2.0})
    return None, ("norm", f"policy@{environment.config.init}", "value"), {}

  monkeypatch.setattr(brax_train, "train", fake_train)
  monkeypatch.setattr(common.Run, "finish", lambda self, params: common.TrainResult(self.run_dir, {}, params))
  cfg = dataclasses.replace(
    curriculum.defaults_for("cartpole_balance"), out=str(tmp_path), level_steps=1000, num_timesteps=5000
  )
  res = curriculum.train_curriculum(cfg, quiet=True)
  assert [c[0] for c in calls] == ["balance_1", "balance_2", "balance_3"]
  assert [c[1] for c in calls] == [1000, 1000, 3000]
  assert [c[2] for c in calls] == [None, ("norm", "policy@balance_1", "value"), ("norm", "policy@balance_2", "value")]
  assert len({c[3] for c in calls}) == 3  # every level its own env randomness
  assert res.params[1] == "policy@balance_3"
  with open(os.path.join(res.run_dir, "config.json")) as f:
    saved = json.load(f)
  assert saved["algo"] == "curriculum" and saved["config"]["init"] == "balance_3"
  rows = run_io.read_jsonl(os.path.join(res.run_dir, "curriculum_metrics.jsonl"))
  assert [(r["level"], r["step"]) for r in rows] == [
    ("balance_1", 0),
    ("balance_1", 1000),
    ("balance_2", 1000),
    ("balance_2", 2000),
  ]
  # the run shell's rows count every level's steps
  assert [r["step"] for r in run_io.read_jsonl(os.path.join(res.run_dir, "metrics.jsonl"))] == [5000]


@pytest.mark.parametrize(
  "change, field",
  [
    (dict(levels="balance_1,no_such_level"), "levels"),
    (dict(levels=" , "), "levels"),
    (dict(level_steps=0), "level_steps"),
    (dict(level_steps=400_000, num_timesteps=800_000), "level_steps"),
    (dict(init="balance_1"), "init"),
  ],
)
def test_curriculum_config_errors_name_the_field(change, field):
  cfg = dataclasses.replace(curriculum.defaults_for("cartpole_balance"), **change)
  with pytest.raises(ValueError, match=field):
    cfg.validate()


def test_curriculum_run_folder_reloads_as_a_ppo_policy():
  """train.evaluate finds the curriculum's config class and its PPO policy through train.policies."""
  from train import policies

  cfg = curriculum.defaults_for("cartpole_balance")
  assert policies.algo_module("curriculum").CONFIG_CLS is curriculum.CurriculumConfig
  # PPO's tuned defaults for the task, the report's levels
  assert cfg.num_timesteps == ppo.defaults_for("cartpole_balance").num_timesteps
  assert cfg.level_names() == ("balance_1", "balance_2", "balance_3")


def test_feasibility_bench_draws_the_evaluation_starts_and_compares_by_index(capsys):
  from train import evaluate as ev

  bf = _bench()
  env = mjx_envs.make("cartpole_balance")
  q0, v0, _ = ev.draw_starts(env, jax.random.PRNGKey(10_000), 8)
  starts = bf.draw_starts(env, 10_000, 8)
  np.testing.assert_array_equal(starts, np.concatenate([q0, v0], axis=1))
  oracle = dict(
    seed=10_000,
    saved_mask=[True, True, True, False, True, True, False, True],
    lqr_mask=[True, True, False, False, True, False, False, True],
    margin=[0.3, 0.2, 0.05, -0.2, 0.3, 0.01, -0.1, 0.4],
    starts=starts.tolist(),
  )
  pol = dict(
    algo="ppo",
    step=10,
    saved=np.array([True, False, True, False, True, False, True, True]),
    end_step=np.array([-1, 12, -1, 9, -1, 7, -1, -1]),
    rail=np.array([False, True, False, True, False, False, False, False]),
    qpos0=q0,
    dt=env.dt,
  )
  out = bf.compare(oracle, pol, "RUN")
  assert out == dict(oracle=6, policy=5, lost=[1, 5], extra=[6])
  text = capsys.readouterr().out
  assert "    0-  7  #o#.#op#\n" in text  # per index: both, oracle only, policy only, neither
  assert "target oracle - 2 = 4: MET" in text
  with pytest.raises(RuntimeError, match="starts differ"):
    bf.compare(oracle, {**pol, "qpos0": q0 + 0.1}, "RUN")


def test_action_scale_reaches_the_force_bound_and_no_further():
  """The env gets k a (its step clips to [-1, 1]): with k = 2 an action of 0.5 is full force; the policy the
  run evaluates is clip(k a, -1, 1); scale 1 adds no wrapper."""
  import jax.numpy as jnp

  class Recorder:  # what the wrapped env is stepped with
    def step(self, state, action):
      return action

  wrapped = scale_lib.ScaledActions(Recorder(), 2.0)
  np.testing.assert_allclose(np.asarray(wrapped.step(None, jnp.array([0.5]))), [1.0])
  assert scale_lib.wrap_env_fn(1.0)(mjx_envs.make("cartpole_balance"), episode_length=5).env.__class__.__name__ != (
    "ScaledActions"
  )
  pol = scale_lib.scaled(lambda obs, key: (obs[:1], {}), 1.25)
  np.testing.assert_allclose(np.asarray(pol(jnp.array([0.4, 0.0]), None)[0]), [0.5])
  np.testing.assert_allclose(np.asarray(pol(jnp.array([-0.9, 0.0]), None)[0]), [-1.0])
  cfg = dataclasses.replace(curriculum.defaults_for("cartpole_balance"), action_scale=1.25)
  with pytest.raises(ValueError, match="action_scale"):
    curriculum.export_numpy(cfg, None)
  with pytest.raises(ValueError, match="action_scale"):
    dataclasses.replace(cfg, action_scale=0.5).validate()
