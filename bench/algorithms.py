"""The report's algorithm comparison (§2.3.1), measured: PPO, SAC, DQN, A2C, DDPG × four tasks.

Every cell runs ``python -m train.<algo> --env ENV --num-timesteps N`` as a
fresh process (so wall time includes compilation, as a user sees it) and
reads the run's ``eval.json``: success rate by ``train.evaluate``'s protocol
(its per-task starts and horizon, ``--eval-episodes`` episodes), env steps
trained, training wall time, and action jitter (mean |Δu| between
consecutive control steps, in action units [-1, 1]; ×300 N single, ×500 N
double) — the number behind the report's remark that DQN's discretised
actions jitter.

    python bench/algorithms.py                       # every cell, writes ALGORITHMS.md
    python bench/algorithms.py --algos dqn,ddpg --envs cartpole_balance
    python bench/algorithms.py --scale 0.5           # half the step budgets

Results accumulate in ``--results`` (JSON, one entry per cell, rerun cells
replace their entry), and ALGORITHMS.md's table is rewritten from all of
them, so the grid can be filled in pieces. Budgets (``BUDGET``) are small,
CPU-sized, and the same for every run of a cell: the table compares
algorithms at a fixed small budget, not at convergence.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import subprocess
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ALGOS = ("ppo", "sac", "dqn", "a2c", "ddpg")
ENVS = ("cartpole_balance", "cartpole_swingup", "double_cartpole_balance", "double_cartpole_swingup")

# env steps per (algo, env): on-policy learners get ~10x the replay learners'
# steps (each replay step carries grad_updates_per_step / num_envs updates).
BUDGET = {
  "ppo": {
    "cartpole_balance": 400_000,
    "cartpole_swingup": 1_500_000,
    "double_cartpole_balance": 1_500_000,
    "double_cartpole_swingup": 2_000_000,
  },
  "a2c": {
    "cartpole_balance": 400_000,
    "cartpole_swingup": 1_500_000,
    "double_cartpole_balance": 1_500_000,
    "double_cartpole_swingup": 2_000_000,
  },
  "sac": {
    "cartpole_balance": 50_000,
    "cartpole_swingup": 100_000,
    "double_cartpole_balance": 100_000,
    "double_cartpole_swingup": 100_000,
  },
  "ddpg": {
    "cartpole_balance": 50_000,
    "cartpole_swingup": 100_000,
    "double_cartpole_balance": 100_000,
    "double_cartpole_swingup": 100_000,
  },
  "dqn": {
    "cartpole_balance": 50_000,
    "cartpole_swingup": 100_000,
    "double_cartpole_balance": 100_000,
    "double_cartpole_swingup": 100_000,
  },
}
COMMON_ARGS = ["--video", "false", "--num-evals", "6"]


def run_cell(algo: str, env: str, steps: int, episodes: int, out_root: str):
  out = tempfile.mkdtemp(dir=out_root, prefix=f"{env}-{algo}-")
  cmd = [
    sys.executable,
    "-m",
    f"train.{algo}",
    "--env",
    env,
    "--num-timesteps",
    str(steps),
    "--eval-episodes",
    str(episodes),
    "--out",
    out,
    *COMMON_ARGS,
  ]
  load0 = os.getloadavg()[0]
  t0 = time.perf_counter()
  p = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
  wall = time.perf_counter() - t0
  if p.returncode != 0:
    print(p.stderr[-3000:], file=sys.stderr)
    return {"algo": algo, "env": env, "error": p.stderr[-500:], "cmd": " ".join(cmd[1:])}
  (run_dir,) = [os.path.join(out, d) for d in os.listdir(out)]
  with open(os.path.join(run_dir, "eval.json")) as f:
    ev = json.load(f)
  return {
    "algo": algo,
    "env": env,
    "cmd": "python " + " ".join(cmd[1:]).replace(out, "RUNS"),
    "run_dir": run_dir,
    "success_rate": ev["success_rate"],
    "episodes": ev["episodes"],
    "init": ev["init"],
    "seconds": ev["seconds"],
    "mean_return": ev["mean_return"],
    "action_jitter": ev["action_jitter"],
    "action_jitter_N": ev["action_jitter_N"],
    "env_steps": ev["last_step"],
    "train_wall_s": ev["train_wall_s"],
    "compile_s": ev["compile_s"],
    "process_wall_s": wall,
    "load_avg_1min_start": load0,
    "load_avg_1min_end": os.getloadavg()[0],
    "date": datetime.datetime.now().isoformat(timespec="minutes"),
  }


def _f(x, fmt):
  return "—" if x is None else format(x, fmt)


def write_md(results, path: str) -> None:
  lines = [
    "| task | algo | success | env steps | train wall (incl. compile) | compile ≈ | mean return "
    "| action jitter mean \\|Δu\\| (N) | load avg |",
    "|---|---|---|---:|---:|---:|---:|---:|---:|",
  ]
  for env in ENVS:
    for algo in ALGOS:
      r = results.get(f"{algo}/{env}")
      if r is None:
        continue
      if "error" in r:
        lines.append(f"| `{env}` | {algo.upper()} | failed: {r['error'][-80:]!r} | | | | | | |")
        continue
      if r.get("action_jitter") is None:  # no step was taken: the policy gave NaN actions
        lines.append(
          f"| `{env}` | {algo.upper()} | {100 * r['success_rate']:.0f} % of {r['episodes']} "
          f"(NaN actions: training diverged) | {r['env_steps']:,} | {r['train_wall_s']:.0f} s | "
          f"{_f(r['compile_s'], '.0f')} s | — | — | {r['load_avg_1min_start']:.1f}–"
          f"{r['load_avg_1min_end']:.1f} |"
        )
        continue
      lines.append(
        f"| `{env}` | {algo.upper()} | {100 * r['success_rate']:.0f} % of {r['episodes']} "
        f"({r['init']}, {r['seconds']:.0f} s) | {r['env_steps']:,} | {r['train_wall_s']:.0f} s | "
        f"{_f(r['compile_s'], '.0f')} s | {r['mean_return']:.1f} | {r['action_jitter']:.3f} "
        f"({r['action_jitter_N']:.0f}) | {r['load_avg_1min_start']:.1f}–{r['load_avg_1min_end']:.1f} |"
      )
  with open(path + ".tmp", "w") as f:
    f.write("\n".join(lines) + "\n")
  os.replace(path + ".tmp", path)


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--algos", default=",".join(ALGOS), help="comma-separated subset of " + ",".join(ALGOS))
  p.add_argument("--envs", default=",".join(ENVS), help="comma-separated subset of " + ",".join(ENVS))
  p.add_argument("--scale", type=float, default=1.0, help="multiplier on every BUDGET entry")
  p.add_argument("--episodes", type=int, default=100, help="final-evaluation episodes per cell")
  p.add_argument(
    "--runs", default=os.path.join(tempfile.gettempdir(), "algorithms_bench"), help="folder for the cells' run folders"
  )
  p.add_argument(
    "--results",
    default=os.path.join(tempfile.gettempdir(), "algorithms_bench", "results.json"),
    help="JSON file the cells accumulate in",
  )
  p.add_argument(
    "--table", default=None, help="markdown table to (re)write (default: RUNS/table.md; ALGORITHMS.md quotes it)"
  )
  a = p.parse_args(argv)
  algos = [s for s in a.algos.split(",") if s]
  envs = [s for s in a.envs.split(",") if s]
  for s in algos:
    if s not in ALGOS:
      p.error(f"--algos: {s!r} unknown; valid: {', '.join(ALGOS)}")
  for s in envs:
    if s not in ENVS:
      p.error(f"--envs: {s!r} unknown; valid: {', '.join(ENVS)}")
  if not a.scale > 0:
    p.error(f"--scale {a.scale}: expected > 0")
  os.makedirs(a.runs, exist_ok=True)
  results = json.load(open(a.results)) if os.path.exists(a.results) else {}
  table = a.table or os.path.join(a.runs, "table.md")
  for env in envs:
    for algo in algos:
      steps = max(1, int(BUDGET[algo][env] * a.scale))
      print(f"[{datetime.datetime.now():%H:%M:%S}] {algo} {env} {steps:,} steps ...", flush=True)
      r = run_cell(algo, env, steps, a.episodes, a.runs)
      results[f"{algo}/{env}"] = r
      tmp = a.results + ".tmp"
      with open(tmp, "w") as f:
        json.dump(results, f, indent=2, sort_keys=True)
      os.replace(tmp, a.results)
      write_md(results, table)
      if "error" not in r:
        print(
          f"  success {100 * r['success_rate']:.0f} %, {r['env_steps']:,} steps, "
          f"{r['train_wall_s']:.0f} s, jitter {r['action_jitter']:.3f}",
          flush=True,
        )
  print(open(table).read())
  return 0


if __name__ == "__main__":
  sys.exit(main())
