"""`losses.fused_mixture_terms`: the jointwise skip's gated mixture scored from its parts equals
the fused terms of the blend's logits, values and gradients (the training step's path for the
'mixture' blend)."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from uniinter_jax import Grid, heatmap, losses
from uniinter_jax.models import skip
from uniinter_jax.models.skip import JointwiseSkip


def _parts(grid, b=2, t=2, k=3, seed=0, dtype=jnp.float32):
  rng = np.random.default_rng(seed)
  c = t * k
  joints = rng.uniform(-1.0, 1.0, (b, t, k, 3)) * [1.5, 0.8, 1.5]
  joints[0, 0, 0] = [9.0, 0.0, 0.0]  # outside the grid: masked
  u = rng.normal(size=(b,) + grid.shape + (c,)) * 2.0
  e = rng.normal(size=(b,) + grid.shape + (c,)) * 3.0
  # closed, open and partly open channels
  gate = np.concatenate([[0.0, 1.0], rng.uniform(0.1, 0.9, b * c - 2)]).reshape(b, 1, 1, 1, c)
  joints = jnp.asarray(joints, jnp.float32)
  mask = heatmap.valid_mask(joints, grid)
  factors = tuple(f.astype(dtype) for f in heatmap.gaussian_factors(joints, grid, 1.0))
  u, e, gate = (jnp.asarray(v, dtype) for v in (u, e, gate))
  return u, e, gate, jnp.max(e, axis=(1, 2, 3), keepdims=True), factors, mask


@pytest.mark.parametrize("variant", ["paper", "official"])
@pytest.mark.parametrize("rec_norm", ["mean", "target"])
def test_mixture_terms_equal_the_terms_of_the_blends_logits(variant, rec_norm):
  grid = Grid.like_paper(6)
  u, e, gate, e_max, factors, mask = _parts(grid)
  rec, pj = losses.fused_mixture_terms(u, e, gate, e_max, factors, grid, mask=mask, variant=variant,
                                       rec_norm=rec_norm)
  ref_rec, ref_pj = losses.fused_heatmap_terms(skip.blend(u, e, gate, "mixture"), factors, grid, mask=mask,
                                               variant=variant, channels_last=True, rec_norm=rec_norm)
  np.testing.assert_allclose(rec, ref_rec, rtol=1e-5)
  np.testing.assert_allclose(pj, ref_pj, atol=1e-5)
  # the evidence's max only keeps the exponential in range
  shifted, _ = losses.fused_mixture_terms(u, e, gate, e_max + 2.0, factors, grid, mask=mask, variant=variant,
                                          rec_norm=rec_norm)
  np.testing.assert_allclose(shifted, rec, rtol=1e-5)


@pytest.mark.parametrize("variant", ["paper", "official"])
def test_mixture_terms_gradients(x64, variant):
  grid = Grid.like_paper(4)
  u, e, gate, e_max, factors, mask = _parts(grid, b=1, t=2, k=2, dtype=jnp.float64)

  def f(u, e, gate):
    rec, pj = losses.fused_mixture_terms(u, e, gate, e_max, factors, grid, mask=mask, variant=variant,
                                         rec_norm="target")
    return jnp.sum(rec) + 0.1 * jnp.sum(pj ** 2)

  check_grads(f, (u, e, gate), order=1, modes=("rev",))

  def ref(u, e, gate):
    rec, pj = losses.fused_heatmap_terms(skip.blend(u, e, gate, "mixture"), factors, grid, mask=mask,
                                         variant=variant, channels_last=True, rec_norm="target")
    return jnp.sum(rec) + 0.1 * jnp.sum(pj ** 2)

  # the partly open channels: at a closed side the blend's log clamps the gate's gradient
  for g, g_ref in zip(jax.grad(f, (0, 1))(u, e, gate), jax.grad(ref, (0, 1))(u, e, gate)):
    np.testing.assert_allclose(g, g_ref, rtol=1e-9, atol=1e-12)
  assert float(jnp.max(jnp.abs(jax.grad(lambda m: jnp.sum(losses.fused_mixture_terms(
      u, e, gate, m, factors, grid)[0]))(e_max)))) == 0.0


def test_mixture_terms_validate():
  grid = Grid.like_paper(4)
  u, e, gate, e_max, factors, mask = _parts(grid)
  with pytest.raises(ValueError, match=r"evidence: expected shape \(2, 4, 4, 4, 6\), got \(2, 4, 4, 4, 5\)"):
    losses.fused_mixture_terms(u, e[..., :5], gate, e_max, factors, grid)
  with pytest.raises(ValueError, match=r"gate: expected shape \(2, 1, 1, 1, 6\)"):
    losses.fused_mixture_terms(u, e, gate[..., 0], e_max, factors, grid)
  with pytest.raises(ValueError, match=r"evidence_max: expected shape"):
    losses.fused_mixture_terms(u, e, gate, e_max[:1], factors, grid)
  with pytest.raises(ValueError, match=r"unet_logits: expected shape \(2, 4, 4, 4, 6\)"):
    losses.fused_mixture_terms(u[:, :3], e, gate, e_max, factors, grid)


def test_the_skip_returns_the_mixture_parts_of_its_blend():
  rng = np.random.default_rng(1)
  shape = (2, 6, 6, 6, 4)
  hm = np.zeros(shape, np.float32)
  hm[0, 3, 2, 4, :] = 30.0  # a joint standing out of the noise (an open gate); noise alone in sample 1
  x = jnp.asarray(hm + rng.normal(size=shape), jnp.float32)
  t, u = jnp.asarray([3, 700]), jnp.asarray(rng.normal(size=shape), jnp.float32)
  mod = JointwiseSkip(3, "mixture")
  params = mod.init(jax.random.key(0), x, t, u)
  parts = mod.apply(params, x, t, u, mixture_parts=True)
  assert isinstance(parts, skip.MixtureParts)
  np.testing.assert_array_equal(parts.gate[:, 0, 0, 0], [[1.0] * 4, [0.0] * 4])
  np.testing.assert_allclose(parts.evidence_max, jnp.max(parts.evidence, axis=(1, 2, 3), keepdims=True), rtol=1e-6)
  blended = jax.nn.softmax(mod.apply(params, x, t, u), axis=(1, 2, 3))
  mixed = skip.mixture_probabilities(*parts)
  np.testing.assert_allclose(mixed, blended, rtol=1e-5, atol=1e-8)
  with pytest.raises(ValueError, match=r"mixture_parts=True needs blend='mixture'.*got blend='logits'"):
    JointwiseSkip(3, "logits").apply(params, x, t, u, mixture_parts=True)
  with pytest.raises(ValueError, match=r"JointwiseSkip: mixture_parts=True needs unet_logits"):
    mod.apply(params, x, t, mixture_parts=True)


def test_the_denoiser_refuses_mixture_parts_without_the_mixture_blend():
  from uniinter_jax.models import Denoiser, get_preset
  cfg = get_preset("tiny").replace(input_skip="jointwise", input_skip_blend="logits")
  b, grid = 1, tuple(cfg.grid_shape)
  args = (jnp.zeros((b,) + grid + (cfg.motion_channels,)), jnp.zeros((b,), jnp.int32),
          jnp.zeros((b, cfg.num_frames) + grid + (3,)), jnp.zeros((b, cfg.text_dim)))
  with pytest.raises(ValueError, match=r"mixture_parts=True needs return_logits=True.*input_skip_blend='logits'"):
    jax.eval_shape(lambda: Denoiser(cfg).init(jax.random.key(0), *args, train=True, return_logits=True,
                                              channels_last=True, mixture_parts=True))
