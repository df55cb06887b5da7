"""The Uni-Inter denoiser (official "UNet4D", a 3D U-Net with frames x joints as channels).

`Denoiser(config).apply(variables, x_t, t, uiv, text, train=..., return_logits=False)`

  heatmap representation (the paper):
    x_t  f32[B, T, K, X, Y, Z]  noisy heatmaps (diffusion space)
    t    int[B]                 diffusion step, 0 .. N - 1
    uiv  f32[B, T, X, Y, Z, 3]  occupancy (other human, object, scene)
    text f32[B, D_text]         CLIP text features
    ->   f32[B, T, K, X, Y, Z]  softmax over the X*Y*Z voxels per (t, k) (sums to 1), or the
                                float32 logits with `return_logits=True`; with
                                `channels_last=True`, x_t is given and the output returned in
                                the folded layout f32[B, X, Y, Z, T*K] (`fold_motion`; no
                                transposes): the logits (what the fused training step and
                                `losses.fused_heatmap_terms` use) or the probabilities (what
                                the sampler uses), or with `mixture_parts=True` (the jointwise
                                skip's 'mixture' blend) its `models.skip.MixtureParts`, what
                                `losses.fused_mixture_terms` takes. `softmax_only=True`: the
                                caller uses only the softmax over the voxels, so the logits
                                may differ from the true ones by a constant per (t, k):
                                out_conv's bias is then not added (matmul convs), nor is it
                                for the probabilities at train=False.
  regression representation ("w/o space dist" ablation):
    x_t  f32[B, T, K, 3]        noisy joint coordinates (diffusion units)
    ->   f32[B, T, K, 3]        predicted clean coordinates (same units).

Internally channels-last: x_t is folded to [B, X, Y, Z, T*K] (channel t * K + k, the
official `view(B, T*J, D, H, W)` order). Architecture, layer for layer, in docs/model.md.
"""
from __future__ import annotations

import math

import flax.linen as nn
import jax
import jax.numpy as jnp

from uniinter_jax.models.blocks import AttentionBlock, Downsample, ResBlock, Upsample
from uniinter_jax.models.conditioner import ConditionPyramid
from uniinter_jax.models.config import ModelConfig
from uniinter_jax.models.embeddings import TimeTextEmbedding
from uniinter_jax.models.layers import Conv3d, Dense, GroupNorm
from uniinter_jax.models.skip import JointwiseSkip


def fold_motion(x: jax.Array) -> jax.Array:
  """f32[B, T, K, X, Y, Z] -> f32[B, X, Y, Z, T * K] (channel t * K + k)."""
  b, t, k, sx, sy, sz = x.shape
  return jnp.transpose(x, (0, 3, 4, 5, 1, 2)).reshape(b, sx, sy, sz, t * k)


def unfold_motion(x: jax.Array, num_frames: int, num_joints: int) -> jax.Array:
  """f32[B, X, Y, Z, T * K] -> f32[B, T, K, X, Y, Z] (inverse of `fold_motion`)."""
  b, sx, sy, sz, _ = x.shape
  return jnp.transpose(x.reshape(b, sx, sy, sz, num_frames, num_joints), (0, 4, 5, 1, 2, 3))


def voxel_softmax(logits: jax.Array) -> jax.Array:
  """Softmax over the last three (voxel) axes, in float32: f32[..., X, Y, Z] -> same."""
  logits = logits.astype(jnp.float32)
  return jax.nn.softmax(logits, axis=(-3, -2, -1))


def _expect_shape(name: str, array, expected: tuple) -> None:
  if tuple(array.shape) != tuple(expected):
    raise ValueError(f"Denoiser: {name} must have shape {tuple(expected)}, got {tuple(array.shape)}")


class Denoiser(nn.Module):
  """x0-predicting denoiser for either representation (see the module docstring).

  Attributes:
    config: a ModelConfig (hashable; e.g. `get_preset('paper')`).
  """
  config: ModelConfig

  def __post_init__(self):
    # The config's 'auto' implementation switches become the backend's choice here, once
    # (`ModelConfig.resolved`); the parameters do not depend on them.
    if isinstance(self.config, ModelConfig) and not self.config.is_resolved:
      object.__setattr__(self, "config", self.config.resolved())
    super().__post_init__()

  def check_inputs(self, x_t, t, uiv, text, channels_last: bool = False) -> None:
    """Raise ValueError naming the first argument whose shape disagrees with the config."""
    cfg = self.config
    if x_t.ndim < 1:
      raise ValueError(f"Denoiser: x_t must have a batch axis, got shape {x_t.shape}")
    b = x_t.shape[0]
    tk = (b, cfg.num_frames, cfg.num_joints)
    if channels_last:
      _expect_shape("x_t", x_t, (b,) + tuple(cfg.grid_shape) + (cfg.motion_channels,))
    elif cfg.representation == "heatmap":
      _expect_shape("x_t", x_t, tk + tuple(cfg.grid_shape))
    else:
      _expect_shape("x_t", x_t, tk + (3,))
    _expect_shape("t", t, (b,))
    _expect_shape("uiv", uiv, (b, cfg.num_frames) + tuple(cfg.grid_shape) + (3,))
    _expect_shape("text", text, (b, cfg.text_dim))

  @nn.compact
  def __call__(self, x_t: jax.Array, t: jax.Array, uiv: jax.Array, text: jax.Array, *,
               train: bool, return_logits: bool = False, channels_last: bool = False,
               softmax_only: bool = False, mixture_parts: bool = False):
    cfg = self.config
    if mixture_parts and not (return_logits and channels_last and cfg.representation == "heatmap"
                              and cfg.input_skip == "jointwise" and cfg.input_skip_blend == "mixture"):
      raise ValueError("Denoiser: mixture_parts=True needs return_logits=True, channels_last=True and the "
                       "jointwise skip's 'mixture' blend, got "
                       f"return_logits={return_logits}, channels_last={channels_last}, "
                       f"input_skip={cfg.input_skip!r}, input_skip_blend={cfg.input_skip_blend!r}")
    if channels_last and cfg.representation != "heatmap":
      raise ValueError(f"Denoiser: channels_last=True needs representation='heatmap', got {cfg.representation!r}")
    if softmax_only and cfg.representation != "heatmap":
      raise ValueError(f"Denoiser: softmax_only=True needs representation='heatmap', got {cfg.representation!r}")
    self.check_inputs(x_t, t, uiv, text, channels_last)
    dtype = cfg.compute_dtype
    emb = TimeTextEmbedding(cfg.time_dim, name="embed")(t, text)
    conds = ConditionPyramid(cfg.cond_widths, cfg.cond_kernel, cfg.num_groups, cfg.norm_eps,
                             dtype, cfg.conv_impl, name="cond")(uiv)
    if cfg.representation == "heatmap":
      x_folded = x_t if channels_last else fold_motion(x_t)
      h = self._unet(x_folded.astype(dtype), emb, conds, train)
      # A per-channel constant does not change a channel's softmax over the voxels, nor does it
      # after either blend of the jointwise skip (the gate is one number per channel). So where
      # only that softmax is used (softmax_only, or the probabilities outside training, where the
      # bias keeps its gradient), out_conv's bias is left out: an add fewer in the passes over
      # the T*K volumes (the DDIM call 2.38 -> 1.81 s, docs/benchmarks.md).
      drop_bias = (softmax_only or not (return_logits or train)) and cfg.conv_impl == "matmul"
      out = Conv3d(cfg.motion_channels, 3, dtype=dtype, impl=cfg.conv_impl, name="out_conv")(
          h, bias=not drop_bias).astype(jnp.float32)
      if cfg.input_skip == "jointwise":
        # with probabilities asked for, the skip returns the blend's distribution directly
        out = JointwiseSkip(cfg.input_skip_kernel, cfg.input_skip_blend, name="input_skip")(
            x_folded, t, out, probabilities=not return_logits, mixture_parts=mixture_parts)
        if mixture_parts:
          return out
      elif not return_logits:
        out = jax.nn.softmax(out, axis=(1, 2, 3))
      if channels_last:
        return out
      return unfold_motion(out, cfg.num_frames, cfg.num_joints)
    if return_logits:
      raise ValueError("Denoiser: return_logits=True needs representation='heatmap', "
                       f"got {cfg.representation!r}")
    return self._regression(x_t, emb, conds, train)

  # ------------------------------------------------------------------ shared pieces
  def _block_classes(self):
    if self.config.remat:
      return nn.remat(ResBlock), nn.remat(AttentionBlock)
    return ResBlock, AttentionBlock

  def _res(self, cls, width, train, name):
    cfg = self.config
    return cls(width, cfg.num_groups, cfg.norm_eps, cfg.dropout, not train, cfg.compute_dtype,
               cfg.conv_impl, name=name)

  def _attn(self, cls, name):
    cfg = self.config
    return cls(cfg.num_heads, cfg.attention_impl, cfg.attention_chunk_size, cfg.num_groups,
               cfg.norm_eps, cfg.compute_dtype, key_chunk_size=cfg.attention_key_chunk_size, name=name)

  def _encoder(self, h, emb, conds, train):
    """Encoder levels + bottleneck. Returns (bottleneck output, skips = downsampled outputs)."""
    cfg = self.config
    res_cls, attn_cls = self._block_classes()
    skips = []
    for level, width in enumerate(cfg.widths):
      for j in range(cfg.blocks_per_level[level]):
        h = self._res(res_cls, width, train, f"enc{level}_res{j}")(h, emb, conds[level])
        if level in cfg.attention_levels:
          h = self._attn(attn_cls, f"enc{level}_attn{j}")(h)
      h = Downsample(cfg.compute_dtype, cfg.conv_impl, name=f"enc{level}_down")(h)
      skips.append(h)
    for j in range(cfg.bottleneck_blocks):
      if j > 0 and cfg.bottleneck_attention:
        h = self._attn(attn_cls, f"mid_attn{j - 1}")(h)
      h = self._res(res_cls, cfg.widths[-1], train, f"mid_res{j}")(h, emb, conds[cfg.num_levels])
    return h, skips

  def _unet(self, h, emb, conds, train):
    """[B, X, Y, Z, T*K] -> [B, X, Y, Z, widths[0]] through the full U-Net."""
    cfg = self.config
    res_cls, attn_cls = self._block_classes()
    h, skips = self._encoder(h, emb, conds, train)
    for level in reversed(range(cfg.num_levels)):
      h = jnp.concatenate([h, skips.pop()], axis=-1)
      for j in range(cfg.blocks_per_level[level]):
        h = self._res(res_cls, cfg.widths[level], train, f"dec{level}_res{j}")(h, emb, conds[level + 1])
        if level in cfg.attention_levels:
          h = self._attn(attn_cls, f"dec{level}_attn{j}")(h)
      h = Upsample(cfg.compute_dtype, cfg.conv_impl, name=f"dec{level}_up")(h)
    return h

  def _regression(self, x_t, emb, conds, train):
    """Joint-coordinate regression: f32[B, T, K, 3] -> f32[B, T, K, 3].

    The noisy joints are flattened and embedded by an MLP that is added to the time + text
    embedding (so every residual block sees them through its FiLM); the encoder half of the
    U-Net runs on the level-0 condition feature with the same spatial FiLM pyramid; an MLP
    head reads the flattened bottleneck.
    """
    cfg = self.config
    b = x_t.shape[0]
    m = Dense(cfg.time_dim, name="motion_fc1")(x_t.reshape(b, -1).astype(jnp.float32))
    emb = emb + Dense(cfg.time_dim, name="motion_fc2")(nn.silu(m))
    h, _ = self._encoder(conds[0], emb, conds, train)
    h = nn.silu(GroupNorm(cfg.num_groups, cfg.norm_eps, jnp.float32, name="head_norm")(h))
    h = nn.silu(Dense(cfg.regression_hidden, name="head_fc1")(h.reshape(b, -1)))
    out = Dense(cfg.num_frames * cfg.num_joints * 3, name="head_fc2")(h)
    return out.reshape(b, cfg.num_frames, cfg.num_joints, 3)


# ---------------------------------------------------------------------- helpers
def input_shapes(config: ModelConfig, batch_size: int = 1) -> dict[str, jax.ShapeDtypeStruct]:
  """Abstract inputs {x_t, t, uiv, text} of the denoiser for `config` (for eval_shape / lower)."""
  t_, k_, grid = config.num_frames, config.num_joints, tuple(config.grid_shape)
  x_shape = (batch_size, t_, k_) + (grid if config.representation == "heatmap" else (3,))
  return {
      "x_t": jax.ShapeDtypeStruct(x_shape, jnp.float32),
      "t": jax.ShapeDtypeStruct((batch_size,), jnp.int32),
      "uiv": jax.ShapeDtypeStruct((batch_size, t_) + grid + (3,), jnp.float32),
      "text": jax.ShapeDtypeStruct((batch_size, config.text_dim), jnp.float32),
  }


def _zero_inputs(config: ModelConfig):
  shapes = input_shapes(config, 1)
  return [jnp.zeros(shapes[k].shape, shapes[k].dtype) for k in ("x_t", "t", "uiv", "text")]


def abstract_params(config: ModelConfig) -> dict:
  """The variables' shapes and dtypes (jax.ShapeDtypeStruct tree), without allocating."""
  return jax.eval_shape(lambda key: Denoiser(config).init(key, *_zero_inputs(config), train=False),
                        jax.random.key(0))


def init_params(config: ModelConfig, key: jax.Array) -> dict:
  """Initialise the denoiser's variables ({'params': ...}) as PyTorch would.

  Every conv / linear kernel and bias ~ U(-1/sqrt(fan_in), 1/sqrt(fan_in)) (PyTorch's default,
  fan_in = k^3 * C_in or C_in of the layer), GroupNorm scale 1 and bias 0: the distribution the
  modules' own initialisers use (`Denoiser(config).init`), drawn here as one flat uniform vector
  sliced into the leaves, because XLA on CPU compiles hundreds of separately shaped RNG calls
  very slowly (~15 s for the micro test model; this takes well under a second).

  Args:
    config: ModelConfig.
    key: PRNG key.
  Returns:
    {'params': ...} float32 tree, same structure as `Denoiser(config).init(...)`.
  """
  abstract = abstract_params(config)
  skip = abstract["params"].get("input_skip") if "params" in abstract else None
  if skip is not None:  # its own initialisers (identity taps, a set gain), not PyTorch's
    abstract = {**abstract, "params": {k: v for k, v in abstract["params"].items() if k != "input_skip"}}
    skip_params = JointwiseSkip(config.input_skip_kernel).init(
        jax.random.fold_in(key, 1), jnp.zeros((1, 1, 1, 1, 1)), jnp.zeros((1,), jnp.int32))["params"]
  leaves_with_path, treedef = jax.tree_util.tree_flatten_with_path(abstract)
  fan_in = {}
  for path, leaf in leaves_with_path:
    if path[-1].key == "kernel":
      fan_in[tuple(k.key for k in path[:-1])] = math.prod(leaf.shape[:-1])
  sizes = [math.prod(leaf.shape) for _, leaf in leaves_with_path]
  flat = jax.random.uniform(key, (sum(sizes),), jnp.float32, -1.0, 1.0)
  leaves, offset = [], 0
  for (path, leaf), size in zip(leaves_with_path, sizes):
    names = tuple(k.key for k in path)
    chunk = flat[offset:offset + size].reshape(leaf.shape)
    offset += size
    if names[-1] == "scale":  # GroupNorm
      leaves.append(jnp.ones(leaf.shape, leaf.dtype))
    elif names[:-1] in fan_in:  # a conv / linear kernel or bias
      leaves.append((chunk / math.sqrt(fan_in[names[:-1]])).astype(leaf.dtype))
    elif names[-1] == "bias":  # GroupNorm bias
      leaves.append(jnp.zeros(leaf.shape, leaf.dtype))
    else:  # a new kind of parameter needs its own rule here, not a silent zero
      raise ValueError(f"init_params: no initialisation rule for parameter {'/'.join(names)} {leaf.shape}")
  variables = jax.tree_util.tree_unflatten(treedef, leaves)
  if skip is not None:
    # With the skip, the U-Net's output conv starts at zero (as guided diffusion's zero_module):
    # the first prediction is the skip's alone, and the U-Net learns what to add.
    params = dict(variables["params"])
    params["out_conv"] = jax.tree_util.tree_map(jnp.zeros_like, params["out_conv"])
    params["input_skip"] = skip_params
    variables = {**variables, "params": params}
  return variables


def count_params(tree) -> int:
  """Total number of scalars in a pytree of arrays or ShapeDtypeStructs."""
  return int(sum(math.prod(leaf.shape) for leaf in jax.tree_util.tree_leaves(tree)))
