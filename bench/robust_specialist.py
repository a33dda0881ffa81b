"""The specialist oracle of a perturbation-table row: PPO trained on that row's plant alone.

``python bench/robust_specialist.py --damping 2 [--latency 2] [--num-timesteps 3000000] [--discounting 0.97]
[--entropy-cost 0.001] [--out runs]``

Where a robust policy misses a row of the perturbation table (``train.perturb``), the first
question is whether the row's plant can be swung up at all by a policy of this form, trained the
same way. The specialist answers it constructively: PPO with the main job's settings
(``cartpole_swingup``'s PPO defaults: 3 M steps, γ 0.97, entropy cost 0.001, 64×64 networks; γ and
the entropy cost can be set to ``cartpole_swingup_robust``'s) on the swing-up whose
plant is that row's, every episode: every joint's damping ``×--damping``, the motor's gain
``×--gain``, the action latency ``--latency`` control steps (with the two queued actions observed,
as ``cartpole_swingup_robust`` observes them), no sensor noise, no push. Its success on the same
200 Table 1 starts (seed 0, 10 s, MJX) is a lower bound on what the row allows; the rows it is
scored on are printed beside it (the plant it was trained on, the nominal one, damping ×0.5 / ×2).

The specialist's env is a one-off config of the swing-up, put under the name
``cartpole_swingup_specialist`` in this process only (the registry holds the tasks a user trains;
the oracle's env is this script's), so its run folder is evaluated here, not by
``train.evaluate``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from mjx_envs import registry
from train import evaluate as ev
from train import perturb as perturb_lib
from train import policies, ppo

NAME = "cartpole_swingup_specialist"


def specialist_config(damping: float, gain: float, latency: int):
  """The swing-up with one fixed plant (every episode the same), relative to the MJCF."""
  base = registry.default_config("cartpole_swingup")
  kw = dict(dr_damping_scale=(damping, damping), dr_gain_scale=(gain, gain), perturbed=True)
  if latency:
    kw.update(max_latency_steps=2, action_latency_steps=latency, observed_actions=2)
  return dataclasses.replace(base, **kw)


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  p.add_argument("--damping", type=float, default=1.0, help="every joint's damping × this")
  p.add_argument("--gain", type=float, default=1.0, help="the motor's gain × this")
  p.add_argument("--latency", type=int, default=0, choices=(0, 1, 2), help="action latency, control steps")
  p.add_argument("--num-timesteps", type=int, default=3_000_000)
  p.add_argument("--discounting", type=float, default=None, help="PPO's γ (default: the main job's)")
  p.add_argument("--entropy-cost", type=float, default=None, help="PPO's entropy cost (default: the main job's)")
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--out", default="runs")
  a = p.parse_args(argv)
  registry._DEFAULTS[NAME] = specialist_config(a.damping, a.gain, a.latency).validate()  # this process only
  cfg = dataclasses.replace(
    ppo.defaults_for("cartpole_swingup"), env=NAME, num_timesteps=a.num_timesteps, seed=a.seed, out=a.out, video=False
  )
  hyper = {k: v for k, v in (("discounting", a.discounting), ("entropy_cost", a.entropy_cost)) if v is not None}
  run_dir = ppo.train_ppo(dataclasses.replace(cfg, **hyper), quiet=True).run_dir
  algo, tcfg, env_name, over, params, step = ev.load_run(run_dir, "best")
  env = registry.make(env_name, **over)
  pol = policies.make_policy(algo, tcfg, env.observation_size, env.action_size, params)
  table_env = registry.make(env_name, **{**over, **perturb_lib.table_overrides(env.config)})
  # the plant it was trained on, as a row of the table's form (same starts, no noise, no push)
  own = perturb_lib.rows(table_env, 200, 10.0, 0, ["nominal"])["nominal"]
  own = own.replace(
    damping_scale=own.damping_scale * a.damping,
    gain_scale=own.gain_scale * a.gain,
    latency_steps=own.latency_steps + a.latency,
  )
  print(
    f"{NAME}: damping ×{a.damping:g}, gain ×{a.gain:g}, latency {a.latency}; run {run_dir} (best at {step:,} steps)"
  )
  table = ev.perturbation_table(env_name, over, pol, rows=["nominal", "damping_x0.5", "damping_x2", "latency_2"])
  r = ev.evaluate_policy(
    env_name, {**over, **perturb_lib.table_overrides(env.config)}, pol, episodes=200, seed=0, perturbation=own
  )
  print(f"  its own plant: success {100 * r['success_rate']:.1f} % (rail {100 * r['rail_rate']:.1f} %)")
  for name, row in table.items():
    print(f"  {name}: success {100 * row['success_rate']:.1f} % (rail {100 * row['rail_rate']:.1f} %)")
  return 0


if __name__ == "__main__":
  sys.exit(main())
