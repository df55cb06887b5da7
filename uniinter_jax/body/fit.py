"""SMPLify-style fitting of an SMPL / SMPL-X model to 3-D joint positions.

`fit_to_joints` minimises, over per-frame pose f32[T, J, 3] and translation
f32[T, 3] (and optionally one shared betas f32[S]):

  E = mean_t sum_{j < 22} |J_j(pose_t, betas) + transl_t - target_tj|^2      (m^2)
      + pose_prior_weight * mean_t sum_{j >= 1} |pose_tj|^2                 (L2 pose prior)
      + smooth_weight * mean_t (|pose_{t+1} - pose_t|^2 + |transl_{t+1} - transl_t|^2)
      + betas_prior_weight * |betas|^2                                       (fit_shape only)

with Adam (cosine-decayed learning rate) in one `lax.scan` inside `jit`; all
frames are optimised together (the model is vmapped over frames). The default
initialisation is analytic: the per-joint swing / Kabsch rotations of
`bvh.solve_rotations` on the model's rest skeleton, which already matches the
joint directions, so Adam only has to absorb bone-length differences and the
priors.
"""
from __future__ import annotations

from functools import partial
from typing import Any, Mapping, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from scipy.spatial.transform import Rotation

from uniinter_jax import skeleton as sk
from uniinter_jax.body import bvh as _bvh
from uniinter_jax.body.smpl import BodyModel, forward_joints


class FitResult(NamedTuple):
  """Result of `fit_to_joints`.

  Attributes:
    pose: f32[T, J, 3] axis-angle (global orientation first).
    betas: f32[S] shape coefficients (zeros / the init unless fit_shape).
    transl: f32[T, 3] translation (model units).
    joints: f32[T, J, 3] fitted model joints.
    loss_history: f32[num_iters] total loss before each step.
  """
  pose: jax.Array
  betas: jax.Array
  transl: jax.Array
  joints: jax.Array
  loss_history: jax.Array


@jax.jit
def _rest_joints(model: BodyModel, betas: jax.Array) -> jax.Array:
  return forward_joints(model, betas, jnp.zeros((model.num_joints, 3), betas.dtype))


def _init_betas(model: BodyModel, target: np.ndarray, ridge: float, iters: int = 10) -> np.ndarray:
  """Betas f32[S] whose rest bone lengths match the mean bone lengths of `target` (Gauss-Newton, ridge)."""
  K = target.shape[1]
  par = np.asarray(model.parents[1:K])
  Jr = np.asarray(model.J_regressor, np.float64)[:K]
  r0 = Jr @ np.asarray(model.v_template, np.float64)  # [K, 3]
  B = np.einsum("jv,vcs->jcs", Jr, np.asarray(model.shapedirs, np.float64)[:, :, :model.num_betas])
  b0, D = r0[1:] - r0[par], B[1:] - B[par]  # bones [K-1, 3], [K-1, 3, S]
  L = np.linalg.norm(target[:, 1:] - target[:, par], axis=-1).mean(0)
  beta = np.zeros(model.num_betas)
  for _ in range(iters):
    b = b0 + D @ beta
    n = np.linalg.norm(b, axis=-1)
    u = b / np.maximum(n, 1e-9)[:, None]
    Jac = np.einsum("jc,jcs->js", u, D)
    res = n - L
    beta = beta - np.linalg.solve(Jac.T @ Jac + ridge * np.eye(len(beta)), Jac.T @ res + ridge * beta)
  return beta.astype(np.float32)


def _analytic_init(model: BodyModel, target: np.ndarray, betas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
  """Pose f32[T, J, 3] and transl f32[T, 3] from the swing / Kabsch solve on the model's rest joints."""
  K = target.shape[1]
  J = model.num_joints
  rest = np.asarray(_rest_joints(model, jnp.asarray(betas)), np.float64)
  parents = model.parents[:K]
  offsets = np.zeros((K, 3))
  for j in range(1, K):
    offsets[j] = rest[j] - rest[parents[j]]
  _, L = _bvh.solve_rotations(target, parents, offsets)
  T = target.shape[0]
  pose = np.zeros((T, J, 3), np.float32)
  pose[:, :K] = Rotation.from_matrix(L.reshape(-1, 3, 3)).as_rotvec().reshape(T, K, 3)
  transl = (target[:, 0] - rest[0]).astype(np.float32)
  return pose, transl


@partial(jax.jit, static_argnames=("num_iters", "fit_shape"))
def _optimise(model: BodyModel, target: jax.Array, pose0: jax.Array, transl0: jax.Array, betas0: jax.Array,
              lr: jax.Array, weights: jax.Array, *, num_iters: int, fit_shape: bool):
  K = target.shape[1]
  w_pose, w_smooth, w_betas = weights[0], weights[1], weights[2]

  def loss_fn(params):
    betas = params["betas"] if fit_shape else betas0
    joints = jax.vmap(forward_joints, in_axes=(None, None, 0, 0))(model, betas, params["pose"], params["transl"])
    data = jnp.mean(jnp.sum((joints[:, :K] - target) ** 2, axis=(-1, -2)))
    prior = jnp.mean(jnp.sum(params["pose"][:, 1:] ** 2, axis=(-1, -2)))
    loss = data + w_pose * prior
    if target.shape[0] > 1:
      dp = jnp.diff(params["pose"], axis=0)
      dt = jnp.diff(params["transl"], axis=0)
      loss = loss + w_smooth * jnp.mean(jnp.sum(dp ** 2, axis=(-1, -2)) + jnp.sum(dt ** 2, axis=-1))
    if fit_shape:
      loss = loss + w_betas * jnp.sum(betas ** 2)
    return loss

  params = {"pose": pose0, "transl": transl0}
  if fit_shape:
    params["betas"] = betas0
  opt = optax.adam(optax.cosine_decay_schedule(lr, num_iters, alpha=0.02))
  state = opt.init(params)

  def step(carry, _):
    params, state = carry
    loss, grads = jax.value_and_grad(loss_fn)(params)
    updates, state = opt.update(grads, state, params)
    return (optax.apply_updates(params, updates), state), loss

  (params, _), history = jax.lax.scan(step, (params, state), None, length=num_iters)
  betas = params["betas"] if fit_shape else betas0
  joints = jax.vmap(forward_joints, in_axes=(None, None, 0, 0))(model, betas, params["pose"], params["transl"])
  return params["pose"], betas, params["transl"], joints, history


def fit_to_joints(model: BodyModel, target_joints: np.ndarray, *, num_iters: int = 200, lr: float = 0.01,
                  pose_prior_weight: float = 1e-5, smooth_weight: float = 1e-4, fit_shape: bool = False,
                  betas_prior_weight: float = 1e-4,
                  init: FitResult | Mapping[str, Any] | str | None = None) -> FitResult:
  """Fits pose, translation (and optionally shape) of `model` to joint positions.

  Args:
    model: a BodyModel with J >= 22 joints whose first 22 are SMPL-22.
    target_joints: f32[T, 22, 3] joint positions (model units, metres, y up).
    num_iters: Adam steps (static: one compilation per value).
    lr: peak learning rate (radians / metres per step; cosine-decayed to 2%).
    pose_prior_weight: weight of the L2 prior on the non-root axis-angles.
    smooth_weight: weight of the temporal smoothness of pose and translation.
    fit_shape: also optimise one betas f32[S] shared by all frames.
    betas_prior_weight: weight of |betas|^2 when fit_shape.
    init: None or "analytic" (default: with fit_shape, betas whose rest bone
      lengths match the targets' mean bone lengths (Gauss-Newton); then swing /
      Kabsch rotations on that rest skeleton), "rest" (zero betas and pose,
      pelvis-aligned translation), or a
      FitResult / mapping with any of "pose" f[T, J, 3], "transl" f[T, 3],
      "betas" f[S] (missing entries come from the analytic init).
  Returns:
    FitResult.
  Raises:
    ValueError naming the argument for wrong shapes or values.
  """
  if not isinstance(model, BodyModel):
    raise ValueError(f"model: expected a BodyModel, got {type(model).__name__}")
  target = np.asarray(target_joints, np.float64)
  if target.ndim != 3 or target.shape[1:] != (sk.NUM_JOINTS, 3):
    raise ValueError(f"target_joints: expected shape [T, {sk.NUM_JOINTS}, 3], got {target.shape}")
  if not np.all(np.isfinite(target)):
    raise ValueError("target_joints: expected finite values")
  J = model.num_joints
  if J < sk.NUM_JOINTS or tuple(model.parents[:sk.NUM_JOINTS]) != sk.PARENTS:
    raise ValueError(f"model: expected the SMPL-22 kinematic tree in its first 22 joints, got parents {model.parents}")
  if int(num_iters) != num_iters or num_iters < 1:
    raise ValueError(f"num_iters: expected an integer >= 1, got {num_iters!r}")
  for name, v in (("lr", lr), ("pose_prior_weight", pose_prior_weight), ("smooth_weight", smooth_weight),
                  ("betas_prior_weight", betas_prior_weight)):
    if not np.isfinite(v) or v < 0 or (name == "lr" and v == 0):
      raise ValueError(f"{name}: expected a finite number {'> 0' if name == 'lr' else '>= 0'}, got {v!r}")
  T = target.shape[0]
  S = model.num_betas

  if isinstance(init, FitResult):
    init = init._asdict()
  if init is not None and not isinstance(init, (str, Mapping)):
    raise ValueError(f"init: expected None, 'analytic', 'rest', a FitResult or a mapping, got {type(init).__name__}")
  if isinstance(init, str) and init not in ("analytic", "rest"):
    raise ValueError(f"init: expected 'analytic' or 'rest', got {init!r}")
  given = dict(init) if isinstance(init, Mapping) else {}
  betas0 = np.zeros((S,), np.float32)
  if given.get("betas") is not None:
    b = np.asarray(given["betas"], np.float32)
    if b.ndim != 1 or b.shape[0] > S:
      raise ValueError(f"init: 'betas' expected shape [<= {S}], got {b.shape}")
    betas0[:b.shape[0]] = b
  elif fit_shape and init != "rest":
    betas0 = _init_betas(model, target, ridge=max(betas_prior_weight, 1e-8))
  pose0, transl0 = _analytic_init(model, target, betas0)
  if init == "rest":
    pose0 = np.zeros_like(pose0)
  if given.get("pose") is not None:
    pose0 = np.asarray(given["pose"], np.float32)
    if pose0.shape != (T, J, 3):
      raise ValueError(f"init: 'pose' expected shape [{T}, {J}, 3], got {pose0.shape}")
  if given.get("transl") is not None:
    transl0 = np.asarray(given["transl"], np.float32)
    if transl0.shape != (T, 3):
      raise ValueError(f"init: 'transl' expected shape [{T}, 3], got {transl0.shape}")
  weights = jnp.asarray([pose_prior_weight, smooth_weight, betas_prior_weight], jnp.float32)
  out = _optimise(model, jnp.asarray(target, jnp.float32), jnp.asarray(pose0), jnp.asarray(transl0),
                  jnp.asarray(betas0), jnp.asarray(lr, jnp.float32), weights,
                  num_iters=int(num_iters), fit_shape=bool(fit_shape))
  return FitResult(*out)
