"""Re-run every experiment of the report and write REPRODUCTION.md: its result beside ours.

    python -m train.reproduce            # real settings (training runs: long on a CPU)
    python -m train.reproduce --quick    # tiny settings (minutes; what CI runs)
    python -m train.reproduce --only ekf_noise,dh_tables
    python -m train.reproduce --reuse swingup=runs/cartpole_swingup-ppo-<stamp>   # evaluate, no training

Each experiment is a function ``(ctx) -> Result`` calling the project's Python APIs (estimator,
mjx_envs.biped, train.*, models.dynamics); one that fails or whose component is missing is written
as ``not run: <reason>`` and the others still run. Writes ``--md`` (default REPRODUCTION.md) and
one PNG per experiment into ``--out`` (default ``reproduction/``), plus ``results.json``; all
written atomically (temporary name, then rename). Training runs go to ``--runs-dir``
(default ``runs/reproduce``, not committed). Same seed, same numbers (on the same machine).

Experiments (report section → ours):

* ``ekf_noise``      §1.3.1 Fig. 1: the filter under three R settings (report: larger R → smaller
  velocity error).
* ``decimation``     §1.3.2: the measurement inside the ``decimation`` branch (the bug) vs the fix.
* ``dh_tables``      §1.3.2 / App. B: the report's DH tables vs the model's kinematics
  (agreement, and speed: report "time-consuming").
* ``swingup``        §2.5.1: 20 still starts / 20 Table 1 noise starts at 10 s / at 30 s
  (report 100 % / 90 % / 100 %); and the policy's perturbation table (train/perturb.py).
* ``double_balance`` §2.6: double pendulum balance (report: A2C, stabilised; Fig. 8 e-g); and its
  perturbation table.
* ``double_swingup`` §2.6-2.7: double swing-up model-free (report: DDPG failed) and model-based
  (report: 1 of 7 runs, held ~7 s).
* ``dqn_jitter``     §2.5: DQN's discretised actions jitter vs a continuous-action policy.
* ``closed_loop``    §1.3.1: distance walked against velocity-estimate error (report: inversely
  related).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import os
import platform
import sys
import time
import traceback
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

import mjx_envs
from estimator import closed_loop as CL
from estimator import data as D
from estimator import filter as F
from estimator import kinematics as K
from estimator import metrics as M
from mjx_envs.biped import model as bm
from toolkit import io as run_io
from train import common, pilco, policies
from train import evaluate as ev
from train import perturb as perturb_lib

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@dataclasses.dataclass(frozen=True)
class ReproduceConfig:
  """Re-run the report's experiments and write the comparison."""

  quick: bool = False  # tiny settings (CI): numbers show the pipeline runs, not the result
  out: str = "reproduction"  # folder for the plots and results.json
  md: str = "REPRODUCTION.md"  # the comparison table (markdown)
  data: str = "examples/biped_small.h5"  # biped dataset for the filter experiments
  runs_dir: str = os.path.join("runs", "reproduce")  # training run folders (not committed)
  seed: int = 0  # every experiment's seed
  only: str = ""  # comma-separated experiment names (default: all)
  reuse: str = ""  # name=RUN_DIR,...: evaluate these trained runs instead of training
  # (names: swingup, double_balance, double_swingup_mf, dqn, continuous)


class Result(NamedTuple):
  ours: str  # our result, one line of markdown
  report: str  # the report's result
  plot: str | None = None  # PNG path (inside cfg.out)
  details: dict[str, Any] | None = None  # numbers for results.json
  notes: str = ""  # settings / caveats
  table_md: str = ""  # a markdown table shown below the row's section (the perturbation table)


class Ctx(NamedTuple):
  cfg: ReproduceConfig
  s: dict[str, Any]  # the settings (QUICK or FULL)
  reuse: dict[str, str]

  def path(self, name: str) -> str:
    return os.path.join(self.cfg.out, name)


# The --quick PPO runs: one small budget and batch for every task, so they compile in seconds.
_QUICK_PPO = dict(
  num_timesteps=8192,
  num_envs=16,
  batch_size=16,
  num_minibatches=4,
  unroll_length=16,
  num_updates_per_batch=2,
  num_evals=2,
  num_eval_envs=8,
  eval_episodes=8,
)

# Settings: QUICK only shows that every experiment runs end to end; FULL gives real numbers.
QUICK = dict(
  ekf_max_steps=2000,
  decimation=10,
  dh_n=100,
  episodes=20,
  protocol_episodes=20,
  ppo_swingup=_QUICK_PPO,
  ppo_double_balance=_QUICK_PPO,
  ppo_balance=_QUICK_PPO,
  offpolicy=dict(
    num_timesteps=2048, num_envs=16, min_replay_size=512, num_evals=2, num_eval_envs=8, eval_episodes=8, hidden=(32, 32)
  ),
  pilco=dict(
    random_samples=2048,
    model_iterations=50,
    model_refit_iterations=10,
    model_batch=256,
    iterations=1,
    trial_seconds=1.0,
    eval_episodes=7,
    hold_seconds=7.0,
    upper_bound=False,
    video=False,
    # the trajectory optimisation: a tiny search
    traj_restarts=2,
    traj_iterations=30,
    traj_reopt_iterations=10,
    traj_seconds=1.0,
  ),
  closed_loop=dict(episodes_per_setting=1, seconds=2.0, noise_scales="1,16", presets="report,cheetah"),
)
FULL = dict(
  ekf_max_steps=None,
  decimation=10,
  dh_n=500,
  episodes=100,
  protocol_episodes=20,
  ppo_swingup={},
  ppo_double_balance={},
  ppo_balance={},
  offpolicy={},
  pilco=dict(eval_episodes=100, hold_seconds=7.0, video=False),
  closed_loop=dict(episodes_per_setting=4, seconds=20.0),
)


# ---- plotting helpers ------------------------------------------------------
def _plt():
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  return plt


def _save(fig, path: str) -> str:
  tmp = path + ".tmp.png"
  fig.tight_layout()
  fig.savefig(tmp, dpi=80)
  _plt().close(fig)
  os.replace(tmp, path)
  return path


def _bars(path: str, labels, ours, report, ylabel: str, title: str) -> str:
  plt = _plt()
  fig, ax = plt.subplots(figsize=(6, 3.4))
  x = np.arange(len(labels))
  ax.bar(x - 0.2, ours, 0.4, label="ours")
  if report is not None:
    ax.bar(x + 0.2, [np.nan if r is None else r for r in report], 0.4, label="report")
  ax.set_xticks(x)
  ax.set_xticklabels(labels, fontsize=8)
  ax.set_ylabel(ylabel)
  ax.set_title(title, fontsize=9)
  ax.legend(fontsize=8)
  ax.grid(alpha=0.3, axis="y")
  return _save(fig, path)


# ---- estimator experiments ---------------------------------------------------
def _batch(ctx: Ctx):
  path = ctx.cfg.data if os.path.isabs(ctx.cfg.data) else os.path.join(REPO, ctx.cfg.data)
  return D.load(path, max_steps=ctx.s["ekf_max_steps"])


R_SETTINGS = (0.1, 1.0, 10.0)  # Fig. 1's three experiments: R increasing (values not in the report)


def exp_ekf_noise(ctx: Ctx) -> Result:
  """Report Fig. 1: the filter (report_defaults, eqs. (26)-(27)) with R x 0.1, x 1, x 10."""
  batch = _batch(ctx)
  base = F.report_defaults()
  rows, ests = [], []
  for rs in R_SETTINGS:
    p = base.replace(
      r_pos=base.r_pos * rs, r_vel=base.r_vel * rs, r_height_l=base.r_height_l * rs, r_height_r=base.r_height_r * rs
    )
    est = F.run_filter(p, batch)
    x = np.asarray(est.x)
    ests.append(x)
    rows.append({"r_scale": rs, "vel_rmse_mps": M.vel_rmse(batch, x)})
  plt = _plt()
  L = int(batch.lengths[0])
  t = np.asarray(batch.t[0, :L]) - float(batch.t[0, 0])
  vt = np.asarray(batch.true_vel[0, :L])
  fig, ax = plt.subplots(len(R_SETTINGS), 4, figsize=(12, 2.2 * len(R_SETTINGS)), sharex=True)
  for r, (rs, x) in enumerate(zip(R_SETTINGS, ests)):
    for i, nm in enumerate("xyz"):
      ax[r, i].plot(t, vt[:, i], color="orange", lw=1.0, label="true")
      ax[r, i].plot(t, x[0, :L, 3 + i], color="tab:blue", lw=0.7, label="filter")
      ax[r, i].set_ylabel(f"v{nm} (m/s)", fontsize=8)
    ax[r, 3].plot(t, np.linalg.norm(x[0, :L, 3:6] - vt, axis=-1), color="tab:red", lw=0.7)
    ax[r, 3].set_ylabel("|v error| (m/s)", fontsize=8)
    ax[r, 0].set_title(f"R x {rs:g}: RMSE {rows[r]['vel_rmse_mps']:.3f} m/s", fontsize=8, loc="left")
  ax[0, 0].legend(fontsize=7)
  for a in ax[-1]:
    a.set_xlabel("t (s)")
  fig.suptitle(f"Fig. 1 reproduced: {batch.names[0]}, report_defaults, R scaled", fontsize=10)
  plot = _save(fig, ctx.path("ekf_noise.png"))
  errs = [r["vel_rmse_mps"] for r in rows]
  trend = (
    "decreasing with R (as the report)"
    if errs[0] > errs[1] > errs[2]
    else "not monotone decreasing in R (unlike the report)"
  )
  ours = (
    "velocity RMSE "
    + " / ".join(f"{e:.3f}" for e in errs)
    + f" m/s at R x {' / '.join(f'{r:g}' for r in R_SETTINGS)}: {trend}"
  )
  return Result(
    ours,
    "larger R → smaller velocity error (Fig. 1, three settings, values not given)",
    plot,
    {"rows": rows, "trajectories": len(batch.names), "steps": int(batch.mask.sum())},
    f"{len(batch.names)} trajectories of {ctx.cfg.data}, {int(batch.mask.sum())} filter steps",
  )


def exp_decimation(ctx: Ctx) -> Result:
  """Report §1.3.2: measurement step inside ``if iter % decimation == 0`` (the bug) vs the fix."""
  batch = _batch(ctx)
  N = ctx.s["decimation"]
  cases = [
    ("fixed (every step)", {}),
    (f"update every {N} (bug as the issue reads it)", dict(decimation=N, decimation_mode="update")),
    (f"whole filter every {N} steps (report's literal code)", dict(decimation=N, decimation_mode="filter_dt")),
  ]
  rows = []
  for name, kw in cases:
    p = F.report_defaults(**kw)
    rows.append({"case": name, "vel_rmse_mps": M.vel_rmse(batch, np.asarray(F.run_filter(p, batch).x))})
  plot = _bars(
    ctx.path("decimation.png"),
    ["fixed", f"update /{N}", f"filter /{N}"],
    [r["vel_rmse_mps"] for r in rows],
    None,
    "velocity RMSE (m/s)",
    f"§1.3.2 decimation bug (decimation = {N})",
  )
  ours = "; ".join(f"{r['case']}: {r['vel_rmse_mps']:.3f} m/s" for r in rows)
  return Result(
    ours,
    "a bug: the measurement runs only every `decimation` steps; fix: take it out of the branch (no numbers)",
    plot,
    {"rows": rows, "decimation": N},
  )


def exp_dh_tables(ctx: Ctx) -> Result:
  """Report App. B: the hand-derived DH tables vs the model's (MJCF) leg kinematics."""
  n = ctx.s["dh_n"]
  chk = K.dh_crosscheck(n=n, seed=ctx.cfg.seed)
  m = bm.load_model()
  rng = np.random.default_rng(ctx.cfg.seed)
  q = rng.uniform(m.jnt_range[1:, 0], m.jnt_range[1:, 1], size=(n, 6))
  idx = K.default_chain().jnt_index
  t0 = time.perf_counter()
  for i in range(n):
    for leg in range(2):
      K.dh_foot_pos(q[i, idx[leg]], leg)
  t_dh = (time.perf_counter() - t0) / n
  t0 = time.perf_counter()
  for i in range(n):
    K.foot_pos_body(q[i])
  t_one = (time.perf_counter() - t0) / n
  t0 = time.perf_counter()
  K.foot_pos_body(q)
  t_batch = (time.perf_counter() - t0) / n
  best = min((k for k in chk if k.endswith("_L") or k.endswith("_R")), key=lambda k: chk[k]["aligned_rms_m"])
  plt = _plt()
  fig, ax = plt.subplots(1, 2, figsize=(10, 3.4))
  keys = [k for k in chk if k.endswith("_L") or k.endswith("_R")]
  ax[0].barh(keys, [chk[k]["aligned_rms_m"] * 1000 for k in keys])
  ax[0].set_xlabel("foot position RMS difference after rigid alignment (mm)")
  ax[0].tick_params(labelsize=7)
  ax[1].bar(
    ["DH tables\n(per config)", "model kinematics\n(per config)", "model kinematics\n(batched)"],
    [t_dh * 1e6, t_one * 1e6, t_batch * 1e6],
  )
  ax[1].set_yscale("log")
  ax[1].set_ylabel("µs per configuration (both legs)")
  ax[1].tick_params(labelsize=7)
  fig.suptitle(f"App. B DH tables vs MJCF kinematics ({n} random configurations)", fontsize=10)
  plot = _save(fig, ctx.path("dh_tables.png"))
  ours = (
    f"best DH reading ({best}) differs from the model by {chk[best]['aligned_rms_m'] * 1000:.1f} mm "
    f"RMS after rigid alignment (raw {chk[best]['raw_rms_m'] * 1000:.0f} mm); speed per "
    f"configuration: DH {t_dh * 1e6:.0f} µs, model {t_one * 1e6:.0f} µs, model batched "
    f"{t_batch * 1e6:.1f} µs (NumPy, this CPU)"
  )
  return Result(
    ours,
    "DH table predicts the position too, but is time-consuming; pinocchio recommended (no numbers)",
    plot,
    {"crosscheck": chk, "us_per_config": {"dh": t_dh * 1e6, "model": t_one * 1e6, "model_batched": t_batch * 1e6}},
  )


def exp_closed_loop(ctx: Ctx) -> Result:
  """Report §1.3.1: distance walked before falling, against the velocity estimate's error."""
  kw = dict(ctx.s["closed_loop"], seed=ctx.cfg.seed, out=os.path.join(ctx.cfg.runs_dir, "closed_loop"))
  cfg = CL.ClosedLoopConfig(**kw)
  if getattr(CL, "SOURCE", None) is None:
    CL.SOURCE = CL.make_velocity_source()
  res = CL.run(cfg)
  eps = res["episodes"]
  err = np.array([e["vel_rmse_mps"] for e in eps])
  dist = np.array([e["distance_m"] for e in eps])
  rho = _spearman(err, dist)
  plt = _plt()
  fig, ax = plt.subplots(figsize=(6, 3.6))
  for name in sorted({e["setting"] for e in eps}):
    sel = [e for e in eps if e["setting"] == name]
    ax.scatter([e["vel_rmse_mps"] for e in sel], [e["distance_m"] for e in sel], s=16, label=name)
  ax.set_xscale("log")
  ax.set_xlabel("velocity-estimate RMSE (m/s)")
  ax.set_ylabel(f"distance walked in {cfg.seconds:g} s / before falling (m)")
  ax.set_title(f"walking on the estimate: Spearman ρ = {rho:.2f}", fontsize=9)
  ax.legend(fontsize=7)
  ax.grid(alpha=0.3)
  plot = _save(fig, ctx.path("closed_loop.png"))
  falls = sum(e["fell"] for e in eps)
  ours = (
    f"{len(eps)} walks of {cfg.seconds:g} s (filter presets {cfg.presets}, sensor noise "
    f"x {cfg.noise_scales}): Spearman ρ(error, distance) = {rho:.2f}, {falls} fell"
  )
  return Result(
    ours,
    "distance walked inversely related to the velocity error (3 runs: largest error walked least)",
    plot,
    {"summary": res["summary"], "spearman": rho},
  )


def _spearman(a, b) -> float:
  if len(a) < 2:
    return float("nan")
  ra, rb = np.argsort(np.argsort(a)), np.argsort(np.argsort(b))
  if ra.std() == 0 or rb.std() == 0:
    return float("nan")
  return float(np.corrcoef(ra, rb)[0, 1])


# ---- RL experiments ------------------------------------------------------------
def _train_or_reuse(ctx: Ctx, key: str, algo: str, env: str, over: dict[str, Any]):
  """A trained run folder: reused from --reuse, else trained now. Returns run_dir."""
  if key in ctx.reuse:
    return ctx.reuse[key]
  import importlib

  mod = importlib.import_module(f"train.{algo}")
  cfg = dataclasses.replace(
    mod.defaults_for(env), out=os.path.join(ctx.cfg.runs_dir, key), seed=ctx.cfg.seed, video=False, **over
  )
  return getattr(mod, f"train_{algo}")(cfg, quiet=True).run_dir


def _load_policy(run_dir: str):
  algo, cfg, env_name, over, params, step = ev.load_run(run_dir, "best")
  env = mjx_envs.make(env_name, **over)
  return algo, env_name, over, policies.make_policy(algo, cfg, env.observation_size, env.action_size, params), step


def _perturbation_table(ctx: Ctx, key: str, env_name: str, over, policy, algo: str) -> tuple[dict[str, Any], str]:
  """The perturbation table (train/perturb.py, MJX) of a policy on its task's evaluation starts:
  (rows, markdown with the bar plot)."""
  init, secs = common.EVAL_DEFAULTS[env_name]
  n = ctx.s["episodes"]
  table = ev.perturbation_table(env_name, over, policy, episodes=n, init=init, seconds=secs, seed=ctx.cfg.seed)
  plot = perturb_lib.bar_plot(
    table, ctx.path(f"{key}_perturbations.png"), f"{env_name} ({algo.upper()}): success per perturbation, {n} starts"
  )
  md_dir = os.path.dirname(os.path.abspath(ctx.cfg.md))
  lines = [
    f"Perturbation table (`python -m train.evaluate RUN_DIR --perturb`, MJX; {n} {init} starts, {secs:g} s; "
    "rows: train/perturb.py):",
    "",
    "| perturbation | success | rail | mean return |",
    "|---|---:|---:|---:|",
  ]
  for name, r in table.items():
    lines.append(
      f"| {name} | {100 * r['success_rate']:.1f} % | {100 * r['rail_rate']:.1f} % | {r['mean_return']:.1f} |"
    )
  lines += ["", f"![{key} perturbations]({os.path.relpath(os.path.abspath(plot), md_dir)})"]
  return {k: {"success_rate": r["success_rate"], "rail_rate": r["rail_rate"]} for k, r in table.items()}, "\n".join(
    lines
  )


def exp_swingup(ctx: Ctx) -> Result:
  """Report §2.5.1: single swing-up, 20 still starts (10 s), 20 Table 1 starts at 10 s and 30 s."""
  run_dir = _train_or_reuse(ctx, "swingup", "ppo", "cartpole_swingup", ctx.s["ppo_swingup"])
  algo, env_name, over, policy, step = _load_policy(run_dir)
  n = ctx.s["protocol_episodes"]
  rows = []
  for tag, init, secs, report in ev.REPORT_PROTOCOL:
    r = ev.evaluate_policy(env_name, over, policy, episodes=n, init=init, seconds=secs, seed=ctx.cfg.seed)
    rows.append(
      {
        "test": tag,
        "success_rate": r["success_rate"],
        "report": report,
        "median_time_to_upright_s": r["median_time_to_upright_s"],
      }
    )
  plot = _bars(
    ctx.path("swingup.png"),
    [r["test"] for r in rows],
    [100 * r["success_rate"] for r in rows],
    [100 * r["report"] for r in rows],
    "success (%)",
    f"§2.5.1 swing-up, {n} starts each ({algo.upper()}, {step:,} steps)",
  )
  ours = " / ".join(f"{100 * r['success_rate']:.0f} %" for r in rows) + (
    f" ({algo.upper()}, {step:,} env steps, {n} starts each)"
  )
  table, table_md = _perturbation_table(ctx, "swingup", env_name, over, policy, algo)
  return Result(
    ours,
    "100 % / 90 % / 100 % (20 starts each)",
    plot,
    {"rows": rows, "run_dir": run_dir, "step": step, "perturbations": table},
    table_md=table_md,
  )


def exp_double_balance(ctx: Ctx) -> Result:
  """Report §2.6: double pendulum stabilisation (report: A2C; reward curves Fig. 8 e-g)."""
  run_dir = _train_or_reuse(ctx, "double_balance", "ppo", "double_cartpole_balance", ctx.s["ppo_double_balance"])
  algo, env_name, over, policy, step = _load_policy(run_dir)
  init, secs = common.EVAL_DEFAULTS[env_name]
  n = ctx.s["episodes"]
  r = ev.evaluate_policy(env_name, over, policy, episodes=n, init=init, seconds=secs, seed=ctx.cfg.seed)
  rows = run_io.read_jsonl(os.path.join(run_dir, "metrics.jsonl"))
  plt = _plt()
  fig, ax = plt.subplots(figsize=(6, 3.4))
  ax.plot([x["step"] for x in rows], [x["eval_reward"] for x in rows], "o-")
  ax.set_xlabel("env steps")
  ax.set_ylabel("eval reward")
  ax.set_title(f"double balance ({algo.upper()}): {100 * r['success_rate']:.0f} % of {n} held {secs:g} s", fontsize=9)
  ax.grid(alpha=0.3)
  plot = _save(fig, ctx.path("double_balance.png"))
  ours = (
    f"{100 * r['success_rate']:.0f} % of {n} Table 3 starts balanced for {secs:g} s "
    f"({algo.upper()}, {step:,} env steps)"
  )
  table, table_md = _perturbation_table(ctx, "double_balance", env_name, over, policy, algo)
  return Result(
    ours,
    "stabilised with A2C (reward curve rises and settles, Fig. 8 e-g; no success rate given)",
    plot,
    {"success_rate": r["success_rate"], "run_dir": run_dir, "perturbations": table},
    table_md=table_md,
  )


def exp_double_swingup(ctx: Ctx) -> Result:
  """Report §2.6-2.7: double swing-up, model-free (DDPG, failed) and model-based (PILCO-style)."""
  n = ctx.s["episodes"]
  env_name = "double_cartpole_swingup"
  init, secs = common.EVAL_DEFAULTS[env_name]
  details, parts = {}, []
  # model-free: the report's DDPG
  try:
    run_dir = _train_or_reuse(ctx, "double_swingup_mf", "ddpg", env_name, ctx.s["offpolicy"])
    algo, _, over, policy, step = _load_policy(run_dir)
    trained = ev.pick_checkpoint(run_dir, "last")[0]
    r = ev.evaluate_policy(env_name, over, policy, episodes=n, init=init, seconds=secs, seed=ctx.cfg.seed)
    details["model_free"] = {"algo": algo, "step": step, "trained_steps": trained, "success_rate": r["success_rate"]}
    # the best checkpoint can be an early one (evaluations that end in the overflow guard
    # are not eligible), so say both
    parts.append(
      f"model-free {algo.upper()} ({trained:,} steps trained, best checkpoint at "
      f"{step:,}): {100 * r['success_rate']:.0f} % of {n}"
    )
  except Exception as e:
    details["model_free"] = {"error": f"{type(e).__name__}: {e}"}
    parts.append(f"model-free: not run: {type(e).__name__}: {e}")
  # model-based: train.pilco (models.dynamics + a swing-up optimised through the model)
  try:
    over_p = dict(ctx.s["pilco"])
    if "eval_episodes" in over_p and not ctx.cfg.quick:
      over_p["eval_episodes"] = n
    pcfg = dataclasses.replace(
      pilco.defaults_for(env_name), seed=ctx.cfg.seed, out=os.path.join(ctx.cfg.runs_dir, "double_swingup_mb"), **over_p
    )
    res = pilco.train_pilco(pcfg, quiet=True).eval
    h = res["hold_test"]
    details["model_based"] = {
      "success_rate": res["success_rate"],
      "hold_test": h,
      "interaction_s": res.get("interaction_s"),
    }
    parts.append(
      f"model-based (PILCO-style): {100 * h['success_rate']:.0f} % of {h['episodes']} held "
      f"≥ {h['hold_seconds']:g} s (median held {h['median_held_s']:.1f} s); "
      f"{100 * res['success_rate']:.0f} % by train.evaluate's rule"
    )
  except Exception as e:
    details["model_based"] = {"error": f"{type(e).__name__}: {e}"}
    parts.append(f"model-based: not run: {type(e).__name__}: {str(e)[:200]}")
  labels, ours, rep = [], [], []
  if "success_rate" in details["model_free"]:
    labels.append("model-free")
    ours.append(100 * details["model_free"]["success_rate"])
    rep.append(0.0)
  if "hold_test" in details["model_based"]:
    labels.append("model-based\n(held ≥ 7 s)")
    ours.append(100 * details["model_based"]["hold_test"]["success_rate"])
    rep.append(100 / 7)
  plot = (
    _bars(
      ctx.path("double_swingup.png"),
      labels,
      ours,
      rep,
      "success (%)",
      "double swing-up (report: DDPG 0, model-based 1 of 7)",
    )
    if labels
    else None
  )
  if not labels:
    raise RuntimeError("; ".join(parts))
  return Result(
    "; ".join(parts),
    "model-free DDPG: failed (Fig. 8 a-d); model-based: 1 of 7 runs (25 s) swung up and held ~7 s",
    plot,
    details,
  )


def exp_dqn_jitter(ctx: Ctx) -> Result:
  """Report §2.5: DQN's actions jitter (frame-rate-bound discrete actions) vs continuous actions."""
  env = "cartpole_balance"
  n = ctx.s["episodes"]
  init, secs = common.EVAL_DEFAULTS[env]
  rows = []
  for key, algo, over in (("dqn", "dqn", ctx.s["offpolicy"]), ("continuous", "ppo", ctx.s["ppo_balance"])):
    run_dir = _train_or_reuse(ctx, key, algo, env, over)
    a, _, ov, policy, step = _load_policy(run_dir)
    r = ev.evaluate_policy(env, ov, policy, episodes=n, init=init, seconds=secs, seed=ctx.cfg.seed)
    rows.append(
      {
        "algo": a,
        "step": step,
        "jitter": r["action_jitter"],
        "jitter_N": r["action_jitter_N"],
        "success_rate": r["success_rate"],
      }
    )
  plot = _bars(
    ctx.path("dqn_jitter.png"),
    [f"{r['algo'].upper()}" for r in rows],
    [r["jitter_N"] for r in rows],
    None,
    "mean |Δu| per control step (N)",
    f"action jitter on {env} ({n} episodes)",
  )
  ours = "; ".join(
    f"{r['algo'].upper()} ({r['step']:,} steps): jitter {r['jitter_N']:.1f} N/step, "
    f"success {100 * r['success_rate']:.0f} %"
    for r in rows
  )
  return Result(
    ours, "DQN's output jitters (frame-rate bound); PPO fast and effective (no numbers)", plot, {"rows": rows}
  )


EXPERIMENTS: dict[str, tuple] = {
  "ekf_noise": ("EKF under three noise settings (Fig. 1)", exp_ekf_noise),
  "decimation": ("The decimation bug (§1.3.2)", exp_decimation),
  "dh_tables": ("DH tables vs model kinematics (App. B)", exp_dh_tables),
  "swingup": ("Single swing-up: still / Table 1 noise 10 s / 30 s (§2.5.1)", exp_swingup),
  "double_balance": ("Double balance (§2.6)", exp_double_balance),
  "double_swingup": ("Double swing-up, model-free and model-based (§2.6-2.7)", exp_double_swingup),
  "dqn_jitter": ("DQN vs continuous-action jitter (§2.5)", exp_dqn_jitter),
  "closed_loop": ("Distance walked vs velocity-estimate error (§1.3.1)", exp_closed_loop),
}


def run_experiment(ctx: Ctx, name: str) -> dict[str, Any]:
  title, fn = EXPERIMENTS[name]
  t0 = time.perf_counter()
  try:
    r = fn(ctx)
    row = {"name": name, "title": title, "status": "ok", **r._asdict()}
  except Exception as e:
    traceback.print_exc()
    row = {
      "name": name,
      "title": title,
      "status": f"not run: {type(e).__name__}: {str(e)[:300]}",
      "ours": None,
      "report": None,
      "plot": None,
      "details": None,
      "notes": "",
    }
  row["wall_s"] = time.perf_counter() - t0
  print(
    f"[reproduce] {name}: {row['status']} ({row['wall_s']:.0f} s)" + (f" — {row['ours']}" if row["ours"] else ""),
    flush=True,
  )
  return row


def _write_text(path: str, text: str) -> None:
  d = os.path.dirname(os.path.abspath(path))
  os.makedirs(d, exist_ok=True)
  tmp = os.path.join(d, f".{os.path.basename(path)}.tmp{os.getpid()}")
  with open(tmp, "w") as fh:
    fh.write(text)
  os.replace(tmp, path)


def _md_cell(s: str | None) -> str:
  return "" if s is None else str(s).replace("|", "\\|").replace("\n", " ")


def write_markdown(cfg: ReproduceConfig, rows: list[dict[str, Any]], wall_s: float) -> str:
  md_dir = os.path.dirname(os.path.abspath(cfg.md))
  mode = "--quick" if cfg.quick else "full"
  lines = ["# Reproduction of the report's experiments", ""]
  if cfg.quick:
    lines += [
      "> **These are `--quick` numbers** (tiny training budgets and horizons, as CI runs them):",
      "> they show that every experiment runs end to end, not the trained results. Run",
      "> `python -m train.reproduce` (no `--quick`) for real numbers.",
      "",
    ]
  import jax

  lines += [
    f"Generated by `python -m train.reproduce{' --quick' if cfg.quick else ''}` "
    f"({mode} settings, seed {cfg.seed}) on {datetime.datetime.now():%Y-%m-%d %H:%M}, "
    f"{platform.machine()} with {os.cpu_count()} CPU cores, jax {jax.__version__} "
    f"({jax.default_backend()}); {wall_s / 60:.1f} min in all. Plots: `{cfg.out}/`.",
    "",
    f"Load average when written (1 / 5 / 15 min): "
    f"{' / '.join(f'{x:.1f}' for x in os.getloadavg())} (above {os.cpu_count()}, the "
    f"core count, the machine was shared and the wall times are long).",
    "",
    "| experiment | report | ours | status | wall |",
    "|---|---|---|---|---:|",
  ]
  kept = [r["name"] for r in rows if r.get("kept")]
  if kept:
    lines[-2:-2] = [
      f"Rows kept from an earlier invocation with the same settings and seed (this one "
      f"re-ran only `--only {cfg.only}`): {', '.join(kept)}.",
      "",
    ]
  for r in rows:
    lines.append(
      f"| {_md_cell(r['title'])} | {_md_cell(r['report'])} | {_md_cell(r['ours'])} | "
      f"{_md_cell(r['status'])} | {r['wall_s']:.0f} s |"
    )
  lines.append("")
  for r in rows:
    lines += [f"## {r['title']}", ""]
    if r["status"] != "ok":
      lines += [f"{r['status']}", ""]
      continue
    lines += [f"- report: {r['report']}", f"- ours: {r['ours']}"]
    if r.get("notes"):
      lines.append(f"- settings: {r['notes']}")
    lines.append("")
    if r["plot"]:
      rel = os.path.relpath(os.path.abspath(r["plot"]), md_dir)
      lines += [f"![{r['name']}]({rel})", ""]
    if r.get("table_md"):
      lines += [r["table_md"], ""]
  text = "\n".join(lines)
  _write_text(cfg.md, text)
  return text


def _merge_previous(cfg: ReproduceConfig, rows: list[dict[str, Any]], wall: float):
  """With ``--only``, keep the other experiments' rows of an earlier run of the same mode and seed.

  So one experiment can be re-run without re-running (or losing) the rest;
  a previous results.json of the other mode or seed is not mixed in.
  """
  path = os.path.join(cfg.out, "results.json")
  if not cfg.only or not os.path.exists(path):
    return rows, wall
  with open(path) as fh:
    prev = json.load(fh)
  pc = prev.get("config", {})
  if bool(pc.get("quick")) != cfg.quick or pc.get("seed") != cfg.seed:
    return rows, wall
  new = {r["name"]: r for r in rows}
  old = {r["name"]: r for r in prev.get("rows", []) if r.get("name") in EXPERIMENTS}
  merged = [new.get(n) or {**old[n], "kept": True} for n in EXPERIMENTS if n in new or n in old]
  kept = sum(old[n]["wall_s"] for n in old if n not in new)
  return merged, wall + kept


def reproduce(cfg: ReproduceConfig) -> list[dict[str, Any]]:
  names = [s for s in cfg.only.split(",") if s] or list(EXPERIMENTS)
  for s in names:
    if s not in EXPERIMENTS:
      raise ValueError(f"--only: {s!r} unknown; valid: {', '.join(EXPERIMENTS)}")
  reuse = {}
  for item in (s for s in cfg.reuse.split(",") if s):
    k, _, v = item.partition("=")
    if not v or not os.path.isdir(v):
      raise ValueError(f"--reuse {item!r}: expected name=RUN_DIR with an existing folder")
    reuse[k] = v
  os.makedirs(cfg.out, exist_ok=True)
  os.makedirs(cfg.runs_dir, exist_ok=True)
  ctx = Ctx(cfg, QUICK if cfg.quick else FULL, reuse)
  t0 = time.perf_counter()
  rows = [run_experiment(ctx, n) for n in names]
  wall = time.perf_counter() - t0
  rows, wall = _merge_previous(cfg, rows, wall)
  run_io.write_json(
    os.path.join(cfg.out, "results.json"), {"config": dataclasses.asdict(cfg), "wall_s": wall, "rows": rows}
  )
  write_markdown(cfg, rows, wall)
  print(f"[reproduce] wrote {cfg.md} and {cfg.out}/ ({wall:.0f} s)")
  return rows


def main(argv: Sequence[str] | None = None) -> int:
  p = argparse.ArgumentParser(
    prog="python -m train.reproduce",
    description=__doc__.split("\n\n")[0],
    epilog=__doc__.split("\n\n", 1)[1],
    formatter_class=argparse.RawDescriptionHelpFormatter,
  )
  p.add_argument("--quick", action="store_true", help="tiny settings (CI)")
  for f in dataclasses.fields(ReproduceConfig):
    if f.name in ("quick",):
      continue
    p.add_argument("--" + f.name.replace("_", "-"), type=int if f.name == "seed" else str, default=f.default)
  cfg = ReproduceConfig(**vars(p.parse_args(argv)))
  try:
    reproduce(cfg)
  except ValueError as e:
    print(f"python -m train.reproduce: error: {e}", file=sys.stderr)
    return 2
  return 0


if __name__ == "__main__":
  sys.exit(main())
