"""Measurement helpers for the benchmarks: wall time and peak resident memory.

Peak memory is the growth of the process's resident set (VmHWM minus VmRSS
before the call) during one call, measured in a fresh worker process before
anything else has run there, so allocator caches cannot hide it. On Linux the
peak is reset through /proc/self/clear_refs first.
"""
from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time


def status_kib(field: str) -> int:
  with open("/proc/self/status") as f:
    for line in f:
      if line.startswith(field + ":"):
        return int(line.split()[1])
  raise RuntimeError(f"{field} not found in /proc/self/status")


def cpu_model(path: str = "/proc/cpuinfo") -> str:
  """The CPU the figures come from, e.g. 'AMD EPYC (family 25, model 1; avx2)': /proc/cpuinfo's
  first processor (model name, family, model, and which of avx2 / avx512f / amx_tile it has),
  or platform.processor() where that file does not exist."""
  try:
    with open(path) as f:
      block = f.read().split("\n\n")[0]
  except OSError:
    import platform
    return platform.processor() or "unknown"
  fields = {}
  for line in block.splitlines():
    key, _, value = line.partition(":")
    fields.setdefault(key.strip(), value.strip())
  flags = fields.get("flags", "").split()
  isa = ", ".join(f for f in ("avx2", "avx512f", "amx_tile") if f in flags) or "no avx2"
  return f"{fields.get('model name', 'unknown')} (family {fields.get('cpu family', '?')}, model {fields.get('model', '?')}; {isa})"


def reset_peak() -> None:
  with open("/proc/self/clear_refs", "w") as f:
    f.write("5")


def peak_growth_bytes(fn) -> tuple[float, int]:
  """Runs fn() once; returns (seconds, peak RSS growth in bytes)."""
  reset_peak()
  base = status_kib("VmRSS")
  t0 = time.perf_counter()
  fn()
  dt = time.perf_counter() - t0
  return dt, (status_kib("VmHWM") - base) * 1024


def timings(fn, repeats: int) -> dict:
  ts = []
  for _ in range(repeats):
    t0 = time.perf_counter()
    fn()
    ts.append(time.perf_counter() - t0)
  return {"min_s": min(ts), "median_s": statistics.median(ts), "repeats": repeats}


def run_worker(module: str, args: list[str], env: dict | None = None) -> dict:
  """Runs `python -m module --worker ...` in a fresh process; returns its last JSON line."""
  full_env = dict(os.environ)
  full_env.update(env or {})
  out = subprocess.run([sys.executable, "-m", module, *args], capture_output=True, text=True, env=full_env)
  if out.returncode != 0:
    raise RuntimeError(f"worker {module} {args} failed ({out.returncode}):\n{out.stderr[-3000:]}")
  return json.loads(out.stdout.strip().splitlines()[-1])


def fmt_bytes(n: float) -> str:
  for unit, scale in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
    if abs(n) >= scale:
      return f"{n / scale:.2f} {unit}"
  return f"{n:.0f} B"
