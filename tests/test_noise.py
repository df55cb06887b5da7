"""uniinter_jax.noise: the counter-hash Gaussian draws of the fused training step.

The statistical checks use 5-sigma bounds (a false alarm about once in 1.7 million per check),
on fixed keys, so a correct generator passes on any machine and a broken mix fails by far."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from uniinter_jax import noise

N = 1 << 20
KEY = jnp.array([0x1234567, 0x89ABCDE], jnp.uint32)


@pytest.mark.parametrize("impl", ["threefry2x32", "rbg"])
def test_normal_from_bits_is_jax_random_normal_of_the_same_bits(impl):
  key = jax.random.key(11, impl=impl)
  shape = (3, 5, 7)
  np.testing.assert_array_equal(noise.normal_from_bits(jax.random.bits(key, shape)), jax.random.normal(key, shape))


def test_mix32_is_a_bijection_and_avalanches():
  x = jnp.arange(N, dtype=jnp.uint32)
  h = np.asarray(noise.mix32(x))
  assert len(np.unique(h)) == N
  # flipping one input bit flips each output bit with probability 1/2
  for bit in (0, 7, 31):
    d = np.asarray(noise.mix32(x ^ np.uint32(1 << bit))) ^ h
    flips = np.unpackbits(d.view(np.uint8)).reshape(N, 32).mean(0)
    assert np.all(np.abs(flips - 0.5) < 5 * 0.5 / np.sqrt(N)), (bit, flips.min(), flips.max())


def test_hash_bits_are_uniform_and_distinct():
  bits = np.asarray(noise.hash_bits(KEY, (N,)))
  assert len(np.unique(bits)) == N  # a bijection of the index for a fixed key
  ones = np.unpackbits(bits.view(np.uint8)).reshape(N, 32).mean(0)
  assert np.all(np.abs(ones - 0.5) < 5 * 0.5 / np.sqrt(N)), (ones.min(), ones.max())
  # the bytes' histogram: chi-square with 255 degrees of freedom, mean 255, sd sqrt(510)
  counts = np.bincount(bits.view(np.uint8), minlength=256)
  e = bits.size * 4 / 256
  chi2 = float(((counts - e) ** 2 / e).sum())
  assert abs(chi2 - 255) < 5 * np.sqrt(510), chi2


def test_blocks_with_offsets_are_the_volume_drawn_whole():
  whole = noise.hash_normal(KEY, (6, 4, 5))
  blocks = jax.jit(lambda j: noise.hash_normal(KEY, (2, 4, 5), offset=j * 40))
  np.testing.assert_array_equal(jnp.concatenate([blocks(j) for j in range(3)]), whole)


def _corr(a, b):
  return float(np.corrcoef(np.asarray(a).ravel(), np.asarray(b).ravel())[0, 1])


def test_hash_normal_is_standard_normal_and_uncorrelated():
  x = np.asarray(noise.hash_normal(KEY, (N,)), np.float64)
  assert abs(x.mean()) < 5 / np.sqrt(N)
  assert abs(x.var() - 1.0) < 5 * np.sqrt(2 / N)
  # Kolmogorov-Smirnov distance to N(0, 1) (the 1e-6 critical value is about 2.63 / sqrt(n))
  from math import erf, sqrt
  xs = np.sort(x)
  cdf = 0.5 * (1 + np.vectorize(erf)(xs / sqrt(2)))
  i = np.arange(1, N + 1)
  assert max(np.max(i / N - cdf), np.max(cdf - (i - 1) / N)) < 2.63 / np.sqrt(N)
  for lag in (1, 2, 880, 48 * 880):  # neighbours along the folded volume's axes
    assert abs(_corr(x[:-lag], x[lag:])) < 5 / np.sqrt(N), lag


@pytest.mark.parametrize("other", [[0x1234568, 0x89ABCDE], [0x1234567, 0x89ABCDF], [0x89ABCDE, 0x1234567]])
def test_nearby_keys_draw_unrelated_streams(other):
  a = noise.hash_normal(KEY, (N,))
  b = noise.hash_normal(jnp.array(other, jnp.uint32), (N,))
  assert abs(_corr(a, b)) < 5 / np.sqrt(N)
  for shift in (1, 2, 3):  # (k0 + d, k1) is not (k0, k1) shifted by d
    assert abs(_corr(a[shift:], b[:-shift])) < 5 / np.sqrt(N)
    assert abs(_corr(a[:-shift], b[shift:])) < 5 / np.sqrt(N)


def test_vmap_over_keys_is_each_key_alone():
  keys = jnp.array([[1, 2], [3, 4], [5, 6]], jnp.uint32)
  out = jax.vmap(lambda k: noise.hash_normal(k, (4, 8)))(keys)
  for k, o in zip(keys, out):
    np.testing.assert_array_equal(o, noise.hash_normal(k, (4, 8)))


@pytest.mark.parametrize("impl", ["threefry2x32", "rbg"])
def test_key_words_are_keyed_and_split_keys_differ(impl):
  key = jax.random.key(5, impl=impl)
  w = noise.key_words(key)
  assert w.shape == (2,) and w.dtype == jnp.uint32
  np.testing.assert_array_equal(w, noise.key_words(jax.random.key(5, impl=impl)))
  a, b = jax.random.split(key)
  words = {tuple(np.asarray(noise.key_words(k)).tolist()) for k in (key, a, b)}
  assert len(words) == 3
  if impl == "threefry2x32":  # vmap-invariant, as jax.random.bits is for threefry (not for rbg)
    np.testing.assert_array_equal(jax.vmap(noise.key_words)(jnp.stack([a, b]))[1], noise.key_words(b))


def test_bad_arguments_name_themselves():
  with pytest.raises(ValueError, match=r"key: expected uint32\[2\], got int32\[2\]"):
    noise.hash_bits(jnp.array([1, 2], jnp.int32), (4,))
  with pytest.raises(ValueError, match=r"key: expected uint32\[2\], got uint32\[4\]"):
    noise.hash_bits(jnp.zeros(4, jnp.uint32), (4,))
  with pytest.raises(ValueError, match="bits: expected uint32, got float32"):
    noise.normal_from_bits(jnp.zeros(3, jnp.float32))


def test_layout_strides_draw_the_folded_volume_in_place():
  from uniinter_jax.models.unet import fold_motion
  shape = (2, 3, 4, 5, 6, 7)  # (B, T, K, X, Y, Z) -> (B, X, Y, Z, T * K)
  folded, strides = noise.layout_strides(shape, fold_motion)
  assert folded == (2, 5, 6, 7, 12)
  # channel t * K + k sits at t * K * XYZ + k * XYZ = channel * XYZ of the unfolded index
  assert strides == (3 * 4 * 210, 42, 7, 1, 210)
  np.testing.assert_array_equal(noise.hash_normal(KEY, folded, strides=strides),
                                fold_motion(noise.hash_normal(KEY, shape)))
  np.testing.assert_array_equal(noise.hash_normal(KEY, folded, offset=9, strides=strides),
                                fold_motion(noise.hash_normal(KEY, shape, offset=9)))


@pytest.mark.parametrize("fold", [
    lambda x: jnp.flip(x, 0),  # moves element 0
    lambda x: x.reshape(-1)[np.r_[0, 2, 1, 3:x.size]].reshape(x.shape),  # element 0 kept, not affine
    lambda x: x[:, :2],  # drops elements
])
def test_layout_strides_refuse_a_fold_that_is_not_a_strided_view(fold):
  assert noise.layout_strides((3, 4, 5), fold) is None


def test_strides_must_match_the_shape():
  with pytest.raises(ValueError, match=r"strides: expected one per axis of shape \(4, 5\), got \(1,\)"):
    noise.hash_bits(KEY, (4, 5), strides=(1,))


def test_layout_strides_leave_large_volumes_to_the_folded_draw(monkeypatch):
  from uniinter_jax.models.unet import fold_motion
  monkeypatch.setattr(noise, "MAX_LAYOUT_ELEMENTS", 2 * 3 * 4 * 5 * 6 * 7 - 1)
  assert noise.layout_strides((2, 3, 4, 5, 6, 7), fold_motion) is None
