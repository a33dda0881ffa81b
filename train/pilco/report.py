"""Evaluation of the loop's controller, the model's quality, the plots and the run folder."""

from __future__ import annotations

import os
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

import mjx_envs
from models import dynamics as dyn
from toolkit import io as run_io
from toolkit import video
from train import common
from train import evaluate as ev
from train import rollout as rollout_lib
from train.pilco.config import PILCOConfig
from train.pilco.controller import controller_params, hanging_starts, make_policy, mjx_step_batch, rollout_real
from train.pilco.loop import Loop, run_loop

# ---- evaluation and the run folder ----------------------------------------
hold_result = rollout_lib.hold_result


def evaluate_controller(cfg: PILCOConfig, env, policy, seed: int) -> dict[str, Any]:
  """train.evaluate's protocol plus the hold test (:func:`train.evaluate.evaluate_with_hold`)."""
  del env

  return ev.evaluate_with_hold(cfg, policy, seed)


def model_quality(
  cfg: PILCOConfig, loop: Loop, model: dict, held_out, params: dict, key: jax.Array, n: int = 64
) -> dict[str, Any]:
  """One-step RMSE per state dim on held-out random data; open-loop error growth.

  Open loop: the model is given only the start and the action sequence of a
  real 100-step (5 s) episode and predicts the states; RMSE over ``n``
  episodes at 10 / 50 / 100 steps, for (a) the final controller's actions
  from hanging starts and (b) random actions U(-0.3, 0.3) from hanging starts.
  """
  dcfg = loop.dcfg
  names = ["x", "theta1", "theta2", "x_dot", "theta1_dot", "theta2_dot"]
  rmse = dyn.one_step_rmse(dcfg, model, *held_out)
  delta_std = np.asarray(held_out[2] - held_out[0]).std(0)
  out = {
    "state_names": names,
    "one_step_rmse": dict(zip(names, rmse.tolist())),
    "one_step_rmse_over_delta_std": dict(zip(names, (rmse / delta_std).tolist())),
    "held_out_samples": int(held_out[0].shape[0]),
    "open_loop": {},
  }
  k1, k2, _k3 = jax.random.split(key, 3)
  s0 = hanging_starts(k1, n, cfg.start_noise_rad)
  S, A = rollout_real(loop.env, cfg, params, s0, 100)
  step = mjx_step_batch(loop.env)
  A_rand = jax.random.uniform(k2, (n, 100, 1), jnp.float32, -0.3, 0.3)

  # the truth of (b) one jitted MJX step per call: compiling the step alone costs about half a
  # scan over it, and running it 100 times from Python little
  s, S_rand = s0, []
  for k in range(A_rand.shape[1]):
    s = step(s, A_rand[:, k])
    S_rand.append(s)
  S_rand = jnp.stack(S_rand, axis=1)
  curves = {}
  for tag, (acts, truth) in {"controller": (A, S[:, 1:]), "random_actions": (A_rand, S_rand)}.items():
    err = dyn.open_loop_errors(dcfg, model, s0, acts, truth)  # (100, 6)
    curves[tag] = err
    out["open_loop"][tag] = {f"{h}_steps": dict(zip(names, err[h - 1].tolist())) for h in (10, 50, 100)}
  return out, curves


def _plot_learning(history, path: str, title: str) -> None:
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  x = [r["interaction_s"] for r in history]
  fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
  ax[0].plot(x, [r["trial_cost"] for r in history], "o-", label="real trial")
  ax[0].plot(x, [r["model_cost_after"] for r in history], "s--", label="model (after search)")
  ax[0].set_xlabel("interaction beyond the random set [s]")
  ax[0].set_ylabel("mean cost per step")
  ax[0].legend()
  ax[1].plot(x, [r["max_tip_m"] for r in history], "o-")
  ax[1].axhline(0.95 * 1.2, color="k", lw=0.8, ls=":")
  ax[1].set_xlabel("interaction beyond the random set [s]")
  ax[1].set_ylabel("trial's highest tip [m]")
  for a in ax:
    a.grid(alpha=0.3)
  fig.suptitle(title)
  fig.tight_layout()
  tmp = path + ".tmp.png"
  fig.savefig(tmp, dpi=110)
  plt.close(fig)
  os.replace(tmp, path)


def _plot_model(curves, dt: float, path: str) -> None:
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  names = ["x [m]", "θ1 [rad]", "θ2 [rad]", "ẋ [m/s]", "θ̇1 [rad/s]", "θ̇2 [rad/s]"]
  fig, ax = plt.subplots(1, len(curves), figsize=(5 * len(curves), 3.6), squeeze=False)
  for a, (tag, err) in zip(ax[0], curves.items()):
    t = (np.arange(err.shape[0]) + 1) * dt
    for i, nm in enumerate(names):
      a.semilogy(t, err[:, i], label=nm)
    a.set_title(f"open-loop model error ({tag.replace('_', ' ')})")
    a.set_xlabel("prediction horizon [s]")
    a.set_ylabel("RMSE")
    a.grid(alpha=0.3)
    a.legend(fontsize=7)
  fig.tight_layout()
  tmp = path + ".tmp.png"
  fig.savefig(tmp, dpi=110)
  plt.close(fig)
  os.replace(tmp, path)


def _ckpt_tree(params: dict, model: dict) -> dict:
  return {**controller_params(params), "model": {"net": model["net"], "norm": dict(model["norm"]._asdict())}}


def train_pilco(cfg: PILCOConfig, quiet: bool = False):
  """Run the loop per ``cfg`` and write the run folder; returns common.TrainResult."""

  run = common.Run.start("pilco", cfg, quiet=quiet)
  env = mjx_envs.make(
    cfg.env, **{k: v for k, v in (("init", cfg.init or "swingup_noise"), ("reward", cfg.reward)) if v is not None}
  )
  log = (lambda s: None) if quiet else (lambda s: print(s, flush=True))
  t0 = time.perf_counter()
  steps_per_s = 1.0 / env.dt

  def on_iteration(row):
    run_io.append_jsonl(
      run.metrics_path,
      {
        **row,
        "step": int(round(row["interaction_s"] * steps_per_s)),
        "eval_reward": row["trial_return"],
        "eval_reward_std": 0.0,
      },
    )

  out = run_loop(cfg, env, jax.random.PRNGKey(cfg.seed), log=log, on_iteration=on_iteration)
  loop_wall = time.perf_counter() - t0
  params, model, history = out["params"], out["model"], out["history"]
  step = int(round(out["interaction_s"] * steps_per_s))
  run_io.save_checkpoint(run.run_dir, step, _ckpt_tree(params, model))
  if history:
    _plot_learning(history, os.path.join(run.run_dir, "learning_curve.png"), f"{cfg.env} — PILCO-style, MLP model")
  quality, curves = model_quality(
    cfg, out["loop"], model, out["held_out"], params, jax.random.PRNGKey(cfg.seed + 30_000)
  )
  _plot_model(curves, env.dt, os.path.join(run.run_dir, "model_quality.png"))

  policy = make_policy(cfg, 11, 1, params)
  t_eval = time.perf_counter()
  e = evaluate_controller(cfg, env, policy, seed=cfg.seed + 10_000)
  eval_s = time.perf_counter() - t_eval
  result = ev._public(e["res"])
  result.update(
    env=cfg.env,
    algo="pilco",
    checkpoint_step=step,
    checkpoint="last",
    last_step=step,
    train_wall_s=loop_wall,
    compile_s=None,
    eval_wall_total_s=eval_s,
    hold_test=e["hold"],
    interaction_s=out["interaction_s"],
    interaction_trials=len(out["trials"]),
    random_samples=cfg.random_samples,
    random_set_s=cfg.random_samples * env.dt,
    random_gen_s=out["random_gen_s"],
    first_model_fit_s=out["first_fit_s"],
    model_quality=quality,
    lqr={"source": cfg.lqr_model, "K": np.asarray(params["K"]).tolist(), "switch": cfg.lqr_switch},
    history=history,
    cpu_count=os.cpu_count(),
  )
  if cfg.upper_bound:
    # The same controller (same cost, search settings, TVLQR tracking, LQR hand-over)
    # optimised through the true MJX step: what a perfect model gives.
    t_ub = time.perf_counter()
    lp = out["loop"]
    lp.set_lqr(None, "mjx")
    U_ub, S_ub, c_ub, _ = lp.traj_search(
      None, jax.random.PRNGKey(cfg.seed + 40_000), cfg.traj_iterations, true_dynamics=True
    )
    ub_params = lp.tracking(None, S_ub, U_ub, key=jax.random.PRNGKey(cfg.seed + 50_000), true_dynamics=True)
    ub_search_s = time.perf_counter() - t_ub
    eu = evaluate_controller(cfg, env, make_policy(cfg, 11, 1, ub_params), seed=cfg.seed + 10_000)
    result["upper_bound_true_dynamics"] = {
      **{
        k: v
        for k, v in ev._public(eu["res"]).items()
        if k
        in (
          "success_rate",
          "episodes",
          "seconds",
          "mean_return",
          "median_time_to_upright_s",
          "rail_rate",
        )
      },
      "hold_test": eu["hold"],
      "search_wall_s": ub_search_s,
      "traj_iterations": cfg.traj_iterations,
      "traj_restarts": cfg.traj_restarts,
      "nominal_cost": c_ub,
    }
    run_io.save_checkpoint(os.path.join(run.run_dir, "upper_bound"), cfg.traj_iterations, _ckpt_tree(ub_params, model))
  if cfg.video:
    result["videos"] = ev.write_videos(e["res"], run.run_dir)
    if video.render_available() is None:
      tr = e["res"]["_traj"]
      q = np.concatenate([tr["qpos0"][0][None], tr["qpos"][0]], axis=0)
      result["videos"]["rollout"] = os.path.basename(
        video.render_qpos(env.mj_model, q, env.dt, os.path.join(run.run_dir, "rollout.mp4"))
      )
  result["wall_s_total"] = time.perf_counter() - t0
  run_io.write_json(os.path.join(run.run_dir, "eval.json"), result)
  if not quiet:
    print(ev.format_result(result))
    h = result["hold_test"]
    print(
      f"hold test: {100 * h['success_rate']:.1f} % of {h['episodes']} held >= {h['hold_seconds']:.0f} s; "
      f"interaction {out['interaction_s']:.1f} s beyond the random set; loop wall {loop_wall:.0f} s"
    )
    if "upper_bound_true_dynamics" in result:
      u = result["upper_bound_true_dynamics"]
      print(
        f"upper bound (true MJX dynamics): success {100 * u['success_rate']:.1f} %, "
        f"hold test {100 * u['hold_test']['success_rate']:.1f} %"
      )
    print(f"run folder: {run.run_dir}")
  return common.TrainResult(run.run_dir, result, params)
