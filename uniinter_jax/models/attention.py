"""Multi-head dot-product attention over voxel tokens: fused, cuDNN or query-chunked.

All functions take q, k, v: [B, N, H, D] (batch, tokens, heads, head dim) and return
[B, N, H, D] in the dtype of q; softmax runs in float32 inside `jax.nn.dot_product_attention`.
"""
from __future__ import annotations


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


def attention(q: jax.Array, k: jax.Array, v: jax.Array, *, impl: str = "auto",
              chunk_size: int = 1024) -> jax.Array:
  """Dispatch to the attention implementation named by `impl`.

  Args:
    q, k, v: [B, N, H, D].
    impl: 'auto' (`jax.nn.dot_product_attention(implementation=None)`: cuDNN flash attention
      where the backend and shapes allow, else XLA), 'xla', 'cudnn' (errors where
      unsupported) or 'chunked' (`chunked_attention`).
    chunk_size: query block length for 'chunked'.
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
  raise ValueError(f"attention: impl must be one of 'auto', 'xla', 'cudnn', 'chunked', got {impl!r}")
