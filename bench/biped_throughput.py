"""Biped simulation throughput: MJX (jit + vmap + scan of ``mjx.step``) vs native MuJoCo.

Same model (``mjx_envs/biped/assets/biped.xml``, 1 ms step, joint limits
and foot contacts on), same starts (standing, joints perturbed by 0.02 rad),
same open-loop torques (``tau_j(t) = 20 N·m · cos(w_j t)``, w_j spread over
1–3 Hz), counted in physics steps:

* **MJX**: ``jax.jit(vmap(scan(mjx.step)))`` at each ``--batches`` size;
* **native**: ``mujoco.rollout.rollout`` with one ``MjData`` per thread, at
  1 thread and at every core (``os.cpu_count()``).

Compile time is excluded for both (one warm-up run); the best of
``--repeats`` timed runs is kept, MJX and native taking turns so they see
the same machine load. ``ratio`` = MJX steps/s ÷ native (all cores) steps/s
measured in this run. ``--record`` also times the recorder end to end
(controller, sensor noise, HDF5 writing included) on ``--record-episodes`` ×
``--record-seconds``.

    .venv/bin/python bench/biped_throughput.py
    .venv/bin/python bench/biped_throughput.py --batches 256 1024 --record
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import jax
import jax.numpy as jp
import mujoco
import numpy as np
from mujoco import rollout

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from mjx_envs._mjx import mjx
from mjx_envs.biped import model as bm


def starts(m, n, seed=0):
  r = np.random.default_rng(seed)
  d = mujoco.MjData(m)
  nstate = mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS)
  out = np.zeros((n, nstate))
  for i in range(n):
    mujoco.mj_resetData(m, d)
    d.qpos[:] = bm.stand_qpos()
    d.qpos[7:] += 0.02 * r.normal(size=6)
    mujoco.mj_getState(m, d, out[i], mujoco.mjtState.mjSTATE_FULLPHYSICS)
  return out


def torques(n, steps):
  w = np.linspace(1.0, 3.0, 6) * 2 * np.pi
  t = np.arange(steps) * bm.PHYSICS_DT_S
  tau = 20.0 * np.cos(t[:, None] * w[None, :])
  return np.broadcast_to(tau, (n, steps, 6)).copy()


def mjx_runner(m, n, steps, x0):
  mx = mjx.put_model(m)
  d0 = mjx.make_data(mx)
  qpos = jp.asarray(x0[:, 1 : 1 + m.nq], jp.float32)
  tau = jp.asarray(torques(1, steps)[0], jp.float32)

  @jax.jit
  def run(qpos):
    def one(q):
      d = d0.replace(qpos=q)

      def body(d, u):
        return mjx.step(mx, d.replace(ctrl=u)), d.qpos[2]

      return jax.lax.scan(body, d, tau)[1]

    return jax.vmap(one)(qpos)

  return lambda: jax.block_until_ready(run(qpos))


def native_runner(m, n, steps, x0, threads):
  datas = [mujoco.MjData(m) for _ in range(threads)]
  ctrl = torques(n, steps)
  nstate = x0.shape[1]
  state = np.zeros((n, steps, nstate))
  sens = np.zeros((n, steps, m.nsensordata))
  return lambda: rollout.rollout(m, datas, x0, ctrl, state=state, sensordata=sens)


def best(fn, repeats):
  ts = []
  for _ in range(repeats):
    t = time.perf_counter()
    fn()
    ts.append(time.perf_counter() - t)
  return min(ts)


def main(argv=None):
  p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  p.add_argument("--batches", type=int, nargs="+", default=[256, 1024])
  p.add_argument("--steps", type=int, default=500, help="physics steps per rollout")
  p.add_argument("--repeats", type=int, default=3)
  p.add_argument("--record", action="store_true", help="also time the recorder end to end")
  p.add_argument("--record-episodes", type=int, default=256)
  p.add_argument("--record-seconds", type=float, default=2.0)
  a = p.parse_args(argv)
  m = bm.load_model()
  cores = os.cpu_count() or 1
  print(
    f"biped, {a.steps} physics steps per rollout, jax {jax.__version__} on "
    f"{jax.devices()[0].platform}, mujoco {mujoco.__version__}, {cores} cores"
  )
  print(
    f"{'batch':>6} {'MJX steps/s':>12} {'native 1 thr':>13} {'native ' + str(cores) + ' thr':>13} "
    f"{'ratio':>6} {'MJX compile s':>14}"
  )
  for n in a.batches:
    x0 = starts(m, n)
    run_mjx = mjx_runner(m, n, a.steps, x0)
    t = time.perf_counter()
    run_mjx()
    compile_s = time.perf_counter() - t
    nat1 = native_runner(m, n, a.steps, x0, 1)
    natc = native_runner(m, n, a.steps, x0, cores)
    nat1()
    natc()
    tm, t1, tc = [], [], []
    for _ in range(a.repeats):
      tm.append(best(run_mjx, 1))
      t1.append(best(nat1, 1))
      tc.append(best(natc, 1))
    sps = lambda ts, n=n: n * a.steps / min(ts)
    print(
      f"{n:>6} {sps(tm):>12,.0f} {sps(t1):>13,.0f} {sps(tc):>13,.0f} {sps(tm) / sps(tc):>6.2f} {compile_s:>14.1f}",
      flush=True,
    )
  if a.record:
    import tempfile

    from mjx_envs.biped import record

    with tempfile.TemporaryDirectory() as d:
      cfg = record.RecordConfig(episodes=a.record_episodes, seconds=a.record_seconds, out=os.path.join(d, "x.h5"))
      t = time.perf_counter()
      res = record.Recorder(cfg).run(progress=False)
      wall = time.perf_counter() - t
      print(
        f"recorder {a.record_episodes} x {a.record_seconds:g} s: {res['sim_steps']:,} steps in "
        f"{wall:.1f} s incl. compile ({res['sim_steps'] / wall:,.0f} steps/s; first chunk incl. "
        f"compile {res['first_chunk_s']:.1f} s; {res['fell']} fell)"
      )
  return 0


if __name__ == "__main__":
  sys.exit(main())
