"""Gaussian diffusion for Uni-Inter: schedules, forward process, x0 objective, DDIM, guidance.

Pure functions; all randomness comes from explicit PRNG keys (same key, same result).

Conventions (as the official `models/diffusion.py`):
  * N training steps (default 1000), t in {0, ..., N - 1}; alpha_bar[t] = prod_{s <= t} (1 - beta_s),
    so even t = 0 carries a little noise (alpha_bar[0] = 1 - beta_0).
  * Training draws t ~ U{1, ..., N - 1} and the network predicts x0 directly.
  * DDIM with S steps visits t = 1 + i * (N // S), i = S - 1, ..., 0 (official S = 100:
    991, 981, ..., 11, 1); the step from t = 1 goes to t_prev = 0 and the sampler returns
    the last x0 prediction (the one made at t = 1).

Diffusion space and the target scale (heatmap representation):
  the forward process runs on x0 = scale * heatmap, heatmap summing to 1 over the voxels of
  each (t, k). The official code uses scale = 1 (its peak, ~0.0024, is drowned by the noise
  within a few dozen steps: docs/deviations.md, "Diffusion space"). The
  denoiser's softmax output p (sums to 1) becomes the x0 prediction `scale * p`
  (`heatmap_to_diffusion`), and a sample x0 goes back with `diffusion_to_heatmap`.
  For the regression representation x0 is joint coordinates; `normalize_voxel_coords`
  maps voxel indices to [-1, 1] (the recommended diffusion units).

Shapes: x0, x_t, noise: f32[B, ...] (any trailing shape, e.g. [B, T, K, X, Y, Z] or
[B, T, K, 3]); t: int32[B]; per-step coefficients broadcast over the trailing axes.
"""
from __future__ import annotations

import contextlib
import functools
import math
from typing import Callable

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from uniinter_jax import noise as noise_lib

DenoiseFn = Callable[[jax.Array, jax.Array, jax.Array], jax.Array]
"""denoise_fn(x_t f32[B, ...], t int32[B], keep bool[B]) -> x0_hat f32[B, ...] (diffusion space).
`keep[b] = False` asks for the prediction with sample b's conditions dropped (classifier-free
guidance's unconditional branch)."""


# ============================================================================ schedules
@flax.struct.dataclass
class Schedule:
  """A discrete noise schedule (a pytree: pass it to jit as an argument).

  Attributes:
    betas: f32[N], beta_t.
    alphas_cumprod: f32[N], alpha_bar_t = prod_{s <= t} (1 - beta_s).
  """
  betas: jax.Array
  alphas_cumprod: jax.Array

  @property
  def num_steps(self) -> int:
    """N, the number of training steps."""
    return int(self.betas.shape[0])


def cosine_alpha_bar(u, s: float = 0.008):
  """Closed form of the cosine schedule (Nichol & Dhariwal 2021), normalised to 1 at u = 0.

  Args:
    u: float or f64[...] in [0, 1], time as a fraction of N.
    s: offset (official 0.008).
  Returns:
    cos^2(((u + s) / (1 + s)) * pi / 2) / cos^2((s / (1 + s)) * pi / 2), same shape as u.
  """
  f = lambda v: np.cos((np.asarray(v, np.float64) + s) / (1 + s) * math.pi / 2) ** 2
  return f(u) / f(0.0)


def cosine_betas(num_steps: int = 1000, s: float = 0.008, max_beta: float = 0.999) -> np.ndarray:
  """Official cosine betas: beta_i = 1 - abar((i+1)/N) / abar(i/N), clipped to [0, max_beta].

  Returns:
    f64[N] (numpy; a schedule is a constant of the model).
  """
  _check_num_steps(num_steps)
  abar = cosine_alpha_bar(np.arange(num_steps + 1, dtype=np.float64) / num_steps, s)
  return np.clip(1.0 - abar[1:] / abar[:-1], 0.0, max_beta)


def linear_betas(num_steps: int = 1000, beta_start: float = 1e-4, beta_end: float = 0.02) -> np.ndarray:
  """Official linear betas: linspace(beta_start * 1000 / N, beta_end * 1000 / N, N). f64[N]."""
  _check_num_steps(num_steps)
  scale = 1000.0 / num_steps
  return np.linspace(beta_start * scale, beta_end * scale, num_steps, dtype=np.float64)


def make_schedule(kind: str = "cosine", num_steps: int = 1000, **kwargs) -> Schedule:
  """Build a Schedule.

  Args:
    kind: 'cosine' (official; kwargs s=0.008, max_beta=0.999) or 'linear'
      (kwargs beta_start=1e-4, beta_end=0.02).
    num_steps: N >= 2.
  Returns:
    Schedule with float32 arrays (alpha_bar accumulated in float64 first).
  """
  betas = schedule_betas(kind, num_steps, **kwargs)
  alphas_cumprod = np.cumprod(1.0 - betas)
  return Schedule(betas=jnp.asarray(betas, jnp.float32),
                  alphas_cumprod=jnp.asarray(alphas_cumprod, jnp.float32))


def schedule_betas(kind: str = "cosine", num_steps: int = 1000, **kwargs) -> np.ndarray:
  """The betas of `make_schedule(kind, num_steps, **kwargs)` as a float64 numpy array (usable
  while tracing, e.g. for constants a module derives from the schedule)."""
  if kind == "cosine":
    return np.asarray(cosine_betas(num_steps, **kwargs), np.float64)
  if kind == "linear":
    return np.asarray(linear_betas(num_steps, **kwargs), np.float64)
  raise ValueError(f"make_schedule: kind must be 'cosine' or 'linear', got {kind!r}")


def _check_num_steps(num_steps: int) -> None:
  if int(num_steps) != num_steps or num_steps < 2:
    raise ValueError(f"num_steps: expected an int >= 2, got {num_steps!r}")


def _per_sample(coef: jax.Array, x: jax.Array) -> jax.Array:
  """f32[B] -> f32[B, 1, ..., 1] broadcastable against x: f32[B, ...]."""
  return coef.reshape(coef.shape + (1,) * (x.ndim - coef.ndim))


def _check_t(t, x, fn: str) -> None:
  if t.ndim != 1 or t.shape[0] != x.shape[0]:
    raise ValueError(f"{fn}: t must have shape ({x.shape[0]},) to match x's batch, got {t.shape}")


# ============================================================================ forward process
def q_sample(schedule: Schedule, x0: jax.Array, t: jax.Array, noise: jax.Array) -> jax.Array:
  """x_t = sqrt(alpha_bar_t) x0 + sqrt(1 - alpha_bar_t) noise.

  Args:
    x0: f32[B, ...] clean data (diffusion space).
    t: int[B] steps in [0, N).
    noise: f32[B, ...] standard normal, same shape as x0.
  Returns:
    f32[B, ...].
  """
  if noise.shape != x0.shape:
    raise ValueError(f"q_sample: noise must have x0's shape {x0.shape}, got {noise.shape}")
  _check_t(t, x0, "q_sample")
  abar = _per_sample(schedule.alphas_cumprod[t], x0)
  return jnp.sqrt(abar) * x0 + jnp.sqrt(1.0 - abar) * noise


@functools.partial(jax.jit, static_argnames=("noise_rng",))
def q_sample_from_key(schedule: Schedule, x0: jax.Array, t: jax.Array, key: jax.Array,
                      noise_rng: str = "jax") -> jax.Array:
  """`q_sample(schedule, x0, t, noise)` as one jitted program (compiled once per shape and
  noise_rng): the probes' x_t, drawn and noised without a dispatch per op.

  Args:
    x0: f32[B, ...]; t: int[B] steps in [0, N); key: PRNG key.
    noise_rng: "jax" (default): noise = `jax.random.normal(key, x0.shape)`, the eager
      expression's values to float rounding; "hash": `noise.hash_normal` of the key's words, the
      sampler's generator where a run's `noise_rng` resolves to "hash" (on CPU several times
      faster than threefry's draw: docs/benchmarks.md, "Fixed costs of evaluate and the probe").
  Returns:
    f32[B, ...].
  """
  if noise_rng == "jax":
    eps = jax.random.normal(key, x0.shape, x0.dtype)
  elif noise_rng == "hash":
    eps = noise_lib.hash_normal(noise_lib.key_words(key), x0.shape).astype(x0.dtype)
  else:
    raise ValueError(f"noise_rng: expected 'jax' or 'hash', got {noise_rng!r}")
  return q_sample(schedule, x0, t, eps)


def predict_noise(schedule: Schedule, x_t: jax.Array, t: jax.Array, x0_hat: jax.Array) -> jax.Array:
  """The noise implied by an x0 prediction: (x_t - sqrt(abar_t) x0_hat) / sqrt(1 - abar_t)."""
  _check_t(t, x_t, "predict_noise")
  abar = _per_sample(schedule.alphas_cumprod[t], x_t)
  return (x_t - jnp.sqrt(abar) * x0_hat) / jnp.sqrt(1.0 - abar)


def draw_timesteps(key: jax.Array, shape: tuple[int, ...], num_steps: int) -> jax.Array:
  """Training timesteps of any `shape` (int32): t ~ U{1, ..., N - 1} (official)."""
  _check_num_steps(num_steps)
  return jax.random.randint(key, shape, 1, num_steps, dtype=jnp.int32)


def sample_timesteps(key: jax.Array, batch_size: int, num_steps: int) -> jax.Array:
  """Training timesteps int32[batch_size]: t ~ U{1, ..., num_steps - 1} (official)."""
  return draw_timesteps(key, (batch_size,), num_steps)


def training_inputs(key: jax.Array, schedule: Schedule, x0: jax.Array):
  """Draw (t, noise) and noise x0 for one training step.

  Args:
    key: PRNG key.
    x0: f32[B, ...] clean targets in diffusion space.
  Returns:
    (t int32[B] in [1, N), noise f32[B, ...], x_t f32[B, ...]).
  """
  key_t, key_noise = jax.random.split(key)
  t = sample_timesteps(key_t, x0.shape[0], schedule.num_steps)
  noise = jax.random.normal(key_noise, x0.shape, jnp.float32)
  return t, noise, q_sample(schedule, x0, t, noise)


def mean_squared_error(x0_hat: jax.Array, x0: jax.Array) -> jax.Array:
  """mean((x0_hat - x0)^2) over all elements: scalar f32."""
  return jnp.mean(jnp.square(x0_hat.astype(jnp.float32) - x0.astype(jnp.float32)))


def x0_objective(denoise_fn: Callable[[jax.Array, jax.Array], jax.Array], schedule: Schedule,
                 x0: jax.Array, key: jax.Array, *,
                 loss_fn: Callable[[jax.Array, jax.Array], jax.Array] = mean_squared_error):
  """The x0-prediction objective: loss_fn(denoise_fn(x_t, t), x0), t ~ U{1, N-1}.

  Args:
    denoise_fn: (x_t f32[B, ...], t int32[B]) -> x0_hat f32[B, ...] in diffusion space.
    x0: f32[B, ...] clean targets in diffusion space (scale * heatmap for heatmaps).
    key: PRNG key for t and the noise.
    loss_fn: (x0_hat, x0) -> scalar; default mean squared error. The trainer passes the
      paper's composite loss here (uniinter_jax.losses).
  Returns:
    (loss scalar, {'t': int32[B], 'x_t': f32[B, ...], 'x0_hat': f32[B, ...]}).
  """
  t, _, x_t = training_inputs(key, schedule, x0)
  x0_hat = denoise_fn(x_t, t)
  return loss_fn(x0_hat, x0), {"t": t, "x_t": x_t, "x0_hat": x0_hat}


# ============================================================================ target scale
def _check_scale(scale) -> None:
  if isinstance(scale, (int, float)) and not scale > 0:
    raise ValueError(f"scale: expected a positive target scale, got {scale!r}")


def heatmap_to_diffusion(heatmap: jax.Array, scale: float = 1.0) -> jax.Array:
  """Heatmap space -> diffusion space: x0 = scale * heatmap.

  Use it on the ground-truth heatmaps (f32[B, T, K, X, Y, Z], each (t, k) summing to 1) and on
  the denoiser's softmax output to get its x0 prediction. Official: scale = 1.
  """
  _check_scale(scale)
  return heatmap * scale


def diffusion_to_heatmap(x: jax.Array, scale: float = 1.0) -> jax.Array:
  """Diffusion space -> heatmap space: heatmap = x / scale (inverse of heatmap_to_diffusion)."""
  _check_scale(scale)
  return x / scale


TARGET_NORMS = ("sum", "l2")


def heatmap_l2_norm(grid_shape: tuple[int, int, int], sigma: float) -> float:
  """||p||_2 of the sum-normalised Gaussian heatmap of one joint at the grid's centre.

  The product over axes of the 1-D factors' norms (the heatmap is separable), in float64:
  2.90e-2 at 48^3 with sigma 3, 0.150 at 16^3 with sigma 1. Away from the faces it does not
  depend on where the joint is (the border changes it by < 0.1 % for joints 3 sigma inside).
  """
  if len(tuple(grid_shape)) != 3 or any(int(n) < 1 for n in grid_shape):
    raise ValueError(f"grid_shape: expected 3 positive ints, got {grid_shape!r}")
  if not float(sigma) > 0:
    raise ValueError(f"sigma: expected a positive std in voxels, got {sigma!r}")
  norm = 1.0
  for n in grid_shape:
    d = np.arange(int(n), dtype=np.float64) - (int(n) - 1) / 2.0
    f = np.exp(-d * d / (2.0 * float(sigma) ** 2))
    f /= f.sum()
    norm *= float(np.sqrt(np.sum(f * f)))
  return norm


def target_scale_for(norm: str, scale: float, grid_shape, sigma: float) -> float:
  """The factor that takes a sum-normalised heatmap to diffusion space.

  norm: 'sum' (official): x0 = scale * heatmap, the heatmap summing to 1 (scale 1 official);
    'l2' (calibrated): x0 = scale * heatmap / ||heatmap||_2, each joint's volume of unit L2
    norm times `scale`, so that the matched-filter SNR (`matched_filter_snr`) is
    scale * sqrt(abar / (1 - abar)): 1 at the cosine schedule's midpoint for scale 1.
  Returns the effective factor s of `heatmap_to_diffusion(heatmap, s)`.
  """
  if norm not in TARGET_NORMS:
    raise ValueError(f"target_norm: expected one of {TARGET_NORMS}, got {norm!r}")
  _check_scale(scale)
  return float(scale) if norm == "sum" else float(scale) / heatmap_l2_norm(grid_shape, sigma)


def matched_filter_snr(schedule: Schedule, signal_norm: float) -> np.ndarray:
  """SNR of the best linear detector of x0 in x_t at every step: sqrt(abar) ||x0|| / sqrt(1 - abar).

  For the heatmap representation ||x0|| = scale * heatmap_l2_norm(grid, sigma) per joint and
  frame (`target_scale_for(...) * heatmap_l2_norm(...)`): the correlation of x_t with the
  known blob shape, against unit white noise. Above ~1 the joint's position can be read from
  x_t; far below it x_t says nothing about it. For joint coordinates (regression) pass the
  coordinate's spread (the standard deviation of x0).

  Args:
    schedule: the diffusion schedule (N steps).
    signal_norm: ||x0||_2 of one unit of signal (> 0).
  Returns:
    f64[N], step t = 0 .. N - 1.
  """
  if not float(signal_norm) > 0:
    raise ValueError(f"signal_norm: expected > 0, got {signal_norm!r}")
  abar = np.asarray(schedule.alphas_cumprod, np.float64)
  return np.sqrt(abar) * float(signal_norm) / np.sqrt(np.maximum(1.0 - abar, 1e-30))


def normalize_voxel_coords(coords: jax.Array, grid_shape: tuple[int, int, int]) -> jax.Array:
  """Continuous voxel coordinates f32[..., 3] in [0, n - 1] -> [-1, 1] per axis (regression x0)."""
  n = jnp.asarray(grid_shape, jnp.float32) - 1.0
  return coords / n * 2.0 - 1.0


def denormalize_voxel_coords(x: jax.Array, grid_shape: tuple[int, int, int]) -> jax.Array:
  """Inverse of `normalize_voxel_coords`: f32[..., 3] in [-1, 1] -> voxel coordinates."""
  n = jnp.asarray(grid_shape, jnp.float32) - 1.0
  return (x + 1.0) / 2.0 * n


# ============================================================================ guidance
def condition_keep_masks(key: jax.Array, batch_size: int, p_uiv: float, p_text: float):
  """Independent per-sample Bernoulli keep masks for classifier-free-guidance training.

  Returns:
    (keep_uiv bool[B], keep_text bool[B]); keep_uiv[b] is False with probability p_uiv.
  """
  for name, p in (("p_uiv", p_uiv), ("p_text", p_text)):
    if isinstance(p, (int, float)) and not 0.0 <= p <= 1.0:
      raise ValueError(f"condition_keep_masks: {name} must be a probability in [0, 1], got {p!r}")
  key_uiv, key_text = jax.random.split(key)
  keep_uiv = jax.random.uniform(key_uiv, (batch_size,)) >= p_uiv
  keep_text = jax.random.uniform(key_text, (batch_size,)) >= p_text
  return keep_uiv, keep_text


def mask_conditions(uiv: jax.Array, text: jax.Array, keep_uiv: jax.Array, keep_text: jax.Array):
  """Zero the UIV / text of the samples whose keep flag is False.

  Args:
    uiv: f32[B, T, X, Y, Z, 3]; text: f32[B, D]; keep_uiv, keep_text: bool[B].
  Returns:
    (uiv, text) with dropped samples set to 0 (the "null" condition).
  """
  b = uiv.shape[0]
  for name, a in (("text", text), ("keep_uiv", keep_uiv), ("keep_text", keep_text)):
    if a.shape[0] != b:
      raise ValueError(f"mask_conditions: {name} must have batch {b} like uiv, got shape {a.shape}")
  uiv = jnp.where(_per_sample(keep_uiv, uiv), uiv, jnp.zeros_like(uiv))
  text = jnp.where(_per_sample(keep_text, text), text, jnp.zeros_like(text))
  return uiv, text


def drop_conditions(key: jax.Array, uiv: jax.Array, text: jax.Array, p_uiv: float, p_text: float):
  """Condition dropout for classifier-free guidance: zero each sample's UIV with probability
  p_uiv and, independently, its text with probability p_text.

  Args:
    key: PRNG key. uiv: f32[B, T, X, Y, Z, 3]. text: f32[B, D].
  Returns:
    (uiv, text), same shapes.
  """
  keep_uiv, keep_text = condition_keep_masks(key, uiv.shape[0], p_uiv, p_text)
  return mask_conditions(uiv, text, keep_uiv, keep_text)


def guided_x0(denoise_fn: DenoiseFn, x_t: jax.Array, t: jax.Array, guidance_weight=None) -> jax.Array:
  """Classifier-free-guided x0 prediction: uncond + w * (cond - uncond).

  Args:
    denoise_fn: see `DenoiseFn`.
    x_t: f32[B, ...]; t: int32[B].
    guidance_weight: None (one conditional call, no guidance: the official sampler) or w
      (float or f32 scalar): w = 1 is the conditional, w = 0 the unconditional prediction.
  Returns:
    x0_hat f32[B, ...].
  """
  b = x_t.shape[0]
  cond = denoise_fn(x_t, t, jnp.ones((b,), bool))
  if guidance_weight is None:
    return cond
  uncond = denoise_fn(x_t, t, jnp.zeros((b,), bool))
  return uncond + guidance_weight * (cond - uncond)


# ============================================================================ DDIM
SPACINGS = ("uniform", "quadratic")


def check_spacing(spacing) -> None:
  """Raises ValueError naming `spacing` unless it is one of `SPACINGS`."""
  if spacing not in SPACINGS:
    raise ValueError(f"spacing: expected one of {SPACINGS}, got {spacing!r}")


def ddim_timesteps(num_train_steps: int, num_sample_steps: int,
                   spacing: str = "uniform") -> tuple[np.ndarray, np.ndarray]:
  """DDIM step pairs (t_i, t_prev_i), i = 0 .. S - 1, in ascending order.

  spacing "uniform" (the official): t_i = 1 + i * (N // S). For S dividing N this is the
  official `range(0, N, N // S) + 1`; otherwise it is the first S entries of it (what the
  official loop actually visits). With 10 of 1,000 steps it visits t = 901, 801, ..., 101, 1:
  the last update jumps from 101 to 1.

  spacing "quadratic" (Song et al. 2021, "Denoising Diffusion Implicit Models", the
  quadratic sub-sequence of their CIFAR10 runs): t_i = 1 + round((i / (S - 1))^2 (N - 2)),
  raised where needed to t_{i-1} + 1 so that the steps are distinct; t runs from 1 to N - 1,
  denser at small t, where the last decisions are made (10 of 1,000: 1, 13, 50, ..., 790, 999).

  t_prev = (0, t_0, ..., t_{S-2}) for both.

  Returns:
    (t int32[S], t_prev int32[S]) numpy arrays.
  """
  _check_num_steps(num_train_steps)
  if int(num_sample_steps) != num_sample_steps or not 1 <= num_sample_steps <= num_train_steps - 1:
    raise ValueError(f"ddim_timesteps: num_steps must be an int in [1, {num_train_steps - 1}], "
                     f"got {num_sample_steps!r}")
  if spacing not in SPACINGS:
    raise ValueError(f"ddim_timesteps: spacing must be one of {SPACINGS}, got {spacing!r}")
  n, s = int(num_train_steps), int(num_sample_steps)
  if spacing == "uniform":
    t = np.arange(s) * (n // s) + 1
  else:
    t = 1 + np.round((np.arange(s) / max(s - 1, 1)) ** 2 * (n - 2)).astype(np.int64)
    for i in range(1, s):
      t[i] = max(t[i], t[i - 1] + 1)
  t = t.astype(np.int32)
  t_prev = np.concatenate([[0], t[:-1]]).astype(np.int32)
  return t, t_prev


def ddim_step(schedule: Schedule, x_t: jax.Array, t: jax.Array, t_prev: jax.Array,
              x0_hat: jax.Array, *, eta=0.0, noise: jax.Array | None = None) -> jax.Array:
  """One DDIM update x_t -> x_{t_prev} given an x0 prediction (Song et al. 2021, eq. 12).

    eps = (x_t - sqrt(a_t) x0_hat) / sqrt(1 - a_t)
    sigma = eta * sqrt((1 - a_p) / (1 - a_t)) * sqrt(1 - a_t / a_p)
    x_prev = sqrt(a_p) x0_hat + sqrt(1 - a_p - sigma^2) eps + sigma * noise

  Args:
    x_t, x0_hat: f32[B, ...]; t, t_prev: int32[B] with t_prev < t.
    eta: 0 (deterministic DDIM, the official) .. 1 (DDPM-like variance).
    noise: f32[B, ...] standard normal; required when eta may be non-zero.
  Returns:
    f32[B, ...].
  """
  _check_t(t, x_t, "ddim_step")
  _check_t(t_prev, x_t, "ddim_step")
  a_t = _per_sample(schedule.alphas_cumprod[t], x_t)
  a_p = _per_sample(schedule.alphas_cumprod[t_prev], x_t)
  eps = (x_t - jnp.sqrt(a_t) * x0_hat) / jnp.sqrt(1.0 - a_t)
  deterministic = isinstance(eta, (int, float)) and eta == 0
  if deterministic:
    return jnp.sqrt(a_p) * x0_hat + jnp.sqrt(1.0 - a_p) * eps
  if noise is None:
    raise ValueError("ddim_step: noise is required when eta is not the constant 0")
  sigma = eta * jnp.sqrt((1.0 - a_p) / (1.0 - a_t)) * jnp.sqrt(1.0 - a_t / a_p)
  direction = jnp.sqrt(jnp.maximum(1.0 - a_p - sigma ** 2, 0.0))
  return jnp.sqrt(a_p) * x0_hat + direction * eps + sigma * noise


_TRANSPOSED_DRAWS = False


@contextlib.contextmanager
def transposed_draws():
  """A context in which `ddim_sample(noise_rng="hash", layout=...)` traced inside it draws its
  noise unfolded and folds it (`fold(noise.hash_normal(key, shape))`, one transposed fusion)
  instead of in fold's layout: the reference that `experiments.benchmark sampler
  --reference=transposed-noise` times. The same values to the bit."""
  global _TRANSPOSED_DRAWS
  previous, _TRANSPOSED_DRAWS = _TRANSPOSED_DRAWS, True
  try:
    yield
  finally:
    _TRANSPOSED_DRAWS = previous


def ddim_sample(denoise_fn: DenoiseFn, schedule: Schedule, shape: tuple[int, ...], key: jax.Array, *,
                num_steps: int = 100, eta=0.0, guidance_weight=None, x_T: jax.Array | None = None,
                return_trajectory: bool = False, spacing: str = "uniform", layout=None,
                noise_rng: str = "jax"):
  """DDIM sampling with an x0-predicting denoiser, as one `lax.scan` (one jit compiles it all).

  Starting from x_T ~ N(0, 1) per element (drawn from `key` unless given), for t = t_{S-1}, ..., t_0 = 1:
  x0_hat = guided_x0(denoise_fn, x_t, t, guidance_weight), x_t <- ddim_step(...). Returns the
  last x0 prediction (made at t = 1), exactly as the official sampler.

  Args:
    denoise_fn: (x_t f32[B, ...], t int32[B], keep bool[B]) -> x0_hat f32[B, ...].
    schedule: the training schedule.
    shape: (B, ...) of one sample batch in diffusion space, e.g. (B, T, K, X, Y, Z).
    key: PRNG key (initial noise and, for eta > 0, the per-step noise).
    num_steps: S in [1, N - 1] (official 100).
    eta: 0 = deterministic DDIM; > 0 adds noise (general DDIM).
    guidance_weight: None (no guidance) or w; see `guided_x0`.
    x_T: optional f32[*shape] starting noise (then `key` only feeds the eta noise).
    return_trajectory: also return the x_t fed to the network at each step.
    spacing: which S of the N steps, "uniform" (official) or "quadratic"; see `ddim_timesteps`.
    layout: None, or (fold, unfold): the scan then runs on fold(x), the layout denoise_fn takes
      and returns (e.g. `models.sampling.sample_layout`); x_T and the per-step noise are still
      drawn in `shape` and folded, and the results are unfolded, so the samples equal the
      unfolded run's to float rounding. An identity `unfold` returns the folded results.
    noise_rng: the Gaussian draws (x_T and the eta noise). "jax" (default): `jax.random.normal`
      of the key, in `shape`, then folded. "hash": `noise.hash_normal` of two words drawn from
      the key (`noise.key_words`); each value depends only on its element's position in
      `shape`, so where `fold` only moves elements the folded draw is computed in fold's
      layout element-wise (`noise.layout_strides`), the same values with no transpose (on
      XLA:CPU the paper grid's x_T costs about 0.3 s instead of 1.9 s; docs/benchmarks.md).
      The two give different (equally distributed) samples for the same key.
  Returns:
    x0_hat f32[*shape] (diffusion space), or (x0_hat, f32[S, *shape] trajectory, descending t)
    when return_trajectory.
  """
  shape = tuple(int(n) for n in shape)
  if len(shape) < 1 or shape[0] < 1:
    raise ValueError(f"ddim_sample: shape must start with a batch size >= 1, got {shape}")
  if isinstance(eta, (int, float)) and eta < 0:
    raise ValueError(f"ddim_sample: eta must be >= 0, got {eta}")
  if noise_rng not in ("jax", "hash"):
    raise ValueError(f"ddim_sample: noise_rng must be 'jax' or 'hash', got {noise_rng!r}")
  ts, ts_prev = ddim_timesteps(schedule.num_steps, num_steps, spacing)
  key_init, key_steps = jax.random.split(key)
  fold, unfold = layout if layout is not None else (lambda x: x, lambda x: x)

  # the hash draws in fold's layout directly where fold only moves elements (no transpose)
  strided = noise_rng == "hash" and layout is not None and not _TRANSPOSED_DRAWS
  folded = noise_lib.layout_strides(shape, fold) if strided else None

  def draw(k):  # N(0, 1) of `shape`, folded
    if folded is not None:
      return noise_lib.hash_normal(noise_lib.key_words(k), folded[0], strides=folded[1])
    if noise_rng == "hash":
      return fold(noise_lib.hash_normal(noise_lib.key_words(k), shape))
    return fold(jax.random.normal(k, shape, jnp.float32))

  if x_T is None:
    x_T = draw(key_init)
  elif tuple(x_T.shape) != shape:
    raise ValueError(f"ddim_sample: x_T must have shape {shape}, got {tuple(x_T.shape)}")
  else:
    x_T = fold(x_T.astype(jnp.float32))
  b = shape[0]
  step_keys = jax.random.split(key_steps, num_steps)
  deterministic = isinstance(eta, (int, float)) and eta == 0

  def step(carry, inputs):
    x_t, _ = carry
    t_i, t_prev_i, key_i = inputs
    t_b = jnp.full((b,), t_i, jnp.int32)
    t_prev_b = jnp.full((b,), t_prev_i, jnp.int32)
    x0_hat = guided_x0(denoise_fn, x_t, t_b, guidance_weight).astype(jnp.float32)
    noise = None if deterministic else draw(key_i)
    x_prev = ddim_step(schedule, x_t, t_b, t_prev_b, x0_hat, eta=eta, noise=noise)
    return (x_prev, x0_hat), (x_t if return_trajectory else None)

  xs = (jnp.asarray(ts[::-1]), jnp.asarray(ts_prev[::-1]), step_keys)
  (_, x0_hat), trajectory = jax.lax.scan(step, (x_T, jnp.zeros_like(x_T)), xs)
  if return_trajectory:
    return unfold(x0_hat), jax.vmap(unfold)(trajectory)
  return unfold(x0_hat)
