"""memory.release_free_heap gives the C heap's free pages back to the OS (what lets the
trainer's step run without the compiler's freed heap still resident)."""
from __future__ import annotations

import ctypes.util
import os
import subprocess
import sys

import pytest

CHILD = r"""
import numpy as np
from uniinter_jax.train import memory
def rss():
  return int(open('/proc/self/statm').read().split()[1]) * 4096
blocks = [np.ones(100_000 // 8) for _ in range(3000)]  # ~300 MB in 100 kB heap chunks
keep = blocks[9::10]  # every tenth stays: the freed 270 MB are holes free() alone cannot trim
del blocks
before = rss()
ok = memory.release_free_heap()
print(ok, before, rss())
"""


@pytest.mark.skipif(not sys.platform.startswith("linux") or ctypes.util.find_library("c") is None,
                    reason="glibc only")
def test_release_free_heap_returns_freed_pages():
  out = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, timeout=120,
                       cwd=os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
  assert out.returncode == 0, out.stderr
  ok, before, after = out.stdout.split()
  if ok != "True":
    pytest.skip("no glibc malloc_trim here")
  # ~270 MB were freed but stay resident; after the call at least 200 MB of it is gone.
  assert int(before) - int(after) > 200e6, (before, after)
