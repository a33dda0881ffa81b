"""Evaluate a trained run: ``python -m train.evaluate RUN_DIR``.

Implements the report's test protocol (§2.5.1) at any episode count, every
episode in one vmapped, jitted rollout:

* swing-up tasks: an episode succeeds when the pole(s) are upright
  continuously for the final 5 s (single: |θ| < 0.2 rad; double: tip height
  > 0.95 × its maximum) and the cart never reached the rail (|x| within
  1 cm of the joint limit, or the rail end rule fired);
* balance tasks: an episode succeeds when it never terminated;
* DeepMind Control's swing-up (``cartpole_swingup_dmc``) is outside the
  report's protocol: it has no success rule, its measure is the return
  (``success_rate`` is ``None``).

``--protocol report`` runs the report's three swing-up tests (20 still
starts over 10 s; 20 Table 1 noise starts over 10 s; the same over 30 s;
the report: 100 % / 90 % / 100 %) with ``--episodes`` each.

``--backend mujoco`` re-simulates the run's exported policy (``RUN_DIR/policy.npz``, exported from
``--checkpoint`` when absent; and ``policy.onnx`` through onnxruntime when both are there) in plain
MuJoCo from the same MJCF, with no JAX in the control loop (:mod:`train.native_eval`): the same
starts (the same seed draws the same states), the same success rule and the same fields, written
to ``eval_mujoco.json`` (``eval.json`` stays the MJX evaluation's).

``--perturb [ROWS]`` adds the perturbation table (:mod:`train.perturb`: masses, damping, motor
gain, latency, sensor noise, a push, all at once; every row by default) on the same starts, one
row per perturbation under ``perturbations`` in the evaluation's file, and a bar plot
``perturbations_<backend>.png`` in the run folder.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from typing import Any, NamedTuple

import jax
import numpy as np

import mjx_envs
from toolkit import io as run_io
from toolkit import video
from train import export, native_eval, policies, run_folder
from train import perturb as perturb_lib
from train import rollout as rollout_lib

UPRIGHT_RAD = rollout_lib.UPRIGHT_RAD
DOUBLE_TIP_FRACTION = rollout_lib.DOUBLE_TIP_FRACTION
RAIL_MARGIN_M = rollout_lib.RAIL_MARGIN_M
HOLD_S = 5.0


# Final evaluation per task when a run does not set eval_init / eval_seconds: (init, seconds).
EVAL_DEFAULTS: dict[str, tuple[str | None, float | None]] = {
  "cartpole_balance": ("balance_3", 15.0),
  "cartpole_swingup": ("swingup_noise", 10.0),
  "cartpole_swingup_robust": ("swingup_noise", 10.0),
  "double_cartpole_balance": ("balance", 30.0),
  "double_cartpole_swingup": ("swingup_noise", 25.0),
  "cartpole_swingup_dmc": ("dmc", 10.0),
}


def is_balance(env_name: str) -> bool:
  return "balance" in env_name


def has_success_rule(env) -> bool:
  """Whether the report's success rule applies (its single and double cart-poles, not DMC's task)."""
  return env.family in ("single", "double")


pick_checkpoint = run_folder.pick_checkpoint
load_run = run_folder.load_run


policy_step = rollout_lib.policy_step
initial_carry = rollout_lib.initial_carry
_rollout_fn = rollout_lib.episodes_fn


# (env name, overrides without init) -> env; the compiled rollouts live in train.rollout (one per policy
# structure and horizon, whatever the weights).
_ENVS: dict[Any, Any] = {}


def draw_starts(env, key: jax.Array, episodes: int):
  """``(qpos0 (B, nq), qvel0 (B, nq), per-episode action keys (B,))`` of an evaluation: the starts
  a seed gives, the same for every backend."""
  k_start, k_act = jax.random.split(key)
  x0 = np.asarray(jax.vmap(env.sample_start)(jax.random.split(k_start, episodes)))
  n = env.n_joints
  return x0[:, :n], x0[:, n:], jax.random.split(k_act, episodes)


def _env_for(env_name: str, overrides: dict[str, Any], init: str | None):
  """(env with the overrides but the default init, env with ``init``): physics, rewards and end
  rules do not depend on the start distribution, so the first is shared by every init."""
  base = {k: v for k, v in overrides.items() if k != "init"}
  init_name = init or overrides.get("init")
  ck = (env_name, tuple(sorted(base.items())))
  if ck not in _ENVS:
    _ENVS[ck] = mjx_envs.make(env_name, **base)
  env = mjx_envs.make(env_name, **({**base, "init": init_name} if init_name else base))
  return _ENVS[ck], env


def rollout(
  env_name: str,
  overrides: dict[str, Any],
  policy,
  key: jax.Array,
  episodes: int,
  n_steps: int,
  init: str | None = None,
  perturbation=None,
):
  """Episodes from ``init`` starts (default: the env's), one compiled program per horizon.

  Starts are drawn outside the compiled rollout, so tests that differ only
  in their initial state (the report's still / noisy starts) share it, and so do
  all policies of one structure (:func:`train.rollout.episodes_fn`).
  ``perturbation``: one plant per episode (the env must be perturbable); every plant shares
  the program.
  Returns (env with that init, dict of arrays shaped (episodes, n_steps, ...)).
  """
  shared, env = _env_for(env_name, overrides, init)
  fn = _rollout_fn(shared, policy, n_steps, perturbed=perturbation is not None)
  q0, v0, keys = draw_starts(env, key, episodes)
  out = fn(q0, v0, keys) if perturbation is None else fn(q0, v0, keys, perturbation)
  return env, jax.tree.map(np.asarray, out)


def score(env_name: str, env, traj: dict[str, np.ndarray]) -> dict[str, Any]:
  """Success, returns, time to upright and jitter from a batch of trajectories."""
  q = traj["qpos"]
  B, T = q.shape[:2]
  dt = env.dt
  alive = traj["alive"]
  ever_done = traj["done"].max(axis=1) > 0
  upright = rollout_lib.upright(env, q) & (alive > 0)
  rail = rollout_lib.at_rail(env, q)
  if env.config.end_at_rail:
    rail = rail | (ever_done & np.any(np.abs(q[..., 0]) > env.config.rail_limit_m, axis=1))
  streak_start = rollout_lib.final_streak_start(upright)
  rated = has_success_rule(env)
  if is_balance(env_name):
    success = ~ever_done
  elif not rated:
    success = np.zeros(B, bool)
  else:
    hold = int(round(HOLD_S / dt))
    if hold > T:
      raise ValueError(f"seconds={T * dt:.1f}: a swing-up test needs at least {HOLD_S} s")
    success = (streak_start <= T - hold) & ~rail & ~ever_done
  t_up = streak_start * dt
  a = traj["action"][..., 0]
  da = np.abs(np.diff(a, axis=1))
  both_alive = (alive[:, 1:] * alive[:, :-1]) > 0
  jitter = float(da[both_alive].mean()) if both_alive.any() else float("nan")
  gear = float(env.mj_model.actuator_gear[0, 0])
  half = (env.ctrl_range[1] - env.ctrl_range[0]) / 2
  returns = traj["reward"].sum(axis=1)
  med = float(np.median(t_up[success])) if success.any() else None
  return {
    "success_rate": float(success.mean()) if rated else None,
    "episodes": int(B),
    "seconds": float(T * dt),
    "mean_return": float(returns.mean()),
    "std_return": float(returns.std()),
    "median_time_to_upright_s": med if rated else None,
    "action_jitter": jitter,
    "action_jitter_N": jitter * half * gear,
    "rail_rate": float(rail.mean()),
    "terminated_rate": float(ever_done.mean()),
    "_success": success,
    "_returns": returns,
  }


def _horizon(env_name: str, env_overrides: dict[str, Any], init, seconds) -> tuple[int, float]:
  over = dict(env_overrides)
  if init is not None:
    over["init"] = init
  env = mjx_envs.make(env_name, **over)  # validates init and overrides
  seconds = env.config.episode_seconds if seconds is None else float(seconds)
  return int(round(seconds / env.dt)), seconds


def evaluate_policy(
  env_name: str,
  env_overrides: dict[str, Any],
  policy,
  *,
  episodes: int = 200,
  init: str | None = None,
  seconds: float | None = None,
  seed: int = 0,
  perturbation=None,
) -> dict[str, Any]:
  """The protocol's scores of ``policy`` (JAX) in MJX; ``perturbation`` as :func:`rollout`'s."""
  n_steps, _ = _horizon(env_name, env_overrides, init, seconds)
  t0 = time.perf_counter()
  env, traj = rollout(
    env_name, env_overrides, policy, jax.random.PRNGKey(seed), episodes, n_steps, init=init, perturbation=perturbation
  )
  res = score(env_name, env, traj)
  res.update(init=env.config.init, seed=seed, eval_wall_s=time.perf_counter() - t0)
  res["_traj"] = traj
  res["_env"] = env
  return res


class Test(NamedTuple):
  """One test of :func:`evaluate_tests`: ``episodes`` starts drawn from ``init`` (None: the env's)
  with ``seed``, each ``seconds`` long (None: the env's episode length)."""

  init: str | None
  seconds: float | None
  seed: int
  episodes: int


def evaluate_tests(
  env_name: str,
  env_overrides: dict[str, Any],
  policy,
  tests: dict[str, Test],
  *,
  batch: int,
  chunk_test: str | None = None,
) -> dict[str, dict[str, Any]]:
  """:func:`evaluate_policy`'s result for each of ``tests``, all run through one compiled rollout of
  ``batch`` episodes × the length of test ``chunk_test`` (default: the longest test).

  Each test draws its starts as :func:`evaluate_policy` does (same seed, same starts); the episodes
  of every test are stacked and run ``batch`` at a time (the last group padded), a test longer
  than a chunk as consecutive chunks (:func:`train.rollout.episodes_fn`). Tests with the same
  starts (init, seed, episodes) are simulated once, to the longest of them, and each is scored on
  its own first ``seconds``: the report's 10 s and 30 s noise tests are one set of episodes.
  ``eval_wall_s`` of a test is its share, by control steps, of the batched evaluation's wall time.
  """
  if not (isinstance(batch, int) and batch >= 1):
    raise ValueError(f"batch={batch!r}: expected an integer >= 1")
  if not tests:
    raise ValueError("tests: expected at least one test")
  t0 = time.perf_counter()
  plan = {}  # test name -> (env, n_steps, start set)
  starts = {}  # (init, seed, episodes) -> [q0, v0, keys, n_steps (the longest test on them)]
  shared = None
  for name, t in tests.items():
    if not (isinstance(t.episodes, int) and t.episodes >= 1):
      raise ValueError(f"tests[{name!r}].episodes={t.episodes!r}: expected an integer >= 1")
    n_steps, _ = _horizon(env_name, env_overrides, t.init, t.seconds)
    shared, env = _env_for(env_name, env_overrides, t.init)
    ck = (env.config.init, int(t.seed), t.episodes)
    if ck not in starts:
      starts[ck] = [*draw_starts(env, jax.random.PRNGKey(t.seed), t.episodes), n_steps]
    starts[ck][3] = max(starts[ck][3], n_steps)
    plan[name] = (env, n_steps, ck)
  if chunk_test is not None and chunk_test not in tests:
    raise ValueError(f"chunk_test={chunk_test!r}: not one of the tests ({', '.join(tests)})")
  chunk = max(s[3] for s in starts.values()) if chunk_test is None else plan[chunk_test][1]
  # shorter episodes first, so that a batch rarely mixes a short test with a long one
  order = sorted(starts, key=lambda ck: starts[ck][3])
  q0 = np.concatenate([starts[ck][0] for ck in order])
  v0 = np.concatenate([starts[ck][1] for ck in order])
  keys = np.concatenate([np.asarray(starts[ck][2]) for ck in order])
  row_steps = np.concatenate([np.full(ck[2], starts[ck][3]) for ck in order])
  first_row = dict(zip(order, np.cumsum([0] + [ck[2] for ck in order[:-1]])))
  rows: dict[str, list[np.ndarray]] = {}
  for b0 in range(0, len(q0), batch):
    idx = np.minimum(np.arange(b0, b0 + batch), len(q0) - 1)  # the last group padded with its last row
    fn = rollout_lib.episodes_fn(shared, policy, int(row_steps[idx].max()), chunk_steps=chunk)
    out = jax.tree.map(np.asarray, fn(q0[idx], v0[idx], keys[idx]))
    n = min(batch, len(q0) - b0)
    for k, v in out.items():
      rows.setdefault(k, []).append(v[:n])
  wall = time.perf_counter() - t0
  total_steps = sum(t.episodes * plan[name][1] for name, t in tests.items())
  results = {}
  for name, t in tests.items():
    env, n_steps, ck = plan[name]
    traj = {}
    for k, parts in rows.items():
      picked = _rows_of(parts, batch, first_row[ck], t.episodes)
      traj[k] = np.concatenate(picked if k == "qpos0" else [p[:, :n_steps] for p in picked])
    res = score(env_name, env, traj)
    res.update(init=env.config.init, seed=t.seed, eval_wall_s=wall * t.episodes * n_steps / total_steps)
    res["_traj"] = traj
    res["_env"] = env
    results[name] = res
  return results


def _rows_of(parts: list[np.ndarray], batch: int, first: int, count: int) -> list[np.ndarray]:
  """Rows ``first .. first + count`` of the stacked episodes, from the batches ``parts`` (``batch``
  rows each, the last one fewer)."""
  out = []
  for b in range(first // batch, (first + count - 1) // batch + 1):
    lo, hi = max(first, b * batch) - b * batch, min(first + count, (b + 1) * batch) - b * batch
    out.append(parts[b][lo:hi])
  return out


def evaluate_exported(
  env_name: str,
  env_overrides: dict[str, Any],
  exported: dict[str, Any],
  *,
  episodes: int = 200,
  init: str | None = None,
  seconds: float | None = None,
  seed: int = 0,
  perturbation=None,
  onnx_path: str | None = None,
  act=None,
) -> dict[str, Any]:
  """:func:`evaluate_policy`'s scores of an exported policy (:mod:`train.export`) in native MuJoCo,
  from the same starts (same seed), with the same success rule and fields. ``act``: a NumPy
  controller ``act(obs (B, obs)) -> (B, act)`` to run instead of the export's forward pass (the
  export still fixes the sizes and the action repeat)."""
  n_steps, _ = _horizon(env_name, env_overrides, init, seconds)
  t0 = time.perf_counter()
  shared, env = _env_for(env_name, env_overrides, init)
  native_eval.check_exported(exported, shared)
  q0, v0, _ = draw_starts(env, jax.random.PRNGKey(seed), episodes)
  act = native_eval.policy_fn(exported, onnx_path) if act is None else act
  traj = native_eval.episodes(
    shared,
    act,
    q0,
    v0,
    n_steps,
    action_repeat=int(exported.get("action_repeat", 1)),
    perturbation=perturbation,
    seed=seed,
  )
  res = score(env_name, env, traj)
  res.update(init=env.config.init, seed=seed, eval_wall_s=time.perf_counter() - t0)
  res["_traj"] = traj
  res["_env"] = env
  return res


def perturbation_table(
  env_name: str,
  env_overrides: dict[str, Any],
  policy,
  *,
  backend: str = "mjx",
  rows=None,
  episodes: int = 200,
  init: str | None = None,
  seconds: float | None = None,
  seed: int = 0,
) -> dict[str, dict[str, Any]]:
  """One :func:`evaluate_policy` (``backend`` "mjx", ``policy`` a JAX policy) or
  :func:`evaluate_exported` ("mujoco", ``policy`` an export) per row of :mod:`train.perturb`, on
  the same starts; rows keyed by name (public fields only)."""
  names = perturb_lib.check_rows(rows)
  _, secs = _horizon(env_name, env_overrides, init, seconds)
  config = mjx_envs.make(env_name, **env_overrides).config
  over = {**env_overrides, **perturb_lib.table_overrides(config)}
  shared, _ = _env_for(env_name, over, init)
  plants = perturb_lib.rows(shared, episodes, secs, seed, names)
  run = evaluate_policy if backend == "mjx" else evaluate_exported
  table = {}
  for name in names:
    r = run(env_name, over, policy, episodes=episodes, init=init, seconds=secs, seed=seed, perturbation=plants[name])
    table[name] = _public(r)
  return table


def evaluate_with_hold(cfg, policy, seed: int) -> dict[str, Any]:
  """This module's protocol on ``cfg.eval_episodes`` starts (``cfg.eval_init``, ``cfg.eval_seconds``, per-task
  defaults) and the hold test (:func:`train.rollout.hold_result`, ``cfg.hold_seconds``) of a two-stage
  swing-up controller: ``{"res": evaluate_policy's result, "hold": hold_result}``."""
  d_init, d_secs = EVAL_DEFAULTS[cfg.env]
  init = cfg.eval_init or d_init
  over = {k: v for k, v in (("reward", cfg.reward),) if v is not None}
  res = evaluate_policy(
    cfg.env, over, policy, episodes=cfg.eval_episodes, init=init, seconds=cfg.eval_seconds or d_secs, seed=seed
  )
  # hold test: long enough to swing up (10 s at most) and then hold hold_seconds
  hold = evaluate_policy(
    cfg.env, over, policy, episodes=cfg.eval_episodes, init=init, seconds=cfg.hold_seconds + 10.0, seed=seed
  )
  return {"res": res, "hold": rollout_lib.hold_result(hold["_env"], hold["_traj"], cfg.hold_seconds)}


def hold_test_policy(
  env_name: str, overrides, policy, *, episodes: int, init: str, seconds: float, hold_min_s: float, seed: int
):
  """``episodes`` starts from ``init`` over ``seconds``, scored by :func:`train.rollout.score_hold`."""
  res = evaluate_policy(env_name, overrides, policy, episodes=episodes, init=init, seconds=seconds, seed=seed)
  ok, held, rail = rollout_lib.score_hold(res["_env"], res["_traj"], hold_min_s)
  return {
    "env": env_name,
    "env_overrides": dict(overrides),
    "episodes": int(episodes),
    "init": init,
    "seconds": float(seconds),
    "hold_min_s": float(hold_min_s),
    "success_rate": float(ok.mean()),
    "upright_held_rate": float(held.mean()),
    "rail_rate": float(rail.mean()),
    "action_jitter": res["action_jitter"],
    "seed": seed,
    "eval_wall_s": res["eval_wall_s"],
  }


REPORT_PROTOCOL = (  # §2.5.1 (report's result in the last column)
  ("still_10s", "swingup", 10.0, 1.00),
  ("table1_noise_10s", "swingup_noise", 10.0, 0.90),
  ("table1_noise_30s", "swingup_noise", 30.0, 1.00),
)


def _public(res: dict[str, Any]) -> dict[str, Any]:
  return {k: v for k, v in res.items() if not k.startswith("_")}


def video_model(mj_model):
  """A copy of ``mj_model`` for the videos: no shadow-casting light, no floor reflection.

  With OSMesa (software OpenGL) the shadow and reflection passes are most of a frame's cost
  (measured: 42 ms of CPU per 320x240 frame with them, 5.5 ms without), which made the run's three
  videos a larger wait than its final evaluation; the scene looks the same but for a faint shadow.
  """
  import copy

  m = copy.deepcopy(mj_model)
  m.light_castshadow[:] = 0
  m.mat_reflectance[:] = 0
  return m


def write_videos(res: dict[str, Any], run_dir: str, prefix: str = "episode") -> dict[str, str]:

  why = video.render_available()
  if why:
    print(f"[video] skipped: {why}")
    return {}
  env, traj = res["_env"], res["_traj"]
  model = video_model(env.mj_model)
  rets = res["_returns"]
  order = np.argsort(rets)
  picks = {"median": int(order[len(order) // 2]), "worst": int(order[0])}
  out = {}
  for tag, i in picks.items():
    q = np.concatenate([traj["qpos0"][i][None], traj["qpos"][i]], axis=0)
    path = video.render_qpos(model, q, env.dt, os.path.join(run_dir, f"{prefix}_{tag}.mp4"))
    out[tag] = os.path.basename(path)
  return out


BACKENDS = ("mjx", "mujoco")


def exported_policy(run_dir: str, checkpoint: str = "best") -> tuple[dict[str, Any], str]:
  """``(arrays, path)`` of ``RUN_DIR/policy.npz``, exported from ``checkpoint`` first when absent."""
  path = os.path.join(run_dir, "policy.npz")
  if not os.path.exists(path):
    export.export_run(run_dir, path, checkpoint)
  return export.load(path), path


def evaluate_run(
  run_dir: str,
  *,
  episodes: int = 200,
  init: str | None = None,
  seconds: float | None = None,
  seed: int = 0,
  protocol: bool = False,
  videos: bool = True,
  out_name: str | None = None,
  checkpoint: str = "best",
  backend: str = "mjx",
  perturb=None,
) -> dict[str, Any]:
  """Evaluate a run folder and write ``out_name`` (default ``eval.json``, ``eval_mujoco.json`` for
  the native backend). ``perturb``: row names of the perturbation table (``()``: every row;
  None: no table)."""
  if backend not in BACKENDS:
    raise ValueError(f"backend={backend!r}: expected one of {', '.join(BACKENDS)}")
  rows = None if perturb is None else perturb_lib.check_rows(perturb or None)
  algo, cfg, env_name, overrides, params, step = load_run(run_dir, checkpoint)
  env = mjx_envs.make(env_name, **overrides)
  if backend == "mjx":
    policy = policies.make_policy(algo, cfg, env.observation_size, env.action_size, params)
    run = evaluate_policy
    extra: dict[str, Any] = {}
  else:
    policy, path = exported_policy(run_dir, checkpoint)
    native_eval.check_exported(policy, env, where=path)
    run = evaluate_exported
    step = int(policy.get("checkpoint_step", step))
    extra = {"policy": os.path.basename(path)}
  if protocol and (env.family != "single" or is_balance(env_name)):
    raise ValueError(f"--protocol report is the single-pole swing-up protocol; {env_name} is not one")
  tests = {"main": Test(init, seconds, seed, episodes)}
  if protocol:
    tests.update({tag: Test(ini, secs, seed, episodes) for tag, ini, secs, _ in REPORT_PROTOCOL})
  if backend == "mjx":  # every test through one compiled rollout of the main test's length
    scored = evaluate_tests(env_name, overrides, policy, tests, batch=episodes, chunk_test="main")
  else:
    scored = {
      name: run(env_name, overrides, policy, episodes=t.episodes, init=t.init, seconds=t.seconds, seed=t.seed)
      for name, t in tests.items()
    }
  res = scored["main"]
  result = _public(res)
  result.update(env=env_name, algo=algo, checkpoint_step=step, backend=backend, **extra)
  if backend == "mujoco":
    onnx_path = os.path.join(run_dir, "policy.onnx")
    if os.path.exists(onnx_path) and _has_onnxruntime():
      r = evaluate_exported(
        env_name, overrides, policy, episodes=episodes, init=init, seconds=seconds, seed=seed, onnx_path=onnx_path
      )
      result["onnx"] = {k: _public(r)[k] for k in ("success_rate", "mean_return", "episodes")}
  if protocol:
    result["report_protocol"] = {
      tag: {**_public(scored[tag]), "report_success_rate": report} for tag, _, _, report in REPORT_PROTOCOL
    }
  if rows is not None:
    table = perturbation_table(
      env_name, overrides, policy, backend=backend, rows=rows, episodes=episodes, init=init, seconds=seconds, seed=seed
    )
    result["perturbations"] = table
    plot = perturb_lib.bar_plot(
      table,
      os.path.join(run_dir, f"perturbations_{backend}.png"),
      f"{env_name} ({algo}, {backend}): success over {episodes} starts per perturbation",
    )
    result["perturbation_plot"] = os.path.basename(plot)
  if videos:
    result["videos"] = write_videos(res, run_dir, "episode" if backend == "mjx" else f"episode_{backend}")
  out = out_name or ("eval.json" if backend == "mjx" else f"eval_{backend}.json")
  run_io.write_json(os.path.join(run_dir, out), result)
  return result


def _has_onnxruntime() -> bool:
  try:
    import onnxruntime  # noqa: F401
  except ImportError:
    return False
  return True


def main(argv=None) -> int:
  p = argparse.ArgumentParser(
    prog="python -m train.evaluate", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
  )
  p.add_argument(
    "run_dir", help="run folder written by any train.<algo> entry point (ppo, sac, dqn, a2c, ddpg, throw_catch, pilco)"
  )
  p.add_argument("--episodes", type=int, default=200, help="episodes per test (vmapped)")
  p.add_argument("--init", default=None, help="initial-state name (default: the run's env init)")
  p.add_argument("--seconds", type=float, default=None, help="episode length, s (default: the env's)")
  p.add_argument("--seed", type=int, default=0, help="PRNG seed of the starts")
  p.add_argument(
    "--protocol",
    choices=["none", "report"],
    default="none",
    help="'report': also run the report's three swing-up tests (§2.5.1)",
  )
  p.add_argument("--no-videos", action="store_true", help="skip the median/worst episode videos")
  p.add_argument("--checkpoint", default="best", help="'best' (highest periodic eval reward), 'last', or a step number")
  p.add_argument(
    "--backend",
    choices=BACKENDS,
    default="mjx",
    help="'mjx': the JAX policy in MJX (eval.json); 'mujoco': the exported policy (policy.npz) in native "
    "MuJoCo, no JAX in the control loop (eval_mujoco.json)",
  )
  p.add_argument(
    "--perturb",
    nargs="?",
    const="",
    default=None,
    metavar="ROWS",
    help="also score the perturbation table (train/perturb.py): every row, or a comma list of "
    + ", ".join(perturb_lib.ROWS),
  )
  a = p.parse_args(argv)
  if a.episodes < 1:
    p.error(f"--episodes {a.episodes}: expected >= 1")
  if a.seconds is not None and not a.seconds > 0:
    p.error(f"--seconds {a.seconds}: expected > 0")
  if not os.path.isdir(a.run_dir):
    p.error(f"{a.run_dir}: not a folder")
  perturb = None
  if a.perturb is not None:
    try:
      perturb = perturb_lib.check_rows([r for r in a.perturb.split(",") if r] or None)
    except ValueError as e:
      p.error(f"--perturb: {e}")
  res = evaluate_run(
    a.run_dir,
    episodes=a.episodes,
    init=a.init,
    seconds=a.seconds,
    seed=a.seed,
    protocol=a.protocol == "report",
    videos=not a.no_videos,
    checkpoint=a.checkpoint,
    backend=a.backend,
    perturb=perturb,
  )
  print(format_result(res))
  return 0


def format_result(res: dict[str, Any]) -> str:
  backend = f", {res['backend']}" if res.get("backend", "mjx") != "mjx" else ""
  head = f"{res['env']} ({res['algo']}{backend}, checkpoint at {res['checkpoint_step']:,} steps): "
  starts = f"{res['episodes']} episodes ({res['init']} starts, {res['seconds']:.0f} s)"
  if res["success_rate"] is None:
    # No success rule for this task: the return is what is measured.
    line = (
      f"{head}mean return {res['mean_return']:.1f} ± {res['std_return']:.1f} over {starts} "
      f"(no success rule for this task), action jitter {res['action_jitter']:.3f}"
    )
  else:
    line = (
      f"{head}success {100 * res['success_rate']:.1f} % of {starts}, mean return {res['mean_return']:.1f}, "
      f"median time to upright {res['median_time_to_upright_s']} s, action jitter {res['action_jitter']:.3f}"
    )
  lines = [line]
  for tag, r in res.get("report_protocol", {}).items():
    lines.append(
      f"  report test {tag}: success {100 * r['success_rate']:.1f} % (report: {100 * r['report_success_rate']:.0f} %)"
    )
  if "onnx" in res:
    lines.append(f"  ONNX (onnxruntime): success {100 * (res['onnx']['success_rate'] or 0):.1f} %")
  if "perturbations" in res:
    lines.append(format_table(res["perturbations"]))
  return "\n".join(lines)


def format_table(table: dict[str, dict[str, Any]]) -> str:
  """The perturbation table as text: a row per perturbation."""
  out = [f"  {'perturbation':<16} {'success':>8} {'rail':>6} {'mean return':>12}"]
  for name, r in table.items():
    succ = "n/a" if r["success_rate"] is None else f"{100 * r['success_rate']:.1f} %"
    out.append(f"  {name:<16} {succ:>8} {100 * r['rail_rate']:>5.1f}% {r['mean_return']:>12.1f}")
  return "\n".join(out)


if __name__ == "__main__":
  sys.exit(main())
