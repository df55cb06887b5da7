"""Denoiser + diffusion end to end: make_denoise_fn, DDIM with guidance, target scale, init."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from models_helpers import MICRO, make_inputs
from uniinter_jax import diffusion as D
from uniinter_jax.models import (Denoiser, abstract_params, fold_motion, init_params, make_denoise_fn,
                                 sample_layout)

SCHED = D.make_schedule("cosine", 1000)


def _sampler(variables, uiv, text, key, w, scale, *, guided, drop):
  fn = make_denoise_fn(Denoiser(MICRO), variables, uiv, text, target_scale=scale, drop=drop)
  return D.ddim_sample(fn, SCHED, (uiv.shape[0], 2, 4, 8, 8, 8), key, num_steps=4,
                       guidance_weight=w if guided else None)


_compiled = jax.jit(_sampler, static_argnames=("guided", "drop"))


def _jit_sampler(variables, uiv, text, key, *, w=None, scale=1.0, drop=("uiv", "text")):
  """Jitted 4-step DDIM of the micro model; w and scale are traced (one compile per branch)."""
  return _compiled(variables, uiv, text, key, jnp.float32(0.0 if w is None else w),
                   jnp.float32(scale), guided=w is not None, drop=drop)


def test_sampling_is_seeded_and_scaled(micro_variables):
  _, _, uiv, text = make_inputs(MICRO, 2)
  a = _jit_sampler(micro_variables, uiv, text, jax.random.key(0), scale=50.0)
  b = _jit_sampler(micro_variables, uiv, text, jax.random.key(0), scale=50.0)
  c = _jit_sampler(micro_variables, uiv, text, jax.random.key(1), scale=50.0)
  np.testing.assert_array_equal(a, b)
  assert not np.allclose(a, c)
  # The returned x0 is scale * softmax: every (t, k) volume sums to the target scale.
  np.testing.assert_allclose(a.sum(axis=(3, 4, 5)), 50.0, rtol=1e-4)
  heat = D.diffusion_to_heatmap(a, 50.0)
  np.testing.assert_allclose(heat.sum(axis=(3, 4, 5)), 1.0, rtol=1e-4)


def test_guidance_weights_0_and_1_are_the_unconditional_and_conditional_models(micro_variables):
  _, _, uiv, text = make_inputs(MICRO, 2)
  key = jax.random.key(3)
  cond = _jit_sampler(micro_variables, uiv, text, key)
  uncond = _jit_sampler(micro_variables, jnp.zeros_like(uiv), jnp.zeros_like(text), key)
  np.testing.assert_allclose(_jit_sampler(micro_variables, uiv, text, key, w=1.0), cond,
                             rtol=1e-4, atol=1e-7)
  np.testing.assert_allclose(_jit_sampler(micro_variables, uiv, text, key, w=0.0), uncond,
                             rtol=1e-4, atol=1e-7)
  assert not np.allclose(cond, uncond)


def test_text_only_unconditional_branch_keeps_the_uiv(micro_variables):
  x_t, t, uiv, text = make_inputs(MICRO, 2)
  model = Denoiser(MICRO)
  fn = make_denoise_fn(model, micro_variables, uiv, text, target_scale=3.0, drop=("text",))
  keep = jnp.array([True, False])
  out = fn(x_t, t, keep)
  cond = model.apply(micro_variables, x_t, t, uiv, text, train=False)
  text_dropped = model.apply(micro_variables, x_t, t, uiv, jnp.zeros_like(text), train=False)
  np.testing.assert_allclose(out[0], 3.0 * cond[0], rtol=1e-5, atol=1e-8)
  np.testing.assert_allclose(out[1], 3.0 * text_dropped[1], rtol=1e-5, atol=1e-8)
  assert not np.allclose(out[1], 3.0 * cond[1])


@pytest.mark.parametrize("hoist", [True, False])
def test_channels_last_denoise_fn_is_the_folded_call(micro_variables, hoist):
  """x_t and x0_hat in the folded layout: fold(the channel-first denoise_fn's output)."""
  x_t, t, uiv, text = make_inputs(MICRO, 2)
  model = Denoiser(MICRO)
  keep = jnp.array([True, False])
  plain = make_denoise_fn(model, micro_variables, uiv, text, target_scale=3.0, hoist=hoist)(x_t, t, keep)
  folded = make_denoise_fn(model, micro_variables, uiv, text, target_scale=3.0, hoist=hoist,
                           channels_last=True)(fold_motion(x_t), t, keep)
  assert folded.shape == (2, 8, 8, 8, 2 * 4)
  np.testing.assert_allclose(folded, fold_motion(plain), rtol=1e-5, atol=1e-8)
  np.testing.assert_allclose(folded.sum(axis=(1, 2, 3)), 3.0, rtol=1e-5)


@pytest.mark.parametrize("noise_rng", ["jax", "hash"])
def test_folded_ddim_scan_draws_the_same_samples(micro_variables, noise_rng):
  """DDIM in the folded layout (eta > 0, guidance, trajectory) equals the channel-first scan:
  the same noise, folded (with "hash" drawn in the folded layout directly); only the order of
  float sums differs."""
  _, _, uiv, text = make_inputs(MICRO, 2)
  model = Denoiser(MICRO)
  shape, key = (2, 2, 4, 8, 8, 8), jax.random.key(7)

  @jax.jit
  def run(variables):
    kw = dict(num_steps=4, eta=1.0, guidance_weight=1.5, return_trajectory=True, noise_rng=noise_rng)
    plain = D.ddim_sample(make_denoise_fn(model, variables, uiv, text, target_scale=40.0),
                          SCHED, shape, key, **kw)
    folded = D.ddim_sample(make_denoise_fn(model, variables, uiv, text, target_scale=40.0, channels_last=True),
                           SCHED, shape, key, layout=sample_layout(model), **kw)
    return plain, folded

  (x0, traj), (x0_f, traj_f) = run(micro_variables)
  assert x0_f.shape == shape and traj_f.shape == (4,) + shape
  np.testing.assert_array_equal(traj_f[0], traj[0])  # x_T: the same draw, folded and unfolded
  np.testing.assert_allclose(traj_f, traj, rtol=1e-4, atol=1e-5)
  np.testing.assert_allclose(x0_f, x0, rtol=1e-4, atol=1e-5)
  assert float(jnp.abs(x0).max()) > 1e-2  # a real sample, not zeros


def test_channels_last_needs_the_heatmap_representation(micro_variables):
  _, _, uiv, text = make_inputs(MICRO, 1)
  regression = Denoiser(MICRO.replace(representation="regression"))
  with pytest.raises(ValueError, match="channels_last=True needs representation='heatmap', got 'regression'"):
    make_denoise_fn(regression, micro_variables, uiv, text, channels_last=True)
  with pytest.raises(ValueError, match="sample_layout: needs representation='heatmap'"):
    sample_layout(regression)


def test_make_denoise_fn_rejects_unknown_conditions(micro_variables):
  _, _, uiv, text = make_inputs(MICRO, 1)
  with pytest.raises(ValueError, match="drop"):
    make_denoise_fn(Denoiser(MICRO), micro_variables, uiv, text, drop=("pose",))


def test_init_params_torch_default_distribution_and_seed():
  v1 = init_params(MICRO, jax.random.key(0))
  v2 = init_params(MICRO, jax.random.key(0))
  v3 = init_params(MICRO, jax.random.key(1))
  reference = abstract_params(MICRO)  # the tree Denoiser(MICRO).init builds
  assert jax.tree_util.tree_structure(v1) == jax.tree_util.tree_structure(reference)
  p = v1["params"]
  conv = p["enc0_res0"]["conv1"]["conv"]
  bound = 1 / np.sqrt(27 * 8)
  for leaf in (conv["kernel"], conv["bias"]):
    assert float(jnp.max(jnp.abs(leaf))) <= bound
  assert abs(float(jnp.std(conv["kernel"])) - bound / np.sqrt(3)) < 0.1 * bound
  np.testing.assert_array_equal(p["enc0_res0"]["norm1"]["norm"]["scale"], 1.0)
  np.testing.assert_array_equal(p["enc0_res0"]["norm1"]["norm"]["bias"], 0.0)
  np.testing.assert_array_equal(conv["kernel"], v2["params"]["enc0_res0"]["conv1"]["conv"]["kernel"])
  assert not np.allclose(conv["kernel"], v3["params"]["enc0_res0"]["conv1"]["conv"]["kernel"])


# ---------------------------------------------------------------- hoisted conditioning
@pytest.mark.parametrize("representation", ["heatmap", "regression"])
def test_conditioning_once_equals_the_one_shot_call(representation):
  from uniinter_jax.models.sampling import apply_with_conditioning, conditioning
  cfg = MICRO.replace(representation=representation)
  variables = init_params(cfg, jax.random.key(4))
  x_t, t, uiv, text = make_inputs(cfg, 2)
  model = Denoiser(cfg)
  cond = conditioning(model, variables, uiv, text)
  assert len(cond.pyramid) == cfg.num_levels + 1 and cond.text.shape == (2, cfg.time_dim)
  for level, (f, shape, width) in enumerate(zip(cond.pyramid, cfg.level_shapes, cfg.cond_widths)):
    assert f.shape == (2,) + shape + (width,), level
  ref = model.apply(variables, x_t, t, uiv, text, train=False)
  out = apply_with_conditioning(model, variables, x_t, t, cond, uiv.shape)
  # the same operations on the same values (the pyramid and text projection computed apart)
  np.testing.assert_allclose(out, ref, rtol=1e-6, atol=1e-9)
  # and they are really used: another UIV's conditioning changes the output
  other = conditioning(model, variables, jnp.zeros_like(uiv), text)
  assert not np.allclose(apply_with_conditioning(model, variables, x_t, t, other, uiv.shape), ref)


@pytest.mark.parametrize("drop", [("uiv", "text"), ("text",), ("uiv",)])
def test_hoisted_denoise_fn_equals_the_per_step_reference(micro_variables, drop):
  x_t, t, uiv, text = make_inputs(MICRO, 2)
  model = Denoiser(MICRO)
  hoisted = make_denoise_fn(model, micro_variables, uiv, text, target_scale=3.0, drop=drop)
  plain = make_denoise_fn(model, micro_variables, uiv, text, target_scale=3.0, drop=drop, hoist=False)
  for keep in ([True, True], [False, False], [True, False]):
    keep = jnp.array(keep)
    np.testing.assert_allclose(hoisted(x_t, t, keep), plain(x_t, t, keep), rtol=1e-6, atol=1e-9,
                               err_msg=f"keep={keep}")


def test_hoisted_guided_ddim_equals_the_per_step_reference(micro_variables):
  _, _, uiv, text = make_inputs(MICRO, 2)
  model = Denoiser(MICRO)

  def run(hoist):
    fn = make_denoise_fn(model, micro_variables, uiv, text, target_scale=50.0, hoist=hoist)
    return jax.jit(lambda k: D.ddim_sample(fn, SCHED, (2, 2, 4, 8, 8, 8), k, num_steps=4, guidance_weight=2.0))(
        jax.random.key(7))
  a, b = run(True), run(False)
  # float32 rounding through 4 steps of x_t updates (values up to 50, 1e-4 relative)
  np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-4)
