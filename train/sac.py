"""Train a policy with Brax SAC: ``python -m train.sac --env cartpole_balance``.

Same shell as :mod:`train.ppo` (run folder, progress, checkpoints, final
evaluation). Brax's SAC has no parameter callback; it writes its own
checkpoint into a staging folder just before each evaluation's progress
call, and the progress call moves it into ``checkpoints/<step>`` atomically.

Resume (``--resume RUN_DIR``) restores the observation normaliser and the
policy and keeps the env-step counter; Brax's SAC does not checkpoint its
Q networks, optimisers or replay buffer, so those start afresh (the replay
buffer refills during ``min_replay_size`` steps).

Several processes (``--coordinator-address``, ``--num-processes``, ``--process-id``, as
:mod:`train.ppo`): each steps its share of ``num_envs`` into its own replay buffer, process 0
writes the run folder (docs/distributed.md). Brax's SAC runs through :mod:`train.brax_sac`, which
says what differs from upstream and why.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import sys

from toolkit import distributed as dist
from toolkit import io as run_io
from train import brax_sac, common, run_config
from train import defaults as per_env


@dataclasses.dataclass(frozen=True)
class SACConfig(run_config.ReplayConfig, dist.LaunchConfig):
  """Brax SAC run. Every field is a CLI flag; the launch fields run it on several processes."""

  learning_rate: float = run_config.default("learning_rate", 1e-3, note="actor, critic and temperature")
  max_replay_size: int | None = run_config.default("max_replay_size", None, note="None: the steps left to train")
  hidden: tuple[int, ...] = run_config.default("hidden", (128, 128))
  action_repeat: int = dataclasses.field(
    default=1,
    metadata={
      "help": "control steps each action is held for (the policy decides every action_repeat steps; rewards in "
      "between are summed; env steps count every control step)"
    },
  )
  tau: float = dataclasses.field(default=0.005, metadata={"help": "target-network Polyak rate (0, 1]"})

  def validate(self) -> SACConfig:
    self.validate_replay()
    if not (isinstance(self.action_repeat, int) and self.action_repeat >= 1):
      raise ValueError(f"action_repeat={self.action_repeat!r}: expected an integer >= 1")
    if not 0 < self.tau <= 1:
      raise ValueError(f"tau={self.tau}: expected in (0, 1]")
    return self


CONFIG_CLS = SACConfig


def defaults_for(env: str) -> SACConfig:
  return dataclasses.replace(SACConfig(env=env), **per_env.SAC.get(env, {}))


def train_sac(cfg: SACConfig, quiet: bool = False):
  """Run SAC per ``cfg``; returns a TrainResult (run_dir, eval, params)."""
  from brax.training.agents.sac import networks as sac_nets

  run = common.Run.start("sac", cfg, quiet=quiet)
  cfg = run.cfg  # a resumed run's saved config
  env = run.env
  staging = os.path.join(run.run_dir, ".staging") if run.writer else None

  def network_factory(observation_size, action_size, preprocess_observations_fn):
    return sac_nets.make_sac_networks(
      observation_size,
      action_size,
      preprocess_observations_fn=preprocess_observations_fn,
      hidden_layer_sizes=tuple(cfg.hidden),
    )

  def progress(step, metrics):
    # Brax saved its checkpoint for `step` just before this call: move it.
    src = os.path.join(staging, f"{int(step):012d}")
    if step and os.path.isdir(src):
      dst_root = os.path.join(run.run_dir, run_io.CKPT_DIR)
      os.makedirs(dst_root, exist_ok=True)
      dst = os.path.join(dst_root, f"{run.start_step + int(step):012d}")
      if not os.path.exists(dst):
        tmp = os.path.join(dst_root, f".tmp-{int(step)}")
        shutil.rmtree(tmp, ignore_errors=True)
        shutil.copytree(src, tmp)
        os.replace(tmp, dst)
      shutil.rmtree(src, ignore_errors=True)
    run.progress(step, metrics)

  restore_path = None
  if run.start_step:
    restore_path = run_io.latest_checkpoint(run.run_dir)[1]
  steps_left, num_evals = run.remaining()
  _, params, _ = brax_sac.train(
    environment=env,
    num_timesteps=steps_left,
    episode_length=env.episode_length,
    num_envs=cfg.num_envs,
    num_eval_envs=cfg.num_eval_envs,
    learning_rate=cfg.learning_rate,
    discounting=cfg.discounting,
    seed=run.train_seed(),
    batch_size=cfg.batch_size,
    num_evals=num_evals,
    normalize_observations=cfg.normalize_observations,
    reward_scaling=cfg.reward_scaling,
    tau=cfg.tau,
    min_replay_size=min(cfg.min_replay_size, max(0, steps_left - 1)),
    max_replay_size=cfg.max_replay_size,
    grad_updates_per_step=cfg.grad_updates_per_step,
    action_repeat=cfg.action_repeat,
    network_factory=network_factory,
    progress_fn=progress,
    checkpoint_logdir=staging,
    restore_checkpoint_path=restore_path,
  )
  if staging:
    shutil.rmtree(staging, ignore_errors=True)
  return run.finish(params)


def main(argv=None) -> int:
  cfg = common.parse_cli(
    SACConfig, defaults_for, argv, prog="python -m train.sac", description=__doc__.split("\n\n")[0]
  )
  train_sac(cfg)
  return 0


if __name__ == "__main__":
  sys.exit(main())
