"""From an ml_collections training config to the static objects of a run.

`Setup.from_config(config)` gathers everything the step needs at trace time (model config,
grid, diffusion schedule, loss config, optimiser) and a fingerprint that identifies the
parameters a checkpoint holds.
"""
from __future__ import annotations

import dataclasses
import json
import os

import jax.numpy as jnp
import numpy as np
import optax

from uniinter_jax import diffusion
from uniinter_jax.grid import Grid
from uniinter_jax.losses import LossConfig
from uniinter_jax.models import ModelConfig
from uniinter_jax.models.config import REMOVED_FIELDS


def model_config(config) -> ModelConfig:
  """ModelConfig from `config.model` (every field of the dataclass), 'auto' switches kept."""
  values = config.model.to_dict() if hasattr(config.model, "to_dict") else dict(config.model)
  return ModelConfig.from_dict(values)


AUTO = "auto"
# num_microbatches='auto' on CPU: one sample per micro-batch once one sample's motion volume
# (T * K * X * Y * Z float32) reaches this size. The step's peak holds a few such volumes per
# sample in flight (x_t, the softmax, dlogits: docs/benchmarks.md); at paper_w16 (389 MB per
# sample) per-sample micro-batches keep the batch-2 step near 2.4 GB instead of ~5 GB and are
# no slower on 2 cores. The tiny and small presets (6 MB, 12 MB) stay at one micro-batch.
MICROBATCH_VOLUME_BYTES = 100e6


def _parse_bool_or_auto(name: str, value):
  if isinstance(value, bool):
    return value
  if isinstance(value, str) and value.strip().lower() in ("auto", "true", "false", "1", "0"):
    v = value.strip().lower()
    return AUTO if v == "auto" else v in ("true", "1")
  if isinstance(value, int) and value in (0, 1):
    return bool(value)
  raise ValueError(f"{name}: expected true, false or 'auto', got {value!r}")


def fused_loss(config, backend: str | None = None) -> bool:
  """config.loss.fused resolved: 'auto' -> True on every backend (the heatmap terms and the
  noising from the target's 1-D factors: same loss to float rounding, far less memory; see
  `LossConfig.fused`). A missing field means False (configs written before it existed)."""
  del backend  # the same choice everywhere today; the argument keeps the call sites explicit
  value = _parse_bool_or_auto("config.loss.fused", config.loss.get("fused", False))
  return True if value == AUTO else value


NOISE_RNGS = ("rbg", "hash")


def noise_rng(config, backend: str | None = None) -> str:
  """config.diffusion.noise_rng resolved: the fused step's noise generator (`step.fused_x_t`)
  and the heatmap sampler's (`generate.sample_joints`: 'hash' draws with `noise.hash_normal`,
  'rbg' with `jax.random.normal` of the sample's key).
  'auto' -> 'hash' on CPU (`uniinter_jax.noise`: XLA:CPU draws RngBitGenerator's bits at about
  10 ns a value, the hash in well under 1 ns), 'rbg' on accelerators. A missing field means
  'rbg' (configs written before it existed)."""
  value = config.diffusion.get("noise_rng", "rbg")
  v = value.strip().lower() if isinstance(value, str) else value
  if v == AUTO:
    if backend is None:
      import jax
      backend = jax.default_backend()
    return "hash" if backend == "cpu" else "rbg"
  if v not in NOISE_RNGS:
    raise ValueError(f"config.diffusion.noise_rng: expected 'auto', 'rbg' or 'hash', got {value!r}")
  return v


def num_microbatches(config, model: ModelConfig | None = None, backend: str | None = None) -> int:
  """config.train.num_microbatches resolved: an int >= 1 as given; 'auto' -> on CPU, the
  global batch size (one sample at a time) when one sample's motion volume is at least
  `MICROBATCH_VOLUME_BYTES`, else 1; on accelerators 1."""
  value = config.train.get("num_microbatches", 1)
  if isinstance(value, str) and value.strip().lower() == AUTO:
    if backend is None:
      import jax
      backend = jax.default_backend()
    model = (model or model_config(config)).resolved(backend)
    volume = 4 * model.motion_channels * int(np.prod(model.grid_shape))
    per_sample = backend == "cpu" and model.representation == "heatmap" and volume >= MICROBATCH_VOLUME_BYTES
    return int(config.train.batch_size) if per_sample else 1
  try:
    n = int(value) if not isinstance(value, bool) else 0
  except (TypeError, ValueError):
    n = 0
  if n < 1 or (not isinstance(value, str) and n != value):
    raise ValueError(f"config.train.num_microbatches: expected an int >= 1 or 'auto', got {value!r}")
  return n


def implementation(config, backend: str | None = None) -> dict:
  """The implementation switches this run uses, 'auto' resolved for `backend` (default:
  `jax.default_backend()`): what the training log and `<workdir>/implementation.json` record."""
  if backend is None:
    import jax
    backend = jax.default_backend()
  model = model_config(config)
  resolved = model.resolved(backend)
  out = {"backend": backend}
  for k in ("conv_impl", "attention_impl", "attention_chunk_size", "attention_key_chunk_size"):
    out[k] = getattr(resolved, k)
    out[k + "_setting"] = getattr(model, k)
  out["loss_fused"] = fused_loss(config, backend)
  out["loss_fused_setting"] = config.loss.get("fused", False)
  out["noise_rng"] = noise_rng(config, backend)
  out["noise_rng_setting"] = config.diffusion.get("noise_rng", "rbg")
  out["num_microbatches"] = num_microbatches(config, resolved, backend)
  out["num_microbatches_setting"] = config.train.get("num_microbatches", 1)
  out["xla_flags"] = os.environ.get("XLA_FLAGS", "")  # e.g. the entry points' defaults, experiments/_xla.py
  out["glibc_tunables"] = os.environ.get("GLIBC_TUNABLES", "")  # huge pages: experiments/_glibc.py
  return out


def grid_for(model: ModelConfig) -> Grid:
  """The paper's physical extent at the model's resolution (48^3: `Grid.paper()`)."""
  shape = tuple(model.grid_shape)
  if len(set(shape)) != 1:
    raise ValueError(f"model.grid_shape: expected a cube (n, n, n), got {shape}")
  return Grid.paper() if shape[0] == 48 else Grid.like_paper(shape[0])


def loss_config(config) -> LossConfig:
  """LossConfig from `config.loss` (variant paper|official, the lambdas, and `fused`: how
  the step computes the heatmap terms, see `LossConfig.fused`; 'auto' resolved by `fused_loss`)."""
  l = config.loss
  fused = fused_loss(config)
  rec_norm = str(l.get("rec_norm", "mean"))
  if l.variant == "official" and l.units != "voxels":
    raise ValueError(f"config.loss.units: expected 'voxels' with loss.variant='official' (the official "
                     f"terms are in voxel units), got {l.units!r}")
  return LossConfig(variant=l.variant, units=l.units, rec_weight=float(l.rec_weight),
                    pos_weight=float(l.pos_weight), vel_weight=float(l.vel_weight),
                    sk_weight=float(l.sk_weight), ori_weight=float(l.ori_weight), rec_norm=rec_norm,
                    fused=fused)


def learning_rate(config) -> optax.Schedule:
  """Linear decay from optim.lr to optim.end_lr over train.num_steps (optional warmup)."""
  o, n = config.optim, int(config.train.num_steps)
  warm = int(o.get("warmup_steps", 0))
  decay = optax.linear_schedule(float(o.lr), float(o.end_lr), max(n - warm, 1))
  if warm <= 0:
    return decay
  return optax.join_schedules([optax.linear_schedule(0.0, float(o.lr), warm), decay], [warm])


def optimizer(config) -> optax.GradientTransformation:
  """optax.chain(clip_by_global_norm (if optim.clip_norm > 0), adam(linear schedule))."""
  o = config.optim
  parts = []
  if float(o.clip_norm) > 0:
    parts.append(optax.clip_by_global_norm(float(o.clip_norm)))
  parts.append(optax.adam(learning_rate(config), b1=float(o.b1), b2=float(o.b2), eps=float(o.eps)))
  return optax.chain(*parts)


EMA_KINDS = ("constant", "power")


def ema_gamma(config) -> float | None:
  """`config.optim.ema`: "constant" (decay `optim.ema_decay` at every step; configs without
  the field) -> None, or "power" -> `optim.ema_gamma` (> 0), the power EMA of `ema_decay_at`."""
  o = config.optim
  kind = str(o.get("ema", "constant"))
  if kind not in EMA_KINDS:
    raise ValueError(f"config.optim.ema: expected one of {EMA_KINDS}, got {kind!r}")
  if kind == "constant":
    d = float(o.ema_decay)
    if not 0.0 <= d < 1.0:
      raise ValueError(f"config.optim.ema_decay: expected a decay in [0, 1), got {d}")
    return None
  gamma = float(o.get("ema_gamma", 6.94))
  if not (np.isfinite(gamma) and gamma > 0):
    raise ValueError(f"config.optim.ema_gamma: expected a finite number > 0, got {gamma}")
  return gamma


def ema_decay_at(step, decay: float, gamma: float | None):
  """The EMA decay of the update that makes parameters number `step + 1` (`step`: the
  state's step before it, int or int array).

  gamma None: the constant `decay`. Otherwise the power EMA of Karras et al. 2024 (EDM2,
  "Analyzing and improving the training dynamics of diffusion models", eq. 3):
  beta_n = (1 - 1/n)^(gamma + 1) at update n = step + 1, so after n updates the average
  weights update k by ~ k^gamma: its length grows with the run (relative width
  sigma_rel = sqrt((gamma + 1) / ((gamma + 2)^2 (gamma + 3))), 0.10 at gamma 6.94), and the
  first update's beta is 0 (no bias toward the initialisation, at any run length)."""
  if gamma is None:
    return decay  # a Python float, as before the power EMA: the same f32 arithmetic
  n = jnp.asarray(step, jnp.float32) + 1.0
  return (1.0 - 1.0 / n) ** (gamma + 1.0)


@dataclasses.dataclass(frozen=True)
class Setup:
  """The static side of a run (hashable pieces are safe to close over in jit)."""
  model: ModelConfig
  grid: Grid
  schedule: diffusion.Schedule
  loss: LossConfig
  tx: optax.GradientTransformation
  lr: optax.Schedule
  sigma: float
  heatmap_eps: float
  target_scale: float  # effective: heatmap -> diffusion space (`diffusion.target_scale_for`)
  p_drop_uiv: float
  p_drop_text: float
  ema_decay: float
  noise_rng: str = "rbg"  # the fused step's and the sampler's noise generator: `noise_rng`
  ema_gamma: float | None = None  # None: constant `ema_decay`; else the power EMA (`ema_decay_at`)

  @classmethod
  def from_config(cls, config) -> "Setup":
    model = model_config(config).resolved()  # 'auto' switches -> this backend's choice
    d = config.diffusion
    scale = diffusion.target_scale_for(str(d.get("target_norm", "sum")), float(d.target_scale),
                                       model.grid_shape, float(d.sigma))
    if float(d.get("timestep_band_prob", 0.0)) > 0:  # a config.json of an earlier version
      raise ValueError("config.diffusion.timestep_band_prob: the training-timestep band was removed (measured "
                       "no better, docs/history/results.md); t ~ U{1, N - 1}")
    return cls(model=model, grid=grid_for(model),
               schedule=diffusion.make_schedule(d.schedule, int(d.num_steps)),
               loss=loss_config(config), tx=optimizer(config), lr=learning_rate(config),
               sigma=float(d.sigma), heatmap_eps=float(d.heatmap_eps), target_scale=scale,
               p_drop_uiv=float(d.p_drop_uiv), p_drop_text=float(d.p_drop_text),
               ema_decay=float(config.optim.ema_decay), noise_rng=noise_rng(config), ema_gamma=ema_gamma(config))


def _text_kind(config) -> str:
  from uniinter_jax.run.data import text_encoder_kind  # data imports this module's neighbours
  return text_encoder_kind(config)


# ModelConfig fields that choose how the same function is computed (kernels, memory
# strategy, compute precision), not what the parameters mean: a checkpoint restores under
# any of their values.
IMPLEMENTATION_FIELDS = ("dtype", "remat", "attention_impl", "attention_chunk_size", "attention_key_chunk_size",
                         "conv_impl")


def fingerprint(config) -> dict:
  """What must match for a checkpoint's parameters to mean anything in this run:
  the model config (less `IMPLEMENTATION_FIELDS`), the grid, the diffusion length and
  the text encoder (its kind and weights file: a checkpoint refuses another encoder's
  features). JSON-able."""
  model = model_config(config)
  grid = grid_for(model)
  fields = {k: v for k, v in dataclasses.asdict(model).items() if k not in IMPLEMENTATION_FIELDS}
  out = {"model": {k: (list(v) if isinstance(v, tuple) else v) for k, v in fields.items()},
         "grid": {"shape": list(grid.shape), "voxel_size": [float(v) for v in grid.voxel_size],
                  "min_bound": [float(v) for v in grid.min_bound]},
         "diffusion_steps": int(config.diffusion.num_steps),
         "text_encoder": {"name": _text_kind(config),
                          "weights": os.path.basename(str(config.data.get("text_weights", "")))}}
  return json.loads(json.dumps(out))


def _model_default(field: str):
  f = ModelConfig.__dataclass_fields__.get(field)
  if f is None or f.default is dataclasses.MISSING:
    return "<no default>"
  d = f.default
  return list(d) if isinstance(d, tuple) else d


def fingerprint_diff(saved: dict, current: dict) -> list[str]:
  """Human-readable differences between two fingerprints (empty when equal).

  A model field the checkpoint does not know (added to ModelConfig after it was written)
  matches when the current value is that field's default, which keeps the old behaviour.
  """
  diffs = []

  def walk(a, b, path):
    if path.startswith("model.") and path.split(".", 1)[1] in IMPLEMENTATION_FIELDS:
      return  # written by older versions; not part of what must match
    if a == "<missing>" and path.startswith("model.") and path.count(".") == 1 \
        and b == _model_default(path.split(".", 1)[1]):
      return
    if b == "<missing>" and path.startswith("model.") and path.count(".") == 1 \
        and REMOVED_FIELDS.get(path.split(".", 1)[1], "<none>") == a:
      return  # a field removed since the checkpoint was written, saved at its off value
    if isinstance(a, dict) and isinstance(b, dict):
      for k in sorted(set(a) | set(b)):
        walk(a.get(k, "<missing>"), b.get(k, "<missing>"), f"{path}.{k}" if path else k)
    elif a != b and not (isinstance(a, (int, float)) and isinstance(b, (int, float)) and np.isclose(a, b)):
      diffs.append(f"{path}: checkpoint {a!r} vs config {b!r}")

  walk(saved, current, "")
  return diffs
