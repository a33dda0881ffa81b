"""PPO and SAC training steps/s by 1 process against 2 processes of one run, on the same cores, in one run.

    python bench/multiprocess_train.py [--algo ppo|sac] [--num-envs 256] [--epochs 3] [--repeats 1]

Each configuration runs ``python -m train.<algo> --env cartpole_balance`` as a user types it (fresh
processes, one compile cache shared by every run, which a first unmeasured run of each
configuration fills), ``--epochs`` evaluation intervals:

* PPO: ``num_envs × 20 × 4`` env steps each (batch ``num_envs``, 4 minibatches, unroll 20);
* SAC: ``num_envs × 50`` env steps each (50 iterations of one env step of every env and 8 gradient
  steps of 256 transitions, the task's defaults otherwise), after a 2,048-transition prefill;

run as

* **1 process**, pinned to cores {0, 1} (``taskset``): the baseline;
* **2 processes** of one run (coordinator on localhost, gloo collectives), each pinned to one of
  those two cores, each stepping ``num_envs / 2`` envs (SAC: into its own replay buffer, each
  drawing half of every batch); the gradients are averaged across them.

``steps/s`` is Brax's ``training/sps`` of the last interval (env steps over the training epoch's
time: compile, evaluation and the run shell excluded), ``wall`` the whole command (first process
start to last exit), ``CPU`` the user + system seconds of all its processes. The two
configurations take turns over ``--repeats``; on a shared machine read the ratio, not the seconds.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import socket
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _free_port() -> int:
  with socket.socket() as s:
    s.bind(("127.0.0.1", 0))
    return s.getsockname()[1]


def _env(cache: str) -> dict:
  drop = {"XLA_FLAGS", "JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID"}
  env = {k: v for k, v in os.environ.items() if k not in drop and not k.startswith("SLURM_")}
  return env | {"JAX_PLATFORMS": "cpu", "MJX_COMPILE_CACHE": cache}


SAC_ITERS = 50  # SAC iterations per evaluation interval
SAC_PREFILL = 2048


def command(algo: str, num_envs: int, epochs: int, out: str) -> list[str]:
  """``python -m train.<algo>`` for ``epochs`` evaluation intervals of ``num_envs`` envs."""
  cmd = [sys.executable, "-m", f"train.{algo}", "--env", "cartpole_balance"]
  if algo == "ppo":
    per_epoch = num_envs * 20 * 4
    cmd += ["--init", "balance_1", "--num-envs", str(num_envs), "--batch-size", str(num_envs)]
    cmd += ["--num-minibatches", "4", "--unroll-length", "20", "--num-updates-per-batch", "4"]
    cmd += ["--num-timesteps", str(epochs * per_epoch), "--num-eval-envs", "64", "--eval-episodes", "64"]
  else:
    prefill = -(-SAC_PREFILL // num_envs) * num_envs  # Brax's SAC prefills whole env steps
    cmd += ["--num-envs", str(num_envs), "--min-replay-size", str(SAC_PREFILL)]
    cmd += ["--num-timesteps", str(prefill + epochs * num_envs * SAC_ITERS)]
    cmd += ["--num-eval-envs", "16", "--eval-episodes", "16", "--eval-seconds", "2"]
  return cmd + ["--num-evals", str(epochs + 1), "--video", "false", "--out", out]


def run(n_proc: int, algo: str, num_envs: int, epochs: int, out: str, cache: str) -> dict:
  """One training run as ``n_proc`` processes; its steps/s, wall and CPU seconds."""
  cmd = command(algo, num_envs, epochs, out)
  address = f"127.0.0.1:{_free_port()}"
  cores = [[0, 1]] if n_proc == 1 else [[0], [1]]
  before = resource.getrusage(resource.RUSAGE_CHILDREN)
  t0 = time.perf_counter()
  procs = []
  for i in range(n_proc):
    launch = [] if n_proc == 1 else ["--coordinator-address", address, "--num-processes", "2", "--process-id", str(i)]
    pin = ["taskset", "-c", ",".join(map(str, cores[i]))]
    procs.append(
      subprocess.Popen(
        pin + cmd + launch, cwd=ROOT, env=_env(cache), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
      )
    )
  errs = [p.communicate()[1] for p in procs]
  wall = time.perf_counter() - t0
  after = resource.getrusage(resource.RUSAGE_CHILDREN)
  for i, p in enumerate(procs):
    if p.returncode:
      raise SystemExit(f"{n_proc} process(es), process {i}: rc {p.returncode}\n{errs[i][-2000:]}")
  (run_dir,) = [os.path.join(out, d) for d in os.listdir(out)]
  rows = [json.loads(line) for line in open(os.path.join(run_dir, "metrics.jsonl"))]
  sps = [r["training/sps"] for r in rows if "training/sps" in r]
  cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
  return {"steps_per_s": sps[-1], "wall_s": wall, "cpu_s": cpu, "eval_reward": rows[-1]["eval_reward"]}


def main(argv=None) -> int:
  ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  ap.add_argument("--algo", choices=("ppo", "sac"), default="ppo")
  ap.add_argument("--num-envs", type=int, default=256)
  ap.add_argument("--epochs", type=int, default=3)
  ap.add_argument("--repeats", type=int, default=1)
  a = ap.parse_args(argv)
  if a.num_envs % 2:
    raise SystemExit(f"--num-envs {a.num_envs}: expected even (2 processes step half each)")
  with tempfile.TemporaryDirectory() as tmp:
    cache = os.path.join(tmp, "cache")

    def once(n, tag):
      out = os.path.join(tmp, f"{tag}-{n}")
      os.makedirs(out)
      return run(n, a.algo, a.num_envs, a.epochs, out, cache)

    for n in (1, 2):  # fill the compile cache for both (unmeasured)
      once(n, "warm")
    res = {1: [], 2: []}
    for r in range(a.repeats):
      for n in (1, 2) if r % 2 == 0 else (2, 1):
        res[n].append(once(n, f"r{r}"))
        print(f"{n} process(es): {json.dumps(res[n][-1])}  load {os.getloadavg()[0]:.1f}", flush=True)
  best = {n: max(v, key=lambda x: x["steps_per_s"]) for n, v in res.items()}
  line = [f"{a.algo.upper()} cartpole_balance, {a.num_envs} envs, {a.epochs} intervals:"]
  for n in (1, 2):
    b = best[n]
    line.append(f"{n} process(es) {b['steps_per_s']:,.0f} steps/s (wall {b['wall_s']:.1f} s, CPU {b['cpu_s']:.1f} s);")
  line.append(f"2 / 1 steps/s {best[2]['steps_per_s'] / best[1]['steps_per_s']:.2f}x")
  print("\n" + " ".join(line))
  return 0


if __name__ == "__main__":
  sys.exit(main())
