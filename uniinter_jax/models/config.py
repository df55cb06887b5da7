"""Denoiser configuration: one frozen, hashable dataclass with every architectural knob.

`ModelConfig` is hashable (all fields are ints, floats, strings, bools or tuples of them),
so it can be a static argument of `jax.jit` and a field of a Flax module. The named presets
live in `uniinter_jax.models.presets`.

Layout of the U-Net the config describes (L = len(widths) levels, see docs/model.md):

  level l (0 <= l < L) runs its encoder blocks at spatial shape `level_shapes[l]`
  (grid / 2^l), then a stride-2 conv takes it to `level_shapes[l + 1]`; the bottleneck runs
  at `level_shapes[L]`. The decoder level l mirrors encoder level l (same width, same
  attention switch) but, as in the official UNet4D, runs at `level_shapes[l + 1]` on
  concat(previous, skip_l) and only then upsamples to `level_shapes[l]`.
"""
from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp

REPRESENTATIONS = ("heatmap", "regression")
DTYPES = ("float32", "bfloat16")
ATTENTION_IMPLS = ("auto", "xla", "cudnn", "chunked", "flash")
CONV_IMPLS = ("xla", "matmul")
INPUT_SKIPS = ("none", "jointwise")
SKIP_BLENDS = ("logits", "mixture")  # `models.skip.blend`
AUTO = "auto"
# Fields of earlier versions, removed with the switches they held (measured worse or no better:
# docs/history/results.md), and the value that meant "off". A config.json that holds them off
# (every run of those versions but the ablations) still loads.
REMOVED_FIELDS = {"input_skip_likelihood": False, "output_temporal_kernel": 0, "likelihood_schedule": "cosine",
                  "likelihood_num_steps": 1000, "likelihood_scale": 1.0, "likelihood_sigma": 3.0,
                  "input_skip_temporal_kernel": 0}
# What `ModelConfig.resolved` picks for the 'auto' implementation switches, by
# `jax.default_backend()`. None of them changes the function the model computes (same
# parameters, same values to float rounding; tests/models/test_auto.py). CPU: the im2col /
# shift-sum GEMM convolutions (several times faster than XLA's CPU convolution, see
# docs/benchmarks.md) and the tiled attention with its own VJP over [1,728, 864] tiles (one
# sample's 24^3 attention: forward 2x, forward + backward 2.5x faster than 128-query 'chunked'
# blocks, docs/benchmarks.md). Accelerators: XLA's convolutions (cuDNN on GPU) and 2,048-query
# 'chunked' blocks (few, large blocks keep the device busy; never the full N x N matrix).
AUTO_CHOICES = {
    "cpu": {"conv_impl": "matmul", "attention_impl": "flash", "attention_chunk_size": 1728,
            "attention_key_chunk_size": 864},
    "accelerator": {"conv_impl": "xla", "attention_impl": "chunked", "attention_chunk_size": 2048,
                    "attention_key_chunk_size": 2048},
}


def auto_choices(backend: str | None = None) -> dict:
  """The concrete values of the 'auto' switches on `backend` (default `jax.default_backend()`)."""
  if backend is None:
    import jax
    backend = jax.default_backend()
  return dict(AUTO_CHOICES["cpu" if backend == "cpu" else "accelerator"])


def _ceil_half(n: int) -> int:
  """Output length of a stride-2 conv with 'same'-style padding (k=3,p=1 or k=5,p=2)."""
  return (n - 1) // 2 + 1


@dataclasses.dataclass(frozen=True)
class ModelConfig:
  """Every field of the Uni-Inter denoiser (defaults = the official / `paper` model).

  Attributes:
    grid_shape: (X, Y, Z) voxels of the UIV and of each heatmap. Every side must be divisible
      by 2^L so that nearest x2 upsampling restores the skip shapes.
    num_frames: T, frames per sequence.
    num_joints: K, joints per frame.
    widths: channel width of each U-Net level (the bottleneck uses widths[-1]).
    blocks_per_level: residual blocks per level (encoder and decoder alike); official: 1.
    bottleneck_blocks: residual blocks in the bottleneck (attention between consecutive
      ones when `bottleneck_attention`); official: 2 (Res, Attn, Res).
    attention_levels: indices l of the levels whose encoder and decoder blocks are followed
      by self-attention; official: (1, 2, 3), i.e. encoder attention at 24, 12, 6 voxels
      (the decoder mirrors, running one resolution lower).
    bottleneck_attention: self-attention between the bottleneck residual blocks.
    num_heads: attention heads (official: 1); every attended width must divide by it.
    time_dim: width of the sinusoidal time embedding and its MLP (official: 512).
    text_dim: width of the text feature input (CLIP ViT-B/32: 512).
    cond_widths: condition-pyramid width per resolution, L + 1 entries (level 0 .. L).
    cond_kernel: kernel of the pyramid's stride-2 convs (official: 5).
    num_groups: GroupNorm groups (official: 8).
    norm_eps: GroupNorm epsilon (PyTorch default 1e-5).
    dropout: dropout rate inside residual blocks when `train=True` (official: 0, none).
    representation: 'heatmap' (the paper) or 'regression' (the "w/o space dist" ablation).
    regression_hidden: hidden width of the regression head's MLP.
    dtype: compute dtype, 'float32' or 'bfloat16' (params, norms and softmax stay float32).
    remat: rematerialise each residual / attention block in the backward pass.
    attention_impl: 'auto' (default: the backend's choice, see `AUTO_CHOICES`; 'flash' on
      CPU, 'chunked' elsewhere), 'xla' (the full N x N matrix: the faithful reference), 'cudnn',
      'chunked' (query-blocked, never materialises the N x N matrix, remat per block) or
      'flash' (query x key tiles, online softmax, its own VJP: `attention.flash_attention`).
    attention_chunk_size: query block length for 'chunked' and 'flash', or 'auto' (default:
      1,728 on CPU, 2,048 elsewhere).
    attention_key_chunk_size: key block length for 'flash', or 'auto' (default: 864 on CPU,
      2,048 elsewhere).
    conv_impl: how every 3-D convolution runs: 'auto' (default: 'matmul' on CPU, 'xla'
      elsewhere), 'xla' (`lax.conv_general_dilated`: the faithful reference) or 'matmul'
      (`layers.conv3d_matmul`: im2col or shift-sum around one GEMM; same parameters, same
      result to float rounding; several times faster on XLA's CPU backend).
    The 'auto' values are resolved by `resolved()` (the Denoiser does it when built, the
    training setup when it reads the config, so the run's log shows the choice); none of
    these three enters a checkpoint's fingerprint.
    input_skip: 'none' (official: x_t reaches the logits only through the U-Net) or
      'jointwise' (heatmap representation: `models.skip.JointwiseSkip` reads each joint's
      channel of x_t as evidence for its own logits; docs/deviations.md, "Joint-wise input skip").
    input_skip_kernel: odd tap length of the joint-wise skip's separable filter.
    input_skip_blend: how the joint-wise skip's gate combines the U-Net's logits with the
      evidence (`models.skip.blend`): 'logits' ((1 - g) unet + g evidence) or 'mixture'
      (the gated mixture of the two distributions, which keeps the floor's contrast where the
      gate is half open; the recipe's choice, docs/deviations.md).
  """
  grid_shape: tuple[int, int, int] = (48, 48, 48)
  num_frames: int = 40
  num_joints: int = 22
  widths: tuple[int, ...] = (128, 256, 512, 1024)
  blocks_per_level: tuple[int, ...] = (1, 1, 1, 1)
  bottleneck_blocks: int = 2
  attention_levels: tuple[int, ...] = (1, 2, 3)
  bottleneck_attention: bool = True
  num_heads: int = 1
  time_dim: int = 512
  text_dim: int = 512
  cond_widths: tuple[int, ...] = (128, 256, 512, 1024, 2048)
  cond_kernel: int = 5
  num_groups: int = 8
  norm_eps: float = 1e-5
  dropout: float = 0.0
  representation: str = "heatmap"
  regression_hidden: int = 512
  dtype: str = "float32"
  remat: bool = False
  attention_impl: str = "auto"
  attention_chunk_size: int | str = AUTO
  attention_key_chunk_size: int | str = AUTO
  conv_impl: str = AUTO
  input_skip: str = "none"
  input_skip_kernel: int = 3
  input_skip_blend: str = "logits"

  def __post_init__(self):
    # Normalise list-valued fields (e.g. from ml_collections) to tuples so the config hashes.
    for name in ("grid_shape", "widths", "blocks_per_level", "attention_levels", "cond_widths"):
      value = getattr(self, name)
      if not isinstance(value, tuple):
        try:
          object.__setattr__(self, name, tuple(int(v) for v in value))
        except TypeError as e:
          raise ValueError(f"ModelConfig.{name}: expected a sequence of ints, got {value!r}") from e
    # An ml_collections override of the 'auto' string arrives as a string ("128").
    for name in ("attention_chunk_size", "attention_key_chunk_size"):
      chunk = getattr(self, name)
      if isinstance(chunk, str) and chunk != AUTO:
        try:
          object.__setattr__(self, name, int(chunk))
        except ValueError as e:
          raise ValueError(f"ModelConfig.{name}: expected a positive int or {AUTO!r}, "
                           f"got {chunk!r}") from e
    self._validate()

  @property
  def is_resolved(self) -> bool:
    """True when no implementation switch is 'auto'."""
    return AUTO not in (self.conv_impl, self.attention_impl, self.attention_chunk_size,
                        self.attention_key_chunk_size)

  def resolved(self, backend: str | None = None) -> "ModelConfig":
    """A copy with every 'auto' switch replaced by `auto_choices(backend)`'s value (explicit
    values are kept). Deterministic: a function of the backend name only."""
    if self.is_resolved:
      return self
    choices = auto_choices(backend)
    return dataclasses.replace(self, **{k: v for k, v in choices.items() if getattr(self, k) == AUTO})

  # ------------------------------------------------------------------ derived quantities
  @property
  def num_levels(self) -> int:
    """L, the number of U-Net levels (downsampling steps)."""
    return len(self.widths)

  @property
  def motion_channels(self) -> int:
    """T * K: frames x joints folded into channels, as the official code."""
    return self.num_frames * self.num_joints

  @property
  def uiv_channels(self) -> int:
    """3 * T: UIV semantic channels x frames folded into channels."""
    return 3 * self.num_frames

  @property
  def level_shapes(self) -> tuple[tuple[int, int, int], ...]:
    """Spatial shape at levels 0 .. L (L = bottleneck), halving with ceil like the convs."""
    shapes = [tuple(self.grid_shape)]
    for _ in range(self.num_levels):
      shapes.append(tuple(_ceil_half(n) for n in shapes[-1]))
    return tuple(shapes)

  @property
  def compute_dtype(self):
    """The jnp dtype of activations."""
    return jnp.bfloat16 if self.dtype == "bfloat16" else jnp.float32

  @classmethod
  def from_dict(cls, values) -> "ModelConfig":
    """Build from a mapping (a dict, or an ml_collections ConfigDict via `.to_dict()` or as is).

    Missing fields keep their defaults; an unknown key raises ValueError listing the fields.
    """
    values = dict(values.to_dict() if hasattr(values, "to_dict") else values)
    for name, off in REMOVED_FIELDS.items():  # a config.json written before they were removed
      if name in values:
        if values[name] != off:
          raise ValueError(f"ModelConfig.{name}: removed (measured worse or no better, docs/history/results.md); "
                           f"only its off value {off!r} is accepted, got {values[name]!r}")
        del values[name]
    unknown = sorted(set(values) - set(cls.__dataclass_fields__))
    if unknown:
      raise ValueError(f"ModelConfig.from_dict: unknown field(s) {unknown}; known: "
                       f"{sorted(cls.__dataclass_fields__)}")
    return cls(**values)

  def replace(self, **changes) -> "ModelConfig":
    """A copy with `changes` applied (validated again)."""
    return dataclasses.replace(self, **changes)

  # ------------------------------------------------------------------ validation
  def _validate(self) -> None:
    def fail(field, expected, got):
      raise ValueError(f"ModelConfig.{field}: expected {expected}, got {got!r}")

    if len(self.grid_shape) != 3 or any(n < 1 for n in self.grid_shape):
      fail("grid_shape", "3 positive ints (X, Y, Z)", self.grid_shape)
    for name in ("attention_chunk_size", "attention_key_chunk_size"):
      chunk = getattr(self, name)
      if chunk != AUTO and (isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1):
        fail(name, f"a positive int or {AUTO!r}", chunk)
    for name in ("num_frames", "num_joints", "time_dim", "text_dim", "num_heads", "num_groups",
                 "cond_kernel", "regression_hidden"):
      if int(getattr(self, name)) < 1:
        fail(name, "a positive int", getattr(self, name))
    if self.time_dim % 2 or self.time_dim < 4:
      fail("time_dim", "an even int >= 4 (sin/cos halves)", self.time_dim)
    if self.cond_kernel % 2 == 0:
      fail("cond_kernel", "an odd kernel size", self.cond_kernel)
    num_levels = len(self.widths)
    if num_levels < 1 or any(w < 1 for w in self.widths):
      fail("widths", "a non-empty tuple of positive ints", self.widths)
    if len(self.blocks_per_level) != num_levels or any(b < 1 for b in self.blocks_per_level):
      fail("blocks_per_level", f"{num_levels} ints >= 1 (one per level)", self.blocks_per_level)
    if self.bottleneck_blocks < 1:
      fail("bottleneck_blocks", "an int >= 1", self.bottleneck_blocks)
    if len(self.cond_widths) != num_levels + 1 or any(w < 1 for w in self.cond_widths):
      fail("cond_widths", f"{num_levels + 1} positive ints (levels 0..L)", self.cond_widths)
    if any(not 0 <= l < num_levels for l in self.attention_levels):
      fail("attention_levels", f"level indices in [0, {num_levels})", self.attention_levels)
    if self.representation not in REPRESENTATIONS:
      fail("representation", f"one of {REPRESENTATIONS}", self.representation)
    if self.dtype not in DTYPES:
      fail("dtype", f"one of {DTYPES}", self.dtype)
    if self.attention_impl not in ATTENTION_IMPLS:
      fail("attention_impl", f"one of {ATTENTION_IMPLS}", self.attention_impl)
    if self.conv_impl not in CONV_IMPLS + (AUTO,):
      fail("conv_impl", f"one of {CONV_IMPLS + (AUTO,)}", self.conv_impl)
    if self.input_skip not in INPUT_SKIPS:
      fail("input_skip", f"one of {INPUT_SKIPS}", self.input_skip)
    if self.input_skip != "none" and self.representation != "heatmap":
      fail("input_skip", "'none' with representation='regression' (the skip acts on heatmap logits; "
           "pass --config.model.input_skip=none for the regression ablation)", self.input_skip)
    if self.input_skip_kernel < 1 or self.input_skip_kernel % 2 == 0:
      fail("input_skip_kernel", "an odd int >= 1", self.input_skip_kernel)
    if self.input_skip_blend not in SKIP_BLENDS:
      fail("input_skip_blend", f"one of {SKIP_BLENDS}", self.input_skip_blend)
    if not 0.0 <= self.dropout < 1.0:
      fail("dropout", "a rate in [0, 1)", self.dropout)
    factor = 2 ** num_levels
    if any(n % factor for n in self.grid_shape):
      fail("grid_shape", f"every side divisible by 2^L = {factor} (L = {num_levels} levels)",
           self.grid_shape)
    # GroupNorm inputs: every channel count that meets a norm must split into num_groups.
    g = self.num_groups
    normed = {"widths": self.widths, "cond_widths": self.cond_widths}
    for name, values in normed.items():
      if any(w % g for w in values):
        fail(name, f"every width divisible by num_groups = {g}", values)
    if self.representation == "heatmap" and self.motion_channels % g:
      fail("num_frames * num_joints", f"divisible by num_groups = {g} (input GroupNorm)",
           self.motion_channels)
    attended = [self.widths[l] for l in self.attention_levels]
    if self.bottleneck_attention:
      attended.append(self.widths[-1])
    if any(w % self.num_heads for w in attended):
      fail("num_heads", f"a divisor of every attended width {sorted(set(attended))}", self.num_heads)
    if not math.isfinite(self.norm_eps) or self.norm_eps <= 0:
      fail("norm_eps", "a positive float", self.norm_eps)
