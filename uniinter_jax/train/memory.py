"""Will the training step fit? XLA's memory analysis of the compiled step against the memory there is.

Before the first step, `plan` compiles the jitted train step on abstract shapes
(`jit(...).lower(...).compile().memory_analysis()`: arguments + outputs + temporaries -
aliased (donated) bytes, per device) and compares it with the memory available: on GPU / TPU
the device's allocator limit less what is in use (`Device.memory_stats()`), on CPU the host's
`MemAvailable` (/proc/meminfo), both times `HEADROOM` (the loader, the text encoder and the
runtime live beside the step). Nothing is allocated to find out, so the machine is never
driven out of memory.

When the configured step does not fit, it tries gradient accumulation
(`train.num_microbatches`): the largest micro-batch count (one sample per device per slice)
bounds what accumulation can save; from the two analyses it predicts the fewest micro-batches
that fit, verifies that count by compiling it, and returns it with a one-line note. When even
one sample per slice does not fit, it raises `MemoryPlanError` whose one-line message says
what was needed and what there is. A state too large by itself (parameters, Adam moments,
EMA and one gradient) fails at once, without compiling.
"""
from __future__ import annotations

import dataclasses
import os
import re
from typing import Callable

import jax
import numpy as np

HEADROOM = 0.9  # fraction of the available memory the step may plan for


def release_free_heap() -> bool:
  """Give the C heap's free pages back to the operating system (glibc `malloc_trim(0)`).

  XLA's compiler frees several GB when a large program is compiled (the paper_w16 step: the
  resident set grows by 2.7 GB while compiling), but glibc keeps freed heap pages mapped, so
  without this the step's own buffers come on top of them and the process peak is compile +
  step. Call it after compiling, before the first run. Returns False where there is no glibc
  (the call is skipped); it changes no result.
  """
  import ctypes
  try:
    return bool(ctypes.CDLL("libc.so.6").malloc_trim(0))
  except (OSError, AttributeError):
    return False

_UNITS = {"": 1, "b": 1, "k": 1 << 10, "kb": 1 << 10, "kib": 1 << 10, "m": 1 << 20, "mb": 1 << 20,
          "mib": 1 << 20, "g": 1 << 30, "gb": 1 << 30, "gib": 1 << 30, "t": 1 << 40, "tb": 1 << 40, "tib": 1 << 40}


class MemoryPlanError(ValueError):
  """The step does not fit at any micro-batch count (the message is one line)."""

  def __init__(self, message: str, *, need_bytes: int, limit_bytes: int, min_need_bytes: int):
    super().__init__(message)
    self.need_bytes, self.limit_bytes, self.min_need_bytes = need_bytes, limit_bytes, min_need_bytes


def fmt_bytes(n: float) -> str:
  """1536 -> '1.5 KiB' (binary units, 3 significant figures)."""
  n = float(n)
  for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
    if abs(n) < 1024 or unit == "TiB":
      return f"{n:.0f} B" if unit == "B" else f"{n:.3g} {unit}"
    n /= 1024
  raise AssertionError


def parse_bytes(text: str, *, name: str = "--memory_limit") -> int:
  """'12GB' / '512 MiB' / '1e9' -> bytes (binary units: 1 GB = 2^30 bytes)."""
  m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:e[0-9]+)?)\s*([a-z]*)\s*", str(text).lower())
  if not m or m.group(2) not in _UNITS or float(m.group(1)) <= 0:
    raise ValueError(f"{name}: expected auto, off or a positive size such as 12GB or 512MiB, got {text!r}")
  return int(float(m.group(1)) * _UNITS[m.group(2)])


def available_bytes(device=None) -> tuple[int, str]:
  """(bytes the step may use on `device` before HEADROOM, a description of where they are)."""
  device = device or jax.local_devices()[0]
  stats = device.memory_stats() if device.platform != "cpu" else None
  if stats and stats.get("bytes_limit"):
    free = int(stats["bytes_limit"]) - int(stats.get("bytes_in_use", 0))
    return free, f"{device.platform} device memory ({device.device_kind})"
  try:
    with open("/proc/meminfo") as f:
      info = {line.split(":")[0]: int(line.split()[1]) * 1024 for line in f if ":" in line}
    return int(info.get("MemAvailable", info["MemFree"])), "host memory available"
  except (OSError, KeyError, ValueError):
    return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")), "host memory available"


def tree_bytes(tree) -> int:
  """Bytes of the arrays (or ShapeDtypeStructs) of a pytree."""
  return int(sum(int(np.prod(x.shape)) * np.dtype(x.dtype).itemsize for x in jax.tree_util.tree_leaves(tree)))


def compiled_bytes(compiled) -> int:
  """Per-device bytes of a compiled executable: arguments + outputs + temporaries - aliased."""
  m = compiled.memory_analysis()
  if m is None:
    raise RuntimeError("XLA gave no memory analysis for the compiled step on this backend")
  return int(m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes - m.alias_size_in_bytes)


@dataclasses.dataclass
class Plan:
  """What the check decided: the micro-batch count, the compiled step for it (reusable for
  training), its bytes, the limit and a one-line note (None when the configured step fit)."""
  num_microbatches: int
  compiled: object
  need_bytes: int
  limit_bytes: int
  where: str
  note: str | None


def plan(compile_step: Callable[[int], object], *, batch: int, num_microbatches: int, state_bytes: int,
         grad_bytes: int, limit_bytes: int | None = None, where: str | None = None,
         scale: str = "") -> Plan:
  """Chooses `num_microbatches` so the compiled step fits, or raises `MemoryPlanError`.

  Args:
    compile_step: M -> the compiled step (`jit(step).lower(state, batch).compile()`) with M
      micro-batches.
    batch: the batch the step slices (the divisors of it are the candidate counts).
    num_microbatches: the configured count, tried first.
    state_bytes, grad_bytes: the state's and one gradient's bytes (a floor no count lowers).
    limit_bytes: the memory the step may use; None: `available_bytes() * HEADROOM`.
    where: what the limit is (for the messages).
    scale: e.g. "hoi:paper", for the messages.
  """
  if limit_bytes is None:
    avail, where_auto = available_bytes()
    limit_bytes, where = int(avail * HEADROOM), where or f"{HEADROOM:.0%} of the {fmt_bytes(avail)} {where_auto}"
  where = where or "the memory limit"
  limit = int(limit_bytes)
  what = f"{scale} " if scale else ""
  floor = int(state_bytes) + int(grad_bytes)
  if floor > limit:
    raise MemoryPlanError(
        f"memory: the {what}training state and one gradient alone need {fmt_bytes(floor)} (parameters, Adam "
        f"moments, EMA), more than {fmt_bytes(limit)} ({where}); no micro-batch count fits",
        need_bytes=floor, limit_bytes=limit, min_need_bytes=floor)
  m0 = int(num_microbatches)
  c0 = compile_step(m0)
  need0 = compiled_bytes(c0)
  if need0 <= limit:
    return Plan(m0, c0, need0, limit, where, None)
  counts = [m for m in range(1, batch + 1) if batch % m == 0 and m > m0]
  if not counts:
    raise MemoryPlanError(
        f"memory: the {what}step at batch {batch} with {m0} micro-batch(es) needs {fmt_bytes(need0)}, more than "
        f"{fmt_bytes(limit)} ({where}); it already runs one sample per slice",
        need_bytes=need0, limit_bytes=limit, min_need_bytes=need0)
  m_max = counts[-1]
  c_max = compile_step(m_max)
  need_max = compiled_bytes(c_max)
  if need_max > limit:
    raise MemoryPlanError(
        f"memory: the {what}step at batch {batch} needs {fmt_bytes(need0)} with {m0} micro-batch(es) and "
        f"{fmt_bytes(need_max)} with {m_max} (one sample per slice), more than {fmt_bytes(limit)} ({where})",
        need_bytes=need0, limit_bytes=limit, min_need_bytes=need_max)
  # need(M) ~ a + c / M (the state is fixed, one slice's activations shrink as 1 / M).
  c = (need0 - need_max) / (1.0 / m0 - 1.0 / m_max)
  a = need_max - c / m_max
  predicted = [m for m in counts[:-1] if a + c / m <= limit]
  chosen, compiled, need = m_max, c_max, need_max
  for m in predicted:  # ascending; the first that compiles under the limit
    cm = compile_step(m)
    nm = compiled_bytes(cm)
    if nm <= limit:
      chosen, compiled, need = m, cm, nm
      break
  note = (f"memory: the {what}step at batch {batch} needs {fmt_bytes(need0)} with {m0} micro-batch(es), more than "
          f"{fmt_bytes(limit)} ({where}); training with num_microbatches={chosen} ({batch // chosen} sample(s) per "
          f"slice, {fmt_bytes(need)}), the same update")
  return Plan(chosen, compiled, need, limit, where, note)
