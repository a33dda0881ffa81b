"""What every package of this project shares, at the bottom of the layers: imports nothing of ours.

- :mod:`toolkit.cli` — a frozen dataclass config parsed into a CLI whose ``--help`` is its documentation.
- :mod:`toolkit.io` — atomic writes (temp path + rename), JSON lines, checkpoints.
- :mod:`toolkit.video` — offscreen MuJoCo rendering to MP4.
- :mod:`toolkit.rotations` — quaternion helpers (wxyz, world←body, Hamilton): jnp and float64 NumPy twins.
- :mod:`toolkit.dataset` — the legged-robot log schema (HDF5) and its writer, shared by recorders and loaders.
- :mod:`toolkit.gl` — the one choice of offscreen OpenGL backend (made when this package is imported).
- :mod:`toolkit.compile_cache` — the one choice of JAX's persistent compilation cache (on by default, made
  when this package is imported; ``MJX_COMPILE_CACHE=off`` turns it off).
- :mod:`toolkit.distributed` — several processes on JAX's multi-process runtime: launch settings, a bounded
  start, contiguous shards, exact all-process sums (nothing starts unless asked).
"""

from toolkit import compile_cache as _compile_cache
from toolkit import gl as _gl

_gl.choose_offscreen_backend()
_compile_cache.enable()
