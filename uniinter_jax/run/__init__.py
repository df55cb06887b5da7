"""A run's config turned into objects: what training, generation and evaluation share.

  Setup, fingerprint, model_config     setup.py       (config -> model, grid, schedule, loss, optimiser)
  make_loader, datasets, text_encoder  data.py        (config -> data and text features)
  TrainState, create_state             state.py       (the parameters, optimiser state, EMA, step)
  Checkpointer                         checkpoint.py  (Orbax checkpoints of a workdir)

Nothing here imports `uniinter_jax.train`: inference (`uniinter_jax.generate`,
`uniinter_jax.eval`) restores a run without loading the trainer.
"""
from __future__ import annotations

from uniinter_jax.run.setup import Setup, fingerprint, fingerprint_diff, model_config
from uniinter_jax.run.state import TrainState, create_state

__all__ = ["Setup", "TrainState", "create_state", "fingerprint", "fingerprint_diff", "model_config"]
