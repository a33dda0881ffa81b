"""The persistent compile cache: on by default under the user's cache folder, overridable, off on request."""

import os
import subprocess
import sys

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# Compiles one small program (cached whatever its compile time) and prints the cache folder.
CODE = """
import jax, jax.numpy as jnp
import toolkit
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
jax.jit(lambda x: jnp.sin(x) * 2.0 + 1.0)(jnp.arange(3.0)).block_until_ready()
print(jax.config.jax_compilation_cache_dir)
"""


def _run(tmp_path, **env_over):
  env = {k: v for k, v in os.environ.items() if not k.startswith(("JAX_COMPILATION_CACHE", "MJX_COMPILE_CACHE"))}
  env.update(XDG_CACHE_HOME=str(tmp_path / "xdg"), **env_over)
  p = subprocess.run([sys.executable, "-c", CODE], cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
  assert p.returncode == 0, p.stderr[-2000:]
  return p.stdout.strip().splitlines()[-1]


def _entries(folder):
  return [f for f in os.listdir(folder) if not f.startswith(".")] if os.path.isdir(folder) else []


def test_default_is_the_user_cache_folder_and_it_is_written(tmp_path):
  want = str(tmp_path / "xdg" / "mjx-pipeline" / "jax")
  assert _run(tmp_path) == want
  assert _entries(want), "no compiled program was stored"


def test_an_explicit_folder_and_jaxs_own_setting_win(tmp_path):
  mine = str(tmp_path / "mine")
  assert _run(tmp_path, MJX_COMPILE_CACHE=mine) == mine and _entries(mine)
  theirs = str(tmp_path / "theirs")
  assert _run(tmp_path, MJX_COMPILE_CACHE=mine, JAX_COMPILATION_CACHE_DIR=theirs) == theirs


def test_off_means_no_cache(tmp_path):
  assert _run(tmp_path, MJX_COMPILE_CACHE="off") == "None"
  assert not _entries(str(tmp_path / "xdg" / "mjx-pipeline" / "jax"))


def test_a_program_that_compiles_fast_is_stored_too(tmp_path):
  """JAX's default stores only programs that took 1 s to compile; ours stores every one."""
  code = CODE.replace('jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)\n', "")
  assert code != CODE
  env = {k: v for k, v in os.environ.items() if not k.startswith(("JAX_", "MJX_COMPILE_CACHE"))}
  env.update(XDG_CACHE_HOME=str(tmp_path / "xdg"))
  p = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
  assert p.returncode == 0, p.stderr[-2000:]
  assert _entries(str(tmp_path / "xdg" / "mjx-pipeline" / "jax")), "the sub-second program was not stored"
