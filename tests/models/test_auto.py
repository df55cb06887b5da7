"""The 'auto' implementation switches: resolved by backend, deterministic, the same
function as the explicit choice, and the faithful path still selectable."""
from __future__ import annotations

import dataclasses
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from uniinter_jax.models import Denoiser, get_preset, init_params
from uniinter_jax.models.config import AUTO_CHOICES, ModelConfig, auto_choices
from uniinter_jax.models.unet import abstract_params

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "train"))
from train_helpers import small_config  # noqa: E402


def test_resolution_by_backend():
  cfg = get_preset("tiny")
  switches = lambda c: (c.conv_impl, c.attention_impl, c.attention_chunk_size, c.attention_key_chunk_size)
  assert switches(cfg) == ("auto",) * 4
  cpu = cfg.resolved("cpu")
  assert switches(cpu) == ("matmul", "flash", 1728, 864)
  for backend in ("gpu", "cuda", "tpu"):
    acc = cfg.resolved(backend)
    assert switches(acc) == ("xla", "chunked", 2048, 2048)
  assert cfg.resolved() == cfg.resolved(jax.default_backend())
  assert auto_choices("cpu") == AUTO_CHOICES["cpu"] and auto_choices("cpu") is not AUTO_CHOICES["cpu"]
  # explicit values are kept; a resolved config resolves to itself
  faithful = cfg.replace(conv_impl="xla", attention_impl="xla")
  r = faithful.resolved("cpu")
  assert switches(r) == ("xla", "xla", 1728, 864)
  assert cpu.is_resolved and cpu.resolved("gpu") is cpu
  # only implementation fields change
  diff = {f.name for f in dataclasses.fields(ModelConfig) if getattr(cfg, f.name) != getattr(cpu, f.name)}
  assert diff == {"conv_impl", "attention_impl", "attention_chunk_size", "attention_key_chunk_size"}


def test_chunk_size_accepts_strings_from_the_command_line_and_rejects_garbage():
  assert get_preset("tiny", attention_chunk_size="64").attention_chunk_size == 64
  with pytest.raises(ValueError, match="ModelConfig.attention_chunk_size: expected a positive int or 'auto', got 'big'"):
    get_preset("tiny", attention_chunk_size="big")
  with pytest.raises(ValueError, match="ModelConfig.attention_chunk_size"):
    get_preset("tiny", attention_chunk_size=0)
  assert get_preset("tiny", attention_key_chunk_size="96").attention_key_chunk_size == 96
  with pytest.raises(ValueError, match="ModelConfig.attention_key_chunk_size: expected a positive int or 'auto', got -1"):
    get_preset("tiny", attention_key_chunk_size=-1)
  with pytest.raises(ValueError, match="ModelConfig.conv_impl: expected one of"):
    get_preset("tiny", conv_impl="fft")


def _inputs(cfg, b=2):
  shape = cfg.grid_shape
  x_t = jax.random.normal(jax.random.key(1), (b, cfg.num_frames, cfg.num_joints) + shape)
  uiv = (jax.random.uniform(jax.random.key(2), (b, cfg.num_frames) + shape + (3,)) > 0.9).astype(jnp.float32)
  t = jnp.array([3, 700][:b])
  text = jax.random.normal(jax.random.key(3), (b, cfg.text_dim))
  return x_t, t, uiv, text


def test_auto_denoiser_is_the_explicit_choice_and_close_to_the_faithful_path():
  cfg = get_preset("tiny", num_frames=4)  # 'auto' everywhere
  backend = jax.default_backend()
  explicit = cfg.replace(**auto_choices(backend))
  faithful = cfg.replace(conv_impl="xla", attention_impl="xla")
  assert Denoiser(cfg).config == explicit  # resolved when built
  # same parameter tree whatever the switches
  trees = [jax.tree_util.tree_map(lambda a: (a.shape, a.dtype), abstract_params(c)) for c in (cfg, explicit, faithful)]
  assert trees[0] == trees[1] == trees[2]
  variables = init_params(cfg, jax.random.key(0))
  args = _inputs(cfg)
  out = {name: Denoiser(c).apply(variables, *args, train=False, return_logits=True)
         for name, c in (("auto", cfg), ("explicit", explicit), ("faithful", faithful))}
  np.testing.assert_array_equal(out["auto"], out["explicit"])  # the same program
  # vs the faithful path: float32 rounding of differently ordered sums over up to
  # 27 * 352 = 9,504 products per output, relative to the largest logit
  scale = float(jnp.max(jnp.abs(out["faithful"])))
  np.testing.assert_allclose(out["auto"], out["faithful"], atol=2e-4 * scale, rtol=0)
  assert not np.array_equal(out["auto"], out["faithful"])  # really two implementations


def test_auto_training_loss_equals_explicit_and_faithful():
  from uniinter_jax.run import Setup, create_state
  from uniinter_jax.run import data as data_lib
  from uniinter_jax.train import step as step_lib
  from uniinter_jax.run.setup import implementation

  def setup_of(**model):
    c = small_config()
    c.data.text_encoder = "hash"
    for k, v in model.items():
      if k == "fused":
        c.loss.fused = v
      else:
        c.model[k] = v
    return c, Setup.from_config(c)

  c_auto, auto = setup_of()
  choices = auto_choices(jax.default_backend())
  _, explicit = setup_of(fused=True, **choices)
  _, faithful = setup_of(fused=False, conv_impl="xla", attention_impl="xla")
  assert (auto.model, auto.loss) == (explicit.model, explicit.loss)
  assert auto.model != faithful.model and auto.loss != faithful.loss
  impl = implementation(c_auto)
  assert impl["backend"] == jax.default_backend() and impl["loss_fused"] is True
  assert impl["noise_rng"] == auto.noise_rng == ("hash" if jax.default_backend() == "cpu" else "rbg")
  assert {k: impl[k] for k in choices} == choices and impl["num_microbatches"] == 1  # 8^3 volumes are small
  loader, _ = data_lib.make_loader(c_auto, batch_size=2)
  host = next(loader)
  batch = {k: host[k] for k in step_lib.DEVICE_KEYS if k in host}
  params = create_state(auto, 0).params
  key, ids = jax.random.key(5), jnp.arange(2, dtype=jnp.int32)
  loss = {n: float(jax.jit(lambda p, b, s=s: step_lib.loss_fn(p, s, b, key, ids)[0])(params, batch))
          for n, s in (("auto", auto), ("explicit", explicit), ("faithful", faithful))}
  assert loss["auto"] == loss["explicit"]  # the same program
  # The faithful (dense) path stays selectable and trains; it draws its noise differently, so its
  # loss is compared with the fused one under the same draws in
  # tests/test_fused_loss.py::test_fused_step_loss_matches_dense_with_the_same_draws.
  assert faithful.loss.fused is False and faithful.model.conv_impl == "xla" and np.isfinite(loss["faithful"])


def test_fingerprint_ignores_the_switches():
  from uniinter_jax.run.setup import fingerprint
  c_auto = small_config()
  c_fast = small_config()
  c_fast.model.conv_impl, c_fast.model.attention_impl, c_fast.model.attention_chunk_size = "matmul", "chunked", 128
  c_flash = small_config()
  c_flash.model.attention_impl, c_flash.model.attention_key_chunk_size = "flash", 32
  c_slow = small_config()
  c_slow.model.conv_impl, c_slow.model.attention_impl, c_slow.model.attention_chunk_size = "xla", "xla", 1024
  c_slow.loss.fused, c_slow.train.num_microbatches = False, 2
  assert fingerprint(c_auto) == fingerprint(c_fast) == fingerprint(c_slow) == fingerprint(c_flash)
  c_other = small_config()
  c_other.model.widths = (16,)
  c_other.model.cond_widths = (16, 16)
  assert fingerprint(c_other) != fingerprint(c_auto)


def test_num_microbatches_auto():
  from uniinter_jax.run.setup import num_microbatches
  c = small_config()
  assert c.train.num_microbatches == "auto"
  assert num_microbatches(c, backend="cpu") == 1  # 8 * 22 * 8^3 * 4 B = 360 kB per sample
  paper = small_config()
  paper.model.grid_shape, paper.model.num_frames = (48, 48, 48), 40  # 389 MB per sample
  assert num_microbatches(paper, backend="cpu") == 2 and num_microbatches(paper, backend="gpu") == 1
  paper.model.representation = "regression"
  paper.model.input_skip = "none"
  assert num_microbatches(paper, backend="cpu") == 1
  c.train.num_microbatches = "2"  # from the command line
  assert num_microbatches(c) == 2
  for bad in (0, "many", 1.5, True):
    c.train.num_microbatches = bad
    with pytest.raises(ValueError, match="config.train.num_microbatches: expected an int >= 1 or 'auto'"):
      num_microbatches(c)


def test_noise_rng_resolves_by_backend_and_rejects_unknown_values():
  from uniinter_jax.run.setup import noise_rng
  c = small_config()
  assert c.diffusion.noise_rng == "auto"
  assert noise_rng(c, "cpu") == "hash" and noise_rng(c, "gpu") == "rbg" and noise_rng(c, "tpu") == "rbg"
  c.diffusion.noise_rng = "rbg"
  assert noise_rng(c, "cpu") == "rbg"
  del c.diffusion["noise_rng"]  # a config written before the field: the old generator
  assert noise_rng(c, "cpu") == "rbg"
  c.diffusion.noise_rng = "philox"
  with pytest.raises(ValueError, match="config.diffusion.noise_rng: expected 'auto', 'rbg' or 'hash', got 'philox'"):
    noise_rng(c, "cpu")
