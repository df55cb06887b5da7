"""Glue between the Denoiser and uniinter_jax.diffusion: x0 predictions in diffusion space.

`make_denoise_fn` closes a Denoiser over its variables and conditions and returns the
`denoise_fn(x_t, t, keep) -> x0_hat` that `diffusion.ddim_sample` / `guided_x0` expect.

The condition pyramid (the UIV's features at every resolution) and the text projection
depend on neither x_t nor t, so a sampler needs them once per call, not once per DDIM step:
`conditioning` computes them (for the conditional and, where guidance drops them, the null
condition) and `apply_with_conditioning` runs the Denoiser with them in place of its own
pyramid and text projection (through `flax.linen.intercept_methods`: the parameter tree and
the Denoiser's code are unchanged; the result is the one-shot call's, bit for bit).

`make_denoise_fn(..., channels_last=True)` and `sample_layout` run the whole DDIM scan in the
Denoiser's own folded layout [B, X, Y, Z, T*K]: the 389 MB transposes into and out of the
U-Net, per denoiser call at 48^3, go (docs/benchmarks.md); the draws are the same (the noise
is drawn in [B, T, K, X, Y, Z] and folded), so the samples are the unfolded run's to float
rounding (tests/models/test_models_sampling.py).
"""
from __future__ import annotations

from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp

from uniinter_jax import diffusion
from uniinter_jax.models.conditioner import ConditionPyramid
from uniinter_jax.models.embeddings import TimeTextEmbedding
from uniinter_jax.models.unet import Denoiser, fold_motion, unfold_motion

DROPPABLE = ("uiv", "text")


class Conditioning(NamedTuple):
  """What the Denoiser computes from the conditions alone.

  pyramid: the ConditionPyramid's outputs, L + 1 arrays [B, X_i, Y_i, Z_i, cond_widths[i]].
  text: the text projection f32[B, time_dim] (added to the time embedding).
  """
  pyramid: tuple
  text: jax.Array


class _Captured(Exception):
  def __init__(self, value):
    super().__init__("conditioning captured")
    self.value = value


def _is_text_proj(module) -> bool:
  return isinstance(module.parent, TimeTextEmbedding) and module.name == "text_proj"


def conditioning(model: Denoiser, variables, uiv: jax.Array, text: jax.Array) -> Conditioning:
  """The condition pyramid and text projection of `model` for (uiv, text), computed by the
  Denoiser's own submodules and parameters; the U-Net itself is not run (the call stops
  once the pyramid is built).

  Args:
    model: Denoiser; variables: its {'params': ...}.
    uiv: f32[B, T, X, Y, Z, 3]; text: f32[B, D_text].
  Returns:
    Conditioning for the batch.
  """
  cfg = model.config
  b = uiv.shape[0]
  found = {}

  def capture(next_fun, args, kwargs, context):
    out = next_fun(*args, **kwargs)
    if context.method_name == "__call__":
      if _is_text_proj(context.module):
        found["text"] = out
      elif isinstance(context.module, ConditionPyramid):
        raise _Captured(Conditioning(tuple(out), found["text"]))
    return out

  x_shape = (b, cfg.num_frames, cfg.num_joints) + (tuple(cfg.grid_shape) if cfg.representation == "heatmap" else (3,))
  x_dummy = jnp.zeros(x_shape, jnp.float32)
  try:
    with nn.intercept_methods(capture):
      model.apply(variables, x_dummy, jnp.zeros((b,), jnp.int32), uiv, text, train=False)
  except _Captured as c:
    return c.value
  raise RuntimeError("conditioning: the Denoiser never called its ConditionPyramid and text projection")


def apply_with_conditioning(model: Denoiser, variables, x_t: jax.Array, t: jax.Array, cond: Conditioning,
                            uiv_shape: tuple[int, ...], **kwargs) -> jax.Array:
  """`model.apply(variables, x_t, t, uiv, text, train=False, **kwargs)` with the pyramid and
  text projection taken from `cond` instead of computed (same values as the one-shot call
  on the (uiv, text) that `cond` came from). `uiv_shape` is that UIV's shape (the input
  checks still run; the UIV itself is not needed)."""
  def use(next_fun, args, kwargs_, context):
    if context.method_name == "__call__":
      if isinstance(context.module, ConditionPyramid):
        return list(cond.pyramid)
      if _is_text_proj(context.module):
        return cond.text
    return next_fun(*args, **kwargs_)

  b = x_t.shape[0]
  uiv_stub = jnp.zeros(tuple(uiv_shape), jnp.float32)  # shape checks only; unused, removed by XLA
  text_stub = jnp.zeros((b, model.config.text_dim), jnp.float32)
  with nn.intercept_methods(use):
    return model.apply(variables, x_t, t, uiv_stub, text_stub, train=False, **kwargs)


def sample_layout(model: Denoiser):
  """(fold, unfold) for `diffusion.ddim_sample(..., layout=...)` with a heatmap Denoiser whose
  denoise_fn has `channels_last=True`: f32[B, T, K, X, Y, Z] <-> f32[B, X, Y, Z, T * K]."""
  cfg = model.config
  if cfg.representation != "heatmap":
    raise ValueError(f"sample_layout: needs representation='heatmap', got {cfg.representation!r}")
  return fold_motion, lambda x: unfold_motion(x, cfg.num_frames, cfg.num_joints)


def make_denoise_fn(model: Denoiser, variables, uiv: jax.Array, text: jax.Array, *,
                    target_scale: float = 1.0, drop: tuple[str, ...] = DROPPABLE, hoist: bool = True,
                    channels_last: bool = False, softmax_of_logits: bool = False):
  """The sampler's denoise_fn for `model` with fixed conditions.

  Args:
    model: Denoiser (either representation).
    variables: its variables ({'params': ...}).
    uiv: f32[B, T, X, Y, Z, 3]; text: f32[B, D_text].
    target_scale: heatmap representation only: x0_hat = target_scale * softmax
      (diffusion space, see diffusion.heatmap_to_diffusion). Ignored for regression.
    drop: which conditions the unconditional branch (keep = False) zeroes; a subset of
      ('uiv', 'text'), e.g. ('text',) for text-only guidance.
    hoist: compute the condition pyramid and the text projection here, once (for the
      conditional and the null condition), instead of inside every denoiser call (`conditioning`);
      False: the plain one-shot call per step (the reference).
    channels_last: heatmap representation only: x_t and x0_hat in the Denoiser's folded
      layout f32[B, X, Y, Z, T * K] (`fold_motion`), with no transpose inside the call (the
      distributions are over axes 1-3); use with `diffusion.ddim_sample(..., layout=sample_layout(model))`.
    softmax_of_logits: heatmap representation only: the reference path, the Denoiser's logits
      then their softmax over the voxels (the same x0_hat to float rounding, slower with the
      jointwise skip's mixture; `experiments.benchmark sampler` times the two).
  Returns:
    denoise_fn(x_t f32[B, ...], t int32[B], keep bool[B]) -> x0_hat f32[B, ...], evaluated
    with train=False.
  """
  unknown = set(drop) - set(DROPPABLE)
  if unknown or not drop:
    raise ValueError(f"make_denoise_fn: drop must be a non-empty subset of {DROPPABLE}, got {drop!r}")
  heatmap = model.config.representation == "heatmap"
  if channels_last and not heatmap:
    raise ValueError("make_denoise_fn: channels_last=True needs representation='heatmap', "
                     f"got {model.config.representation!r}")
  # The Denoiser returns the voxel distributions (in the folded layout with channels_last),
  # computed without out_conv's bias, a constant over the voxels (the same x0_hat to float
  # rounding), and for the jointwise skip's mixture without the blend's logits.
  kwargs = {"channels_last": True} if channels_last else {}
  if softmax_of_logits:
    if not heatmap:
      raise ValueError("make_denoise_fn: softmax_of_logits=True needs representation='heatmap', "
                       f"got {model.config.representation!r}")
    kwargs.update(return_logits=True, softmax_only=True)
  axes = (1, 2, 3) if channels_last else (-3, -2, -1)

  def finish(out):
    if softmax_of_logits:
      out = jax.nn.softmax(out, axis=axes)
    return diffusion.heatmap_to_diffusion(out, target_scale) if heatmap else out

  if not hoist:
    def denoise_fn(x_t, t, keep):
      keep_uiv = keep if "uiv" in drop else jnp.ones_like(keep)
      keep_text = keep if "text" in drop else jnp.ones_like(keep)
      u, txt = diffusion.mask_conditions(uiv, text, keep_uiv, keep_text)
      return finish(model.apply(variables, x_t, t, u, txt, train=False, **kwargs))
    return denoise_fn

  full = conditioning(model, variables, uiv, text)
  # The null condition (keep = False): zero UIV and / or zero text, per `drop`.
  null = conditioning(model, variables, jnp.zeros_like(uiv) if "uiv" in drop else uiv,
                      jnp.zeros_like(text) if "text" in drop else text)

  def denoise_fn(x_t, t, keep):
    def pick(a, b):
      return jnp.where(jnp.reshape(keep, (-1,) + (1,) * (a.ndim - 1)), a, b)
    cond = Conditioning(tuple(pick(a, b) for a, b in zip(full.pyramid, null.pyramid)), pick(full.text, null.text))
    return finish(apply_with_conditioning(model, variables, x_t, t, cond, uiv.shape, **kwargs))

  return denoise_fn
