"""Layers that read top-down: inference loads no trainer module, the body model does not
import the data package, and no private name is imported across modules."""
from __future__ import annotations

import ast
import os
import subprocess
import sys

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PACKAGES = ("uniinter_jax", "experiments")


def _loaded(modules: str) -> list[str]:
  code = (f"import sys\nimport {modules}\n"
          "print('\\n'.join(sorted(m for m in sys.modules if m.startswith('uniinter_jax'))))")
  out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=300, check=True)
  return out.stdout.split()


def test_inference_loads_no_trainer_module():
  loaded = _loaded("uniinter_jax.generate, uniinter_jax.eval, uniinter_jax.eval.report, "
                   "uniinter_jax.eval.generative, uniinter_jax.run")
  assert "uniinter_jax.generate" in loaded and "uniinter_jax.run.checkpoint" in loaded  # what was imported
  assert not [m for m in loaded if m == "uniinter_jax.train" or m.startswith("uniinter_jax.train.")]


def test_the_body_package_does_not_import_the_data_package():
  loaded = _loaded("uniinter_jax.body")
  assert "uniinter_jax.body.surrogate" in loaded
  assert not [m for m in loaded if m.startswith("uniinter_jax.data")]


def _module_file(name: str) -> str | None:
  path = os.path.join(REPO, *name.split("."))
  for candidate in (path + ".py", os.path.join(path, "__init__.py")):
    if os.path.isfile(candidate):
      return candidate
  return None


def private_uses(source: str) -> list[str]:
  """`from pkg.mod import _name` and `mod._name` (mod an imported module of this repository,
  _name not a module itself) in `source`: one 'line: text' per use."""
  tree = ast.parse(source)
  modules, found = {}, []
  for node in ast.walk(tree):
    if isinstance(node, ast.Import):
      for a in node.names:
        if a.name.split(".")[0] in PACKAGES and _module_file(a.name):
          modules[a.asname or a.name.split(".")[0]] = a.name
    elif isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] in PACKAGES:
      for a in node.names:
        full = f"{node.module}.{a.name}"
        if _module_file(full):
          modules[a.asname or a.name] = full
        elif a.name.startswith("_") and not a.name.startswith("__"):
          found.append(f"{node.lineno}: from {node.module} import {a.name}")
  for node in ast.walk(tree):
    if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in modules
        and node.attr.startswith("_") and not node.attr.startswith("__")
        and not _module_file(f"{modules[node.value.id]}.{node.attr}")):
      found.append(f"{node.lineno}: {node.value.id}.{node.attr}")
  return found


def test_the_private_name_scan_finds_both_forms():
  src = ("from uniinter_jax.train import step\nfrom uniinter_jax.train.step import _hidden\n"
         "from experiments import _cli\nx = step._scalar\ny = _cli.fail\nz = step.__name__\n")
  assert private_uses(src) == ["2: from uniinter_jax.train.step import _hidden", "4: step._scalar"]


def test_no_private_name_is_used_across_modules():
  found = []
  for top in PACKAGES + ("tests",):
    for dirpath, _, files in os.walk(os.path.join(REPO, top)):
      for f in files:
        if f.endswith(".py"):
          path = os.path.join(dirpath, f)
          with open(path, encoding="utf-8") as fh:
            found += [f"{os.path.relpath(path, REPO)}:{u}" for u in private_uses(fh.read())]
  assert not found, "\n".join(found)
