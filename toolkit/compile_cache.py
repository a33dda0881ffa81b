"""The one choice of JAX's persistent compilation cache: on by default, under the user's cache folder.

Our programs are compile-bound on a laptop: a tiny training run spends more time in XLA than in
training. With the persistent cache, a second run of the same shapes (another seed, a resumed run,
an evaluation of another checkpoint) loads its executables from disk instead of compiling them.

Where it lives, first match wins:

- ``MJX_COMPILE_CACHE=off`` (or ``0``/``false``/``no``): no persistent cache;
- a cache folder already chosen for JAX (``JAX_COMPILATION_CACHE_DIR`` or
  ``jax.config.update("jax_compilation_cache_dir", ...)`` before importing our packages): kept;
- ``MJX_COMPILE_CACHE=PATH``: that folder;
- else ``$XDG_CACHE_HOME/mjx-pipeline/jax`` (``~/.cache/mjx-pipeline/jax``).

Every program is stored, however short its compile (JAX's ``jax_persistent_cache_min_compile_time_secs``
set to 0 unless set otherwise; JAX's default of 1 s leaves the many small programs of a training
run, 83 of PPO's 90, to be compiled again by every process); the folder is capped at 2 GiB, least
recently used first (``jax_compilation_cache_max_size``, unless set). What no persistent cache
saves is the tracing and lowering to MLIR that every process repeats (``bench/compile_time.py``).
"""

from __future__ import annotations

import os

_OFF = {"off", "0", "false", "no"}
MAX_BYTES = 2 * 1024**3
_JAX_MIN_COMPILE_S = 1.0  # JAX's default jax_persistent_cache_min_compile_time_secs


def default_dir() -> str:
  base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
  return os.path.join(base, "mjx-pipeline", "jax")


def enable() -> str | None:
  """Turn the persistent cache on as described above; return its folder (None when off)."""
  import jax

  choice = os.environ.get("MJX_COMPILE_CACHE", "").strip()
  if choice.lower() in _OFF:
    return None
  current = jax.config.jax_compilation_cache_dir
  if current:
    return current
  path = choice or default_dir()
  jax.config.update("jax_compilation_cache_dir", path)
  if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in os.environ and (
    jax.config.jax_persistent_cache_min_compile_time_secs == _JAX_MIN_COMPILE_S
  ):
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
  if jax.config.jax_compilation_cache_max_size in (None, -1) and "JAX_COMPILATION_CACHE_MAX_SIZE" not in os.environ:
    import importlib.util

    # JAX evicts under a file lock; without the package it cannot read a capped cache at all.
    if importlib.util.find_spec("filelock") is not None:
      jax.config.update("jax_compilation_cache_max_size", MAX_BYTES)
  return path
