"""Flax Linen denoisers for Uni-Inter. See docs/model.md.

  ModelConfig, get_preset, preset_names, PRESETS     configuration
  Denoiser                                            the x0-predicting U-Net / regressor
  init_params, abstract_params, count_params, input_shapes
  make_denoise_fn                                     glue to uniinter_jax.diffusion samplers
  analytic_forward_flops                              the U-Net's multiply-adds, counted by hand
"""
from __future__ import annotations

from uniinter_jax.models.attention import attention, chunked_attention, reference_attention
from uniinter_jax.models.blocks import AttentionBlock, Downsample, ResBlock, Upsample
from uniinter_jax.models.conditioner import ConditionPyramid, fold_uiv
from uniinter_jax.models.config import ModelConfig
from uniinter_jax.models.flops import analytic_forward_flops
from uniinter_jax.models.embeddings import TimeTextEmbedding, sinusoidal_embedding
from uniinter_jax.models.presets import PRESETS, get_preset, preset_names
from uniinter_jax.models.sampling import make_denoise_fn, sample_layout
from uniinter_jax.models.unet import (Denoiser, abstract_params, count_params, fold_motion,
                                      init_params, input_shapes, unfold_motion, voxel_softmax)

__all__ = [
    "AttentionBlock", "ConditionPyramid", "Denoiser", "Downsample", "ModelConfig", "PRESETS",
    "ResBlock", "TimeTextEmbedding", "Upsample", "abstract_params", "analytic_forward_flops", "attention",
    "chunked_attention", "count_params", "fold_motion", "fold_uiv", "get_preset", "init_params",
    "input_shapes", "make_denoise_fn", "preset_names", "reference_attention", "sample_layout",
    "sinusoidal_embedding", "unfold_motion", "voxel_softmax",
]
