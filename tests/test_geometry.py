"""mjx_envs.geometry: every physical fact of the cart-poles against MuJoCo itself (float64) or by hand."""

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_envs import assets
from mjx_envs import geometry as geo

MODELS = sorted(assets.MODELS)


def _native(model):
  m = mujoco.MjModel.from_xml_path(assets.model_path(model))
  m.opt.enableflags |= int(mujoco.mjtEnableBit.mjENBL_ENERGY)
  return m, mujoco.MjData(m)


def test_wrap_angle_by_hand_for_numpy_and_jax():
  theta = np.array([0.0, 0.5, 3 * math.pi / 2, -3 * math.pi / 2, 7.0, -7.0, 4 * math.pi + 0.25])
  want = np.array([0.0, 0.5, -math.pi / 2, math.pi / 2, 7.0 - 2 * math.pi, -7.0 + 2 * math.pi, 0.25])
  got_np = geo.wrap_angle(theta)
  assert isinstance(got_np, np.ndarray) and got_np.dtype == np.float64
  np.testing.assert_allclose(got_np, want, atol=1e-12)
  got_jax = geo.wrap_angle(jnp.asarray(theta, jnp.float32))
  assert isinstance(got_jax, jax.Array) and got_jax.dtype == jnp.float32
  np.testing.assert_allclose(np.asarray(got_jax), want, atol=2e-6)
  # jittable, and the same function under a tracer
  np.testing.assert_array_equal(np.asarray(jax.jit(geo.wrap_angle)(jnp.float32(7.0))), np.asarray(got_jax[4]))
  assert np.all(np.abs(geo.wrap_angle(np.linspace(-20, 20, 1001))) <= math.pi)


@pytest.mark.parametrize("model", MODELS)
def test_tip_height_is_mujocos_tip_site_in_numpy_and_jax(model):
  m, d = _native(model)
  geom = assets.pole_geometry(model)
  rng = np.random.default_rng(0)
  q = rng.uniform(-4.0, 4.0, (5, 3, m.nq))  # any leading shape
  want = np.empty(q.shape[:-1])
  for idx in np.ndindex(*q.shape[:-1]):
    d.qpos[:] = q[idx]
    mujoco.mj_kinematics(m, d)
    want[idx] = d.site("tip").xpos[2] - geom.hinge_height_m
  got = geo.tip_height(q, geom)
  assert isinstance(got, np.ndarray) and got.shape == q.shape[:-1]
  np.testing.assert_allclose(got, want, atol=1e-12)
  got_jax = jax.jit(lambda x: geo.tip_height(x, geom))(jnp.asarray(q, jnp.float32))
  np.testing.assert_allclose(np.asarray(got_jax), want, atol=1e-5)
  # all links upright: the most the tip can be
  d.qpos[:] = 0.0
  mujoco.mj_kinematics(m, d)
  assert geom.max_tip_m == pytest.approx(d.site("tip").xpos[2] - geom.hinge_height_m, abs=1e-12)
  assert geom.hinge_height_m == pytest.approx(d.xanchor[1][2], abs=1e-12)  # joint 1: the first hinge


def test_link_energy_is_mujocos_energy_of_the_links():
  """With the cart still at x = 0 the cart's energy is 0, so MuJoCo's total is the links' energy."""
  m, d = _native("double_cartpole")
  geom = assets.pole_geometry("double_cartpole")
  assert geom.n_links == 2 and (geom.l1_m, geom.l2_m) == (0.6, 0.6)
  rng = np.random.default_rng(1)
  q = np.zeros((20, 3))
  v = np.zeros((20, 3))
  q[:, 1:] = rng.uniform(-4, 4, (20, 2))
  v[:, 1:] = rng.normal(0, 5, (20, 2))
  want = []
  for qi, vi in zip(q, v):
    d.qpos[:], d.qvel[:] = qi, vi
    mujoco.mj_forward(m, d)
    want.append(d.energy[0] + d.energy[1])
  np.testing.assert_allclose(geo.link_energy_of_state(geom, q, v), want, rtol=1e-12, atol=1e-9)
  # JAX float32 (what the rewards jit) against the float64 oracle
  e32 = geo.link_energy_of_state(geom, jnp.asarray(q, jnp.float32), jnp.asarray(v, jnp.float32))
  assert isinstance(e32, jax.Array)
  np.testing.assert_allclose(np.asarray(e32), want, rtol=1e-5, atol=1e-3)
  # both links up and still: the upright energy, by hand m g (c + l1 + c)
  d.qpos[:], d.qvel[:] = 0.0, 0.0
  mujoco.mj_forward(m, d)
  assert geom.upright_energy_j == pytest.approx(d.energy[0], rel=1e-12)
  assert geom.upright_energy_j == pytest.approx(geom.link_mass_kg * 9.81 * (0.3 + 0.6 + 0.3), rel=1e-12)


def test_geometry_is_read_from_the_model_not_typed():
  """A model with other links gives other numbers (nothing in the module is a constant)."""
  xml = open(assets.model_path("double_cartpole")).read()
  xml = xml.replace('fromto="0 0 0 0 0 0.6" size="0.045"', 'fromto="0 0 0 0 0 0.8" size="0.03"')
  xml = xml.replace('<body name="pole2" pos="0 0 0.6">', '<body name="pole2" pos="0 0 0.8">')
  xml = xml.replace('<site name="tip" pos="0 0 0.6"', '<site name="tip" pos="0 0 0.8"')
  m = mujoco.MjModel.from_xml_string(xml)
  geom = geo.PoleGeometry.from_model(m)
  assert (geom.l1_m, geom.l2_m, geom.link_com_m) == (0.8, 0.8, 0.4)
  # a capsule of density 1000: cylinder + two hemispheres
  r, h = 0.03, 0.8
  assert geom.link_mass_kg == pytest.approx(1000 * math.pi * r**2 * (h + 4 * r / 3), rel=1e-9)
  # unequal links are refused (the energy formula assumes two equal links)
  bad = xml.replace(
    '<geom name="pole2" type="capsule" fromto="0 0 0 0 0 0.8" size="0.03"',
    '<geom name="pole2" type="capsule" fromto="0 0 0 0 0 0.8" size="0.05"',
  )
  with pytest.raises(ValueError, match="links differ"):
    geo.PoleGeometry.from_model(mujoco.MjModel.from_xml_string(bad))
  with pytest.raises(ValueError, match="tip"):
    geo.PoleGeometry.from_model(mujoco.MjModel.from_xml_string(xml.replace('<site name="tip"', '<site name="end"')))
