"""Argument checks shared by the library: clear errors naming the argument.

Shape and dtype checks are static and run under `jax.jit` too. Value checks
(NaN, sign) need concrete values, so they run only when the argument is not a
tracer: called eagerly, the functions raise; under `jit` the value checks are
skipped (documented at each function) because XLA cannot raise at run time.
"""
from __future__ import annotations

from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np


def is_concrete(x) -> bool:
  """True when `x` holds concrete values (not a tracer under jit/vmap/grad)."""
  return not isinstance(x, jax.core.Tracer)


def check_rank_tail(name: str, x, tail: Sequence[int | None], *, min_rank: int | None = None,
                    rank: int | None = None) -> None:
  """Checks `x.shape` ends with `tail` (None = any size) and its rank.

  Raises:
    ValueError naming `name`, the expected and the actual shape.
  """
  shape = tuple(np.shape(x))
  tail = tuple(tail)
  want = "[..., " + ", ".join("*" if d is None else str(d) for d in tail) + "]"
  if rank is not None and len(shape) != rank:
    raise ValueError(f"{name}: expected rank {rank} with shape {want}, got shape {shape}")
  need = len(tail) if min_rank is None else max(min_rank, len(tail))
  if len(shape) < need:
    raise ValueError(f"{name}: expected rank >= {need} with shape {want}, got shape {shape}")
  got_tail = shape[len(shape) - len(tail):]
  for w, g in zip(tail, got_tail):
    if w is not None and w != g:
      raise ValueError(f"{name}: expected shape {want}, got {shape}")


def check_finite(name: str, x) -> None:
  """Raises ValueError if concrete `x` has NaN or inf entries (skipped under tracing)."""
  if is_concrete(x):
    arr = np.asarray(x)
    if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
      bad = int(np.size(arr) - np.count_nonzero(np.isfinite(arr)))
      raise ValueError(f"{name}: expected finite values, got {bad} NaN/inf entries of {arr.size}")


def check_positive(name: str, value) -> None:
  """Raises ValueError if a concrete scalar `value` is not > 0."""
  if is_concrete(value):
    v = np.asarray(value)
    if v.size != 1 or not np.isfinite(v).all() or float(v) <= 0:
      raise ValueError(f"{name}: expected a finite scalar > 0, got {value!r}")


def check_mask(name: str, mask, expected_shape: Sequence[int]) -> jax.Array:
  """Checks a boolean-like mask against `expected_shape`; returns it as bool."""
  shape = tuple(np.shape(mask))
  if shape != tuple(expected_shape):
    raise ValueError(f"{name}: expected shape {tuple(expected_shape)}, got {shape}")
  return jnp.asarray(mask).astype(bool)
