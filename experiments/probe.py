"""Is a run generative? `python -m experiments.probe --workdir=runs/tiny[,runs/other,...]`.

For each run: the matched-filter SNR of its diffusion space along the chain; the
teacher-forced reconstruction error against t (x_t = q_sample(ground truth, t), the decoded
x0 prediction against the ground truth, and whether that error is smooth in time or new in
every frame: `eval.probes.temporal_jitter`) on test windows; the noise sensitivity (how far
x0_hat moves when only the noise in x_t changes, `eval.probes.noise_sensitivity`) at
t = 10, 100, 500; and on the synthetic multimodal probes (`data.synthetic.PROBES`) the
fraction of samples in each mode, the distance to the nearest ground-truth mode and the
samples' diversity against the data's. Writes `<out>/probe.md` and `probe.json`.

`--checkpoints=800,1600,...` probes those checkpoints of each run with one compiled sampler and
the same noise (so checkpoints differ only by their weights); `--coverage_only` skips the
teacher-forced curve and the noise sensitivity; `--tasks=hhi` limits the probes. For example,
the per-condition mode fractions of 8 HHI probe conditions at three checkpoints are the
third example below. `--sliding=10:0,10:1,50:0,100:0` also measures where the foot sliding
comes from: the data's, the teacher-forced x0 prediction's at t = 1 ... 500 and each sampler's
(DDIM steps : eta), with the motion's acceleration against the data's (`eval.generative.sliding_sources`).

Examples:
  python -m experiments.probe --workdir=runs/unified_tiny
  python -m experiments.probe --workdir=runs/h3,runs/r3 --num_conditions=4 --num_samples=20 --eta=1.0
  python -m experiments.probe --workdir=runs/h3 --tasks=hhi --num_conditions=8 --eta=1.0 --checkpoints=3200,4000,4800 --coverage_only
  python -m experiments.probe --workdir=runs/unified_tiny --coverage_only --num_samples=4 --sliding=10:0,10:1,50:0,50:1,100:0,100:1
"""
from __future__ import annotations

import os
import sys
import time

from absl import flags

from experiments import _cli

# A private FlagValues, as in evaluate: tests call `main` directly.
FLAGS = flags.FlagValues()

_WORKDIRS = flags.DEFINE_list("workdir", None, "training runs to probe (comma-separated; required)",
                              flag_values=FLAGS)
_OUT = flags.DEFINE_string("out", None, "output directory (default <first workdir>/eval)", flag_values=FLAGS)
_CONDS = flags.DEFINE_integer("num_conditions", 4, "probe conditions per task", flag_values=FLAGS)
_SPLIT = flags.DEFINE_enum("split", "probe", ["probe", "train", "test"],
                           "whose probe conditions: the probe split's (unseen in training) or the train / test "
                           "split's own (train: seen in every mode)", flag_values=FLAGS)
_SAMPLES = flags.DEFINE_integer("num_samples", 20, "samples per probe condition", flag_values=FLAGS)
_DDIM, _ETA = _cli.define_sampler_flags(FLAGS)
_SPACING = _cli.define_spacing_flag(FLAGS)
_GUIDANCE = flags.DEFINE_float("guidance", None, "classifier-free guidance weight (default none)",
                                flag_values=FLAGS)
_WINDOWS = flags.DEFINE_integer("num_windows", 8, "test windows (official start) per task for the teacher-forced "
                                "curve and the noise sensitivity", flag_values=FLAGS)
_SEED = flags.DEFINE_integer("seed", 0, "seed", flag_values=FLAGS)
_CHUNK = _cli.define_chunk_flag(FLAGS)
_CKPTS = flags.DEFINE_list("checkpoints", None, "checkpoint steps to probe in each run (default: the latest)",
                           flag_values=FLAGS)
_TASKS = flags.DEFINE_list("tasks", None, "probe tasks (default: each of the run's tasks that has a probe)",
                           flag_values=FLAGS)
_COVERAGE_ONLY = flags.DEFINE_bool("coverage_only", False, "only the probes' mode coverage (no teacher-forced curve "
                                   "or noise sensitivity)", flag_values=FLAGS)
_SLIDING = flags.DEFINE_list("sliding", None, "also where the foot sliding comes from: the samplers to measure as "
                             "steps:eta pairs (e.g. 10:0,10:1,50:0,100:0), beside the data and the teacher-forced "
                             "x0 on evaluate's windows", flag_values=FLAGS)
_SLIDING_SEQS = flags.DEFINE_integer("sliding_sequences", 2, "test sequences per task (tiled into windows, as "
                                     "evaluate) for --sliding", flag_values=FLAGS)
TEACHER_FORCED_TS = (1, 2, 5, 10, 20, 50, 100, 200, 300, 500, 700, 900, 999)
SLIDING_TS = (1, 10, 20, 50, 100, 200, 500)
SENSITIVITY_TS = (10, 100, 500)


def _within(gen, ts) -> tuple:
  """The timesteps of `ts` that the run's chain has (t < its diffusion.num_steps)."""
  return tuple(t for t in ts if t < gen.setup.schedule.num_steps)


def _snr_rows(gen):
  """The matched-filter SNR of a heatmap run's diffusion space at `TEACHER_FORCED_TS` within its chain (None
  for regression)."""
  import numpy as np

  from uniinter_jax import diffusion
  s = gen.setup
  if s.model.representation != "heatmap":
    return None
  snr = diffusion.matched_filter_snr(s.schedule,
                                     s.target_scale * diffusion.heatmap_l2_norm(s.model.grid_shape, s.sigma))
  ts = _within(gen, TEACHER_FORCED_TS)
  return {"t": list(ts), "snr": [float(snr[t]) for t in ts], "fraction_above_1": float(np.mean(snr[1:] > 1))}


def _steps() -> list:
  """The checkpoint steps `--checkpoints` asks for ([None]: each run's latest)."""
  if not _CKPTS.value:
    return [None]
  try:
    return [int(c) for c in _CKPTS.value]
  except ValueError:
    raise ValueError(f"--checkpoints: expected checkpoint steps (integers), got {','.join(_CKPTS.value)!r}") from None


def _tasks(gen) -> list:
  from uniinter_jax.data import synthetic as sy
  have = [t for t in gen.config.data.tasks if t in sy.PROBES]
  if not _TASKS.value:
    return have
  wrong = [t for t in _TASKS.value if t not in have]
  if wrong:
    raise ValueError(f"--tasks: expected a subset of the run's probe tasks {','.join(have)}, got "
                     f"{','.join(_TASKS.value)}")
  return list(_TASKS.value)


def probe_run(workdir: str, key, sampler: tuple[int, float]) -> list[dict]:
  """One result per checkpoint of `--checkpoints` (default: the latest), sampled with
  `sampler` = (DDIM steps, eta). The checkpoints share the Generator (so its compiled
  samplers) and the keys: only the weights differ."""
  from uniinter_jax.generate import Generator
  gen = None
  results = []
  for step in _steps():
    try:
      loaded = Generator.from_workdir(workdir, chunk=_CHUNK.value, step=step)
    except ValueError as e:  # an absent checkpoint names the available ones
      raise ValueError(f"--checkpoints: {e}") from None
    if gen is None:
      gen = loaded
    else:
      gen.variables, gen.step = loaded.variables, loaded.step
    results.append(_probe_checkpoint(gen, workdir, key, sampler))
  return results


def _probe_checkpoint(gen, workdir: str, key, sampler: tuple[int, float]) -> dict:
  import jax
  import numpy as np

  from uniinter_jax.data import synthetic as sy
  from uniinter_jax.eval import generative
  out = {"workdir": os.path.abspath(workdir), "step": gen.step, "representation": gen.setup.model.representation,
         "target_scale": gen.setup.target_scale, "input_skip": gen.setup.model.input_skip,
         "snr": _snr_rows(gen), "tasks": {}}
  have = [t for t in gen.config.data.tasks if t in sy.PROBES]
  for task in _tasks(gen):
    i = have.index(task)  # the task's key is the same whichever --tasks are asked for
    t0 = time.perf_counter()
    k = jax.random.fold_in(key, i)
    row = {}
    if not _COVERAGE_ONLY.value:
      ds = sy.SyntheticDataset(sy.SyntheticConfig(num_frames=int(gen.config.data.synthetic_frames),
                                                  seed=int(gen.config.data.synthetic_seed)), "test", task)
      samples = [ds[j] for j in range(min(len(ds), int(_WINDOWS.value)))]
      batch = gen.prepare(samples)
      row["teacher_forced"] = generative.teacher_forced(gen, batch, _within(gen, TEACHER_FORCED_TS), jax.random.fold_in(k, 0))
      row["noise_sensitivity_cm"] = generative.sensitivity(gen, batch, _within(gen, SENSITIVITY_TS), jax.random.fold_in(k, 1))
    if _SLIDING.value:
      from uniinter_jax.eval import report
      windows = report.windows(gen, report.task_samples(gen.config, task, "test", int(_SLIDING_SEQS.value)), "sliding")
      row["sliding"] = generative.sliding_sources(gen, windows, ts=_within(gen, SLIDING_TS),
                                                  samplers=sliding_samplers(_SLIDING.value),
                                                  key=jax.random.fold_in(k, 3))
    row["probe"] = generative.probe_coverage(gen, task, num_conditions=_CONDS.value, num_samples=_SAMPLES.value,
                                             num_steps=sampler[0], key=jax.random.fold_in(k, 2),
                                             guidance_weight=_GUIDANCE.value, eta=sampler[1],
                                             split=_SPLIT.value, spacing=_SPACING.value)
    row["wall_s"] = time.perf_counter() - t0
    out["tasks"][task] = row
    p = row["probe"]
    first = [round(c["fractions"][0], 2) for c in p["per_condition"]]
    line = (f"{os.path.basename(workdir)} step {gen.step} {task}: modes {np.round(p['fractions'], 2).tolist()} "
            f"(min {p['min_fraction']:.2f}, 95 % interval {_interval(p)}; {p['modes'][0]} per condition {first}), "
            f"diversity {p['sample_diversity_cm']:.1f} cm vs data {p['data_diversity_cm']:.1f}")
    for t in (1, 10):
      if t in row.get("teacher_forced", {}):
        line += f", teacher-forced t={t} {row['teacher_forced'][t]['voxels']:.3f} vox"
    print(f"{line} ({row['wall_s']:.0f} s)", flush=True)
  return out


def sliding_samplers(specs) -> list[tuple[int, float]]:
  """`--sliding` values 'steps:eta' -> [(steps, eta)] (ValueError naming --sliding)."""
  out = []
  for spec in specs:
    steps, sep, eta = str(spec).partition(":")
    try:
      pair = (int(steps), float(eta) if sep else 0.0)
    except ValueError:
      pair = None
    if pair is None or pair[0] < 1 or pair[1] < 0:
      raise ValueError(f"--sliding: expected steps:eta pairs such as 10:0,50:1 (steps >= 1, eta >= 0), got {spec!r}")
    out.append(pair)
  return out


def sliding_markdown(task: str, sl: dict) -> list[str]:
  rows = [("data", sl["data"])] + [(f"teacher-forced x0, t = {t}", v) for t, v in sl["teacher_forced"].items()]
  rows += [(f"samples, {v['num_steps']} DDIM steps, eta {v['eta']:g}", v) for v in sl["samplers"]]
  lines = [f"**{task}** foot sliding by source (evaluate's windows):\n", "| source | foot sliding | "
           "acceleration / data's |", "|---|---|---|"]
  lines += [f"| {name} | {v['foot_sliding']:.1f} | {v['accel_ratio']:.2f} |" for name, v in rows]
  return lines + [""]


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
      p = row["probe"]
      if "sliding" in row:
        lines += sliding_markdown(task, row["sliding"])
      if "teacher_forced" not in row:
        lines.append(f"**{task}** {_probe_line(p)}\n")
        continue
      tf = row["teacher_forced"]
      lines.append(f"**{task}** teacher-forced error, voxels (cm):\n")
      lines.append("| t | " + " | ".join(str(t) for t in tf) + " |")
      lines.append("|---" * (len(tf) + 1) + "|")
      lines.append("| error | " + " | ".join(f"{v['voxels']:.3f} ({v['cm']:.1f})" for v in tf.values()) + " |")
      lines.append("| acceleration / data's | " + " | ".join(f"{v['accel_ratio']:.2f}" for v in tf.values()) + " |")
      lines.append("| error's frame-to-frame correlation | " + " | ".join(f"{v['error_lag1_corr']:.2f}"
                                                                     for v in tf.values()) + " |\n")
      ns = row["noise_sensitivity_cm"]
      lines.append(f"noise sensitivity (cm): " + ", ".join(f"t={t}: {v:.2f}" for t, v in ns.items()) + "  ")
      lines.append(f"{_probe_line(p)}\n")
  return "\n".join(lines)


def _interval(p: dict) -> str:
  lo, hi = p["min_fraction_interval"]
  return f"{lo:.2f}-{hi:.2f}"


def _probe_line(p: dict) -> str:
  per = ", ".join(f"{c['fractions'][0]:.2f}" for c in p["per_condition"])
  return (f"probe modes {p['modes']} (data {p['probs']}; {p['split']} split, {p['num_conditions']} "
          f"conditions; DDIM {p['num_steps']} steps, {p['spacing']}, eta {p['eta']:g}): fractions "
          f"{[round(f, 2) for f in p['fractions']]}, min over conditions {p['min_fraction']:.2f} (95 % interval "
          f"{_interval(p)}); "
          f"{p['modes'][0]} per condition {per}; nearest mode {p['nearest_mode_cm']:.1f} cm; diversity "
          f"{p['sample_diversity_cm']:.1f} cm (data {p['data_diversity_cm']:.1f} cm)")


def main(argv=None) -> int:
  argv = list(sys.argv if argv is None else argv)
  status = _cli.help_or_parse(__doc__, FLAGS, argv)
  if status is not None:
    return status
  if not _WORKDIRS.value:
    return _cli.fail("--workdir: required: the training run(s) to probe, e.g. --workdir=runs/unified_tiny")
  try:
    sliding_samplers(_SLIDING.value or [])
  except ValueError as e:
    return _cli.fail(e)
  if _CHUNK.value < 1:
    return _cli.fail(f"--chunk: expected >= 1, got {_CHUNK.value}")
  for d in _WORKDIRS.value:
    if not os.path.isdir(d):
      return _cli.fail(f"--workdir: expected a training run directory, got {d!r} (no such directory)")
  from absl import logging
  logging.set_verbosity(logging.WARNING)
  try:
    return _probe()
  except (ValueError, FileNotFoundError) as e:
    msg = _cli.flag_error(e, list(FLAGS))
    if msg is None:
      raise
    return _cli.fail(msg)


def _probe() -> int:
  import jax
  t0 = time.perf_counter()
  key = jax.random.key(int(_SEED.value))
  num_steps, eta = _cli.sampler_settings(_WORKDIRS.value[0], _DDIM.value, _ETA.value)  # the first run's
  results = [r for i, w in enumerate(_WORKDIRS.value)
             for r in probe_run(w, jax.random.fold_in(key, i), (num_steps, eta))]
  out = _OUT.value or os.path.join(_WORKDIRS.value[0], "eval")
  settings = {"num_conditions": _CONDS.value, "num_samples": _SAMPLES.value, "num_steps": num_steps,
              "eta": eta, "split": _SPLIT.value, "spacing": _SPACING.value, "guidance": _GUIDANCE.value,
              "num_windows": _WINDOWS.value, "seed": _SEED.value, "checkpoints": _CKPTS.value,
              "tasks": _TASKS.value, "coverage_only": _COVERAGE_ONLY.value, "sliding": _SLIDING.value,
              "sliding_sequences": _SLIDING_SEQS.value, "chunk": _CHUNK.value}
  _cli.write_report(os.path.join(out, "probe.md"), os.path.join(out, "probe.json"), markdown(results),
                    {"runs": results, "settings": settings, "wall_s": time.perf_counter() - t0})
  print(f"wrote {out}/probe.md and probe.json ({time.perf_counter() - t0:.0f} s)")
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
