"""Test helpers: rotations and skeleton motion (imported as `helpers`)."""
from __future__ import annotations

import contextlib

import numpy as np

from uniinter_jax import skeleton


def random_rotation(rng: np.random.Generator) -> np.ndarray:
  q = rng.normal(size=4)
  q /= np.linalg.norm(q)
  w, x, y, z = q
  return np.array([
      [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
      [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
      [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
  ])


def yaw(theta: float) -> np.ndarray:
  """Rotation about +y by `theta` radians (the official augmentation's matrix)."""
  c, s = np.cos(theta), np.sin(theta)
  return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def walking_sequence(num_frames: int = 8, seed: int = 0) -> np.ndarray:
  """f32[T, 22, 3]: the rest pose translated along a path with small joint jitter,
  expressed in its grid frame (first-frame pelvis at the origin)."""
  rng = np.random.default_rng(seed)
  rest = skeleton.rest_pose()
  t = np.arange(num_frames)[:, None, None]
  path = np.concatenate([0.03 * t, 0.0 * t, 0.02 * t], -1)
  seq = rest[None] + path + 0.01 * rng.normal(size=(num_frames, 22, 3))
  return (seq - seq[0, 0]).astype(np.float32)


def tiny_run_config(task: str = "hoi", num_frames: int = 8, **model):
  """A `task`:tiny training config shrunk to an 8^3 grid and one U-Net level, with the
  hash text encoder and 2 synthetic sequences per task (seconds to build and sample)."""
  from experiments.configs import base
  c = base.get_config(task, "tiny")
  c.model.grid_shape = (8, 8, 8)
  c.model.num_frames = num_frames
  c.model.time_dim = 32
  c.model.widths = (8,)
  c.model.blocks_per_level = (1,)
  c.model.attention_levels = ()
  c.model.cond_widths = (8, 16)
  c.model.regression_hidden = 16
  for k, v in model.items():
    c.model[k] = v
  c.diffusion.num_steps = 50
  c.data.synthetic_sequences = 2
  c.data.text_encoder = "hash"
  return c


def save_untrained_run(workdir: str, config, *, step: int, ema_offset: float = 0.0):
  """A run directory as training leaves it (config.json + an Orbax checkpoint at `step`)
  holding the initial state, its EMA weights shifted by `ema_offset`. Returns the state."""
  import os

  import jax

  from uniinter_jax.run import checkpoint as ckpt_lib
  from uniinter_jax.run.setup import Setup
  from uniinter_jax.run.state import create_state
  os.makedirs(workdir, exist_ok=True)
  with open(os.path.join(workdir, "config.json"), "w") as f:
    f.write(config.to_json_best_effort(indent=2))
  state = create_state(Setup.from_config(config), 0)
  state = state.replace(ema_params=jax.tree_util.tree_map(lambda p: p + ema_offset, state.ema_params))
  ckpt = ckpt_lib.Checkpointer(workdir, config)
  ckpt.save(step, state, {})
  ckpt.close()
  return state


@contextlib.contextmanager
def backend_compiles():
  """A list that collects one entry per XLA backend compilation while the context is open."""
  import jax
  compiles = []

  def listen(event, secs, **kw):
    if event == "/jax/core/compile/backend_compile_duration":
      compiles.append(event)
  jax.monitoring.register_event_duration_secs_listener(listen)
  try:
    yield compiles
  finally:
    jax.monitoring.unregister_event_duration_listener(listen)
