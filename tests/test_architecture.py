"""The tree's own rules, checked: layers and acyclic packages (import-linter), lint and format (ruff),
and no function-local import of the project's own packages (such an import exists only to dodge a
cycle; optional heavy third-party libraries may still be imported where they are used)."""

import ast
import pathlib
import shutil
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
OURS = ("toolkit", "mjx_envs", "estimator", "models", "train")


def _tool(name: str) -> str:
  exe = pathlib.Path(sys.executable).with_name(name)
  path = str(exe) if exe.exists() else shutil.which(name)
  if path is None:
    pytest.fail(f"{name} is not installed (it is in the test extra: pip install -e '.[test]')")
  return path


def _run(*argv: str) -> subprocess.CompletedProcess:
  return subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, check=False)


def test_layers_point_down_and_no_package_has_an_import_cycle():
  r = _run(_tool("lint-imports"), "--no-cache")
  assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]


def test_ruff_lint_is_clean():
  r = _run(_tool("ruff"), "check", ".")
  assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]


def test_ruff_format_is_clean():
  r = _run(_tool("ruff"), "format", "--check", ".")
  assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]


def _guards_import_error(node: ast.Try) -> bool:
  names = []
  for h in node.handlers:
    t = h.type
    names += [e.id for e in (t.elts if isinstance(t, ast.Tuple) else [t]) if isinstance(e, ast.Name)]
  return bool({"ImportError", "ModuleNotFoundError"} & set(names))


def _local_first_party_imports(path: pathlib.Path):
  """Function-local imports of our packages, except those guarded by ``except ImportError`` (a module
  that wraps an optional dependency, imported where that dependency is needed)."""
  tree = ast.parse(path.read_text(), filename=str(path))
  for fn in ast.walk(tree):
    if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
      continue
    guarded = {
      id(n)
      for t in ast.walk(fn)
      if isinstance(t, ast.Try) and _guards_import_error(t)
      for b in t.body
      for n in ast.walk(b)
    }
    for node in ast.walk(fn):
      if id(node) in guarded:
        continue
      if isinstance(node, ast.Import):
        names = [a.name for a in node.names]
      elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
        names = [node.module]
      else:
        continue
      for n in names:
        if n.split(".")[0] in OURS:
          yield f"{path.relative_to(ROOT)}:{node.lineno}: {n} (in {fn.name})"


def test_no_function_local_import_of_our_own_packages():
  found = [hit for pkg in OURS for p in sorted((ROOT / pkg).rglob("*.py")) for hit in _local_first_party_imports(p)]
  assert not found, "import these at the top of the module:\n" + "\n".join(found)


def test_the_local_import_check_finds_one(tmp_path):
  bad = tmp_path / "m.py"
  bad.write_text(
    "def f():\n  from mjx_envs import rewards\n  import numpy\n"
    "def g():\n  try:\n    from estimator.importers import rosbag\n  except ImportError:\n    pass\n"
  )
  global ROOT
  old, ROOT = ROOT, tmp_path
  try:
    assert [h.split(": ", 1)[1] for h in _local_first_party_imports(bad)] == ["mjx_envs (in f)"]
  finally:
    ROOT = old
