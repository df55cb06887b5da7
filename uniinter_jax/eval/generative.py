"""Is the trained denoiser generative? Probe coverage, diversity, noise sensitivity and the
teacher-forced reconstruction curve of a `generate.Generator` (docs/results.md).

  teacher_forced(gen, batch, ts, key)      error of x0_hat(q_sample(x0, t)) against x0, per t
  sensitivity(gen, batch, ts, key)         `probes.noise_sensitivity` per t (cm)
  probe_coverage(gen, task, ...)           modes of S samples per probe condition, diversity
  sliding_sources(gen, batch, ...)         foot sliding and jitter of the data, teacher-forced x0, samplers

Everything runs at the conditions of a prepared batch (`Generator.prepare`), in the grid frame.
"""
from __future__ import annotations

import dataclasses
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from uniinter_jax import diffusion
from uniinter_jax.data import pipeline
from uniinter_jax.data import synthetic as sy
from uniinter_jax.eval import probes
from uniinter_jax.generate import draws
from uniinter_jax.run import data as train_data


def predictor(gen, batch: dict):
  """predict_joints(x_t f32[B, ...], t int32[B]) -> grid-frame joints f32[B, T, K, 3] at the
  batch's conditions (`Generator.predict`: jitted, one program per Generator; no guidance).
  The conditions are copied to the device once, not at every call."""
  on_device = dict(batch)
  for k in pipeline.ARRAY_KEYS + ("text_features",):
    if k in on_device:
      on_device[k] = jnp.asarray(on_device[k])
  return lambda x_t, t: gen.predict(on_device, x_t, t)


def teacher_forced(gen, batch: dict, ts: Sequence[int], key: jax.Array) -> dict:
  """Teacher-forced reconstruction error against t.

  For each t: x_t = q_sample(x0, t, eps) from the batch's ground truth (eps from the run's
  sampling generator, `generate.draws`), decoded x0_hat against the ground-truth joints, over
  the valid (in-grid) joints.
  Returns {t: {"voxels": mean error in voxel units (the grid's anisotropic voxels),
  "cm": mean error in cm, "accel_ratio" and "error_lag1_corr": `probes.temporal_jitter` of the
  prediction (is its error smooth in time, or new in every frame?)}}.
  """
  predict = predictor(gen, batch)
  joints = jnp.asarray(batch["joints"], jnp.float32)
  mask = np.asarray(gen.grid.contains(joints))
  x0 = gen.to_diffusion(joints)
  out = {}
  for i, t in enumerate(ts):
    tb = jnp.full((joints.shape[0],), int(t), jnp.int32)
    x_t = diffusion.q_sample_from_key(gen.setup.schedule, x0, tb, jax.random.fold_in(key, i), draws(gen.setup))
    pred = predict(x_t, tb)
    dv = np.linalg.norm(np.asarray(gen.grid.world_to_voxel(pred) - gen.grid.world_to_voxel(joints)), axis=-1)
    dm = np.linalg.norm(np.asarray(pred - joints), axis=-1)
    jit = probes.temporal_jitter(pred, joints, mask)
    out[int(t)] = {"voxels": float(dv[mask].mean()), "cm": float(dm[mask].mean() * 100.0),
                   "accel_ratio": jit["accel_ratio"], "error_lag1_corr": jit["error_lag1_corr"]}
  return out


def sensitivity(gen, batch: dict, ts: Sequence[int], key: jax.Array, num_pairs: int = 2) -> dict:
  """{t: `probes.noise_sensitivity` in cm} at the batch's conditions and ground truth."""
  predict = predictor(gen, batch)
  x0 = gen.to_diffusion(jnp.asarray(batch["joints"], jnp.float32))
  return {int(t): float(probes.noise_sensitivity(predict, x0, int(t), jax.random.fold_in(key, i),
                                                 gen.setup.schedule, num_pairs, draws(gen.setup))) * 100.0
          for i, t in enumerate(ts)}


def _pairwise_cm(x: np.ndarray) -> float:
  """Mean per-joint distance (cm) over all pairs i < j of motions x f[S, T, K, 3]."""
  s = x.shape[0]
  d = [np.linalg.norm(x[i] - x[j], axis=-1).mean() for i in range(s) for j in range(i + 1, s)]
  return float(np.mean(d) * 100.0) if d else 0.0


def probe_coverage(gen, task: str, *, num_conditions: int = 4, num_samples: int = 20, num_steps: int = 10,
                   key: jax.Array, guidance_weight=None, eta: float = 0.0, split: str = "probe",
                   spacing: str = "uniform") -> dict:
  """Samples `num_samples` motions for each of the first `num_conditions` probe conditions of
  `task` (window from frame 0, the probe's own subject) and scores them. `split`: "probe" (the
  probe split: conditions no training run has seen) or "train" / "test" (that split's own probe
  conditions, `synthetic.split_probe_conditions`: on "train", conditions the run has seen in
  every mode; fewer than `num_conditions` when the split holds fewer). `spacing`: the DDIM
  steps, "uniform" (official) or "quadratic" (`diffusion.ddim_timesteps`).

  Returns {"modes": names, "probs": the data's probabilities, "fractions": mean over conditions
  of each mode's fraction, "min_fraction": the smallest fraction of any mode in any condition,
  "min_fraction_interval": that fraction's 95 % Wilson interval (`probes.binomial_interval`:
  (0.05, 0.36) for 3 of 20 samples, so one probe of 20 does not tell 0.15 from 0.30),
  "nearest_mode_cm": mean distance to the nearest ground-truth mode, "sample_diversity_cm":
  mean pairwise distance of a condition's samples, "data_diversity_cm": the same expectation
  for two independent ground-truth draws (sum_{i != j} p_i p_j d_ij), "per_condition": [...]}.
  """
  spec = sy.PROBES[task]
  # the run's own synthetic data, so that "train" means its train split
  conds = sy.split_probe_conditions(train_data.synthetic_config(gen.config), task, split, int(num_conditions))
  if not conds:
    raise ValueError(f"split: the {split!r} split of {task!r} holds no probe condition")
  pc = dataclasses.replace(gen.pipeline_config, test_second_subject=False)
  items = [pipeline.prepare(m[0], pc, None, train=False, start=0) for m in conds]
  batch = pipeline.collate(items)
  batch["text_features"] = gen.text.get(batch["text"])
  samples = gen.to_world(gen.sample(batch, key, num_samples=num_samples, num_steps=num_steps,
                                    guidance_weight=guidance_weight, eta=eta, spacing=spacing), batch)
  per = []
  for modes, x in zip(conds, samples):
    cov = probes.mode_coverage(task, x, modes)
    T = x.shape[1]
    gts = [np.asarray(m.joints[:T], np.float64) for m in modes]
    data_div = sum(spec.probs[i] * spec.probs[j] * np.linalg.norm(gts[i] - gts[j], axis=-1).mean() * 100.0
                   for i in range(len(gts)) for j in range(len(gts)) if i != j)
    per.append({"fractions": cov["fractions"].tolist(), "nearest_mode_cm": cov["nearest_mode_cm"],
                "sample_diversity_cm": _pairwise_cm(x), "data_diversity_cm": float(data_div)})
  fr = np.array([p["fractions"] for p in per])
  return {"modes": list(spec.modes), "probs": list(spec.probs), "split": split, "num_conditions": len(per),
          "num_steps": int(num_steps), "eta": float(eta), "spacing": spacing,
          "fractions": fr.mean(0).tolist(),
          "min_fraction": float(fr.min()),
          "min_fraction_interval": list(probes.binomial_interval(int(round(fr.min() * num_samples)),
                                                                 int(num_samples))),
          "nearest_mode_cm": float(np.mean([p["nearest_mode_cm"] for p in per])),
          "sample_diversity_cm": float(np.mean([p["sample_diversity_cm"] for p in per])),
          "data_diversity_cm": float(np.mean([p["data_diversity_cm"] for p in per])),
          "per_condition": per}


def sliding_sources(gen, batch: dict, *, ts: Sequence[int], samplers: Sequence[tuple[int, float]], key: jax.Array,
                    num_samples: int = 1) -> dict:
  """Where a run's foot sliding and jitter come from: the same measures on the data, on the
  teacher-forced x0 prediction at each t, and on the sampler's output at each (DDIM steps, eta).

  Foot sliding is `metrics.foot_sliding` (OMOMO / CHOIS, the floor estimated on each motion) of
  each window in its world frame, averaged over the batch's windows (and samples); "accel_ratio"
  is `probes.temporal_jitter`'s: the motion's mean acceleration over the data's (the joints
  inside the grid). A source that slides more than the data but stays smooth errs by a drift;
  one whose acceleration ratio is high errs anew in every frame.

  Args:
    batch: from `Generator.prepare` (its ground truth is the data row).
    ts: teacher-forced diffusion steps (x_t = q_sample(x0, t) of the ground truth).
    samplers: (DDIM steps, eta) pairs, e.g. ((10, 0.0), (10, 1.0), (50, 0.0)).
    key: PRNG key of the teacher-forced noise and of the samples.
    num_samples: samples per window of each sampler.
  Returns:
    {"data": {"foot_sliding", "accel_ratio" (1)}, "teacher_forced": {t: {...}},
     "samplers": [{"num_steps", "eta", "foot_sliding", "accel_ratio"}, ...]}.
  """
  from uniinter_jax.eval import metrics
  joints = jnp.asarray(batch["joints"], jnp.float32)
  gt = np.asarray(joints, np.float64)
  mask = np.asarray(gen.grid.contains(joints))
  world_gt = gen.to_world(gt, batch)

  def measures(pred) -> dict:
    """pred f[B, S, T, K, 3], grid frame."""
    pred = np.asarray(pred, np.float64)
    world = gen.to_world(pred, batch)
    fs = [metrics.foot_sliding(world[b, s]) for b in range(pred.shape[0]) for s in range(pred.shape[1])]
    rep = lambda x: np.repeat(x[:, None], pred.shape[1], axis=1).reshape((-1,) + x.shape[1:])  # noqa: E731
    jit = probes.temporal_jitter(pred.reshape((-1,) + pred.shape[2:]), rep(gt), rep(mask))
    return {"foot_sliding": float(np.mean(fs)), "accel_ratio": jit["accel_ratio"]}

  out = {"data": {"foot_sliding": float(np.mean([metrics.foot_sliding(w) for w in world_gt])), "accel_ratio": 1.0}}
  predict = predictor(gen, batch)
  x0 = gen.to_diffusion(joints)
  out["teacher_forced"] = {}
  for i, t in enumerate(ts):
    tb = jnp.full((joints.shape[0],), int(t), jnp.int32)
    x_t = diffusion.q_sample_from_key(gen.setup.schedule, x0, tb, jax.random.fold_in(key, i), draws(gen.setup))
    out["teacher_forced"][int(t)] = measures(np.asarray(predict(x_t, tb))[:, None])
  out["samplers"] = []
  for j, (steps, eta) in enumerate(samplers):
    samples = gen.sample(batch, jax.random.fold_in(key, 10_000 + j), num_samples=int(num_samples),
                         num_steps=int(steps), eta=float(eta))
    out["samplers"].append({"num_steps": int(steps), "eta": float(eta), **measures(samples)})
  return out
