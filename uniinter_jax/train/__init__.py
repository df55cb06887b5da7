"""Training: the pure train step, sharding, memory planning, logs and the loop.

  train_step, make_train_step, loss_fn      step.py    (pure; axis_name for pmap / shard_map)
  make_mesh, host_batch_to_global, ...      sharding.py
  plan, MemoryPlanError                     memory.py
  MetricsLogger, EventWriter, read_events   logging.py
  train                                     loop.py    (the entry point's body)

The config's objects, the state and the checkpoints it trains are in `uniinter_jax.run`.
"""
from __future__ import annotations

from uniinter_jax.train.step import DEVICE_KEYS, loss_fn, make_train_step, train_step

__all__ = ["DEVICE_KEYS", "loss_fn", "make_train_step", "train_step"]
