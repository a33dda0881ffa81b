"""Run-folder I/O: atomic writes, metrics log, checkpoints that are never half-written."""

from __future__ import annotations

import itertools
import json
import os
import shutil
import tempfile
from typing import Any

import numpy as np

CKPT_DIR = "checkpoints"


def _jsonable(x):
  if isinstance(x, dict):
    return {str(k): _jsonable(v) for k, v in x.items()}
  if isinstance(x, (list, tuple)):
    return [_jsonable(v) for v in x]
  if isinstance(x, (np.floating, np.integer)):
    return x.item()
  if isinstance(x, np.ndarray) or hasattr(x, "__array__"):
    a = np.asarray(x)
    return a.item() if a.ndim == 0 else a.tolist()
  if isinstance(x, float) and not np.isfinite(x):
    return None
  return x


def default_mode() -> int:
  """The permission bits a plain ``open()`` would give a new file (0o666 minus the umask).

  ``tempfile.mkstemp`` creates files 0o600; files renamed into place get these instead.
  """
  um = os.umask(0)
  os.umask(um)
  return 0o666 & ~um


def write_atomic(path: str, suffix: str, write, binary: bool = True) -> str:
  """``write(file)`` into a temp file beside ``path``, fsync, then rename: never a half file."""
  d = os.path.dirname(os.path.abspath(path))
  os.makedirs(d, exist_ok=True)
  fd, tmp = tempfile.mkstemp(dir=d, prefix=".tmp-", suffix=suffix)
  try:
    with os.fdopen(fd, "wb" if binary else "w") as f:
      write(f)
      f.flush()
      os.fsync(f.fileno())
    os.chmod(tmp, default_mode())
    os.replace(tmp, path)
  except BaseException:
    if os.path.exists(tmp):
      os.unlink(tmp)
    raise
  return path


def write_json(path: str, obj: Any) -> None:
  """Write JSON atomically (temp file in the same folder, then rename)."""
  write_atomic(path, ".json", lambda f: json.dump(_jsonable(obj), f, indent=2, sort_keys=True), binary=False)


def write_npy(path: str, arr: np.ndarray) -> None:
  """Write a .npy array atomically (temp file in the same folder, then rename)."""
  write_atomic(path, ".npy", lambda f: np.save(f, np.asarray(arr), allow_pickle=False))


def append_jsonl(path: str, obj: dict[str, Any]) -> None:
  """Append one line; a line is written whole with one write call."""
  line = json.dumps(_jsonable(obj), sort_keys=True) + "\n"
  with open(path, "a") as f:
    f.write(line)
    f.flush()
    os.fsync(f.fileno())


def read_jsonl(path: str) -> list[dict[str, Any]]:
  out = []
  if not os.path.exists(path):
    return out
  with open(path) as f:
    for line in f:
      line = line.strip()
      if not line:
        continue
      try:
        out.append(json.loads(line))
      except json.JSONDecodeError:
        break  # a line cut by a kill: everything before it is good
  return out


def save_checkpoint(run_dir: str, step: int, params: Any) -> str:
  """Save ``params`` with orbax under ``checkpoints/<step>``, atomically.

  Orbax writes into a temporary folder; only a complete checkpoint is renamed
  into place, so a run killed at any instant leaves either the previous set of
  checkpoints or the new one, never a half-written one.

  The save is this process's alone: in a multi-process run (JAX's runtime) only the writing
  process calls it, and orbax's default, a save in which every process takes part, would wait for
  the others forever; there the arrays are saved as NumPy (:func:`load_checkpoint` restores NumPy
  either way). One process: the same save as orbax's ``PyTreeCheckpointer``.
  """
  import jax

  root = os.path.join(os.path.abspath(run_dir), CKPT_DIR)
  os.makedirs(root, exist_ok=True)
  final = os.path.join(root, f"{int(step):012d}")
  if os.path.exists(final):
    return final
  tmp = tempfile.mkdtemp(dir=root, prefix=".tmp-")
  shutil.rmtree(tmp)
  if jax.process_count() > 1:  # orbax refuses this process's own (host-local) arrays there: save them as NumPy
    params = host_tree(params)
  process_checkpointer().save(tmp, params)
  os.replace(tmp, final)
  return final


def process_checkpointer():
  """Orbax's pytree checkpointer acting for this process alone (one process: ``PyTreeCheckpointer``).

  Orbax's default save and restore take every process of a multi-process run through barriers; the
  run folder is written and read by one process at a time, which would wait there forever.
  """
  import jax
  import orbax.checkpoint as ocp

  me = ocp.options.MultiprocessingOptions(primary_host=jax.process_index(), active_processes={jax.process_index()})
  return ocp.Checkpointer(ocp.PyTreeCheckpointHandler(multiprocessing_options=me), multiprocessing_options=me)


def host_tree(tree: Any) -> Any:
  """``tree`` as nested dicts and lists of NumPy arrays, keyed as orbax names its leaves (attribute
  and dict keys as dict keys, sequence positions as list items): what :func:`load_checkpoint` gives
  back for the original tree. Plain containers because some nodes cast NumPy leaves back to device
  arrays when rebuilt (Brax's ``UInt64`` counter)."""
  import jax

  leaves, _ = jax.tree_util.tree_flatten_with_path(tree)
  if not leaves:
    return tree
  root: Any = None

  def key(k):
    if isinstance(k, jax.tree_util.SequenceKey):
      return k.idx
    if isinstance(k, jax.tree_util.DictKey):
      return k.key
    if isinstance(k, jax.tree_util.GetAttrKey):
      return k.name
    return str(k)

  def container(k):
    return [] if isinstance(k, jax.tree_util.SequenceKey) else {}

  for path, leaf in leaves:
    if not path:
      return np.asarray(leaf)
    if root is None:
      root = container(path[0])
    node = root
    for k, nxt in itertools.pairwise(path):
      i = key(k)
      if isinstance(node, list):
        while len(node) <= i:
          node.append(None)
        if node[i] is None:
          node[i] = container(nxt)
        node = node[i]
      else:
        node = node.setdefault(i, container(nxt))
    i = key(path[-1])
    if isinstance(node, list):
      while len(node) <= i:
        node.append(None)
      node[i] = np.asarray(leaf)
    else:
      node[i] = np.asarray(leaf)
  return root


def list_checkpoints(run_dir: str) -> list[tuple[int, str]]:
  root = os.path.join(run_dir, CKPT_DIR)
  if not os.path.isdir(root):
    return []
  out = []
  for name in os.listdir(root):
    if name.isdigit() and len(name) == 12:
      out.append((int(name), os.path.join(root, name)))
  return sorted(out)


def latest_checkpoint(run_dir: str) -> tuple[int, str] | None:
  ck = list_checkpoints(run_dir)
  return ck[-1] if ck else None


def load_checkpoint(path: str) -> Any:
  """Restore a params pytree saved by :func:`save_checkpoint` (as NumPy arrays)."""
  import orbax.checkpoint as ocp

  path = os.path.abspath(path)  # orbax refuses relative paths
  ckptr = process_checkpointer()
  meta = ckptr.metadata(path).item_metadata
  restore_args = __import__("jax").tree.map(lambda _: ocp.RestoreArgs(restore_type=np.ndarray), meta)
  return ckptr.restore(path, ocp.args.PyTreeRestore(restore_args=restore_args), item=None)
