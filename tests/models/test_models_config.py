"""ModelConfig validation, presets, exact parameter counts (jax.eval_shape, no allocation)."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import pytest

from uniinter_jax.models import (Denoiser, ModelConfig, abstract_params, count_params, get_preset,
                                 input_shapes, preset_names)


def test_preset_names_and_unknown_name_error():
  assert preset_names() == ("paper", "paper_w16", "small", "tiny")
  with pytest.raises(ValueError, match="paper, paper_w16, small, tiny"):
    get_preset("huge")
  with pytest.raises(ValueError, match="unknown ModelConfig field"):
    get_preset("tiny", width=3)


def test_config_is_hashable_static_jit_argument():
  cfg = get_preset("tiny")
  assert hash(cfg) == hash(get_preset("tiny")) and cfg == get_preset("tiny")
  assert cfg != cfg.replace(dtype="bfloat16")

  f = jax.jit(lambda x, config: x * config.num_frames, static_argnums=1)
  assert float(f(jnp.ones(()), cfg)) == 16.0


def test_from_dict_and_ml_collections():
  import ml_collections
  cd = ml_collections.ConfigDict({"widths": [16, 32], "blocks_per_level": [1, 1],
                                  "attention_levels": [1], "cond_widths": [16, 32, 64],
                                  "grid_shape": [16, 16, 16], "num_frames": 16, "time_dim": 64,
                                  "regression_hidden": 128})
  assert ModelConfig.from_dict(cd) == get_preset("tiny")
  assert ModelConfig.from_dict(cd.to_dict()) == get_preset("tiny")
  with pytest.raises(ValueError, match="unknown field.*'width'"):
    ModelConfig.from_dict({"width": 3})


def test_lists_are_normalised_to_tuples():
  cfg = ModelConfig(grid_shape=[48, 48, 48], widths=[128, 256, 512, 1024],
                    cond_widths=[128, 256, 512, 1024, 2048], attention_levels=[1, 2, 3],
                    blocks_per_level=[1, 1, 1, 1])
  assert cfg == get_preset("paper")
  hash(cfg)


@pytest.mark.parametrize("changes, field", [
    (dict(widths=(128, 256, 512)), "blocks_per_level"),
    (dict(cond_widths=(128, 256)), "cond_widths"),
    (dict(grid_shape=(40, 48, 48)), "grid_shape"),
    (dict(widths=(12, 256, 512, 1024)), "widths"),
    (dict(num_heads=3), "num_heads"),
    (dict(attention_levels=(4,)), "attention_levels"),
    (dict(representation="points"), "representation"),
    (dict(dtype="float16"), "dtype"),
    (dict(attention_impl="ring"), "attention_impl"),
    (dict(num_frames=3), "num_frames \\* num_joints"),
    (dict(time_dim=7), "time_dim"),
    (dict(dropout=1.0), "dropout"),
])
def test_invalid_configs_raise_naming_the_field(changes, field):
  with pytest.raises(ValueError, match=f"ModelConfig.{field}"):
    ModelConfig(**changes)


def test_paper_level_shapes():
  assert get_preset("paper").level_shapes == ((48,) * 3, (24,) * 3, (12,) * 3, (6,) * 3, (3,) * 3)


@pytest.mark.parametrize("name, expected", [
    ("paper", 764_205_392),
    ("paper_w16", 14_113_392),
    ("small", 12_546_528),
    ("tiny", 1_086_400),
])
def test_exact_parameter_counts(name, expected):
  n = count_params(abstract_params(get_preset(name)))
  assert n == expected
  if name == "paper":
    assert abs(n - 764e6) / 764e6 < 0.05


def test_paper_layers_match_the_official_unet4d():
  """Kernel shapes of the official UNet4D (t_dim = 512), layer by layer."""
  p = abstract_params(get_preset("paper"))["params"]
  shape = lambda *path: tuple(_get(p, path).shape)
  assert shape("embed", "time_fc1", "linear", "kernel") == (512, 512)
  assert shape("embed", "text_proj", "linear", "kernel") == (512, 512)
  assert shape("cond", "stem_conv", "conv", "kernel") == (3, 3, 3, 120, 128)
  assert shape("cond", "stem_proj", "linear", "kernel") == (128, 128)
  for i, (cin, cout) in enumerate([(128, 256), (256, 512), (512, 1024), (1024, 2048)], start=1):
    assert shape("cond", f"down{i}_conv", "conv", "kernel") == (5, 5, 5, cin, cout)
    assert shape("cond", f"down{i}_norm", "norm", "scale") == (cout,)
  assert shape("enc0_res0", "norm1", "norm", "scale") == (880,)
  assert shape("enc0_res0", "conv1", "conv", "kernel") == (3, 3, 3, 880, 128)
  assert shape("enc0_res0", "shortcut", "linear", "kernel") == (880, 128)
  assert shape("enc0_res0", "time_film", "linear", "kernel") == (512, 256)
  assert shape("enc0_res0", "cond_film", "linear", "kernel") == (128, 256)
  assert "enc0_attn0" not in p and "dec0_attn0" not in p
  assert shape("enc1_attn0", "qkv", "linear", "kernel") == (256, 768)
  assert shape("enc3_down", "down", "conv", "kernel") == (3, 3, 3, 1024, 1024)
  assert shape("mid_res0", "cond_film", "linear", "kernel") == (2048, 2048)
  assert "shortcut" not in p["mid_res0"] and "mid_res1" in p and "mid_attn0" in p
  assert shape("dec3_res0", "conv1", "conv", "kernel") == (3, 3, 3, 2048, 1024)
  assert shape("dec2_res0", "conv1", "conv", "kernel") == (3, 3, 3, 1536, 512)
  assert shape("dec1_res0", "conv1", "conv", "kernel") == (3, 3, 3, 768, 256)
  assert shape("dec1_res0", "cond_film", "linear", "kernel") == (512, 512)
  assert shape("dec0_res0", "conv1", "conv", "kernel") == (3, 3, 3, 384, 128)
  assert shape("dec0_res0", "cond_film", "linear", "kernel") == (256, 256)
  assert shape("dec0_up", "up", "conv", "kernel") == (3, 3, 3, 128, 128)
  assert shape("out_conv", "conv", "kernel") == (3, 3, 3, 128, 880)


def _get(tree, path):
  for k in path:
    tree = tree[k]
  return tree


@pytest.mark.parametrize("name", ["paper", "paper_w16", "small", "tiny"])
@pytest.mark.parametrize("representation", ["heatmap", "regression"])
def test_output_shapes_for_every_preset(name, representation):
  cfg = get_preset(name, representation=representation)
  shapes = input_shapes(cfg, batch_size=2)
  params = abstract_params(cfg)
  out = jax.eval_shape(
      lambda v, x, t, u, txt: Denoiser(cfg).apply(v, x, t, u, txt, train=False), params,
      shapes["x_t"], shapes["t"], shapes["uiv"], shapes["text"])
  assert out.shape == shapes["x_t"].shape and out.dtype == jnp.float32


def test_bfloat16_keeps_float32_params():
  params = abstract_params(get_preset("tiny", dtype="bfloat16"))
  assert {leaf.dtype for leaf in jax.tree_util.tree_leaves(params)} == {jnp.dtype("float32")}
