"""Denoiser + diffusion end to end: make_denoise_fn, DDIM with guidance, target scale, init."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import MICRO, make_inputs
from uniinter_jax import diffusion as D
from uniinter_jax.models import Denoiser, init_params, make_denoise_fn

SCHED = D.make_schedule("cosine", 1000)


def _sampler(variables, uiv, text, key, *, w=None, scale=1.0, drop=("uiv", "text"), steps=4):
  fn = make_denoise_fn(Denoiser(MICRO), variables, uiv, text, target_scale=scale, drop=drop)
  return D.ddim_sample(fn, SCHED, (uiv.shape[0], 2, 4, 8, 8, 8), key, num_steps=steps,
                       guidance_weight=w)


_jit_sampler = jax.jit(_sampler, static_argnames=("w", "scale", "drop", "steps"))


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
  # Text-only guidance: the unconditional branch keeps the UIV.
  text_only = _jit_sampler(micro_variables, uiv, text, key, w=0.0, drop=("text",))
  np.testing.assert_allclose(text_only, _jit_sampler(micro_variables, uiv, jnp.zeros_like(text), key),
                             rtol=1e-4, atol=1e-7)


def test_make_denoise_fn_rejects_unknown_conditions(micro_variables):
  _, _, uiv, text = make_inputs(MICRO, 1)
  with pytest.raises(ValueError, match="drop"):
    make_denoise_fn(Denoiser(MICRO), micro_variables, uiv, text, drop=("pose",))


def test_init_params_torch_default_distribution_and_seed():
  v1 = init_params(MICRO, jax.random.key(0))
  v2 = init_params(MICRO, jax.random.key(0))
  v3 = init_params(MICRO, jax.random.key(1))
  reference = Denoiser(MICRO).init(jax.random.key(0), *make_inputs(MICRO, 1), train=False)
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
