"""Vmappable MuJoCo MJX environments: single/double cart-pole tasks of the report.

>>> import mjx_envs, jax
>>> env = mjx_envs.make("cartpole_swingup")
>>> state = jax.jit(env.reset)(jax.random.PRNGKey(0))
"""

from mjx_envs import _mjx  # noqa: F401  (silences MJX's warp message first)
from mjx_envs.base import MjxEnv, State
from mjx_envs.cartpole import CartPole, CartPoleConfig
from mjx_envs.registry import default_config, make, names
from mjx_envs.wrappers import wrap_for_training

__all__ = ["CartPole", "CartPoleConfig", "MjxEnv", "State", "default_config", "make", "names", "wrap_for_training"]
