"""Training: state, pure train step, sharding, checkpoints, logs and the loop.

  TrainState, create_state                  state.py
  Setup, fingerprint                        setup.py   (config -> model, grid, optimiser, ...)
  train_step, make_train_step, loss_fn      step.py    (pure; axis_name for pmap / shard_map)
  make_mesh, host_batch_to_global, ...      sharding.py
  Checkpointer                              checkpoint.py
  MetricsLogger, EventWriter, read_events   logging.py
  make_loader                               data.py
  train                                     loop.py    (the entry point's body)
"""
from __future__ import annotations

from uniinter_jax.train.setup import Setup, fingerprint, fingerprint_diff, model_config
from uniinter_jax.train.state import TrainState, create_state
from uniinter_jax.train.step import DEVICE_KEYS, loss_fn, make_train_step, train_step

__all__ = ["DEVICE_KEYS", "Setup", "TrainState", "create_state", "fingerprint", "fingerprint_diff", "loss_fn",
           "make_train_step", "model_config", "train_step"]
