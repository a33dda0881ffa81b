"""PPO through a curriculum of start distributions: ``python -m train.curriculum --env cartpole_balance``.

The report's §2.4 trains the balance level by level (Table 3 levels (1) → (2) → (3)), each level
warm-started from the previous level's parameters. ``--levels`` names the training start
distributions in order (``mjx_envs.initial_states``). Every level but the last trains
``--level-steps`` env steps with no evaluation; the last level trains the rest of
``--num-timesteps`` in the run shell (:class:`train.common.Run`: periodic evaluations,
checkpoints, the final evaluation on the task's evaluation starts), so the run folder is a PPO
run folder with ``algo: curriculum`` and ``train.evaluate RUN_DIR`` scores it. The earlier
levels' progress goes to ``curriculum_metrics.jsonl``; ``metrics.jsonl`` counts every level's
env steps and wall time.

``--action-scale k`` gives the env ``k`` times the policy's action (clipped to its range), so
that the tanh-squashed policy can reach full force (:mod:`train.action_scale`).

Each level is a PPO program of its own (its starts are constants in it), so each compiles once;
the persistent compile cache serves them to later runs.

Resume (``--resume RUN_DIR``) continues the last level from its last checkpoint; the earlier
levels are not run again.
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time

import mjx_envs
from toolkit import io as run_io
from train import action_scale as scale_lib
from train import brax_ppo, common, export, ppo

CURRICULA = {
  # Table 3 levels (1) -> (3) (§2.4); the last level is the evaluated one.
  "cartpole_balance": dict(levels="balance_1,balance_2,balance_3"),
}


@dataclasses.dataclass(frozen=True)
class CurriculumConfig(ppo.PPOConfig):
  """PPO trained level by level. Every field is a CLI flag (``--levels`` ...)."""

  levels: str = dataclasses.field(
    default="balance_1,balance_2,balance_3",
    metadata={
      "help": "training start distributions in order, comma-separated (mjx_envs.initial_states names); "
      "the last is the run's training init"
    },
  )
  level_steps: int = dataclasses.field(
    default=200_000, metadata={"help": "env steps of each level before the last (the last trains the rest)"}
  )

  action_scale: float = dataclasses.field(default=1.0, metadata={"help": scale_lib.FIELD_HELP})

  def level_names(self) -> tuple[str, ...]:
    return tuple(s.strip() for s in self.levels.split(",") if s.strip())

  def validate(self) -> CurriculumConfig:
    super().validate()
    names = self.level_names()
    if not names:
      raise ValueError(f"levels={self.levels!r}: expected one or more initial-state names, comma-separated")
    base = mjx_envs.default_config(self.env)
    for lvl in names:
      try:
        dataclasses.replace(base, init=lvl).validate()
      except ValueError as e:
        raise ValueError(f"levels: level {lvl!r}: {e}") from None
    if self.init is not None and self.init != names[-1]:
      raise ValueError(
        f"init={self.init!r}: a curriculum trains its last level {names[-1]!r} in the run; leave init unset"
      )
    if not (isinstance(self.level_steps, int) and not isinstance(self.level_steps, bool) and self.level_steps >= 1):
      raise ValueError(f"level_steps={self.level_steps!r}: expected an integer >= 1")
    scale_lib.validate(self.action_scale)
    earlier = self.level_steps * (len(names) - 1)
    if earlier >= self.num_timesteps:
      raise ValueError(
        f"level_steps={self.level_steps}: the {len(names) - 1} level(s) before the last take {earlier:,} "
        f"env steps, leaving none of num_timesteps={self.num_timesteps:,} for the last level"
      )
    return self


CONFIG_CLS = CurriculumConfig


def defaults_for(env: str) -> CurriculumConfig:
  return dataclasses.replace(CurriculumConfig(**dataclasses.asdict(ppo.defaults_for(env))), **CURRICULA.get(env, {}))


def make_policy(cfg, obs_size: int, act_size: int, params, deterministic: bool = True):
  return scale_lib.scaled(brax_ppo.make_policy(cfg, obs_size, act_size, params, deterministic), float(cfg.action_scale))


def export_numpy(cfg, params):
  if cfg.action_scale != 1.0:
    raise ValueError(
      f"action_scale={cfg.action_scale}: the exported policy format has no action scale (tanh of the last "
      "layer); evaluate this run in MJX"
    )
  return export.brax_export("ppo", cfg, params)


def train_levels(cfg: CurriculumConfig, run_dir: str, quiet: bool = True):
  """Every level but the last, in order, each warm-started from the previous one.

  Returns ``(params or None, env steps trained)``; each level's progress rows go to
  ``RUN_DIR/curriculum_metrics.jsonl``."""
  from brax.training.agents.ppo import train as brax_train

  log = os.path.join(run_dir, "curriculum_metrics.jsonl")
  params, done, t0 = None, 0, time.perf_counter()
  for lvl in cfg.level_names()[:-1]:
    env = mjx_envs.make(cfg.env, **{**common.env_overrides(cfg), "init": lvl})
    ran = {"step": 0}  # Brax rounds a level up to whole epochs: count what it ran

    def progress(step, metrics, lvl=lvl, base=done, ran=ran):
      ran["step"] = max(ran["step"], int(step))
      row = {"level": lvl, "step": base + int(step), "wall_s": time.perf_counter() - t0}
      for k, v in metrics.items():
        try:
          row[k] = float(v)
        except (TypeError, ValueError):
          continue
      run_io.append_jsonl(log, row)
      if not quiet:
        print(f"curriculum level {lvl}: step {row['step']:,}")

    _, params, _ = brax_train.train(
      environment=env,
      num_timesteps=cfg.level_steps,
      num_evals=2,
      episode_length=env.episode_length,
      # seed + env steps done, as Run.train_seed gives the last level: no two levels share env randomness
      seed=int(cfg.seed) + done,
      restore_params=params,
      run_evals=False,
      eval_env=brax_ppo.UnevaluatedEnv(env),  # no evaluation here: Brax's evaluator would still compile
      progress_fn=progress,
      wrap_env_fn=scale_lib.wrap_env_fn(float(cfg.action_scale)),
      **cfg.train_kwargs(),
    )
    done += max(ran["step"], cfg.level_steps)
  return params, done


def train_curriculum(cfg: CurriculumConfig, quiet: bool = False):
  """Run the curriculum per ``cfg``; returns a TrainResult (run_dir, eval, params)."""
  cfg = dataclasses.replace(cfg.validate(), init=cfg.level_names()[-1])
  run = common.Run.start("curriculum", cfg, quiet=quiet)
  cfg = run.cfg  # a resumed run's saved config
  if not run.start_step:  # a resumed run continues its last level from the checkpoint
    t0 = time.perf_counter()
    params, steps = train_levels(cfg, run.run_dir, quiet)
    # The last level continues the step count and the wall clock of the earlier ones; it starts
    # from their parameters as a resumed run starts from its checkpoint.
    run.start_step, run.restore = steps, params
    run.wall_offset += time.perf_counter() - t0
    run.t0 = time.perf_counter()
  return common.train_brax_ppo(run, cfg.train_kwargs(), wrap_env_fn=scale_lib.wrap_env_fn(float(cfg.action_scale)))


def main(argv=None) -> int:
  cfg = common.parse_cli(
    CurriculumConfig, defaults_for, argv, prog="python -m train.curriculum", description=__doc__.split("\n\n")[0]
  )
  train_curriculum(cfg)
  return 0


if __name__ == "__main__":
  sys.exit(main())
