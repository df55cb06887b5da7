"""Counter-hash Gaussian noise: fast i.i.d. N(0, 1) draws on CPU for the fused training step and
the sampler.

XLA:CPU draws RngBitGenerator's (Philox) and threefry's bits at about 10-20 ns a value, and
the paper_w16 step needs 2 x 97 M noise values; a keyed integer hash of the element's index
runs as one vectorised element-wise fusion, about 20x faster. Each value is

  bits   = mix32(mix32(mix32(index + k0) ^ k1) + k0)
  normal = sqrt(2) * erf_inv(u(bits))

with mix32 Wellons' "lowbias32" (a bijection of u32 with near-ideal avalanche) and u
`jax.random.normal`'s own uniform of the bits (`normal_from_bits`). So for a fixed key (k0, k1) the bits of up to 2^32 indices are distinct words, and two keys
differ in every value after a full avalanche (the last round's k0 keeps the stream of
(k0 + d, k1) from being the stream of (k0, k1) shifted by d). `offset` starts the index
elsewhere, so a volume drawn block by block is the volume drawn whole. The stream is a statistical
generator, not a cryptographic one (like PyTorch's mt19937 CPU randn); it is drawn only
where the fused step's own draws are implementation-defined already, and by the sampler where
`diffusion.noise_rng` resolves to "hash" (docs/deviations.md). Because a value depends only on
its index, a draw in a transposed layout, `fold(hash_normal(key, shape))`, is computed in that
layout as one element-wise pass whose index is an affine map of the position
(`layout_strides`; `diffusion.ddim_sample(noise_rng="hash")`), with no transpose of the volume.

All functions are pure and jit / vmap friendly.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

_M1 = np.uint32(0x21F0AAAD)
_M2 = np.uint32(0x735A2D97)


def mix32(x: jax.Array) -> jax.Array:
  """Wellons' lowbias32 of u32 x (element-wise): a bijection of the 32-bit words."""
  x = jnp.asarray(x, jnp.uint32)
  x = x ^ (x >> 16)
  x = x * _M1
  x = x ^ (x >> 15)
  x = x * _M2
  return x ^ (x >> 15)


def _index(shape, offset, strides=None) -> jax.Array:
  """u32[shape]: offset + each element's row-major position (mod 2^32), or with `strides`
  offset + sum_d coordinate_d * strides[d] (mod 2^32)."""
  n = math.prod(shape)
  if n > 2 ** 32:
    raise ValueError(f"shape: expected at most 2**32 elements per key, got {tuple(shape)} ({n})")
  if strides is None:
    return jax.lax.iota(jnp.uint32, n).reshape(shape) + jnp.asarray(offset, jnp.uint32)
  if len(strides) != len(shape):
    raise ValueError(f"strides: expected one per axis of shape {tuple(shape)}, got {tuple(strides)}")
  index = jnp.asarray(offset, jnp.uint32)
  for d, s in enumerate(strides):
    if shape[d] > 1:
      index = index + jax.lax.broadcasted_iota(jnp.uint32, tuple(shape), d) * np.uint32(int(s) % 2 ** 32)
  return jnp.broadcast_to(index, tuple(shape))


def hash_bits(key: jax.Array, shape, offset=0, strides=None) -> jax.Array:
  """u32[shape] of `key` u32[2] at indices offset + row-major position:
  mix32(mix32(mix32(index + key[0]) ^ key[1]) + key[0]). `offset`: an int or a u32 scalar
  (traced is fine). `strides` (ints, one per axis): the index is offset + sum_d coordinate_d *
  strides[d] instead, e.g. a transposed view's (`layout_strides`)."""
  key = jnp.asarray(key)
  if key.shape != (2,) or key.dtype != jnp.uint32:
    raise ValueError(f"key: expected uint32[2], got {key.dtype}{list(key.shape)}")
  return mix32(mix32(mix32(_index(tuple(shape), offset, strides) + key[0]) ^ key[1]) + key[0])


MAX_LAYOUT_ELEMENTS = 1 << 27


def layout_strides(shape, fold) -> tuple[tuple[int, ...], tuple[int, ...]] | None:
  """(fold's output shape, strides) with fold(x)[q] = x.ravel()[sum_d q_d * strides[d]] at every
  position q, for a `fold` of arrays of `shape` that only moves elements (transposes and
  reshapes); None where no such strides exist. Then `hash_normal(key, folded shape,
  strides=strides)` is `fold(hash_normal(key, shape))` drawn in fold's layout, element-wise:
  XLA:CPU evaluates a transposed draw at strided positions (the tiny recipe's 32-pair sample
  1.13x slower, docs/benchmarks.md). Found by folding the index array once, at trace time,
  and checked on every element; None as well above `MAX_LAYOUT_ELEMENTS` (2^27, a 512 MB
  index array: the caller then folds the draw, the same values)."""
  shape = tuple(int(n) for n in shape)
  n = math.prod(shape)
  if n > MAX_LAYOUT_ELEMENTS:
    return None
  with jax.ensure_compile_time_eval():
    folded = np.asarray(fold(jnp.arange(n, dtype=jnp.uint32).reshape(shape)))
  if folded.dtype != np.uint32 or folded.size != n or folded.reshape(-1)[0] != 0:
    return None
  strides = tuple(int(folded[tuple(1 if e == d else 0 for e in range(folded.ndim))]) if folded.shape[d] > 1 else 0
                  for d in range(folded.ndim))
  with jax.ensure_compile_time_eval():  # the index the strided draw will hash, against the fold's
    rebuilt = np.asarray(_index(folded.shape, 0, strides))
  return (folded.shape, strides) if np.array_equal(rebuilt, folded) else None


def key_words(key: jax.Array) -> jax.Array:
  """u32[2]: the two key words `hash_bits` takes, drawn from a JAX PRNG key (a typed key of any
  implementation, or a raw u32[2] / u32[4] one) with `jax.random.bits`, so distinct keys, and
  the keys `jax.random.split` makes, give independent hash streams. Under vmap the words of
  each key are its words alone for threefry keys (the default), as with `jax.random.bits`."""
  return jax.random.bits(key, (2,), jnp.uint32)


def normal_from_bits(bits: jax.Array) -> jax.Array:
  """f32 N(0, 1) from u32 bits by `jax.random.normal`'s own transform (the top 23 bits as a
  uniform on [nextafter(-1, 0), 1), then sqrt(2) * erf_inv): given the bits `jax.random.bits`
  draws for a key, it returns `jax.random.normal` of that key exactly."""
  if bits.dtype != jnp.uint32:
    raise ValueError(f"bits: expected uint32, got {bits.dtype}")
  lo = np.nextafter(np.float32(-1.0), np.float32(0.0))
  one = np.array(1.0, np.float32).view(np.uint32)
  u = jax.lax.bitcast_convert_type((bits >> 9) | one, jnp.float32) - np.float32(1.0)
  u = jnp.maximum(lo, u * (np.float32(1.0) - lo) + lo)
  return np.float32(np.sqrt(2)) * jax.lax.erf_inv(u)


def hash_normal(key: jax.Array, shape, offset=0, strides=None) -> jax.Array:
  """f32[shape] i.i.d. N(0, 1) of `key` u32[2] (`hash_bits`, then `normal_from_bits`)."""
  return normal_from_bits(hash_bits(key, shape, offset, strides))
