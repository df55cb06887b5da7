"""SMPLify-style fitting to joint positions."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from uniinter_jax.body import fit_to_joints, forward_joints, load_model


def _targets(model, seed=0, T=4, scale=0.4, betas=None):
  rng = np.random.default_rng(seed)
  pose = rng.normal(0.0, scale, (T, 22, 3)).astype(np.float32)
  transl = rng.normal(0.0, 0.5, (T, 3)).astype(np.float32)
  b = jnp.zeros(model.num_betas) if betas is None else jnp.asarray(betas, jnp.float32)
  joints = jax.jit(jax.vmap(forward_joints, in_axes=(None, None, 0, 0)))(model, b, pose, transl)
  return np.asarray(joints), pose, transl


def test_fit_recovers_known_poses(npz_path):
  model = load_model(npz_path)
  target, _, _ = _targets(model)
  res = fit_to_joints(model, target, num_iters=100, lr=0.01, pose_prior_weight=1e-6, smooth_weight=0.0)
  assert res.pose.shape == (4, 22, 3) and res.transl.shape == (4, 3) and res.joints.shape == (4, 22, 3)
  assert res.loss_history.shape == (100,)
  err = np.linalg.norm(np.asarray(res.joints) - target, axis=-1)
  assert err.max() < 0.01, err.max()
  warm = fit_to_joints(model, target, num_iters=100, lr=0.01, pose_prior_weight=1e-6, smooth_weight=0.0, init=res)
  assert np.linalg.norm(np.asarray(warm.joints) - target, axis=-1).max() < 0.01


def test_fit_shape_recovers_betas_and_poses(npz_path):
  model = load_model(npz_path)
  betas = np.random.default_rng(1).normal(0.0, 2.0, model.num_betas)
  target, _, _ = _targets(model, seed=2, scale=0.3, betas=betas)
  res = fit_to_joints(model, target, num_iters=100, lr=0.01, pose_prior_weight=1e-6, smooth_weight=0.0,
                      fit_shape=True, betas_prior_weight=1e-7)
  assert res.betas.shape == (model.num_betas,)
  err = np.linalg.norm(np.asarray(res.joints) - target, axis=-1)
  assert err.max() < 0.01, err.max()


def test_fit_from_rest_init_converges(npz_path):
  """Adam alone (zero-pose start): slower, but it gets there."""
  model = load_model(npz_path)
  target, _, _ = _targets(model, seed=2, scale=0.3)
  res = fit_to_joints(model, target, num_iters=300, lr=0.05, pose_prior_weight=1e-7, smooth_weight=0.0,
                      init="rest")
  hist = np.asarray(res.loss_history)
  assert hist[-1] < 1e-2 * hist[0]
  err = np.linalg.norm(np.asarray(res.joints) - target, axis=-1)
  assert err.mean() < 0.01, err.mean()


def test_fit_errors(npz_path):
  model = load_model(npz_path)
  with pytest.raises(ValueError, match="target_joints"):
    fit_to_joints(model, np.zeros((2, 21, 3)))
  with pytest.raises(ValueError, match="num_iters"):
    fit_to_joints(model, np.zeros((2, 22, 3)), num_iters=0)
  with pytest.raises(ValueError, match="init"):
    fit_to_joints(model, np.zeros((2, 22, 3)), init={"pose": np.zeros((3, 22, 3))})
  with pytest.raises(ValueError, match="lr"):
    fit_to_joints(model, np.zeros((2, 22, 3)), lr=-1.0)
