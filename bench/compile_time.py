"""Cold and warm compile of the main entry points, each a fresh process, in one run.

    python bench/compile_time.py [--only ppo replay evaluate main] [--repeats 1]

Each job runs twice as a user would type it (``python -m ...``), in a subprocess:

* **cold**: with a fresh, empty persistent compilation cache (``MJX_COMPILE_CACHE=<temp dir>``),
  so every program is traced, lowered and compiled by XLA: the baseline;
* **warm**: the same cache folder again (PPO with another seed, as a second run of a student
  iterating on rewards is): the programs come from the cache.

The ratio warm / cold is measured in the same run, so it holds on a loaded machine. In each
process a listener on ``jax.monitoring``'s time spans sums, as the union of their intervals
(nested traces are counted once): **compile** = tracing to a jaxpr + lowering to MLIR + the
backend compile (XLA; on a cache hit, the time to fetch the executable from the cache), and
counts the compile requests and cache hits; the slowest spans are printed with their function.
**Wall** is the whole process (interpreter start and imports included) as the parent times it.

Jobs (the shapes of the defaults, so the programs are the main job's; tiny step counts so that
compile dominates):

* ``ppo``: ``python -m train.ppo --env cartpole_swingup --num-timesteps 1 --num-evals 2 --video
  false`` (the default network, batch, unroll and final evaluation: 200 Table 1 starts, 10 s);
* ``evaluate``: ``python -m train.evaluate RUN --no-videos`` on the cold PPO run's folder;
* ``replay``: ``python -m estimator.replay examples/biped_small.h5`` (4 trajectories x 5 s);
* ``main`` (not in the default set: it trains): the main job as a new user runs it, ``python -m
  train.ppo --env cartpole_swingup`` on its defaults (``--video`` too), cold only: the whole
  process's wall, and the compile spans per function (``--spans``).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# Runs the module as ``python -m`` would, with a jax.monitoring listener; writes its totals to
# the JSON file named by the first argument when the process exits.
_WRAPPER = r"""
import atexit, json, runpy, sys
from jax import monitoring
out_path, n_spans, module = sys.argv[1], int(sys.argv[2]), sys.argv[3]
sys.argv = [module] + sys.argv[4:]
spans = {"trace": [], "lower": [], "backend": []}
counts = {"compile_requests": 0, "cache_hits": 0, "cache_misses": 0}
KIND = {
  "/jax/core/compile/jaxpr_trace_duration": "trace",
  "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
  "/jax/core/compile/backend_compile_duration": "backend",
}
COUNT = {
  "/jax/compilation_cache/compile_requests_use_cache": "compile_requests",
  "/jax/compilation_cache/cache_hits": "cache_hits",
  "/jax/compilation_cache/cache_misses": "cache_misses",
}
named = []
def on_span(event, start, end, **kw):
  if event in KIND:
    spans[KIND[event]].append((start, end))
    named.append((end - start, KIND[event], str(kw.get("fun_name", "?"))))
def on_event(event, **kw):
  if event in COUNT:
    counts[COUNT[event]] += 1
monitoring.register_event_time_span_listener(on_span)
monitoring.register_event_listener(on_event)
def union(iv):
  total, end = 0.0, float("-inf")
  for a, b in sorted(iv):
    if b > end:
      total += b - max(a, end)
      end = b
  return total
def dump():
  res = {k + "_s": union(v) for k, v in spans.items()}
  res["compile_s"] = union([s for v in spans.values() for s in v])
  res["n_backend_compiles"] = len(spans["backend"])
  res.update(counts)
  per_fun = {}
  for d, kind, fun in named:
    per_fun[(kind, fun)] = per_fun.get((kind, fun), 0.0) + d
  res["slowest"] = sorted(((d, k, f) for (k, f), d in per_fun.items()), reverse=True)[:n_spans]
  with open(out_path, "w") as fh:
    json.dump(res, fh)
atexit.register(dump)
runpy.run_module(module, run_name="__main__", alter_sys=True)
"""


def run_job(module: str, args: list[str], cache_dir: str, cwd: str, n_spans: int = 6) -> dict:
  """One process of ``python -m module args`` with the persistent cache at ``cache_dir``:
  wall time, exit status and the listener's totals."""
  fd, out = tempfile.mkstemp(suffix=".json")
  os.close(fd)
  env = dict(os.environ, MJX_COMPILE_CACHE=cache_dir, PYTHONPATH=ROOT)
  env.pop("JAX_COMPILATION_CACHE_DIR", None)
  t0 = time.perf_counter()
  r = subprocess.run(
    [sys.executable, "-c", _WRAPPER, out, str(n_spans), module, *args], cwd=cwd, env=env, capture_output=True, text=True
  )
  wall = time.perf_counter() - t0
  res = {"wall_s": wall, "returncode": r.returncode}
  if r.returncode != 0:
    res["stderr"] = r.stderr[-2000:]
  try:
    with open(out) as fh:
      res.update(json.load(fh))
  except (OSError, ValueError):
    pass
  os.remove(out)
  return res


def jobs(work: str) -> dict:
  """name -> (module, cold args, warm args); the evaluate job reads the cold PPO run's folder."""
  ppo = ["--env", "cartpole_swingup", "--num-timesteps", "1", "--num-evals", "2", "--video", "false"]
  return {
    "ppo": (
      "train.ppo",
      ppo + ["--out", os.path.join(work, "cold")],
      ppo + ["--seed", "1", "--out", os.path.join(work, "warm")],
    ),
    "evaluate": ("train.evaluate", None, None),  # the run folder is known after the PPO job
    "main": ("train.ppo", ["--env", "cartpole_swingup", "--out", os.path.join(work, "main")], None),
    "replay": (
      "estimator.replay",
      [os.path.join(ROOT, "examples", "biped_small.h5"), "--out", os.path.join(work, "replay_cold")],
      [os.path.join(ROOT, "examples", "biped_small.h5"), "--out", os.path.join(work, "replay_warm")],
    ),
  }


def _run_folder(parent: str) -> str | None:
  for root, _dirs, files in os.walk(parent):
    if "config.json" in files:
      return root
  return None


def main(argv=None):
  ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  ap.add_argument(
    "--only", nargs="+", default=["ppo", "evaluate", "replay"], choices=["ppo", "evaluate", "replay", "main"]
  )
  ap.add_argument("--spans", type=int, default=6, help="slowest spans printed per process (summed per function)")
  ap.add_argument("--repeats", type=int, default=1, help="cold + warm pairs per job (each cold one in a new cache)")
  ap.add_argument("--json", default=None)
  a = ap.parse_args(argv)
  if "evaluate" in a.only and "ppo" not in a.only:
    ap.error("--only evaluate needs ppo too (it evaluates the PPO job's run folder)")
  print(f"{os.cpu_count()} cores; load average {os.getloadavg()[0]:.1f} at the start")
  results = {}
  for _ in range(a.repeats):
    work = tempfile.mkdtemp(prefix="compile_time_")
    try:
      table = jobs(work)
      for name in [n for n in ("ppo", "evaluate", "replay", "main") if n in a.only]:
        module, cold_args, warm_args = table[name]
        if name == "evaluate":
          run_dir = _run_folder(os.path.join(work, "cold"))
          if run_dir is None:
            print("evaluate: skipped (the PPO job left no run folder)")
            continue
          cold_args = warm_args = [run_dir, "--no-videos"]
        cache = os.path.join(work, f"cache_{name}")
        os.makedirs(cache)
        row = {}
        for phase, args in (("cold", cold_args), ("warm", warm_args)):
          if args is None:
            continue
          r = run_job(module, args, cache, work, a.spans)
          row[phase] = r
          status = "ok" if r["returncode"] == 0 else f"FAILED ({r['returncode']}): {r.get('stderr', '')[-600:]}"
          print(
            f"{name} {phase}: wall {r['wall_s']:.1f} s, compile {r.get('compile_s', float('nan')):.1f} s "
            f"(trace {r.get('trace_s', float('nan')):.1f}, lower {r.get('lower_s', float('nan')):.1f}, "
            f"backend {r.get('backend_s', float('nan')):.1f}; {r.get('n_backend_compiles', 0)} programs, "
            f"{r.get('cache_hits', 0)} cache hits); {status}"
          )
          slow = ", ".join(f"{k} {f} {d:.1f} s" for d, k, f in r.get("slowest", []))
          print(f"  slowest spans: {slow}")
        results.setdefault(name, []).append(row)
    finally:
      shutil.rmtree(work, ignore_errors=True)
  print(f"load average {os.getloadavg()[0]:.1f} at the end")
  print(
    "\n| job | cold wall | cold compile (trace / lower / XLA) | programs | warm wall | warm compile "
    "(trace / lower / XLA) | cache hits | warm / cold compile |"
  )
  print("|---|---:|---:|---:|---:|---:|---:|---:|")
  for name, rows in results.items():
    for row in rows:
      c, w = row["cold"], row.get("warm", {"wall_s": float("nan")})
      fmt = lambda r: (
        f"{r.get('compile_s', float('nan')):.1f} s ({r.get('trace_s', float('nan')):.1f} / "
        f"{r.get('lower_s', float('nan')):.1f} / {r.get('backend_s', float('nan')):.1f})"
      )
      ratio = w.get("compile_s", float("nan")) / max(c.get("compile_s", float("nan")), 1e-9)
      print(
        f"| {name} | {c['wall_s']:.1f} s | {fmt(c)} | {c.get('n_backend_compiles', 0)} | {w['wall_s']:.1f} s "
        f"| {fmt(w)} | {w.get('cache_hits', 0)} | {ratio:.2f} |"
      )
  if a.json:
    with open(a.json, "w") as fh:
      json.dump(results, fh, indent=1)
  return results


if __name__ == "__main__":
  main()
