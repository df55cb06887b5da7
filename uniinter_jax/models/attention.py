"""Multi-head dot-product attention over voxel tokens: fused, cuDNN, query-chunked or tiled.

All functions take q, k, v: [B, N, H, D] (batch, tokens, heads, head dim) and return
[B, N, H, D] in the dtype of q; softmax runs in float32 (inside `jax.nn.dot_product_attention`,
or in `flash_attention`'s own float32 tiles).
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp


def _check_qkv(q, k, v) -> None:
  if q.ndim != 4 or k.shape != q.shape[:1] + k.shape[1:2] + q.shape[2:] or v.shape != k.shape:
    raise ValueError(f"attention: expected q, k, v of shape [B, N, H, D] with k, v alike, got "
                     f"q {q.shape}, k {k.shape}, v {v.shape}")


def reference_attention(q: jax.Array, k: jax.Array, v: jax.Array) -> jax.Array:
  """Plain softmax(q k^T / sqrt(D)) v with an explicit [B, H, N, N] matrix (tests only).

  Args:
    q, k, v: [B, N, H, D].
  Returns:
    [B, N, H, D], dtype of q.
  """
  _check_qkv(q, k, v)
  scale = q.shape[-1] ** -0.5
  logits = jnp.einsum("bqhd,bkhd->bhqk", q.astype(jnp.float32), k.astype(jnp.float32)) * scale
  probs = jax.nn.softmax(logits, axis=-1)
  return jnp.einsum("bhqk,bkhd->bqhd", probs, v.astype(jnp.float32)).astype(q.dtype)


def chunked_attention(q: jax.Array, k: jax.Array, v: jax.Array, *, chunk_size: int) -> jax.Array:
  """Attention computed one block of `chunk_size` queries at a time (lax.map).

  Each block only forms a [B, H, chunk_size, N] logit matrix; the block body is rematerialised
  (`jax.checkpoint`), so neither the forward nor the backward pass ever holds the N x N matrix.
  N need not divide by chunk_size (queries are zero-padded and the padding dropped).

  Args:
    q, k, v: [B, N, H, D].
    chunk_size: queries per block, >= 1.
  Returns:
    [B, N, H, D], dtype of q.
  """
  _check_qkv(q, k, v)
  if chunk_size < 1:
    raise ValueError(f"chunked_attention: chunk_size must be >= 1, got {chunk_size}")
  b, n, h, d = q.shape
  if n <= chunk_size:
    return jax.nn.dot_product_attention(q, k, v, implementation="xla")
  num_chunks = -(-n // chunk_size)
  pad = num_chunks * chunk_size - n
  q_padded = jnp.pad(q, ((0, 0), (0, pad), (0, 0), (0, 0)))
  blocks = q_padded.reshape(b, num_chunks, chunk_size, h, d).swapaxes(0, 1)

  @jax.checkpoint
  def one_block(q_block):
    return jax.nn.dot_product_attention(q_block, k, v, implementation="xla")

  out = jax.lax.map(one_block, blocks)  # [num_chunks, B, chunk, H, D]
  return out.swapaxes(0, 1).reshape(b, num_chunks * chunk_size, h, d)[:, :n]


def flash_attention(q: jax.Array, k: jax.Array, v: jax.Array, *, query_block: int,
                    key_block: int) -> jax.Array:
  """Attention over [query_block, key_block] tiles with an online softmax and its own VJP.

  The forward pass runs, per block of queries, a scan over blocks of keys that keeps the
  running max, the running sum and the unnormalised output (the FlashAttention recurrence);
  it saves only the output and the per-query log-sum-exp. The backward pass recomputes each
  tile's probabilities from the log-sum-exp and accumulates dQ, dK and dV tile by tile
  (dS = P * (dP - rowsum(dO * O))). No N x N matrix, nor a [block, N] one, is ever held, and
  nothing is recomputed twice (the 'chunked' path's remat recomputes each block's forward,
  softmax included, then differentiates it). Computed in float32; N need not divide by either
  block (padded queries are dropped, padded keys masked with -inf).

  Args:
    q, k, v: [B, N, H, D].
    query_block, key_block: tile sizes, >= 1 (clipped to N).
  Returns:
    [B, N, H, D], dtype of q.
  """
  _check_qkv(q, k, v)
  for name, value in (("query_block", query_block), ("key_block", key_block)):
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
      raise ValueError(f"flash_attention: {name} must be a positive int, got {value!r}")
  n = q.shape[1]
  out = _flash(q.astype(jnp.float32), k.astype(jnp.float32), v.astype(jnp.float32),
               min(query_block, n), min(key_block, n))
  return out.astype(q.dtype)


def _tiles(x: jax.Array, block: int) -> jax.Array:
  """[B, N, H, D] -> [ceil(N / block), B, H, block, D], zero-padded."""
  b, n, h, d = x.shape
  num = -(-n // block)
  x = jnp.pad(x, ((0, 0), (0, num * block - n), (0, 0), (0, 0)))
  return x.reshape(b, num, block, h, d).transpose(1, 0, 3, 2, 4)


def _untile(x: jax.Array, n: int) -> jax.Array:
  """Inverse of `_tiles`: [num, B, H, block, D] -> [B, N, H, D]."""
  num, b, h, block, d = x.shape
  return x.transpose(1, 0, 3, 2, 4).reshape(b, num * block, h, d)[:, :n]


def _key_bias(n: int, key_block: int) -> jax.Array:
  """[num_key_blocks, 1, 1, 1, key_block]: 0 for real keys, -inf for the padding."""
  num = -(-n // key_block)
  valid = jnp.arange(num * key_block) < n
  return jnp.where(valid, 0.0, -jnp.inf).astype(jnp.float32).reshape(num, 1, 1, 1, key_block)


@functools.partial(jax.custom_vjp, nondiff_argnums=(3, 4))
def _flash(q, k, v, query_block, key_block):
  return _flash_fwd(q, k, v, query_block, key_block)[0]


def _flash_fwd(q, k, v, query_block, key_block):
  b, n, h, d = q.shape
  qt = _tiles(q * d ** -0.5, query_block)
  kt, vt, bias = _tiles(k, key_block), _tiles(v, key_block), _key_bias(n, key_block)

  def one_query_block(qi):
    def one_key_block(carry, xs):
      m, l, acc = carry
      kj, vj, bj = xs
      s = jnp.einsum("bhqd,bhkd->bhqk", qi, kj) + bj
      m_new = jnp.maximum(m, s.max(-1))
      p = jnp.exp(s - m_new[..., None])
      c = jnp.exp(m - m_new)
      return (m_new, l * c + p.sum(-1), acc * c[..., None] + jnp.einsum("bhqk,bhkd->bhqd", p, vj)), None

    init = (jnp.full(qi.shape[:-1], -jnp.inf, jnp.float32), jnp.zeros(qi.shape[:-1], jnp.float32),
            jnp.zeros(qi.shape, jnp.float32))
    (m, l, acc), _ = jax.lax.scan(one_key_block, init, (kt, vt, bias))
    return acc / l[..., None], m + jnp.log(l)

  o, lse = jax.lax.map(one_query_block, qt)  # [nq, B, H, qb, D], [nq, B, H, qb]
  out = _untile(o, n)
  return out, (q, k, v, out, lse)


def _flash_bwd(query_block, key_block, res, g):
  q, k, v, out, lse = res
  b, n, h, d = q.shape
  scale = d ** -0.5
  qt, gt = _tiles(q * scale, query_block), _tiles(g, query_block)
  kt, vt, bias = _tiles(k, key_block), _tiles(v, key_block), _key_bias(n, key_block)
  delta = _tiles(jnp.sum(g * out, -1, keepdims=True), query_block)[..., 0]  # rowsum(dO * O)

  def one_query_block(carry, xs):
    dk, dv = carry
    qi, gi, lse_i, delta_i = xs

    def one_key_block(dq, xs):
      kj, vj, bj = xs
      p = jnp.exp(jnp.einsum("bhqd,bhkd->bhqk", qi, kj) + bj - lse_i[..., None])
      ds = p * (jnp.einsum("bhqd,bhkd->bhqk", gi, vj) - delta_i[..., None])
      dq = dq + jnp.einsum("bhqk,bhkd->bhqd", ds, kj)
      return dq, (jnp.einsum("bhqk,bhqd->bhkd", ds, qi), jnp.einsum("bhqk,bhqd->bhkd", p, gi))

    dq, (dk_i, dv_i) = jax.lax.scan(one_key_block, jnp.zeros_like(qi), (kt, vt, bias))
    return (dk + dk_i, dv + dv_i), dq

  zeros = jnp.zeros(kt.shape, jnp.float32)
  (dk, dv), dq = jax.lax.scan(one_query_block, (zeros, zeros), (qt, gt, lse, delta))
  return _untile(dq, n) * scale, _untile(dk, n), _untile(dv, n)


_flash.defvjp(_flash_fwd, _flash_bwd)


def attention(q: jax.Array, k: jax.Array, v: jax.Array, *, impl: str = "auto",
              chunk_size: int = 1024, key_chunk_size: int = 1024) -> jax.Array:
  """Dispatch to the attention implementation named by `impl`.

  Args:
    q, k, v: [B, N, H, D].
    impl: 'auto' (`jax.nn.dot_product_attention(implementation=None)`: cuDNN flash attention
      where the backend and shapes allow, else XLA), 'xla', 'cudnn' (errors where
      unsupported), 'chunked' (`chunked_attention`) or 'flash' (`flash_attention`).
    chunk_size: query block length for 'chunked' and 'flash'.
    key_chunk_size: key block length for 'flash'.
  Returns:
    [B, N, H, D], dtype of q.
  """
  _check_qkv(q, k, v)
  if impl == "auto":
    return jax.nn.dot_product_attention(q, k, v, implementation=None)
  if impl in ("xla", "cudnn"):
    return jax.nn.dot_product_attention(q, k, v, implementation=impl)
  if impl == "chunked":
    return chunked_attention(q, k, v, chunk_size=chunk_size)
  if impl == "flash":
    return flash_attention(q, k, v, query_block=chunk_size, key_block=key_chunk_size)
  raise ValueError(f"attention: impl must be one of 'auto', 'xla', 'cudnn', 'chunked', 'flash', got {impl!r}")
