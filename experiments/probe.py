"""Is a run generative? `python -m experiments.probe --workdir=runs/tiny [--workdir=runs/other ...]`.

For each run: the matched-filter SNR of its diffusion space along the chain; the
teacher-forced reconstruction error against t (x_t = q_sample(ground truth, t), the decoded
x0 prediction against the ground truth, and whether that error is smooth in time or new in
every frame: `eval.probes.temporal_jitter`) on test windows; the noise sensitivity (how far
x0_hat moves when only the noise in x_t changes, `eval.probes.noise_sensitivity`) at
t = 10, 100, 500; and on the synthetic multimodal probes (`data.synthetic.PROBES`) the
fraction of samples in each mode, the distance to the nearest ground-truth mode and the
samples' diversity against the data's. Writes `<out>/probe.md` and `probe.json`.
"""
from __future__ import annotations

import json
import os
import time

from absl import app, flags

from experiments import _cli

_WORKDIRS = flags.DEFINE_list("workdir", None, "training runs to probe (comma-separated)", required=True)
_OUT = flags.DEFINE_string("out", None, "output directory (default <first workdir>/eval)")
_CONDS = flags.DEFINE_integer("num_conditions", 4, "probe conditions per task")
_SPLIT = flags.DEFINE_enum("split", "probe", ["probe", "train", "test"],
                           "whose probe conditions: the probe split's (unseen in training) or the train / test "
                           "split's own (train: seen in every mode)")
_SAMPLES = flags.DEFINE_integer("num_samples", 20, "samples per probe condition")
_DDIM = flags.DEFINE_integer("num_steps", 10, "DDIM steps")
_ETA = flags.DEFINE_float("eta", 0.0, "DDIM eta")
_SPACING = _cli.define_spacing_flag()
_GUIDANCE = flags.DEFINE_float("guidance", None, "classifier-free guidance weight (default none)")
_WINDOWS = flags.DEFINE_integer("num_windows", 8, "test windows (official start) per task for the teacher-forced "
                                "curve and the noise sensitivity")
_SEED = flags.DEFINE_integer("seed", 0, "seed")
_TS = (1, 2, 5, 10, 20, 50, 100, 200, 300, 500, 700, 900, 999)
_SENS_TS = (10, 100, 500)


def _snr_rows(gen):
  """The matched-filter SNR of a heatmap run's diffusion space at `_TS` (None for regression)."""
  import numpy as np

  from uniinter_jax import diffusion
  s = gen.setup
  if s.model.representation != "heatmap":
    return None
  snr = diffusion.matched_filter_snr(s.schedule, s.target_scale * diffusion.heatmap_l2_norm(s.model.grid_shape, s.sigma))
  return {"t": list(_TS), "snr": [float(snr[t]) for t in _TS], "fraction_above_1": float(np.mean(snr[1:] > 1))}


def probe_run(workdir: str, key) -> dict:
  import jax
  import numpy as np

  from uniinter_jax.data import synthetic as sy
  from uniinter_jax.eval import generative
  from uniinter_jax.generate import Generator
  gen = Generator.from_workdir(workdir, chunk=20)
  out = {"workdir": os.path.abspath(workdir), "step": gen.step, "representation": gen.setup.model.representation,
         "target_scale": gen.setup.target_scale, "input_skip": gen.setup.model.input_skip,
         "snr": _snr_rows(gen), "tasks": {}}
  tasks = [t for t in gen.config.data.tasks if t in sy.PROBES]
  for i, task in enumerate(tasks):
    t0 = time.perf_counter()
    ds = sy.SyntheticDataset(sy.SyntheticConfig(num_frames=int(gen.config.data.synthetic_frames),
                                                seed=int(gen.config.data.synthetic_seed)), "test", task)
    samples = [ds[j] for j in range(min(len(ds), int(_WINDOWS.value)))]
    batch = gen.prepare(samples)
    k = jax.random.fold_in(key, i)
    row = {"teacher_forced": generative.teacher_forced(gen, batch, _TS, jax.random.fold_in(k, 0)),
           "noise_sensitivity_cm": generative.sensitivity(gen, batch, _SENS_TS, jax.random.fold_in(k, 1)),
           "probe": generative.probe_coverage(gen, task, num_conditions=_CONDS.value, num_samples=_SAMPLES.value,
                                              num_steps=_DDIM.value, key=jax.random.fold_in(k, 2),
                                              guidance_weight=_GUIDANCE.value, eta=_ETA.value,
                                              split=_SPLIT.value, spacing=_SPACING.value)}
    row["wall_s"] = time.perf_counter() - t0
    out["tasks"][task] = row
    print(f"{os.path.basename(workdir)} {task}: modes {np.round(row['probe']['fractions'], 2).tolist()} "
          f"(min {row['probe']['min_fraction']:.2f}), diversity {row['probe']['sample_diversity_cm']:.1f} cm "
          f"vs data {row['probe']['data_diversity_cm']:.1f}, teacher-forced t=1 "
          f"{row['teacher_forced'][1]['voxels']:.3f} vox, t=10 {row['teacher_forced'][10]['voxels']:.3f} vox "
          f"({row['wall_s']:.0f} s)", flush=True)
  return out


def markdown(results: list[dict]) -> str:
  lines = []
  for r in results:
    name = os.path.basename(r["workdir"])
    lines.append(f"### {name} (step {r['step']}, {r['representation']}, target scale {r['target_scale']:.3g}, "
                 f"input skip {r['input_skip']})\n")
    if r["snr"]:
      lines.append("| t | " + " | ".join(str(t) for t in r["snr"]["t"]) + " |")
      lines.append("|---" * (len(r["snr"]["t"]) + 1) + "|")
      lines.append("| matched-filter SNR | " + " | ".join(f"{v:.3g}" for v in r["snr"]["snr"]) + " |\n")
    for task, row in r["tasks"].items():
      tf = row["teacher_forced"]
      lines.append(f"**{task}** teacher-forced error, voxels (cm):\n")
      lines.append("| t | " + " | ".join(str(t) for t in tf) + " |")
      lines.append("|---" * (len(tf) + 1) + "|")
      lines.append("| error | " + " | ".join(f"{v['voxels']:.3f} ({v['cm']:.1f})" for v in tf.values()) + " |")
      lines.append("| acceleration / data's | " + " | ".join(f"{v['accel_ratio']:.2f}" for v in tf.values()) + " |")
      lines.append("| error's frame-to-frame correlation | " + " | ".join(f"{v['error_lag1_corr']:.2f}"
                                                                     for v in tf.values()) + " |\n")
      ns = row["noise_sensitivity_cm"]
      p = row["probe"]
      lines.append(f"noise sensitivity (cm): " + ", ".join(f"t={t}: {v:.2f}" for t, v in ns.items()) + "  ")
      lines.append(f"probe modes {p['modes']} (data {p['probs']}; {p['split']} split, {p['num_conditions']} "
                   f"conditions; DDIM {_DDIM.value} steps, {_SPACING.value}, eta {_ETA.value}): fractions "
                   f"{[round(f, 2) for f in p['fractions']]}, min over conditions {p['min_fraction']:.2f}; "
                   f"nearest mode {p['nearest_mode_cm']:.1f} cm; diversity {p['sample_diversity_cm']:.1f} cm "
                   f"(data {p['data_diversity_cm']:.1f} cm)\n")
  return "\n".join(lines)


def main(argv):
  del argv
  from absl import logging
  logging.set_verbosity(logging.WARNING)
  import jax
  t0 = time.perf_counter()
  key = jax.random.key(int(_SEED.value))
  results = [probe_run(w, jax.random.fold_in(key, i)) for i, w in enumerate(_WORKDIRS.value)]
  out = _OUT.value or os.path.join(_WORKDIRS.value[0], "eval")
  os.makedirs(out, exist_ok=True)
  md = markdown(results)
  with open(os.path.join(out, "probe.md"), "w") as f:
    f.write(md)
  with open(os.path.join(out, "probe.json"), "w") as f:
    json.dump({"runs": results, "settings": {"num_conditions": _CONDS.value, "num_samples": _SAMPLES.value,
                                             "num_steps": _DDIM.value, "eta": _ETA.value, "split": _SPLIT.value,
                                             "spacing": _SPACING.value,
                                             "guidance": _GUIDANCE.value, "num_windows": _WINDOWS.value,
                                             "seed": _SEED.value},
               "wall_s": time.perf_counter() - t0}, f, indent=2)
  print(md)
  print(f"wrote {out}/probe.md and probe.json ({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
  app.run(main)
