import os

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")

import jax  # noqa: E402

# Many tests build equal envs and jit the same step; a run-local persistent
# cache lets the second compile of an identical program be a cache hit.
_cache = os.path.join(os.environ.get("TMPDIR", "/tmp"), "mjx_envs_test_jax_cache")
jax.config.update("jax_compilation_cache_dir", _cache)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
