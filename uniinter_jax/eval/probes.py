"""Generative checks: which mode a motion is in (the synthetic probes), mode coverage, how
much the denoiser's x0 prediction depends on x_t (noise sensitivity), and whether its error
is smooth or frame-to-frame noise (temporal jitter); `binomial_interval` bounds a fraction of
few samples.

Mode rules (world metres, y up; `joints` f32[T, 22, 3] of the window that starts at the
probe's first frame, `sample` the probe condition, `data.synthetic.PROBES` names the modes):

  hsi  left / right: the sign of the pelvis' mean lateral offset from the line that runs
       from its first-frame position to the obstacle's centre (the scene points' centroid
       on the floor), + being the subject's left of that line.
  hoi  left_hand / right_hand: the wrist with the smaller distance to the object over the
       second half of the window.
  hhi  step_back / step_aside: the pelvis displacement from the first to the last frame,
       split into the component away from the partner (back) and the one across (aside);
       back when |back| >= |aside|.

A rule sees only the condition and the joints, never which mode the ground truth took.
"""
from __future__ import annotations

from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from uniinter_jax import skeleton as sk

PROBE_TASKS = ("hsi", "hoi", "hhi")


def _floor(v):
  return np.array([v[0], v[2]], np.float64)


def _check_joints(joints) -> np.ndarray:
  j = np.asarray(joints, np.float64)
  if j.ndim != 3 or j.shape[1:] != (sk.NUM_JOINTS, 3) or j.shape[0] < 2:
    raise ValueError(f"joints: expected shape (T >= 2, 22, 3), got {j.shape}")
  return j


def mode_of(task: str, joints, sample) -> int:
  """The mode index (order of `PROBES[task].modes`) of `joints` under `sample`'s condition.

  Args:
    task: 'hsi' | 'hoi' | 'hhi'.
    joints: f32[T, 22, 3] world metres, frame 0 = the probe's first frame.
    sample: the probe condition (a `data.sample.Sample` with the scene, object or partner).
  """
  j = _check_joints(joints)
  if task == "hsi":
    if not sample.scenes:
      raise ValueError("sample: an hsi probe needs its scene (the obstacle)")
    obstacle = _floor(np.asarray(sample.scenes[0].points, np.float64).reshape(-1, 3).mean(0))
    p0 = _floor(j[0, sk.PELVIS])
    fwd = obstacle - p0
    fwd /= max(np.linalg.norm(fwd), 1e-9)
    left = np.array([fwd[1], -fwd[0]])  # facing +z, the left is +x
    lateral = (j[:, sk.PELVIS][:, [0, 2]] - p0) @ left
    return 0 if float(np.mean(lateral)) >= 0 else 1
  if task == "hoi":
    if not sample.objects:
      raise ValueError("sample: an hoi probe needs its object")
    pts = np.asarray(sample.objects[0].points, np.float64)
    half = j.shape[0] // 2
    pts = pts[:j.shape[0]][half:] if pts.ndim == 3 else np.broadcast_to(pts, (j.shape[0] - half,) + pts.shape)
    d = []
    for w in (sk.LEFT_WRIST, sk.RIGHT_WRIST):
      d.append(float(np.mean(np.min(np.linalg.norm(pts - j[half:, w, None, :], axis=-1), axis=-1))))
    return int(np.argmin(d))
  if task == "hhi":
    if sample.partner_joints is None:
      raise ValueError("sample: an hhi probe needs the partner's joints")
    p0 = _floor(j[0, sk.PELVIS])
    away = p0 - _floor(np.asarray(sample.partner_joints, np.float64)[0, sk.PELVIS])
    away /= max(np.linalg.norm(away), 1e-9)
    across = np.array([away[1], -away[0]])
    disp = _floor(j[-1, sk.PELVIS]) - p0
    return 0 if abs(float(disp @ away)) >= abs(float(disp @ across)) else 1
  raise ValueError(f"task: expected one of {PROBE_TASKS}, got {task!r}")


def mode_coverage(task: str, samples, modes: Sequence) -> dict:
  """How a set of motions for one probe condition splits over its modes.

  Args:
    task: the probe's task.
    samples: f32[S, T, 22, 3] generated motions (world metres) of one condition.
    modes: the condition's ground truth, one `Sample` per mode (`synthetic.probe_modes`);
      their joints are cut to the samples' T frames.
  Returns:
    {"fractions": f64[M] fraction of samples per mode (by `mode_of`),
     "nearest_mode_cm": mean over samples of the smallest mean per-joint distance (cm) to a
       mode's ground truth, "nearest_mode_cm_each": f64[S],
     "assigned": int[S] the rule's mode of each sample}.
  """
  x = np.asarray(samples, np.float64)
  if x.ndim != 4 or x.shape[2:] != (sk.NUM_JOINTS, 3):
    raise ValueError(f"samples: expected shape (S, T, 22, 3), got {x.shape}")
  if len(modes) < 2:
    raise ValueError(f"modes: expected the ground truth of every mode (>= 2), got {len(modes)}")
  T = x.shape[1]
  gts = []
  for m in modes:
    g = np.asarray(m.joints, np.float64)
    if g.shape[0] < T:
      raise ValueError(f"modes: a mode's joints have {g.shape[0]} frames, fewer than the samples' {T}")
    gts.append(g[:T])
  assigned = np.array([mode_of(task, s, modes[0]) for s in x], np.int64)
  fractions = np.bincount(assigned, minlength=len(modes)).astype(np.float64) / len(x)
  dist = np.stack([np.linalg.norm(x - g[None], axis=-1).mean(axis=(1, 2)) for g in gts], 1) * 100.0
  nearest = dist.min(axis=1)
  return {"fractions": fractions, "nearest_mode_cm": float(nearest.mean()), "nearest_mode_cm_each": nearest,
          "assigned": assigned}


def binomial_interval(successes: int, trials: int, confidence: float = 0.95) -> tuple[float, float]:
  """The Wilson score interval of a binomial proportion: the p whose two-sided z-test at
  `confidence` does not reject `successes` of `trials`, i.e. (successes / trials - p)^2 <=
  z^2 p (1 - p) / trials. Within [0, 1], and not degenerate at 0 or `trials` successes (where
  the normal approximation's p(1 - p) = 0 would be). A mode in 3 of 20 samples: (0.052, 0.360).
  """
  if isinstance(trials, bool) or not isinstance(trials, (int, np.integer)) or trials < 1:
    raise ValueError(f"trials: expected an integer >= 1, got {trials!r}")
  if isinstance(successes, bool) or not isinstance(successes, (int, np.integer)) or not 0 <= successes <= trials:
    raise ValueError(f"successes: expected an integer in [0, trials={trials}], got {successes!r}")
  if not 0.0 < float(confidence) < 1.0:
    raise ValueError(f"confidence: expected a value in (0, 1), got {confidence!r}")
  from scipy.stats import norm
  z = float(norm.ppf(0.5 + float(confidence) / 2.0))
  n, f = float(trials), float(successes) / float(trials)
  centre = (f + z * z / (2 * n)) / (1 + z * z / n)
  half = z * np.sqrt(f * (1 - f) / n + z * z / (4 * n * n)) / (1 + z * z / n)
  return max(0.0, centre - half), min(1.0, centre + half)


def noise_sensitivity(predict_joints: Callable[[jax.Array, jax.Array], jax.Array], x0: jax.Array, t: int,
                      key: jax.Array, schedule, num_pairs: int = 2, noise_rng: str = "jax") -> jax.Array:
  """How much the x0 prediction moves when only the noise in x_t changes.

  For each condition b, x_t^(i) = q_sample(x0_b, t, eps_i) for `num_pairs` pairs of
  independent noises; the result is the mean over pairs and conditions of the mean
  per-joint distance between the decoded predictions of the two x_t's (in the units of
  `predict_joints`' output, e.g. metres). A denoiser that ignores x_t gives exactly 0; the
  exact posterior mean gives a value that grows with t while the data are multimodal.

  Args:
    predict_joints: (x_t f32[B, ...], t int32[B]) -> joints f32[B, T, K, 3] at fixed conditions.
    x0: f32[B, ...] clean targets in diffusion space (the conditions' ground truth).
    t: diffusion step in [1, N).
    key: PRNG key.
    schedule: `diffusion.Schedule`.
    num_pairs: pairs of noises per condition (>= 1).
    noise_rng: the draws of x_t, "jax" or "hash" (`diffusion.q_sample_from_key`).
  Returns:
    scalar f32.
  """
  from uniinter_jax import diffusion  # noqa: PLC0415 (diffusion imports nothing from eval)
  if int(num_pairs) < 1:
    raise ValueError(f"num_pairs: expected >= 1, got {num_pairs}")
  if not 1 <= int(t) < schedule.num_steps:
    raise ValueError(f"t: expected a step in [1, {schedule.num_steps}), got {t}")
  b = x0.shape[0]
  tb = jnp.full((b,), int(t), jnp.int32)
  total = 0.0
  for i in range(int(num_pairs)):
    k1, k2 = jax.random.split(jax.random.fold_in(key, i))
    ja = predict_joints(diffusion.q_sample_from_key(schedule, x0, tb, k1, noise_rng), tb)
    jb = predict_joints(diffusion.q_sample_from_key(schedule, x0, tb, k2, noise_rng), tb)
    total = total + jnp.mean(jnp.linalg.norm(ja - jb, axis=-1))
  return total / int(num_pairs)


def reconstruction_error(predict_joints: Callable[[jax.Array, jax.Array], jax.Array], x0: jax.Array,
                         joints: jax.Array, t: int, key: jax.Array, schedule, noise_rng: str = "jax") -> jax.Array:
  """Teacher-forced error: mean per-joint distance between predict_joints(q_sample(x0, t)) and
  `joints` f32[B, T, K, 3] (the ground truth x0 decodes to), optionally masked by the caller;
  x_t drawn by `noise_rng` ("jax" or "hash", `diffusion.q_sample_from_key`).
  Returns f32[B, T, K] distances (the caller picks units and the mean)."""
  from uniinter_jax import diffusion  # noqa: PLC0415
  b = x0.shape[0]
  tb = jnp.full((b,), int(t), jnp.int32)
  pred = predict_joints(diffusion.q_sample_from_key(schedule, x0, tb, key, noise_rng), tb)
  return jnp.linalg.norm(pred - joints, axis=-1)


def temporal_jitter(pred_joints, gt_joints, mask=None) -> dict:
  """Is a prediction's error smooth in time, or independent from frame to frame?

  Args:
    pred_joints, gt_joints: f[B, T, K, 3] (T >= 3), the same units (e.g. metres).
    mask: optional bool[B, T, K], the joints to count (e.g. in-grid ones). A second
      difference counts when its three frames are valid, a frame pair when both are.
  Returns:
    {"accel": mean ||j[t+1] - 2 j[t] + j[t-1]|| of the prediction, "gt_accel": the same of the
     ground truth, "accel_ratio": accel / gt_accel (1 for an error that is constant in time;
     for independent per-frame errors of size e it grows like e / gt_accel),
     "error_lag1_corr": the correlation of the error e = pred - gt (centred over time per
     sequence, joint and axis) between consecutive frames: about 1 for a slowly varying error,
     about 0 for independent per-frame errors, nan when the error is constant in time: when
     the centred error's RMS is below 1e-6 of the ground truth's, the scale of float32 rounding}.
  """
  p = np.asarray(pred_joints, np.float64)
  g = np.asarray(gt_joints, np.float64)
  if p.ndim != 4 or p.shape[-1] != 3 or p.shape[1] < 3:
    raise ValueError(f"pred_joints: expected [B, T >= 3, K, 3], got shape {p.shape}")
  if g.shape != p.shape:
    raise ValueError(f"gt_joints: expected the shape of pred_joints {p.shape}, got {g.shape}")
  m = np.ones(p.shape[:3], bool) if mask is None else np.asarray(mask, bool)
  if m.shape != p.shape[:3]:
    raise ValueError(f"mask: expected shape {p.shape[:3]} (B, T, K), got {m.shape}")
  m3 = m[:, 2:] & m[:, 1:-1] & m[:, :-2]
  if not m3.any():
    raise ValueError("mask: no joint is valid in three consecutive frames")
  acc = lambda x: np.linalg.norm(x[:, 2:] - 2 * x[:, 1:-1] + x[:, :-2], axis=-1)[m3].mean()
  accel, gt_accel = float(acc(p)), float(acc(g))
  if gt_accel == 0.0:
    raise ValueError("gt_joints: the ground truth has zero acceleration everywhere, so accel_ratio is undefined")
  e = np.where(m[..., None], p - g, 0.0)
  n = np.maximum(m.sum(axis=1, keepdims=True), 1)[..., None]
  e = np.where(m[..., None], e - e.sum(axis=1, keepdims=True) / n, 0.0)
  pair = (m[:, 1:] & m[:, :-1])[..., None]
  a, b = np.where(pair, e[:, 1:], 0.0), np.where(pair, e[:, :-1], 0.0)
  # both sums run over the valid entries, so this compares the two RMSs
  flat = np.sqrt((e * e).sum()) <= 1e-6 * np.sqrt((np.where(m[..., None], g, 0.0) ** 2).sum())
  den = np.sqrt((a * a).sum() * (b * b).sum())
  corr = float("nan") if flat or den == 0 else float((a * b).sum() / den)
  return {"accel": accel, "gt_accel": gt_accel, "accel_ratio": accel / gt_accel, "error_lag1_corr": corr}
