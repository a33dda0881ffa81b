"""The shell shared by the training entry points: config → run folder → progress → eval.

``Run`` owns everything impure around a Brax training call: it validates the
config before anything compiles, creates ``runs/<env>-<algo>-<timestamp>/``
with a complete ``config.json``, appends ``metrics.jsonl`` and saves an
orbax checkpoint at each evaluation (atomically), drives the progress bar,
and at the end evaluates the policy with :mod:`train.evaluate`, plots the
reward curve and renders videos.
"""

from __future__ import annotations

import dataclasses
import datetime
import os
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import mjx_envs
from toolkit import cli, video
from toolkit import io as run_io
from train import evaluate as ev
from train import plots, policies, run_config

EVAL_DEFAULTS = ev.EVAL_DEFAULTS


env_overrides = run_config.env_overrides


def parse_cli(cls: type, defaults_for: Callable[[str], Any], argv: Sequence[str] | None, prog: str, description: str):
  """Parse ``--env`` first so that ``--help`` and defaults are the env's tuned ones."""
  import argparse

  argv = list(sys.argv[1:] if argv is None else argv)
  pre = argparse.ArgumentParser(add_help=False)
  pre.add_argument("--env", default=cls().env)
  known, _ = pre.parse_known_args(argv)
  if known.env not in mjx_envs.names():
    print(f"{prog}: error: --env {known.env!r}: unknown; valid names: {', '.join(mjx_envs.names())}", file=sys.stderr)
    raise SystemExit(2)
  cfg = cli.parse(cls, defaults_for(known.env), argv, prog=prog, description=description)
  try:
    return cfg.validate()
  except ValueError as e:
    print(f"{prog}: error: {e}", file=sys.stderr)
    raise SystemExit(2) from None


class Run:
  """One training run's folder and its impure outer loop."""

  def __init__(self, algo: str, cfg, run_dir: str, start_step: int, restore, wall_offset: float, quiet: bool):
    self.algo, self.cfg, self.run_dir = algo, cfg, run_dir
    self.start_step, self.restore, self.wall_offset = start_step, restore, wall_offset
    self.quiet = quiet
    self.env = mjx_envs.make(cfg.env, **env_overrides(cfg))
    self.metrics_path = os.path.join(run_dir, "metrics.jsonl")
    self.t0 = time.perf_counter()
    self._calls = []
    self._bar = None
    self.compile_s = None

  # ---- construction --------------------------------------------------
  @classmethod
  def start(cls, algo: str, cfg, quiet: bool = False) -> Run:
    cfg = cfg.validate()
    if getattr(cfg, "resume", None):
      return cls._resume(algo, cfg, quiet)
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    # Absolute once, here: orbax (SAC's staging folder, every checkpoint) refuses
    # relative paths, and the default --out is the relative "runs".
    out = os.path.abspath(cfg.out)
    run_dir = os.path.join(out, f"{cfg.env}-{algo}-{stamp}")
    n = 1
    while os.path.exists(run_dir):
      n += 1
      run_dir = os.path.join(out, f"{cfg.env}-{algo}-{stamp}-{n}")
    os.makedirs(run_dir)
    run = cls(algo, cfg, run_dir, 0, None, 0.0, quiet)
    run._write_config()
    return run

  @classmethod
  def _resume(cls, algo: str, cfg, quiet: bool) -> Run:
    import json

    run_dir = os.path.abspath(cfg.resume)
    with open(os.path.join(run_dir, "config.json")) as f:
      saved = json.load(f)
    if saved.get("algo") != algo:
      raise ValueError(f"resume={run_dir!r} is a {saved.get('algo')} run, not {algo}")
    saved_cfg = run_config.from_saved(type(cfg), saved["config"])
    cfg = dataclasses.replace(saved_cfg, resume=run_dir)
    ck = run_io.latest_checkpoint(run_dir)
    if ck is None:
      step, restore = 0, None
    else:
      step, restore = ck[0], policies.restore_for(algo, run_io.load_checkpoint(ck[1]))
    rows = [r for r in run_io.read_jsonl(os.path.join(run_dir, "metrics.jsonl")) if r["step"] <= step]
    tmp = os.path.join(run_dir, "metrics.jsonl.tmp")
    with open(tmp, "w") as f:
      for r in rows:
        f.write(json.dumps(r, sort_keys=True) + "\n")
    os.replace(tmp, os.path.join(run_dir, "metrics.jsonl"))
    wall = rows[-1]["wall_s"] if rows else 0.0
    run = cls(algo, cfg, run_dir, step, restore, wall, quiet)
    if not quiet:
      print(f"resuming {run_dir} from step {step:,}")
    return run

  def _write_config(self) -> None:
    import brax
    import jax
    import mujoco

    cfg = dataclasses.replace(self.cfg, resume=None) if hasattr(self.cfg, "resume") else self.cfg
    run_io.write_json(
      os.path.join(self.run_dir, "config.json"),
      {
        "algo": self.algo,
        "config": cli.to_dict(cfg),
        "env": cfg.env,
        "env_overrides": env_overrides(cfg),
        "env_config": dataclasses.asdict(self.env.config),
        "versions": {"jax": jax.__version__, "brax": brax.__version__, "mujoco": mujoco.__version__},
        "created": datetime.datetime.now().isoformat(timespec="seconds"),
      },
    )

  # ---- what the Brax call needs --------------------------------------
  def remaining(self) -> tuple[int, int]:
    """(env steps still to train, num_evals for the Brax call)."""
    interval = self.cfg.num_timesteps / (self.cfg.num_evals - 1)
    left = max(0, self.cfg.num_timesteps - self.start_step)
    evals_left = max(1, int(round(left / interval)))
    return left, evals_left + 1

  def train_seed(self) -> int:
    # A resumed run must not replay the exact env randomness of its start.
    return int(self.cfg.seed) + int(self.start_step)

  def progress(self, step: int, metrics: dict[str, Any]) -> None:
    now = time.perf_counter() - self.t0
    self._calls.append(now)
    abs_step = self.start_step + int(step)
    if len(self._calls) == 3:
      c = self._calls
      # time to the 2nd call minus one steady interval (the 2nd-3rd)
      self.compile_s = min(c[1], max(0.0, c[1] - (c[2] - c[1])))
    row = {"step": abs_step, "wall_s": self.wall_offset + now}
    for k, v in metrics.items():
      try:
        row[k] = float(v)
      except (TypeError, ValueError):
        continue
    row["eval_reward"] = row.get("eval/episode_reward", float("nan"))
    row["eval_reward_std"] = row.get("eval/episode_reward_std", float("nan"))
    if not (self.start_step and step == 0):  # the resume point is already logged
      run_io.append_jsonl(self.metrics_path, row)
    self._update_bar(abs_step, row)

  def _update_bar(self, abs_step: int, row: dict[str, Any]) -> None:
    if self.quiet:
      return
    if self._bar is None:
      from tqdm.auto import tqdm

      self._bar = tqdm(
        total=self.cfg.num_timesteps,
        initial=self.start_step,
        unit="step",
        unit_scale=True,
        dynamic_ncols=True,
        desc=f"{self.cfg.env} {self.algo}",
        bar_format="{desc}: {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} "
        "[{elapsed}<{remaining}, {rate_fmt}] {postfix}",
      )
    if abs_step > self._bar.total:  # Brax rounds the run up to whole epochs
      self._bar.total = abs_step
    self._bar.update(max(0, abs_step - self._bar.n))
    post = f"eval reward {row['eval_reward']:.1f}"
    if self.compile_s is not None:
      post += f", compile ≈{self.compile_s:.0f}s"
    self._bar.set_postfix_str(post)

  def checkpoint(self, step: int, make_policy, params) -> None:
    del make_policy
    run_io.save_checkpoint(self.run_dir, self.start_step + int(step), params)

  # ---- the end -------------------------------------------------------
  def finish(self, params) -> TrainResult:

    if self._bar is not None:
      self._bar.close()
    train_wall = self.wall_offset + (time.perf_counter() - self.t0)
    cfg, env = self.cfg, self.env
    rows = run_io.read_jsonl(self.metrics_path)
    if rows:
      plots.reward_curve(rows, os.path.join(self.run_dir, "reward_curve.png"), f"{cfg.env} — {self.algo.upper()}")
    ck_step, ck_path = ev.pick_checkpoint(self.run_dir, cfg.final_checkpoint)
    if cfg.final_checkpoint != "last":
      # PPO on these tasks can collapse late in a run (measured: double
      # balance, eval reward 1077 -> 117 at the last of 17 evaluations); the
      # run folder keeps every evaluation's checkpoint, so score the best.
      params = policies.restore_for(self.algo, run_io.load_checkpoint(ck_path))
    policy = policies.make_policy(self.algo, cfg, env.observation_size, env.action_size, params)
    d_init, d_secs = EVAL_DEFAULTS.get(cfg.env, (None, None))
    init = cfg.eval_init or d_init
    secs = cfg.eval_seconds or d_secs
    over = env_overrides(cfg)
    res = ev.evaluate_policy(
      cfg.env, over, policy, episodes=cfg.eval_episodes, init=init, seconds=secs, seed=cfg.seed + 10_000
    )
    result = ev._public(res)
    result.update(
      env=cfg.env,
      algo=self.algo,
      checkpoint_step=ck_step,
      checkpoint=cfg.final_checkpoint,
      last_step=run_io.latest_checkpoint(self.run_dir)[0],
      train_wall_s=train_wall,
      compile_s=self.compile_s,
    )
    protocol = {}
    if env.family == "single" and not ev.is_balance(cfg.env):
      # The report's three tests (§2.5.1), at the final evaluation's episode count.
      for tag, ini, s, rep in ev.REPORT_PROTOCOL:
        protocol[tag] = ev.evaluate_policy(
          cfg.env, over, policy, episodes=cfg.eval_episodes, init=ini, seconds=s, seed=cfg.seed + 20_000
        )
        result.setdefault("report_protocol", {})[tag] = {**ev._public(protocol[tag]), "report_success_rate": rep}
    if cfg.video:
      result["videos"] = ev.write_videos(res, self.run_dir)

      if video.render_available() is None:
        import numpy as np

        # rollout.mp4: from the still start where the task has one.
        one = protocol.get("still_10s", res)
        tr = one["_traj"]
        q = np.concatenate([tr["qpos0"][0][None], tr["qpos"][0]], axis=0)
        result["videos"]["rollout"] = os.path.basename(
          video.render_qpos(one["_env"].mj_model, q, one["_env"].dt, os.path.join(self.run_dir, "rollout.mp4"))
        )
    run_io.write_json(os.path.join(self.run_dir, "eval.json"), result)
    if not self.quiet:
      print(ev.format_result(result))
      print(
        f"wall time {train_wall:.0f} s (training incl. compile; compile ≈ "
        f"{self.compile_s if self.compile_s is not None else float('nan'):.0f} s); "
        f"run folder: {self.run_dir}"
      )
    return TrainResult(self.run_dir, result, params)


class TrainResult(NamedTuple):
  run_dir: str
  eval: dict[str, Any]
  params: Any
