"""The batch shards over jax.devices() with results identical to one device."""

import os
import subprocess
import sys
import textwrap

_SCRIPT = textwrap.dedent("""
    import jax, numpy as np
    assert len(jax.devices()) == 2, jax.devices()
    from estimator import filter as F, numpy_ref as nr
    b = nr.synthetic_batch(3, 1.0, seed=9, noise=nr.DEFAULT_NOISE, lengths=[1000, 700, 900])
    p = F.cheetah_defaults()
    one = F.run_filter(p, b, shard=False)
    two = F.run_filter(p, b, shard=True)
    assert len(two.x.sharding.device_set) == 2 or two.x.shape[0] == 3
    for a, c in zip(one, two):
      if a is not None:
        np.testing.assert_array_equal(np.asarray(a), np.asarray(c))
    print("OK", two.x.shape)
    # the invariant EKF: one scan, groups of trajectories one after another, two devices
    from estimator import inekf as IE
    b5 = nr.synthetic_batch(5, 0.5, seed=9, noise=nr.DEFAULT_NOISE, lengths=[500, 300, 400, 500, 250])
    q = IE.default_params(roll_radius_m=0.02)
    ref = IE.run_filter(q, b5, shard=False, return_cov=True)  # B = 5 <= GROUP: one scan
    IE.GROUP = 2
    grouped = IE.run_filter(q, b5, shard=False, return_cov=True)  # 3 groups of 2 (one padded)
    sharded = IE.run_filter(q, b5, shard=True, return_cov=True)  # 2 devices x 2 groups of 2
    for a, g, s in zip(ref, grouped, sharded):
      np.testing.assert_allclose(np.asarray(g), np.asarray(a), rtol=1e-5, atol=1e-6)
      np.testing.assert_allclose(np.asarray(s), np.asarray(a), rtol=1e-5, atol=1e-6)
    print("OK inekf", sharded.x.shape)
""")


def test_two_host_devices_give_the_one_device_result():
  env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
  r = subprocess.run(
    [sys.executable, "-c", _SCRIPT],
    env=env,
    capture_output=True,
    text=True,
    timeout=300,
    cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
  )
  assert r.returncode == 0, r.stderr[-3000:]
  assert "OK (3, 1000, 12)" in r.stdout
  assert "OK inekf (5, 500, 12)" in r.stdout
