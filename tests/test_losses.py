from __future__ import annotations

import dataclasses

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import walking_sequence, yaw
from jax.test_util import check_grads

from uniinter_jax import Grid, heatmap, losses
from uniinter_jax import skeleton as sk

OFFICIAL_PARENTS = [0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19]


def official_numpy(pred_h, gt_h, pred_v, gt_v, mask):
  """A line-by-line numpy transcription of the official training loop's loss (batched)."""
  m = mask[..., None].astype(np.float64)
  pm, gm = pred_v * m, gt_v * m

  def mse_l1(a, b):
    return np.square(a - b).mean() + np.abs(a - b).mean()

  def vec(x):
    v = x[:, :, 1:, :] - x[:, :, OFFICIAL_PARENTS, :]
    l = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / (l + 1e-8), l

  rec = mse_l1(pm, gm) + mse_l1(pm[:, 1:] - pm[:, :-1], gm[:, 1:] - gm[:, :-1])
  for p, g in zip(vec(pm), vec(gm)):
    rec += mse_l1(p, g) + mse_l1(p[:, 1:] - p[:, :-1], g[:, 1:] - g[:, :-1])

  def normal(x):
    n = np.cross(x[:, 0, 1] - x[:, 0, 0], x[:, 0, 2] - x[:, 0, 0])
    return n / (np.linalg.norm(n, axis=-1, keepdims=True) + 1e-8)

  a, b = normal(pred_v), normal(gt_v)
  cos = (a * b).sum(-1) / np.maximum(np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1), 1e-8)
  normal_loss = (1 - cos).mean()
  mh = m[..., None, None]
  vox = 1e6 * mse_l1(pred_h * mh, gt_h * mh)
  return rec + 10 * normal_loss + vox


def batch(grid, B=2, T=6, seed=0, noise=0.03):
  rng = np.random.default_rng(seed)
  gt = np.stack([walking_sequence(T, seed + b) for b in range(B)]).astype(np.float32)
  pred = (gt + noise * rng.normal(size=gt.shape)).astype(np.float32)
  mask = rng.uniform(size=gt.shape[:-1]) > 0.15
  mask[:, 0, :3] = True
  return pred, gt, mask


def test_position_velocity_skeleton_by_hand():
  gt = np.zeros((3, 22, 3), np.float32)
  pred = gt.copy()
  pred[1, 5] = [0.3, 0.4, 0.0]  # one joint off by 0.5
  mask = np.ones((3, 22), bool)
  np.testing.assert_allclose(losses.position(pred, gt), 0.25 / 66, rtol=1e-6)
  # Velocity: joint 5 moves +d then -d: two pairs with error 0.25 out of 2 * 22.
  np.testing.assert_allclose(losses.velocity(pred, gt), 0.5 / 44, rtol=1e-6)
  # Skeleton: joint 5 ends bone 4 (parent 2) and starts bone 7 (child 8): 2 bones of 63.
  np.testing.assert_allclose(losses.skeleton(pred, gt), 0.5 / 63, rtol=1e-6)
  # The mean runs over the mask's sum, not the element count.
  mask[:, 10:] = False
  np.testing.assert_allclose(losses.position(pred, gt, mask), 0.25 / 30, rtol=1e-6)
  mask[1, 5] = False
  assert float(losses.position(pred, gt, mask)) == 0.0
  assert float(losses.velocity(pred, gt, mask)) == 0.0
  assert float(losses.skeleton(pred, gt, mask)) == 0.0


def test_masked_terms_ignore_garbage_in_invalid_entries():
  grid = Grid.paper()
  pred, gt, mask = batch(grid)
  garbage = pred.copy()
  garbage[~mask] = 1e3
  for fn in (losses.position, losses.velocity, losses.skeleton, losses.orientation):
    np.testing.assert_allclose(fn(garbage, gt, mask), fn(pred, gt, mask), rtol=1e-6, err_msg=fn.__name__)
  empty = np.zeros_like(mask)
  assert float(losses.position(pred, gt, empty)) == 0.0


def test_orientation():
  gt = walking_sequence(4)[None]
  np.testing.assert_allclose(losses.orientation(gt, gt), 0.0, atol=1e-6)
  d = np.asarray(sk.heading(gt[0]))
  for theta in (np.pi / 2, np.pi, 0.4):
    turned = gt @ yaw(theta).T
    np.testing.assert_allclose(losses.orientation(turned, gt), 1.0 - d @ (yaw(theta) @ d), atol=1e-5)
  back = gt @ yaw(np.pi).T
  # Only the first frame matters.
  later = gt.copy()
  later[:, 1:] = back[:, 1:]
  np.testing.assert_allclose(losses.orientation(later, gt), 0.0, atol=1e-6)


def test_reconstruction_masked_mean():
  rng = np.random.default_rng(0)
  p = rng.uniform(size=(2, 3, 4, 4, 4)).astype(np.float32)
  g = rng.uniform(size=(2, 3, 4, 4, 4)).astype(np.float32)
  mask = np.array([[True, False, True], [False, False, True]])
  want = np.square(p - g).mean((-3, -2, -1))[mask].mean()
  np.testing.assert_allclose(losses.reconstruction(p, g, mask), want, rtol=1e-6)
  np.testing.assert_allclose(losses.reconstruction(p, g), np.square(p - g).mean(), rtol=1e-6)


class TotalTest(chex.TestCase):

  @chex.variants(with_jit=True, without_jit=True)
  def test_official_variant_matches_a_transcription_of_the_official_code(self):
    grid = Grid.like_paper(16)
    pred, gt, mask = batch(grid, B=2, T=5)
    rng = np.random.default_rng(3)
    ph = jax.nn.softmax(jnp.asarray(rng.normal(size=(2, 5, 22, 16 ** 3)), jnp.float32), -1)
    ph = ph.reshape(2, 5, 22, 16, 16, 16)
    gh = heatmap.gaussian_heatmap(gt, grid)
    f = self.variant(lambda *a: losses.total(a[0], a[1], grid, pred_heatmap=a[2], target_heatmap=a[3],
                                             mask=a[4], config=losses.LossConfig.official()))
    loss, terms = f(pred, gt, ph, gh, mask)
    want = official_numpy(np.asarray(ph, np.float64), np.asarray(gh, np.float64),
                          np.asarray(grid.world_to_voxel(pred), np.float64),
                          np.asarray(grid.world_to_voxel(gt), np.float64), mask)
    np.testing.assert_allclose(loss, want, rtol=2e-4)
    assert set(terms) == {"rec", "pos", "vel", "sk", "ori"}

  @chex.variants(with_jit=True, without_jit=True)
  def test_paper_variant_is_the_weighted_sum(self):
    grid = Grid.like_paper(16)
    pred, gt, mask = batch(grid)
    gh = heatmap.gaussian_heatmap(gt, grid)
    ph = heatmap.gaussian_heatmap(pred, grid)
    f = self.variant(lambda *a: losses.total(a[0], a[1], grid, pred_heatmap=a[2], target_heatmap=a[3], mask=a[4]))
    loss, terms = f(pred, gt, ph, gh, mask)
    want = (losses.reconstruction(ph, gh, mask) + 0.1 * losses.position(pred, gt, mask)
            + 0.1 * losses.velocity(pred, gt, mask) + 0.1 * losses.skeleton(pred, gt, mask)
            + losses.orientation(pred, gt, mask))
    np.testing.assert_allclose(loss, want, rtol=1e-5)
    np.testing.assert_allclose(terms["pos"], losses.position(pred, gt, mask), rtol=1e-6)
    # Voxel units scale the positional terms per axis.
    lv, tv = losses.total(pred, gt, grid, mask=mask, config=losses.LossConfig(units="voxels"))
    np.testing.assert_allclose(tv["pos"], losses.position(grid.world_to_voxel(pred), grid.world_to_voxel(gt), mask),
                               rtol=1e-5)
    assert "rec" not in tv  # regression: no heatmaps, no L_rec

  def test_bad_input(self):
    grid = Grid.like_paper(8)
    pred, gt, mask = batch(grid, B=1, T=3)
    with self.assertRaisesRegex(ValueError, "target_joints"):
      losses.total(pred, gt[:, :2], grid)
    with self.assertRaisesRegex(ValueError, "pred_heatmap"):
      losses.total(pred, gt, grid, pred_heatmap=np.zeros((1, 3, 22, 8, 8, 8)))
    with self.assertRaisesRegex(ValueError, "mask"):
      losses.position(pred, gt, mask[:, :2])
    with self.assertRaisesRegex(ValueError, "variant"):
      losses.LossConfig(variant="nope")
    with self.assertRaisesRegex(ValueError, "pred"):
      losses.velocity(pred[:, :1], gt[:, :1])


def test_gradients_of_every_loss(x64):
  grid = Grid.like_paper(6)
  pred, gt, mask = batch(grid, B=1, T=3, noise=0.05)
  pred, gt = jnp.asarray(pred, jnp.float64), jnp.asarray(gt, jnp.float64)
  for fn in (losses.position, losses.velocity, losses.skeleton, losses.orientation):
    check_grads(lambda p, fn=fn: fn(p, gt, mask), (pred,), order=2, modes=("fwd", "rev"))
  ph = jax.nn.softmax(jax.random.normal(jax.random.PRNGKey(0), (1, 3, 22, 216), jnp.float64), -1)
  ph = ph.reshape(1, 3, 22, 6, 6, 6)
  gh = heatmap.gaussian_heatmap(gt, grid)
  check_grads(lambda p: losses.reconstruction(p, gh, mask), (ph,), order=2, modes=("rev",))

  # End to end: the total loss through decoding, in both variants.
  def through_decode(logits, config):
    h = heatmap.softmax_volume(logits)
    return losses.total(heatmap.decode(h, grid), gt, grid, pred_heatmap=h, target_heatmap=gh, mask=mask,
                        config=config)[0]

  logits = jax.random.normal(jax.random.PRNGKey(1), (1, 3, 22, 6, 6, 6), jnp.float64)
  check_grads(lambda l: through_decode(l, losses.LossConfig.paper()), (logits,), order=1, modes=("rev",))
  check_grads(lambda l: through_decode(l, losses.LossConfig.official()), (logits,), order=1, modes=("rev",),
              atol=1e-2, rtol=1e-2)


@pytest.mark.parametrize("variant", ["paper", "official"])
def test_total_with_distinct_non_default_weights_for_every_term(x64, variant):
  """Each weight multiplies its own term: the loss is sum_k w_k term_k with the terms computed
  independently, and raising one weight by 1 adds exactly that term."""
  grid = Grid.like_paper(6)
  pred, gt, mask = batch(grid, B=2, T=4, noise=0.05)
  pred, gt = jnp.asarray(pred, jnp.float64), jnp.asarray(gt, jnp.float64)
  rng = np.random.default_rng(7)
  ph = jax.nn.softmax(jnp.asarray(rng.normal(size=(2, 4, 22, 216))), -1).reshape(2, 4, 22, 6, 6, 6)
  gh = heatmap.gaussian_heatmap(gt, grid)
  if variant == "paper":
    want_terms = {"rec": losses.reconstruction(ph, gh, mask), "pos": losses.position(pred, gt, mask),
                  "vel": losses.velocity(pred, gt, mask), "sk": losses.skeleton(pred, gt, mask),
                  "ori": losses.orientation(pred, gt, mask)}
  else:
    want_terms = losses.official_terms(ph, gh, grid.world_to_voxel(pred), grid.world_to_voxel(gt), mask)
  want_terms = {k: float(v) for k, v in want_terms.items()}
  # Swapping any two weights must change the loss: the terms are pairwise distinct (by > 1e-6
  # relative, far above the float64 rounding of a 5-term sum, 5 eps64 ~ 1e-15).
  vals = sorted(want_terms.values())
  assert all(b - a > 1e-6 * b for a, b in zip(vals, vals[1:])), want_terms
  weights = {"rec": 0.7, "pos": 1.3, "vel": 2.9, "sk": 0.37, "ori": 5.5}  # none is a default of either variant
  base = losses.LossConfig(variant=variant, units="voxels" if variant == "official" else "metres",
                           **{f"{k}_weight": v for k, v in weights.items()})
  for k, v in weights.items():
    assert v not in (getattr(losses.LossConfig.paper(), f"{k}_weight"), getattr(losses.LossConfig.official(), f"{k}_weight"))

  def run(config):
    loss, terms = jax.jit(lambda p: losses.total(p, gt, grid, pred_heatmap=ph, target_heatmap=gh, mask=mask,
                                                 config=config))(pred)
    return float(loss), {k: float(t) for k, t in terms.items()}

  loss, terms = run(base)
  # float64 throughout: 1e-12 relative bounds the rounding of the terms (sums of < 1e4
  # entries, n eps64 ~ 2e-12 worst case, typically far less) and of the weighted sum.
  for k in weights:
    np.testing.assert_allclose(terms[k], want_terms[k], rtol=1e-12, err_msg=k)
  np.testing.assert_allclose(loss, sum(weights[k] * want_terms[k] for k in weights), rtol=1e-12)
  for k in weights:
    bumped = dataclasses.replace(base, **{f"{k}_weight": weights[k] + 1.0})
    np.testing.assert_allclose(run(bumped)[0] - loss, want_terms[k], rtol=1e-9, atol=1e-12 * abs(loss),
                               err_msg=f"the contribution of {k}")
