"""Env throughput: MJX (jit + vmap + scan of ``env.step``) vs native MuJoCo.

For every registered env and batch size this measures, in the same process:

* **MJX**: ``jax.jit`` of a ``jax.lax.scan`` over ``--steps`` control steps of
  ``jax.vmap(env.step)`` from a batch of ``env.reset`` starts. Actions are
  sinusoids generated inside the jit (see :func:`actions`).
* **native**: ``mujoco.rollout.rollout`` of the same model (``env.mj_model``,
  which already carries the env's trims), one ``MjData`` per thread, threads
  = number of cores, from the same starts, with the same ctrl values held for
  ``n_substeps`` physics steps each (ctrl = mid + action * half range, as
  ``env.step`` maps them).

Both count *physics* steps (MJX: batch x control steps x n_substeps). Compile
time is excluded: each side is run once to warm up, then the best of
``--repeats`` (3) timed runs is kept, MJX and native taking turns so that
both see the same load on the machine. The native output buffer is allocated
once, outside the timing.

Actions: ``a_i(t) = A cos(w_i t)``, t the control time in seconds, w_i spread
over 1..2.5 Hz across the batch and A = ``--amplitude`` (0.2). A cosine, not
a sine, so the cart's mean velocity stays zero. A moderate amplitude because
nothing resets during the benchmark: the double cart-pole under
semi-implicit Euler at 10 ms (its model) spins up and diverges within a few
seconds under full-range forcing, and native MuJoCo then resets the diverged
data (changing its workload); at A = 0.2 every trajectory stays bounded for
well over the default horizon (checked each run, column ``ok``).

Cores: XLA runs one CPU device's program mostly on one thread (measured:
1.0-1.6 cores busy), so by default MJX uses about one core while native
uses all of them. To give MJX every core, as
``train.ppo`` can (Brax pmaps over local devices), split the host into
several XLA devices; the batch is then sharded over them:

    XLA_FLAGS=--xla_force_host_platform_device_count=2 .venv/bin/python bench/env_throughput.py

Column ``cores busy``: CPU time / wall time of the best run of each side,
i.e. how many cores it kept busy; native below its thread count (or MJX below
its device count) means other processes were competing for the machine and
the row is not a clean measurement.

Check: at the first batch size of each env, one control step of MJX and of
native from the same starts are compared (column ``1-step max abs dq``: max abs
difference in qpos, qvel; float32 vs float64, so ~1e-6 is agreement).

    .venv/bin/python bench/env_throughput.py            # full table
    .venv/bin/python bench/env_throughput.py --quick    # smaller, faster
    .venv/bin/python bench/env_throughput.py --envs double_cartpole_balance --batches 4096
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P
from mujoco import rollout

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import mjx_envs

DEFAULT_BATCHES = (256, 1024, 4096)
DEFAULT_STEPS = 50
QUICK_BATCHES = (256, 1024)
QUICK_STEPS = 20
FREQ_HZ = (1.0, 2.5)
BOUND = 1e3  # |qvel| above this (rad/s or m/s) counts as diverged


def n_cores() -> int:
  try:
    return len(os.sched_getaffinity(0))
  except AttributeError:  # not Linux
    return os.cpu_count() or 1


def omegas(batch: int) -> np.ndarray:
  """Per-env angular frequency of the action sinusoid, rad/s."""
  lo, hi = FREQ_HZ
  return (2 * np.pi * np.linspace(lo, hi, batch)).astype(np.float32)


def actions(omega: jax.Array, t: jax.Array, dt: float, amplitude: float) -> jax.Array:
  """Action of every env at control step ``t``: shape (batch, 1), in [-A, A]."""
  return (amplitude * jnp.cos(omega * (t * dt)))[:, None]


def best_of_interleaved(fns, repeats: int) -> list[tuple[float, float]]:
  """(best wall time, CPU time / wall time of that run) of each function: one
  warm-up each, then ``repeats`` rounds that run them in turn, so that both
  sides see the same machine load. CPU/wall is the number of cores the run
  kept busy: below the threads it has, other processes were competing."""
  for fn in fns:
    fn()  # warm-up (for MJX the compile already happened: this is its first run)
  best = [(float("inf"), 0.0)] * len(fns)
  for _ in range(repeats):
    for i, fn in enumerate(fns):
      t0, c0 = time.perf_counter(), time.process_time()
      fn()
      wall = time.perf_counter() - t0
      if wall < best[i][0]:
        best[i] = (wall, (time.process_time() - c0) / wall)
  return best


def native_initial_state(m: mujoco.MjModel, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
  spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
  d = mujoco.MjData(m)
  out = np.empty((qpos.shape[0], mujoco.mj_stateSize(m, spec)))
  for i in range(qpos.shape[0]):
    d.qpos[:] = qpos[i]
    d.qvel[:] = qvel[i]
    d.time = 0.0
    mujoco.mj_getState(m, d, out[i], spec)
  return out


def bench_env(name: str, batches: list[int], steps: int, repeats: int, amplitude: float, nthread: int) -> list[dict]:
  env = mjx_envs.make(name)
  m = env.mj_model
  nsub = env.config.n_substeps
  lo, hi = env.ctrl_range
  mid, half = (lo + hi) / 2, (hi - lo) / 2
  reset = jax.jit(jax.vmap(env.reset))
  step1 = jax.jit(jax.vmap(env.step))
  spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
  iq = 1 + np.arange(m.nq)  # qpos, qvel offsets in the FULLPHYSICS state
  iv = 1 + m.nq + np.arange(m.nv)
  datas = [mujoco.MjData(m) for _ in range(nthread)]

  def roll(s0, omega):
    def body(s, t):
      return jax.vmap(env.step)(s, actions(omega, t, env.dt, amplitude)), None

    s, _ = jax.lax.scan(body, s0, jnp.arange(steps, dtype=jnp.float32))
    return s.data.qpos, s.data.qvel, s.metrics["end/nan"]

  act_table = jax.jit(
    lambda omega: jax.vmap(lambda t: actions(omega, t, env.dt, amplitude)[:, 0], out_axes=1)(
      jnp.arange(steps, dtype=jnp.float32)
    )
  )

  rows = []
  for bi, batch in enumerate(batches):
    s0 = reset(jax.random.split(jax.random.PRNGKey(0), batch))
    omega = jnp.asarray(omegas(batch))
    ndev = jax.local_device_count()
    if ndev > 1:  # split the batch over the devices (no communication in the scan)
      if batch % ndev:
        raise SystemExit(f"batch {batch} is not a multiple of the {ndev} JAX devices")
      shard = NamedSharding(Mesh(np.array(jax.local_devices()), ("batch",)), P("batch"))
      s0, omega = jax.device_put((s0, omega), shard)
    # --- MJX
    t0 = time.perf_counter()
    compiled = jax.jit(roll).lower(s0, omega).compile()
    compile_s = time.perf_counter() - t0
    # --- native, same starts and ctrl
    init = native_initial_state(m, np.asarray(s0.data.qpos, np.float64), np.asarray(s0.data.qvel, np.float64))
    a = np.asarray(act_table(omega), np.float64)  # (batch, steps)
    ctrl = np.repeat(mid + half * a, nsub, axis=1)[..., None]  # (batch, steps*nsub, 1)
    out = np.empty((batch, steps * nsub, mujoco.mj_stateSize(m, spec)))
    run_mjx = lambda compiled=compiled, s0=s0, omega=omega: jax.block_until_ready(compiled(s0, omega))
    run_native = lambda init=init, ctrl=ctrl, out=out: rollout.rollout(m, datas, init, ctrl, state=out)
    (mjx_s, mjx_cpu), (nat_s, nat_cpu) = best_of_interleaved([run_mjx, run_native], repeats)
    _, qvel_j, nan_j = (np.asarray(x) for x in compiled(s0, omega))
    ok = (
      np.all(np.isfinite(out))
      and np.abs(out[..., iv]).max() < BOUND
      and np.abs(qvel_j).max() < BOUND
      and not nan_j.any()
    )
    row = dict(
      env=name,
      batch=batch,
      steps=steps,
      nsub=nsub,
      compile_s=compile_s,
      mjx=batch * steps * nsub / mjx_s,
      native=batch * steps * nsub / nat_s,
      ok=bool(ok),
      dq=None,
      mjx_cpu=mjx_cpu,
      nat_cpu=nat_cpu,
    )
    row["ratio"] = row["mjx"] / row["native"]
    if bi == 0:  # equivalence: one control step, MJX vs native
      s1 = step1(s0, actions(omega, jnp.float32(0.0), env.dt, amplitude))
      nat1 = out[:, nsub - 1]
      row["dq"] = float(
        max(np.abs(np.asarray(s1.data.qpos) - nat1[:, iq]).max(), np.abs(np.asarray(s1.data.qvel) - nat1[:, iv]).max())
      )
    rows.append(row)
    print(
      f"  {name:26s} batch {batch:5d}: MJX {row['mjx']:.3g}/s, native "
      f"{row['native']:.3g}/s, ratio {row['ratio']:.2f} (compile {compile_s:.1f} s)",
      file=sys.stderr,
      flush=True,
    )
  return rows


def table(rows: list[dict]) -> str:
  lines = [
    "| env | batch | MJX physics steps/s | native steps/s | MJX/native "
    "| cores busy MJX / native | 1-step max abs dq | ok |",
    "|---|---:|---:|---:|---:|:-:|---:|:-:|",
  ]
  for r in rows:
    dq = f"{r['dq']:.1e}" if r["dq"] is not None else ""
    lines.append(
      f"| {r['env']} | {r['batch']} | {r['mjx']:,.0f} | {r['native']:,.0f} | "
      f"{r['ratio']:.2f}x | {r['mjx_cpu']:.1f} / {r['nat_cpu']:.1f} | {dq} | "
      f"{'yes' if r['ok'] else 'NO'} |"
    )
  return "\n".join(lines)


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument(
    "--envs", nargs="+", default=None, metavar="NAME", help=f"envs to run (default: all: {' '.join(mjx_envs.names())})"
  )
  p.add_argument(
    "--batches",
    nargs="+",
    type=int,
    default=None,
    help=f"batch sizes (default {' '.join(map(str, DEFAULT_BATCHES))}; --quick: {' '.join(map(str, QUICK_BATCHES))})",
  )
  p.add_argument(
    "--steps",
    type=int,
    default=None,
    help=f"control steps per rollout (default {DEFAULT_STEPS}; --quick: {QUICK_STEPS})",
  )
  p.add_argument("--quick", action="store_true", help="smaller batches and fewer steps")
  p.add_argument("--repeats", type=int, default=3, help="timed repeats, best kept (default 3)")
  p.add_argument(
    "--amplitude", type=float, default=0.2, help="action sinusoid amplitude, in (0, 1] (default 0.2, see module doc)"
  )
  p.add_argument("--threads", type=int, default=n_cores(), help="native rollout threads (default: number of cores)")
  args = p.parse_args(argv)
  envs = args.envs or mjx_envs.names()
  unknown = sorted(set(envs) - set(mjx_envs.names()))
  if unknown:
    p.error(f"unknown env(s) {unknown}; valid: {' '.join(mjx_envs.names())}")
  batches = args.batches or list(QUICK_BATCHES if args.quick else DEFAULT_BATCHES)
  steps = args.steps or (QUICK_STEPS if args.quick else DEFAULT_STEPS)
  if steps < 1 or any(b < 1 for b in batches) or args.repeats < 1 or args.threads < 1:
    p.error("--steps, --batches, --repeats and --threads must be >= 1")
  if not 0 < args.amplitude <= 1:
    p.error("--amplitude must be in (0, 1]")

  print(
    f"# {time.strftime('%Y-%m-%d %H:%M:%S')} | {platform.node()} | {n_cores()} cores "
    f"| {platform.processor() or platform.machine()} | jax {jax.__version__} "
    f"({jax.default_backend()}, {jax.local_device_count()} device(s) for MJX) | mujoco {mujoco.__version__} "
    "| native threads "
    f"{args.threads} | {steps} control steps | amplitude {args.amplitude} | load average "
    f"{os.getloadavg()[0]:.2f}",
    flush=True,
  )
  t0 = time.perf_counter()
  rows = []
  for name in envs:
    rows += bench_env(name, batches, steps, args.repeats, args.amplitude, args.threads)
  print(table(rows))
  print(
    f"# total wall time {time.perf_counter() - t0:.0f} s | load average (1, 5, 15 min) "
    f"{', '.join(f'{x:.2f}' for x in os.getloadavg())} (this run counts as ~1-2)"
  )
  if not all(r["ok"] for r in rows):
    print(
      "# WARNING: some rollouts diverged (ok = NO): the native timing then includes "
      "MuJoCo's resets; lower --amplitude or --steps",
      file=sys.stderr,
    )
  return 0


if __name__ == "__main__":
  sys.exit(main())
