"""Denoiser forward pass: normalisation, conditioning, jit, bf16, remat, dropout, regression,
and numerical parity with the official PyTorch UNet4D (stored reference logits)."""
from __future__ import annotations

import dataclasses
import functools
import importlib.util
import pathlib
import re

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from absl.testing import parameterized

from models_helpers import MICRO, make_inputs
from uniinter_jax.models import (Denoiser, ModelConfig, fold_motion, fold_uiv, get_preset,
                                 init_params, unfold_motion)
from uniinter_jax.models.convert import module_map, variables_from_torch, variables_to_torch
from uniinter_jax.models.skip import JointwiseSkip

DATA = pathlib.Path(__file__).parent / "data"


@functools.partial(jax.jit, static_argnames=("config", "train", "return_logits"))
def _apply(config, variables, x_t, t, uiv, text, rngs=None, *, train=False, return_logits=False):
  return Denoiser(config).apply(variables, x_t, t, uiv, text, train=train,
                                return_logits=return_logits, rngs=rngs)


def apply(config, variables, inputs, **kw):
  """Jitted Denoiser(config).apply(variables, *inputs, train=False, **kw)."""
  return _apply(config, variables, *inputs, **kw)


class ForwardTest(parameterized.TestCase):

  @chex.variants(with_jit=True, without_jit=True)
  def test_output_is_a_voxel_distribution_and_jit_agrees_with_eager(self):
    variables = init_params(MICRO, jax.random.key(0))
    inputs = make_inputs(MICRO, 2)
    fn = lambda v, *a: Denoiser(MICRO).apply(v, *a, train=False)
    out = self.variant(fn)(variables, *inputs)
    assert out.shape == (2, 2, 4, 8, 8, 8) and out.dtype == jnp.float32
    np.testing.assert_allclose(out.sum(axis=(3, 4, 5)), 1.0, rtol=1e-5)
    assert float(out.min()) > 0.0
    np.testing.assert_allclose(out, apply(MICRO, variables, inputs), rtol=1e-5, atol=1e-8)


def test_tiny_preset_forward_sums_to_one():
  cfg = get_preset("tiny")
  variables = init_params(cfg, jax.random.key(0))
  out = apply(cfg, variables, make_inputs(cfg, 1))
  assert out.shape == (1, 16, 22, 16, 16, 16)
  np.testing.assert_allclose(out.sum(axis=(3, 4, 5)), 1.0, rtol=1e-5)


def test_logits_path_softmaxes_to_the_output(micro_variables):
  inputs = make_inputs(MICRO, 2)
  logits = apply(MICRO, micro_variables, inputs, return_logits=True)
  probs = apply(MICRO, micro_variables, inputs)
  flat = logits.reshape(2, 2, 4, -1)
  np.testing.assert_allclose(jax.nn.softmax(flat, -1).reshape(probs.shape), probs, rtol=1e-5, atol=1e-9)
  np.testing.assert_allclose(jnp.exp(jax.nn.log_softmax(flat, -1)).reshape(probs.shape), probs,
                             rtol=1e-4, atol=1e-9)


def test_the_condition_and_t_matter(micro_variables):
  x_t, t, uiv, text = make_inputs(MICRO, 2)
  base = apply(MICRO, micro_variables, (x_t, t, uiv, text), return_logits=True)

  def changed(out):
    return float(jnp.max(jnp.abs(out - base))) > 1e-4

  uiv2 = uiv.at[:, :, 2:5, 2:5, 2:5, 1].set(1.0)
  assert changed(apply(MICRO, micro_variables, (x_t, t, uiv2, text), return_logits=True))
  assert changed(apply(MICRO, micro_variables, (x_t, t, uiv, text + 1.0), return_logits=True))
  assert changed(apply(MICRO, micro_variables, (x_t, t + 37, uiv, text), return_logits=True))
  assert changed(apply(MICRO, micro_variables, (x_t * 2 + 1, t, uiv, text), return_logits=True))
  # Samples do not talk to each other: changing sample 1 leaves sample 0 alone.
  out = apply(MICRO, micro_variables, (x_t, t, uiv.at[1].set(0.0), text), return_logits=True)
  np.testing.assert_allclose(out[0], base[0], rtol=1e-5, atol=1e-6)
  assert float(jnp.max(jnp.abs(out[1] - base[1]))) > 1e-4


def test_bfloat16_agrees_with_float32(micro_variables):
  inputs = make_inputs(MICRO, 2)
  f32 = apply(MICRO, micro_variables, inputs, return_logits=True)
  bf16_cfg = MICRO.replace(dtype="bfloat16")
  bf16 = apply(bf16_cfg, micro_variables, inputs, return_logits=True)
  assert bf16.dtype == jnp.float32  # logits and softmax in float32
  scale = float(jnp.max(jnp.abs(f32)))
  np.testing.assert_allclose(bf16, f32, atol=0.05 * scale)
  probs32 = apply(MICRO, micro_variables, inputs)
  probs16 = apply(bf16_cfg, micro_variables, inputs)
  np.testing.assert_allclose(probs16.sum(axis=(3, 4, 5)), 1.0, rtol=1e-5)
  np.testing.assert_allclose(probs16, probs32, rtol=0.1, atol=1e-4)


def _loss_grads(config, variables, inputs):
  def loss(v):
    return jnp.mean(apply(config, v, inputs, return_logits=True) ** 2)
  return jax.jit(jax.value_and_grad(loss))(variables)


def test_remat_and_chunked_attention_give_the_same_outputs_and_gradients():
  """remat + query-chunked attention (100 queries per block) against the plain model.
  (chunked_attention alone is compared with the reference in test_models_attention.py.)"""
  one_level = MICRO.replace(widths=(8,), blocks_per_level=(1,), attention_levels=(0,),
                            cond_widths=(8, 16))  # attention over 8^3 = 512 and 4^3 tokens
  variables = init_params(one_level, jax.random.key(0))
  inputs = make_inputs(one_level, 2)
  ref_loss, ref_grads = _loss_grads(one_level.replace(attention_impl="xla"), variables, inputs)
  cfg = one_level.replace(remat=True, attention_impl="chunked", attention_chunk_size=100)
  loss, grads = _loss_grads(cfg, variables, inputs)
  np.testing.assert_allclose(loss, ref_loss, rtol=1e-5)
  chex.assert_trees_all_close(grads, ref_grads, rtol=1e-4, atol=1e-6)
  # remat really wraps the blocks: one checkpoint per residual / attention block.
  count = lambda c: len(re.findall(r"\b(?:checkpoint|remat\d*)\[", str(jax.make_jaxpr(
      lambda v: Denoiser(c).apply(v, *inputs, train=False))(variables))))
  # 4 residual + 3 attention blocks; the chunked attention at 8^3 adds its own block checkpoint.
  assert count(cfg.replace(remat=False)) == 1 and count(cfg) == 1 + 7


def test_multi_head_changes_attention_but_not_parameters(micro_variables):
  inputs = make_inputs(MICRO, 2)
  two_heads = MICRO.replace(num_heads=2)
  assert jax.tree_util.tree_structure(init_params(two_heads, jax.random.key(0))) == \
      jax.tree_util.tree_structure(micro_variables)
  a = apply(MICRO, micro_variables, inputs, return_logits=True)
  b = apply(two_heads, micro_variables, inputs, return_logits=True)
  assert float(jnp.max(jnp.abs(a - b))) > 1e-5


def test_dropout_needs_train_and_a_key(micro_variables):
  cfg = MICRO.replace(dropout=0.5)
  inputs = make_inputs(cfg, 2)
  eval_a = apply(cfg, micro_variables, inputs)
  np.testing.assert_array_equal(eval_a, apply(cfg, micro_variables, inputs))
  np.testing.assert_allclose(eval_a, apply(MICRO, micro_variables, inputs), rtol=1e-6)
  train = lambda seed: apply(cfg, micro_variables, inputs, train=True,
                             rngs={"dropout": jax.random.key(seed, impl="rbg")})
  np.testing.assert_array_equal(train(1), train(1))
  assert not np.allclose(train(1), train(2))
  assert not np.allclose(train(1), eval_a)


def test_bad_inputs_raise_naming_the_argument(micro_variables):
  x_t, t, uiv, text = make_inputs(MICRO, 2)
  cases = {
      "x_t": (x_t[:, :1], t, uiv, text),
      "t": (x_t, t[:1], uiv, text),
      "uiv": (x_t, t, uiv[..., :2], text),
      "text": (x_t, t, uiv, text[:, :3]),
  }
  for name, args in cases.items():
    with pytest.raises(ValueError, match=f"Denoiser: {name} must have shape"):
      apply(MICRO, micro_variables, args)


def test_fold_orders_match_the_official_views():
  x = jnp.arange(2 * 3 * 4 * 2 * 2 * 2).reshape(2, 3, 4, 2, 2, 2).astype(jnp.float32)
  folded = fold_motion(x)
  # channel t * K + k, as torch's x.view(B, T * K, X, Y, Z)
  np.testing.assert_array_equal(folded[1, 0, 1, 1, 2 * 4 + 3], x[1, 2, 3, 0, 1, 1])
  np.testing.assert_array_equal(unfold_motion(folded, 3, 4), x)
  u = jnp.arange(2 * 3 * 2 * 2 * 2 * 3).reshape(2, 3, 2, 2, 2, 3).astype(jnp.float32)
  # channel c * T + t, as torch's cond.permute(0, 5, 1, 2, 3, 4).view(B, 3 * T, X, Y, Z)
  np.testing.assert_array_equal(fold_uiv(u)[1, 1, 0, 1, 2 * 3 + 1], u[1, 1, 1, 0, 1, 2])


# ============================================================================ regression
REG = MICRO.replace(representation="regression")


def test_regression_representation_shapes_and_conditioning():
  variables = init_params(REG, jax.random.key(0))
  x_t, t, uiv, text = make_inputs(REG, 2)
  assert x_t.shape == (2, 2, 4, 3)
  out = apply(REG, variables, (x_t, t, uiv, text))
  assert out.shape == (2, 2, 4, 3) and out.dtype == jnp.float32
  for args in ((x_t + 0.5, t, uiv, text), (x_t, t + 100, uiv, text),
               (x_t, t, uiv.at[:, :, 1:4, 1:4, 1:4, 2].set(1.0), text), (x_t, t, uiv, text - 1.0)):
    assert float(jnp.max(jnp.abs(apply(REG, variables, args) - out))) > 1e-5
  with pytest.raises(ValueError, match="return_logits"):
    apply(REG, variables, (x_t, t, uiv, text), return_logits=True)
  with pytest.raises(ValueError, match="x_t must have shape"):
    apply(REG, variables, (jnp.zeros((2, 2, 4, 8, 8, 8)), t, uiv, text))


# ============================================================================ official parity
def _load_parity_module():
  spec = importlib.util.spec_from_file_location("make_official_parity", DATA / "make_official_parity.py")
  mod = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(mod)
  return mod


def test_matches_official_pytorch_unet4d_logits():
  """Official UNet4D (base width 8, T = 4, t_dim = 16, 16^3), weights from a seeded numpy RNG,
  logits recorded with PyTorch by tests/models/data/make_official_parity.py."""
  gen = _load_parity_module()
  ref = np.load(DATA / "official_unet4d_parity.npz")
  cfg = ModelConfig(grid_shape=(16, 16, 16), num_frames=4, widths=(8, 16, 32, 64),
                    cond_widths=(8, 16, 32, 64, 128), time_dim=16)
  zeros = jax.tree_util.tree_map(lambda s: np.zeros(s.shape, np.float32),
                                 jax.eval_shape(lambda k: init_params(cfg, k), jax.random.key(0)))
  shapes = {k: v.shape for k, v in variables_to_torch(zeros, cfg).items()}
  variables = variables_from_torch(gen.fill_state_dict(shapes), cfg)
  assert sum(int(np.prod(s)) for s in shapes.values()) == int(ref["num_params"])
  x, cond, text, t, idx = gen.make_inputs()
  logits = jax.jit(lambda v, *a: Denoiser(cfg).apply(v, *a, train=False, return_logits=True))(
      variables, jnp.asarray(x), jnp.asarray(t, jnp.int32), jnp.asarray(cond), jnp.asarray(text))
  np.testing.assert_array_equal(idx, ref["idx"])
  np.testing.assert_allclose(np.asarray(logits).reshape(-1)[idx], ref["logits"], rtol=1e-4, atol=1e-4)
  probs = jax.nn.softmax(logits.reshape(2, 4, 22, -1), -1)
  np.testing.assert_allclose(np.asarray(probs).reshape(-1)[idx], ref["probs"], rtol=1e-3, atol=1e-9)


def test_torch_conversion_round_trip_and_official_names(micro_variables):
  cfg = get_preset("paper")
  names = {f"{tn}.{suffix}" for tn, _, _ in module_map(cfg) for suffix in ("weight", "bias")}
  assert len(names) == 224
  for n in ("t_embed.proj.0.weight", "cond_proj.conv.3.bias", "cond_proj.downsample4.0.weight",
            "enc1.0.shortcut.weight", "enc1.1.conv.weight", "enc2.1.qkv.weight", "enc4.2.conv.bias",
            "bneck.1.proj.weight", "bneck.2.t_proj.weight", "dec4.2.conv.weight", "dec1.1.conv.weight",
            "out.weight"):
    assert n in names, n
  assert "enc1.1.qkv.weight" not in names and "dec1.1.qkv.weight" not in names
  micro_official = MICRO.replace(attention_levels=(1,))
  sd = variables_to_torch(micro_variables, micro_official)
  back = variables_from_torch({"module." + k: v for k, v in sd.items()}, micro_official)
  chex.assert_trees_all_equal(jax.tree_util.tree_map(np.asarray, back), jax.tree_util.tree_map(np.asarray, dict(micro_variables)))
  bad = dict(sd)
  bad["out.weight"] = bad["out.weight"][:, :4]
  with pytest.raises(ValueError, match="out_conv/conv/kernel must have shape"):
    variables_from_torch(bad, micro_official)
  with pytest.raises(ValueError, match="official UNet4D layout"):
    module_map(MICRO.replace(blocks_per_level=(2, 1)))


def test_softmax_only_leaves_out_the_out_conv_bias_and_keeps_the_softmax():
  """softmax_only=True: with matmul convolutions the logits lack out_conv's bias, a constant per
  (t, k), so their softmax over the voxels is the true one, after either blend of a jointwise skip
  too (its gate is one number per channel); with XLA's convolutions the logits are the true ones.
  The probabilities (the sampler's call, folded or not) are the true logits' softmax."""
  cfg = dataclasses.replace(MICRO, conv_impl="matmul")
  variables = init_params(cfg, jax.random.key(0))
  bias = 3.0 + jnp.arange(cfg.motion_channels, dtype=jnp.float32)  # large, distinct per channel
  variables["params"]["out_conv"]["conv"]["bias"] = bias
  inputs = make_inputs(cfg, 2)
  x_folded = fold_motion(inputs[0])

  def logits(config, **kw):
    return Denoiser(config).apply(variables, x_folded, *inputs[1:], train=False, return_logits=True,
                                  channels_last=True, **kw)

  full, free = logits(cfg), logits(cfg, softmax_only=True)
  np.testing.assert_allclose(full - free, jnp.broadcast_to(bias, full.shape), rtol=1e-5, atol=1e-5)
  sm = lambda a: jax.nn.softmax(a, axis=(1, 2, 3))  # noqa: E731
  np.testing.assert_allclose(sm(free), sm(full), rtol=1e-4, atol=1e-7)
  probs = Denoiser(cfg).apply(variables, *inputs, train=False, softmax_only=True)
  np.testing.assert_allclose(probs, Denoiser(cfg).apply(variables, *inputs, train=False), rtol=1e-4, atol=1e-7)
  xla = dataclasses.replace(cfg, conv_impl="xla")
  np.testing.assert_array_equal(logits(xla, softmax_only=True), logits(xla))
  for mode in ("logits", "mixture"):
    skip = dataclasses.replace(cfg, input_skip="jointwise", input_skip_blend=mode)
    skip_vars = init_params(skip, jax.random.key(0))
    skip_vars["params"]["out_conv"]["conv"]["bias"] = bias
    # a U-Net with a say of its own, and a skip half open on some channels (x_t of unit scale)
    skip_vars["params"]["out_conv"]["conv"]["kernel"] = 0.3 * jax.random.normal(
        jax.random.key(5), skip_vars["params"]["out_conv"]["conv"]["kernel"].shape)
    x_skip = x_folded.at[:, 1, 2, 1, :3].add(8.0)
    _, unet_weight = JointwiseSkip(3).apply({"params": skip_vars["params"]["input_skip"]}, x_skip, inputs[1])
    assert 0.0 < float(jnp.max(1.0 - unet_weight)) < 1.0  # where the two paths mix

    def skip_out(**kw):
      return Denoiser(skip).apply(skip_vars, x_skip, *inputs[1:], train=False, channels_last=True, **kw)

    true = skip_out(return_logits=True)
    shifted = skip_out(return_logits=True, softmax_only=True)
    if mode == "logits":  # (1 - gate) * bias is left out (the mixture's logits are normalised) ...
      assert float(jnp.max(jnp.abs(true - shifted))) > 0.1
    np.testing.assert_allclose(sm(shifted), sm(true), rtol=1e-4, atol=1e-7)  # ... and the softmax kept
    np.testing.assert_allclose(skip_out(), sm(true), rtol=1e-4, atol=1e-7)
    np.testing.assert_allclose(Denoiser(skip).apply(skip_vars, unfold_motion(x_skip, cfg.num_frames, cfg.num_joints),
                                                    *inputs[1:], train=False),
                               unfold_motion(sm(true), cfg.num_frames, cfg.num_joints), rtol=1e-4, atol=1e-7)
  reg = dataclasses.replace(MICRO, representation="regression")
  reg_inputs = make_inputs(reg, 1)
  with pytest.raises(ValueError, match="softmax_only=True needs representation='heatmap'"):
    Denoiser(reg).init(jax.random.key(0), *reg_inputs, train=False, softmax_only=True)
