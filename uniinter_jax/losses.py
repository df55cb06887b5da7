"""Training losses of Uni-Inter, in the paper's form and in the official code's form.

Paper (default, `LossConfig.paper()`):
  L = L_rec + 0.1 L_pos + 0.1 L_vel + 0.1 L_sk + 1.0 L_ori
with squared-L2 terms on the decoded joints (metres by default, since the
paper grid's voxels are anisotropic), L_sk on the paper's bone vectors
s = j_parent - j_child, and L_ori = 1 - cos(d0_hat, d0) on the first-frame
heading (`skeleton.heading`). Every masked mean divides by the mask's sum
(docs/deviations.md, "Masked means"), so padding or out-of-grid joints never dilute a term.

Official (`LossConfig.official()`), what the official PyTorch training loop
computes: each of position, velocity, bone direction (+ its temporal
difference) and bone length (+ its temporal difference) as MSE + L1 in voxel
units on mask-multiplied arrays averaged over all elements, a first-frame
normal term 1 - cos with weight 10 (unmasked), and the heatmap term
1e6 * (MSE + L1) on mask-multiplied volumes.

Shapes: joints f32[..., T, K, 3], heatmaps f32[..., T, K, X, Y, Z], masks
bool[..., T, K]; leading dims (a batch) are averaged together with T and K,
so a batched call divides by the batch's total mask sum.
"""
from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from uniinter_jax import _validate, heatmap
from uniinter_jax import skeleton as sk
from uniinter_jax.grid import Grid

VARIANTS = ("paper", "official")
UNITS = ("metres", "voxels")
REC_NORMS = ("mean", "target")


@dataclasses.dataclass(frozen=True)
class LossConfig:
  """Which loss to compute and its weights (frozen, hashable: a static jit argument).

  variant: "paper" (squared L2 terms, mask-sum means) or "official" (MSE + L1
    terms of the official code, element-count means).
  units: joint units for the paper variant, "metres" (default) or "voxels"
    (the official code's); the official variant always uses voxels.
  *_weight: lambda of each term; L_rec has weight `rec_weight`.
  rec_norm: how L_rec is normalised per (t, k): "mean" (both variants as published: the
    mean over voxels, which makes the paper's term ~1e-6 and needs the official code's 1e6
    weight) or "target" (divided by the target's own norm, sum_v (p_hat - p)^2 / sum_v p^2,
    and for the official variant also sum_v |p_hat - p| / sum_v p: 0 for a perfect and
    about 2 for a disjoint prediction at any grid size, sigma or target scale, so the term's
    gradient is comparable to the joint terms'; docs/deviations.md).
  fused: how the training step computes L_rec and the decode (not what it computes):
    False (default) materialises the dense target and the softmax volumes; True uses
    `fused_heatmap_terms` on the logits and the target's 1-D factors (same values to float
    rounding, the target is never stored; see docs/deviations.md).
  """
  variant: str = "paper"
  units: str = "metres"
  rec_weight: float = 1.0
  pos_weight: float = 0.1
  vel_weight: float = 0.1
  sk_weight: float = 0.1
  ori_weight: float = 1.0
  rec_norm: str = "mean"
  fused: bool = False

  def __post_init__(self):
    if self.rec_norm not in REC_NORMS:
      raise ValueError(f"rec_norm: expected one of {REC_NORMS}, got {self.rec_norm!r}")
    if self.variant not in VARIANTS:
      raise ValueError(f"variant: expected one of {VARIANTS}, got {self.variant!r}")
    if self.units not in UNITS:
      raise ValueError(f"units: expected one of {UNITS}, got {self.units!r}")

  @classmethod
  def paper(cls, **overrides) -> "LossConfig":
    """The paper's loss: lambda_1..4 = 0.1, 0.1, 0.1, 1; metres."""
    return cls(**overrides)

  @classmethod
  def official(cls, **overrides) -> "LossConfig":
    """The official code's loss: weights 1e6 (heatmap), 1, 1, 1 and 10 (normal); voxels."""
    kw = dict(variant="official", units="voxels", rec_weight=1e6, pos_weight=1.0, vel_weight=1.0,
              sk_weight=1.0, ori_weight=10.0)
    kw.update(overrides)
    return cls(**kw)


# -- helpers -------------------------------------------------------------------

def _masked_mean(values: jax.Array, mask: jax.Array | None) -> jax.Array:
  """Mean of `values` over entries where `mask` is True (0 when none is)."""
  if mask is None:
    return jnp.mean(values)
  mask = jnp.broadcast_to(mask, values.shape).astype(values.dtype)
  return jnp.sum(values * mask) / jnp.maximum(jnp.sum(mask), 1.0)


def _pair(pred, target, tail, names=("pred", "target")):
  _validate.check_rank_tail(names[0], pred, tail)
  _validate.check_rank_tail(names[1], target, tail)
  if jnp.shape(pred) != jnp.shape(target):
    raise ValueError(f"{names[1]}: expected the shape of {names[0]} {jnp.shape(pred)}, got {jnp.shape(target)}")
  return jnp.asarray(pred), jnp.asarray(target)


def _mask_for(mask, shape, name="mask"):
  if mask is None:
    return None
  return _validate.check_mask(name, mask, shape)


# -- paper terms -----------------------------------------------------------------

def reconstruction(pred: jax.Array, target: jax.Array, mask: jax.Array | None = None, *,
                   norm: str = "mean") -> jax.Array:
  """L_rec: squared error between distributions.

  Args:
    pred, target: f32[..., T, K, X, Y, Z] heatmaps.
    mask: optional bool[..., T, K]; the mean runs over valid (t, k).
    norm: "mean" (the paper: the mean over voxels) or "target" (the sum over voxels divided
      by sum_v target^2: a relative error, see `LossConfig.rec_norm`).
  Returns:
    scalar.
  """
  pred, target = _pair(pred, target, (None, None, None, None, None))
  mask = _mask_for(mask, pred.shape[:-3])
  if norm not in REC_NORMS:
    raise ValueError(f"norm: expected one of {REC_NORMS}, got {norm!r}")
  if norm == "mean":
    per_tk = jnp.mean(jnp.square(pred - target), axis=(-3, -2, -1))
  else:
    per_tk = jnp.sum(jnp.square(pred - target), axis=(-3, -2, -1)) / jnp.maximum(
        jnp.sum(jnp.square(target), axis=(-3, -2, -1)), 1e-30)
  return _masked_mean(per_tk, mask)


def position(pred: jax.Array, target: jax.Array, mask: jax.Array | None = None) -> jax.Array:
  """L_pos: mean over valid joints of ||j_hat - j||^2.

  pred, target: f32[..., T, K, 3]; mask: bool[..., T, K]. Returns a scalar in
  the joints' unit squared.
  """
  pred, target = _pair(pred, target, (None, None, 3))
  mask = _mask_for(mask, pred.shape[:-1])
  return _masked_mean(jnp.sum(jnp.square(pred - target), -1), mask)


def velocity(pred: jax.Array, target: jax.Array, mask: jax.Array | None = None) -> jax.Array:
  """L_vel: mean over valid joints and frame pairs of ||d/dt j_hat - d/dt j||^2.

  d/dt is the forward difference between consecutive frames (unit per frame);
  a pair counts when the joint is valid in both frames.
  pred, target: f32[..., T, K, 3] with T >= 2; mask: bool[..., T, K].
  """
  pred, target = _pair(pred, target, (None, None, 3))
  if pred.shape[-3] < 2:
    raise ValueError(f"pred: expected at least 2 frames on axis -3, got shape {pred.shape}")
  mask = _mask_for(mask, pred.shape[:-1])
  dv = jnp.diff(pred, axis=-3) - jnp.diff(target, axis=-3)
  m = None if mask is None else mask[..., 1:, :] & mask[..., :-1, :]
  return _masked_mean(jnp.sum(jnp.square(dv), -1), m)


def skeleton(pred: jax.Array, target: jax.Array, mask: jax.Array | None = None) -> jax.Array:
  """L_sk: mean over valid bones of ||s_hat - s||^2, s = j_parent - j_child.

  pred, target: f32[..., 22, 3]; mask: bool[..., 22]. A bone is valid when
  both its joints are.
  """
  pred, target = _pair(pred, target, (sk.NUM_JOINTS, 3))
  mask = _mask_for(mask, pred.shape[:-1])
  ds = sk.bone_vectors(pred) - sk.bone_vectors(target)
  m = None if mask is None else mask[..., sk.BONE_PARENTS] & mask[..., sk.BONE_CHILDREN]
  return _masked_mean(jnp.sum(jnp.square(ds), -1), m)


def orientation(pred: jax.Array, target: jax.Array, mask: jax.Array | None = None) -> jax.Array:
  """L_ori: 1 - cos(d0_hat, d0) of the first-frame headings (`skeleton.heading`).

  pred, target: f32[..., T, 22, 3]; mask: bool[..., T, 22]: a sequence counts
  when its first-frame pelvis and hips are valid. Mean over sequences.
  """
  pred, target = _pair(pred, target, (None, sk.NUM_JOINTS, 3))
  mask = _mask_for(mask, pred.shape[:-1])
  cos = jnp.sum(sk.heading(pred) * sk.heading(target), -1)
  m = None if mask is None else (mask[..., 0, sk.PELVIS] & mask[..., 0, sk.LEFT_HIP] & mask[..., 0, sk.RIGHT_HIP])
  return _masked_mean(1.0 - cos, m)


# -- official terms -------------------------------------------------------------------

def _mse_l1(a, b):
  d = a - b
  return jnp.mean(jnp.square(d)) + jnp.mean(jnp.abs(d))


def _with_temporal(a, b):
  """MSE + L1 of a - b, plus MSE + L1 of their frame differences (axis -3)."""
  return _mse_l1(a, b) + _mse_l1(jnp.diff(a, axis=-3), jnp.diff(b, axis=-3))


def _official_bones(x):
  v = x[..., sk.BONE_CHILDREN, :] - x[..., sk.BONE_PARENTS, :]
  length = jnp.sqrt(jnp.sum(v * v, -1, keepdims=True))
  return v / (length + 1e-8), length


def official_terms(pred_heatmap, target_heatmap, pred_voxels, target_voxels, mask=None, *,
                   rec_norm: str = "mean") -> dict:
  """The official code's unweighted loss terms, in voxel units.

  Args:
    pred_heatmap, target_heatmap: f32[..., T, K, X, Y, Z] or both None (regression).
    pred_voxels, target_voxels: f32[..., T, 22, 3] continuous voxel coordinates.
    mask: bool[..., T, 22] or None (all valid).
    rec_norm: "mean" (official: MSE + L1 over all elements) or "target" (per (t, k) the sums
      of the squared and absolute errors over voxels divided by sum_v target^2 and
      sum_v target, then the mean over (t, k), masked entries counting 0 as officially).
  Returns:
    dict with "rec" (heatmap MSE + L1), "pos", "vel", "sk" (bone direction and
    length, each with its temporal difference) and "ori" (1 - cos of the
    first-frame pelvis-plane normals, unmasked as the official code).
  """
  p, g = _pair(pred_voxels, target_voxels, (None, sk.NUM_JOINTS, 3), ("pred_voxels", "target_voxels"))
  m = jnp.ones(p.shape[:-1], p.dtype) if mask is None else _mask_for(mask, p.shape[:-1]).astype(p.dtype)
  pm, gm = p * m[..., None], g * m[..., None]
  terms = {"pos": _mse_l1(pm, gm),
           "vel": _mse_l1(jnp.diff(pm, axis=-3), jnp.diff(gm, axis=-3))}
  pd, pl = _official_bones(pm)
  gd, gl = _official_bones(gm)
  terms["sk"] = _with_temporal(pd, gd) + _with_temporal(pl, gl)

  def normal(x):
    x0 = x[..., 0, :, :]
    n = jnp.cross(x0[..., sk.LEFT_HIP, :] - x0[..., sk.PELVIS, :], x0[..., sk.RIGHT_HIP, :] - x0[..., sk.PELVIS, :])
    return n / (jnp.sqrt(jnp.sum(n * n, -1, keepdims=True)) + 1e-8)

  npred, ngt = normal(p), normal(g)
  denom = jnp.maximum(jnp.linalg.norm(npred, axis=-1) * jnp.linalg.norm(ngt, axis=-1), 1e-8)
  terms["ori"] = jnp.mean(1.0 - jnp.sum(npred * ngt, -1) / denom)
  if pred_heatmap is not None or target_heatmap is not None:
    ph, gh = _pair(pred_heatmap, target_heatmap, (None, None, None, None, None), ("pred_heatmap", "target_heatmap"))
    mh = m[..., None, None, None]
    if rec_norm == "mean":
      terms["rec"] = _mse_l1(ph * mh, gh * mh)
    else:
      d = (ph - gh) * mh
      vox = (-3, -2, -1)
      per_tk = (jnp.sum(d * d, vox) / jnp.maximum(jnp.sum(gh * gh, vox), 1e-30)
                + jnp.sum(jnp.abs(d), vox) / jnp.maximum(jnp.sum(jnp.abs(gh), vox), 1e-30))
      terms["rec"] = jnp.mean(per_tk)
  return terms


# -- fused heatmap terms ----------------------------------------------------------------

def fused_heatmap_terms(logits: jax.Array, factors, grid: Grid, *, mask: jax.Array | None = None,
                        variant: str = "paper", channels_last: bool = False, rec_norm: str = "mean"
                        ) -> tuple[jax.Array, jax.Array]:
  """Per-sample L_rec and the soft-argmax joints straight from the denoiser's logits.

  Equal (to float rounding) to `softmax_volume` -> `reconstruction` / the official heatmap
  term, and `heatmap.decode`, against the target `heatmap.outer3(*factors)`; but the target
  only ever appears inside fused reductions (a broadcast product of three 1-D factors), and
  the softmax is recomputed from the logits inside each reduction, so under jit nothing of
  the size of a heatmap batch is stored but the logits themselves and, in the backward pass
  (a custom VJP, `_softmax_terms`), their gradient and at most one softmax volume.

  Args:
    logits: f32[B, T, K, X, Y, Z], or with `channels_last` f32[B, X, Y, Z, T * K] (channel
      t * K + k: `Denoiser(..., return_logits=True, channels_last=True)`).
    factors: (f_x f32[B, T, K, X], f_y [B, T, K, Y], f_z [B, T, K, Z]) of the target
      (`heatmap.gaussian_factors`).
    grid: the voxel grid (decode to world metres).
    mask: optional bool[B, T, K] validity.
    variant: "paper" (masked mean over valid (t, k) of the voxel-mean squared error, as
      `reconstruction`) or "official" (MSE + L1 of the mask-multiplied volumes over all
      elements, as `official_terms`' "rec").
    rec_norm: "mean" or "target" (`LossConfig.rec_norm`; the target's sums come from its
      factors: sum_v p^2 = prod_a sum f_a^2).
  Returns:
    (rec f32[B] per sample, pred_joints f32[B, T, K, 3] world metres).
  """
  logits = jnp.asarray(logits)
  dtype = jnp.promote_types(logits.dtype, jnp.float32)
  fx, fy, fz, m, sizes = _check_factors(logits, factors, grid, mask, variant, rec_norm, channels_last, "logits")
  logits = logits.astype(dtype)
  if channels_last:  # logits [B, X, Y, Z, C]
    vox = (1, 2, 3)
    gx, gy, gz = heatmap.folded_factors(fx, fy, fz)
  else:  # logits [B, T, K, X, Y, Z]
    vox = (3, 4, 5)
    gx, gy, gz = fx[..., :, None, None], fy[..., None, :, None], fz[..., None, None, :]
  sq, ab, coords = _softmax_terms(logits, gx, gy, gz, vox, variant == "official")
  return _rec_and_joints(sq, ab, coords, (fx, fy, fz), m, sizes, grid, variant, rec_norm)


def fused_mixture_terms(unet_logits: jax.Array, evidence: jax.Array, gate: jax.Array,
                        evidence_max: jax.Array, factors, grid: Grid, *, mask: jax.Array | None = None,
                        variant: str = "paper", rec_norm: str = "mean") -> tuple[jax.Array, jax.Array]:
  """`fused_heatmap_terms` of the jointwise skip's gated mixture, from its parts.

  The prediction is p = (1 - g) softmax(unet_logits) + g softmax(evidence) per channel
  (`models.skip.blend(..., 'mixture')`, whose softmax is p). The same values as
  `fused_heatmap_terms(blend(...), ...)` to float rounding, without the blend's log-softmaxes,
  logaddexp and the terms' own softmax, or their backward passes: a custom VJP
  (`_mixture_terms`) recomputes the two exponentials and forms both logits' gradients in one
  element-wise pass, from sums its forward pass already formed.

  Args:
    unet_logits, evidence: f32[B, X, Y, Z, T * K] (the folded layout, channel t * K + k).
    gate: f32[B, 1, 1, 1, T * K] in [0, 1], the evidence's weight.
    evidence_max: f32[B, 1, 1, 1, T * K], the evidence's max over the voxels (any value near it
      keeps the exponentials in range: the result does not depend on it).
    factors, grid, mask, variant, rec_norm: as `fused_heatmap_terms`.
  Returns:
    (rec f32[B] per sample, pred_joints f32[B, T, K, 3] world metres).
  """
  unet_logits, evidence = jnp.asarray(unet_logits), jnp.asarray(evidence)
  dtype = jnp.promote_types(unet_logits.dtype, jnp.float32)
  fx, fy, fz, m, sizes = _check_factors(unet_logits, factors, grid, mask, variant, rec_norm, True, "unet_logits")
  shape = unet_logits.shape
  for name, v, want in (("evidence", evidence, shape), ("gate", gate, (shape[0], 1, 1, 1, shape[-1])),
                        ("evidence_max", evidence_max, (shape[0], 1, 1, 1, shape[-1]))):
    if tuple(jnp.shape(v)) != tuple(want):
      raise ValueError(f"{name}: expected shape {tuple(want)}, got {tuple(jnp.shape(v))}")
  gx, gy, gz = heatmap.folded_factors(fx, fy, fz)
  sq, ab, coords = _mixture_terms(unet_logits.astype(dtype), evidence.astype(dtype), jnp.asarray(gate, dtype),
                                  jnp.asarray(evidence_max, dtype), gx, gy, gz, variant == "official")
  return _rec_and_joints(sq, ab, coords, (fx, fy, fz), m, sizes, grid, variant, rec_norm)


def _check_factors(logits, factors, grid, mask, variant, rec_norm, channels_last, name):
  """Validated (f_x, f_y, f_z, mask as floats or None, grid sizes) of the fused terms."""
  if not isinstance(grid, Grid):
    raise ValueError(f"grid: expected a uniinter_jax.Grid, got {type(grid).__name__}")
  if variant not in VARIANTS:
    raise ValueError(f"variant: expected one of {VARIANTS}, got {variant!r}")
  if rec_norm not in REC_NORMS:
    raise ValueError(f"rec_norm: expected one of {REC_NORMS}, got {rec_norm!r}")
  if len(factors) != 3:
    raise ValueError(f"factors: expected (f_x, f_y, f_z), got {len(factors)} arrays")
  dtype = jnp.promote_types(logits.dtype, jnp.float32)
  fx, fy, fz = (jnp.asarray(f).astype(dtype) for f in factors)
  if fx.ndim != 4:
    raise ValueError(f"factors: expected f_x of shape [B, T, K, X], got {fx.shape}")
  b, t, k = fx.shape[:3]
  sizes = tuple(grid.shape)
  expected = (b,) + sizes + (t * k,) if channels_last else (b, t, k) + sizes
  if tuple(jnp.shape(logits)) != expected:
    raise ValueError(f"{name}: expected shape {expected} (channels_last={channels_last}), got "
                     f"{tuple(jnp.shape(logits))}")
  for fname, f, n in (("f_y", fy, sizes[1]), ("f_z", fz, sizes[2]), ("f_x", fx, sizes[0])):
    if f.shape != (b, t, k, n):
      raise ValueError(f"factors: expected {fname} of shape {(b, t, k, n)}, got {f.shape}")
  m = None if mask is None else _mask_for(mask, (b, t, k)).astype(dtype)
  return fx, fy, fz, m, sizes


def _rec_and_joints(sq, ab, coords, factors, m, sizes, grid, variant, rec_norm):
  """(rec f32[B], joints f32[B, T, K, 3]) from the voxel sums of the fused terms."""
  fx, fy, fz = factors
  b, t, k = fx.shape[:3]
  voxel = jnp.stack([c.reshape(b, t, k) for c in coords], axis=-1)
  sq = sq.reshape(b, t, k)
  volume = float(sizes[0] * sizes[1] * sizes[2])
  if rec_norm == "target":
    sq = sq / jnp.maximum(jnp.prod(jnp.stack([jnp.sum(f * f, -1) for f in (fx, fy, fz)]), 0), 1e-30)
    ab = ab.reshape(b, t, k) / jnp.maximum(jnp.prod(jnp.stack([jnp.sum(f, -1) for f in (fx, fy, fz)]), 0), 1e-30)
    volume = 1.0
  if variant == "paper":
    per_tk = sq / volume
    if m is None:
      rec = jnp.mean(per_tk, axis=(1, 2))
    else:
      rec = jnp.sum(per_tk * m, axis=(1, 2)) / jnp.maximum(jnp.sum(m, axis=(1, 2)), 1.0)
  else:
    per_tk = sq + ab.reshape(b, t, k)
    if m is not None:
      per_tk = per_tk * m
    rec = jnp.sum(per_tk, axis=(1, 2)) / (t * k * volume)
  return rec, grid.voxel_to_world(voxel)


def _unbroadcast(v: jax.Array, shape) -> jax.Array:
  """Sum v over the axes where `shape` is 1 (v's broadcast of an array of that shape)."""
  axes = tuple(i for i, (n, m) in enumerate(zip(shape, v.shape)) if n == 1 and m != 1)
  return jnp.sum(v, axis=axes, keepdims=True) if axes else v


@functools.partial(jax.custom_vjp, nondiff_argnums=(4, 5))
def _softmax_terms(logits, gx, gy, gz, vox, official):
  """Voxel-softmax reductions against the target gx * gy * gz (broadcast, never stored).

  p = softmax of logits over the `vox` axes; T = gx * gy * gz. Returns, with the vox axes
  kept as size 1: (sum (p - T)^2, sum |p - T| (official; else zeros), (c_0, c_1, c_2)) with
  c_a = sum(p * index along vox[a]) / sum(p), the soft-argmax in voxel units.

  Its backward pass recomputes p from the logits and the log-sum-exp (the only residuals of
  the logits' size are the logits themselves) and forms dlogits = p * (dp - sum(p * dp)) in one
  element-wise pass, with no reduction over the volume: of sum(p * dp), the soft-argmax part
  sum(p * (index - c_a)) / sum(p) is zero (c_a is that weighted mean), and the rest,
  2 g_sq sum(p * (p - T)) (+ g_ab sum(p * sign(p - T)) for the official variant), uses sums the
  forward pass already formed.
  """
  return _softmax_terms_fwd(logits, gx, gy, gz, vox, official)[0]


def _vox_index(logits, vox, a):
  return jax.lax.broadcasted_iota(logits.dtype, tuple(n if i == vox[a] else 1 for i, n in enumerate(logits.shape)),
                                  vox[a])


def _softmax_terms_fwd(logits, gx, gy, gz, vox, official):
  lse = jax.nn.logsumexp(logits, axis=vox, keepdims=True)
  p = jnp.exp(logits - lse)
  diff = p - gx * gy * gz
  sq = jnp.sum(diff * diff, axis=vox, keepdims=True)
  ab = jnp.sum(jnp.abs(diff), axis=vox, keepdims=True) if official else jnp.zeros_like(sq)
  total = jnp.sum(p, axis=vox, keepdims=True)
  coords = tuple(jnp.sum(p * _vox_index(logits, vox, a), axis=vox, keepdims=True) / total for a in range(3))
  p_diff = jnp.sum(p * diff, axis=vox, keepdims=True)  # for the backward's sum(p * dp)
  p_sign = jnp.sum(p * jnp.sign(diff), axis=vox, keepdims=True) if official else None
  return (sq, ab, coords), (logits, lse, gx, gy, gz, total, coords, p_diff, p_sign)


def _softmax_terms_bwd(vox, official, res, cts):
  logits, lse, gx, gy, gz, total, coords, p_diff, p_sign = res
  g_sq, g_ab, g_coords = cts
  p = jnp.exp(logits - lse)
  diff = p - gx * gy * gz
  d_rec = 2.0 * diff * g_sq
  if official:
    d_rec = d_rec + jnp.sign(diff) * g_ab
  dp = d_rec
  for a in range(3):
    dp = dp + g_coords[a] * (_vox_index(logits, vox, a) - coords[a]) / total
  p_dp = 2.0 * g_sq * p_diff  # = sum(p * dp): the coordinate terms sum to zero
  if official:
    p_dp = p_dp + g_ab * p_sign
  dlogits = p * (dp - p_dp)
  return (dlogits, _unbroadcast(-d_rec * gy * gz, gx.shape), _unbroadcast(-d_rec * gx * gz, gy.shape),
          _unbroadcast(-d_rec * gx * gy, gz.shape))


_softmax_terms.defvjp(_softmax_terms_fwd, _softmax_terms_bwd)


_FOLDED_VOX = (1, 2, 3)


@functools.partial(jax.custom_vjp, nondiff_argnums=(7,))
def _mixture_terms(u, e, gate, e_max, gx, gy, gz, official):
  """`_softmax_terms` of p = (1 - gate) softmax(u) + gate softmax(e) over the folded layout's
  voxel axes, T = gx * gy * gz: (sum (p - T)^2, sum |p - T| (official; else zeros), the
  soft-argmax (c_0, c_1, c_2) in voxel units), the voxel axes kept as size 1.

  p sums to 1 exactly, so c_a = sum(p * index_a) = (1 - g) sum(p_u index_a) + g sum(p_e index_a).
  For dp = dL/dp, the logits' gradients are (1 - g) p_u (dp - sum(p_u dp)) and g p_e (dp -
  sum(p_e dp)); dp is 2 g_sq (p - T) (+ g_ab sign(p - T)) + sum_a g_a index_a, so both sums
  come from sums of p_u and p_e against (p - T), its sign and the indices that the forward pass
  forms: the backward pass is one element-wise pass that recomputes the two exponentials.
  """
  return _mixture_terms_fwd(u, e, gate, e_max, gx, gy, gz, official)[0]


def _mixture_parts(u, e, gate, e_max, gx, gy, gz, mu, su, se):
  eu = jnp.exp(u - mu)
  ee = jnp.exp(e - e_max)
  wu = (1.0 - gate) / su
  we = gate / se
  diff = wu * eu + we * ee - gx * gy * gz
  return eu, ee, wu, we, diff


def _mixture_terms_fwd(u, e, gate, e_max, gx, gy, gz, official):
  vox = _FOLDED_VOX
  mu = jnp.max(u, axis=vox, keepdims=True)
  su = jnp.sum(jnp.exp(u - mu), axis=vox, keepdims=True)
  se = jnp.sum(jnp.exp(e - e_max), axis=vox, keepdims=True)
  eu, ee, _, _, diff = _mixture_parts(u, e, gate, e_max, gx, gy, gz, mu, su, se)
  pu, pe = eu / su, ee / se
  sq = jnp.sum(diff * diff, axis=vox, keepdims=True)
  ab = jnp.sum(jnp.abs(diff), axis=vox, keepdims=True) if official else jnp.zeros_like(sq)
  # sums of p_u and p_e against (p - T), its sign and each index: the backward's sum(p_* dp)
  moments = [diff] + ([jnp.sign(diff)] if official else []) + [_vox_index(u, vox, a) for a in range(3)]
  sums_u = tuple(jnp.sum(pu * v, axis=vox, keepdims=True) for v in moments)
  sums_e = tuple(jnp.sum(pe * v, axis=vox, keepdims=True) for v in moments)
  coords = tuple((1.0 - gate) * cu + gate * ce for cu, ce in zip(sums_u[-3:], sums_e[-3:]))
  return (sq, ab, coords), (u, e, gate, e_max, gx, gy, gz, mu, su, se, sums_u, sums_e)


def _mixture_terms_bwd(official, res, cts):
  u, e, gate, e_max, gx, gy, gz, mu, su, se, sums_u, sums_e = res
  g_sq, g_ab, g_coords = cts
  vox = _FOLDED_VOX
  eu, ee, wu, we, diff = _mixture_parts(u, e, gate, e_max, gx, gy, gz, mu, su, se)
  d_rec = 2.0 * g_sq * diff
  weights = [2.0 * g_sq] + ([g_ab] if official else []) + list(g_coords)
  if official:
    d_rec = d_rec + g_ab * jnp.sign(diff)
  dp = d_rec
  for a in range(3):
    dp = dp + g_coords[a] * _vox_index(u, vox, a)
  s_u = sum(w * m for w, m in zip(weights, sums_u))  # = sum(p_u dp)
  s_e = sum(w * m for w, m in zip(weights, sums_e))
  du = wu * eu * (dp - s_u)
  de = we * ee * (dp - s_e)
  return (du, de, _unbroadcast(s_e - s_u, gate.shape), jnp.zeros_like(e_max),
          _unbroadcast(-d_rec * gy * gz, gx.shape), _unbroadcast(-d_rec * gx * gz, gy.shape),
          _unbroadcast(-d_rec * gx * gy, gz.shape))


_mixture_terms.defvjp(_mixture_terms_fwd, _mixture_terms_bwd)


# -- total ---------------------------------------------------------------------------

def total(pred_joints: jax.Array, target_joints: jax.Array, grid: Grid, *,
          pred_heatmap: jax.Array | None = None, target_heatmap: jax.Array | None = None,
          mask: jax.Array | None = None, config: LossConfig = LossConfig(),
          rec: jax.Array | None = None) -> tuple[jax.Array, dict]:
  """The weighted training loss and its unweighted terms.

  Args:
    pred_joints: f32[..., T, 22, 3] decoded (or regressed) joints, world metres
      in the grid frame.
    target_joints: f32[..., T, 22, 3] ground truth, same frame.
    grid: the voxel grid (for voxel units).
    pred_heatmap, target_heatmap: f32[..., T, 22, X, Y, Z]; without them (the
      regression representation) the L_rec term is left out.
    mask: optional bool[..., T, 22] validity (`heatmap.valid_mask`).
    config: which variant and weights.
    rec: optional precomputed unweighted L_rec scalar (e.g. one sample of
      `fused_heatmap_terms`), used instead of the heatmaps (give neither heatmap then).
  Returns:
    (loss scalar, {"rec", "pos", "vel", "sk", "ori": unweighted scalars}).
  """
  if not isinstance(grid, Grid):
    raise ValueError(f"grid: expected a uniinter_jax.Grid, got {type(grid).__name__}")
  if not isinstance(config, LossConfig):
    raise ValueError(f"config: expected a LossConfig, got {type(config).__name__}")
  _pair(pred_joints, target_joints, (None, sk.NUM_JOINTS, 3), ("pred_joints", "target_joints"))
  if (pred_heatmap is None) != (target_heatmap is None):
    raise ValueError("pred_heatmap/target_heatmap: give both or neither")
  if rec is not None and pred_heatmap is not None:
    raise ValueError("rec: expected None when the heatmaps are given (the term comes from one or the other)")
  if config.variant == "official":
    terms = official_terms(pred_heatmap, target_heatmap, grid.world_to_voxel(pred_joints),
                           grid.world_to_voxel(target_joints), mask, rec_norm=config.rec_norm)
  else:
    pj, tj = pred_joints, target_joints
    if config.units == "voxels":
      pj, tj = grid.world_to_voxel(pj), grid.world_to_voxel(tj)
    terms = {"pos": position(pj, tj, mask), "vel": velocity(pj, tj, mask),
             "sk": skeleton(pj, tj, mask), "ori": orientation(pj, tj, mask)}
    if pred_heatmap is not None:
      terms["rec"] = reconstruction(pred_heatmap, target_heatmap, mask, norm=config.rec_norm)
  if rec is not None:
    terms["rec"] = jnp.asarray(rec, jnp.float32)
  weights = {"rec": config.rec_weight, "pos": config.pos_weight, "vel": config.vel_weight,
             "sk": config.sk_weight, "ori": config.ori_weight}
  loss = sum(weights[k] * v for k, v in terms.items())
  return loss, terms
