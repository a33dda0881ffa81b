"""Several processes on JAX's own multi-process runtime: the launch settings, the shard of this
process, and exact sums across processes.

    from toolkit import distributed
    distributed.initialize(distributed.resolve(cfg))  # before any other JAX call; once
    part = distributed.shard(len(names))             # this process's contiguous range
    total = distributed.all_sum(np.array([loss]))     # the same value on every process
    if distributed.is_writer(): ...                   # process 0 writes the outputs

**Settings** (:func:`resolve`), first found wins, field by field: the entry point's flags
(``--coordinator-address HOST:PORT``, ``--num-processes N``, ``--process-id I``), then the
environment (``JAX_COORDINATOR_ADDRESS`` — the variable ``jax.distributed.initialize`` itself
reads —, ``JAX_NUM_PROCESSES``, ``JAX_PROCESS_ID``), then a SLURM step of more than one task
(``SLURM_NTASKS`` > 1 with the variables JAX's own ``SlurmCluster`` detection needs: JAX then
takes the count, the id, the coordinator — the step's first node, port from the job id or
``JAX_COORDINATOR_PORT`` — and one GPU per task from ``SLURM_LOCALID``). Nothing set, or one
process: no runtime is started and every helper here works as the one process it is.

**Bounded start.** ``jax.distributed.initialize`` waits 300 s by default for every process to
reach the coordinator, and when the wait runs out it ends the process with a fatal error from C++
(no Python exception). Here ``timeout_s`` (default :data:`DEFAULT_TIMEOUT_S`) bounds that wait
and the shutdown barrier; a process other than 0 first waits, at most ``timeout_s``, for the
coordinator's port to accept a connection, and if it never does raises :class:`DistributedError`
naming the address, the process and the count. Each process prints one line with the address
before JAX's wait, so that JAX's own fatal error (peers missing) is read beside it.

**Shards** (:func:`shard`): contiguous ranges whose sizes differ by at most one (the first
``n % count`` processes take one more), in the one-process order, so that gathering the parts in
process order gives back the one-process list. A process may get an empty range (fewer items
than processes); every collective here is called by every process whether it has anything to
add or not, so callers loop over the same number of rounds everywhere (:func:`rounds`) and send
empty payloads where they have run out: the padding that keeps the collectives in step.

**Sums** (:func:`all_sum`, :func:`all_mean`, :func:`allgather_bytes`): the values travel pickled,
as raw bytes, through ``jax.experimental.multihost_utils.process_allgather`` (on CPU over JAX's
gloo collectives), so float64 arrays cross unchanged even without ``jax_enable_x64``, and the sum
is taken on the host in process order in float64 (:func:`sum_in_order`): every process gets the
same bits. Written here
rather than with a ``psum`` over a global mesh because the callers' data are NumPy on the host,
of sizes that differ by process, and JSON rows (metrics); ``process_allgather`` needs equal
shapes, which :func:`allgather_bytes` provides by padding to a power-of-two length (few
compiles).
"""

from __future__ import annotations

import dataclasses
import os
import pickle
import re
import socket
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

DEFAULT_TIMEOUT_S = 120
ENV_ADDRESS = "JAX_COORDINATOR_ADDRESS"
ENV_COUNT = "JAX_NUM_PROCESSES"
ENV_ID = "JAX_PROCESS_ID"
_SLURM_VARS = ("SLURM_JOB_ID", "SLURM_STEP_NODELIST", "SLURM_NTASKS", "SLURM_PROCID", "SLURM_LOCALID")


class DistributedError(RuntimeError):
  """The multi-process runtime could not start, or a peer process failed; says which and where."""


def _f(default, help_, shown=None):
  return dataclasses.field(default=default, metadata={"help": help_, "shown": shown})


@dataclasses.dataclass(frozen=True, kw_only=True)
class LaunchConfig:
  """The launch fields every multi-process entry point inherits (one help text each)."""

  coordinator_address: str | None = _f(
    None,
    "HOST:PORT of process 0's coordinator for a multi-process run (JAX's multi-process runtime)",
    f"${ENV_ADDRESS}, else SLURM's, else one process",
  )
  num_processes: int | None = _f(None, "processes in the run, all started alike", f"${ENV_COUNT}, else SLURM's, else 1")
  process_id: int | None = _f(
    None, "this process's index, 0 to num_processes - 1 (0 writes)", f"${ENV_ID}, else SLURM's"
  )
  coordinator_timeout_s: int = _f(
    DEFAULT_TIMEOUT_S, "seconds a process waits for all processes to reach the coordinator before it fails"
  )


LAUNCH_FIELDS = tuple(f.name for f in dataclasses.fields(LaunchConfig))


@dataclasses.dataclass(frozen=True)
class Settings:
  """Resolved launch settings; ``None`` fields are left to JAX's cluster detection (SLURM)."""

  coordinator_address: str | None
  num_processes: int | None
  process_id: int | None
  timeout_s: int = DEFAULT_TIMEOUT_S
  source: str = "flags/environment"

  @property
  def multi(self) -> bool:
    return self.num_processes is None or self.num_processes > 1


def _env_int(env: Mapping[str, str], name: str) -> int | None:
  v = env.get(name)
  if v is None or not v.strip():
    return None
  try:
    return int(v)
  except ValueError:
    raise ValueError(f"{name}={v!r}: expected an integer") from None


def _check_address(address: str, where: str) -> str:
  m = re.fullmatch(r"(\[[0-9a-fA-F:]+\]|[^:\s]+):(\d{1,5})", address.strip())
  if not m or not 0 < int(m.group(2)) < 65536:
    raise ValueError(f"{where}={address!r}: expected HOST:PORT (e.g. 10.0.0.1:1234, port 1-65535)")
  return address.strip()


def resolve(cfg: Any = None, env: Mapping[str, str] | None = None) -> Settings | None:
  """The launch settings from ``cfg``'s :class:`LaunchConfig` fields (any object with those
  attributes, or None), then ``env`` (default ``os.environ``), then a multi-task SLURM step.
  None: one process. Raises ValueError naming the flag or variable that is malformed."""
  env = os.environ if env is None else env
  get = lambda name: getattr(cfg, name, None) if cfg is not None else None
  timeout = get("coordinator_timeout_s")
  timeout = DEFAULT_TIMEOUT_S if timeout is None else int(timeout)
  if timeout < 1:
    raise ValueError(f"--coordinator-timeout-s {timeout}: expected at least 1 second")
  address, count, pid = get("coordinator_address"), get("num_processes"), get("process_id")
  fl = {"address": "--coordinator-address", "count": "--num-processes", "id": "--process-id"}
  if address is None and env.get(ENV_ADDRESS, "").strip():
    address, fl["address"] = env[ENV_ADDRESS], ENV_ADDRESS
  if count is None and (c := _env_int(env, ENV_COUNT)) is not None:
    count, fl["count"] = c, ENV_COUNT
  if pid is None and (p := _env_int(env, ENV_ID)) is not None:
    pid, fl["id"] = p, ENV_ID
  slurm = all(v in env for v in _SLURM_VARS) and (_env_int(env, "SLURM_NTASKS") or 1) > 1
  if address is None and count is None and pid is None:
    if not slurm:
      return None
    return Settings(None, None, None, timeout, source="SLURM (JAX's cluster detection)")
  if count is not None and count < 1:
    raise ValueError(f"{fl['count']} {count}: expected a positive number of processes")
  if count == 1 and pid in (None, 0):
    return None
  if address is not None:
    address = _check_address(address, fl["address"])
  if not slurm:
    missing = [fl[k] for k, v in (("address", address), ("count", count), ("id", pid)) if v is None]
    if missing:
      raise ValueError(
        f"multi-process run: {', '.join(missing)} not given (set --coordinator-address, --num-processes and "
        f"--process-id, or {ENV_ADDRESS}, {ENV_COUNT} and {ENV_ID}, or run under a SLURM step)"
      )
  if pid is not None and count is not None and not 0 <= pid < count:
    raise ValueError(f"{fl['id']} {pid}: expected 0 to {count - 1} ({fl['count']} {count})")
  return Settings(address, count, pid, timeout, source="flags/environment" + (" + SLURM" if slurm else ""))


_ACTIVE: Settings | None = None


def initialize(settings: Settings | None) -> None:
  """Start JAX's multi-process runtime once (nothing for one process). Must run before any other
  JAX computation in the process. A second call with the same settings does nothing."""
  global _ACTIVE
  if settings is None or not settings.multi:
    return
  import jax

  if _ACTIVE is not None:
    if _ACTIVE != settings:
      raise DistributedError(f"already initialised as {_ACTIVE}; cannot start again as {settings}")
    return
  if jax.distributed.is_initialized():  # started by the caller's own jax.distributed.initialize
    return
  where = settings.coordinator_address or "the SLURM step's first node"
  who = f"process {settings.process_id if settings.process_id is not None else '?'} of {settings.num_processes or '?'}"
  t0 = time.monotonic()
  if settings.coordinator_address and settings.process_id != 0:
    _wait_for(settings.coordinator_address, settings.timeout_s, who, settings.source)
  # JAX ends the process (a C++ fatal error, not an exception) when the peers do not all register
  # in time: this line names the address and the wait above that message.
  print(f"{who}: coordinator {where}, waiting up to {settings.timeout_s} s for every process", file=sys.stderr)
  try:
    jax.distributed.initialize(
      coordinator_address=settings.coordinator_address,
      num_processes=settings.num_processes,
      process_id=settings.process_id,
      initialization_timeout=max(1, settings.timeout_s - int(time.monotonic() - t0)),
      shutdown_timeout_seconds=settings.timeout_s,
    )
  except Exception as e:  # jaxlib's runtime errors are not all RuntimeError subclasses
    if "must be called before" in str(e):
      raise DistributedError(
        f"{who}: the multi-process runtime must start before any JAX computation in this process ({e})"
      ) from None
    raise DistributedError(
      f"{who}: could not reach the coordinator at {where} within {settings.timeout_s} s "
      f"(waited {time.monotonic() - t0:.0f} s; {settings.source}): {type(e).__name__}: {str(e).splitlines()[0][:300]}"
    ) from None
  _ACTIVE = settings


def _wait_for(address: str, timeout_s: float, who: str, source: str) -> None:
  """Until ``address`` accepts a TCP connection, at most ``timeout_s``; else DistributedError.

  JAX's own wait for an unreachable coordinator ends in a fatal error that kills the process
  without a Python exception, so a process other than 0 first checks that the port answers."""
  host, port = address.rsplit(":", 1)
  host = host.strip("[]")
  deadline = time.monotonic() + timeout_s
  last = None
  while True:
    try:
      with socket.create_connection((host, int(port)), timeout=min(1.0, max(0.05, deadline - time.monotonic()))):
        return
    except OSError as e:
      last = e
    if time.monotonic() >= deadline:
      raise DistributedError(
        f"{who}: could not reach the coordinator at {address} within {timeout_s:g} s ({source}; last error: "
        f"{last}); is process 0 running, and is the address one this host can reach?"
      )
    time.sleep(min(0.2, max(0.0, deadline - time.monotonic())))


def _running() -> bool:
  """Whether the multi-process runtime has started (asked without starting JAX's backend, which
  ``jax.process_count()`` would, too early for a later :func:`initialize`)."""
  import jax

  return _ACTIVE is not None or jax.distributed.is_initialized()


def process_count() -> int:
  """Processes in the run (1 without the multi-process runtime)."""
  import jax

  return jax.process_count() if _running() else 1


def process_index() -> int:
  """This process's index (0 without the multi-process runtime)."""
  import jax

  return jax.process_index() if _running() else 0


def is_writer() -> bool:
  """Whether this process writes the run's outputs (process 0)."""
  return process_index() == 0


@dataclasses.dataclass(frozen=True)
class Shard:
  """Items ``start:stop`` of ``n`` belong to process ``index`` of ``count``."""

  start: int
  stop: int
  n: int
  index: int
  count: int

  @property
  def size(self) -> int:
    return self.stop - self.start

  def take(self, items: Sequence) -> list:
    if len(items) != self.n:
      raise ValueError(f"shard of {self.n} items applied to {len(items)}")
    return list(items[self.start : self.stop])


def shard(n: int, index: int | None = None, count: int | None = None) -> Shard:
  """This process's contiguous part of ``n`` items: sizes differ by at most one, the first
  ``n % count`` processes take the larger; may be empty when ``n < count``."""
  index = process_index() if index is None else index
  count = process_count() if count is None else count
  if n < 0 or count < 1 or not 0 <= index < count:
    raise ValueError(f"shard(n={n}, index={index}, count={count}): expected n >= 0 and 0 <= index < count")
  q, r = divmod(n, count)
  start = index * q + min(index, r)
  return Shard(start, start + q + (index < r), n, index, count)


def rounds(n: int, per_round: int, count: int | None = None) -> int:
  """How many rounds of ``per_round`` items the largest shard of ``n`` needs (the same on every
  process: each loops that many times, so the collectives stay in step)."""
  count = process_count() if count is None else count
  largest = -(-n // count)
  return -(-largest // per_round) if largest else 0


def allgather_bytes(payload: bytes) -> list[bytes]:
  """Every process's ``payload``, in process order, on every process (any lengths)."""
  if process_count() == 1:
    return [bytes(payload)]
  from jax.experimental import multihost_utils

  if len(payload) >= 2**31:
    raise DistributedError(f"allgather_bytes: {len(payload)} bytes from process {process_index()}; 2 GiB at most")
  lengths = multihost_utils.process_allgather(np.array([len(payload)], np.int32)).reshape(-1)
  longest = int(lengths.max())
  if longest == 0:
    return [b""] * len(lengths)
  size = 1 << max(10, (longest - 1).bit_length())  # power-of-two buckets: one compile per size class
  buf = np.zeros(size, np.uint8)
  buf[: len(payload)] = np.frombuffer(payload, np.uint8)
  out = multihost_utils.process_allgather(buf)
  return [out[i, : int(k)].tobytes() for i, k in enumerate(lengths)]


def allgather_object(obj: Any) -> list:
  """Every process's ``obj`` (pickled: only among the processes of one run), in process order."""
  return [pickle.loads(b) for b in allgather_bytes(pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL))]


def sum_in_order(parts: Sequence):
  """The sum of equal-structured pytrees of arrays (one per process, in process order),
  accumulated in float64 (integers in int64) in that order, each leaf back in its dtype."""
  import jax

  leaves0, tree = jax.tree_util.tree_flatten(parts[0])
  flat = []
  for i, p in enumerate(parts):
    leaves, t = jax.tree_util.tree_flatten(p)
    shapes = [np.shape(a) for a in leaves]
    if t != tree or shapes != [np.shape(a) for a in leaves0]:
      raise DistributedError(f"sum over processes: process {i} sent {t} {shapes}, process 0 {tree}")
    flat.append([np.asarray(a) for a in leaves])
  out = []
  for k, a0 in enumerate(leaves0):
    dt = np.asarray(a0).dtype
    acc = np.zeros(np.shape(a0), np.float64 if dt.kind == "f" else np.int64 if dt.kind in "iub" else dt)
    for leaves in flat:
      acc = acc + leaves[k]
    out.append(acc.astype(dt))
  return jax.tree_util.tree_unflatten(tree, out)


def all_sum(x):
  """The sum over processes of an array (or a pytree of arrays), accumulated in float64 in process
  order and returned in each leaf's dtype: the same bits on every process."""
  import jax

  x = jax.tree_util.tree_map(lambda a: np.asarray(a, order="C"), x)
  return x if process_count() == 1 else sum_in_order(allgather_object(x))


def all_max(x: float) -> float:
  """The largest of every process's ``x``."""
  return max(allgather_object(float(x)))


def all_mean(x, weight: float = 1.0):
  """The ``weight``-weighted mean over processes (default: plain mean) of an array or pytree."""
  import jax

  total_w = float(all_sum(np.array(float(weight))))
  s = all_sum(jax.tree_util.tree_map(lambda a: np.asarray(a, np.float64) * weight, x))
  return jax.tree_util.tree_map(lambda a, ref: (a / total_w).astype(np.asarray(ref).dtype), s, x)


def gather_checked(compute: Callable[[], Any]) -> list:
  """Collective: ``compute()`` here, and every process's result in process order; if it raised on
  any process, every process raises as in :func:`raise_if_any`. One process: ``[compute()]``."""
  if process_count() == 1:
    return [compute()]
  err, value = None, None
  try:
    value = compute()
  except Exception as e:
    err = e
  parts = allgather_object((None if err is None else f"{type(err).__name__}: {err}", value))
  _raise_first(err, [m for m, _ in parts])
  return [v for _, v in parts]


def _raise_first(error: BaseException | None, msgs: list) -> None:
  if error is not None:
    raise error
  failed = [(i, m) for i, m in enumerate(msgs) if m is not None]
  if failed:
    i, m = failed[0]
    raise DistributedError(f"process {i} of {len(msgs)} failed: {m}")


def raise_if_any(error: BaseException | None) -> None:
  """Collective: every process calls it; if any passed an error, every process raises (its own
  error where it has one, else :class:`DistributedError` naming the process that failed), so that
  no process waits on a peer that has stopped."""
  if process_count() == 1:
    if error is not None:
      raise error
    return
  _raise_first(error, allgather_object(None if error is None else f"{type(error).__name__}: {error}"))


def barrier(name: str, timeout_s: float) -> None:
  """Every process waits here until all have arrived, at most ``timeout_s`` (one process: returns).

  The coordination service's barrier, not a device collective: a collective's first call waits only
  30 s for its peers (gloo's context set-up), too short for a process that waits while process 0
  evaluates and writes. ``name`` must be unique per barrier of a run. JAX offers this barrier only on
  its runtime client (``jax._src.distributed``), which its own multi-process tests use.
  """
  if process_count() <= 1:
    return
  from jax._src import distributed as jax_distributed

  jax_distributed.global_state.client.wait_at_barrier(name, int(timeout_s * 1000))
