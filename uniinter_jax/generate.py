"""Generation from a trained run: checkpoint -> conditions -> DDIM -> joints.

`Generator.from_workdir(workdir)` restores the latest (or a given) Orbax checkpoint of a
training run, with the EMA weights by default, and rebuilds the run's grid, diffusion
schedule, pipeline settings and text encoder from the config saved with it. Then

  batch  = gen.prepare(samples)              # test-mode preparation (no augmentation)
  joints = gen.sample(batch, key, num_samples=4, num_steps=100)   # f32[B, S, T, 22, 3], grid frame
  world  = gen.to_world(joints, batch)       # back in each sample's own world frame
  pred   = gen.predict(batch, x_t, t)        # one denoiser call's x0, decoded (teacher forcing)

Grid frame: metres, y up, relative to the subject's first-frame pelvis (the grid
origin, `batch['origin']`), after the sample's yaw (0 at test). `to_world` undoes both.
The model is run on fixed-size chunks of (condition, sample) pairs under one jit, so a
long evaluation compiles once: at most `DEFAULT_CHUNK` (8) pairs a call unless told otherwise,
evaluate's and the probe's default too (on the 2-core CPU the tiny recipe's denoiser call costs
34 ms a pair in calls of 8 against 43 ms in calls of 32: docs/benchmarks.md, "Calls of 8 pairs").
"""
from __future__ import annotations

import dataclasses
import json
import os
from typing import Sequence

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from uniinter_jax import diffusion, heatmap
from uniinter_jax.data import pipeline
from uniinter_jax.data.sample import Sample
from uniinter_jax.grid import Grid
from uniinter_jax.models import Denoiser, make_denoise_fn, sample_layout
from uniinter_jax.text import TextFeatureCache
from uniinter_jax.run import checkpoint as ckpt_lib
from uniinter_jax.run import data as data_lib
from uniinter_jax.run.setup import Setup
from uniinter_jax.run.state import create_state


def load_run_config(workdir: str) -> ml_collections.ConfigDict:
  """The config a run was trained with (`<workdir>/config.json`, written by training)."""
  path = os.path.join(workdir, "config.json")
  if not os.path.isfile(path):
    raise FileNotFoundError(f"workdir: no training config at {path}; expected a directory written by "
                            f"`python -m experiments.train --workdir=...` (config.json and checkpoints/)")
  with open(path) as f:
    return ml_collections.ConfigDict(json.load(f))


def _check_guidance(guidance_weight) -> None:
  if guidance_weight is not None and not np.isfinite(float(guidance_weight)):
    raise ValueError(f"guidance_weight: expected None or a finite number, got {guidance_weight!r}")


def _frames(joints, batch: dict):
  """(joints f64, origin f64[B, 3], yaw f64[B]) of `to_world` / `from_world`, shapes checked."""
  joints = np.asarray(joints, np.float64)
  origin = np.asarray(batch["origin"], np.float64)
  yaw = np.asarray(batch["yaw"], np.float64)
  b = origin.shape[0]
  if joints.shape[0] != b or joints.shape[-1] != 3:
    raise ValueError(f"joints: expected shape ({b}, ..., 3) for a batch of {b}, got {joints.shape}")
  return joints, origin, yaw


def draws(setup: Setup) -> str:
  """The Gaussian generator of a run's sampling, as `diffusion.ddim_sample` and
  `diffusion.q_sample_from_key` name it: "hash" where `setup.noise_rng` is "hash"
  (`noise.hash_normal`), else "jax" (`jax.random.normal`)."""
  return "hash" if setup.noise_rng == "hash" else "jax"


def sample_joints(setup: Setup, model: Denoiser, variables, uiv: jax.Array, text: jax.Array,
                  key: jax.Array, *, num_steps: int, eta: float = 0.0, guidance_weight=None,
                  spacing: str = "uniform", softmax_of_logits: bool = False) -> jax.Array:
  """One DDIM sample per condition, decoded: the sampler `Generator.sample` runs per pair.

  Args:
    setup, model: the run's (`Setup.from_config`, `Denoiser(setup.model)`).
    variables: the Denoiser's variables ({'params': ...}).
    uiv: f32[B, T, X, Y, Z, 3]; text: f32[B, D_text] (encoded).
    key: PRNG key of the sample's noise (x_T and, for eta > 0, each step's).
    num_steps, eta, guidance_weight, spacing: as `diffusion.ddim_sample`.
    softmax_of_logits: heatmaps: the reference denoiser output (`models.make_denoise_fn`).
  Returns:
    joints f32[B, T, K, 3], grid frame.

  Heatmaps: the scan runs in the Denoiser's folded layout f32[B, X, Y, Z, T * K] (no
  per-step transposes), its noise is drawn by `setup.noise_rng` ("hash": in the folded
  layout directly; otherwise `jax.random.normal`, folded), and the last x0 prediction is
  decoded in that layout (`heatmap.decode_channels_last`), so the volume is never transposed.
  """
  m, grid = setup.model, setup.grid
  b = int(text.shape[0])
  if m.representation != "heatmap":
    fn = make_denoise_fn(model, variables, uiv, text, target_scale=setup.target_scale)
    x0 = diffusion.ddim_sample(fn, setup.schedule, (b, m.num_frames, m.num_joints, 3), key, num_steps=num_steps,
                               eta=eta, guidance_weight=guidance_weight, spacing=spacing)
    return grid.voxel_to_world(diffusion.denormalize_voxel_coords(x0, grid.shape))
  fn = make_denoise_fn(model, variables, uiv, text, target_scale=setup.target_scale, channels_last=True,
                       softmax_of_logits=softmax_of_logits)
  fold, _ = sample_layout(model)
  x0 = diffusion.ddim_sample(fn, setup.schedule, (b, m.num_frames, m.num_joints, *m.grid_shape), key,
                             num_steps=num_steps, eta=eta, guidance_weight=guidance_weight, spacing=spacing,
                             layout=(fold, lambda x: x), noise_rng=draws(setup))
  joints = heatmap.decode_channels_last(diffusion.diffusion_to_heatmap(x0, setup.target_scale), grid)
  return joints.reshape(b, m.num_frames, m.num_joints, 3)


DEFAULT_CHUNK = 8


@dataclasses.dataclass
class Generator:
  """A trained denoiser ready to sample. Build with `from_workdir` (or directly with
  the config and variables, e.g. in tests).

  config: the run's ConfigDict; variables: {'params': ...} (EMA by default);
  step: the checkpoint's step (-1 when not from a checkpoint); chunk: at most how many
  (condition, sample) pairs one denoiser call processes (the pairs are split into equal
  chunks, so little is padded).
  """
  config: ml_collections.ConfigDict
  variables: dict
  step: int = -1
  ema: bool = True
  chunk: int = DEFAULT_CHUNK

  def __post_init__(self):
    if int(self.chunk) < 1:
      raise ValueError(f"chunk: expected >= 1, got {self.chunk}")
    self.setup = Setup.from_config(self.config)
    self.source, _ = data_lib.resolve_source(self.config)
    self.pipeline_config = data_lib.pipeline_config(self.config, self.source)
    self.text = TextFeatureCache(data_lib.text_encoder(self.config), None)
    self.model = Denoiser(self.setup.model)
    self._samplers = {}
    self._chunk_sizes = {}
    self._predict = None
    self._fold = None

  # ------------------------------------------------------------------ construction
  @classmethod
  def from_workdir(cls, workdir: str, *, step: int | None = None, ema: bool = True,
                   chunk: int = DEFAULT_CHUNK) -> "Generator":
    """Restores `<workdir>/checkpoints` at `step` (default: the latest)."""
    config = load_run_config(workdir)
    ckpt = ckpt_lib.Checkpointer(workdir, config)
    try:
      steps = list(ckpt.manager.all_steps())
      if not steps:
        raise FileNotFoundError(f"workdir: no checkpoint in {ckpt.directory}; train first "
                                f"(`python -m experiments.train --workdir={workdir}`)")
      if step is None:
        step = max(steps)
      elif int(step) not in steps:
        raise ValueError(f"step: no checkpoint {step} in {ckpt.directory}; available: {sorted(steps)}")
      setup = Setup.from_config(config)
      abstract = jax.eval_shape(lambda: create_state(setup, int(config.seed)))
      state, _ = ckpt.restore(int(step), abstract)
    finally:
      ckpt.close()
    variables = state.ema_params if ema else state.params
    return cls(config=config, variables=variables, step=int(step), ema=ema, chunk=chunk)

  @property
  def grid(self) -> Grid:
    return self.setup.grid

  @property
  def num_frames(self) -> int:
    return int(self.setup.model.num_frames)

  # ------------------------------------------------------------------ conditions
  def prepare(self, samples: Sequence[Sample], starts: Sequence[int] | None = None, *,
              text_features: bool = True) -> dict:
    """Test-mode preparation (official start frame unless `starts` gives one per sample, no
    yaw, the official second-subject rule for two-person data) of `samples`, collated,
    with `text_features` f32[B, D] unless text_features=False (then the batch cannot be
    sampled, and the text cache is not touched: safe beside another thread's calls)."""
    if not samples:
      raise ValueError("samples: expected at least one Sample")
    if starts is not None and len(starts) != len(samples):
      raise ValueError(f"starts: expected one start frame per sample ({len(samples)}), got {len(starts)}")
    items = [pipeline.prepare(s, self.pipeline_config, None, train=False,
                              start=None if starts is None else starts[i]) for i, s in enumerate(samples)]
    batch = pipeline.collate(items)
    if text_features:
      batch["text_features"] = self.text.get(batch["text"])
    return batch

  # ------------------------------------------------------------------ one denoiser call
  def to_diffusion(self, joints: jax.Array) -> jax.Array:
    """The diffusion-space x0 of grid-frame joints f32[B, T, K, 3] under the run's settings:
    heatmaps f32[B, T, K, X, Y, Z] (sigma, eps, target scale), or the normalised voxel
    coordinates f32[B, T, K, 3] of a regression run."""
    s = self.setup
    if s.model.representation == "heatmap":
      hm = heatmap.gaussian_heatmap(joints, self.grid, s.sigma, eps=s.heatmap_eps)
      return diffusion.heatmap_to_diffusion(hm, s.target_scale)
    return diffusion.normalize_voxel_coords(self.grid.world_to_voxel(joints), self.grid.shape)

  def from_diffusion(self, x0: jax.Array) -> jax.Array:
    """Grid-frame joints f32[B, T, K, 3] decoded from a diffusion-space x0 (`to_diffusion`'s
    inverse: the heatmaps' soft-argmax, or the voxel coordinates)."""
    s = self.setup
    if s.model.representation == "heatmap":
      return heatmap.decode(diffusion.diffusion_to_heatmap(x0, s.target_scale), self.grid)
    return self.grid.voxel_to_world(diffusion.denormalize_voxel_coords(x0, self.grid.shape))

  def predict(self, batch: dict, x_t: jax.Array, t: jax.Array) -> jax.Array:
    """The denoiser's x0 prediction of x_t at step t, decoded: grid-frame joints
    f32[B, T, K, 3], at the conditions of `batch` (from `prepare`, B windows), without guidance.

    Args:
      x_t: f32[B, ...] in diffusion space (`to_diffusion`'s shape); t: int[B] in [0, N).
    One jitted program for the Generator, compiled once per shape: the conditions are its
    arguments, so every batch of that shape (any task, any step t) reuses it."""
    if "text_features" not in batch:
      raise ValueError("batch: missing 'text_features'; build it with Generator.prepare")
    b = int(batch["joints"].shape[0])
    m = self.setup.model
    want = (b, m.num_frames, m.num_joints) + (tuple(m.grid_shape) if m.representation == "heatmap" else (3,))
    if tuple(x_t.shape) != want:
      raise ValueError(f"x_t: expected shape {want} for a batch of {b}, got {tuple(x_t.shape)}")
    if tuple(jnp.shape(t)) != (b,):
      raise ValueError(f"t: expected shape ({b},), got {tuple(jnp.shape(t))}")
    if self._predict is None:
      setup, model, grid = self.setup, self.model, self.grid

      def run(variables, arrays, text, x_t, t):
        uiv = pipeline.model_inputs(grid, arrays)["uiv"]
        keep = jnp.ones((x_t.shape[0],), bool)
        if m.representation != "heatmap":
          fn = make_denoise_fn(model, variables, uiv, text, target_scale=setup.target_scale)
          return self.from_diffusion(fn(x_t, t, keep))
        # the sampler's layout (x_t arrives folded), the distributions decoded where they are
        fn = make_denoise_fn(model, variables, uiv, text, target_scale=setup.target_scale, channels_last=True)
        x0 = fn(x_t, t, keep)
        joints = heatmap.decode_channels_last(diffusion.diffusion_to_heatmap(x0, setup.target_scale), grid)
        return joints.reshape(x_t.shape[0], m.num_frames, m.num_joints, 3)

      self._predict = jax.jit(run)
      # A program of its own: fused into the denoiser, the transpose becomes the first
      # convolution's strided gather (docs/benchmarks.md, "The noise drawn in the folded layout").
      self._fold = jax.jit(sample_layout(model)[0]) if m.representation == "heatmap" else (lambda x: x)
    arrays = {k: jnp.asarray(v) for k, v in batch.items() if k in pipeline.ARRAY_KEYS}
    return self._predict(self.variables, arrays, jnp.asarray(batch["text_features"], jnp.float32),
                         self._fold(x_t), jnp.asarray(t, jnp.int32))

  # ------------------------------------------------------------------ sampling
  def _sampler(self, num_steps: int, eta: float, guidance_weight, spacing: str = "uniform"):
    key = (int(num_steps), float(eta), None if guidance_weight is None else float(guidance_weight), str(spacing))
    if key in self._samplers:
      return self._samplers[key]
    setup, model, grid = self.setup, self.model, self.grid

    def one(variables, arrays, text, rng):
      # One (condition, sample) pair as a batch of 1; vmapped over a chunk of pairs, so
      # every pair's noise comes from its own key whatever chunk it lands in.
      uiv = pipeline.sample_uiv(grid, arrays)[None]
      return sample_joints(setup, model, variables, uiv, text[None], rng, num_steps=key[0], eta=key[1],
                           guidance_weight=key[2], spacing=key[3])[0]

    fn = jax.jit(jax.vmap(one, in_axes=(None, 0, 0, 0)))
    self._samplers[key] = fn
    return fn

  def _chunk_size(self, num_pairs: int, fn) -> int:
    """Pairs per denoiser call: as few calls as `chunk` allows, the pairs split evenly over them
    (40 pairs at chunk 32 run as 2 x 20, not 2 x 32 with 24 padded; on a fresh sampler one pair
    is one call of one), unless a size already compiled for `fn` needs no more calls (each new
    size compiles)."""
    calls = -(-num_pairs // int(self.chunk))
    sizes = self._chunk_sizes.setdefault(id(fn), set())
    fits = [c for c in sizes if -(-num_pairs // c) == calls]
    size = min(fits) if fits else -(-num_pairs // calls)
    sizes.add(size)
    return size

  def sample(self, batch: dict, key: jax.Array, *, num_samples: int = 1, num_steps: int = 100, eta: float = 0.0,
             guidance_weight: float | None = None, spacing: str = "uniform") -> np.ndarray:
    """Draws `num_samples` motions per condition.

    Args:
      batch: from `prepare` (B conditions).
      key: PRNG key; sample s of condition b uses fold_in(fold_in(key, b), s), so results
        do not depend on the chunking.
      num_samples: S >= 1.
      num_steps: DDIM steps in [1, N - 1] (official 100).
      eta: DDIM eta >= 0.
      guidance_weight: None or w (classifier-free guidance; the run must have trained
        with condition dropout for it to mean anything).
      spacing: which DDIM steps, "uniform" (official) or "quadratic"
        (`diffusion.ddim_timesteps`).
    Returns:
      joints f32[B, S, T, 22, 3], grid frame (see the module docstring).
    """
    if int(num_samples) < 1:
      raise ValueError(f"num_samples: expected >= 1, got {num_samples}")
    if float(eta) < 0:
      raise ValueError(f"eta: expected >= 0, got {eta}")
    _check_guidance(guidance_weight)
    diffusion.check_spacing(spacing)
    diffusion.ddim_timesteps(self.setup.schedule.num_steps, num_steps, spacing)  # num_steps' range, named
    if "text_features" not in batch:
      raise ValueError("batch: missing 'text_features'; build it with Generator.prepare")
    b = int(batch["joints"].shape[0])
    s = int(num_samples)
    fn = self._sampler(num_steps, eta, guidance_weight, spacing)
    cond = ("human_points", "human_mask", "object_points", "object_mask", "scene_points", "scene_mask",
            "dyn_scene_points", "dyn_scene_mask")
    pairs = [(i, j) for i in range(b) for j in range(s)]
    out = np.zeros((b, s, self.num_frames, 22, 3), np.float32)
    c = self._chunk_size(len(pairs), fn)
    for lo in range(0, len(pairs), c):
      part = pairs[lo:lo + c]
      idx = np.array([p[0] for p in part] + [part[-1][0]] * (c - len(part)))
      arrays = {k: np.asarray(batch[k])[idx] for k in cond}
      text = np.asarray(batch["text_features"], np.float32)[idx]
      keys = [jax.random.fold_in(jax.random.fold_in(key, i), j) for i, j in part]
      keys += [keys[-1]] * (c - len(part))
      joints = np.asarray(fn(self.variables, arrays, text, jnp.stack(keys)))
      for n, (i, j) in enumerate(part):
        out[i, j] = joints[n]
    return out

  # ------------------------------------------------------------------ frames
  @staticmethod
  def to_world(joints: np.ndarray, batch: dict) -> np.ndarray:
    """Grid-frame joints f32[B, ..., 3] -> each sample's world frame (adds the origin,
    undoes the yaw applied by the pipeline: p_world = (p_grid + origin) @ R(yaw))."""
    joints, origin, yaw = _frames(joints, batch)
    out = np.empty_like(joints)
    for i in range(len(origin)):
      out[i] = (joints[i] + origin[i]) @ pipeline.yaw_matrix(float(yaw[i]))
    return out.astype(np.float32)

  @staticmethod
  def from_world(joints: np.ndarray, batch: dict) -> np.ndarray:
    """World joints f32[B, ..., 3] -> each sample's grid frame: the inverse of `to_world`
    (p_grid = p_world @ R(yaw)^T - origin)."""
    joints, origin, yaw = _frames(joints, batch)
    out = np.empty_like(joints)
    for i in range(len(origin)):
      out[i] = joints[i] @ pipeline.yaw_matrix(float(yaw[i])).T - origin[i]
    return out.astype(np.float32)

  def generate(self, samples: Sequence[Sample], key: jax.Array, **kwargs) -> np.ndarray:
    """World-frame joints f32[B, S, T, 22, 3] for `samples` (kwargs as `sample`)."""
    batch = self.prepare(samples)
    return self.to_world(self.sample(batch, key, **kwargs), batch)
