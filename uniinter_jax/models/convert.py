"""Weights of the official PyTorch UNet4D <-> this implementation's Denoiser variables (pure numpy, no torch).

The official `state_dict()` names map one to one onto the Denoiser's parameters (docs/model.md lists the
table). Layouts: torch Conv3d weight [C_out, C_in, kX, kY, kZ] <-> Flax [kX, kY, kZ, C_in, C_out];
a 1x1x1 conv or Linear [C_out, C_in] <-> Dense kernel [C_in, C_out]; GroupNorm weight/bias <->
scale/bias. Only configs with the official layout convert (one residual block per level,
bottleneck Res-Attn-Res, attention at every level but the first, heatmap representation).
"""
from __future__ import annotations

from typing import Mapping

import jax
import numpy as np

from uniinter_jax.models.config import ModelConfig
from uniinter_jax.models.unet import abstract_params

# Module kinds: 'conv' (k^3 conv), 'dense1' (1x1x1 conv), 'linear', 'norm'.


def _check_official_layout(config: ModelConfig) -> None:
  num_levels = config.num_levels
  ok = (config.representation == "heatmap" and all(b == 1 for b in config.blocks_per_level)
        and config.bottleneck_blocks == 2 and config.bottleneck_attention
        and tuple(config.attention_levels) == tuple(range(1, num_levels)))
  if not ok:
    raise ValueError("convert: config must have the official UNet4D layout (heatmap, "
                     "blocks_per_level all 1, bottleneck_blocks=2 with attention, "
                     f"attention_levels=(1..L-1)); got {config}")


def _res_entries(torch_prefix: str, flax_prefix: tuple, has_shortcut: bool):
  e = [(f"{torch_prefix}.norm1", flax_prefix + ("norm1", "norm"), "norm"),
       (f"{torch_prefix}.conv1", flax_prefix + ("conv1", "conv"), "conv"),
       (f"{torch_prefix}.norm2", flax_prefix + ("norm2", "norm"), "norm"),
       (f"{torch_prefix}.conv2", flax_prefix + ("conv2", "conv"), "conv"),
       (f"{torch_prefix}.t_proj", flax_prefix + ("time_film", "linear"), "linear"),
       (f"{torch_prefix}.cond_proj", flax_prefix + ("cond_film", "linear"), "dense1")]
  if has_shortcut:
    e.append((f"{torch_prefix}.shortcut", flax_prefix + ("shortcut", "linear"), "dense1"))
  return e


def _attn_entries(torch_prefix: str, flax_prefix: tuple):
  return [(f"{torch_prefix}.norm", flax_prefix + ("norm", "norm"), "norm"),
          (f"{torch_prefix}.qkv", flax_prefix + ("qkv", "linear"), "dense1"),
          (f"{torch_prefix}.proj", flax_prefix + ("proj", "linear"), "dense1")]


def module_map(config: ModelConfig) -> list[tuple[str, tuple[str, ...], str]]:
  """(torch module name, flax module path, kind) for every parametrised official module."""
  _check_official_layout(config)
  num_levels, widths = config.num_levels, config.widths
  e = [("t_embed.proj.0", ("embed", "time_fc1", "linear"), "linear"),
       ("t_embed.proj.2", ("embed", "time_fc2", "linear"), "linear"),
       ("text_proj", ("embed", "text_proj", "linear"), "linear"),
       ("cond_proj.conv.0", ("cond", "stem_conv", "conv"), "conv"),
       ("cond_proj.conv.1", ("cond", "stem_norm", "norm"), "norm"),
       ("cond_proj.conv.3", ("cond", "stem_proj", "linear"), "dense1")]
  for i in range(1, num_levels + 1):
    e += [(f"cond_proj.downsample{i}.0", ("cond", f"down{i}_conv", "conv"), "conv"),
          (f"cond_proj.downsample{i}.1", ("cond", f"down{i}_norm", "norm"), "norm")]
  c_in = config.motion_channels
  for level in range(num_levels):
    tp = f"enc{level + 1}"
    e += _res_entries(f"{tp}.0", (f"enc{level}_res0",), c_in != widths[level])
    j = 1
    if level in config.attention_levels:
      e += _attn_entries(f"{tp}.1", (f"enc{level}_attn0",))
      j = 2
    e.append((f"{tp}.{j}.conv", (f"enc{level}_down", "down", "conv"), "conv"))
    c_in = widths[level]
  e += _res_entries("bneck.0", ("mid_res0",), False)
  e += _attn_entries("bneck.1", ("mid_attn0",))
  e += _res_entries("bneck.2", ("mid_res1",), False)
  c_in = widths[-1]
  for level in reversed(range(num_levels)):
    tp = f"dec{level + 1}"
    e += _res_entries(f"{tp}.0", (f"dec{level}_res0",), c_in + widths[level] != widths[level])
    j = 1
    if level in config.attention_levels:
      e += _attn_entries(f"{tp}.1", (f"dec{level}_attn0",))
      j = 2
    e.append((f"{tp}.{j}.conv", (f"dec{level}_up", "up", "conv"), "conv"))
    c_in = widths[level]
  e.append(("out", ("out_conv", "conv"), "conv"))
  return e


def _to_flax(kind: str, name: str, w: np.ndarray) -> np.ndarray:
  if name == "bias":
    return w
  if kind == "conv":
    return np.transpose(w, (2, 3, 4, 1, 0))
  if kind == "dense1":
    return np.transpose(w.reshape(w.shape[0], w.shape[1]), (1, 0))
  if kind == "linear":
    return np.transpose(w, (1, 0))
  return w  # norm weight


def _to_torch(kind: str, name: str, w: np.ndarray) -> np.ndarray:
  if name == "bias":
    return w
  if kind == "conv":
    return np.transpose(w, (4, 3, 0, 1, 2))
  if kind == "dense1":
    return np.transpose(w, (1, 0))[:, :, None, None, None]
  if kind == "linear":
    return np.transpose(w, (1, 0))
  return w


_FLAX_NAME = {"norm": {"weight": "scale", "bias": "bias"},
              "conv": {"weight": "kernel", "bias": "bias"},
              "dense1": {"weight": "kernel", "bias": "bias"},
              "linear": {"weight": "kernel", "bias": "bias"}}


def variables_from_torch(state_dict: Mapping[str, np.ndarray], config: ModelConfig) -> dict:
  """Official UNet4D `state_dict` (name -> numpy array; a 'module.' DDP prefix is stripped)
  -> the Denoiser's variables {'params': ...} (float32).

  Raises:
    ValueError: a name is missing or left over, or a shape disagrees with `config`.
  """
  sd = {k[len("module."):] if k.startswith("module.") else k: np.asarray(v)
        for k, v in state_dict.items()}
  params: dict = {}
  used = set()
  for torch_name, flax_path, kind in module_map(config):
    for tname, fname in _FLAX_NAME[kind].items():
      key = f"{torch_name}.{tname}"
      if key not in sd:
        raise ValueError(f"variables_from_torch: state_dict lacks {key!r}")
      node = params
      for p in flax_path:
        node = node.setdefault(p, {})
      node[fname] = _to_flax(kind, "bias" if tname == "bias" else "weight", sd[key]).astype(np.float32)
      used.add(key)
  extra = sorted(set(sd) - used)
  if extra:
    raise ValueError(f"variables_from_torch: unexpected state_dict entries {extra[:5]}")
  expected = abstract_params(config)["params"]
  for path, leaf in jax.tree_util.tree_flatten_with_path(expected)[0]:
    node = params
    for k in path:
      node = node[k.key]
    if tuple(node.shape) != tuple(leaf.shape):
      name = "/".join(k.key for k in path)
      raise ValueError(f"variables_from_torch: {name} must have shape {tuple(leaf.shape)} for this "
                       f"config, got {tuple(node.shape)}")
  return {"params": params}


def variables_to_torch(variables: Mapping, config: ModelConfig) -> dict[str, np.ndarray]:
  """Inverse of `variables_from_torch`: the Denoiser's variables -> official state_dict (numpy)."""
  params = variables["params"]
  out = {}
  for torch_name, flax_path, kind in module_map(config):
    node = params
    for p in flax_path:
      node = node[p]
    for tname, fname in _FLAX_NAME[kind].items():
      out[f"{torch_name}.{tname}"] = _to_torch(kind, "bias" if tname == "bias" else "weight",
                                               np.asarray(node[fname]))
  return out
