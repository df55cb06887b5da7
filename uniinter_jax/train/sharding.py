"""Data-parallel sharding: a 1-D ('data',) mesh of all devices, state replicated, batch split.

Works for 1..N devices and for several processes (each feeds its own shard of the global
batch; `host_batch_to_global` assembles the global jax.Array).
"""
from __future__ import annotations

import os

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from uniinter_jax.train.step import DEVICE_KEYS

AXIS = "data"


def maybe_initialize_distributed(coordinator: str | None = None, num_processes: int | None = None,
                                 process_id: int | None = None) -> bool:
  """Calls jax.distributed.initialize when a multi-process run is asked for.

  Arguments fall back to $JAX_COORDINATOR_ADDRESS, $JAX_NUM_PROCESSES, $JAX_PROCESS_ID.
  Returns True when it initialised (num_processes > 1).
  """
  coordinator = coordinator or os.environ.get("JAX_COORDINATOR_ADDRESS") or None
  if num_processes is None and os.environ.get("JAX_NUM_PROCESSES"):
    num_processes = int(os.environ["JAX_NUM_PROCESSES"])
  if process_id is None and os.environ.get("JAX_PROCESS_ID"):
    process_id = int(os.environ["JAX_PROCESS_ID"])
  if not num_processes or num_processes <= 1:
    return False
  if coordinator is None or process_id is None:
    raise ValueError("distributed: num_processes > 1 needs a coordinator address and a process id "
                     "(flags --coordinator/--process_id or $JAX_COORDINATOR_ADDRESS/$JAX_PROCESS_ID)")
  jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes,
                             process_id=process_id)
  return True


def make_mesh(devices=None) -> Mesh:
  """A 1-D mesh named ('data',) over `devices` (default: all devices of all processes)."""
  devices = jax.devices() if devices is None else devices
  return Mesh(np.asarray(devices), (AXIS,))


def replicated(mesh: Mesh) -> NamedSharding:
  return NamedSharding(mesh, P())


def batch_sharding(mesh: Mesh) -> NamedSharding:
  return NamedSharding(mesh, P(AXIS))


def device_batch(batch: dict) -> dict:
  """The numeric part of a loader batch (ARRAY_KEYS + text_features + draw), int64 -> int32."""
  out = {}
  for k in DEVICE_KEYS:
    if k not in batch:
      continue
    a = np.asarray(batch[k])
    if a.dtype == np.int64:
      a = a.astype(np.int32)
    elif a.dtype == np.float64:
      a = a.astype(np.float32)
    out[k] = a
  return out


def host_batch_to_global(batch: dict, mesh: Mesh) -> dict:
  """This process's rows -> global jax.Arrays sharded over 'data' (global batch = sum of rows)."""
  sharding = batch_sharding(mesh)
  local = device_batch(batch)
  return {k: jax.make_array_from_process_local_data(sharding, v) for k, v in local.items()}


def check_batch_size(global_batch: int, mesh: Mesh) -> int:
  """Per-process batch size; the global batch must split over devices and processes."""
  n, p = mesh.devices.size, jax.process_count()
  if global_batch % n or global_batch % p:
    raise ValueError(f"train.batch_size = {global_batch} must be divisible by the device count {n} "
                     f"and the process count {p}")
  return global_batch // p
