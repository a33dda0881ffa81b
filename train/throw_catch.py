"""Throw-catch swing-up (report §2.3.1, §2.4.3, Fig. 5): ``python -m train.throw_catch --env cartpole_swingup``.

Two agents share the swing-up: a **catcher** (balance policy) and a
**thrower** (swing-up policy), joined by a hand-over rule: the catcher acts
whenever the pole(s) are in its region, ``|θ_i| < handover_theta_rad`` and
``|θ̇_i| < handover_omega_rad_s`` for every link (θ2 relative to link 1, as
observed), the thrower everywhere else. The rule is a pure function of the
observation, so the composite is an ordinary ``policy(obs, key)`` that
``train.evaluate`` vmaps like any other run's.

Training, both with Brax PPO (the same trainer as :mod:`train.ppo`; the
report's own choice for the catch phase; its DDPG thrower is
``python -m train.ddpg`` if wanted):

1. catcher, on the family's balance task (``cartpole_balance`` /
   ``double_cartpole_balance``) with the report's curriculum (§2.4.3,
   Table 3 levels (1) → (2) → (3)): ``catcher_curriculum`` lists the
   initial-state names in order, each trained for
   ``catcher_steps_per_level`` steps, warm-started from the previous level
   (normaliser, policy, value);
2. thrower, on the swing-up task with the frozen catcher *in the loop*
   (:class:`HandOver`: inside the region the catcher's action replaces the
   thrower's), so the thrower learns to deliver states the catcher holds;
   the training reward is the swing-up task's.

Run folder as any run (``runs/<env>-throw_catch-<stamp>/``): metrics.jsonl
and checkpoints are the thrower phase's (each checkpoint holds both agents:
``(thrower normaliser, thrower policy, thrower value, catcher normaliser,
catcher policy)``); the catcher phase logs to ``catcher_metrics.jsonl`` and
its final-level evaluation to ``catcher_eval.json``. ``eval.json`` adds a
``hold_test``: ``hold_episodes`` hanging starts over ``hold_seconds``,
success = upright (``train.evaluate``'s criterion) for the last
``hold_min_s`` without touching the rail.

Resume (``--resume RUN_DIR``): the catcher and the thrower come from the last
checkpoint and only the thrower phase continues.

Options for the model-free double swing-up:
``--catcher-curriculum none`` trains the thrower alone (a single PPO policy;
the checkpoint keeps the 5-tuple layout with the thrower in the catcher
slots); ``--train-rail-limit-m M`` makes the thrower's *training* env end
episodes at ``|x| > M`` (see :func:`training_env`; evaluation keeps the
task's own rail). ``python -m train.throw_catch hold-test RUN_DIR [--catcher
BALANCE_RUN]`` runs the hold test on any run folder, on the task as
registered, optionally composed with a separately trained catcher.
``--handover-min-tip-m H`` (double) adds a tip-height condition to the
region (with a wide θ/θ̇ box it is the whole rule): pair it with a catcher
trained on ``--init catch_mix`` (poles coasting up into the top, see
``mjx_envs.initial_states.DOUBLE["arrival"]``).
"""

from __future__ import annotations

import dataclasses
import os
import sys
from typing import Any, NamedTuple

import mjx_envs
from toolkit import io as run_io
from train import arrivals as arrivals_prog
from train import brax_ppo, common, handover, policies, run_config
from train import defaults as per_env
from train import evaluate as ev
from train import hold_test as hold_test_prog

CATCHER_ENV = {"cartpole_swingup": "cartpole_balance", "double_cartpole_swingup": "double_cartpole_balance"}


@dataclasses.dataclass(frozen=True)
class ThrowCatchConfig(brax_ppo.PPOTrainConfig):
  """Throw-catch run. Every field is a CLI flag (``--handover-theta-rad`` ...).

  The PPO fields set both agents' training (the catcher's curriculum and the thrower's phase);
  ``init``, ``reward``, ``episode_seconds`` and ``resume`` are the thrower's.
  """

  env: str = run_config.default(
    "env", "cartpole_swingup", note="a swing-up task: cartpole_swingup or double_cartpole_swingup"
  )
  num_timesteps: int = run_config.default(
    "num_timesteps", 2_000_000, note="the thrower's, with the catcher in the loop"
  )
  num_evals: int = run_config.default("num_evals", 11, note="of the thrower phase")
  reward_scaling: float = run_config.default("reward_scaling", 0.1)
  num_envs: int = run_config.default("num_envs", 256, note="both phases")
  init: str | None = run_config.default("init", None, note="the thrower's")
  reward: str | None = run_config.default("reward", None, note="the thrower's")
  episode_seconds: float | None = run_config.default("episode_seconds", None, note="the thrower's")
  resume: str | None = run_config.default("resume", None, note="continues the thrower phase")
  policy_hidden: tuple[int, ...] = run_config.default("policy_hidden", (64, 64), note="both agents")
  value_hidden: tuple[int, ...] = run_config.default("value_hidden", (64, 64), note="both agents")
  catcher_curriculum: str = dataclasses.field(
    default="balance_1,balance_2,balance_3",
    metadata={"help": "catcher's initial-state names in training order, comma-separated (Table 3 levels)"},
  )
  train_rail_limit_m: float | None = dataclasses.field(
    default=None,
    metadata={
      "help": "thrower's training env only: end the episode when |x| exceeds this, m (the rail as an end rule, as the"
      " balance tasks have it); None: the task's own rail. Evaluation always uses the task's own"
    },
  )
  train_hold_after_s: float | None = dataclasses.field(
    default=None,
    metadata={
      "help": "double thrower's training env only: from this episode time on, s, the episode ends when the tip drops "
      "below train_min_tip_m (be up by then and stay up: the balance task's end rule, delayed for the "
      "swing-up); None: off. Evaluation always uses the task's own rules"
    },
  )
  train_min_tip_m: float = dataclasses.field(
    default=1.02,
    metadata={
      "help": "tip height for train_hold_after_s, m above the hinge (1.02 = the double balance task's rule, Table 2; "
      "max 1.2)"
    },
  )
  catcher_run: str | None = dataclasses.field(
    default=None,
    metadata={
      "help": "PPO balance run folder whose best checkpoint is the catcher (skips the curriculum); hidden sizes must "
      "match policy_hidden/value_hidden"
    },
  )
  thrower_init_run: str | None = dataclasses.field(
    default=None,
    metadata={
      "help": "PPO or throw_catch run folder whose best checkpoint's (normaliser, policy, value) starts the thrower "
      "(e.g. a balance run: the thrower starts as a balancer; a throw_catch run: its thrower); its hidden "
      "sizes must match policy_hidden/value_hidden. None: fresh networks"
    },
  )
  catcher_steps_per_level: int = dataclasses.field(
    default=300_000, metadata={"help": "catcher env steps per curriculum level"}
  )
  handover_theta_rad: float = dataclasses.field(
    default=0.3, metadata={"help": "hand-over region: |θ_i| below this for every link, rad"}
  )
  handover_omega_rad_s: float = dataclasses.field(
    default=1.8, metadata={"help": "hand-over region: |θ̇_i| below this for every link, rad/s"}
  )
  handover_theta2_rad: float | None = dataclasses.field(
    default=None, metadata={"help": "double only: link 2's |θ2| limit, rad (None: handover_theta_rad for both links)"}
  )
  handover_omega2_rad_s: float | None = dataclasses.field(
    default=None,
    metadata={"help": "double only: link 2's |θ̇2| limit, rad/s (None: handover_omega_rad_s for both links)"},
  )
  handover_min_tip_m: float | None = dataclasses.field(
    default=None,
    metadata={
      "help": "double only: the region also needs the tip at least this high above the hinge, m (max 1.2; with a wide"
      " θ/θ̇ box this alone is the rule); None: off"
    },
  )
  hold_episodes: int = dataclasses.field(default=100, metadata={"help": "hold test: hanging starts (0: skip the test)"})
  hold_init: str = dataclasses.field(
    default="swingup_noise", metadata={"help": "hold test: initial-state name of the hanging starts"}
  )
  hold_seconds: float = dataclasses.field(default=30.0, metadata={"help": "hold test: episode length, s"})
  hold_min_s: float = dataclasses.field(
    default=20.0, metadata={"help": "hold test: upright for at least this long at the end of the episode, s"}
  )

  def levels(self) -> tuple[str, ...]:
    if not self.has_catcher():
      return ()
    return tuple(s.strip() for s in self.catcher_curriculum.split(",") if s.strip())

  def has_catcher(self) -> bool:
    """``catcher_curriculum='none'``: no catcher; the thrower alone is the policy (a plain
    single-policy swing-up with this entry point's training-env options and hold test)."""
    return self.catcher_curriculum.strip().lower() != "none"

  def validate(self) -> ThrowCatchConfig:

    c = self
    if c.env not in CATCHER_ENV:
      raise ValueError(f"env={c.env!r}: expected a swing-up task, one of {', '.join(CATCHER_ENV)}")
    c.validate_ppo()
    if c.has_catcher() and not c.levels():
      raise ValueError(
        f"catcher_curriculum={c.catcher_curriculum!r}: expected one or more initial-state names, or 'none'"
      )
    for field in ("thrower_init_run", "catcher_run"):
      _check_ppo_run(c, field)
    if c.catcher_run is not None and not c.has_catcher():
      raise ValueError("catcher_run: given with catcher_curriculum='none'; drop one of them")
    if c.train_hold_after_s is not None:
      try:
        training_env_config(c).validate()
      except ValueError as e:
        raise ValueError(f"train_hold_after_s / train_min_tip_m: {e}") from None
    if c.train_rail_limit_m is not None and not 0 < c.train_rail_limit_m <= 1.0:
      raise ValueError(
        f"train_rail_limit_m={c.train_rail_limit_m}: expected in (0, 1] m (inside the ±1 m rail) or None"
      )
    for lvl in c.levels():
      try:
        dataclasses.replace(mjx_envs.default_config(CATCHER_ENV[c.env]), init=lvl).validate()
      except ValueError as e:
        raise ValueError(f"catcher_curriculum: level {lvl!r} on {CATCHER_ENV[c.env]}: {e}") from None
    if not (isinstance(c.catcher_steps_per_level, int) and c.catcher_steps_per_level >= 1):
      raise ValueError(f"catcher_steps_per_level={c.catcher_steps_per_level!r}: expected an integer >= 1")
    if not c.handover_theta_rad > 0:
      raise ValueError(f"handover_theta_rad={c.handover_theta_rad}: expected > 0")
    if not c.handover_omega_rad_s > 0:
      raise ValueError(f"handover_omega_rad_s={c.handover_omega_rad_s}: expected > 0")
    handover.check_min_tip(c.env, c.handover_min_tip_m)
    for k in ("handover_theta2_rad", "handover_omega2_rad_s"):
      v = getattr(c, k)
      if v is not None and not c.env.startswith("double"):
        raise ValueError(f"{k}={v}: only the double cart-pole has a link 2")
      if v is not None and not v > 0:
        raise ValueError(f"{k}={v}: expected > 0 or None")
    if not (isinstance(c.hold_episodes, int) and c.hold_episodes >= 0):
      raise ValueError(f"hold_episodes={c.hold_episodes!r}: expected an integer >= 0")
    if not 0 < c.hold_min_s <= c.hold_seconds:
      raise ValueError(f"hold_min_s={c.hold_min_s}: expected in (0, hold_seconds={c.hold_seconds}]")
    try:
      dataclasses.replace(
        mjx_envs.default_config(c.env), **{**run_config.env_overrides(c), "init": c.hold_init}
      ).validate()
    except ValueError as e:
      raise ValueError(f"hold_init={c.hold_init!r}: {e}") from None
    return self


CONFIG_CLS = ThrowCatchConfig


def _check_ppo_run(c, field: str) -> None:
  """``getattr(c, field)``, if set, must be a PPO run folder with c's network sizes."""
  import json

  run_dir = getattr(c, field)
  if run_dir is None:
    return
  path = os.path.join(run_dir, "config.json")
  if not os.path.isfile(path):
    raise ValueError(f"{field}={run_dir!r}: not a run folder (no config.json)")
  with open(path) as f:
    saved = json.load(f)
  ok = ("ppo", "throw_catch") if field == "thrower_init_run" else ("ppo",)
  if saved.get("algo") not in ok:
    raise ValueError(f"{field}={run_dir!r}: a {saved.get('algo')} run; expected a {' or '.join(ok)} run")
  for k in ("policy_hidden", "value_hidden", "normalize_observations"):
    theirs, ours = saved["config"].get(k), getattr(c, k)
    if (list(theirs) if isinstance(theirs, (list, tuple)) else theirs) != (
      list(ours) if isinstance(ours, tuple) else ours
    ):
      raise ValueError(f"{field}={run_dir!r}: its {k}={theirs} differs from {k}={ours}")


def defaults_for(env: str) -> ThrowCatchConfig:
  return dataclasses.replace(ThrowCatchConfig(env=env), **getattr(per_env, "THROW_CATCH", {}).get(env, {}))


# ---- the pure core: hand-over rule and composite policy -----------------
in_catch_region = handover.in_catch_region
handover_limits = handover.handover_limits


class ThrowCatchParams(NamedTuple):
  """A throw-catch checkpoint: the thrower's PPO parameters and the frozen catcher's."""

  thrower_normalizer: Any
  thrower_policy: Any
  thrower_value: Any
  catcher_normalizer: Any
  catcher_policy: Any


def make_policy(cfg, obs_size: int, act_size: int, params, deterministic: bool = True):
  """The composite ``policy(obs, key) -> (action, extras)``: catcher inside the region, thrower outside.

  ``params``: :class:`ThrowCatchParams` (or the 5-tuple a checkpoint restores to). The
  catcher always plays its mode.
  """
  import jax.numpy as jnp

  p = ThrowCatchParams(*params)
  thrower = brax_ppo.policy_of(cfg, obs_size, act_size, p.thrower_normalizer, p.thrower_policy, deterministic)
  if not cfg.has_catcher():

    def alone(obs, key):
      a, _ = thrower(obs, key)
      return a, {"catcher": jnp.zeros(obs.shape[:-1], bool)}

    return alone
  catcher = brax_ppo.policy_of(cfg, obs_size, act_size, p.catcher_normalizer, p.catcher_policy, True)

  def policy(obs, key):
    a_t, _ = thrower(obs, key)
    a_c, _ = catcher(obs, key)
    use = in_catch_region(obs, *handover_limits(cfg), cfg.handover_min_tip_m)
    return jnp.where(use[..., None], a_c, a_t), {"catcher": use}

  return policy


def restore_params(raw):
  """The 5-tuple from a checkpoint, both normalisers as running-statistics states."""

  raw = list(raw) if isinstance(raw, (list, tuple)) else [raw[k] for k in sorted(raw, key=int)]
  raw[0] = policies.as_normalizer(raw[0])
  raw[3] = policies.as_normalizer(raw[3])
  return tuple(raw)


# ---- the impure shell --------------------------------------------------------
def training_env(cfg: ThrowCatchConfig):
  """The thrower's training env: the task with the run's overrides and, when
  ``train_rail_limit_m`` is set, the rail as an end rule at that distance.

  Why: a fresh
  policy's full-force pushes drove episodes of ``double_cartpole_swingup`` to
  NaN / |x| ~ 1e26 (12-13 % of 128 random-action episodes of 15 s). The cause
  is not the rail: bang-bang forcing pumps the links to 85-110 rad/s, where the
  10 ms Euler step is unstable (native MuJoCo diverges on the same actions);
  such states now end the episode as ``end/nan`` (``mjx_envs.cartpole.MAX_SPEED``).
  Ending at the rail still shortens those episodes before the links spin up,
  and switches the constraint stage off (faster). Evaluation keeps the joint
  limit.

  ``train_hold_after_s``: the double balance task's end rule (tip below
  ``train_min_tip_m``), applied from that episode time on. Why: with no end rule,
  PPO from hanging and from ``reversed_fall``
  starts learned to swing *through* the top again and again (upright 2 s of
  every 15, from every start family, also from near-upright ones) and never to
  hold; falling cost only the difference of two bounded rewards.
  """

  return mjx_envs.make(cfg.env, **_training_overrides(cfg))


def _training_overrides(cfg):
  over = run_config.env_overrides(cfg)
  if cfg.train_rail_limit_m is not None:
    over.update(end_at_rail=True, rail_limit_m=float(cfg.train_rail_limit_m))
  if cfg.train_hold_after_s is not None:
    over.update(min_tip_height_m=float(cfg.train_min_tip_m), tip_rule_after_s=float(cfg.train_hold_after_s))
  return over


def training_env_config(cfg):
  """The thrower's training env's config (no model build): see :func:`training_env`."""

  return dataclasses.replace(mjx_envs.default_config(cfg.env), **_training_overrides(cfg))


def train_catcher(cfg: ThrowCatchConfig, run_dir: str, quiet: bool = True):
  """The curriculum (levels in order, each warm-started); returns (normaliser, policy, value)."""
  import time

  from brax.training.agents.ppo import train as ppo

  log = os.path.join(run_dir, "catcher_metrics.jsonl")
  params, done_steps, t0 = None, 0, time.perf_counter()
  last = {"step": 0}  # Brax rounds each level up to whole epochs: count what it ran
  for li, lvl in enumerate(cfg.levels()):
    env = mjx_envs.make(CATCHER_ENV[cfg.env], init=lvl)

    def progress(step, metrics, lvl=lvl, base=done_steps):
      last["step"] = max(last["step"], int(step))
      row = {
        "level": lvl,
        "step": base + int(step),
        "wall_s": time.perf_counter() - t0,
        "eval_reward": float(metrics.get("eval/episode_reward", float("nan"))),
      }
      run_io.append_jsonl(log, row)
      if not quiet:
        print(f"catcher level {lvl}: step {row['step']:,} eval reward {row['eval_reward']:.1f}")

    _, params, _ = ppo.train(
      environment=env,
      num_timesteps=cfg.catcher_steps_per_level,
      num_evals=3,
      episode_length=env.episode_length,
      seed=cfg.seed + 1000 * (li + 1),
      restore_params=params,
      progress_fn=progress,
      **cfg.train_kwargs(),
    )
    done_steps += max(last["step"], cfg.catcher_steps_per_level)
    last["step"] = 0
  return params, done_steps, time.perf_counter() - t0


def hold_test(cfg: ThrowCatchConfig, policy, seed: int):
  """Hanging starts over ``hold_seconds``: upright for the last ``hold_min_s`` and never at the rail."""
  r = ev.hold_test_policy(
    cfg.env,
    run_config.env_overrides(cfg),
    policy,
    episodes=cfg.hold_episodes,
    init=cfg.hold_init,
    seconds=cfg.hold_seconds,
    hold_min_s=cfg.hold_min_s,
    seed=seed,
  )
  return {
    k: r[k]
    for k in (
      "episodes",
      "init",
      "seconds",
      "hold_min_s",
      "success_rate",
      "upright_held_rate",
      "rail_rate",
      "action_jitter",
      "seed",
    )
  }


def train_throw_catch(cfg: ThrowCatchConfig, quiet: bool = False):
  """Catcher curriculum, then the thrower with the catcher in the loop; returns a TrainResult."""
  from brax.training.agents.ppo import train as ppo

  run = common.Run.start("throw_catch", cfg, quiet=quiet)
  cfg = run.cfg
  env = run.env
  obs_size, act_size = env.observation_size, env.action_size
  if run.restore is not None:
    r = ThrowCatchParams(*run.restore)
    catcher = (r.catcher_normalizer, r.catcher_policy)
    thrower_restore = brax_ppo.PPOParams(r.thrower_normalizer, r.thrower_policy, r.thrower_value)
    catcher_info = {"resumed": True}
  elif not cfg.has_catcher():
    catcher, thrower_restore, catcher_info = None, None, {"catcher": "none"}
  elif cfg.catcher_run is not None:
    _, _, _, _, c_params, c_step = ev.load_run(cfg.catcher_run, "best")
    c = brax_ppo.PPOParams(*c_params)
    catcher, thrower_restore = (c.normalizer, c.policy), None
    catcher_info = {"catcher_run": cfg.catcher_run, "checkpoint_step": c_step}
  else:
    c_params, c_steps, c_wall = train_catcher(cfg, run.run_dir, quiet=quiet)
    c = brax_ppo.PPOParams(*c_params)
    catcher = (c.normalizer, c.policy)
    thrower_restore = None
    c_pol = brax_ppo.policy_of(cfg, obs_size, act_size, catcher[0], catcher[1], True)
    lvl = cfg.levels()[-1]
    c_env = CATCHER_ENV[cfg.env]
    r = ev.evaluate_policy(c_env, {}, c_pol, episodes=cfg.eval_episodes, init=lvl, seed=cfg.seed + 30_000)
    catcher_info = {
      **ev._public(r),
      "env": c_env,
      "level": lvl,
      "env_steps": c_steps,
      "train_wall_s": c_wall,
      "curriculum": list(cfg.levels()),
    }
    run_io.write_json(os.path.join(run.run_dir, "catcher_eval.json"), catcher_info)
    if not quiet:
      print(
        f"catcher ({c_env}, {' -> '.join(cfg.levels())}, {c_steps:,} steps, {c_wall:.0f} s): "
        f"success {100 * r['success_rate']:.1f} % of {r['episodes']} {lvl} starts"
      )
  if run.restore is None and cfg.thrower_init_run is not None:
    _, _, _, _, init_params, init_step = ev.load_run(cfg.thrower_init_run, "best")
    thrower_restore = brax_ppo.PPOParams(*init_params[:3])
    catcher_info["thrower_init"] = {"run": cfg.thrower_init_run, "checkpoint_step": init_step}
  train_env = training_env(cfg)
  if cfg.has_catcher():
    catcher_policy = brax_ppo.policy_of(cfg, obs_size, act_size, catcher[0], catcher[1], True)
    train_env = handover.with_catcher(train_env, catcher_policy, cfg)

  def both(params):
    # Without a catcher the thrower's own (normaliser, policy) fill the catcher slots,
    # so every checkpoint has the same 5-tuple layout (make_policy ignores them).
    return tuple(params[:3]) + (tuple(catcher) if catcher is not None else tuple(params[:2]))

  def checkpoint(step, make_policy_fn, params):
    del make_policy_fn
    run.checkpoint(step, None, both(params))

  steps_left, num_evals = run.remaining()
  _, t_params, _ = ppo.train(
    environment=train_env,
    num_timesteps=steps_left,
    num_evals=num_evals,
    episode_length=env.episode_length,
    seed=run.train_seed(),
    restore_params=thrower_restore,
    progress_fn=run.progress,
    policy_params_fn=checkpoint,
    **cfg.train_kwargs(),
  )
  result = run.finish(both(t_params))
  if cfg.hold_episodes:
    pol = make_policy(cfg, obs_size, act_size, result.params)
    result.eval["hold_test"] = hold_test(cfg, pol, seed=cfg.seed + 40_000)
    result.eval["catcher"] = catcher_info
    run_io.write_json(os.path.join(run.run_dir, "eval.json"), result.eval)
    if not quiet:
      h = result.eval["hold_test"]
      print(
        f"hold test: {100 * h['success_rate']:.1f} % of {h['episodes']} {h['init']} starts upright "
        f"for the last {h['hold_min_s']:.0f} of {h['seconds']:.0f} s"
      )
  return result


def main(argv=None) -> int:
  argv = list(sys.argv[1:] if argv is None else argv)
  # The two evaluation programs on a run folder keep their subcommand names here.
  if argv[:1] == ["hold-test"]:
    return hold_test_prog.main(argv[1:], prog="python -m train.throw_catch hold-test")
  if argv[:1] == ["arrivals"]:
    return arrivals_prog.main(argv[1:], prog="python -m train.throw_catch arrivals")
  cfg = common.parse_cli(
    ThrowCatchConfig, defaults_for, argv, prog="python -m train.throw_catch", description=__doc__.split("\n\n")[0]
  )
  train_throw_catch(cfg)
  return 0


if __name__ == "__main__":
  sys.exit(main())
