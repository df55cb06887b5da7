"""The training state pytree: parameters, optimiser state, EMA parameters, step, rng."""
from __future__ import annotations

from typing import Any

import flax
import jax
import jax.numpy as jnp

from uniinter_jax.models import init_params
from uniinter_jax.run.setup import Setup


@flax.struct.dataclass
class TrainState:
  """A pytree (every field is an array leaf or a tree of them).

  params: the denoiser's {'params': ...} variables.
  opt_state: the optax state of `setup.tx`.
  ema_params: exponential moving average of params (decay `optim.ema_decay`, or the power EMA
    of `optim.ema="power"`: `setup.ema_decay_at`).
  step: int32 scalar, number of updates applied.
  rng: uint32[2] raw PRNG key; step randomness is fold_in(rng, step) and the sample id.
  """
  params: Any
  opt_state: Any
  ema_params: Any
  step: jax.Array
  rng: jax.Array


def create_state(setup: Setup, seed: int | jax.Array) -> TrainState:
  """A fresh state (pure: wrap in jax.jit with out_shardings, or jax.eval_shape)."""
  key = jax.random.PRNGKey(seed) if isinstance(seed, int) else seed
  init_key, rng = jax.random.split(key)
  params = init_params(setup.model, init_key)
  return TrainState(params=params, opt_state=setup.tx.init(params),
                    ema_params=jax.tree_util.tree_map(jnp.copy, params),
                    step=jnp.zeros((), jnp.int32), rng=rng)
