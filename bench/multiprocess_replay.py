"""Replay of a 1,024-trajectory dataset by 1 process against 2 processes of one run, on the same
cores, measured in the same run.

    python bench/multiprocess_replay.py [--trajectories 1024] [--steps 1000] [--repeats 1] [--no-estimates]

The dataset is ``examples/biped_small.h5``'s 4 trajectories (the biped's recorder) cut to
``--steps`` samples and copied under new names up to ``--trajectories`` (written once into a
temporary folder). Each configuration runs as a user types it,
``python -m estimator.replay DATA --no-plots`` (estimates.h5 and metrics.json written), in fresh
processes sharing one compile cache that a first, unmeasured run of each configuration has filled
(the filter's program is the same, B = 64 trajectories x the 1000-step grid, but one compiled for
a process of a 2-process run is another cache entry), so neither compiles:

* **1 process**, pinned to cores {0, 1} (``taskset``): the baseline;
* **2 processes** of one run (coordinator on localhost, gloo collectives), each pinned to one of
  those two cores: each reads, filters and scores half the trajectories; process 0 gathers the
  other's estimates round by round and writes the files.

``wall`` is from the first process's start to the last one's exit (interpreter, imports, reading
the HDF5 shard, filter, metrics, the gathers, writing) as this script times it; ``CPU`` the user
+ system seconds of all the run's processes (what the second process costs, whatever else runs on
the machine); ``filter`` is
metrics.json's ``filter_steps_per_s`` (valid steps / the jitted filter's time; with 2 processes
all steps over the slower process's time); ``first run`` its ``compile_plus_first_run_s`` (the
slowest process's: JAX writes persistent-cache entries from process 0 only, and a process's own
program is keyed by its device, so process 1 compiles in every run). The two metrics.json are
checked equal but for timing. The order of the two configurations alternates over ``--repeats``;
the machine may be shared, so read the ratio, not the seconds.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import socket
import subprocess
import sys
import tempfile
import time

import h5py
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SRC = os.path.join(ROOT, "examples", "biped_small.h5")
sys.path.insert(0, ROOT)

from toolkit import dataset as schema  # noqa: E402

TIMING = ("filter_steps_per_s", "filter_steps_per_s_note", "compile_plus_first_run_s")


def _attr(v):
  v = v.decode() if isinstance(v, bytes) else v
  return json.loads(v) if isinstance(v, str) and v[:1] in "[{" else v


def make_dataset(path: str, n: int, steps: int) -> str:
  """``n`` trajectories of ``steps`` IMU samples (the joint stream cut at the same time): the
  example's 4, cut and copied under new names."""
  with h5py.File(SRC) as f:
    attrs = {k: _attr(v) for k, v in f.attrs.items() if k not in ("schema", "schema_version")}
    root = f["trajectories"]
    src = {}
    for name in sorted(root):
      g = root[name]
      t_end = g["time"][steps - 1]
      keep = {"imu": steps, "joint": int(np.searchsorted(g["joints/time"][()], t_end, side="right"))}
      src[name] = {c.path: g[c.path][: keep[c.stream]] for c in schema.CHANNELS if c.path in g}
  names = sorted(src)
  trajs = {f"traj_{i:05d}": src[names[i % len(names)]] for i in range(n)}
  return schema.write(path, attrs, trajs)


def _free_port() -> int:
  with socket.socket() as s:
    s.bind(("127.0.0.1", 0))
    return s.getsockname()[1]


def _env(cache: str) -> dict:
  drop = {"XLA_FLAGS", "JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID"}
  env = {k: v for k, v in os.environ.items() if k not in drop and not k.startswith("SLURM_")}
  return env | {"JAX_PLATFORMS": "cpu", "JAX_COMPILATION_CACHE_DIR": cache}


def run(data: str, out: str, n_proc: int, cache: str, cores: list[int], extra: list[str]) -> tuple[float, float]:
  """Wall seconds of one replay with ``n_proc`` processes spread over ``cores``, and the CPU
  seconds (user + system) of all its processes."""
  cmd = [sys.executable, "-m", "estimator.replay", data, "--no-plots", "--out", out, *extra]
  address = f"127.0.0.1:{_free_port()}"
  if os.path.exists(out):
    shutil.rmtree(out)
  ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
  t0 = time.perf_counter()
  procs = []
  for i in range(n_proc):
    pin = cores if n_proc == 1 else cores[i % len(cores) : i % len(cores) + 1]
    launch = ["--coordinator-address", address, "--num-processes", str(n_proc), "--process-id", str(i)]
    full = (["taskset", "-c", ",".join(map(str, pin))] if shutil.which("taskset") else []) + cmd
    full += launch if n_proc > 1 else []
    procs.append(subprocess.Popen(full, cwd=ROOT, env=_env(cache), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE))
  errs = [p.communicate()[1].decode() for p in procs]
  wall = time.perf_counter() - t0
  ru = resource.getrusage(resource.RUSAGE_CHILDREN)
  for p, e in zip(procs, errs):
    if p.returncode != 0:
      raise SystemExit(f"{' '.join(cmd)} ({n_proc} processes) failed:\n{e[-3000:]}")
  return wall, (ru.ru_utime - ru0.ru_utime) + (ru.ru_stime - ru0.ru_stime)


def _strip(d):
  return {k: _strip(v) if isinstance(v, dict) else v for k, v in d.items() if k not in (*TIMING, "processes", "out")}


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  p.add_argument("--trajectories", type=int, default=1024, help="trajectories in the dataset")
  p.add_argument("--steps", type=int, default=1000, help="samples per trajectory (1 ms each)")
  p.add_argument("--repeats", type=int, default=1, help="measured pairs (order alternates)")
  p.add_argument("--cores", default="0,1", help="the cores both configurations share")
  p.add_argument("--no-estimates", action="store_true", help="replay with --no-estimates (metrics.json only)")
  a = p.parse_args(argv)
  cores = [int(c) for c in a.cores.split(",")]
  tmp = tempfile.mkdtemp(prefix="mp-replay-")
  try:
    data = make_dataset(os.path.join(tmp, "data.h5"), a.trajectories, a.steps)
    cache = os.path.join(tmp, "cache")
    pinned = bool(shutil.which("taskset"))
    print(f"dataset: {a.trajectories} trajectories x {a.steps} steps; cores {cores}; pinned by taskset: {pinned}")
    extra = ["--no-estimates"] if a.no_estimates else []
    for n in (1, 2):  # fill the compile cache (unmeasured): a 2-process run's programs are its own cache entries
      run(data, os.path.join(tmp, "warm"), n, cache, cores, extra)
    walls = {1: [], 2: []}
    cpu = {1: [], 2: []}
    filt = {1: [], 2: []}
    comp = {1: [], 2: []}
    for r in range(a.repeats):
      for n in (1, 2) if r % 2 == 0 else (2, 1):
        out = os.path.join(tmp, f"out{n}")
        w, c = run(data, out, n, cache, cores, extra)
        walls[n].append(w)
        cpu[n].append(c)
        with open(os.path.join(out, "metrics.json")) as fh:
          m = json.load(fh)
        filt[n].append(m["overall"]["filter_steps_per_s"])
        comp[n].append(m["overall"]["compile_plus_first_run_s"])
        if n == 2 and os.path.exists(os.path.join(tmp, "out1", "metrics.json")):
          with open(os.path.join(tmp, "out1", "metrics.json")) as fh:
            same = _strip(json.load(fh)) == _strip(m)
          print(f"repeat {r}: metrics.json of 2 processes equal to 1 process's (timing aside): {same}")
    med = {n: float(np.median(v)) for n, v in walls.items()}
    cmed = {n: float(np.median(v)) for n, v in cpu.items()}
    fmed = {n: float(np.median(v)) for n, v in filt.items()}
    load = os.getloadavg()[0]
    kmed = {n: float(np.median(v)) for n, v in comp.items()}
    print(f"{'processes':>10}{'wall s':>10}{'CPU s (all)':>13}{'filter M steps/s':>18}{'first run s':>13}")
    for n in (1, 2):
      print(f"{n:>10}{med[n]:>10.2f}{cmed[n]:>13.2f}{fmed[n] / 1e6:>18.3f}{kmed[n]:>13.2f}")
    print(
      f"2 processes / 1 process: wall {med[2] / med[1]:.2f}x (speed-up {med[1] / med[2]:.2f}x), "
      f"CPU {cmed[2] / cmed[1]:.2f}x, filter throughput {fmed[2] / fmed[1]:.2f}x; "
      f"walls 1: {[round(w, 2) for w in walls[1]]}, 2: {[round(w, 2) for w in walls[2]]}; load average {load:.1f}"
    )
  finally:
    shutil.rmtree(tmp, ignore_errors=True)
  return 0


if __name__ == "__main__":
  sys.exit(main())
