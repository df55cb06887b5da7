"""The fused heatmap loss path: `losses.fused_heatmap_terms`, `layers.conv3d_matmul` and the
fused training step agree with the dense computations they replace."""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from uniinter_jax import Grid, heatmap, losses
from uniinter_jax.models import Denoiser, get_preset, init_params
from uniinter_jax.models.layers import conv3d_matmul
from uniinter_jax.models.unet import fold_motion, unfold_motion


def _case(grid, b=2, t=3, k=22, seed=0):
  rng = np.random.default_rng(seed)
  joints = rng.uniform(-1.0, 1.0, (b, t, k, 3)).astype(np.float32) * [1.5, 0.8, 1.5]
  joints[0, 0, 0] = [9.0, 0.0, 0.0]  # one joint far outside: masked
  logits = rng.normal(size=(b, t, k) + grid.shape).astype(np.float32) * 2.0
  mask = heatmap.valid_mask(jnp.asarray(joints), grid)
  return jnp.asarray(joints), jnp.asarray(logits), mask


def _dense(logits, joints, grid, mask, variant):
  pred = heatmap.softmax_volume(logits)
  target = heatmap.gaussian_heatmap(joints, grid, 1.0)
  if variant == "paper":
    rec = jnp.stack([losses.reconstruction(pred[i], target[i], mask[i]) for i in range(pred.shape[0])])
  else:
    rec = jnp.stack([losses.official_terms(pred[i], target[i], jnp.zeros(joints.shape[1:]),
                                           jnp.zeros(joints.shape[1:]), mask[i])["rec"]
                     for i in range(pred.shape[0])])
  return rec, heatmap.decode(pred, grid)


@pytest.mark.parametrize("variant", ["paper", "official"])
@pytest.mark.parametrize("channels_last", [False, True])
def test_fused_terms_match_dense(variant, channels_last):
  grid = Grid.like_paper(8)
  joints, logits, mask = _case(grid)
  factors = heatmap.gaussian_factors(joints, grid, 1.0)
  x = fold_motion(logits) if channels_last else logits
  rec, pj = losses.fused_heatmap_terms(x, factors, grid, mask=mask, variant=variant,
                                       channels_last=channels_last)
  ref_rec, ref_pj = _dense(logits, joints, grid, mask, variant)
  np.testing.assert_allclose(rec, ref_rec, rtol=1e-5)
  np.testing.assert_allclose(pj, ref_pj, atol=1e-5)
  no_mask, _ = losses.fused_heatmap_terms(x, factors, grid, variant=variant, channels_last=channels_last)
  ref_no_mask, _ = _dense(logits, joints, grid, jnp.ones(mask.shape, bool), variant)
  np.testing.assert_allclose(no_mask, ref_no_mask, rtol=1e-5)


def test_fused_terms_gradients(x64):
  grid = Grid.like_paper(4)
  joints, logits, mask = _case(grid, b=1, t=2, k=2)
  factors = tuple(f.astype(jnp.float64) for f in heatmap.gaussian_factors(joints, grid, 1.0))

  def f(x):
    rec, pj = losses.fused_heatmap_terms(x, factors, grid, mask=mask, channels_last=True)
    return jnp.sum(rec) + 0.1 * jnp.sum(pj ** 2)

  check_grads(f, (fold_motion(logits.astype(jnp.float64)),), order=1, modes=("rev",))


def test_fused_terms_validate():
  grid = Grid.like_paper(4)
  joints, logits, _ = _case(grid, b=1, t=2, k=2)
  factors = heatmap.gaussian_factors(joints, grid, 1.0)
  with pytest.raises(ValueError, match="logits: expected shape"):
    losses.fused_heatmap_terms(logits, factors, grid, channels_last=True)
  with pytest.raises(ValueError, match="variant"):
    losses.fused_heatmap_terms(logits, factors, grid, variant="nope")
  joints, logits, _ = _case(grid, b=1, t=2)
  volume = heatmap.softmax_volume(logits[0])
  with pytest.raises(ValueError, match="rec: expected None"):
    losses.total(joints[0], joints[0], grid, pred_heatmap=volume, target_heatmap=volume, rec=jnp.float32(0))


@pytest.mark.parametrize("c_in,c_out,kernel,stride", [(5, 7, 3, 1), (7, 5, 3, 1), (4, 9, 5, 2), (9, 4, 5, 2),
                                                      (6, 6, 3, 2)])
def test_conv3d_matmul_matches_xla(c_in, c_out, kernel, stride):
  x = jax.random.normal(jax.random.key(0), (2, 6, 8, 6, c_in))
  w = jax.random.normal(jax.random.key(1), (kernel,) * 3 + (c_in, c_out))
  ref = jax.lax.conv_general_dilated(x, w, (stride,) * 3, ((kernel // 2, kernel // 2),) * 3,
                                     dimension_numbers=("NDHWC", "DHWIO", "NDHWC"), precision="highest")
  np.testing.assert_allclose(conv3d_matmul(x, w, stride), ref, rtol=1e-5, atol=1e-5 * float(jnp.max(jnp.abs(ref))))


def test_conv3d_matmul_gradients(x64):
  for c_in, c_out, stride in ((2, 3, 1), (3, 2, 2)):
    x = jax.random.normal(jax.random.key(0), (1, 4, 4, 4, c_in), jnp.float64)
    w = jax.random.normal(jax.random.key(1), (3, 3, 3, c_in, c_out), jnp.float64)
    check_grads(lambda a, b: conv3d_matmul(a, b, stride), (x, w), order=1, modes=("rev",))


def test_conv3d_matmul_validates():
  with pytest.raises(ValueError, match="conv3d_matmul"):
    conv3d_matmul(jnp.zeros((1, 4, 4, 4, 2)), jnp.zeros((3, 3, 3, 3, 2)))
  with pytest.raises(ValueError, match="odd kernel"):
    conv3d_matmul(jnp.zeros((1, 4, 4, 4, 2)), jnp.zeros((2, 2, 2, 2, 2)))


def test_denoiser_matmul_conv_and_channels_last():
  cfg = get_preset("tiny", num_frames=4, conv_impl="xla", attention_impl="xla")  # the faithful path
  fast = cfg.replace(conv_impl="matmul", attention_impl="chunked", attention_chunk_size=24)
  variables = init_params(cfg, jax.random.key(0))
  b, shape = 2, cfg.grid_shape
  x_t = jax.random.normal(jax.random.key(1), (b, cfg.num_frames, cfg.num_joints) + shape)
  uiv = (jax.random.uniform(jax.random.key(2), (b, cfg.num_frames) + shape + (3,)) > 0.9).astype(jnp.float32)
  t, text = jnp.array([3, 700]), jax.random.normal(jax.random.key(3), (b, cfg.text_dim))
  ref = Denoiser(cfg).apply(variables, x_t, t, uiv, text, train=False, return_logits=True)
  out = Denoiser(fast).apply(variables, fold_motion(x_t), t, uiv, text, train=False, return_logits=True,
                             channels_last=True)
  assert out.shape == (b,) + shape + (cfg.motion_channels,)
  np.testing.assert_allclose(unfold_motion(out, cfg.num_frames, cfg.num_joints), ref, atol=2e-4 * float(jnp.max(jnp.abs(ref))))
  # without return_logits, the folded layout holds each channel's distribution over the voxels
  probs = Denoiser(fast).apply(variables, fold_motion(x_t), t, uiv, text, train=False, channels_last=True)
  np.testing.assert_allclose(probs, jax.nn.softmax(out, axis=(1, 2, 3)), rtol=1e-4, atol=1e-7)
  with pytest.raises(ValueError, match="x_t must have shape"):
    Denoiser(cfg).apply(variables, x_t, t, uiv, text, train=False, return_logits=True, channels_last=True)
  with pytest.raises(ValueError, match="x_t must have shape"):
    Denoiser(cfg).apply(variables, x_t, t, uiv, text, train=False, channels_last=True)


def test_config_rejects_unknown_conv_impl():
  with pytest.raises(ValueError, match="ModelConfig.conv_impl"):
    get_preset("tiny", conv_impl="winograd")


def _fused_noise(step, key_data, shape, rng="rbg"):
  """The fused step's noise f32[B, *shape] (RngBitGenerator block after block, or the counter
  hash drawn whole at once: `uniinter_jax.noise`)."""
  if rng == "hash":
    from uniinter_jax import noise
    return jnp.stack([noise.hash_normal(kd[:2], shape) for kd in key_data])
  blocks = step.num_blocks(shape[0])
  return jnp.stack([jnp.concatenate([step.noise_block(kd, j, blocks, shape) for j in range(blocks)])
                    for kd in key_data])


@pytest.fixture(scope="module")
def tiny_step_inputs():
  from experiments.configs import base
  from uniinter_jax.run import Setup, create_state
  from uniinter_jax.run import data as data_lib
  from uniinter_jax.train.step import DEVICE_KEYS
  config = base.get_config("unified", "tiny")
  config.data.text_encoder = "hash"
  setup = Setup.from_config(config)
  loader, _ = data_lib.make_loader(config, batch_size=2)
  host = next(loader)
  batch = {k: jnp.asarray(host[k]) for k in DEVICE_KEYS if k in host}
  params = jax.jit(lambda: create_state(setup, 0))().params
  return setup, batch, params


@pytest.mark.parametrize("rng", ["rbg", "hash"])
def test_fused_step_loss_matches_dense_with_the_same_draws(tiny_step_inputs, monkeypatch, rng):
  from uniinter_jax.train import step
  setup, batch, params = tiny_step_inputs
  cfg = setup.model
  fused = dataclasses.replace(setup, loss=dataclasses.replace(setup.loss, fused=True), noise_rng=rng)
  dense = dataclasses.replace(setup, loss=dataclasses.replace(setup.loss, fused=False))  # (auto is fused)
  key, ids = jax.random.key(5), jnp.arange(2, dtype=jnp.int32)
  loss_f, m_f = jax.jit(lambda p: step.loss_fn(p, fused, batch, key, ids))(params)
  folded = tuple(cfg.grid_shape) + (cfg.motion_channels,)

  def same_draws(key, ids, shape, num_steps):  # the fused path's draws, unfolded
    t, key_data, u, v = step.scalar_draws(key, ids, num_steps, None, True)
    return t, unfold_motion(_fused_noise(step, key_data, folded, rng), cfg.num_frames, cfg.num_joints), u, v

  monkeypatch.setattr(step, "per_sample_draws", same_draws)
  loss_d, m_d = jax.jit(lambda p: step.loss_fn(p, dense, batch, key, ids))(params)
  np.testing.assert_allclose(loss_f, loss_d, rtol=1e-5)
  for name in m_d:
    np.testing.assert_allclose(m_f[name], m_d[name], rtol=1e-4, atol=1e-7, err_msg=name)


def test_a_config_of_an_earlier_version_with_the_removed_timestep_band_is_refused():
  from experiments.configs import base
  from uniinter_jax.run import Setup
  config = base.get_config("unified", "tiny")
  config.data.text_encoder = "hash"
  config.diffusion.timestep_band, config.diffusion.timestep_band_prob = (500, 900), 0.0  # off: loads
  Setup.from_config(config)
  config.diffusion.timestep_band_prob = 0.5
  with pytest.raises(ValueError, match=r"config.diffusion.timestep_band_prob: the training-timestep band was removed"):
    Setup.from_config(config)


def test_microbatched_gradient_equals_whole_batch(tiny_step_inputs):
  from uniinter_jax.train import step
  setup, batch, params = tiny_step_inputs
  fused = dataclasses.replace(setup, loss=dataclasses.replace(setup.loss, fused=True))
  key, ids = jax.random.key(5), jnp.arange(2, dtype=jnp.int32)
  whole = jax.jit(lambda p: step.loss_and_grads(p, fused, batch, key, ids, 1))(params)
  split = jax.jit(lambda p: step.loss_and_grads(p, fused, batch, key, ids, 2))(params)
  (loss_w, metrics_w), grads_w = whole
  (loss_s, metrics_s), grads_s = split
  # The two programs differ only in summation order (two half-batch gradients added, and
  # XLA free to tile each reduction differently per batch shape). The bound is the worst
  # case of a float32 sum of n terms, (n - 1) eps32 relative to the sum of |terms| (Higham,
  # recursive summation), with n the longest sum into one gradient entry: a conv weight at
  # the finest level sums over the batch and every voxel, B * X * Y * Z terms (tiny:
  # 2 * 16^3, bound ~1e-3). Microbatching bugs (a slice dropped, a wrong 1/M scale, another
  # slice's noise) move the loss and the gradient by O(1) relative, far above it.
  eps32 = float(np.finfo(np.float32).eps)
  n_terms = int(batch["joints"].shape[0]) * int(np.prod(setup.model.grid_shape))
  bound = eps32 * n_terms
  np.testing.assert_allclose(loss_s, loss_w, rtol=bound)
  for name in metrics_w:  # atol: metrics that are zero up to rounding (their own scale is eps32)
    np.testing.assert_allclose(metrics_s[name], metrics_w[name], rtol=bound, atol=1e-7, err_msg=name)
  # Relative to the whole gradient's norm: some leaves (the output conv's bias, which the
  # voxel softmax ignores) are zero up to rounding.
  scale = float(jnp.sqrt(sum(jnp.sum(g * g) for g in jax.tree_util.tree_leaves(grads_w))))
  for a, b in zip(jax.tree_util.tree_leaves(grads_w), jax.tree_util.tree_leaves(grads_s)):
    err = float(jnp.linalg.norm(jnp.ravel(a - b))) / scale
    assert err < bound, (a.shape, err, bound)
  # The test can fail: the gradient of one half-batch alone is O(1) away from the whole.
  half = {k: v[:1] for k, v in batch.items()}
  (_, _), grads_h = jax.jit(lambda p: step.loss_and_grads(p, fused, half, key, ids[:1], 1))(params)
  err_h = max(float(jnp.linalg.norm(jnp.ravel(a - b))) / scale
              for a, b in zip(jax.tree_util.tree_leaves(grads_w), jax.tree_util.tree_leaves(grads_h)))
  assert err_h > 100 * bound, err_h
  with pytest.raises(ValueError, match="num_microbatches"):
    step.loss_and_grads(params, fused, batch, key, ids, 3)


def test_conv3d_matmul_blocked_weight_gradient(monkeypatch):
  from uniinter_jax.models import layers
  monkeypatch.setattr(layers, "_WEIGHT_GRAD_ROWS", 512)  # 2 * 8^3 = 1024 rows: two blocks
  x = jax.random.normal(jax.random.key(0), (2, 8, 8, 8, 3))
  w = jax.random.normal(jax.random.key(1), (3, 3, 3, 3, 4))
  ref = lambda a, b: jnp.sum(jnp.sin(jax.lax.conv_general_dilated(  # noqa: E731
      a, b, (1,) * 3, ((1, 1),) * 3, dimension_numbers=("NDHWC", "DHWIO", "NDHWC"), precision="highest")))
  ours = lambda a, b: jnp.sum(jnp.sin(conv3d_matmul(a, b)))  # noqa: E731
  for g_ref, g in zip(jax.grad(ref, (0, 1))(x, w), jax.grad(ours, (0, 1))(x, w)):
    np.testing.assert_allclose(g, g_ref, rtol=1e-4, atol=1e-4 * float(jnp.max(jnp.abs(g_ref))))


@pytest.mark.parametrize("variant", ["paper", "official"])
@pytest.mark.parametrize("channels_last", [False, True])
def test_fused_terms_gradients_wrt_logits_and_factors(x64, variant, channels_last):
  """The hand-written backward of the softmax reductions, both layouts and variants."""
  grid = Grid.like_paper(4)
  joints, logits, mask = _case(grid, b=1, t=2, k=2)
  factors = tuple(f.astype(jnp.float64) for f in heatmap.gaussian_factors(joints, grid, 1.0))
  x = logits.astype(jnp.float64)
  x = fold_motion(x) if channels_last else x

  def f(x, fx, fy, fz):
    rec, pj = losses.fused_heatmap_terms(x, (fx, fy, fz), grid, mask=mask, variant=variant,
                                         channels_last=channels_last)
    return 1e3 * jnp.sum(rec) + 0.1 * jnp.sum(pj ** 2)

  check_grads(f, (x,) + factors, order=1, modes=("rev",))


@pytest.mark.parametrize("rng", ["rbg", "hash"])
def test_fused_x_t_equals_q_sample_of_the_draws(tiny_step_inputs, rng):
  """x_t built block by block in the fused step = q_sample of the same noise drawn whole."""
  from uniinter_jax import diffusion
  from uniinter_jax.train import step
  setup, batch, _ = tiny_step_inputs
  cfg, grid = setup.model, setup.grid
  joints = jnp.asarray(batch["joints"], jnp.float32)[:, :cfg.num_frames]
  factors = heatmap.gaussian_factors(joints, grid, setup.sigma)
  key, ids = jax.random.key(7), jnp.arange(2, dtype=jnp.int32)
  n = setup.schedule.num_steps
  t, key_data, _, _ = step.scalar_draws(key, ids, n, None, True)
  x_t = jax.jit(lambda f, t, kd: step.fused_x_t(setup.schedule, f, t, kd, setup.target_scale, rng))(
      factors, t, key_data)
  folded = tuple(cfg.grid_shape) + (cfg.motion_channels,)
  noise = _fused_noise(step, key_data, folded, rng)
  x0 = diffusion.heatmap_to_diffusion(heatmap.outer3_folded(*factors), setup.target_scale)
  t_dense = step.per_sample_draws(key, ids, folded, n)[0]
  np.testing.assert_array_equal(t, t_dense)  # both paths draw the same diffusion steps
  np.testing.assert_allclose(x_t, diffusion.q_sample(setup.schedule, x0, t, noise), rtol=1e-5, atol=1e-5)
  assert step.num_blocks(cfg.grid_shape[0]) > 1  # the blocked path is what ran
  half = cfg.grid_shape[0] // step.num_blocks(cfg.grid_shape[0])
  assert not np.allclose(noise[:, :half], noise[:, half:2 * half])  # blocks draw different noise
  assert not np.allclose(noise[0], noise[1])  # and so do the samples
  assert abs(float(jnp.mean(noise))) < 0.01 and abs(float(jnp.std(noise)) - 1.0) < 0.01


@pytest.fixture(scope="module")
def tiny_step_ours(tiny_step_inputs):
  """The recipe's fused step's loss, gradient and loss jaxpr at one key (one compile, shared)."""
  from uniinter_jax.train import step
  setup, batch, params = tiny_step_inputs
  assert setup.model.input_skip == "jointwise" and setup.model.input_skip_blend == "mixture"
  fused = dataclasses.replace(setup, loss=dataclasses.replace(setup.loss, fused=True))
  key, ids = jax.random.key(5), jnp.arange(2, dtype=jnp.int32)

  def run():
    # a fresh function for each trace: jit and make_jaxpr cache a function's trace
    (loss, _), grads = jax.jit(lambda p: step.loss_and_grads(p, fused, batch, key, ids, 1))(params)
    return loss, grads, str(jax.make_jaxpr(lambda p: step.loss_fn(p, fused, batch, key, ids))(params))

  return run, run()


@pytest.mark.parametrize("reference", ["mixture_as_logits", "autodiff_filter"])
def test_the_step_equals_its_references(tiny_step_inputs, tiny_step_ours, reference):
  """The recipe's step against its two references, each the form before a custom VJP: the
  'mixture' blend scored through its logits (`step.mixture_as_logits`; ours scores it from its
  parts, `losses.fused_mixture_terms`) and the skip's separable filter differentiated by autodiff
  (`skip.autodiff_filter`; ours forms the taps' gradient as Gram products). The same loss and
  gradient to float rounding (the bound of the micro-batch test: sums of B * X * Y * Z terms),
  the filter's three taps' gradients to that bound of their own norm too."""
  from uniinter_jax.models import skip
  from uniinter_jax.train import step
  setup, batch, _ = tiny_step_inputs
  run, (loss, grads, ours) = tiny_step_ours
  with {"mixture_as_logits": step.mixture_as_logits, "autodiff_filter": skip.autodiff_filter}[reference]():
    loss_ref, grads_ref, ref = run()
  bound = float(np.finfo(np.float32).eps) * int(batch["joints"].shape[0]) * int(np.prod(setup.model.grid_shape))
  np.testing.assert_allclose(loss, loss_ref, rtol=bound)
  scale = float(jnp.sqrt(sum(jnp.sum(g * g) for g in jax.tree_util.tree_leaves(grads_ref))))
  flat = dict(jax.tree_util.tree_leaves_with_path(grads))
  taps = [p for p in flat if "taps_" in jax.tree_util.keystr(p)]
  assert len(taps) == 3, list(flat)
  for path, b in jax.tree_util.tree_leaves_with_path(grads_ref):
    err = float(jnp.linalg.norm(jnp.ravel(flat[path] - b)))
    assert err / scale < bound, jax.tree_util.keystr(path)
    if path in taps:
      assert err / float(jnp.linalg.norm(jnp.ravel(b))) < bound, jax.tree_util.keystr(path)
  assert "_mixture_terms" in ours and "_softmax_terms" not in ours and "_separable_filter" in ours
  if reference == "mixture_as_logits":
    assert "_softmax_terms" in ref and "_mixture_terms" not in ref
  else:
    assert "_separable_filter" not in ref and "_mixture_terms" in ref
