"""Analytic FLOPs of the denoiser: `analytic_forward_flops(config, batch)`.

A count by hand of what the U-Net multiplies, the reference against which the benchmarks
read XLA's cost analysis and the GPU benchmark's MFU. Host-side Python (no JAX).
"""
from __future__ import annotations

import math

from uniinter_jax.models.config import ModelConfig


def _taps(n_in: int, k: int, stride: int) -> int:
  """Kernel taps that land inside the input, summed over the outputs of one axis (padding k//2)."""
  pad, n_out = k // 2, (n_in + 2 * (k // 2) - k) // stride + 1
  return sum(1 for o in range(n_out) for j in range(k) if 0 <= o * stride - pad + j < n_in)


def analytic_forward_flops(cfg: ModelConfig, batch: int, count_padding: bool = False) -> float:
  """2 x multiply-adds of every conv, dense layer and attention matmul (norms etc. ignored).

  count_padding=False counts only the conv taps inside the volume (XLA's cost-analysis
  convention); True counts every tap of the padded window (what a dense conv kernel executes).
  """
  shapes = cfg.level_shapes
  side = [s[0] for s in shapes]
  if any(len(set(s)) != 1 for s in shapes):
    raise ValueError(f"analytic_forward_flops: cubic grids only, got {cfg.grid_shape}")
  vox = [math.prod(s) for s in shapes]
  index = {n: i for i, n in enumerate(side)}
  macs = 0.0

  def conv(n_out, k, cin, cout, stride=1):
    level = index[round(n_out ** (1 / 3))]
    n_in = side[level - 1] if stride == 2 else side[level]
    taps = n_out * k ** 3 if count_padding else _taps(n_in, k, stride) ** 3
    return taps * cin * cout

  def res(n, cin, cout, ccond):
    m = conv(n, 3, cin, cout) + conv(n, 3, cout, cout) + n * ccond * 2 * cout + cfg.time_dim * 2 * cout
    return m + (n * cin * cout if cin != cout else 0)

  def attn(n, c):
    return n * c * 3 * c + n * c * c + 2 * n * n * c

  cw = cfg.cond_widths
  macs += 3 * cfg.time_dim ** 2 + cfg.text_dim * cfg.time_dim
  macs += conv(vox[0], 3, cfg.uiv_channels, cw[0]) + vox[0] * cw[0] ** 2
  for i in range(1, cfg.num_levels + 1):
    macs += conv(vox[i], cfg.cond_kernel, cw[i - 1], cw[i], stride=2)
  heatmap = cfg.representation == "heatmap"
  cin = cfg.motion_channels if heatmap else cw[0]
  for level, width in enumerate(cfg.widths):
    for _ in range(cfg.blocks_per_level[level]):
      macs += res(vox[level], cin, width, cw[level])
      cin = width
      if level in cfg.attention_levels:
        macs += attn(vox[level], width)
    macs += conv(vox[level + 1], 3, width, width, stride=2)
  for j in range(cfg.bottleneck_blocks):
    if j and cfg.bottleneck_attention:
      macs += attn(vox[-1], cfg.widths[-1])
    macs += res(vox[-1], cfg.widths[-1], cfg.widths[-1], cw[-1])
  if heatmap:
    cur = cfg.widths[-1]
    for level in reversed(range(cfg.num_levels)):
      width = cfg.widths[level]
      cin = cur + width
      for _ in range(cfg.blocks_per_level[level]):
        macs += res(vox[level + 1], cin, width, cw[level + 1])
        cin = width
        if level in cfg.attention_levels:
          macs += attn(vox[level + 1], width)
      macs += conv(vox[level], 3, width, width)
      cur = width
    macs += conv(vox[0], 3, cfg.widths[0], cfg.motion_channels)
  else:
    macs += vox[-1] * cfg.widths[-1] * cfg.regression_hidden
    macs += cfg.regression_hidden * cfg.motion_channels * 3
    macs += cfg.motion_channels * 3 * cfg.time_dim + cfg.time_dim ** 2
  return 2.0 * macs * batch
