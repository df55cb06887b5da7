"""The heatmap term normalised by the target (`LossConfig.rec_norm='target'`) and the
per-term gradient shares the trainer logs."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from uniinter_jax import Grid, heatmap, losses


def _volumes(grid, seed=0):
  rng = np.random.default_rng(seed)
  joints = grid.voxel_to_world(jnp.asarray(rng.uniform(2, 5, (2, 3, 22, 3)).astype(np.float32)))
  return joints, heatmap.gaussian_heatmap(joints, grid, 1.0)


def test_target_normalised_rec_is_scale_free_and_bounded():
  for n in (8, 16):
    grid = Grid.like_paper(n)
    joints, target = _volumes(grid)
    assert float(losses.reconstruction(target, target, norm="target")) == 0.0
    far = jnp.roll(target, n // 2, axis=-1)  # the same blob moved half the grid away: disjoint
    rel = float(losses.reconstruction(far, target, norm="target"))
    # disjoint blobs of equal norm: sum (a - b)^2 / sum b^2 = 2 up to the roll's wrap-around overlap
    assert 1.9 < rel <= 2.0 + 1e-5
    mean = float(losses.reconstruction(far, target))
    np.testing.assert_allclose(mean * n ** 3 / float(jnp.mean(jnp.sum(target ** 2, (-3, -2, -1)))), rel, rtol=1e-4)
  with pytest.raises(ValueError, match="norm"):
    losses.reconstruction(target, target, norm="max")
  with pytest.raises(ValueError, match="rec_norm"):
    losses.LossConfig(rec_norm="max")


def test_official_variant_target_normalised():
  grid = Grid.like_paper(8)
  joints, target = _volumes(grid)
  pred = jnp.roll(target, 4, axis=-1)
  vox = grid.world_to_voxel(joints)
  terms = losses.official_terms(pred, target, vox, vox, rec_norm="target")
  sq = jnp.sum((pred - target) ** 2, (-3, -2, -1)) / jnp.sum(target ** 2, (-3, -2, -1))
  ab = jnp.sum(jnp.abs(pred - target), (-3, -2, -1)) / jnp.sum(target, (-3, -2, -1))
  np.testing.assert_allclose(terms["rec"], jnp.mean(sq + ab), rtol=1e-5)
  cfg = losses.LossConfig.official(rec_norm="target")
  assert cfg.rec_weight == 1e6 and cfg.rec_norm == "target"
  _, t2 = losses.total(joints, joints, grid, pred_heatmap=pred, target_heatmap=target, config=cfg)
  np.testing.assert_allclose(t2["rec"], terms["rec"], rtol=1e-6)


@pytest.mark.parametrize("variant", ["paper", "official"])
@pytest.mark.parametrize("channels_last", [False, True])
def test_fused_target_normalised_matches_dense(variant, channels_last):
  from uniinter_jax.models.unet import fold_motion
  grid = Grid.like_paper(8)
  rng = np.random.default_rng(1)
  joints = jnp.asarray(rng.uniform(-1, 1, (2, 3, 22, 3)).astype(np.float32) * [1.5, 0.8, 1.5])
  logits = jnp.asarray(rng.normal(size=(2, 3, 22) + grid.shape).astype(np.float32) * 2)
  mask = heatmap.valid_mask(joints, grid)
  factors = heatmap.gaussian_factors(joints, grid, 1.0)
  rec, _ = losses.fused_heatmap_terms(fold_motion(logits) if channels_last else logits, factors, grid, mask=mask,
                                      variant=variant, channels_last=channels_last, rec_norm="target")
  pred, target = heatmap.softmax_volume(logits), heatmap.gaussian_heatmap(joints, grid, 1.0)
  if variant == "paper":
    ref = [losses.reconstruction(pred[i], target[i], mask[i], norm="target") for i in range(2)]
  else:
    z = jnp.zeros((3, 22, 3))
    ref = [losses.official_terms(pred[i], target[i], z, z, mask[i], rec_norm="target")["rec"] for i in range(2)]
  np.testing.assert_allclose(rec, jnp.stack(ref), rtol=1e-5)


def test_term_gradient_norms_are_each_terms_own_gradient():
  from helpers import tiny_run_config

  from uniinter_jax.run import data as data_lib
  from uniinter_jax.train import step as step_lib
  from uniinter_jax.run.setup import Setup
  from uniinter_jax.run.state import create_state
  c = tiny_run_config("hoi", 8)
  c.loss.rec_norm = "target"
  setup = Setup.from_config(c)
  state = create_state(setup, 0)
  loader, _ = data_lib.make_loader(c, batch_size=2)
  batch = {k: np.asarray(v) for k, v in next(loader).items() if k in step_lib.DEVICE_KEYS}
  loader.close()
  key = jax.random.key(3)
  out = step_lib.term_gradient_norms(setup, state.params, batch, key)
  shares = [v for k, v in out.items() if k.startswith("grad_share_")]
  np.testing.assert_allclose(sum(float(s) for s in shares), 1.0, rtol=1e-5)
  ids = step_lib.sample_ids(batch, None)
  g = jax.grad(lambda p: setup.loss.rec_weight * step_lib.loss_fn(p, setup, batch, key, ids)[1]["loss_rec"])(
      state.params)
  np.testing.assert_allclose(out["grad_norm_rec"], jnp.sqrt(sum(jnp.sum(x ** 2) for x in jax.tree_util.tree_leaves(g))),
                             rtol=1e-4)
  assert float(out["grad_norm_rec"]) > 0
