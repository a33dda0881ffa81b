"""Training-speed targets of the training issue, each run as a fresh process.

Every row runs ``python -m train.<algo> --env ENV`` on its default config
(plus the overrides shown) in a new process with an empty persistent compilation
cache of its own (``MJX_COMPILE_CACHE=<temp dir>``: a first run on a fresh clone),
so the wall time includes every compile as a new user sees it, and reads the
run's ``eval.json``. Peak memory is the child's maximum resident set size.

    python bench/train_speed.py                   # every row
    python bench/train_speed.py --only cartpole_swingup
    python bench/train_speed.py --peer            # + MuJoCo Playground's CartpoleSwingup, if installed

The peer (``--peer``) trains MuJoCo Playground's ``CartpoleSwingup``
(``impl="jax"``) with Brax PPO at the CPU-sized config quoted in the issue
(512 envs, 64x64 networks, 16 minibatches x 8 updates, discount 0.995) in
the same run, and reports the wall time at which its eval reward first
reaches 820 (the issue's peer figure) beside the time at which each of our
``cartpole_swingup_dmc`` rows first did (from their ``metrics.jsonl``); the
ratio is ours / peer at equal reward (goal <= 1/3).

    python bench/train_speed.py --only cartpole_swingup_dmc --peer   # needs `pip install playground`
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from typing import NamedTuple


class Row(NamedTuple):
  algo: str
  env: str
  extra: list[str]  # CLI args beyond --env, --out, --video false
  target: str
  check: Callable[[dict], bool]  # the final evaluation meets the target
  wall_target_s: float | None
  # which wall the target is on: "process" (the whole command, final evaluation included, as a
  # user waits for it) or "training" (eval.json's train_wall_s: training incl. compile)
  wall_of: str = "training"


ROWS = [
  Row("ppo", "cartpole_balance", [], "100 % of 200 level-(3) starts, <= 60 s", lambda e: e["success_rate"] >= 1.0, 60),
  Row(
    "ppo",
    "cartpole_swingup",
    [],
    ">= 99 % of 200 Table 1 starts (10 s), <= 60 s as a whole process",
    lambda e: e["success_rate"] >= 0.99,
    60,
    "process",
  ),
  Row(
    "ppo",
    "double_cartpole_balance",
    [],
    "100 % of 200 noisy starts held 30 s, <= 300 s",
    lambda e: e["success_rate"] >= 1.0,
    300,
  ),
  Row("ppo", "cartpole_swingup_dmc", [], "episode reward >= 840 / 1000", lambda e: e["mean_return"] >= 840, None),
  Row("sac", "cartpole_balance", [], "learns (success reported beside PPO)", lambda e: e["success_rate"] > 0.5, None),
  Row(
    "sac", "cartpole_swingup_dmc", [], "learns; episode reward >= 840 / 1000", lambda e: e["mean_return"] >= 840, None
  ),
]


def run_row(algo, env, extra, out_root):
  out = tempfile.mkdtemp(dir=out_root, prefix=f"{env}-{algo}-")
  cmd = [sys.executable, "-m", f"train.{algo}", "--env", env, "--out", out, "--video", "false", *extra]
  before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
  env_vars = dict(os.environ, MJX_COMPILE_CACHE=tempfile.mkdtemp(dir=out_root, prefix="cache-"))
  env_vars.pop("JAX_COMPILATION_CACHE_DIR", None)
  t0 = time.perf_counter()
  p = subprocess.run(cmd, capture_output=True, text=True, env=env_vars)
  wall = time.perf_counter() - t0
  peak_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
  if p.returncode != 0:
    print(p.stderr[-3000:], file=sys.stderr)
    raise SystemExit(f"{' '.join(cmd)} failed")
  (run_dir,) = [os.path.join(out, d) for d in os.listdir(out)]
  with open(os.path.join(run_dir, "eval.json")) as f:
    ev = json.load(f)
  # ru_maxrss of RUSAGE_CHILDREN is the max over children so far; runs are
  # sequential, so a growth means this child set a new maximum.
  return ev, wall, max(peak_kb, before) / 1024**2, run_dir


class _Reached(Exception):
  pass


def peer_curve(target_reward: float, budget_s: float):
  """Wall time at which Playground's CartpoleSwingup first reaches ``target_reward``."""
  try:
    from mujoco_playground import registry, wrapper
  except ImportError:
    return None, "mujoco_playground not installed (pip install playground)"
  import functools

  from brax.training.agents.ppo import networks as ppo_networks
  from brax.training.agents.ppo import train as ppo

  env = registry.load("CartpoleSwingup", config_overrides={"impl": "jax"})
  t0 = time.perf_counter()
  hit = {}

  def progress(step, m):
    r = float(m["eval/episode_reward"])
    hit["last"] = (time.perf_counter() - t0, int(step), r)
    print(f"  peer {hit['last'][0]:7.1f}s  {step:>9,d} steps  reward {r:7.1f}", flush=True)
    if r >= target_reward and "t" not in hit:
      hit["t"] = time.perf_counter() - t0
      raise _Reached  # nothing more to measure: stop the peer's training here

  try:
    ppo.train(
      environment=env,
      num_timesteps=int(budget_s * 8000),
      num_evals=20,
      episode_length=1000,
      num_envs=512,
      batch_size=512,
      num_minibatches=16,
      num_updates_per_batch=8,
      unroll_length=30,
      discounting=0.995,
      learning_rate=1e-3,
      entropy_cost=1e-2,
      reward_scaling=10.0,
      normalize_observations=True,
      seed=0,
      network_factory=functools.partial(
        ppo_networks.make_ppo_networks, policy_hidden_layer_sizes=(64, 64), value_hidden_layer_sizes=(64, 64)
      ),
      wrap_env_fn=wrapper.wrap_for_brax_training,
      progress_fn=progress,
    )
  except _Reached:
    pass
  if "t" not in hit and "last" in hit:
    t, n, r = hit["last"]
    return None, f"did not reach {target_reward:.0f} in its step budget: {r:.1f} at {n:,d} steps after {t:.0f} s"
  return hit.get("t"), None


def main():
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--only", nargs="*", default=None, help="env names to run (default: all rows)")
  p.add_argument("--algo", choices=["ppo", "sac"], default=None, help="only this algorithm")
  p.add_argument("--peer", action="store_true", help="also time MuJoCo Playground's CartpoleSwingup")
  # The peer stops as soon as it reaches the reward; the budget only caps a peer that never
  # does. Measured here: 820 first at 19.2 M steps (548 s), so the default leaves room.
  p.add_argument(
    "--peer-budget-s",
    type=float,
    default=3000.0,
    help="cap on the peer's training: 8000 x this many env steps (it stops at the reward)",
  )
  a = p.parse_args()
  out_root = tempfile.mkdtemp(prefix="train_speed-")
  print(
    f"{'algo':4} {'env':24} {'success':>8} {'return':>8} {'wall s':>7} {'compile s':>9} "
    f"{'steps':>10} {'peak GB':>7}  target"
  )
  results = {}
  for row in ROWS:
    algo, env = row.algo, row.env
    if a.only and env not in a.only:
      continue
    if a.algo and algo != a.algo:
      continue
    ev, wall, peak_gb, run_dir = run_row(algo, env, row.extra, out_root)
    timed = wall if row.wall_of == "process" else ev["train_wall_s"]
    ok = row.check(ev) and (row.wall_target_s is None or timed <= row.wall_target_s) and peak_gb <= 4.0
    results[(algo, env)] = (ev, wall, run_dir)
    success = "    n/a " if ev["success_rate"] is None else f"{100 * ev['success_rate']:7.1f}%"  # DMC: no success rule
    print(
      f"{algo:4} {env:24} {success} {ev['mean_return']:8.1f} "
      f"{ev['train_wall_s']:7.1f} {ev['compile_s'] or float('nan'):9.1f} "
      f"{ev['checkpoint_step']:>10,d} {peak_gb:7.2f}  {row.target}: {'MET' if ok else 'NOT MET'} "
      f"(process wall incl. final eval {wall:.1f} s; load average {os.getloadavg()[0]:.1f}; {run_dir})",
      flush=True,
    )
  if a.peer:
    # Equal-reward comparison: the wall time (from process start, compile included, as the
    # peer's clock also starts before its compile) at which each side's periodic eval first
    # reaches PEER_REWARD, the figure for the peer config.
    ours = {}
    for (algo, env), (_, _, run_dir) in results.items():
      if env == "cartpole_swingup_dmc":
        ours[algo] = first_reach(run_dir, PEER_REWARD)
    if not ours:
      print("peer: no cartpole_swingup_dmc row ran (use --only cartpole_swingup_dmc)")
      return
    t_peer, why = peer_curve(PEER_REWARD, budget_s=a.peer_budget_s)
    if t_peer:
      print(f"peer CartpoleSwingup (Brax PPO, CPU-sized config) reached {PEER_REWARD:.0f} after {t_peer:.0f} s")
    else:
      print(f"peer: {why}")
    for algo, t in ours.items():
      ratio = t / t_peer if (t and t_peer) else float("nan")
      print(
        f"ours ({algo}) reached {PEER_REWARD:.0f} after {t if t else float('nan'):.0f} s "
        f"-> ours/peer {ratio:.2f} (goal <= 0.33)"
      )


PEER_REWARD = 820.0


def first_reach(run_dir, reward):
  """Wall time (s since the run started) of the first periodic eval with reward >= ``reward``."""
  with open(os.path.join(run_dir, "metrics.jsonl")) as f:
    for line in f:
      m = json.loads(line)
      if m["eval_reward"] >= reward:
        return float(m["wall_s"])
  return None


if __name__ == "__main__":
  main()
