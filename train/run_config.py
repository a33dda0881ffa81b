"""The fields every training entry point shares, declared once with one help text each.

:class:`RunConfig` is what the run shell (:class:`train.common.Run`) needs of any
algorithm: the env, the seed, where the run folder goes, the env overrides, and how
the final evaluation scores it. :class:`TrainConfig` adds what a learning loop with
periodic evaluations and checkpoints has (Brax PPO/SAC, A2C, DQN, DDPG,
throw-catch). Each algorithm's frozen config extends one of them and gives an
inherited field its own default with :func:`default`, which keeps the one help text.

Validation (:meth:`RunConfig.validate_run`, :meth:`TrainConfig.validate_train`) runs
before anything compiles and raises ``ValueError`` naming the field.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any, ClassVar

import mjx_envs
from toolkit import cli


def _f(default, help: str):
  return dataclasses.field(default=default, metadata={"help": help})


_SHARED: dict[str, dataclasses.Field] = {}


def shared(cls):
  """Register a shared base config's fields, so that :func:`default` finds their help texts."""
  for f in dataclasses.fields(cls):
    _SHARED.setdefault(f.name, f)
  return cls


@shared
@dataclasses.dataclass(frozen=True)
class RunConfig:
  """Fields of every run folder's config. Every field is a CLI flag (``--eval-episodes`` ...)."""

  # Fields an older run folder's config.json may hold that no longer exist (they did nothing);
  # :func:`from_saved` drops them so that ``train.evaluate`` still reads such a folder.
  RETIRED: ClassVar[tuple[str, ...]] = ()

  env: str = _f("cartpole_swingup", "registered env name (mjx_envs.names())")
  seed: int = _f(0, "PRNG seed (same seed, same run on CPU)")
  out: str = _f("runs", "folder under which the run folder <env>-<algo>-<timestamp>/ is created")
  init: str | None = _f(None, "env initial-state name for training (None: the env's default)")
  reward: str | None = _f(None, "env reward name (None: the env's default)")
  eval_episodes: int = _f(200, "episodes of the final evaluation (train.evaluate's protocol)")
  eval_init: str | None = _f(
    None, "initial state of the final evaluation (None: per task, train.evaluate.EVAL_DEFAULTS)"
  )
  eval_seconds: float | None = _f(None, "episode length of the final evaluation, s (None: per task)")
  video: bool = _f(True, "render rollout.mp4 and the evaluation videos")

  def validate_run(self) -> None:
    """Checks of the shared fields; raises ValueError naming the field."""
    if self.env not in mjx_envs.names():
      raise ValueError(f"env={self.env!r}: unknown; valid names: {', '.join(mjx_envs.names())}")
    _positive_int(self, "eval_episodes")
    if self.eval_seconds is not None and not self.eval_seconds > 0:
      raise ValueError(f"eval_seconds={self.eval_seconds}: expected > 0")
    # Env overrides are checked by building the env's config (no compile).
    over = env_overrides(self)
    try:
      dataclasses.replace(mjx_envs.default_config(self.env), **over).validate()
      if self.eval_init is not None:
        dataclasses.replace(mjx_envs.default_config(self.env), **{**over, "init": self.eval_init}).validate()
    except ValueError as e:
      raise ValueError(f"env overrides: {e}") from None


@shared
@dataclasses.dataclass(frozen=True)
class TrainConfig(RunConfig):
  """Fields of a learning loop with periodic evaluations and checkpoints."""

  num_timesteps: int = _f(1_000_000, "total env (control) steps to train for")
  num_envs: int = _f(256, "parallel envs in the training batch")
  num_evals: int = _f(11, "evaluations (and checkpoints) over the run, including the one at step 0")
  num_eval_envs: int = _f(128, "episodes per periodic evaluation")
  episode_seconds: float | None = _f(None, "training episode length, s (None: the env's default)")
  resume: str | None = _f(None, "run folder to continue from its last checkpoint (its config.json is used)")
  final_checkpoint: str = _f(
    "best", "checkpoint the final evaluation scores: 'best' (highest periodic eval reward) or 'last'"
  )
  learning_rate: float = _f(1e-3, "Adam learning rate")
  discounting: float = _f(0.97, "discount factor γ per decision (a control step unless actions repeat), (0, 1]")
  reward_scaling: float = _f(1.0, "multiplier on rewards before learning")
  normalize_observations: bool = _f(True, "running mean/std observation normaliser")

  def validate_train(self) -> None:
    """:meth:`validate_run` and the loop's fields; raises ValueError naming the field."""
    self.validate_run()
    for k in ("num_timesteps", "num_envs", "num_eval_envs"):
      _positive_int(self, k)
    if not (isinstance(self.num_evals, int) and self.num_evals >= 2):
      raise ValueError(f"num_evals={self.num_evals!r}: expected an integer >= 2 (one at step 0, one at the end)")
    if not 0 < self.discounting <= 1:
      raise ValueError(f"discounting={self.discounting}: expected in (0, 1]")
    if not self.learning_rate > 0:
      raise ValueError(f"learning_rate={self.learning_rate}: expected > 0")
    if not self.reward_scaling > 0:
      raise ValueError(f"reward_scaling={self.reward_scaling}: expected > 0")
    if self.final_checkpoint not in ("best", "last"):
      raise ValueError(f"final_checkpoint={self.final_checkpoint!r}: expected 'best' or 'last'")
    if self.resume is not None and not os.path.isfile(os.path.join(self.resume, "config.json")):
      raise ValueError(f"resume={self.resume!r}: not a run folder (no config.json)")


def default(name: str, value: Any, note: str | None = None):
  """An algorithm's own default for the shared field ``name``, with the shared help text.

  ``note`` adds what the field means for this algorithm beyond the shared text.
  """
  help = _SHARED[name].metadata["help"] + (f"; {note}" if note else "")
  return dataclasses.field(default=value, metadata={"help": help})


def env_overrides(cfg) -> dict[str, Any]:
  """The env config fields a run sets (init, reward, episode_seconds), those not None."""
  return {k: v for k in ("init", "reward", "episode_seconds") if (v := getattr(cfg, k, None)) is not None}


def from_saved(cls: type, d: dict[str, Any]):
  """``cls`` from a run folder's saved ``config`` dict, dropping the fields ``cls`` retired."""
  retired = set(getattr(cls, "RETIRED", ()))
  return cli.from_dict(cls, {k: v for k, v in d.items() if k not in retired})


def _positive_int(cfg, k: str) -> None:
  v = getattr(cfg, k)
  if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
    raise ValueError(f"{k}={v!r}: expected an integer >= 1")


@shared
@dataclasses.dataclass(frozen=True)
class ReplayConfig(TrainConfig):
  """Fields of a replay-buffer learner (SAC, DQN, DDPG)."""

  env: str = _f("cartpole_balance", "registered env name (mjx_envs.names())")
  num_timesteps: int = _f(200_000, "total env (control) steps to train for, replay prefill included")
  num_envs: int = _f(64, "parallel envs feeding the replay buffer (env steps per iteration)")
  discounting: float = _f(0.99, "discount factor γ per decision (a control step unless actions repeat), (0, 1]")
  batch_size: int = _f(256, "transitions per gradient step")
  grad_updates_per_step: int = _f(8, "gradient steps per iteration (one iteration = num_envs env steps)")
  min_replay_size: int = _f(8192, "transitions collected before learning starts")
  max_replay_size: int | None = _f(None, "replay capacity, transitions")
  hidden: tuple[int, ...] = _f((256, 256), "MLP hidden sizes of every network (actor, critics / Q)")

  def validate_replay(self) -> None:
    self.validate_train()
    c = self
    for k in ("batch_size", "grad_updates_per_step"):
      _positive_int(c, k)
    if not (isinstance(c.min_replay_size, int) and 0 <= c.min_replay_size < c.num_timesteps):
      raise ValueError(
        f"min_replay_size={c.min_replay_size!r}: expected an integer in [0, num_timesteps={c.num_timesteps})"
      )
    if c.max_replay_size is not None and not c.max_replay_size >= c.batch_size:
      raise ValueError(f"max_replay_size={c.max_replay_size}: expected >= batch_size={c.batch_size}")
    if not c.hidden or any((not isinstance(h, int)) or h < 1 for h in c.hidden):
      raise ValueError(f"hidden={c.hidden!r}: expected one or more positive layer sizes, e.g. 256,256")
