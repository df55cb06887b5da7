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


# ------------------------------------------------------------------ huge pages (experiments._glibc)
from experiments import _glibc  # noqa: E402


def _glibc_child(extra_env=None, args=("-m", "experiments._env")):
  """What `python ARGS` reports about its GLIBC_TUNABLES, and the pid the parent started."""
  import json
  env = {k: v for k, v in os.environ.items()
         if k not in ("GLIBC_TUNABLES", _glibc.OPT_OUT, _glibc.REEXEC_MARK)}
  env.update(extra_env or {})
  p = subprocess.Popen([sys.executable, *args], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                       stderr=subprocess.PIPE, text=True)
  out, err = p.communicate(timeout=120)
  assert p.returncode == 0, err
  return json.loads(out.strip().splitlines()[-1]), p.pid


def test_entry_module_reads_the_command_line():
  py = sys.executable
  assert _glibc.entry_module([py, "-m", "experiments.train", "--config=hoi"]) == "experiments.train"
  assert _glibc.entry_module([py, "-u", "-X", "importtime", "-W", "ignore", "-m", "experiments.probe"]) \
      == "experiments.probe"
  assert _glibc.entry_module([py, "-mexperiments.sample"]) == "experiments.sample"
  assert _glibc.entry_module([py, "script.py", "-m", "experiments.train"]) is None
  assert _glibc.entry_module([py, "-c", "import experiments", "-m", "x"]) is None
  assert _glibc.entry_module([py]) is None


def test_wanted_respects_the_user_and_the_opt_out():
  assert not _glibc.wanted({"GLIBC_TUNABLES": "glibc.malloc.hugetlb=0"})
  assert not _glibc.wanted({_glibc.OPT_OUT: "0"})
  assert not _glibc.wanted({_glibc.REEXEC_MARK: "1"})  # never twice
  supported = _glibc.wanted({})
  assert supported == (sys.platform.startswith("linux") and _glibc.glibc_at_least(2, 35)
                       and _glibc.thp_mode() == "madvise")


def test_entry_points_reexecute_once_with_huge_pages():
  """`python -m experiments.<module>` runs with the tunable where the machine supports it, in
  the same process (execve: the pid the parent started); otherwise it runs unchanged."""
  supported = _glibc.wanted({})
  info, pid = _glibc_child({"GLIBC_TUNABLES": "glibc.malloc.arena_max=4"})
  assert info["pid"] == pid
  if supported:
    assert info["reexecuted"] and info["GLIBC_TUNABLES"] == f"glibc.malloc.arena_max=4:{_glibc.TUNABLE}"
  else:
    assert not info["reexecuted"] and info["GLIBC_TUNABLES"] == "glibc.malloc.arena_max=4"
  mine, _ = _glibc_child({"GLIBC_TUNABLES": "glibc.malloc.hugetlb=0"})  # the user's value wins
  assert not mine["reexecuted"] and mine["GLIBC_TUNABLES"] == "glibc.malloc.hugetlb=0"
  off, _ = _glibc_child({_glibc.OPT_OUT: "0"})
  assert not off["reexecuted"] and off["GLIBC_TUNABLES"] == ""
  # not an entry point: `python -c` importing the package is left alone
  code = ("import experiments, json, os; print(json.dumps({'GLIBC_TUNABLES': os.environ.get('GLIBC_TUNABLES', ''), "
          "'pid': os.getpid(), 'reexecuted': False}))")
  lib, _ = _glibc_child(args=("-c", code))
  assert lib["GLIBC_TUNABLES"] == ""
