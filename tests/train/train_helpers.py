"""Helpers for the training tests: a very small config and subprocess runners."""
from __future__ import annotations

import os
import subprocess
import sys

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def small_config(**train):
  """hoi:tiny shrunk to an 8^3 grid, T = 8, batch 2, a few steps (seconds per run on CPU)."""
  from experiments.configs import base
  c = base.get_config("hoi", "tiny")
  c.model.grid_shape = (8, 8, 8)
  c.model.num_frames = 8
  c.model.time_dim = 32
  c.model.widths = (8,)  # one level: a small graph that compiles fast
  c.model.blocks_per_level = (1,)
  c.model.attention_levels = ()
  c.model.cond_widths = (8, 16)
  # the official path: with the joint-wise skip the U-Net's output conv starts at zero, so a
  # first update leaves most parameters where they were and these tests could not tell
  # agreeing paths from idle ones
  c.model.input_skip = "none"
  c.diffusion.num_steps = 50
  c.diffusion.sigma = 0.5
  c.data.synthetic_sequences = 4
  c.train.batch_size = 2
  c.train.num_steps = 4
  c.train.log_every = 1
  c.train.checkpoint_every = 2
  for k, v in train.items():
    c.train[k] = v
  return c


CACHE_ENV = {"JAX_COMPILATION_CACHE_DIR": os.path.join(os.environ.get("TMPDIR", "/tmp"), "uniinter_train_test_jax_cache"),
             "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0", "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0"}
SMALL_FLAGS = ["--config.model.grid_shape=(8, 8, 8)", "--config.model.num_frames=8", "--config.model.time_dim=32",
               "--config.model.widths=(8,)", "--config.model.blocks_per_level=(1,)",
               "--config.model.attention_levels=()", "--config.model.cond_widths=(8, 16)",
               "--config.diffusion.num_steps=50", "--config.diffusion.sigma=0.5",
               "--config.data.synthetic_sequences=4", "--config.train.batch_size=2", "--config.train.log_every=1",
               "--quiet"]


def run_python(args, *, env=None, timeout=300, cwd=REPO):
  full = dict(os.environ)
  full.update({"JAX_PLATFORMS": "cpu", "PYTHONPATH": REPO, **CACHE_ENV})
  full.update(env or {})
  return subprocess.run([sys.executable, *args], capture_output=True, text=True, env=full, cwd=cwd,
                        timeout=timeout)
