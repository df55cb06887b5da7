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
from uniinter_jax.models.skip import JointwiseSkip, separable_filter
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


def test_input_skip_config_validation():
  with pytest.raises(ValueError, match="input_skip"):
    ModelConfig(input_skip="dense")
  with pytest.raises(ValueError, match="input_skip"):
    ModelConfig(input_skip="jointwise", representation="regression")
  with pytest.raises(ValueError, match="input_skip_kernel"):
    ModelConfig(input_skip="jointwise", input_skip_kernel=2)


def _micro(**kw):
  return ModelConfig(grid_shape=(8, 8, 8), num_frames=4, widths=(8,), blocks_per_level=(1,), attention_levels=(),
                     bottleneck_attention=False, cond_widths=(8, 16), time_dim=32, conv_impl="matmul", **kw)


def test_xt_reaches_the_output():
  """Conditions zeroed, t in [1, 10], joints drawn anywhere 2 voxels inside an 8^3 grid: a
  denoiser with the joint-wise skip reconstructs unseen joints from x_t to within 0.1 voxel
  after 60 Adam steps. A wiring fault that drops x_t (a skip that loses it, a norm that
  erases it) would leave the error near that of predicting the grid's centre (~1.6 voxels)."""
  cfg = _micro(input_skip="jointwise")
  grid = Grid.like_paper(8)
  schedule = diffusion.make_schedule("cosine", 1000)
  scale = diffusion.target_scale_for("l2", 1.0, grid.shape, 1.0)
  model = Denoiser(cfg)
  params = init_params(cfg, jax.random.key(0))
  tx = optax.adam(3e-3)
  opt = tx.init(params)
  b = 4
  uiv, text = jnp.zeros((b, 4, 8, 8, 8, 3)), jnp.zeros((b, cfg.text_dim))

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


def test_train_split_holds_probe_conditions():
  cfg = sy.SyntheticConfig(sequences_per_task=200)
  ds = sy.SyntheticDataset(cfg, "train", "hsi")
  frac = np.mean([ds.probe_mode(i) is not None for i in range(len(ds))])
  assert abs(frac - sy.PROBE_FRACTION) < 4 * np.sqrt(sy.PROBE_FRACTION * (1 - sy.PROBE_FRACTION) / 200)
  assert sy.SyntheticDataset(cfg, "train", "compound").probe_mode(0) is None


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


def test_noise_sensitivity_separates_denoisers_that_read_x_t():
  grid = Grid.like_paper(8)
  schedule = diffusion.make_schedule("cosine", 1000)
  joints = grid.voxel_to_world(jnp.asarray(np.random.default_rng(3).uniform(2, 5, (2, 3, 22, 3)), jnp.float32))
  x0 = heatmap.gaussian_heatmap(joints, grid, 1.0) * diffusion.target_scale_for("l2", 1.0, grid.shape, 1.0)
  ignores = lambda x_t, t: jnp.broadcast_to(joints.mean(0), joints.shape)  # noqa: E731
  reads = lambda x_t, t: heatmap.decode(heatmap.softmax_volume(8.0 * x_t), grid)  # noqa: E731
  for t in (10, 100, 500):
    assert float(probes.noise_sensitivity(ignores, x0, t, jax.random.key(0), schedule)) == 0.0
    assert float(probes.noise_sensitivity(reads, x0, t, jax.random.key(0), schedule)) > 0.01  # metres
  with pytest.raises(ValueError, match="t:"):
    probes.noise_sensitivity(reads, x0, 0, jax.random.key(0), schedule)

