"""Replay and tuning on JAX's multi-process runtime: 2 processes on localhost (CPU, gloo collectives)
give the one-process outputs; the launch settings and the shards of toolkit.distributed."""

import json
import os
import socket
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

from estimator import replay, tune
from toolkit import distributed as dist

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DATA = os.path.join(ROOT, "examples", "biped_small.h5")
needs_data = pytest.mark.skipif(not os.path.exists(DATA), reason="examples/biped_small.h5 absent")
TIMING = ("filter_steps_per_s", "filter_steps_per_s_note", "compile_plus_first_run_s")


def _free_port() -> int:
  with socket.socket() as s:
    s.bind(("127.0.0.1", 0))
    return s.getsockname()[1]


def _env():
  """One CPU device per process, no launch settings inherited from the shell running the tests."""
  drop = {"XLA_FLAGS", dist.ENV_ADDRESS, dist.ENV_COUNT, dist.ENV_ID}
  return {k: v for k, v in os.environ.items() if k not in drop and not k.startswith("SLURM_")} | {
    "JAX_PLATFORMS": "cpu"
  }


def _launch(module: str, args: list, n: int = 2, timeout_s: int = 30, port: int | None = None):
  """``python -m module args`` as ``n`` processes of one run on localhost; (returncode, stderr) of each."""
  address = f"127.0.0.1:{port or _free_port()}"
  procs = [
    subprocess.Popen(
      [sys.executable, "-m", module, *args]
      + ["--coordinator-address", address, "--num-processes", str(n), "--process-id", str(i)]
      + ["--coordinator-timeout-s", str(timeout_s)],
      cwd=ROOT,
      env=_env(),
      stdout=subprocess.PIPE,
      stderr=subprocess.PIPE,
      text=True,
    )
    for i in range(n)
  ]
  out = []
  try:
    for p in procs:
      _, err = p.communicate(timeout=240)
      out.append((p.returncode, err))
  finally:
    for p in procs:
      if p.poll() is None:
        p.kill()
  return out


def _without(d: dict, keys=TIMING) -> dict:
  return {k: _without(v, keys) if isinstance(v, dict) else v for k, v in d.items() if k not in keys}


@needs_data
def test_two_processes_replay_to_the_one_process_metrics_and_estimates(tmp_path):
  # 3 trajectories over 2 processes (2 + 1: the count does not divide), one per chunk: process 1
  # runs out after its first round and takes part in the second with nothing to add.
  args = [DATA, "--names", "traj_0000,traj_0001,traj_0002", "--chunk", "1", "--max-steps", "600", "--no-plots"]
  assert replay.main([*args, "--out", str(tmp_path / "one")]) == 0
  res = _launch("estimator.replay", [*args, "--out", str(tmp_path / "two")])
  assert [r for r, _ in res] == [0, 0], res[0][1][-3000:] + res[1][1][-3000:]
  one = json.load(open(tmp_path / "one" / "metrics.json"))
  two = json.load(open(tmp_path / "two" / "metrics.json"))
  assert one.pop("processes") == 1 and two.pop("processes") == 2
  assert one["config"].pop("out") != two["config"].pop("out")
  assert two["overall"]["trajectories"] == 3 and [r["name"] for r in two["trajectories"]] == [
    "traj_0000",
    "traj_0001",
    "traj_0002",
  ]
  assert _without(two) == _without(one)  # bitwise: the same program and inputs for every trajectory
  with h5py.File(tmp_path / "one" / "estimates.h5") as a, h5py.File(tmp_path / "two" / "estimates.h5") as b:
    assert sorted(a["trajectories"]) == sorted(b["trajectories"])
    for name in a["trajectories"]:
      ga, gb = a["trajectories"][name], b["trajectories"][name]
      for k in ("time", "base_pos", "base_vel", "base_quat", "foot_pos", "var/base_vel", "nis"):
        np.testing.assert_array_equal(gb[k][()], ga[k][()], err_msg=f"{name}/{k}")
  assert not [p for p in os.listdir(tmp_path / "two") if p.startswith(".tmp")]


@needs_data
def test_two_processes_tune_to_the_one_process_parameters(tmp_path):
  # 4 trajectories, 1 held out: training 2 + 1 over the processes, held-out 1 + 0 (an empty shard)
  args = [DATA, "--steps", "3", "--max-steps", "300"]
  one = tune.tune(tune.TuneConfig(data=DATA, steps=3, max_steps=300, out=str(tmp_path / "one")))
  res = _launch("estimator.tune", [*args, "--out", str(tmp_path / "two")])
  assert [r for r, _ in res] == [0, 0], res[0][1][-3000:] + res[1][1][-3000:]
  two = json.load(open(tmp_path / "two" / "tune.json"))
  assert two["train"] == one["train"] and two["test"] == one["test"] and two["processes"] == 2
  np.testing.assert_allclose(two["loss_history"], one["loss_history"], rtol=1e-6)
  for k, v in one["tuned"].items():
    if isinstance(v, float):
      np.testing.assert_allclose(two["tuned"][k], v, rtol=1e-6, err_msg=k)
  p1 = json.load(open(tmp_path / "one" / "tuned_params.json"))
  p2 = json.load(open(tmp_path / "two" / "tuned_params.json"))
  assert p1.keys() == p2.keys()
  for name, r in one["comparison"].items():
    for split in ("train", "test"):
      np.testing.assert_allclose(
        two["comparison"][name][split]["vel_rmse_mps"]["norm"], r[split]["vel_rmse_mps"]["norm"], rtol=1e-6
      )


@needs_data
def test_a_process_that_cannot_reach_the_coordinator_fails_in_bounded_time_naming_it(tmp_path):
  port = _free_port()  # nobody listens: process 1 alone, process 0 never started
  t0 = time.monotonic()
  r = subprocess.run(
    [sys.executable, "-m", "estimator.replay", DATA, "--out", str(tmp_path)]
    + ["--coordinator-address", f"127.0.0.1:{port}", "--num-processes", "2", "--process-id", "1"]
    + ["--coordinator-timeout-s", "2"],
    cwd=ROOT,
    env=_env(),
    capture_output=True,
    text=True,
    timeout=120,
  )
  wall = time.monotonic() - t0
  assert r.returncode == 2, r.stderr[-3000:]
  assert f"127.0.0.1:{port}" in r.stderr and "within 2 s" in r.stderr, r.stderr[-3000:]
  assert wall < 60, wall  # interpreter and imports plus the 2 s wait, not JAX's 300 s default


@needs_data
def test_more_processes_than_trajectories_is_refused_before_waiting_for_the_others(tmp_path):
  port = _free_port()  # nobody listens: the refusal comes first
  cases = (
    ("estimator.replay", ["--names", "traj_0001"], "1 trajectories cannot be split over 2 processes"),
    ("estimator.tune", ["--test-fraction", "0.75"], "1 training trajectories cannot be split over 2 processes"),
  )
  procs = [
    subprocess.Popen(
      [sys.executable, "-m", module, DATA, *args, "--out", str(tmp_path)]
      + ["--coordinator-address", f"127.0.0.1:{port}", "--num-processes", "2", "--process-id", "1"],
      cwd=ROOT,
      env=_env(),
      stdout=subprocess.PIPE,
      stderr=subprocess.PIPE,
      text=True,
    )
    for module, args, _ in cases
  ]
  for p, (_, _, want) in zip(procs, cases):
    _, err = p.communicate(timeout=120)
    assert p.returncode == 2 and want in err and "coordinator" not in err, err[-3000:]


def test_shards_are_contiguous_cover_everything_once_and_differ_by_at_most_one():
  for n in (0, 1, 2, 3, 7, 1024, 1025):
    for count in (1, 2, 3, 8):
      parts = [dist.shard(n, i, count) for i in range(count)]
      assert [p.start for p in parts] == [0] + [p.stop for p in parts[:-1]] and parts[-1].stop == n
      sizes = [p.size for p in parts]
      assert max(sizes) - min(sizes) <= 1 and sizes == sorted(sizes, reverse=True)
      assert dist.rounds(n, 4, count) == -(-max(sizes) // 4)
  assert dist.shard(3, 1, 2).take(["a", "b", "c"]) == ["c"]
  with pytest.raises(ValueError, match="index=2, count=2"):
    dist.shard(3, 2, 2)


class _Cfg:
  def __init__(self, **kw):
    self.__dict__.update(dict.fromkeys(dist.LAUNCH_FIELDS), **kw)


def test_launch_settings_come_from_flags_then_environment_then_slurm():
  assert dist.resolve(_Cfg(), env={}) is None  # nothing set: one process
  assert dist.resolve(_Cfg(num_processes=1), env={}) is None
  env = {dist.ENV_ADDRESS: "10.0.0.1:1234", dist.ENV_COUNT: "4", dist.ENV_ID: "3"}
  assert dist.resolve(_Cfg(), env=env) == dist.Settings("10.0.0.1:1234", 4, 3, dist.DEFAULT_TIMEOUT_S)
  s = dist.resolve(_Cfg(process_id=1, coordinator_timeout_s=5), env=env)
  assert (s.coordinator_address, s.num_processes, s.process_id, s.timeout_s) == ("10.0.0.1:1234", 4, 1, 5)
  slurm = {"SLURM_JOB_ID": "7", "SLURM_STEP_NODELIST": "n[01-02]", "SLURM_NTASKS": "2", "SLURM_PROCID": "1"}
  assert dist.resolve(_Cfg(), env={**slurm, "SLURM_LOCALID": "0"}).multi  # JAX's SLURM detection fills in
  assert dist.resolve(_Cfg(), env={**slurm, "SLURM_LOCALID": "0", "SLURM_NTASKS": "1"}) is None
  with pytest.raises(ValueError, match="--process-id not given"):
    dist.resolve(_Cfg(coordinator_address="h:1", num_processes=2), env={})
  with pytest.raises(ValueError, match=r"JAX_NUM_PROCESSES='two': expected an integer"):
    dist.resolve(_Cfg(), env={dist.ENV_COUNT: "two"})
  with pytest.raises(ValueError, match="--coordinator-address='host': expected HOST:PORT"):
    dist.resolve(_Cfg(coordinator_address="host", num_processes=2, process_id=0), env={})
  with pytest.raises(ValueError, match=r"JAX_PROCESS_ID 2: expected 0 to 1"):
    dist.resolve(_Cfg(), env={**env, dist.ENV_COUNT: "2", dist.ENV_ID: "2"})


def test_one_process_collectives_are_the_identity():
  x = {"a": np.arange(3, dtype=np.float32), "b": np.array(2.5)}
  s = dist.all_sum(x)
  assert s["a"].dtype == np.float32 and np.array_equal(s["a"], x["a"]) and float(s["b"]) == 2.5
  assert dist.allgather_object({"k": [1.0, float("nan")]})[0]["k"][0] == 1.0
  assert dist.process_count() == 1 and dist.is_writer()
  dist.raise_if_any(None)
  with pytest.raises(KeyError):
    dist.raise_if_any(KeyError("mine"))
