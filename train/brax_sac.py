"""Brax's SAC trainer (``brax.training.agents.sac.train.train``, brax 0.14.2) on one process or on
JAX's multi-process runtime: what differs from upstream, and why.

**One process**: :func:`train` is upstream's ``train``, called unchanged, except for a restore.

**A restore** (``restore_checkpoint_path``, ``train.sac --resume``). Upstream puts the loaded
normaliser and policy parameters, unreplicated, into its device-replicated training state
(``sac/train.py`` lines 494-499), so its step-0 evaluation fails on them (``_unpmap``:
``'numpy.ndarray' object has no attribute 'addressable_shards'``), on one process as on several.
Here, during the call, upstream's module sees a ``checkpoint`` whose ``load`` replicates them over
the devices it pmaps over.

**Several processes.** Upstream is written for several processes (each steps
``num_envs / processes`` envs into its own replay buffer of ``max_replay_size / devices``
transitions, the gradients and the observation statistics are averaged over every device of
every process, process 0 evaluates and checkpoints), and two of its steps hang there (measured
with 2 CPU processes, gloo collectives, jax 0.9.2; ``py-spy dump`` of each process):

1. **Its checkpoint.** After each training epoch, process 0 alone calls
   ``brax.training.agents.sac.checkpoint.save`` (``sac/train.py`` line 591), which saves with
   orbax's ``PyTreeCheckpointer``; orbax's save takes every process through
   ``sync_global_processes`` (a ``process_allgather``, ``orbax/checkpoint/checkpointer.py``
   line 260). Process 0 waits there for the others forever, and the others wait forever in the
   next training epoch's gradient all-reduce for process 0 (their Python stack: ``jnp.mean`` of the
   epoch's metrics, ``sac/train.py`` line 464, waiting for the epoch's result). Here that
   ``checkpoint``'s ``save`` writes the same checkpoint (the orbax pytree and
   ``sac_network_config.json`` in ``<dir>/<step>``) with this process's own orbax checkpointer
   (:func:`toolkit.io.process_checkpointer`: no other process takes part).
2. **The first collective's 30 s.** Before the replay prefill, process 0 runs the step-0
   evaluation (compiling Brax's evaluator) while the others enter the prefill's all-reduce. On
   CPU, the first collective across the processes sets up gloo's context and waits at most 30 s
   for its peers (``Gloo context initialization failed: DEADLINE_EXCEEDED: GetKeyValue() timed
   out``); an evaluation compile slower than that ends the run. Once the context is set up, a
   collective waits for its peers without that bound (measured: 200 s). Here every process first
   meets at the coordination service's barrier and then takes part in one all-reduce over the
   devices upstream's ``pmap`` uses, so the context is set up before process 0 evaluates.

Nothing else changes: the same programs, keys, env and replay shards, metrics (``training/...``
are process 0's local devices' means, as upstream) and step counts (every process's env steps
counted once).
"""

from __future__ import annotations

import contextlib
import types
from typing import Any

from toolkit import distributed as dist
from toolkit import io as run_io

# How long a process waits at the barrier before the first collective for the others to arrive.
START_WAIT_S = 600


def train(**kwargs) -> tuple[Any, Any, Any]:
  """``brax.training.agents.sac.train.train(**kwargs)``, with the changes of this module's docstring:
  on several processes, and when it restores a checkpoint. Returns upstream's
  ``(make_policy, params, metrics)``."""
  import jax
  from brax.training.agents.sac import train as sac_train

  several = jax.process_count() > 1
  if not several and kwargs.get("restore_checkpoint_path") is None:
    return sac_train.train(**kwargs)
  devices = jax.local_devices()[: kwargs.get("max_devices_per_host") or jax.local_device_count()]
  if several:
    _set_up_collectives(devices)
  with _checkpoint_for(sac_train, devices, several):
    return sac_train.train(**kwargs)


def _set_up_collectives(devices) -> None:
  """Every process arrives, then one all-reduce over the devices upstream pmaps over (``devices`` of
  every process), which sets up gloo's context."""
  import jax
  import numpy as np

  dist.barrier("train.brax_sac.collectives", START_WAIT_S)
  ones = jax.device_put_replicated(np.ones((), np.int32), devices)
  total = int(jax.device_get(jax.pmap(lambda x: jax.lax.psum(x, "i"), "i")(ones))[0])
  expected = len(devices) * jax.process_count()
  if total != expected:
    raise RuntimeError(f"all-reduce over the processes' devices gave {total}, expected {expected}")


@contextlib.contextmanager
def _checkpoint_for(sac_train, devices, several: bool):
  """For the call, upstream's SAC module sees a ``checkpoint`` whose ``load`` replicates the
  restored parameters over ``devices`` and, on several processes, whose ``save`` is :func:`save`."""
  import jax

  upstream = sac_train.checkpoint

  def load(path):
    return jax.device_put_replicated(upstream.load(path), devices)

  sac_train.checkpoint = types.SimpleNamespace(
    save=save if several else upstream.save, load=load, network_config=upstream.network_config
  )
  try:
    yield
  finally:
    sac_train.checkpoint = upstream


def save(path, step: int, params, config) -> None:
  """``brax.training.agents.sac.checkpoint.save`` with this process's own orbax checkpointer: the
  params (as NumPy, what orbax takes from one process of several) and ``sac_network_config.json``
  in ``<path>/<step:012d>``."""
  import os

  from brax.training import checkpoint as brax_checkpoint
  from brax.training.agents.sac import checkpoint as sac_checkpoint
  from ml_collections import config_dict

  ckpt = os.path.join(os.path.abspath(str(path)), f"{int(step):012d}")
  os.makedirs(os.path.dirname(ckpt), exist_ok=True)
  run_io.process_checkpointer().save(ckpt, run_io.host_tree(params), force=True)
  # upstream's config file, as brax.training.checkpoint.save writes it (functions by their names)
  d = config.to_dict()
  kw = d["network_factory_kwargs"]
  for k in ("activation", *brax_checkpoint._KERNEL_INIT_FN_KEYWORDS):
    if callable(kw.get(k)):
      kw[k] = kw[k].__name__
  d = brax_checkpoint._np_jp_to_python_types(d)
  with open(os.path.join(ckpt, sac_checkpoint._CONFIG_FNAME), "w") as f:
    f.write(config_dict.ConfigDict(d).to_json_best_effort())
