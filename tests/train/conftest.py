"""Training tests share a persistent XLA compilation cache (in-process and subprocesses)."""
from __future__ import annotations

import jax

from train_helpers import CACHE_ENV

jax.config.update("jax_compilation_cache_dir", CACHE_ENV["JAX_COMPILATION_CACHE_DIR"])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
