"""The joint-wise input skip: a path from x_t straight to the logits, one joint at a time.

The official UNet4D folds the T x K joint heatmaps of x_t into channels and squeezes them
through its first convolution (880 -> 128 channels at the paper scale, 352 -> 16 tiny), and
every skip connection is stored after a stride-2 downsample. A rank-128 linear map cannot
carry 880 independent joint positions, so where x_t holds the answer (small t) the network
cannot read it back out: teacher-forced predictions at t = 1 and t = 500 agree (docs/results.md).

`JointwiseSkip` reads every (t, k) channel of x_t on its own, with one set of weights shared
by all channels, and returns the logits that channel's evidence gives and how much of a say
the U-Net keeps:

    z_c    = (w_x * w_y * w_z)(x_t[c]) / rms_voxels(...)       separable filter, started at the identity
    evidence_c = max(g(t) * log(z_c - KAPPA), log FLOOR)   (log FLOOR where z_c <= KAPPA)
    skip_c = gate_c * evidence_c
    gate_c = clip((max_voxels z_c - GATE_LO) / (GATE_HI - GATE_LO), 0, 1)   (no gradient)
    logits = (1 - gate_c) * unet_c + skip_c            (blend 'logits', the default)
    logits = log((1 - gate_c) softmax(unet_c) + gate_c softmax(evidence_c))   (blend 'mixture')

In noise units (z is normalised by its rms, which bounds the noise's std from above) only
voxels KAPPA = 3 rms above zero count as evidence: a Gaussian blob thresholded that way stays
symmetric about the joint, so softmax(log(z - KAPPA)) decodes the joint to sub-voxel precision,
while every other voxel sits at the constant log FLOOR (1e-5; 4096 of them weigh 0.04 against
a blob's ~100), noise included. The exponent g(t) only shapes the blob (g < 1 widens it towards
the target's width): the floor does not move with it, so widening never lets the background's
mass pull the decoded joint towards the grid's centre. The gate measures that
evidence by the channel's peak: the max of 4096 unit normals is about 3.6, a joint at small t
stands 15-45 rms high; from GATE_LO = 5 to GATE_HI = 10 the channel's logits pass from the
U-Net (the prior, what the conditions and the other joints say) to the joint's own evidence.
g(t) > 0 is learnt (a small MLP of the step's sinusoidal features, softplus, started at 1). Everything is scale-free: the same path works at any target scale and grid.
On a 16^3 grid with the calibrated scale it decodes joints from x_t to 0.03 / 0.05 / 0.09
voxel at t = 1 / 5 / 10 before any training (docs/model.md).

Costs: 3 x kernel multiply-adds per voxel and channel (paper scale, kernel 3: 0.9 GFLOP per
sample, against ~2.4 TFLOP for the U-Net), 3 * kernel + a few hundred parameters.
Shapes: x f32[B, X, Y, Z, C] (the folded layout, channel t * K + k), t int[B] ->
(skip logits f32[B, X, Y, Z, C], U-Net weight 1 - gate f32[B, 1, 1, 1, C]); given the U-Net's
logits f32[B, X, Y, Z, C] as well, -> the blended logits f32[B, X, Y, Z, C] (`blend`).
"""
from __future__ import annotations

import contextlib
from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from uniinter_jax.models.config import SKIP_BLENDS
from uniinter_jax.models.embeddings import sinusoidal_embedding

INIT_GAIN = 1.0
KAPPA = 3.0
FLOOR = 1e-5
GATE_LO, GATE_HI = 5.0, 10.0
_FEATURES = 32


def separable_filter(x: jax.Array, taps: tuple[jax.Array, jax.Array, jax.Array]) -> jax.Array:
  """Zero-padded 'same' correlation of every channel with the separable kernel wx (x) wy (x) wz.

  Differentiable in both arguments. The taps' gradient is formed as one Gram product per axis
  (`_tap_gradient`), not by autodiff's k shifted reductions of the volume: the tiny recipe's
  training step faster (docs/benchmarks.md); `autodiff_filter` is the reference.

  Args:
    x: f32[B, X, Y, Z, C].
    taps: (w_x, w_y, w_z), each f32[k] with k odd (centre tap at k // 2).
  Returns:
    f32[B, X, Y, Z, C]: y[i, j, l] = sum_{a, b, c} w_x[a] w_y[b] w_z[c] x[i + a - k//2, ...].
  """
  if x.ndim != 5:
    raise ValueError(f"separable_filter: x must be [B, X, Y, Z, C], got shape {x.shape}")
  if len(taps) != 3:
    raise ValueError(f"separable_filter: taps must be (w_x, w_y, w_z), got {len(taps)} vectors")
  for w in taps:
    if w.ndim != 1 or w.shape[0] % 2 == 0:
      raise ValueError(f"separable_filter: taps must be 1-D of odd length, got shape {w.shape}")
  if _AUTODIFF_FILTER:
    return _filter_stages(x, tuple(taps))[-1]
  return _separable_filter(x, tuple(taps))


_AUTODIFF_FILTER = False


@contextlib.contextmanager
def autodiff_filter():
  """A context in which `separable_filter` traced inside it is differentiated by autodiff (the
  taps' gradient as k shifted reductions per axis): the reference that `experiments.benchmark
  train --reference=filter-autodiff` times. The same gradients to float rounding."""
  global _AUTODIFF_FILTER
  previous, _AUTODIFF_FILTER = _AUTODIFF_FILTER, True
  try:
    yield
  finally:
    _AUTODIFF_FILTER = previous


def _correlate(x: jax.Array, w: jax.Array, axis: int) -> jax.Array:
  """Zero-padded 'same' correlation of x with the 1-D taps w along `axis`."""
  k = w.shape[0]
  r = k // 2
  pad = [(0, 0)] * x.ndim
  pad[axis] = (r, r)
  xp = jnp.pad(x, pad)
  n = x.shape[axis]
  return sum(w[a] * jax.lax.slice_in_dim(xp, a, a + n, axis=axis) for a in range(k))


def _filter_stages(x: jax.Array, taps: tuple) -> list:
  """[x, after w_x, after w_x and w_y, the filtered x]."""
  stages = [x]
  for axis, w in zip((1, 2, 3), taps):
    stages.append(_correlate(stages[-1], w, axis))
  return stages


def _tap_gradient(g: jax.Array, u: jax.Array, axis: int, k: int) -> jax.Array:
  """f[k]: d[a] = sum over every index of g[..., i, ...] u[..., i + a - k//2, ...] along `axis`
  (zero outside the volume): the gradient of `_correlate(u, w, axis)`'s taps given its output's
  cotangent g. Formed as the Gram matrix M[i, j] = sum g[.., i, ..] u[.., j, ..] (one batched
  matrix product: the dimensions after `axis` contracted, those before it batched, so neither
  operand is transposed), whose diagonals are the taps' sums."""
  n = g.shape[axis]
  batch = tuple(range(axis))
  contract = tuple(range(axis + 1, g.ndim))
  m = jax.lax.dot_general(g, u, ((contract, contract), (batch, batch)),
                          precision=jax.lax.Precision.HIGHEST)
  m = jnp.sum(m.reshape(-1, n, n), axis=0)
  return jnp.stack([jnp.trace(m, offset=a - k // 2) for a in range(k)])


@jax.custom_vjp
def _separable_filter(x: jax.Array, taps: tuple) -> jax.Array:
  return _filter_stages(x, taps)[-1]


def _separable_filter_fwd(x, taps):
  stages = _filter_stages(x, taps)
  return stages[-1], (tuple(stages[:-1]), taps)


def _separable_filter_bwd(res, g):
  stages, taps = res
  grads = [None, None, None]
  for i in (2, 1, 0):
    w = taps[i]
    grads[i] = _tap_gradient(g, stages[i], i + 1, w.shape[0]).astype(w.dtype)
    g = _correlate(g, w[::-1], i + 1)  # the transpose of a correlation: the flipped taps'
  return g, tuple(grads)


_separable_filter.defvjp(_separable_filter_fwd, _separable_filter_bwd)


def _delta(k: int):
  def init(key, shape, dtype=jnp.float32):
    del key
    return jnp.asarray(np.eye(1, k, k // 2, dtype=np.float32)[0], dtype)
  return init


def blend(unet_logits: jax.Array, evidence: jax.Array, gate: jax.Array, mode: str) -> jax.Array:
  """The channel's logits from the U-Net's and the evidence's, by the gate (softmax over X, Y, Z).

  'logits': (1 - g) unet + g evidence, a product of the two distributions tempered by the gate.
    At a half-open gate the floor's contrast is halved too: log FLOOR / 2 lets the 4,096
    background voxels of a 16^3 grid carry about the blob's mass (docs/results.md, the t = 50
    teacher-forced bump).
  'mixture': log((1 - g) softmax(unet) + g softmax(evidence)), the gated mixture of the two
    distributions: each keeps its own contrast, and the decoded joint (the softmax's mean) is
    the gate-weighted mean of the two decoded joints, so its error is at most the weighted mean
    of theirs. Normalised log-probabilities (softmax of them is the mixture). A flat U-Net
    (early in training) takes 1 - g of the mass uniformly, where the logit blend ignores it.
  Equal at g = 0 (the U-Net's distribution) and g = 1 (the evidence's), up to a constant per channel.

  Args:
    unet_logits, evidence: f32[B, X, Y, Z, C]; gate: f32[B, 1, 1, 1, C] in [0, 1].
    mode: one of `models.config.SKIP_BLENDS`.
  """
  if mode == "logits":
    return (1.0 - gate) * unet_logits + gate * evidence
  if mode != "mixture":
    raise ValueError(f"mode: expected one of {SKIP_BLENDS}, got {mode!r}")
  tiny = 1e-30  # log(tiny) = -69: a closed side contributes exp(-69) relative, nothing in float32
  axes = (1, 2, 3)
  lu = jax.nn.log_softmax(unet_logits, axis=axes) + jnp.log(jnp.maximum(1.0 - gate, tiny))
  le = jax.nn.log_softmax(evidence, axis=axes) + jnp.log(jnp.maximum(gate, tiny))
  return jnp.logaddexp(lu, le)


def mixture_probabilities(unet_logits: jax.Array, evidence: jax.Array, gate: jax.Array,
                          evidence_max: jax.Array | None = None) -> jax.Array:
  """The voxel distribution of the 'mixture' blend, (1 - g) softmax(unet) + g softmax(evidence),
  computed as probabilities: `softmax(blend(..., 'mixture'))` to float rounding, without the
  blend's log-softmaxes, logaddexp and the final softmax (the sampler's output, which needs only
  the distribution; the tiny recipe's sample 1.10x faster, docs/benchmarks.md).

  Args:
    unet_logits, evidence: f32[B, X, Y, Z, C]; gate: f32[B, 1, 1, 1, C] in [0, 1].
    evidence_max: f32[B, 1, 1, 1, C], the evidence's max over the voxels where the caller knows
      it without a pass over the volume (it only shifts the exponent); default: computed.
  Returns:
    f32[B, X, Y, Z, C], each channel summing to 1 over the voxels.
  """
  axes = (1, 2, 3)
  if evidence_max is None:
    evidence_max = jnp.max(evidence, axis=axes, keepdims=True)
  pu = jnp.exp(unet_logits - jnp.max(unet_logits, axis=axes, keepdims=True))
  pe = jnp.exp(evidence - evidence_max)
  # one normalisation per channel, folded into the weights: no normalised volume is formed
  wu = (1.0 - gate) / jnp.sum(pu, axis=axes, keepdims=True)
  we = gate / jnp.sum(pe, axis=axes, keepdims=True)
  return wu * pu + we * pe


class MixtureParts(NamedTuple):
  """The 'mixture' blend before it is formed: p = (1 - gate) softmax(unet_logits) +
  gate softmax(evidence) per channel (`losses.fused_mixture_terms` takes them).

  unet_logits, evidence: f32[B, X, Y, Z, C]; gate, evidence_max (the evidence's max over the
  voxels, no gradient): f32[B, 1, 1, 1, C].
  """
  unet_logits: jax.Array
  evidence: jax.Array
  gate: jax.Array
  evidence_max: jax.Array


class JointwiseSkip(nn.Module):
  """See the module docstring.

  Attributes:
    kernel: odd length of each 1-D tap vector.
    blend: how the U-Net's logits and the evidence combine (`blend`), when the call is given
      the U-Net's logits.
  """
  kernel: int = 3
  blend: str = "logits"

  @nn.compact
  def __call__(self, x: jax.Array, t: jax.Array, unet_logits: jax.Array | None = None, *,
               probabilities: bool = False, mixture_parts: bool = False):
    """(skip logits gate * evidence, U-Net weight 1 - gate), or, with `unet_logits`
    (f32[B, X, Y, Z, C]), the blended logits f32[B, X, Y, Z, C]; with `probabilities=True` as
    well, their softmax over the voxels (`mixture_probabilities` for the 'mixture' blend);
    with `mixture_parts=True` instead, the 'mixture' blend's `MixtureParts`."""
    if (probabilities or mixture_parts) and unet_logits is None:
      flag = "probabilities" if probabilities else "mixture_parts"
      raise ValueError(f"JointwiseSkip: {flag}=True needs unet_logits")
    if mixture_parts and (probabilities or self.blend != "mixture"):
      raise ValueError("JointwiseSkip: mixture_parts=True needs blend='mixture' and probabilities=False, "
                       f"got blend={self.blend!r}, probabilities={probabilities}")
    x = x.astype(jnp.promote_types(x.dtype, jnp.float32))
    taps = tuple(self.param(f"taps_{a}", _delta(self.kernel), (self.kernel,)) for a in "xyz")
    z = separable_filter(x, taps)
    rms = jnp.sqrt(jnp.mean(jnp.square(z), axis=(1, 2, 3), keepdims=True) + 1e-12)
    h = sinusoidal_embedding(t, _FEATURES)
    h = nn.silu(nn.Dense(_FEATURES, name="gain_fc1")(h))
    bias = float(np.log(np.expm1(INIT_GAIN)))
    g = nn.softplus(nn.Dense(1, kernel_init=nn.initializers.zeros,
                             bias_init=nn.initializers.constant(bias), name="gain_fc2")(h))
    z = z / rms
    z_max = jnp.max(z, axis=(1, 2, 3), keepdims=True)
    gate = jax.lax.stop_gradient(jnp.clip((z_max - GATE_LO) / (GATE_HI - GATE_LO), 0.0, 1.0))
    log_floor = float(np.log(FLOOR))

    def evidence_of(v):
      core = g[:, None, None, None, :] * jnp.log(jnp.maximum(v - KAPPA, 1e-30))
      return jnp.maximum(jnp.where(v > KAPPA, core, log_floor), log_floor)

    evidence = evidence_of(z)
    if mixture_parts:
      return MixtureParts(unet_logits, evidence, gate, jax.lax.stop_gradient(evidence_of(z_max)))
    if probabilities and self.blend == "mixture":
      # the evidence rises with z (g > 0), so its max is the peak's: no pass over the volume
      return mixture_probabilities(unet_logits, evidence, gate, evidence_of(z_max))
    if probabilities:
      return jax.nn.softmax(blend(unet_logits, evidence, gate, self.blend), axis=(1, 2, 3))
    if unet_logits is not None:
      return blend(unet_logits, evidence, gate, self.blend)
    return gate * evidence, 1.0 - gate
