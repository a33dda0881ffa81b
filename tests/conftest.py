import os

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")

import jax

# Many tests build equal envs and jit the same step; a run-local persistent
# cache lets the second compile of an identical program be a cache hit.
_cache = os.path.join(os.environ.get("TMPDIR", "/tmp"), "mjx_envs_test_jax_cache")
jax.config.update("jax_compilation_cache_dir", _cache)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
# The CLI tests' subprocesses (`python -m train.ppo ...`) share it through the
# environment (jax reads JAX_<OPTION> at import).
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", _cache)
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1.0")
