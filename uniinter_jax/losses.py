"""Training losses of Uni-Inter, in the paper's form and in the official code's form.

Paper (default, `LossConfig.paper()`):
  L = L_rec + 0.1 L_pos + 0.1 L_vel + 0.1 L_sk + 1.0 L_ori
with squared-L2 terms on the decoded joints (metres by default, since the
paper grid's voxels are anisotropic), L_sk on the paper's bone vectors
s = j_parent - j_child, and L_ori = 1 - cos(d0_hat, d0) on the first-frame
heading (`skeleton.heading`). Every masked mean divides by the mask's sum
(DESIGN "do better" 2), so padding or out-of-grid joints never dilute a term.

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

import jax
import jax.numpy as jnp

from uniinter_jax import _validate
from uniinter_jax import skeleton as sk
from uniinter_jax.grid import Grid

VARIANTS = ("paper", "official")
UNITS = ("metres", "voxels")


@dataclasses.dataclass(frozen=True)
class LossConfig:
  """Which loss to compute and its weights (frozen, hashable: a static jit argument).

  variant: "paper" (squared L2 terms, mask-sum means) or "official" (MSE + L1
    terms of the official code, element-count means).
  units: joint units for the paper variant, "metres" (default) or "voxels"
    (the official code's); the official variant always uses voxels.
  *_weight: lambda of each term; L_rec has weight `rec_weight`.
  """
  variant: str = "paper"
  units: str = "metres"
  rec_weight: float = 1.0
  pos_weight: float = 0.1
  vel_weight: float = 0.1
  sk_weight: float = 0.1
  ori_weight: float = 1.0

  def __post_init__(self):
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

def reconstruction(pred: jax.Array, target: jax.Array, mask: jax.Array | None = None) -> jax.Array:
  """L_rec: mean squared error between distributions.

  Args:
    pred, target: f32[..., T, K, X, Y, Z] heatmaps.
    mask: optional bool[..., T, K]; the mean runs over valid (t, k) and all voxels.
  Returns:
    scalar.
  """
  pred, target = _pair(pred, target, (None, None, None, None, None))
  mask = _mask_for(mask, pred.shape[:-3])
  per_tk = jnp.mean(jnp.square(pred - target), axis=(-3, -2, -1))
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


def official_terms(pred_heatmap, target_heatmap, pred_voxels, target_voxels, mask=None) -> dict:
  """The official code's unweighted loss terms, in voxel units.

  Args:
    pred_heatmap, target_heatmap: f32[..., T, K, X, Y, Z] or both None (regression).
    pred_voxels, target_voxels: f32[..., T, 22, 3] continuous voxel coordinates.
    mask: bool[..., T, 22] or None (all valid).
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
    terms["rec"] = _mse_l1(ph * mh, gh * mh)
  return terms


# -- total ---------------------------------------------------------------------------

def total(pred_joints: jax.Array, target_joints: jax.Array, grid: Grid, *,
          pred_heatmap: jax.Array | None = None, target_heatmap: jax.Array | None = None,
          mask: jax.Array | None = None, config: LossConfig = LossConfig()) -> tuple[jax.Array, dict]:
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
  if config.variant == "official":
    terms = official_terms(pred_heatmap, target_heatmap, grid.world_to_voxel(pred_joints),
                           grid.world_to_voxel(target_joints), mask)
  else:
    pj, tj = pred_joints, target_joints
    if config.units == "voxels":
      pj, tj = grid.world_to_voxel(pj), grid.world_to_voxel(tj)
    terms = {"pos": position(pj, tj, mask), "vel": velocity(pj, tj, mask),
             "sk": skeleton(pj, tj, mask), "ori": orientation(pj, tj, mask)}
    if pred_heatmap is not None:
      terms["rec"] = reconstruction(pred_heatmap, target_heatmap, mask)
  weights = {"rec": config.rec_weight, "pos": config.pos_weight, "vel": config.vel_weight,
             "sk": config.sk_weight, "ori": config.ori_weight}
  loss = sum(weights[k] * v for k, v in terms.items())
  return loss, terms
