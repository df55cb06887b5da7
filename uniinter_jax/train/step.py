"""The pure training step: `train_step(state, batch, *, axis_name=None) -> (state, metrics)`.

Inside the step (all on device): padded points -> UIV (`pipeline.model_inputs`) ->
Gaussian heatmap targets -> diffusion noising at t ~ U{1, N-1} -> Denoiser (x0 prediction)
-> soft-argmax decode -> `losses.total` -> grads -> optax -> EMA.

With `setup.loss.fused` (heatmap representation), the target enters the noising only as the
broadcast product of its three 1-D factors and the loss reads the denoiser's channels-last
logits through `losses.fused_heatmap_terms`: same loss to float rounding, but neither the
target nor the softmax volumes are ever stored (docs/benchmarks.md, "Full training step").

Sharding invariance: every random draw of sample b comes from
fold_in(fold_in(state.rng, state.step), sample_id[b]) where sample_id is the loader's
global draw index (`batch['draw']`, or the sample's global position), and the loss is the
mean over samples of per-sample losses. So a global batch gives the same loss and
update whether it runs as one jit program, sharded over devices, or split under
`jax.pmap` / `shard_map` with `axis_name` (gradients and metrics are `pmean`-ed).
"""
from __future__ import annotations

import contextlib
import math
from typing import Callable

import jax
import jax.numpy as jnp
import optax

from uniinter_jax import diffusion, heatmap, losses
from uniinter_jax import noise as noise_lib
from uniinter_jax.data import pipeline
from uniinter_jax.models import Denoiser
from uniinter_jax.run import setup as setup_lib
from uniinter_jax.run.setup import Setup
from uniinter_jax.run.state import TrainState

# Host arrays the step reads (strings never go to the device).
DEVICE_KEYS = tuple(pipeline.ARRAY_KEYS) + ("text_features", "draw")


def sample_ids(batch: dict, axis_name) -> jax.Array:
  """int32[B] global sample ids (the loader's draw index, or the global position)."""
  if "draw" in batch:
    return jnp.asarray(batch["draw"]).astype(jnp.int32)
  b = batch["joints"].shape[0]
  offset = 0 if axis_name is None else jax.lax.axis_index(axis_name) * b
  return (offset + jnp.arange(b)).astype(jnp.int32)


def scalar_draws(key, ids, num_steps: int, noise_shape, rbg_noise: bool):
  """Per-sample (t, noise or RngBitGenerator key data u32[B, 4], u_uiv, u_text).

  rbg_noise: instead of threefry noise of `noise_shape`, return key data for XLA's
  RngBitGenerator (`noise_block`), whose noise XLA's CPU backend draws without
  materialising threefry's counters and rounds (several u32 arrays of the noise's size); one
  unbatched draw per sample (a batched RngBitGenerator would mix the samples), so the noise
  is still a function of the sample id only. t ~ U{1, N - 1} (`diffusion.draw_timesteps`).
  """
  def one(i):
    k = jax.random.fold_in(key, i)
    kt, kn, ku, kx = jax.random.split(k, 4)
    t = diffusion.draw_timesteps(kt, (), num_steps)
    noise = jax.random.bits(kn, (4,), jnp.uint32) if rbg_noise else jax.random.normal(kn, noise_shape, jnp.float32)
    return t, noise, jax.random.uniform(ku, ()), jax.random.uniform(kx, ())
  return jax.vmap(one)(ids)


def per_sample_draws(key, ids, x0_shape, num_steps: int):
  """Per-sample (t int32[B], threefry noise f32[B, *x0_shape], u_uiv f32[B], u_text f32[B]) of
  the dense path; each a function of the sample id only. (The fused path draws its noise from
  RngBitGenerator or the counter hash, block by block: `fused_x_t`.)"""
  return scalar_draws(key, ids, num_steps, x0_shape, False)


def num_blocks(n: int, max_block: int = 12) -> int:
  """The fewest equal blocks of at most `max_block` planes that n planes split into."""
  return min(d for d in range(1, n + 1) if n % d == 0 and n // d <= max_block)


def noise_block(key_data, j, blocks: int, shape, rng: str = "rbg") -> jax.Array:
  """Block j (of `blocks` along axis 0) of a sample's noise of `shape` from its key data
  u32[4]. rng "rbg": RngBitGenerator, a key per block; "hash": `noise.hash_normal` of the
  first two words at the block's offset, so the blocks are the volume drawn whole."""
  block = (shape[0] // blocks,) + tuple(shape[1:])
  if rng == "hash":
    return noise_lib.hash_normal(key_data[:2], block, offset=j * math.prod(block))
  if rng != "rbg":
    raise ValueError(f"rng: expected 'rbg' or 'hash', got {rng!r}")
  key = jax.random.fold_in(jax.random.wrap_key_data(key_data, impl="rbg"), j)
  return jax.random.normal(key, block, jnp.float32)


def fused_x_t(schedule, factors, t, key_data, target_scale: float, rng: str = "rbg") -> jax.Array:
  """x_t f32[B, X, Y, Z, T*K] of the fused path, from the target's factors and the noise keys
  (`rng`: the noise generator, `noise_block`).

  Built block by block along X in a lax.map per sample: x0 (a broadcast of the factors) and
  the noise (`noise_block`) of a block exist only inside the loop body, and the loop's
  output, x_t, is stored once. Left to itself, XLA's CPU backend fuses the noise's erf_inv
  and x0 into every consumer of x_t (in two layouts) and keeps the random bits and two
  erf_inv intermediates, each x_t's size, alive through the backward pass.
  """
  fx, fy, fz = factors
  b, n = fx.shape[0], fx.shape[-1]
  blocks = num_blocks(n)
  shape = (n, fy.shape[-1], fz.shape[-1], fx.shape[1] * fx.shape[2])

  def sample(i):
    fxi = fx[i:i + 1].reshape(fx.shape[1:3] + (blocks, n // blocks))

    def block(j):
      x0 = diffusion.heatmap_to_diffusion(
          heatmap.outer3_folded(jnp.take(fxi, j, axis=2)[None], fy[i:i + 1], fz[i:i + 1]), target_scale)
      return diffusion.q_sample(schedule, x0, t[i:i + 1], noise_block(key_data[i], j, blocks, shape, rng)[None])[0]

    return jax.lax.map(block, jnp.arange(blocks)).reshape(shape)

  return jnp.stack([sample(i) for i in range(b)])


def _conditions(setup: Setup, uiv, text, u_uiv, u_text):
  """The UIV and text features after condition dropout (classifier-free guidance)."""
  if setup.p_drop_uiv > 0 or setup.p_drop_text > 0:
    uiv, text = diffusion.mask_conditions(uiv, text, u_uiv >= setup.p_drop_uiv, u_text >= setup.p_drop_text)
  return uiv, text


def _dropout_rngs(setup: Setup, key, train: bool):
  return {"dropout": jax.random.fold_in(key, -1)} if (train and setup.model.dropout > 0) else None


def _mean_loss(sample_loss, terms, pred_joints, joints, mask):
  """(the batch's loss, its metrics) from per-sample losses and terms."""
  metrics = {f"loss_{k}": jnp.mean(v) for k, v in terms.items()}
  metrics["valid_fraction"] = jnp.mean(mask.astype(jnp.float32))
  metrics["mpjpe"] = jnp.mean(jnp.linalg.norm(pred_joints - joints, axis=-1))
  return jnp.mean(sample_loss), metrics


_MIXTURE_AS_LOGITS = False


@contextlib.contextmanager
def mixture_as_logits():
  """A context in which the fused heatmap loss scores the jointwise skip's 'mixture' blend
  through the blend's logits (two log-softmaxes and a logaddexp, then
  `losses.fused_heatmap_terms`' own softmax) instead of from its parts
  (`losses.fused_mixture_terms`): the reference that `experiments.benchmark train
  --reference=mixture-logits` times. The same loss and gradients to float rounding. It applies
  to what is traced inside it; a program traced before keeps its form."""
  global _MIXTURE_AS_LOGITS
  previous, _MIXTURE_AS_LOGITS = _MIXTURE_AS_LOGITS, True
  try:
    yield
  finally:
    _MIXTURE_AS_LOGITS = previous


def fused_heatmap_loss(params, setup: Setup, inputs: dict, text, key, ids, *, train: bool = True):
  """The heatmap loss without dense volumes (`LossConfig.fused`): x_t is formed block by block
  in the denoiser's folded layout [B, X, Y, Z, T*K] from the target's 1-D factors and
  RngBitGenerator or counter-hash noise (`fused_x_t`, `setup.noise_rng`; other draws than
  the dense path's, the same distribution), and the terms read the channels-last logits
  (`losses.fused_heatmap_terms`), or with the jointwise skip's 'mixture' blend the blend's
  parts (`losses.fused_mixture_terms`: the mixture is never formed as logits)."""
  grid, joints, mask = setup.grid, inputs["joints"], inputs["mask"]
  factors = heatmap.gaussian_factors(joints, grid, setup.sigma, eps=setup.heatmap_eps)
  t, key_data, u_uiv, u_text = scalar_draws(key, ids, setup.schedule.num_steps, None, True)
  x_t = fused_x_t(setup.schedule, factors, t, key_data, setup.target_scale, setup.noise_rng)
  uiv, text = _conditions(setup, inputs["uiv"], text, u_uiv, u_text)
  mixture = (setup.model.input_skip == "jointwise" and setup.model.input_skip_blend == "mixture"
             and not _MIXTURE_AS_LOGITS)
  out = Denoiser(setup.model).apply(params, x_t, t, uiv, text, train=train, rngs=_dropout_rngs(setup, key, train),
                                    return_logits=True, channels_last=True, mixture_parts=mixture)
  if mixture:
    rec, pred_joints = losses.fused_mixture_terms(*out, factors, grid, mask=mask, variant=setup.loss.variant,
                                                  rec_norm=setup.loss.rec_norm)
  else:
    rec, pred_joints = losses.fused_heatmap_terms(out, factors, grid, mask=mask, variant=setup.loss.variant,
                                                  channels_last=True, rec_norm=setup.loss.rec_norm)
  sample_loss, terms = jax.vmap(
      lambda pj, tj, m, r: losses.total(pj, tj, grid, mask=m, config=setup.loss, rec=r))(
          pred_joints, joints, mask, rec)
  return _mean_loss(sample_loss, terms, pred_joints, joints, mask)


def heatmap_loss(params, setup: Setup, inputs: dict, text, key, ids, *, train: bool = True):
  """The heatmap loss on dense volumes (the reference path): the target heatmap, threefry
  noise in the [B, T, K, X, Y, Z] layout, the softmax and its expectation decode."""
  grid, joints, mask = setup.grid, inputs["joints"], inputs["mask"]
  target_hm = heatmap.gaussian_heatmap(joints, grid, setup.sigma, eps=setup.heatmap_eps)
  x0 = diffusion.heatmap_to_diffusion(target_hm, setup.target_scale)
  t, noise, u_uiv, u_text = per_sample_draws(key, ids, x0.shape[1:], setup.schedule.num_steps)
  x_t = diffusion.q_sample(setup.schedule, x0, t, noise)
  uiv, text = _conditions(setup, inputs["uiv"], text, u_uiv, u_text)
  pred_hm = Denoiser(setup.model).apply(params, x_t, t, uiv, text, train=train,
                                        rngs=_dropout_rngs(setup, key, train))  # softmax per (t, k)
  pred_joints = heatmap.decode(pred_hm, grid)
  sample_loss, terms = jax.vmap(
      lambda pj, tj, m, ph, th: losses.total(pj, tj, grid, pred_heatmap=ph, target_heatmap=th, mask=m,
                                             config=setup.loss))(pred_joints, joints, mask, pred_hm, target_hm)
  return _mean_loss(sample_loss, terms, pred_joints, joints, mask)


def regression_loss(params, setup: Setup, inputs: dict, text, key, ids, *, train: bool = True):
  """The "w/o space dist." ablation: x0 = the joints' normalised voxel coordinates."""
  grid, joints, mask = setup.grid, inputs["joints"], inputs["mask"]
  x0 = diffusion.normalize_voxel_coords(grid.world_to_voxel(joints), grid.shape)
  t, noise, u_uiv, u_text = per_sample_draws(key, ids, x0.shape[1:], setup.schedule.num_steps)
  x_t = diffusion.q_sample(setup.schedule, x0, t, noise)
  uiv, text = _conditions(setup, inputs["uiv"], text, u_uiv, u_text)
  out = Denoiser(setup.model).apply(params, x_t, t, uiv, text, train=train, rngs=_dropout_rngs(setup, key, train))
  pred_joints = grid.voxel_to_world(diffusion.denormalize_voxel_coords(out, grid.shape))
  sample_loss, terms = jax.vmap(lambda pj, tj, m: losses.total(pj, tj, grid, mask=m, config=setup.loss))(
      pred_joints, joints, mask)
  return _mean_loss(sample_loss, terms, pred_joints, joints, mask)


def loss_fn(params, setup: Setup, batch: dict, key: jax.Array, ids: jax.Array, *, train: bool = True):
  """Loss and metrics of one (local) batch: `fused_heatmap_loss`, `heatmap_loss` or
  `regression_loss`, by the model's representation and `setup.loss.fused`.

  batch: ARRAY_KEYS arrays with a leading batch axis B plus text_features f32[B, D].
  Returns (loss scalar = mean of per-sample losses, {loss terms: scalars}).
  """
  inputs = pipeline.model_inputs(setup.grid, batch)
  text = jnp.asarray(batch["text_features"], jnp.float32)
  rep = setup.model.representation
  if rep == "heatmap":
    fn = fused_heatmap_loss if setup.loss.fused else heatmap_loss
  elif rep == "regression":
    fn = regression_loss
  else:
    raise NotImplementedError(f"model.representation={rep!r}")
  return fn(params, setup, inputs, text, key, ids, train=train)


def loss_and_grads(params, setup: Setup, batch: dict, key, ids, num_microbatches: int):
  """((loss, metrics), grads) of `loss_fn`, over `num_microbatches` equal slices in a lax.scan.

  Every per-sample draw depends only on the sample id, and the loss is a mean of per-sample
  losses, so the result equals the whole-batch value (to float rounding), with the
  activations of one slice alive at a time.
  """
  grad_fn = jax.value_and_grad(loss_fn, has_aux=True)
  if num_microbatches == 1:
    return grad_fn(params, setup, batch, key, ids)
  b = ids.shape[0]
  if num_microbatches < 1 or b % num_microbatches:
    raise ValueError(f"num_microbatches: expected a divisor of the batch size {b}, got {num_microbatches}")
  split = lambda x: jnp.reshape(x, (num_microbatches, b // num_microbatches) + jnp.shape(x)[1:])  # noqa: E731
  arrays = {k: split(jnp.asarray(v)) for k, v in batch.items() if k in DEVICE_KEYS}

  def body(acc, xs):
    mb, mb_ids = xs
    out = grad_fn(params, setup, mb, key, mb_ids)
    return jax.tree_util.tree_map(jnp.add, acc, out), None

  shapes = jax.eval_shape(lambda p, mb, i: grad_fn(p, setup, mb, key, i), params,
                          {k: v[0] for k, v in arrays.items()}, ids[:b // num_microbatches])
  zeros = jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)
  total, _ = jax.lax.scan(body, zeros, (arrays, split(ids)))
  return jax.tree_util.tree_map(lambda x: x / num_microbatches, total)


def train_step(setup: Setup, state: TrainState, batch: dict, *, axis_name=None, num_microbatches: int = 1):
  """One update. Pure; with `axis_name`, gradients and metrics are averaged over that axis
  (run under jax.pmap / shard_map); without it, `batch` is the global batch (jax.jit).
  num_microbatches > 1 computes the gradient slice by slice (`loss_and_grads`): same update, less
  memory (the local batch must divide by it).

  Returns (new_state, metrics): metrics are scalars (loss, loss_<term>, grad_norm, lr,
  mpjpe, valid_fraction, finite). A non-finite loss leaves the state unchanged (finite = 0)
  so the caller can stop with the last good state.
  """
  key = jax.random.fold_in(state.rng, state.step)
  ids = sample_ids(batch, axis_name)
  (loss, metrics), grads = loss_and_grads(state.params, setup, batch, key, ids, num_microbatches)
  metrics["loss"] = loss
  if axis_name is not None:
    grads = jax.lax.pmean(grads, axis_name)
    metrics = jax.lax.pmean(metrics, axis_name)
  metrics["grad_norm"] = optax.global_norm(grads)
  metrics["lr"] = jnp.asarray(setup.lr(state.step), jnp.float32)
  updates, opt_state = setup.tx.update(grads, state.opt_state, state.params)
  params = optax.apply_updates(state.params, updates)
  d = setup_lib.ema_decay_at(state.step, setup.ema_decay, setup.ema_gamma)
  ema = jax.tree_util.tree_map(lambda e, p: d * e + (1.0 - d) * p, state.ema_params, params)
  new = state.replace(params=params, opt_state=opt_state, ema_params=ema, step=state.step + 1)
  finite = jnp.isfinite(metrics["loss"]) & jnp.isfinite(metrics["grad_norm"])
  new = jax.tree_util.tree_map(lambda n, o: jnp.where(finite, n, o), new, state)
  metrics["finite"] = finite.astype(jnp.float32)
  return new, metrics


def term_gradient_norms(setup: Setup, params, batch: dict, key: jax.Array) -> dict:
  """Each weighted loss term's own gradient norm and its share of their sum, for one batch.

  {"grad_norm_<term>": ||d(w_term L_term)/d params||, "grad_share_<term>": that norm over the
  sum of the terms' norms}, with the draws of `train_step` at `key`. One forward pass and a
  backward pass per term (the diagnostic the loop logs at a run's first and last step).
  """
  ids = sample_ids(batch, None)
  w = setup.loss
  weights = {"rec": w.rec_weight, "pos": w.pos_weight, "vel": w.vel_weight, "sk": w.sk_weight, "ori": w.ori_weight}
  names = [k for k in weights if not (k == "rec" and setup.model.representation != "heatmap")]

  def terms(p):
    _, metrics = loss_fn(p, setup, batch, key, ids)
    return jnp.stack([weights[k] * metrics[f"loss_{k}"] for k in names])

  _, vjp = jax.vjp(terms, params)
  norms = [optax.global_norm(vjp(jax.nn.one_hot(i, len(names)))[0]) for i in range(len(names))]
  total = jnp.maximum(sum(norms), 1e-30)
  out = {f"grad_norm_{k}": n for k, n in zip(names, norms)}
  out.update({f"grad_share_{k}": n / total for k, n in zip(names, norms)})
  return out


def make_train_step(setup: Setup, *, num_microbatches: int = 1) -> Callable:
  """`train_step(state, batch, *, axis_name=None)` with `setup` (and `num_microbatches`) bound
  (not yet jitted)."""
  def step(state, batch, *, axis_name=None):
    return train_step(setup, state, batch, axis_name=axis_name, num_microbatches=num_microbatches)
  return step
