"""Training entry points: ``python -m train.ppo``, ``train.sac``, ``train.evaluate``.

Importing this package picks an offscreen GL backend for MuJoCo's renderer
before anything imports ``mujoco`` (:mod:`toolkit.gl`).
"""

import warnings

import toolkit  # noqa: F401  (chooses the offscreen GL backend before mujoco is imported)

# imageio-ffmpeg starts ffmpeg with a fork/exec; JAX's warning about forking
# a multithreaded process does not apply to an exec'd child.
warnings.filterwarnings("ignore", message=r".*os\.fork\(\) was called.*")
warnings.filterwarnings("ignore", message=r".*JAXopt is no longer maintained.*")
# brax 0.14.2 calls jax.device_put_replicated (deprecated in jax 0.9, removed
# in 0.10; the stack is pinned for that reason).
warnings.filterwarnings("ignore", message=r".*device_put_replicated is deprecated.*")
