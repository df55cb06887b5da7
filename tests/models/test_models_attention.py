"""Attention implementations agree with the explicit softmax(q k^T / sqrt(D)) v."""
from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from absl.testing import parameterized
from jax.test_util import check_grads

from uniinter_jax.models import attention, chunked_attention, reference_attention
from uniinter_jax.models.attention import flash_attention


def _qkv(b, n, h, d, seed=0, dtype=jnp.float32):
  ks = jax.random.split(jax.random.key(seed), 3)
  return tuple(jax.random.normal(k, (b, n, h, d), dtype) for k in ks)


class AttentionTest(parameterized.TestCase):

  @chex.variants(with_jit=True, without_jit=True)
  @parameterized.parameters((64, 1, 16), (64, 2, 7), (100, 1, 32), (100, 4, 1000))
  def test_chunked_equals_reference(self, n, heads, chunk):
    q, k, v = _qkv(2, n, heads, 8)
    out = self.variant(lambda q, k, v: chunked_attention(q, k, v, chunk_size=chunk))(q, k, v)
    np.testing.assert_allclose(out, reference_attention(q, k, v), rtol=1e-5, atol=1e-5)

  @chex.variants(with_jit=True, without_jit=True)
  @parameterized.parameters((64, 1, 16, 32), (64, 2, 7, 5), (100, 1, 32, 100), (100, 4, 1000, 1000),
                            (27, 1, 27, 1))
  def test_flash_equals_reference(self, n, heads, query_block, key_block):
    """Blocks that divide N, that do not (padded queries, masked keys), one tile, 1-key tiles."""
    q, k, v = _qkv(2, n, heads, 8, seed=n)
    out = self.variant(lambda q, k, v: flash_attention(q, k, v, query_block=query_block,
                                                       key_block=key_block))(q, k, v)
    np.testing.assert_allclose(out, reference_attention(q, k, v), rtol=1e-5, atol=1e-5)

  @parameterized.parameters("auto", "xla", "chunked", "flash")
  def test_dispatch_equals_reference(self, impl):
    q, k, v = _qkv(1, 27, 2, 4, seed=3)
    out = attention(q, k, v, impl=impl, chunk_size=10, key_chunk_size=4)
    np.testing.assert_allclose(out, reference_attention(q, k, v), rtol=1e-5, atol=1e-5)


def test_chunked_gradients_match_reference_and_finite_differences():
  q, k, v = _qkv(1, 20, 2, 4, seed=1)
  f_ref = lambda q, k, v: jnp.sum(jnp.sin(reference_attention(q, k, v)))
  f_chunk = lambda q, k, v: jnp.sum(jnp.sin(chunked_attention(q, k, v, chunk_size=6)))
  g_ref = jax.grad(f_ref, argnums=(0, 1, 2))(q, k, v)
  g_chunk = jax.jit(jax.grad(f_chunk, argnums=(0, 1, 2)))(q, k, v)
  chex.assert_trees_all_close(g_chunk, g_ref, rtol=1e-4, atol=1e-5)
  check_grads(lambda q, k, v: chunked_attention(q, k, v, chunk_size=6), (q, k, v), order=1,
              modes=("rev",), atol=1e-2, rtol=1e-2)


@pytest.mark.parametrize("query_block,key_block", [(6, 8), (20, 20), (7, 3)])
def test_flash_gradients_match_reference_and_finite_differences(query_block, key_block):
  """The hand-written VJP (padded and exact tiles) against autodiff of the explicit softmax,
  and against finite differences."""
  q, k, v = _qkv(1, 20, 2, 4, seed=1)
  f_ref = lambda q, k, v: jnp.sum(jnp.sin(reference_attention(q, k, v)))
  flash = lambda q, k, v: flash_attention(q, k, v, query_block=query_block, key_block=key_block)
  g_ref = jax.grad(f_ref, argnums=(0, 1, 2))(q, k, v)
  g_flash = jax.jit(jax.grad(lambda q, k, v: jnp.sum(jnp.sin(flash(q, k, v))), argnums=(0, 1, 2)))(q, k, v)
  chex.assert_trees_all_close(g_flash, g_ref, rtol=1e-4, atol=1e-5)
  check_grads(flash, (q, k, v), order=1, modes=("rev",), atol=1e-2, rtol=1e-2)


def test_flash_attention_holds_only_tiles():
  """Neither pass of the compiled flash program holds a [block, N] or [N, N] buffer (N = 4096,
  256 x 256 tiles): its temporaries stay below one [256, N] score block."""
  n = 4096
  q = jax.ShapeDtypeStruct((1, n, 1, 8), jnp.float32)
  flash = lambda q, k, v: flash_attention(q, k, v, query_block=256, key_block=256)
  grad = jax.jit(jax.grad(lambda q, k, v: jnp.sum(flash(q, k, v)), argnums=(0, 1, 2)))
  for f in (jax.jit(flash), grad):
    assert f.lower(q, q, q).compile().memory_analysis().temp_size_in_bytes < 256 * n * 4


def test_chunked_attention_never_builds_the_full_matrix():
  """The compiled chunked program has no [.., N, N]-sized buffer (N = 4096 tokens)."""
  n = 4096
  q = jax.ShapeDtypeStruct((1, n, 1, 8), jnp.float32)
  full = jax.jit(lambda q, k, v: jax.nn.dot_product_attention(q, k, v, implementation="xla"))
  chunked = jax.jit(lambda q, k, v: chunked_attention(q, k, v, chunk_size=256))
  temp = lambda f: f.lower(q, q, q).compile().memory_analysis().temp_size_in_bytes
  assert temp(full) >= n * n * 4
  assert temp(chunked) < n * n * 4 / 4


def test_bfloat16_attention_close_to_float32():
  q, k, v = _qkv(1, 50, 1, 16, seed=2)
  ref = reference_attention(q, k, v)
  out = chunked_attention(*(a.astype(jnp.bfloat16) for a in (q, k, v)), chunk_size=16)
  assert out.dtype == jnp.bfloat16
  np.testing.assert_allclose(out.astype(jnp.float32), ref, atol=5e-2)
  out = flash_attention(*(a.astype(jnp.bfloat16) for a in (q, k, v)), query_block=16, key_block=16)
  assert out.dtype == jnp.bfloat16
  np.testing.assert_allclose(out.astype(jnp.float32), ref, atol=5e-2)


def test_bad_shapes_raise():
  q, k, v = _qkv(1, 10, 2, 4)
  with pytest.raises(ValueError, match="q, k, v"):
    attention(q, k[..., :3], v)
  with pytest.raises(ValueError, match="chunk_size"):
    chunked_attention(q, k, v, chunk_size=0)
  with pytest.raises(ValueError, match="impl"):
    attention(q, k, v, impl="flashy")
  with pytest.raises(ValueError, match="flash_attention: key_block must be a positive int, got 0"):
    flash_attention(q, k, v, query_block=4, key_block=0)
  with pytest.raises(ValueError, match="flash_attention: query_block must be a positive int, got 2.5"):
    flash_attention(q, k, v, query_block=2.5, key_block=4)
