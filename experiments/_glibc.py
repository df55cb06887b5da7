"""Transparent huge pages for the entry points' heap (glibc's `glibc.malloc.hugetlb=1`).

XLA:CPU allocates each step's buffers (hundreds of MB at the paper grid) with malloc. On a
kernel whose transparent huge pages are in `madvise` mode, glibc backs them with 4 KiB pages
unless told to madvise: `GLIBC_TUNABLES=glibc.malloc.hugetlb=1` (glibc >= 2.35) makes malloc
ask for 2 MiB pages. Measured on this project's CPU (docs/benchmarks.md, 2026-12-18): the
paper_w16 training step 12.32 / 12.37 s -> 11.44 s, compile 71-74 -> 69 s, the same peak RSS.
The computation is the same; only the pages change.

glibc reads its tunables when a process starts, so `python -m experiments.<module>` re-executes
itself once, at the package import, with the tunable added (the same command line, the same
process id, before JAX or anything else has started). It does so only on Linux with glibc >=
2.35 and THP in `madvise` mode (in `always` mode there is nothing to gain, in `never` nothing
to get), and never when GLIBC_TUNABLES already names `glibc.malloc.hugetlb` (yours wins) or
UNIINTER_MALLOC_DEFAULTS=0. Subprocesses inherit the variable, so `experiments.benchmark
official` runs the official code's workers with the same pages as ours. Code that imports
`uniinter_jax` as a library is not affected.
"""
from __future__ import annotations

import os
import platform
import sys

TUNABLE = "glibc.malloc.hugetlb=1"
OPT_OUT = "UNIINTER_MALLOC_DEFAULTS"
REEXEC_MARK = "UNIINTER_REEXECUTED"
THP_ENABLED = "/sys/kernel/mm/transparent_hugepage/enabled"


def glibc_at_least(major: int, minor: int) -> bool:
  name, version = platform.libc_ver()
  if name != "glibc":
    return False
  try:
    return tuple(int(v) for v in version.split(".")[:2]) >= (major, minor)
  except ValueError:
    return False


def thp_mode(path: str = THP_ENABLED) -> str | None:
  """The kernel's transparent-huge-page mode ('always', 'madvise', 'never'), None if unknown."""
  try:
    with open(path) as f:
      text = f.read()
  except OSError:
    return None
  start, end = text.find("["), text.find("]")
  return text[start + 1:end] if 0 <= start < end else None


def wanted(environ=None) -> bool:
  """Whether this process should run with `TUNABLE` and does not yet."""
  environ = os.environ if environ is None else environ
  if environ.get(OPT_OUT, "1").strip() == "0" or environ.get(REEXEC_MARK) == "1":
    return False
  if "glibc.malloc.hugetlb" in environ.get("GLIBC_TUNABLES", ""):
    return False
  return sys.platform.startswith("linux") and glibc_at_least(2, 35) and thp_mode() == "madvise"


def entry_module(argv=None) -> str | None:
  """The module of a `python [options] -m MODULE ...` command line, else None."""
  argv = list(getattr(sys, "orig_argv", []) if argv is None else argv)
  i = 1
  while i < len(argv):
    a = argv[i]
    if a == "-m":
      return argv[i + 1] if i + 1 < len(argv) else None
    if a.startswith("-m"):
      return a[2:]
    if a in ("-c", "-") or not a.startswith("-"):
      return None  # `-c CODE`, stdin or a script: not `-m`
    i += 2 if a in ("-X", "-W") else 1  # the options that take a separate argument
  return None


def reexec_with_huge_pages() -> None:
  """Re-executes `python -m experiments.<module> ...` with `TUNABLE` when `wanted()`; returns
  otherwise (any other program, e.g. pytest or a user's script, is left alone)."""
  module = entry_module()
  if module is None or not (module == "experiments" or module.startswith("experiments.")) or not wanted():
    return
  env = dict(os.environ)
  env["GLIBC_TUNABLES"] = ":".join(v for v in (env.get("GLIBC_TUNABLES", ""), TUNABLE) if v)
  env[REEXEC_MARK] = "1"
  sys.stdout.flush()
  sys.stderr.flush()
  os.execve(sys.executable, [sys.executable] + list(sys.orig_argv[1:]), env)
