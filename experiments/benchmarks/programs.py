"""The one builder every benchmark suite measures: the trainer's and the sampler's own programs.

`build(scale, batch, **overrides)` is the `unified` training config at a benchmark scale (its
own model; `paper_w16`: the paper config with that preset), the synthetic data and the hash
text encoder; everything else is the config's default, so the 'auto' implementation switches
resolve as the trainer resolves them (`run.setup.implementation`). Overrides name ModelConfig fields (the faithful reference
path: conv_impl='xla', attention_impl='xla') or `loss_fused`.
`step_program` compiles `make_train_step` with the state donated, as the trainer does, and
`ddim_program` one DDIM sample through `generate.sample_joints`, the sampler's own path.
"""
from __future__ import annotations

import dataclasses
import time

# benchmark scale -> (config scale, model preset)
SCALES = {"paper_w16": ("paper", "paper_w16"), "paper": ("paper", "paper"), "small": ("small", "small"),
          "tiny": ("tiny", "tiny")}


def build(scale: str, batch: int, *, loss_fused: bool | None = None, **model_overrides):
  """(setup, config, implementation) of the `unified` config at `scale` (see the module docstring)."""
  from experiments.configs import base
  from uniinter_jax.models import get_preset
  from uniinter_jax.run import Setup
  from uniinter_jax.run.setup import implementation, model_config
  if scale not in SCALES:
    raise ValueError(f"scale: expected one of {tuple(SCALES)}, got {scale!r}")
  config_scale, preset = SCALES[scale]
  config = base.get_config("unified", config_scale)
  # the config's own model where the scale is a config's (tiny: the recipe's skip and blend);
  # paper_w16, the benchmark's width-16 model, is the preset as the official UNet4D narrowed
  model = model_config(config) if preset == config_scale else get_preset(preset)
  for k, v in dataclasses.asdict(model.replace(**model_overrides) if model_overrides else model).items():
    config.model[k] = v
  config.train.batch_size = batch
  config.data.text_encoder = "hash"
  if loss_fused is not None:
    config.loss.fused = bool(loss_fused)
  return Setup.from_config(config), config, implementation(config)


def one_batch(config, batch: int) -> dict:
  """One batch of `batch` samples from the config's loader: the arrays the step reads."""
  from uniinter_jax.run import data as data_lib
  from uniinter_jax.train.step import DEVICE_KEYS
  loader, _ = data_lib.make_loader(config, batch_size=batch)
  try:
    host = next(loader)
  finally:
    loader.close()
  return {k: host[k] for k in DEVICE_KEYS if k in host}


def step_program(setup, config, impl, batch: int):
  """(state, batch, compiled step, compile seconds): the initial train state, one batch of the
  config's loader and `make_train_step` with the implementation's micro-batches, jitted with
  the state donated, lowered and compiled (timed together)."""
  import jax
  from uniinter_jax.run import create_state
  from uniinter_jax.train import make_train_step
  state = jax.jit(lambda: create_state(setup, 0))()
  b = one_batch(config, batch)
  fn = jax.jit(make_train_step(setup, num_microbatches=impl["num_microbatches"]), donate_argnums=0)
  t0 = time.perf_counter()
  compiled = fn.lower(state, b).compile()
  return state, b, compiled, time.perf_counter() - t0


def ddim_program(setup, ddim_steps: int, return_compiled: bool = False, batch: int = 1, eta: float = 0.0,
                 softmax_of_logits: bool = False, variables=None):
  """(compile seconds, run): one DDIM sample of `ddim_steps` denoiser calls at `eta` with `setup`'s
  model (initial parameters, empty conditions), decoded to joints, jitted as one scan: the
  sampler's own path (`generate.sample_joints`, what `Generator.sample` runs per chunk of `batch`
  (window, sample) pairs; eta > 0 draws a noise volume every step); run() samples and blocks.
  return_compiled: also the compiled program, (compile seconds, run, compiled).
  softmax_of_logits: the reference denoiser output (`models.make_denoise_fn`).
  variables: the Denoiser's (e.g. a trained run's; default: the initial parameters)."""
  import jax
  import jax.numpy as jnp
  from uniinter_jax.generate import sample_joints
  from uniinter_jax.models import Denoiser, init_params
  cfg = setup.model
  variables = init_params(cfg, jax.random.key(0)) if variables is None else variables
  g = tuple(cfg.grid_shape)
  uiv = jnp.zeros((batch, cfg.num_frames) + g + (3,), jnp.float32)
  text = jnp.zeros((batch, cfg.text_dim), jnp.float32)

  def sample(variables, uiv, text, key):
    return sample_joints(setup, Denoiser(cfg), variables, uiv, text, key, num_steps=ddim_steps, eta=float(eta),
                         softmax_of_logits=softmax_of_logits)

  t0 = time.perf_counter()
  compiled = jax.jit(sample).lower(variables, uiv, text, jax.random.key(1)).compile()
  compile_s = time.perf_counter() - t0
  run = lambda: jax.block_until_ready(compiled(variables, uiv, text, jax.random.key(1)))  # noqa: E731
  return (compile_s, run, compiled) if return_compiled else (compile_s, run)
