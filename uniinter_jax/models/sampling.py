"""Glue between the Denoiser and uniinter_jax.diffusion: x0 predictions in diffusion space.

`make_denoise_fn` closes a Denoiser over its variables and conditions and returns the
`denoise_fn(x_t, t, keep) -> x0_hat` that `diffusion.ddim_sample` / `guided_x0` expect.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from uniinter_jax import diffusion
from uniinter_jax.models.unet import Denoiser

DROPPABLE = ("uiv", "text")


def make_denoise_fn(model: Denoiser, variables, uiv: jax.Array, text: jax.Array, *,
                    target_scale: float = 1.0, drop: tuple[str, ...] = DROPPABLE):
  """The sampler's denoise_fn for `model` with fixed conditions.

  Args:
    model: Denoiser (either representation).
    variables: its variables ({'params': ...}).
    uiv: f32[B, T, X, Y, Z, 3]; text: f32[B, D_text].
    target_scale: heatmap representation only: x0_hat = target_scale * softmax
      (diffusion space, see diffusion.heatmap_to_diffusion). Ignored for regression.
    drop: which conditions the unconditional branch (keep = False) zeroes; a subset of
      ('uiv', 'text'), e.g. ('text',) for text-only guidance.
  Returns:
    denoise_fn(x_t f32[B, ...], t int32[B], keep bool[B]) -> x0_hat f32[B, ...], evaluated
    with train=False.
  """
  unknown = set(drop) - set(DROPPABLE)
  if unknown or not drop:
    raise ValueError(f"make_denoise_fn: drop must be a non-empty subset of {DROPPABLE}, got {drop!r}")
  heatmap = model.config.representation == "heatmap"

  def denoise_fn(x_t, t, keep):
    keep_uiv = keep if "uiv" in drop else jnp.ones_like(keep)
    keep_text = keep if "text" in drop else jnp.ones_like(keep)
    u, txt = diffusion.mask_conditions(uiv, text, keep_uiv, keep_text)
    out = model.apply(variables, x_t, t, u, txt, train=False)
    return diffusion.heatmap_to_diffusion(out, target_scale) if heatmap else out

  return denoise_fn
