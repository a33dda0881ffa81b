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
measured in this run.

``--record`` then records ``--record-episodes`` × ``--record-seconds`` end to
end (controller, sensor noise, HDF5 writing included) with each recorder
backend, ``mjx`` and ``mujoco`` (native), on the same episodes: wall and CPU
time, the first chunk (which holds the compile), the steady rate of the later
chunks, the speed ratio measured in the same run, and, for a horizon shorter
than 20 s, each backend's extrapolation to 20 s (its total plus its steady
cost per simulated second times the missing seconds: an estimate, printed as
one); then how far the two files are apart along the episodes.

    .venv/bin/python bench/biped_throughput.py
    .venv/bin/python bench/biped_throughput.py --batches 256 1024 --record
    .venv/bin/python bench/biped_throughput.py --batches 256 --record --record-seconds 20 --record-chunk-seconds 5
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


AGREE_CHANNELS = ("truth/base_pos", "truth/base_vel", "joints/q", "joints/qd", "imu/acc", "contact/force")


def agreement(path_a, path_b, rows):
  """Median over episodes of max |a − b| over the components, at each of ``rows`` (a dict per row),
  and the fraction of contact flags that agree over both files' common length."""
  import h5py

  out = {r: {c: [] for c in AGREE_CHANNELS} for r in rows}
  same, total = 0, 0
  with h5py.File(path_a, "r") as fa, h5py.File(path_b, "r") as fb:
    for name in fa["trajectories"]:
      ga, gb = fa["trajectories"][name], fb["trajectories"][name]
      for c in AGREE_CHANNELS:
        x, y = ga[c][()].astype(np.float64), gb[c][()].astype(np.float64)
        for r in rows:
          if r < min(len(x), len(y)):
            out[r][c].append(np.abs(x[r] - y[r]).max())
      fx, fy = ga["contact/flag"][()], gb["contact/flag"][()]
      n = min(len(fx), len(fy))
      same += int((fx[:n] == fy[:n]).sum())
      total += fx[:n].size
  med = {r: {c: float(np.median(v)) if v else float("nan") for c, v in d.items()} for r, d in out.items()}
  return med, same / total


def record_side_by_side(episodes, seconds, chunk_seconds, threads, repeats, target_s=20.0):
  """Record the same episodes (same config and seed) with each backend: one first run (its compile
  included, whatever the persistent compile cache holds), then ``repeats`` runs of each, the
  backends taking turns so they see the same machine load; print wall and CPU time, the ratio
  measured in this run and, for a horizon shorter than ``target_s``, the extrapolation to it (the
  first run's compile overhead + the best run's cost per simulated second x ``target_s``: an
  estimate, printed as one). Then how far the two files are apart along the episodes."""
  import tempfile

  from mjx_envs.biped import record

  def timed(rec):
    t, c = time.perf_counter(), time.process_time()
    r = rec.run(progress=False)
    return time.perf_counter() - t, time.process_time() - c, r

  res = {}
  with tempfile.TemporaryDirectory() as d:
    recs = {}
    for backend in ("mjx", "mujoco"):
      cfg = record.RecordConfig(
        episodes=episodes,
        seconds=seconds,
        chunk_seconds=chunk_seconds,
        backend=backend,
        threads=threads,
        out=os.path.join(d, f"{backend}.h5"),
      )
      t, c = time.perf_counter(), time.process_time()
      recs[backend] = record.Recorder(cfg)
      r = timed(recs[backend])[2]
      res[backend] = {
        "first": (time.perf_counter() - t, time.process_time() - c),
        "fell": r["fell"],
        "path": r["path"],
        "runs": [],
      }
    n_steps = int(round(seconds / bm.PHYSICS_DT_S))
    rows = sorted({r for r in (0, 1, 10, 100, 1000, 10000, n_steps - 1) if r < n_steps})
    agree, flags_same = agreement(res["mjx"]["path"], res["mujoco"]["path"], rows)
    for _ in range(repeats):
      for backend, rec in recs.items():
        res[backend]["runs"].append(timed(rec)[:2])
  for r in res.values():
    r["best"] = tuple(min(x[i] for x in r["runs"]) for i in (0, 1))
    scale = target_s / seconds
    r["est"] = tuple(r["first"][i] - r["best"][i] + r["best"][i] * scale for i in (0, 1))
  print(f"\nrecording {episodes} x {seconds:g} s, chunks of {chunk_seconds:g} s, native on {threads} threads")
  est = "measured" if seconds >= target_s else "estimated"
  head = (
    ("backend", 8),
    ("first run wall/CPU s", 21),
    (f"best of {repeats} wall/CPU s", 21),
    ("steps/s", 8),
    ("fell", 5),
    (f"{episodes}x{target_s:g} s wall/CPU s ({est})", 32),
  )
  print(" ".join(f"{h:>{w}}" for h, w in head))
  for backend, r in res.items():
    cells = (
      backend,
      "{:.1f} / {:.1f}".format(*r["first"]),
      "{:.1f} / {:.1f}".format(*r["best"]),
      f"{episodes * n_steps / r['best'][0]:,.0f}",
      f"{r['fell']}",
      "{:.0f} / {:.0f}".format(*r["est"]),
    )
    print(" ".join(f"{c:>{w}}" for c, (_, w) in zip(cells, head)))
  m, n = res["mjx"], res["mujoco"]
  print(
    f"native ÷ MJX speed, this run: first run {m['first'][0] / n['first'][0]:.2f}x wall "
    f"({m['first'][1] / n['first'][1]:.2f}x CPU), best run {m['best'][0] / n['best'][0]:.2f}x wall "
    f"({m['best'][1] / n['best'][1]:.2f}x CPU)"
  )
  if seconds < target_s:
    print(
      f"extrapolated to {episodes} x {target_s:g} s: {m['est'][0] / n['est'][0]:.2f}x wall, "
      f"{m['est'][1] / n['est'][1]:.2f}x CPU (an estimate: first run's compile overhead + best run x "
      f"{target_s / seconds:g})"
    )
  print("MJX vs native on the same episodes, median over episodes of max |difference| at time t:")
  print(f"{'t s':>7} " + " ".join(f"{c:>15}" for c in AGREE_CHANNELS))
  for r in rows:
    print(f"{r * bm.PHYSICS_DT_S:>7.3f} " + " ".join(f"{agree[r][c]:>15.2e}" for c in AGREE_CHANNELS))
  print(f"contact flags equal: {100 * flags_same:.2f} % of samples")
  return res


def main(argv=None):
  p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  p.add_argument("--batches", type=int, nargs="+", default=[256, 1024])
  p.add_argument("--steps", type=int, default=500, help="physics steps per rollout")
  p.add_argument("--repeats", type=int, default=3)
  p.add_argument("--record", action="store_true", help="also time the recorder end to end")
  p.add_argument("--record-episodes", type=int, default=256)
  p.add_argument("--record-seconds", type=float, default=2.0, help="simulated seconds per episode")
  p.add_argument("--record-chunk-seconds", type=float, default=0.5, help="seconds per chunk (>= 2 chunks)")
  p.add_argument("--record-threads", type=int, default=0, help="native backend threads (0 = every core)")
  p.add_argument("--record-repeats", type=int, default=2, help="timed runs of each backend after the first")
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
    record_side_by_side(
      a.record_episodes, a.record_seconds, a.record_chunk_seconds, a.record_threads or cores, a.record_repeats
    )
  return 0


if __name__ == "__main__":
  sys.exit(main())
