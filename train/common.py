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

import numpy as np

import mjx_envs
from toolkit import cli, video
from toolkit import distributed as dist
from toolkit import io as run_io
from train import brax_ppo, plots, policies, run_config
from train import evaluate as ev

EVAL_DEFAULTS = ev.EVAL_DEFAULTS
# Seed offsets of the evaluations' starts: the final evaluation (+10 000), the report's tests (+20 000)
# and the periodic evaluation (+50 000) draw different starts.
PERIODIC_SEED_OFFSET = 50_000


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

  def __init__(self, algo: str, cfg, run_dir: str | None, start_step: int, restore, wall_offset: float, quiet: bool):
    self.algo, self.cfg, self.run_dir = algo, cfg, run_dir
    self.start_step, self.restore, self.wall_offset = start_step, restore, wall_offset
    # Process 0 writes the run folder; the other processes of a multi-process run train their env
    # shard and write nothing (Brax calls the progress and checkpoint callbacks on process 0 only,
    # except the step-0 checkpoint, which :meth:`checkpoint` skips elsewhere).
    self.writer = dist.is_writer()
    self.quiet = quiet or not self.writer
    self.env = mjx_envs.make(cfg.env, **env_overrides(cfg))
    self.metrics_path = os.path.join(run_dir, "metrics.jsonl") if run_dir else None
    self.t0 = time.perf_counter()
    self._calls = []
    self._bar = None
    self.compile_s = None
    # set by evaluate_checkpoint: the periodic evaluation's batch, and its scores awaiting Brax's progress call
    self._eval_batch = None
    self._pending: tuple[int, dict[str, float], float, Any] | None = None
    self.early_stop: dict[str, Any] | None = None

  # ---- construction --------------------------------------------------
  @classmethod
  def start(cls, algo: str, cfg, quiet: bool = False) -> Run:
    cfg = cfg.validate()
    start_processes(cfg)
    if dist.process_count() > 1 and getattr(cfg, "stop_success_rate", None) is not None:
      # Brax calls the progress callback, where the rule is checked, on process 0 alone: a stop there
      # would leave the other processes waiting in the next epoch's gradient all-reduce.
      if dist.is_writer() and not quiet:
        print(f"stop_success_rate={cfg.stop_success_rate} is off on {dist.process_count()} processes", file=sys.stderr)
      cfg = dataclasses.replace(cfg, stop_success_rate=None)
    if getattr(cfg, "resume", None):
      return cls._resume(algo, cfg, quiet)
    if not dist.is_writer():
      return cls(algo, cfg, None, 0, None, 0.0, quiet)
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
    launch = {k: getattr(cfg, k) for k in dist.LAUNCH_FIELDS if hasattr(cfg, k)}  # this launch's, not saved
    cfg = dataclasses.replace(saved_cfg, resume=run_dir, **launch)
    ck = run_io.latest_checkpoint(run_dir)
    if ck is None:
      step, restore = 0, None
    else:
      step, restore = ck[0], policies.restore_for(algo, run_io.load_checkpoint(ck[1]))
    rows = [r for r in run_io.read_jsonl(os.path.join(run_dir, "metrics.jsonl")) if r["step"] <= step]
    if dist.is_writer():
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
        # how a run was launched is not part of what it is: a resume or an evaluation may use another
        "config": {k: v for k, v in cli.to_dict(cfg).items() if k not in dist.LAUNCH_FIELDS},
        "processes": dist.process_count(),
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
    """Log one evaluation's row (``metrics.jsonl``, the progress bar): Brax's ``progress_fn``.

    With :meth:`evaluate_checkpoint` as the policy callback, the row also holds that evaluation's
    scores, and a config's ``stop_success_rate`` ends training here (:class:`StopTraining`)."""
    pending = self._pending if self._pending is not None and self._pending[0] == int(step) else None
    now = time.perf_counter() - self.t0
    if pending is not None:  # (step, scores, wall time of the scores, params)
      metrics = {**metrics, **pending[1]}
      now = pending[2]
      self._pending = None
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
    stop = getattr(self.cfg, "stop_success_rate", None)
    stopping = pending is not None and stop is not None and row["eval/success_rate"] >= stop
    if stopping:
      row["early_stop"] = 1.0
    if not (self.start_step and step == 0):  # the resume point is already logged
      run_io.append_jsonl(self.metrics_path, row)
    self._update_bar(abs_step, row)
    if stopping:
      self.early_stop = {
        "reason": (
          f"periodic evaluation at {abs_step:,} steps: success {100 * row['eval/success_rate']:.1f} % of "
          f"{int(row['eval/episodes'])} evaluation starts >= stop_success_rate {100 * stop:.1f} %"
        ),
        "step": abs_step,
        "success_rate": row["eval/success_rate"],
        "stop_success_rate": stop,
        "num_timesteps": self.cfg.num_timesteps,
      }
      raise StopTraining(abs_step, pending[3])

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
    if self.writer:
      run_io.save_checkpoint(self.run_dir, self.start_step + int(step), params)

  # ---- evaluations ---------------------------------------------------
  def eval_protocol(self) -> tuple[str | None, float | None]:
    """(init, seconds) of the final evaluation: the config's, else the task's (``EVAL_DEFAULTS``)."""
    d_init, d_secs = EVAL_DEFAULTS.get(self.cfg.env, (None, None))
    return self.cfg.eval_init or d_init, self.cfg.eval_seconds or d_secs

  def periodic_test(self) -> ev.Test:
    """The periodic evaluation: the final evaluation's protocol on ``num_eval_envs`` starts of their own
    seed, the same starts at every evaluation (apart from the final evaluation's, which score the result)."""
    init, secs = self.eval_protocol()
    return ev.Test(init, secs, int(self.cfg.seed) + PERIODIC_SEED_OFFSET, int(self.cfg.num_eval_envs))

  def evaluate_checkpoint(self, step: int, make_policy, params) -> None:
    """Brax's ``policy_params_fn`` for a trainer run with ``run_evals=False``: checkpoint ``params``
    and score them on :meth:`periodic_test`, in the program the final evaluation reuses (one
    rollout program per run instead of Brax's evaluator and ours). The scores join the row that
    :meth:`progress` writes for this step; Brax calls no progress at step 0, so that row is written
    here.

    Several processes: Brax calls this on every process at step 0 and on process 0 alone after. The
    others wait for process 0's first evaluation (its compile) at step 0, so that all enter the first
    training epoch together: on CPU a collective's first call waits at most 30 s for its peers (gloo).
    Later evaluations reuse the compiled program."""
    if not self.writer:
      if int(step) == 0:
        dist.barrier("train.common.Run.evaluate_checkpoint.0", FINISH_WAIT_S)
      return
    try:
      self.checkpoint(step, make_policy, params)
      if self.start_step and int(step) == 0:  # the resume point: scored and logged before the restart
        self.progress(0, {})
        return
      self._eval_batch = int(self.cfg.num_eval_envs)
      self._pending = (int(step), *self._periodic_scores(params), params)
      if int(step) == 0:
        self.progress(0, {})
    finally:
      if int(step) == 0:
        dist.barrier("train.common.Run.evaluate_checkpoint.0", FINISH_WAIT_S)

  def _periodic_scores(self, params) -> tuple[dict[str, float], float]:
    """(the ``eval/...`` fields of a row, the wall time at which they were measured) of ``params``."""
    t = self.periodic_test()
    policy = policies.make_policy(self.algo, self.cfg, self.env.observation_size, self.env.action_size, params)
    res = ev.evaluate_tests(self.cfg.env, env_overrides(self.cfg), policy, {"periodic": t}, batch=t.episodes)
    res = res["periodic"]
    nan = float(np.mean(~np.isfinite(res["_traj"]["qpos"]).all(axis=(1, 2))))
    scores = {
      "eval/episode_reward": res["mean_return"],
      "eval/episode_reward_std": res["std_return"],
      "eval/success_rate": float("nan") if res["success_rate"] is None else res["success_rate"],
      "eval/rail_rate": res["rail_rate"],
      "eval/terminated_rate": res["terminated_rate"],
      "eval/episode_end/nan": nan,
      "eval/episodes": float(t.episodes),
      "eval/wall_s": res["eval_wall_s"],
    }
    return scores, time.perf_counter() - self.t0

  # ---- the end -------------------------------------------------------
  def finish(self, params) -> TrainResult:
    """Process 0 evaluates and writes the run folder's end; every process returns when it is done."""
    if not self.writer:  # wait for process 0's evaluation: no process leaves the runtime early
      dist.barrier("train.common.Run.finish", FINISH_WAIT_S)
      return TrainResult(None, {}, params)
    try:
      return self._finish(params)
    finally:
      dist.barrier("train.common.Run.finish", FINISH_WAIT_S)

  def _finish(self, params) -> TrainResult:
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
    init, secs = self.eval_protocol()
    tests = {"main": ev.Test(init, secs, cfg.seed + 10_000, cfg.eval_episodes)}
    report = env.family == "single" and not ev.is_balance(cfg.env)
    if report:
      # The report's three tests (§2.5.1), at the final evaluation's episode count.
      tests.update(
        {tag: ev.Test(ini, s, cfg.seed + 20_000, cfg.eval_episodes) for tag, ini, s, _ in ev.REPORT_PROTOCOL}
      )
    # One compiled rollout for every test: the periodic evaluation's where it ran (its batch, the final
    # evaluation's length), longer tests as consecutive chunks of it.
    scored = ev.evaluate_tests(
      cfg.env,
      env_overrides(cfg),
      policy,
      tests,
      batch=self._eval_batch or cfg.eval_episodes,
      chunk_test="main",
    )
    res = scored["main"]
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
    if hasattr(cfg, "stop_success_rate"):  # None: trained num_timesteps (no stop rule, or never met)
      result["early_stop"] = self.early_stop
    protocol = {}
    if report:
      protocol = {tag: scored[tag] for tag, *_ in ev.REPORT_PROTOCOL}
      result["report_protocol"] = {
        tag: {**ev._public(protocol[tag]), "report_success_rate": rep} for tag, _, _, rep in ev.REPORT_PROTOCOL
      }
    if cfg.video:
      result["videos"] = ev.write_videos(res, self.run_dir)

      if video.render_available() is None:
        # rollout.mp4: from the still start where the task has one.
        one = protocol.get("still_10s", res)
        tr = one["_traj"]
        q = np.concatenate([tr["qpos0"][0][None], tr["qpos"][0]], axis=0)
        result["videos"]["rollout"] = os.path.basename(
          video.render_qpos(
            ev.video_model(one["_env"].mj_model), q, one["_env"].dt, os.path.join(self.run_dir, "rollout.mp4")
          )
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


def train_brax_ppo(run: Run, train_kwargs: dict[str, Any], **extra) -> TrainResult:
  """Brax's PPO trainer for the rest of ``run``'s steps, evaluated, checkpointed and stopped by the
  run shell (:meth:`Run.evaluate_checkpoint`, :meth:`Run.progress`, :class:`StopTraining`); the
  run's :meth:`Run.finish`. ``train_kwargs``: the config's; ``extra``: more of Brax's arguments
  (``wrap_env_fn``). The one home of this call for :mod:`train.ppo` and :mod:`train.curriculum`."""
  from brax.training.agents.ppo import train as ppo

  env = run.env
  steps_left, num_evals = run.remaining()
  try:
    _, params, _ = ppo.train(
      environment=env,
      num_timesteps=steps_left,
      num_evals=num_evals,
      episode_length=env.episode_length,
      seed=run.train_seed(),
      restore_params=run.restore,
      # the run shell evaluates (Run.evaluate_checkpoint): Brax's evaluator would be one more program
      run_evals=False,
      eval_env=brax_ppo.UnevaluatedEnv(env),
      progress_fn=run.progress,
      policy_params_fn=run.evaluate_checkpoint,
      **extra,
      **train_kwargs,
    )
  except StopTraining as stop:
    params = stop.params
  return run.finish(params)


class StopTraining(Exception):
  """Raised out of a trainer's progress callback when the run's stop rule is met (Brax's trainers
  have no stop of their own); ``params`` are that evaluation's, which its checkpoint also holds."""

  def __init__(self, step: int, params):
    super().__init__(f"stop rule met at {step:,} steps")
    self.step, self.params = step, params


# How long the other processes of a multi-process run wait for process 0's final evaluation.
FINISH_WAIT_S = 6 * 3600


def start_processes(cfg) -> None:
  """Join a multi-process run when ``cfg``'s launch fields or the environment ask for one
  (:mod:`toolkit.distributed`: flags, ``JAX_COORDINATOR_ADDRESS``/``JAX_NUM_PROCESSES``/
  ``JAX_PROCESS_ID``, a SLURM step); before the env puts anything on a device. One process: nothing.

  Brax's PPO and SAC are written for several processes (each steps ``num_envs / processes`` envs,
  the gradients are averaged over every device of every process, process 0 evaluates). JAX's
  shard_map-based ``pmap`` returns process-spanning arrays that Brax's metric averaging cannot read
  (``jnp.mean`` of an array with shards on another process), so a multi-process run keeps the
  classic ``pmap`` (``jax_pmap_shmap_merge`` off), which returns this process's shards.
  """
  if not isinstance(cfg, dist.LaunchConfig):
    return
  dist.initialize(dist.resolve(cfg))
  if dist.process_count() > 1:
    import jax

    jax.config.update("jax_pmap_shmap_merge", False)
    n = dist.process_count() * jax.local_device_count()
    for k in ("num_envs", "num_eval_envs"):
      v = getattr(cfg, k, None)
      if v is not None and v % n:
        raise ValueError(
          f"{k}={v}: expected a multiple of the {n} devices of the {dist.process_count()} processes "
          "(each device steps an equal share)"
        )


class TrainResult(NamedTuple):
  run_dir: str
  eval: dict[str, Any]
  params: Any
