"""Throughput of the batched JAX filters (the report's KF, the InEKF) against NumPy loops and filterpy.

    python bench/ekf_throughput.py [--data examples/biped_small.h5] [--batch 256] [--seconds 20]

Prints ratios against baselines measured in the same run (the machine may be shared: absolute
numbers are noisy, ratios less so) and a Markdown table for BENCHMARKS.md:

* batch replay: f32, B trajectories x T steps at 1 kHz, sensor arrays -> estimates (measurement
  model + scan), compile excluded; best of 3. Two readings: the sensor arrays already in device
  memory (``resident``: as the NumPy and filterpy loops have theirs; the ratios use it) and
  passed as NumPy arrays, so that each call also copies them host -> device (``with copy``: how
  the figures before 2026-12-13 were measured);
* the same on 2 XLA host devices (the batch sharded; a subprocess with
  ``--xla_force_host_platform_device_count=2``);
* NumPy: :func:`estimator.numpy_ref.filter_reference` (literal 12-state/14-row filter, one
  trajectory, float64) and a filterpy ``KalmanFilter`` loop with the same A, B, H, Q, R;
* compile time of the batch program; per-step latency of one trajectory (B = 1);
* the invariant EKF (:mod:`estimator.inekf`) on the same batch: 1 device and 2 host devices,
  compile, one trajectory's per-step latency, and its float64 NumPy reference
  (:mod:`estimator.inekf_numpy_ref`, one trajectory, the state grown and shrunk as in the paper);
* the 4-leg figure: the same filter for N = 4 feet (18 states, 28 rows) on a quadruped, the Go1
  URDF of ``--go1-urdf`` if present (else ``estimator/assets/quadruped_test.xml``), trotting from
  its own kinematics (:func:`estimator.numpy_ref.synthetic_legged_batch`, 4 x 5 s tiled to the
  batch), with its own NumPy-reference ratio (the literal 18-state / 28-row loop);
* the batch sweep (``--sweep``, 256 ... 4,096 trajectories at the same B x T): for each filter of
  ``FILTERS`` (one row each, one table) its steps/s against the memory bound of this machine,
  measured in the same run: the bytes a call must move per trajectory-step (sensor arrays read,
  estimates written) at the bandwidth of a NumPy copy of a 256 MB array (read + write), and the
  memory it page-faults per call (``getrusage`` minor faults: buffers written to fresh pages);
  beside it the arithmetic of one trajectory-step (elementwise operations of its jaxpr) against
  the rate XLA runs a fused elementwise loop of 64 FMAs per element.

Compiles are cold (``MJX_COMPILE_CACHE=off`` unless set): the compile figure is what a first run pays.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
os.environ.setdefault("MJX_COMPILE_CACHE", "off")  # read when toolkit is first imported


def _data(path, B, T):
  from estimator import numpy_ref as nr

  if path and os.path.exists(path):
    from estimator import data as D

    b = D.load(path)
    src = path
  else:
    b = nr.synthetic_batch(4, 5.0, seed=1, noise=nr.DEFAULT_NOISE)
    src = "synthetic (4 x 5 s)"
  b0, t0 = b.mask.shape
  reps_t = int(np.ceil(T / t0))
  reps_b = int(np.ceil(B / b0))
  out = {}
  for k, v in b._asdict().items():
    if isinstance(v, np.ndarray) and v.ndim >= 2 and v.shape[:2] == (b0, t0):
      v = np.tile(v, (reps_b, reps_t) + (1,) * (v.ndim - 2))[:B, :T]
      out[k] = v
  out["mask"] = np.ones((B, T), bool)
  out["joint_fresh"] = np.ones((B, T), bool)
  return b._replace(**out, names=[f"b{i}" for i in range(B)], lengths=np.full(B, T)), b, src


def _best(f, reps=3):
  best = 1e9
  for _ in range(reps):
    t0 = time.perf_counter()
    f()
    best = min(best, time.perf_counter() - t0)
  return best


def _resident(batch):
  """The batch with its sensor arrays in device memory, sharded as run_filter shards them."""
  import jax

  from estimator import filter as F

  arrays = F.sensor_arrays(batch)
  devices = jax.devices()
  if len(devices) > 1:
    mesh = jax.sharding.Mesh(np.array(devices), ("batch",))
    arrays = jax.device_put(arrays, jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("batch")))
  else:
    arrays = jax.device_put(arrays)
  return batch._replace(**arrays)


def _jax_batch(batch, resident=True, robot=None, fn=None):
  """(compile s, best run s) of run_filter on ``batch`` (``fn``: a FILTERS function, default the
  KF); ``resident``: arrays put on the device once, outside the timing (else NumPy arrays, copied
  host -> device on every call)."""
  import jax

  if resident:
    batch = _resident(batch)
  f = (fn or kf_fn)(batch, robot)
  t0 = time.perf_counter()
  jax.block_until_ready(f().x)
  first = time.perf_counter() - t0
  run = _best(lambda: jax.block_until_ready(f().x))
  return first - run, run


def compiled_program_text(batch, robot=None) -> str:
  """The optimised XLA program of run_filter's batch call on ``batch`` (as compiled for this
  device) without source metadata: two trees whose texts are equal run the same kernels, so
  their speed is equal whatever the machine's load (``--hlo-out``, then ``diff``)."""
  import re

  from estimator import filter as F

  txt = F.lower_run_filter(F.cheetah_defaults(roll_radius_m=0.03), batch, robot=robot).compile().as_text()
  i = txt.find("FileNames")
  if i >= 0:  # the metadata tables sit between the module header and the first computation
    txt = txt[:i] + txt[txt.index("\n%", i) :]
  return re.sub(r", metadata=\{[^}]*\}", "", txt)


def _numpy_ref(traj, n, robot=None):
  from estimator import filter as F
  from estimator import numpy_ref as nr

  t = {k: v[:n] for k, v in traj.items()}
  p = F.cheetah_defaults(roll_radius_m=0.03)
  return _best(lambda: nr.filter_reference(p, t, robot=robot), reps=2) / n


GO1_STANCE_RAD = (0.0, 0.9, -1.8)  # hip, thigh, calf of each Go1 leg: a standing pose


def _inekf_numpy_ref(small, n):
  """Seconds per step of :func:`estimator.inekf_numpy_ref.inekf_reference` on one trajectory."""
  from estimator import filter as F
  from estimator import inekf as IE
  from estimator import inekf_numpy_ref as IR

  p = IE.default_params(roll_radius_m=0.03)
  pd = {k: float(np.asarray(getattr(p, k))) for k in IE.FLOAT_FIELDS}
  rb = F.batch_robot(small)
  q, qd = np.asarray(small.q[0, :n], np.float64), np.asarray(small.qd[0, :n], np.float64)
  foot, cov, w = IR.kinematics(q, rb, pd["encoder_var"], pd["kin_var"], qd)
  g = np.asarray(small.gyro[0, :n], np.float64)
  args = (pd, g, np.asarray(small.acc[0, :n], np.float64), foot, cov, small.contact[0, :n], g[:, None] + w)
  run = lambda: IR.inekf_reference(*args, small.mask[0, :n], 1e-3, np.asarray(small.imu_quat[0, 0], np.float64))
  return _best(run, reps=2) / n


def _data4(go1_urdf, B, T):
  """(tiled batch, small batch, robot, label) of a 4-leg trot (see the module docstring)."""
  import mujoco

  from estimator import numpy_ref as nr
  from estimator import robot as robot_lib

  if go1_urdf and os.path.exists(go1_urdf):
    with open(go1_urdf, encoding="utf-8") as f:
      text = f.read()
    rb = robot_lib.from_xml(text, "trunk", ("FR_foot", "FL_foot", "RR_foot", "RL_foot"), model_format="urdf")
    q0 = np.tile(GO1_STANCE_RAD, 4)
    label = "Go1 URDF"
  else:
    path = os.path.join(os.path.dirname(robot_lib.__file__), "assets", "quadruped_test.xml")
    m = mujoco.MjModel.from_xml_path(path)
    rb = robot_lib.from_model(m, "imu", ("FL_foot", "FR_foot", "RL_foot", "RR_foot"))
    q0 = nr.nominal_joints(rb, m)
    label = "quadruped_test.xml"
  small = nr.synthetic_legged_batch(rb, q0, n=4, seconds=5.0, seed=1)
  b0, t0 = small.mask.shape
  out = {}
  for k, v in small._asdict().items():
    if isinstance(v, np.ndarray) and v.ndim >= 2 and v.shape[:2] == (b0, t0):
      out[k] = np.tile(v, (int(np.ceil(B / b0)), int(np.ceil(T / t0))) + (1,) * (v.ndim - 2))[:B, :T]
  tiled = small._replace(**out, names=[f"b{i}" for i in range(B)], lengths=np.full(B, T))
  return tiled, small, rb, f"{label} ({rb.n_feet} feet, {rb.n_joints} joints)"


def _filterpy(traj, n):
  """filterpy.kalman.KalmanFilter with the report's A, B, H (eqs. (9), (20)) and diagonal Q, R;
  measurements prepared once (as the JAX filter's are), the loop is predict/update."""
  from filterpy.kalman import KalmanFilter

  from estimator import filter as F
  from estimator import numpy_ref as nr

  p = F.cheetah_defaults(roll_radius_m=0.03)
  t = {k: v[:n] for k, v in traj.items()}
  inp = nr.make_inputs_reference(p, t, 1e-3)
  pd = nr.params_dict(p)
  dt = 1e-3
  I3, Z3 = np.eye(3), np.zeros((3, 3))
  kf = KalmanFilter(dim_x=12, dim_z=14, dim_u=3)
  kf.F = np.eye(12)
  kf.F[0:3, 3:6] = dt * I3
  kf.B = np.vstack([0.5 * dt * dt * I3, dt * I3, Z3, Z3])
  kf.H = np.block(
    [
      [I3, Z3, -I3, Z3],
      [I3, Z3, Z3, -I3],
      [Z3, I3, Z3, Z3],
      [Z3, I3, Z3, Z3],
      [np.zeros((1, 6)), np.array([[0, 0, 1]]), np.zeros((1, 3))],
      [np.zeros((1, 9)), np.array([[0, 0, 1]])],
    ]
  )
  kf.P = np.eye(12) * 1e-4

  def loop():
    for k in range(n):
      g = 1.0 + (1.0 - inp["trust"][k]) * pd["swing_scale"]
      kf.Q = np.diag(
        dt
        * np.concatenate(
          [
            np.full(3, pd["q_pos"]),
            np.full(3, pd["q_vel"]),
            np.full(3, pd["q_foot_l"] * g[0]),
            np.full(3, pd["q_foot_r"] * g[1]),
          ]
        )
      )
      kf.R = np.diag(
        np.concatenate(
          [
            np.full(3, pd["r_pos"] * g[0]),
            np.full(3, pd["r_pos"] * g[1]),
            np.full(3, pd["r_vel"] * g[0]),
            np.full(3, pd["r_vel"] * g[1]),
            [pd["r_height_l"] * g[0], pd["r_height_r"] * g[1]],
          ]
        )
      )
      kf.predict(u=inp["u"][k])
      z = np.concatenate([inp["z_pos"][k].ravel(), inp["z_vel"][k].ravel(), [pd["foot_height_m"]] * 2])
      kf.update(z)

  return _best(loop, reps=2) / n


def kf_fn(batch, robot=None):
  """The report's KF (:func:`estimator.filter.run_filter`, Cheetah preset with rolling feet) on
  ``batch``: a function of nothing that runs it and returns the estimates."""
  from estimator import filter as F

  p = F.cheetah_defaults(roll_radius_m=0.03)
  return lambda: F.run_filter(p, batch, robot=robot)


def kf_ops_per_step(robot=None) -> dict:
  """Elementwise operations per trajectory-step of the KF: its measurement model (one sample)
  and one batch-last step, counted in their jaxprs (each op weighted by its size per trajectory)."""
  import jax
  import jax.numpy as jnp

  from estimator import filter as F
  from estimator import numpy_ref as nr

  p = F.cheetah_defaults(roll_radius_m=0.03)
  b = nr.synthetic_batch(1, 0.002, seed=0)
  robot = robot or F.batch_robot(b)
  arrays = {k: jnp.asarray(v[:, :1]) for k, v in F.sensor_arrays(b).items()}
  sens = lambda a: F._bl_from_sensors(p, F.SensorBatch(**a, meta={}), 1e-3, jnp.float32, robot)
  tm, x0, P0 = jax.eval_shape(sens, arrays)
  row = jax.tree_util.tree_map(lambda a: jnp.zeros(a.shape[1:], a.dtype), tm)
  row["trust"] = [jnp.ones((1,), jnp.float32)] * robot.n_feet
  carry = (jnp.zeros(x0.shape, x0.dtype), jnp.zeros((2,) + P0.shape, P0.dtype))
  step = lambda c, i: F._bl_step(p, F._XY_SHARED, False, c, i)
  return {
    "measurement": _count_ops(jax.make_jaxpr(sens)(arrays)),
    "scan step": _count_ops(jax.make_jaxpr(step)(carry, row)),
  }


def inekf_fn(batch, robot=None):
  """The contact-aided invariant EKF (:func:`estimator.inekf.run_filter`, defaults with rolling
  feet, no bias states) on ``batch``: a function of nothing that runs it and returns the estimates."""
  from estimator import inekf as IE

  p = IE.default_params(roll_radius_m=0.03)
  return lambda: IE.run_filter(p, batch, robot=robot)


def inekf_ops_per_step(robot=None) -> dict:
  """Elementwise operations per trajectory-step of the InEKF: its kinematics (one sample) and one
  batch-last step (B = 1), counted in their jaxprs."""
  import jax
  import jax.numpy as jnp

  from estimator import filter as F
  from estimator import inekf as IE
  from estimator import numpy_ref as nr

  p = IE.default_params(roll_radius_m=0.03).astype(jnp.float32)
  b = nr.synthetic_batch(1, 0.002, seed=0)
  robot = robot or F.batch_robot(b)
  arrays = {k: jnp.asarray(v[:, :1]) for k, v in F.sensor_arrays(b).items()}
  kin = lambda a: IE.make_inputs(p, F.SensorBatch(**a, meta={"dt_s": 1e-3}), jnp.float32, robot)
  inputs = kin(arrays)
  st = IE.initial_state(p, inputs)
  bl = lambda a: jnp.moveaxis(a[:, 0], 0, -1)
  row = (
    bl(inputs.valid), bl(inputs.gyro), bl(inputs.acc), bl(inputs.foot), bl(inputs.foot_cov), bl(inputs.contact),
    bl(inputs.shank_rate), jnp.full((1,), 1e-3, jnp.float32),
  )  # fmt: skip
  return {
    "kinematics": _count_ops(jax.make_jaxpr(kin)(arrays)),
    "scan step": _count_ops(jax.make_jaxpr(lambda s, r: IE.inekf_step(p, s, r))(st, row)),
  }


FILTERS = {"KF (estimator.filter)": (kf_fn, kf_ops_per_step), "InEKF (estimator.inekf)": (inekf_fn, inekf_ops_per_step)}

_ARITH = {
  "add", "sub", "mul", "div", "neg", "max", "min", "abs", "sqrt", "rsqrt", "log", "exp", "sin", "cos", "atan2",
  "integer_pow", "pow", "select_n", "and", "or", "not", "gt", "ge", "lt", "le", "eq", "ne", "clamp", "sign",
  "reduce_sum", "reduce_max", "floor", "round", "rem", "square", "tanh", "log1p", "expm1",
}  # fmt: skip


def _count_ops(closed) -> int:
  """Elementwise arithmetic in a jaxpr (sub-jaxprs included), each op counted once per output
  element: for a one-trajectory (B = 1) trace, the operations per trajectory-step."""
  import numpy as np

  n = 0
  for eqn in closed.jaxpr.eqns:
    for sub in eqn.params.values():
      for j in sub if isinstance(sub, (list, tuple)) else [sub]:
        if hasattr(j, "jaxpr") and hasattr(j, "consts"):
          n += _count_ops(j)
    if eqn.primitive.name in _ARITH:
      n += sum(int(np.prod(v.aval.shape)) for v in eqn.outvars)
  return n


def copy_bandwidth_gbs(n_bytes=256 * 2**20, reps=5) -> float:
  """Read + write bandwidth of a NumPy copy of an ``n_bytes`` float32 array into a warm buffer
  (best of ``reps``), GB/s: the memory bound this machine offers a streaming kernel."""
  src = np.ones(n_bytes // 4, np.float32)
  dst = np.empty_like(src)
  np.copyto(dst, src)
  return 2 * n_bytes / _best(lambda: np.copyto(dst, src), reps) / 1e9


def fused_flop_rate(n=1 << 22, depth=64) -> float:
  """Operations/s of one fused XLA loop of ``depth`` FMAs per float32 element (2 ops each) on
  ``n`` elements, best of 3: what XLA CPU reaches when a whole computation is one kernel."""
  import jax
  import jax.numpy as jnp

  def f(x):
    y = x
    for k in range(depth):
      y = y * 0.999 + (1e-3 * k)
    return y

  g = jax.jit(f)
  x = jnp.ones((n,), jnp.float32)
  jax.block_until_ready(g(x))
  return 2 * depth * n / _best(lambda: jax.block_until_ready(g(x)))


def _bytes_per_step(batch, est) -> tuple[float, float]:
  """(bytes read, bytes written) per trajectory-step by one call: the sensor arrays in, the
  estimates out."""
  from estimator import filter as F

  n = np.prod(np.shape(batch.mask))
  read = sum(np.dtype(v.dtype).itemsize * int(np.prod(v.shape)) for v in F.sensor_arrays(batch).values())
  written = sum(np.dtype(a.dtype).itemsize * int(np.prod(a.shape)) for a in est if a is not None)
  return read / n, written / n


def _faulted_bytes(f) -> float:
  """Bytes of memory page-faulted (minor faults x page size) by one call of ``f``."""
  import resource

  r0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
  f()
  return (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - r0) * resource.getpagesize()


def sweep(data, batches, total_steps, bandwidth_gbs, fn) -> list[dict]:
  """``fn`` (a FILTERS function) at each batch size, T = total_steps / B, arrays resident:
  steps/s, compile, bytes moved and page-faulted per step, and the copy-bandwidth bound."""
  import jax

  rows = []
  for B in batches:
    T = max(16, int(total_steps // B))
    batch = _resident(_data(data, B, T)[0])
    run = fn(batch)
    t0 = time.perf_counter()
    est = jax.block_until_ready(run())
    first = time.perf_counter() - t0
    run_s = _best(lambda run=run: jax.block_until_ready(run().x))
    faulted = _faulted_bytes(lambda run=run: jax.block_until_ready(run().x))
    rd, wr = _bytes_per_step(batch, est)
    sps = B * T / run_s
    bound = bandwidth_gbs * 1e9 / (rd + wr)
    rows.append(
      dict(
        batch=B,
        steps=T,
        steps_per_s=sps,
        compile_s=first - run_s,
        bytes_read_per_step=rd,
        bytes_written_per_step=wr,
        faulted_bytes_per_step=faulted / (B * T),
        achieved_gbs=sps * (rd + wr) / 1e9,
        bound_steps_per_s=bound,
      )
    )
    r = rows[-1]
    print(
      f"  B={B:5d} T={T}: {sps / 1e6:.2f} M steps/s ({1e9 / sps:.0f} ns/step), compile {r['compile_s']:.1f} s; "
      f"{rd:.0f} B read + {wr:.0f} B written per step -> {r['achieved_gbs']:.2f} GB/s, "
      f"page-faulted {r['faulted_bytes_per_step']:.0f} B/step; copy bound {bound / 1e6:.0f} M steps/s"
    )
    del batch, est
  return rows


_TWO_DEV = """
import sys, json, numpy as np
sys.path.insert(0, {root!r})
sys.argv = ['x']
import bench.ekf_throughput as E
import jax
batch, _, _ = E._data({data!r}, {B}, {T})
c, r = E._jax_batch(batch)
_, rc = E._jax_batch(batch, resident=False)
_, ri = E._jax_batch(batch, fn=E.inekf_fn)
print(json.dumps({{'devices': jax.device_count(), 'run_s': r, 'run_copy_s': rc, 'inekf_run_s': ri}}))
"""


def main(argv=None):
  ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  ap.add_argument("--data", default="examples/biped_small.h5")
  ap.add_argument("--batch", type=int, default=256)
  ap.add_argument("--seconds", type=float, default=20.0)
  ap.add_argument("--numpy-steps", type=int, default=1000)
  ap.add_argument(
    "--go1-urdf", default="../shared/realdata/go1/go1.urdf", help="4-leg robot (absent: the test quadruped)"
  )
  ap.add_argument(
    "--sweep", default="256,512,1024,2048,4096", help="batch sizes of the sweep, at --batch x --seconds steps in all"
  )
  ap.add_argument("--json", default=None)
  ap.add_argument("--hlo-out", default=None, help="write the biped batch program's optimised XLA text here and exit")
  a = ap.parse_args(argv)
  import jax

  T = int(round(a.seconds * 1000))
  batch, small, src = _data(a.data, a.batch, T)
  if a.hlo_out:
    with open(a.hlo_out, "w") as fh:
      fh.write(compiled_program_text(batch))
    print(f"wrote {a.hlo_out}")
    return None
  n_steps = a.batch * T
  print(
    f"data: {src}, tiled to {a.batch} x {T}; {os.cpu_count()} cores, "
    f"{jax.device_count()} device(s); load average {os.getloadavg()[0]:.1f}"
  )
  compile_s, run_s = _jax_batch(batch)
  jax_sps = n_steps / run_s
  print(f"JAX batch (1 device, resident): {run_s:.2f} s -> {jax_sps / 1e6:.2f} M steps/s; compile {compile_s:.2f} s")
  _, run_copy_s = _jax_batch(batch, resident=False)
  copy_sps = n_steps / run_copy_s
  print(f"JAX batch (1 device, with copy): {run_copy_s:.2f} s -> {copy_sps / 1e6:.2f} M steps/s")
  one, _, _ = _data(a.data, 1, T)
  _, run1 = _jax_batch(one)
  lat_us = run1 / T * 1e6
  print(f"single trajectory: {lat_us:.2f} us/step")
  from estimator import numpy_ref as nr

  traj = nr.traj_dict(small, 0)
  np_step = _numpy_ref(traj, a.numpy_steps)
  print(f"NumPy reference loop: {np_step * 1e6:.1f} us/step -> {1 / np_step:.0f} steps/s")
  try:
    fp_step = _filterpy(traj, a.numpy_steps)
    print(f"filterpy loop: {fp_step * 1e6:.1f} us/step -> {1 / fp_step:.0f} steps/s")
  except ImportError:
    fp_step = None
    print("filterpy not installed: skipped")
  b4, small4, rb4, label4 = _data4(a.go1_urdf, a.batch, T)
  compile4_s, run4_s = _jax_batch(b4, robot=rb4)
  sps4 = n_steps / run4_s
  np4_step = _numpy_ref(nr.traj_dict(small4, 0), a.numpy_steps, robot=rb4)
  print(
    f"4 legs, {label4}: JAX {run4_s:.2f} s -> {sps4 / 1e6:.2f} M steps/s (compile {compile4_s:.2f} s); "
    f"NumPy reference {np4_step * 1e6:.1f} us/step"
  )
  ie_compile_s, ie_run_s = _jax_batch(batch, fn=inekf_fn)
  ie_sps = n_steps / ie_run_s
  _, ie_run1 = _jax_batch(one, fn=inekf_fn)
  ie_lat_us = ie_run1 / T * 1e6
  ie_np_step = _inekf_numpy_ref(small, a.numpy_steps)
  print(
    f"InEKF batch (1 device, resident): {ie_run_s:.2f} s -> {ie_sps / 1e6:.2f} M steps/s; "
    f"compile {ie_compile_s:.2f} s; "
    f"one trajectory {ie_lat_us:.2f} us/step; NumPy reference {ie_np_step * 1e6:.0f} us/step"
  )
  env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
  root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
  r = subprocess.run(
    [sys.executable, "-c", _TWO_DEV.format(root=root, data=a.data, B=a.batch, T=T)],
    env=env,
    capture_output=True,
    text=True,
    cwd=root,
  )
  two = json.loads(r.stdout.strip().splitlines()[-1]) if r.returncode == 0 else None
  two_sps = n_steps / two["run_s"] if two else float("nan")
  two_copy_sps = n_steps / two["run_copy_s"] if two else float("nan")
  print(
    f"JAX batch (2 host devices): {two_sps / 1e6:.2f} M steps/s resident, {two_copy_sps / 1e6:.2f} with copy"
    if two
    else f"2-device run failed: {r.stderr[-500:]}"
  )
  ie_two_sps = n_steps / two["inekf_run_s"] if two else float("nan")
  print(f"InEKF batch (2 host devices): {ie_two_sps / 1e6:.2f} M steps/s resident")
  bw = copy_bandwidth_gbs()
  flop_rate = fused_flop_rate()
  print(f"NumPy copy of 256 MB: {bw:.1f} GB/s (read + write); fused XLA FMA loop: {flop_rate / 1e9:.1f} G ops/s")
  sweeps = {}
  for name, (fn, ops_fn) in FILTERS.items():
    ops = ops_fn()
    print(f"{name}: {sum(ops.values())} elementwise ops per trajectory-step ({ops})")
    rows = sweep(a.data, [int(b) for b in a.sweep.split(",")], n_steps, bw, fn)
    sweeps[name] = dict(ops_per_step=ops, rows=rows)
  res = {
    "copy_bandwidth_gbs": bw,
    "fused_ops_per_s": flop_rate,
    "sweep": sweeps,
    "batch": a.batch,
    "steps_per_traj": T,
    "data": src,
    "cores": os.cpu_count(),
    "load_average": os.getloadavg()[0],
    "jax_steps_per_s": jax_sps,
    "jax_with_copy_steps_per_s": copy_sps,
    "jax_2dev_steps_per_s": two_sps,
    "jax_2dev_with_copy_steps_per_s": two_copy_sps,
    "compile_s": compile_s,
    "single_traj_us_per_step": lat_us,
    "numpy_ref_steps_per_s": 1 / np_step,
    "filterpy_steps_per_s": (1 / fp_step) if fp_step else None,
    "ratio_jax_vs_numpy_ref": jax_sps * np_step,
    "ratio_jax_vs_filterpy": (jax_sps * fp_step) if fp_step else None,
    "ratio_2dev_vs_1dev": two_sps / jax_sps,
    "legs4_robot": label4,
    "legs4_jax_steps_per_s": sps4,
    "legs4_compile_s": compile4_s,
    "legs4_numpy_ref_steps_per_s": 1 / np4_step,
    "legs4_ratio_jax_vs_numpy_ref": sps4 * np4_step,
    "legs4_vs_biped": sps4 / jax_sps,
    "inekf_steps_per_s": ie_sps,
    "inekf_2dev_steps_per_s": ie_two_sps,
    "inekf_compile_s": ie_compile_s,
    "inekf_single_traj_us_per_step": ie_lat_us,
    "inekf_numpy_ref_steps_per_s": 1 / ie_np_step,
    "inekf_ratio_vs_numpy_ref": ie_sps * ie_np_step,
    "inekf_vs_kf": ie_sps / jax_sps,
  }
  print("\n| measure | value | target |\n|---|---|---|")
  print(
    f"| batch replay, f32, {a.batch} x {a.seconds:g} s, 1 device, arrays resident "
    f"| {jax_sps / 1e6:.2f} M steps/s | >= 4 M |"
  )
  print(f"| same, NumPy arrays in (host -> device copy per call) | {copy_sps / 1e6:.2f} M steps/s | |")
  print(
    f"| batch sharded on 2 XLA host devices, resident / with copy "
    f"| {two_sps / 1e6:.2f} M ({res['ratio_2dev_vs_1dev']:.2f}x) / {two_copy_sps / 1e6:.2f} M | >= 8 M (resident) |"
  )
  print(
    f"| vs NumPy literal loop (float64, 14x14 solve; 1 device, resident) "
    f"| {res['ratio_jax_vs_numpy_ref']:.0f}x | >= 100x |"
  )
  if fp_step:
    print(f"| vs filterpy KalmanFilter loop (1 device, resident) | {res['ratio_jax_vs_filterpy']:.0f}x | >= 100x |")
  print(
    f"| 4 legs ({label4}), f32, {a.batch} x {a.seconds:g} s, 1 device, resident | {sps4 / 1e6:.2f} M steps/s "
    f"({res['legs4_vs_biped']:.2f}x the biped) | |"
  )
  print(
    f"| 4 legs vs NumPy literal loop (float64, 28x28 solve) | {res['legs4_ratio_jax_vs_numpy_ref']:.0f}x | >= 100x |"
  )
  print(
    f"| InEKF (contact-aided, SE_4(3)), f32, {a.batch} x {a.seconds:g} s, 1 device / 2 host devices, resident "
    f"| {ie_sps / 1e6:.3f} M / {ie_two_sps / 1e6:.3f} M steps/s ({res['inekf_vs_kf']:.2f}x the KF) "
    "| >= 0.5 M (2 cores) |"
  )
  print(
    f"| InEKF vs its NumPy reference (float64, growing state, expm; one trajectory) "
    f"| {res['inekf_ratio_vs_numpy_ref']:.0f}x | |"
  )
  print(f"| InEKF compile / per-step latency, one trajectory | {ie_compile_s:.1f} s / {ie_lat_us:.2f} us | |")
  print(f"| compile (batch program) | {compile_s:.1f} s | <= 5 s |")
  print(f"| per-step latency, one trajectory | {lat_us:.2f} us | <= 5 us |")
  print(
    f"\nBatch sweep, 1 device, arrays resident, {n_steps / 1e6:.2f} M trajectory-steps per call; copy bandwidth "
    f"{bw:.1f} GB/s, fused FMA loop {flop_rate / 1e9:.1f} G ops/s (both measured in this run)\n"
  )
  print(
    "| filter | batch | steps/s | ns/step | bytes moved/step (read + written) | bandwidth used | "
    "copy bound | of bound | page-faulted/step | ops/step | ops/s | of fused rate | compile |"
  )
  print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
  for name, sw in sweeps.items():
    ops = sum(sw["ops_per_step"].values())
    for r in sw["rows"]:
      print(
        f"| {name} | {r['batch']} | {r['steps_per_s'] / 1e6:.2f} M | {1e9 / r['steps_per_s']:.0f} "
        f"| {r['bytes_read_per_step'] + r['bytes_written_per_step']:.0f} B "
        f"({r['bytes_read_per_step']:.0f} + {r['bytes_written_per_step']:.0f}) | {r['achieved_gbs']:.2f} GB/s "
        f"| {r['bound_steps_per_s'] / 1e6:.0f} M | {r['steps_per_s'] / r['bound_steps_per_s']:.1%} "
        f"| {r['faulted_bytes_per_step']:.0f} B | {ops} | {ops * r['steps_per_s'] / 1e9:.1f} G "
        f"| {ops * r['steps_per_s'] / flop_rate:.1%} | {r['compile_s']:.1f} s |"
      )
  if a.json:
    with open(a.json, "w") as fh:
      json.dump(res, fh, indent=1)
  return res


if __name__ == "__main__":
  main()
