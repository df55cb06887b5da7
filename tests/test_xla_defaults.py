"""The command-line entry points' default XLA flags (experiments._xla)."""
from __future__ import annotations

import os
import subprocess
import sys

from experiments import _xla

FLAG = _xla.CPU_DEFAULT_FLAGS[0]
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_defaults_are_appended_kept_or_turned_off():
  env = {"XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
  assert _xla.apply_defaults(env) == f"--xla_force_host_platform_device_count=2 {FLAG}"
  assert env["XLA_FLAGS"].endswith(FLAG)
  assert _xla.apply_defaults(env) == env["XLA_FLAGS"]  # idempotent: no second copy
  assert _xla.apply_defaults({}) == FLAG
  mine = {"XLA_FLAGS": "--xla_cpu_experimental_ynn_fusion_type=dot"}
  assert _xla.apply_defaults(mine) == "--xla_cpu_experimental_ynn_fusion_type=dot"  # the user's value wins
  off = {"XLA_FLAGS": "--a=1", _xla.OPT_OUT: "0"}
  assert _xla.apply_defaults(off) == "--a=1" and off["XLA_FLAGS"] == "--a=1"


def test_entry_points_start_jax_with_the_flags():
  """A fresh `python -m experiments...` process has the flag in XLA_FLAGS before JAX starts,
  and its CPU backend accepts it (an unknown flag would abort the backend)."""
  code = ("import experiments, os, jax, jax.numpy as jnp; print(os.environ['XLA_FLAGS']); "
          "print(float((jnp.ones((64, 64)) @ jnp.ones((64, 64)))[0, 0]))")
  env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", _xla.OPT_OUT)}
  out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True,
                       timeout=300)
  assert out.returncode == 0, out.stderr
  lines = out.stdout.split()
  assert lines[0] == FLAG and float(lines[1]) == 64.0
