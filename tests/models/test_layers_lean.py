"""The memory-lean pieces of the matmul path: `group_norm_dot` (GroupNorm folded into the
next matrix product), the im2col conv whose backward rebuilds its columns slab by slab, and
the looped shift-sum. Each must equal the plain computation it replaces, values and
gradients."""
from __future__ import annotations

import re

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from uniinter_jax.models import blocks, layers
from uniinter_jax.models.layers import GroupNormAffine, conv3d_matmul, group_norm, group_norm_dot


def _norm(c, groups, seed=0, dtype=jnp.float32):
  k1, k2 = jax.random.split(jax.random.key(seed))
  return GroupNormAffine(1.0 + 0.2 * jax.random.normal(k1, (c,), dtype), 0.3 * jax.random.normal(k2, (c,), dtype),
                         groups, 1e-5)


def _flax_gn(x, norm):
  gn = nn.GroupNorm(num_groups=norm.num_groups, epsilon=norm.eps, use_fast_variance=False)
  return gn.apply({"params": {"scale": norm.scale, "bias": norm.bias}}, x)


def test_group_norm_matches_flax():
  x = 3.0 * jax.random.normal(jax.random.key(1), (2, 5, 4, 3, 12)) + 1.5
  norm = _norm(12, 4)
  np.testing.assert_allclose(group_norm(x, norm), _flax_gn(x, norm), atol=2e-6)


def test_group_norm_dot_matches_norm_then_product():
  x = 2.0 * jax.random.normal(jax.random.key(1), (2, 6, 5, 4, 16)) + 0.5
  w = jax.random.normal(jax.random.key(2), (16, 10))
  norm = _norm(16, 4)

  def ours(x, s, b, w):
    return group_norm_dot(x, GroupNormAffine(s, b, 4, 1e-5), w)

  def plain(x, s, b, w):
    return _flax_gn(x, GroupNormAffine(s, b, 4, 1e-5)) @ w

  y = ours(x, norm.scale, norm.bias, w)
  assert y.shape == (2, 6, 5, 4, 10) and y.dtype == jnp.float32
  np.testing.assert_allclose(y, plain(x, norm.scale, norm.bias, w), atol=2e-5)
  ct = jax.random.normal(jax.random.key(3), y.shape)
  got = jax.vjp(ours, x, norm.scale, norm.bias, w)[1](ct)
  want = jax.vjp(plain, x, norm.scale, norm.bias, w)[1](ct)
  for name, g, r in zip(("x", "scale", "bias", "w"), got, want):
    np.testing.assert_allclose(g, r, rtol=1e-4, atol=1e-4 * float(jnp.max(jnp.abs(r))), err_msg=name)


def test_group_norm_dot_gradients(x64):
  x = jax.random.normal(jax.random.key(1), (2, 3, 2, 3, 8), jnp.float64) * 2.0 + 0.7
  w = jax.random.normal(jax.random.key(2), (8, 5), jnp.float64)
  norm = _norm(8, 2, dtype=jnp.float64)
  check_grads(lambda x, s, b, w: group_norm_dot(x, GroupNormAffine(s, b, 2, 1e-5), w),
              (x, norm.scale, norm.bias, w), order=1, modes=("rev",))


def test_group_norm_dot_bfloat16_and_validation():
  x = jax.random.normal(jax.random.key(1), (1, 4, 4, 4, 8)).astype(jnp.bfloat16)
  w = jax.random.normal(jax.random.key(2), (8, 3)).astype(jnp.bfloat16)
  norm = _norm(8, 2)
  y = group_norm_dot(x, norm, w)
  assert y.dtype == jnp.bfloat16
  ref = group_norm(x, norm) @ w.astype(jnp.float32)
  np.testing.assert_allclose(y.astype(jnp.float32), ref, atol=0.05 * float(jnp.max(jnp.abs(ref))))
  with pytest.raises(ValueError, match="num_groups = 3"):
    group_norm_dot(x, GroupNormAffine(norm.scale, norm.bias, 3, 1e-5), w)
  with pytest.raises(ValueError, match="w \\[C, D\\]"):
    group_norm_dot(x, norm, w[:4])


@pytest.mark.parametrize("c_in,c_out", [(12, 4), (4, 12)])  # shift-sum (folded) and im2col forms
def test_conv3d_matmul_with_norm_equals_conv_of_normalised(c_in, c_out):
  x = 2.0 * jax.random.normal(jax.random.key(1), (2, 5, 6, 4, c_in)) - 1.0
  w = jax.random.normal(jax.random.key(2), (3, 3, 3, c_in, c_out))
  norm = _norm(c_in, 4)

  def ours(x, s, b, w):
    return jnp.sum(jnp.sin(conv3d_matmul(x, w, norm=GroupNormAffine(s, b, 4, 1e-5))))

  def ref(x, s, b, w):
    h = _flax_gn(x, GroupNormAffine(s, b, 4, 1e-5))
    return jnp.sum(jnp.sin(jax.lax.conv_general_dilated(h, w, (1,) * 3, ((1, 1),) * 3, precision="highest",
                                                        dimension_numbers=("NDHWC", "DHWIO", "NDHWC"))))

  args = (x, norm.scale, norm.bias, w)
  np.testing.assert_allclose(ours(*args), ref(*args), rtol=1e-4)
  for g, r in zip(jax.grad(ours, (0, 1, 2, 3))(*args), jax.grad(ref, (0, 1, 2, 3))(*args)):
    np.testing.assert_allclose(g, r, rtol=1e-3, atol=1e-4 * float(jnp.max(jnp.abs(r))))


@pytest.mark.parametrize("c_in,c_out,kernel,stride,shape", [(3, 5, 3, 1, (2, 6, 5, 4)), (4, 4, 3, 2, (1, 7, 6, 5)),
                                                            (2, 3, 5, 2, (1, 9, 6, 7))])
def test_im2col_weight_gradient_by_slabs(monkeypatch, c_in, c_out, kernel, stride, shape):
  """Force the slab-by-slab rebuild of the columns (2+ slabs) and compare with XLA's conv."""
  monkeypatch.setattr(layers, "_SMALL_COLUMNS_BYTES", 0)
  monkeypatch.setattr(layers, "_WEIGHT_GRAD_ROWS", 64)
  x = jax.random.normal(jax.random.key(0), shape + (c_in,))
  w = jax.random.normal(jax.random.key(1), (kernel,) * 3 + (c_in, c_out))
  p = kernel // 2
  ref = lambda a, b: jnp.sum(jnp.sin(jax.lax.conv_general_dilated(  # noqa: E731
      a, b, (stride,) * 3, ((p, p),) * 3, dimension_numbers=("NDHWC", "DHWIO", "NDHWC"), precision="highest")))
  ours = lambda a, b: jnp.sum(jnp.sin(conv3d_matmul(a, b, stride)))  # noqa: E731
  jaxpr = str(jax.make_jaxpr(jax.grad(ours, 1))(x, w))
  out = tuple((n + 2 * p - kernel) // stride + 1 for n in shape[1:])
  slab = re.compile(r"f32\[%d,(\d+),%d,%d,%d\]" % (shape[0], out[1], out[2], kernel ** 3 * c_in))
  assert any(int(n) < out[0] for n in slab.findall(jaxpr))  # the slab loop ran: columns of fewer planes
  for g, r in zip(jax.grad(ours, (0, 1))(x, w), jax.grad(ref, (0, 1))(x, w)):
    np.testing.assert_allclose(g, r, rtol=1e-4, atol=1e-4 * float(jnp.max(jnp.abs(r))))


def test_im2col_slab_gradients_check_grads(monkeypatch, x64):
  monkeypatch.setattr(layers, "_SMALL_COLUMNS_BYTES", 0)
  monkeypatch.setattr(layers, "_WEIGHT_GRAD_ROWS", 16)
  x = jax.random.normal(jax.random.key(0), (1, 4, 4, 4, 2), jnp.float64)
  w = jax.random.normal(jax.random.key(1), (3, 3, 3, 2, 3), jnp.float64)
  check_grads(lambda a, b: conv3d_matmul(a, b), (x, w), order=1, modes=("rev",))


def test_resblock_matmul_folds_the_norm_with_the_same_parameters():
  """ResBlock(conv_impl='matmul') applies each GroupNorm inside the following conv: same
  parameter tree as the XLA path, same outputs."""
  x = jax.random.normal(jax.random.key(0), (2, 6, 6, 6, 32))
  emb = jax.random.normal(jax.random.key(1), (2, 8))
  cond = jax.random.normal(jax.random.key(2), (2, 6, 6, 6, 4))
  ref_block = blocks.ResBlock(8, num_groups=8, conv_impl="xla")
  variables = ref_block.init(jax.random.key(3), x, emb, cond)
  fast = blocks.ResBlock(8, num_groups=8, conv_impl="matmul")
  fast_vars = fast.init(jax.random.key(3), x, emb, cond)
  assert (jax.tree_util.tree_structure(fast_vars) == jax.tree_util.tree_structure(variables))
  assert jax.tree_util.tree_map(jnp.shape, fast_vars) == jax.tree_util.tree_map(jnp.shape, variables)
  ref = ref_block.apply(variables, x, emb, cond)
  np.testing.assert_allclose(fast.apply(variables, x, emb, cond), ref, atol=1e-4 * float(jnp.max(jnp.abs(ref))))
  loss = lambda blk: (lambda v: jnp.sum(jnp.sin(blk.apply(v, x, emb, cond))))  # noqa: E731
  for g, r in zip(jax.tree_util.tree_leaves(jax.grad(loss(fast))(variables)),
                  jax.tree_util.tree_leaves(jax.grad(loss(ref_block))(variables))):
    np.testing.assert_allclose(g, r, rtol=1e-3, atol=1e-4 * float(jnp.max(jnp.abs(r))) + 1e-7)


@pytest.mark.parametrize("c_in,c_out,kernel,stride,shape", [(40, 4, 3, 1, (2, 6, 5, 4)), (40, 4, 3, 2, (2, 7, 6, 5)),
                                                            (40, 3, 5, 2, (1, 9, 8, 7)),
                                                            (60, 2, 3, 3, (1, 8, 7, 9))])
def test_looped_shift_sum_with_strides(c_in, c_out, kernel, stride, shape):
  """C_in > stride^3 C_out: the shift-sum form at strides 1 to 3 (its slices with the stride), fused
  when undifferentiated and looped under differentiation."""
  x = jax.random.normal(jax.random.key(0), shape + (c_in,))
  w = jax.random.normal(jax.random.key(1), (kernel,) * 3 + (c_in, c_out))
  p = kernel // 2
  ref = lambda a, b: jax.lax.conv_general_dilated(  # noqa: E731
      a, b, (stride,) * 3, ((p, p),) * 3, dimension_numbers=("NDHWC", "DHWIO", "NDHWC"), precision="highest")
  ours = lambda a, b: conv3d_matmul(a, b, stride)  # noqa: E731
  product = "f32[" + ",".join(str(d) for d in shape + (kernel ** 3 * c_out,)) + "]"
  assert product in str(jax.make_jaxpr(ours)(x, w))  # the shift-sum form ran: x @ [C_in, k^3 C_out]
  want = ref(x, w)
  got = ours(x, w)
  np.testing.assert_allclose(got, want, atol=1e-5 * float(jnp.max(jnp.abs(want))))
  # undifferentiated, the taps are summed in one fusion (no loop); under differentiation in a
  # loop: the same sum in the same order, so the same values to the bit
  assert "stablehlo.while" not in jax.jit(ours).lower(x, w).as_text()
  primal, pullback = jax.vjp(ours, x, w)
  np.testing.assert_array_equal(primal, got)
  ct = jax.random.normal(jax.random.key(2), want.shape)
  for g, r in zip(pullback(ct), jax.vjp(ref, x, w)[1](ct)):
    np.testing.assert_allclose(g, r, rtol=1e-4, atol=1e-5 * float(jnp.max(jnp.abs(r))))


def _window_ops(c_in, c_out, kernel, stride):
  """Slice / pad / concatenate ops in the lowered forward + backward program of one conv."""
  x = jnp.zeros((1, 9, 8, 7, c_in))
  w = jnp.zeros((kernel,) * 3 + (c_in, c_out))
  text = jax.jit(jax.grad(lambda a, b: jnp.sum(jnp.sin(conv3d_matmul(a, b, stride))), (0, 1))).lower(x, w).as_text()
  return {op: len(re.findall(r"stablehlo\.%s\b" % op, text)) for op in ("slice", "pad", "dynamic_slice", "concatenate")}


@pytest.mark.parametrize("slabs", [False, True])
@pytest.mark.parametrize("c_in,c_out,stride", [(3, 5, 1), (3, 5, 2), (40, 3, 1), (40, 3, 2)])  # im2col, shift-sum
def test_conv_program_size_does_not_grow_with_the_kernel(monkeypatch, slabs, c_in, c_out, stride):
  """The k^3 taps are a loop (one dynamic slice per tap), forward and backward: a 5^3 conv
  lowers to the same ops as a 3^3 one, far fewer than its 125 taps. One op per tap (what
  XLA:CPU compiles one kernel each for) made the paper_w16 step's compile 60-70 s."""
  if slabs:
    monkeypatch.setattr(layers, "_SMALL_COLUMNS_BYTES", 0)
    monkeypatch.setattr(layers, "_WEIGHT_GRAD_ROWS", 64)
  small, large = _window_ops(c_in, c_out, 3, stride), _window_ops(c_in, c_out, 5, stride)
  assert small == large
  assert 0 < sum(large.values()) < 27
