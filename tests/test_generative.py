"""The diffusion space, the joint-wise skip and the generative checks: SNR curves, x_t
reaching the output, probe mode rules, noise sensitivity."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from jax.test_util import check_grads

from uniinter_jax import Grid, diffusion, heatmap
from uniinter_jax.data import synthetic as sy
from uniinter_jax.eval import probes
from uniinter_jax.models import Denoiser, ModelConfig, init_params
from uniinter_jax.models import skip
from uniinter_jax.models.skip import JointwiseSkip, blend, mixture_probabilities, separable_filter
from uniinter_jax.models.unet import fold_motion


# ------------------------------------------------------------------ SNR and target scale
@pytest.mark.parametrize("n, sigma", [(16, 1.0), (48, 3.0), (12, 2.0)])
def test_heatmap_l2_norm_matches_the_dense_volume(n, sigma):
  grid = Grid.like_paper(n)
  centre = grid.voxel_to_world(jnp.full((3,), (n - 1) / 2.0))
  dense = heatmap.gaussian_heatmap(centre[None], grid, sigma)[0]
  np.testing.assert_allclose(diffusion.heatmap_l2_norm((n, n, n), sigma), float(jnp.sqrt(jnp.sum(dense ** 2))),
                             rtol=1e-5)  # float32 sum of n^3 squares vs float64


def test_matched_filter_snr_official_and_calibrated():
  schedule = diffusion.make_schedule("cosine", 1000)
  norm = diffusion.heatmap_l2_norm((48, 48, 48), 3.0)
  assert abs(norm - 2.90e-2) < 5e-4
  official = diffusion.matched_filter_snr(schedule, diffusion.target_scale_for("sum", 1.0, (48,) * 3, 3.0) * norm)
  # the figures quoted for the official setting (2 significant digits): 3.1, 1.1, 0.32, 0.03
  for t, want in ((1, 3.1), (10, 1.1), (50, 0.32), (500, 0.03)):
    assert abs(official[t] - want) <= 0.05 * want + 0.005, (t, official[t])
  calibrated = diffusion.matched_filter_snr(schedule, diffusion.target_scale_for("l2", 1.0, (48,) * 3, 3.0) * norm)
  abar = np.asarray(schedule.alphas_cumprod, np.float64)
  np.testing.assert_allclose(calibrated, np.sqrt(abar / (1 - abar)), rtol=1e-5)
  mid = int(np.argmin(np.abs(abar - 0.5)))
  assert abs(calibrated[mid] - 1.0) < 0.01 and 480 <= mid <= 520
  assert np.all(np.diff(calibrated) < 0)  # strictly decreasing along the chain
  # the calibrated space keeps the joint readable (SNR > 1) over half of the chain, the official over 1 %
  assert np.mean(calibrated > 1) > 0.45 and np.mean(official > 1) < 0.015


def test_target_scale_for_and_snr_validate():
  assert diffusion.target_scale_for("sum", 2.0, (16,) * 3, 1.0) == 2.0
  np.testing.assert_allclose(diffusion.target_scale_for("l2", 2.0, (16,) * 3, 1.0),
                             2.0 / diffusion.heatmap_l2_norm((16,) * 3, 1.0))
  with pytest.raises(ValueError, match="target_norm"):
    diffusion.target_scale_for("max", 1.0, (16,) * 3, 1.0)
  with pytest.raises(ValueError, match="sigma"):
    diffusion.heatmap_l2_norm((16,) * 3, 0.0)
  with pytest.raises(ValueError, match="signal_norm"):
    diffusion.matched_filter_snr(diffusion.make_schedule("cosine", 10), 0.0)


# ------------------------------------------------------------------ the joint-wise skip
def test_separable_filter_equals_a_3d_convolution():
  rng = np.random.default_rng(0)
  x = jnp.asarray(rng.normal(size=(2, 5, 6, 7, 3)).astype(np.float32))
  taps = tuple(jnp.asarray(rng.normal(size=3).astype(np.float32)) for _ in range(3))
  kernel = taps[0][:, None, None] * taps[1][None, :, None] * taps[2][None, None, :]
  w = jnp.zeros((3, 3, 3, 1, 3)).at[..., 0, :].set(kernel[..., None])  # depthwise
  ref = jax.lax.conv_general_dilated(x, w, (1, 1, 1), "SAME", dimension_numbers=("NXYZC", "XYZIO", "NXYZC"),
                                     feature_group_count=3)
  np.testing.assert_allclose(separable_filter(x, taps), ref, atol=1e-5)
  with pytest.raises(ValueError, match="odd"):
    separable_filter(x, (jnp.ones(2),) * 3)
  with pytest.raises(ValueError, match=r"x must be \[B, X, Y, Z, C\], got shape \(5, 6, 7, 3\)"):
    separable_filter(x[0], taps)
  with pytest.raises(ValueError, match=r"\(w_x, w_y, w_z\), got 2"):
    separable_filter(x, taps[:2])


@pytest.mark.parametrize("k", [3, 5])
def test_separable_filter_gradients_equal_autodiffs(k):
  """The taps' Gram-form gradient (and x's) against autodiff of the same filter: uneven axes,
  so a transposed axis or a diagonal taken the wrong way would show."""
  rng = np.random.default_rng(1)
  x = jnp.asarray(rng.normal(size=(2, 5, 6, 7, 3)).astype(np.float32))
  ct = jnp.asarray(rng.normal(size=x.shape).astype(np.float32))
  taps = tuple(jnp.asarray(rng.normal(size=k).astype(np.float32)) for _ in range(3))
  f = lambda taps, x: jnp.sum(jnp.tanh(separable_filter(x, taps)) * ct)  # noqa: E731
  ours = jax.grad(f, argnums=(0, 1))(taps, x)
  with skip.autodiff_filter():
    ref = jax.grad(lambda taps, x: jnp.sum(jnp.tanh(separable_filter(x, taps)) * ct), argnums=(0, 1))(taps, x)
  # float32 sums of up to 1,260 unit-scale products in another order: rounding about sqrt(1260) eps
  # = 4e-6 relative, eps * 1260 = 1.5e-4 of the terms' absolute sum at worst (the atol)
  for a, b in zip(jax.tree.leaves(ours), jax.tree.leaves(ref)):
    np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-4 * float(jnp.abs(b).max()))


def test_separable_filter_check_grads(x64):
  rng = np.random.default_rng(2)
  x = jnp.asarray(rng.normal(size=(1, 4, 3, 5, 2)))
  taps = tuple(jnp.asarray(rng.normal(size=3)) for _ in range(3))
  check_grads(lambda x, *taps: separable_filter(x, taps), (x, *taps), order=1, modes=("rev",))


def test_skip_reads_clean_joints_and_ignores_pure_noise():
  grid = Grid.like_paper(16)
  rng = np.random.default_rng(1)
  vox = jnp.asarray(rng.uniform(2, 13, (1, 2, 4, 3)).astype(np.float32))
  target = heatmap.gaussian_heatmap(grid.voxel_to_world(vox), grid, 1.0)  # [1, 2, 4, X, Y, Z]
  x = fold_motion(target * 6.7)
  skip = JointwiseSkip(3)
  t = jnp.array([5])
  variables = skip.init(jax.random.key(0), x, t)
  logits, unet_weight = skip.apply(variables, x, t)
  np.testing.assert_array_equal(unet_weight, 0.0)  # a clean joint stands far above GATE_HI
  probs = jax.nn.softmax(logits.reshape(1, -1, 8), axis=1).reshape(x.shape)
  decoded = heatmap.expected_voxel(jnp.moveaxis(probs, -1, 1).reshape(1, 2, 4, 16, 16, 16))
  # relu(z - 3) of a symmetric blob is symmetric about the joint: what is left is the
  # lattice's sampling of it and the floor's 4096 * 1e-5 of uniform mass (< 0.02 voxel)
  np.testing.assert_allclose(decoded, vox, atol=0.02)
  noise = jax.random.normal(jax.random.key(1), x.shape)
  logits, unet_weight = skip.apply(variables, noise, t)
  np.testing.assert_array_equal(unet_weight, 1.0)  # the max of 4096 normals is far below GATE_LO
  np.testing.assert_array_equal(logits, 0.0)  # and the gate removes every noise spike


def test_skip_gradients(x64):
  d2 = np.sum((np.stack(np.meshgrid(*[np.arange(10.0)] * 3, indexing="ij"), -1) - 4.6) ** 2, -1)
  blob = np.exp(-d2 / 2)[None, ..., None] * np.array([1.0, 0.7])
  x = jnp.asarray(blob + 0.01 * np.random.default_rng(2).normal(size=blob.shape))
  skip = JointwiseSkip(3)
  variables = jax.tree_util.tree_map(lambda a: a.astype(jnp.float64),
                                     skip.init(jax.random.key(0), x, jnp.array([3])))
  # x: a blob high enough that the gate is open and relu(z - 3) is active near its peak
  logits, unet_weight = skip.apply(variables, x, jnp.array([3]))
  assert float(unet_weight.max()) < 1.0 and float(jnp.abs(logits).max()) > 1.0  # the gate is open
  check_grads(lambda v, x: skip.apply(v, x, jnp.array([3]))[0], (variables, x), order=1, modes=("rev",),
              atol=1e-4, rtol=1e-4)


def _two_blobs(n=10):
  """Logits of two distributions over an n^3 grid (one channel each of two): a sharp blob at
  voxel 2 and one at voxel 7 along x, each on a floor of log 1e-5 (the skip's evidence shape)."""
  d = np.arange(n, dtype=np.float64)
  def blob(c):
    v = -((d[:, None, None] - c) ** 2 + (d[None, :, None] - 4) ** 2 + (d[None, None, :] - 5) ** 2) / 2.0
    return np.maximum(v, np.log(1e-5))
  return blob(2.0)[None, ..., None], blob(7.0)[None, ..., None]


def _mean_x(logits):
  p = jax.nn.softmax(logits.reshape(logits.shape[0], -1, logits.shape[-1]), axis=1).reshape(logits.shape)
  return jnp.sum(p * jnp.arange(logits.shape[1])[None, :, None, None, None], axis=(1, 2, 3))


def test_mixture_blend_is_the_gated_mixture_and_keeps_the_floor_contrast():
  u, e = (jnp.asarray(a, jnp.float32) for a in _two_blobs())
  mu, me = float(_mean_x(u)[0, 0]), float(_mean_x(e)[0, 0])  # about 2 and 7 (the faces cut the blobs)
  assert abs(mu - 2.0) < 0.05 and abs(me - 7.0) < 0.05
  for g in (0.0, 0.3, 0.5, 1.0):
    gate = jnp.full((1, 1, 1, 1, 1), g, jnp.float32)
    mix = blend(u, e, gate, "mixture")
    p_mix = jax.nn.softmax(mix.reshape(-1))
    want = (1 - g) * jax.nn.softmax(u.reshape(-1)) + g * jax.nn.softmax(e.reshape(-1))
    np.testing.assert_allclose(p_mix, want, atol=1e-6)
    np.testing.assert_allclose(float(jax.scipy.special.logsumexp(mix)), 0.0, atol=1e-5)  # normalised
    # the decoded mean is the gate-weighted mean of the two decoded means
    np.testing.assert_allclose(float(_mean_x(mix)[0, 0]), (1 - g) * mu + g * me, atol=1e-4)
  # the logit blend tempers both: at a half-open gate (a uniform U-Net) the floor voxels' share of
  # the mass grows from n 1e-5 / sum(blob) to n e^(log(1e-5) / 2) / sum(sqrt(blob)), about 100x here
  half = jnp.full((1, 1, 1, 1, 1), 0.5, jnp.float32)
  floor = jnp.asarray(_two_blobs()[1] <= np.log(1e-5) + 1e-9)
  share = lambda lg: float(jnp.sum(jnp.where(floor, jax.nn.softmax(lg.reshape(-1)).reshape(lg.shape), 0.0)))
  assert share(e) < 1e-3 and share(blend(jnp.zeros_like(u), e, half, "logits")) > 50 * share(e)
  # the mixture keeps the evidence's own contrast: half its mass is the evidence, floor share included
  mixed = blend(jnp.zeros_like(u), e, half, "mixture")  # with a uniform U-Net
  np.testing.assert_allclose(share(mixed), 0.5 * share(e) + 0.5 * float(jnp.mean(floor)), atol=1e-5)
  np.testing.assert_allclose(blend(u, e, half, "logits"), 0.5 * u + 0.5 * e)
  with pytest.raises(ValueError, match="mode"):
    blend(u, e, half, "sum")


def test_mixture_blend_gradients(x64):
  u, e = (jnp.asarray(a) for a in _two_blobs(6))
  gate = jnp.full((1, 1, 1, 1, 1), 0.4)
  check_grads(lambda u, e: blend(u, e, gate, "mixture"), (u * 0.3, e), order=2, modes=("rev",),
              atol=1e-5, rtol=1e-5)


def test_mixture_probabilities_are_the_softmax_of_the_mixture_blend():
  u, e = (jnp.asarray(a, jnp.float32) for a in _two_blobs())
  u = jnp.concatenate([u * 0.7 + 3.0, u], axis=-1)  # two channels, one of them shifted
  e = jnp.concatenate([e, jnp.flip(e, axis=1)], axis=-1)
  for g in ((0.0, 0.0), (0.3, 1.0), (0.5, 0.9), (1.0, 0.25)):
    gate = jnp.asarray(g, jnp.float32).reshape(1, 1, 1, 1, 2)
    want = jax.nn.softmax(blend(u, e, gate, "mixture"), axis=(1, 2, 3))
    got = mixture_probabilities(u, e, gate)
    # both sides normalise by f32 sums over 1,000 voxels (relative error <= 1,000 eps = 6e-5)
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-9)
    np.testing.assert_allclose(jnp.sum(got, axis=(1, 2, 3)), 1.0, rtol=1e-4)  # f32 sum of 1,000 terms: <= 6e-5
    # any shift of the evidence's exponent gives the same distribution (the skip passes the peak's)
    top = jnp.max(e, axis=(1, 2, 3), keepdims=True)
    np.testing.assert_allclose(mixture_probabilities(u, e, gate, top + 2.0), want, rtol=1e-4, atol=1e-9)
  with pytest.raises(ValueError, match="probabilities=True needs unet_logits"):
    JointwiseSkip(3, "mixture").init(jax.random.key(0), e, jnp.array([3]), probabilities=True)


def test_mixture_probabilities_gradients(x64):
  u, e = (jnp.asarray(a) for a in _two_blobs(6))
  gate = jnp.full((1, 1, 1, 1, 1), 0.4)
  check_grads(lambda u, e: mixture_probabilities(u, e, gate), (u * 0.3, e), order=2, modes=("rev",),
              atol=1e-5, rtol=1e-5)


def test_skip_probabilities_are_the_softmax_of_its_blend():
  """JointwiseSkip(..., probabilities=True) against the softmax of its blended logits, both blends,
  on a volume with channels below, inside and above the gate's band."""
  x = jax.random.normal(jax.random.key(0), (2, 8, 8, 8, 6))
  x = x.at[:, 3, 4, 2, 1].add(7.0).at[:, 2, 2, 5, 2].add(9.0).at[:, 5, 1, 3, 3].add(40.0)
  u = 2.0 * jax.random.normal(jax.random.key(1), x.shape)
  t = jnp.array([5, 400])
  for mode in ("logits", "mixture"):
    skip = JointwiseSkip(3, mode)
    v = skip.init(jax.random.key(2), x, t)
    v = jax.tree_util.tree_map(lambda a: a + 0.1 * jax.random.normal(jax.random.key(3), a.shape), v)
    _, w = skip.apply(v, x, t)
    gate = 1.0 - w
    assert float(jnp.min(gate)) == 0.0 and float(jnp.max(gate)) == 1.0
    assert bool(jnp.any((gate > 0.05) & (gate < 0.95)))
    want = jax.nn.softmax(skip.apply(v, x, t, u), axis=(1, 2, 3))
    np.testing.assert_allclose(skip.apply(v, x, t, u, probabilities=True), want, rtol=1e-4, atol=1e-9)


def test_denoiser_blends_the_unet_and_the_skip_as_configured():
  cfg = dict(grid_shape=(8, 8, 8), num_frames=2, num_joints=2, widths=(8, 16), blocks_per_level=(1, 1),
             bottleneck_blocks=1, attention_levels=(), bottleneck_attention=False, time_dim=16, text_dim=8,
             cond_widths=(8, 8, 16), num_groups=4)
  grid = Grid(shape=(8, 8, 8), voxel_size=(0.3, 0.15, 0.3), min_bound=(-1.2, -0.3, -1.2))
  vox = jnp.asarray([[[[2.0, 3.0, 4.0], [5.0, 4.0, 3.0]], [[3.0, 3.0, 3.0], [4.5, 4.0, 5.0]]]])
  x0 = heatmap.gaussian_heatmap(grid.voxel_to_world(vox), grid, 1.0) * 20.0  # [1, 2, 2, 8, 8, 8]
  x_t = x0 + 0.02 * jax.random.normal(jax.random.key(3), x0.shape)
  t, uiv, text = jnp.array([3]), jnp.zeros((1, 2, 8, 8, 8, 3)), jnp.zeros((1, 8))
  m = ModelConfig(**cfg, input_skip="jointwise")
  params = init_params(m, jax.random.key(0))["params"]
  # the output conv starts at zero (a uniform U-Net): give the U-Net a say of its own
  params = jax.tree_util.tree_map_with_path(
      lambda path, a: a + 0.5 * jax.random.normal(jax.random.key(len(path)), a.shape)
      if "out_conv" in jax.tree_util.keystr(path) else a, params)
  unet = Denoiser(ModelConfig(**cfg)).apply({"params": {k: v for k, v in params.items() if k != "input_skip"}},
                                            x_t, t, uiv, text, train=False, return_logits=True)
  skip, unet_weight = JointwiseSkip(3).apply({"params": params["input_skip"]}, fold_motion(x_t), t)
  gate = 1.0 - unet_weight
  assert 0.0 < float(gate.min()) and float(gate.max()) < 1.0  # half open: where the blends differ
  evidence = skip / gate
  u = fold_motion(unet)
  for mode in ("logits", "mixture"):
    got = Denoiser(ModelConfig(**cfg, input_skip="jointwise", input_skip_blend=mode)).apply(
        {"params": params}, x_t, t, uiv, text, train=False, return_logits=True)
    np.testing.assert_allclose(fold_motion(got), blend(u, evidence, gate, mode), atol=2e-4)
  p = {mode: jax.nn.softmax(blend(u, evidence, gate, mode).reshape(1, -1, 4), axis=1) for mode in ("logits", "mixture")}
  assert float(jnp.max(jnp.abs(p["logits"] - p["mixture"]))) > 1e-3
  with pytest.raises(ValueError, match="input_skip_blend"):
    ModelConfig(**cfg, input_skip="jointwise", input_skip_blend="product")


def test_input_skip_config_validation():
  with pytest.raises(ValueError, match="input_skip"):
    ModelConfig(input_skip="dense")
  with pytest.raises(ValueError, match="input_skip"):
    ModelConfig(input_skip="jointwise", representation="regression")
  with pytest.raises(ValueError, match="input_skip_kernel"):
    ModelConfig(input_skip="jointwise", input_skip_kernel=2)


def test_removed_fields_load_at_their_off_value_and_are_refused_on():
  """A config.json of an earlier version holds the removed switches; off, it still builds."""
  cfg = ModelConfig.from_dict({"input_skip_likelihood": False, "output_temporal_kernel": 0,
                               "likelihood_sigma": 3.0, "input_skip_temporal_kernel": 0, "grid_shape": [16, 16, 16]})
  assert cfg == ModelConfig(grid_shape=(16, 16, 16))
  for field in ("output_temporal_kernel", "input_skip_temporal_kernel"):
    with pytest.raises(ValueError, match=rf"ModelConfig.{field}: removed .* got 3"):
      ModelConfig.from_dict({field: 3})
  with pytest.raises(ValueError, match="unknown field"):
    ModelConfig.from_dict({"likelihood_prior": 1})


# ------------------------------------------------------------------ micro models
def _micro(**kw):
  return ModelConfig(grid_shape=(8, 8, 8), num_frames=4, widths=(8,), blocks_per_level=(1,), attention_levels=(),
                     bottleneck_attention=False, cond_widths=(8, 16), time_dim=32, conv_impl="matmul", **kw)


def _micro_trainer(batch: int):
  """The micro skip denoiser on the 8^3 grid in the calibrated space, its initial parameters,
  Adam 3e-3 and zeroed conditions for `batch` samples:
  (model, params, tx, opt_state, grid, schedule, scale, uiv, text)."""
  cfg = _micro(input_skip="jointwise")
  grid = Grid.like_paper(8)
  params = init_params(cfg, jax.random.key(0))
  tx = optax.adam(3e-3)
  uiv, text = jnp.zeros((batch, 4, 8, 8, 8, 3)), jnp.zeros((batch, cfg.text_dim))
  return (Denoiser(cfg), params, tx, tx.init(params), grid, diffusion.make_schedule("cosine", 1000),
          diffusion.target_scale_for("l2", 1.0, grid.shape, 1.0), uiv, text)


def test_xt_reaches_the_output():
  """Conditions zeroed, t in [1, 10], joints drawn anywhere 2 voxels inside an 8^3 grid: a
  denoiser with the joint-wise skip reconstructs unseen joints from x_t to within 0.1 voxel
  after 60 Adam steps. A wiring fault that drops x_t (a skip that loses it, a norm that
  erases it) would leave the error near that of predicting the grid's centre (~1.6 voxels)."""
  b = 4
  model, params, tx, opt, grid, schedule, scale, uiv, text = _micro_trainer(b)

  def predict(p, vox, key):
    kt, kn = jax.random.split(key)
    t = jax.random.randint(kt, (vox.shape[0],), 1, 11)
    x0 = heatmap.gaussian_heatmap(grid.voxel_to_world(vox), grid, 1.0) * scale
    x_t = diffusion.q_sample(schedule, x0, t, jax.random.normal(kn, x0.shape))
    return heatmap.expected_voxel(model.apply(p, x_t, t, uiv, text, train=True))

  @jax.jit
  def step(p, opt, key):
    kv, kp = jax.random.split(key)
    vox = jax.random.uniform(kv, (b, 4, 22, 3), minval=2.0, maxval=5.0)
    loss, g = jax.value_and_grad(lambda p: jnp.mean(jnp.sum((predict(p, vox, kp) - vox) ** 2, -1)))(p)
    u, opt = tx.update(g, opt, p)
    return optax.apply_updates(p, u), opt, loss

  for i in range(60):
    params, opt, _ = step(params, opt, jax.random.key(i))
  vox = jax.random.uniform(jax.random.key(10_000), (b, 4, 22, 3), minval=2.0, maxval=5.0)
  err = float(jnp.mean(jnp.linalg.norm(jax.jit(predict)(params, vox, jax.random.key(10_001)) - vox, axis=-1)))
  assert err < 0.1, err


def test_samples_of_one_condition_cover_both_modes_of_a_bimodal_toy():
  """Item 7's seed test at CI size. Conditions zeroed, 8^3 grid, 4 frames: every training x0
  is one fixed pose A or the same pose 2 voxels along x (B), 50/50. After 150 Adam steps the
  denoiser with the joint-wise skip samples (DDIM, 10 steps, 16 seeds) poses near A or B, not
  their average 1 voxel from both, and both modes appear. A denoiser that ignores x_t returns
  E[x0] = the average for every seed (spread 0); an ideal sampler puts 16 seeds in one mode
  with probability 2^-15."""
  b = 8
  model, params, tx, opt, grid, sched, scale, uiv, text = _micro_trainer(16)  # 16 samples drawn below
  pose_a = jnp.asarray(np.random.default_rng(0).uniform(2.0, 4.0, (4, 22, 3)).astype(np.float32))
  shift = jnp.array([2.0, 0.0, 0.0])

  def loss_fn(p, key):
    kd, kt, kn = jax.random.split(key, 3)
    vox = pose_a + jax.random.bernoulli(kd, 0.5, (b,))[:, None, None, None] * shift
    t = jax.random.randint(kt, (b,), 1, 1000)
    x0 = heatmap.gaussian_heatmap(grid.voxel_to_world(vox), grid, 1.0) * scale
    pred = model.apply(p, diffusion.q_sample(sched, x0, t, jax.random.normal(kn, x0.shape)), t,
                       uiv[:b], text[:b], train=True)
    rec = jnp.mean(jnp.sum((pred * scale - x0) ** 2, axis=(-3, -2, -1)))
    return jnp.mean(jnp.sum((heatmap.expected_voxel(pred) - vox) ** 2, -1)) + rec

  @jax.jit
  def step(p, opt, key):
    g = jax.grad(loss_fn)(p, key)
    u, opt = tx.update(g, opt, p)
    return optax.apply_updates(p, u), opt

  for i in range(150):
    params, opt = step(params, opt, jax.random.key(i))

  def denoise(x, t, keep):
    del keep
    return model.apply(params, x, t, uiv, text, train=False) * scale

  x0 = jax.jit(lambda k: diffusion.ddim_sample(denoise, sched, (16, 4, 22, 8, 8, 8), k, num_steps=10))(
      jax.random.key(123))
  joints = heatmap.expected_voxel(x0 / scale)  # [16, 4, 22, 3]
  to_a = jnp.linalg.norm(joints - pose_a, axis=-1).mean((1, 2))
  to_b = jnp.linalg.norm(joints - pose_a - shift, axis=-1).mean((1, 2))
  nearest = np.asarray(jnp.minimum(to_a, to_b))
  assert nearest.max() < 0.75, nearest  # a mode, not the average (1 voxel from both)
  in_a = int(jnp.sum(to_a < to_b))
  assert 1 <= in_a <= 15, in_a  # both modes
  spread = float(jnp.mean(jnp.linalg.norm(joints[:, None] - joints[None], axis=-1)))
  assert spread > 0.5, spread


# ------------------------------------------------------------------ probes
@pytest.mark.parametrize("task", ["hsi", "hoi", "hhi"])
def test_probe_modes_share_the_condition_and_the_rules_recover_them(task):
  cfg = sy.SyntheticConfig()
  for i in range(6):
    modes = sy.probe_modes(cfg, task, i)
    assert len(modes) == len(sy.PROBES[task].modes) == 2
    a, b = modes
    assert a.text == b.text and a.max_start == 0
    for field in ("humans", "objects", "scenes"):
      for ea, eb in zip(getattr(a, field), getattr(b, field)):
        np.testing.assert_array_equal(ea.points, eb.points)
    np.testing.assert_allclose(a.joints[0, 0], b.joints[0, 0], atol=0.01)  # the same grid origin
    for T in (16, 40):
      for m, s in enumerate(modes):
        assert probes.mode_of(task, s.joints[:T], a) == m
    # the modes are far apart within the first 16 frames (what the tiny model sees)
    assert np.linalg.norm(a.joints[:16] - b.joints[:16], axis=-1).max() > 0.2


@pytest.mark.parametrize("task", ["hsi", "hoi", "hhi"])
def test_probe_split_draws_each_mode_at_its_probability(task):
  cfg = sy.SyntheticConfig(sequences_per_task=200)
  ds = sy.SyntheticDataset(cfg, "probe", task)
  modes = np.array([ds.probe_mode(i) for i in range(len(ds))])
  # 200 fair coins: a 4-sigma band of 0.5 +- 4 * sqrt(0.25 / 200) = +- 0.14
  assert abs(np.mean(modes == 0) - sy.PROBES[task].probs[0]) < 0.14
  for i in range(4):  # ds[i] is mode probe_mode(i) of condition i
    s = ds[i]
    assert probes.mode_of(task, s.joints, s) == modes[i]
    np.testing.assert_allclose(s.joints, sy.probe_modes(cfg, task, i)[modes[i]].joints)


@pytest.mark.parametrize("split", ["train", "test"])
def test_train_and_test_splits_show_each_probe_condition_in_every_mode(split):
  cfg = sy.SyntheticConfig(sequences_per_task=200)
  ds = sy.SyntheticDataset(cfg, split, "hsi")
  modes = [ds.probe_mode(i) for i in range(len(ds))]
  groups = [modes[2 * g:2 * g + 2] for g in range(len(ds) // 2)]
  # a pair of samples is one probe condition in both modes, or two ordinary samples
  assert all(sorted(m) == [0, 1] for m in groups if m[0] is not None)
  assert all(m[1] is None for m in groups if m[0] is None)
  probed = [g for g, m in enumerate(groups) if m[0] is not None]
  # 100 groups, each a probe with probability PROBE_FRACTION: a 4-sigma binomial band
  assert abs(len(probed) / 100 - sy.PROBE_FRACTION) < 4 * np.sqrt(sy.PROBE_FRACTION * (1 - sy.PROBE_FRACTION) / 100)
  for g in probed[:3]:
    a, b = ds[2 * g], ds[2 * g + 1]
    assert a.text == b.text
    for ea, eb in zip(a.scenes, b.scenes):
      np.testing.assert_array_equal(ea.points, eb.points)
    assert probes.mode_of("hsi", a.joints, a) == modes[2 * g] and probes.mode_of("hsi", b.joints, b) == modes[2 * g + 1]
  assert sy.SyntheticDataset(cfg, "train", "compound").probe_mode(0) is None
  with pytest.raises(ValueError, match="probs must be equal"):
    sy.ProbeSpec(("a", "b"), (0.3, 0.7))


@pytest.mark.parametrize("task", ["hoi", "hhi"])
def test_split_probe_conditions_are_the_splits_own_groups_in_every_mode(task):
  cfg = sy.SyntheticConfig(sequences_per_task=40)
  ds = sy.SyntheticDataset(cfg, "train", task)
  probed = [g for g in range(len(ds) // 2) if ds.probe_mode(2 * g) is not None]
  conds = sy.split_probe_conditions(cfg, task, "train")
  assert len(conds) == len(probed) > 0
  for g, modes in zip(probed, conds):
    assert [probes.mode_of(task, m.joints, m) for m in modes] == [0, 1]
    for k in (0, 1):  # sample 2g + k of the split is mode probe_mode(2g + k) of this condition
      np.testing.assert_array_equal(ds[2 * g + k].joints, modes[ds.probe_mode(2 * g + k)].joints)
  assert len(sy.split_probe_conditions(cfg, task, "train", limit=1)) == 1
  probe = sy.split_probe_conditions(cfg, task, "probe", limit=2)
  np.testing.assert_array_equal(probe[1][0].joints, sy.probe_modes(cfg, task, 1)[0].joints)
  with pytest.raises(ValueError, match="limit"):
    sy.split_probe_conditions(cfg, task, "probe")
  with pytest.raises(ValueError, match="split"):
    sy.split_probe_conditions(cfg, task, "val", limit=1)
  with pytest.raises(ValueError, match="task"):
    sy.split_probe_conditions(cfg, "compound", "train")


def test_mode_coverage_counts_modes_and_distances():
  cfg = sy.SyntheticConfig()
  modes = sy.probe_modes(cfg, "hsi", 0)
  samples = np.stack([modes[0].joints[:16]] * 3 + [modes[1].joints[:16]])
  cov = probes.mode_coverage("hsi", samples, modes)
  np.testing.assert_allclose(cov["fractions"], [0.75, 0.25])
  assert cov["nearest_mode_cm"] < 1e-6
  shifted = probes.mode_coverage("hsi", samples + np.array([0.1, 0.0, 0.0]), modes)
  np.testing.assert_allclose(shifted["nearest_mode_cm"], 10.0, rtol=1e-6)
  with pytest.raises(ValueError, match="samples"):
    probes.mode_coverage("hsi", samples[0], modes)


@pytest.mark.parametrize("k,n", [(3, 20), (10, 20), (23, 80), (1, 7)])
def test_binomial_interval_bounds_are_where_the_score_test_turns(k, n):
  """Each bound p solves (k/n - p)^2 = z^2 p (1 - p) / n (z of 95 %), and the interval holds k/n."""
  lo, hi = probes.binomial_interval(k, n)
  z, f = 1.959963984540054, k / n
  assert lo < f < hi
  for p in (lo, hi):
    np.testing.assert_allclose((f - p) ** 2, z * z * p * (1 - p) / n, rtol=1e-9)
  np.testing.assert_allclose(probes.binomial_interval(3, 20), (0.0524, 0.3604), atol=5e-5)
  wider = probes.binomial_interval(k, n, confidence=0.99)
  assert wider[0] < lo and wider[1] > hi


def test_binomial_interval_edges_and_errors():
  lo, hi = probes.binomial_interval(0, 20)
  assert lo == 0.0 and 0.1 < hi < 0.2  # 0 of 20 does not exclude a rare mode
  lo, hi = probes.binomial_interval(20, 20)
  assert 0.8 < lo < 0.9 and hi == 1.0
  for args, name in (((21, 20), "successes"), ((-1, 20), "successes"), ((1, 0), "trials"), ((0.5, 20), "successes")):
    with pytest.raises(ValueError, match=name):
      probes.binomial_interval(*args)
  with pytest.raises(ValueError, match="confidence"):
    probes.binomial_interval(1, 2, confidence=1.0)


def test_noise_sensitivity_separates_denoisers_that_read_x_t():
  grid = Grid.like_paper(8)
  schedule = diffusion.make_schedule("cosine", 1000)
  joints = grid.voxel_to_world(jnp.asarray(np.random.default_rng(3).uniform(2, 5, (2, 3, 22, 3)), jnp.float32))
  x0 = heatmap.gaussian_heatmap(joints, grid, 1.0) * diffusion.target_scale_for("l2", 1.0, grid.shape, 1.0)
  ignores = lambda x_t, t: jnp.broadcast_to(joints.mean(0), joints.shape)  # noqa: E731
  reads = lambda x_t, t: heatmap.decode(heatmap.softmax_volume(8.0 * x_t), grid)  # noqa: E731
  for t in (10, 100, 500):
    for rng in ("jax", "hash"):
      assert float(probes.noise_sensitivity(ignores, x0, t, jax.random.key(0), schedule, noise_rng=rng)) == 0.0
      assert float(probes.noise_sensitivity(reads, x0, t, jax.random.key(0), schedule, noise_rng=rng)) > 0.01  # m
  # the two generators draw different x_t, so the figures differ
  assert (float(probes.noise_sensitivity(reads, x0, 100, jax.random.key(0), schedule, noise_rng="jax"))
          != float(probes.noise_sensitivity(reads, x0, 100, jax.random.key(0), schedule, noise_rng="hash")))
  with pytest.raises(ValueError, match="t:"):
    probes.noise_sensitivity(reads, x0, 0, jax.random.key(0), schedule)



def test_temporal_jitter_tells_smooth_errors_from_per_frame_noise():
  rng = np.random.default_rng(0)
  b, T, k = 3, 24, 22
  tt = np.linspace(0.0, 1.0, T)[None, :, None, None]
  phase = lambda: rng.uniform(0, 1, (b, 1, k, 1))  # noqa: E731
  gt = np.concatenate([np.sin(2 * tt + phase()), 0.3 * tt ** 2 + phase(), np.cos(tt + phase())], -1)
  # a constant offset: the same acceleration as the data, and a constant (centred: zero) error
  off = probes.temporal_jitter(gt + 0.05, gt)
  np.testing.assert_allclose(off["accel_ratio"], 1.0, rtol=1e-9)
  assert np.isnan(off["error_lag1_corr"])
  # a slow drift: the error is correlated across frames, the acceleration barely changes
  drift = probes.temporal_jitter(gt + 0.05 * np.sin(3 * tt), gt)
  assert drift["error_lag1_corr"] > 0.9 and drift["accel_ratio"] < 1.1
  # independent per-frame noise of 2 cm: the centred error's lag-1 correlation is -1 / (T - 1)
  # = -0.04 in expectation, with a standard error of 1 / sqrt(B K 3 (T - 1)) = 0.015, so
  # |corr| < 0.15 holds by over 7 standard errors; its acceleration, about sqrt(6) x 2 cm x 1.6
  # (the mean norm of a 3-D unit normal) = 7.8 cm, is about 10x the data's (at most 0.78 cm here)
  noisy = probes.temporal_jitter(gt + 0.02 * rng.standard_normal(gt.shape), gt)
  assert abs(noisy["error_lag1_corr"]) < 0.15
  assert noisy["accel_ratio"] > 5.0
  # the mask: invalid frames count in no difference
  bad = gt.copy()
  bad[:, 5] += 1.0
  mask = np.ones((b, T, k), bool)
  mask[:, 5] = False
  np.testing.assert_allclose(probes.temporal_jitter(bad, gt, mask)["accel_ratio"], 1.0, rtol=1e-9)
  assert probes.temporal_jitter(bad, gt)["accel_ratio"] > 5.0
  with pytest.raises(ValueError, match="pred_joints"):
    probes.temporal_jitter(gt[:, :2], gt[:, :2])
  with pytest.raises(ValueError, match="gt_joints"):
    probes.temporal_jitter(gt, gt[:1])
  with pytest.raises(ValueError, match="mask"):
    probes.temporal_jitter(gt, gt, mask[:, :3])
  with pytest.raises(ValueError, match="zero acceleration"):
    probes.temporal_jitter(gt, np.zeros_like(gt))
