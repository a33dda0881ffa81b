"""The hold test of any run folder: ``python -m train.hold_test RUN_DIR`` (also typed
``python -m train.throw_catch hold-test RUN_DIR``).

N starts on the task as registered (no training-time overrides); success = upright for the
last ``--hold-min-s`` of ``--seconds``, never at the rail (:func:`train.rollout.score_hold`).
``--catcher RUN_DIR`` composes the run (thrower) with a balance run (catcher) through the
hand-over rule (:mod:`train.handover`).
"""

from __future__ import annotations

import argparse
import os
import sys

import jax.numpy as jnp

import mjx_envs
from toolkit import io as run_io
from train import evaluate as ev
from train import handover, policies


def main(argv=None, prog: str = "python -m train.hold_test") -> int:
  """The hold test on any run folder; writes RUN_DIR/hold_test.json (or ``--out``)."""
  p = argparse.ArgumentParser(
    prog=prog,
    description="Hold test of a trained run on the task as registered (no training-time "
    "overrides): N starts, success = upright for the last --hold-min-s of "
    "--seconds, never at the rail. --catcher RUN_DIR composes the run (thrower) "
    "with a balance run (catcher) through the hand-over rule.",
  )
  p.add_argument("run_dir")
  p.add_argument("--env", default=None, help="task to test on (default: the run's env)")
  p.add_argument("--episodes", type=int, default=100)
  p.add_argument("--init", default="swingup_noise")
  p.add_argument("--seconds", type=float, default=30.0)
  p.add_argument("--hold-min-s", type=float, default=20.0)
  p.add_argument("--seed", type=int, default=40_000)
  p.add_argument("--checkpoint", default="best", help="'best', 'last' or a step number")
  p.add_argument("--catcher", default=None, help="PPO balance run folder to act inside the hand-over region")
  p.add_argument("--catcher-checkpoint", default="best")
  p.add_argument("--handover-theta-rad", type=float, default=0.2)
  p.add_argument("--handover-omega-rad-s", type=float, default=1.5)
  p.add_argument(
    "--handover-theta2-rad", type=float, default=None, help="double: link 2's |θ2| limit (default: as link 1)"
  )
  p.add_argument(
    "--handover-omega2-rad-s", type=float, default=None, help="double: link 2's |θ̇2| limit (default: as link 1)"
  )
  p.add_argument(
    "--handover-min-tip-m",
    type=float,
    default=None,
    help="double: the region also needs the tip this high, m (default: off)",
  )
  p.add_argument("--out", default=None, help="JSON file for the result (default: RUN_DIR/hold_test.json)")
  a = p.parse_args(argv)
  if a.episodes < 1:
    p.error(f"--episodes {a.episodes}: expected >= 1")
  if not 0 < a.hold_min_s <= a.seconds:
    p.error(f"--hold-min-s {a.hold_min_s}: expected in (0, --seconds {a.seconds}]")
  algo, cfg, env_name, _, params, step = ev.load_run(a.run_dir, a.checkpoint)
  env_name = a.env or env_name
  try:
    handover.check_min_tip(env_name, a.handover_min_tip_m)
  except ValueError as e:
    p.error(f"--handover-min-tip-m: {e}")
  try:
    env = mjx_envs.make(env_name, init=a.init)
  except ValueError as e:
    p.error(f"--env/--init: {e}")
  policy = policies.make_policy(algo, cfg, env.observation_size, env.action_size, params)
  info = {"run_dir": a.run_dir, "algo": algo, "checkpoint_step": step}
  if a.catcher:
    c_algo, c_cfg, _, _, c_params, c_step = ev.load_run(a.catcher, a.catcher_checkpoint)
    catcher = policies.make_policy(c_algo, c_cfg, env.observation_size, env.action_size, c_params)
    thrower = policy

    def policy(obs, key):
      a_t, _ = thrower(obs, key)
      a_c, _ = catcher(obs, key)
      use = handover.in_catch_region(obs, *handover.handover_limits(a), a.handover_min_tip_m)
      return jnp.where(use[..., None], a_c, a_t), {}

    info.update(
      catcher=a.catcher,
      catcher_checkpoint_step=c_step,
      handover_theta_rad=a.handover_theta_rad,
      handover_omega_rad_s=a.handover_omega_rad_s,
      handover_theta2_rad=a.handover_theta2_rad,
      handover_omega2_rad_s=a.handover_omega2_rad_s,
      handover_min_tip_m=a.handover_min_tip_m,
    )
  r = ev.hold_test_policy(
    env_name, {}, policy, episodes=a.episodes, init=a.init, seconds=a.seconds, hold_min_s=a.hold_min_s, seed=a.seed
  )
  r.update(info)
  run_io.write_json(a.out or os.path.join(a.run_dir, "hold_test.json"), r)
  print(
    f"hold test ({env_name}, checkpoint {step:,}{', with catcher' if a.catcher else ''}): "
    f"{100 * r['success_rate']:.1f} % of {r['episodes']} {a.init} starts upright for the last "
    f"{a.hold_min_s:.0f} of {a.seconds:.0f} s (upright held {100 * r['upright_held_rate']:.1f} %, "
    f"rail {100 * r['rail_rate']:.1f} %)"
  )
  return 0


if __name__ == "__main__":
  sys.exit(main())
